"""World files: strict loading into the simulator's world, and the robot description
as the single source of the base's and laser's geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.sim.schedule import local_day_and_hour
from drivers.sim.world import OCCUPIED
from nodes.runtime.config import ConfigError
from nodes.runtime.robot import Limits, RobotDescription, load_robot
from nodes.runtime.worldfile import (
    default_world_path,
    load_sim_config,
    load_world,
    read_world_file,
    sim_config,
)


def write(tmp_path: Path, mutate) -> Path:
    doc = yaml.safe_load(default_world_path().read_text())
    mutate(doc)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda d: d.update(colour="red"), "colour"),
        (lambda d: d["world"].update(timezone="UTC"), "world.timezone"),
        (lambda d: d["doors"][2].update(hinge=[0, 0]), "doors[2].hinge"),
        (lambda d: d["sim"]["odometry"].update(scale_eror=1.0), "sim.odometry.scale_eror"),
        (lambda d: d["sim"].update(max_speed_mps=1.0), "sim.max_speed_mps"),
        (lambda d: d.update(laser={"num_beams": 10}), "laser"),
        (lambda d: d.update(robot={"drive": {}}), "robot"),
        (lambda d: d["profiles"]["cupboard"].update(holiday=[[0, 0.1]]),
         "profiles.cupboard.holiday"),
        (lambda d: d["cupboards"]["items"][0].update(depth_m=0.5), "cupboards.items[0].depth_m"),
        (lambda d: d["people"][0].update(age=30), "people[0].age"),
    ],
)
def test_unknown_key_names_key_path_and_file(tmp_path: Path, mutate, key: str) -> None:
    p = write(tmp_path, mutate)
    with pytest.raises(ConfigError) as exc:
        load_world(p)
    assert key in str(exc.value) and str(p) in str(exc.value)


@pytest.mark.parametrize(
    ("mutate", "where"),
    [
        (lambda d: d["doors"][0].update(profile="nope"), "doors[0].profile"),
        (lambda d: d["doors"][0].update(closed_m=[1, 2, 3]), "doors[0].closed_m"),
        (lambda d: d["world"].pop("start"), "world.start"),
        (lambda d: d["world"].update(start="last tuesday"), "world.start"),
        (lambda d: d["world"].update(start="2016-03-07T06:00:00+01:00"), "world.start"),
        (lambda d: d["world"].update(seed=-1), "world"),
        (lambda d: d["sim"].update(step_s="fast"), "sim.step_s"),
        (lambda d: d["sim"].update(step_s=-1.0), "sim"),
        (lambda d: d["sim"]["battery"].update(capacity_wh=0.0), "sim.battery"),
        (lambda d: d["chairs"].append(dict(d["chairs"][0])), "chairs[6].name"),
        (lambda d: d["chairs"][0].update(positions_m=[]), "chairs[0].positions_m"),
        (lambda d: d["people"][0]["paths_m"].append([[1, 1]]), "people[0].paths_m[2]"),
        (lambda d: d["people"][0].update(speed_mps=0.01), "people[0]"),
        (lambda d: d["cupboards"]["items"][0].update(front="up"), "cupboards.items[0].front"),
        (lambda d: d["profiles"]["cupboard"].update(weekday=[[0, 2.0]]),
         "profiles.cupboard.weekday"),
    ],
)
def test_invalid_values_name_key_path_and_file(tmp_path: Path, mutate, where: str) -> None:
    with pytest.raises(ConfigError, match="bad.yaml") as exc:
        load_world(write(tmp_path, mutate))
    assert where in str(exc.value)


def test_the_simulator_takes_the_robot_from_the_robot_description() -> None:
    robot = load_robot()
    sim = load_sim_config(robot=robot)
    assert sim.laser.num_beams == robot.laser.num_beams == 1081
    assert sim.laser.fov_rad == pytest.approx(np.deg2rad(270))
    assert (sim.laser.mount_x_m, sim.laser.mount_y_m, sim.laser.mount_yaw_rad) == robot.laser.mount
    assert sim.laser.scan_period_s == robot.laser.scan_period_s
    assert sim.base.drive.max_speed_mps == robot.limits.max_speed_mps == 0.6
    assert sim.base.drive.radius_m == robot.footprint.radius_m == 0.35
    assert sim.base.battery.dock_tolerance_m == robot.dock.tolerance_m
    # ... and the rest from the world file's sim section.
    wf = read_world_file()
    assert sim.base.drive.step_s == wf.sim.step_s == 0.02
    assert sim.base.odometry == wf.sim.odometry and sim.laser.noise_sigma_m == 0.01
    slow = RobotDescription(limits=Limits(max_speed_mps=0.4))
    assert sim_config(wf.world, wf.sim, slow).base.drive.max_speed_mps == 0.4


def test_minimal_world_without_dynamic_objects(tmp_path: Path) -> None:
    p = tmp_path / "box.yaml"
    p.write_text(
        "world: {name: box, start: '2016-03-07T06:00:00+01:00', utc_offset_s: 3600,"
        " bounds_m: [0, 0, 4, 4]}\n"
        "dock: {pose: [1, 1, 0]}\n"
        "profiles: {}\n"
        "walls: [[0, 0, 4, 0], [4, 0, 4, 4], [4, 4, 0, 4], [0, 4, 0, 0]]\n"
    )
    w = load_world(p)
    dow, hour = local_day_and_hour(w.start_time_s, w.utc_offset_s)
    assert int(dow) == 0 and float(hour) == 6.0
    assert w.segments_at(w.start_time_s).shape == (4, 4)
    grid = w.rasterise(w.start_time_s, 1.0, (0.0, 0.0), (5, 5))
    # Walls on cell boundaries mark the cells on both sides: x = 4 m marks columns 3 and 4.
    ring = np.full((5, 5), OCCUPIED, dtype=np.int8)
    ring[1:3, 1:3] = 0
    np.testing.assert_array_equal(grid, ring)
    assert read_world_file(p).sim == read_world_file(p).sim.__class__()  # defaults


def test_naive_start_is_in_the_world_time_zone(tmp_path: Path) -> None:
    p = tmp_path / "box.yaml"
    p.write_text(
        "world: {name: box, start: '2016-03-07T06:00:00', utc_offset_s: -18000,"
        " bounds_m: [0, 0, 4, 4]}\n"
        "dock: {pose: [1, 1, 0]}\nprofiles: {}\nwalls: [[0, 0, 4, 0]]\n"
    )
    assert load_world(p).start_time_s == 1457330400.0 + 5 * 3600
