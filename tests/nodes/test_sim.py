"""The sim node's set-up: the world with the stack's robot and time zone (no Zenoh)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from nodes.runtime.config import ConfigError, StackConfig
from nodes.sim import SimNodeConfig, build_robot
from tests.helpers import REPO

WORLD = str(REPO / "configs" / "office.yaml")
MONDAY_6AM_UTC = 1457330400.0


def test_builds_from_the_robot_description_and_a_naive_start_in_the_world_zone(
    tmp_path: Path,
) -> None:
    robot = yaml.safe_load((REPO / "configs" / "robots" / "scitos_g5.yaml").read_text())
    robot["limits"]["max_speed_mps"] = 0.4
    robot["laser"]["scan_period_s"] = 0.05
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(robot))
    cfg = SimNodeConfig(world_path=WORLD, start_time="2016-03-07T07:00:00", can_port=0,
                        laser_port=0)
    sim = build_robot(StackConfig(robot=str(path)), cfg)
    try:
        assert sim.t_s == MONDAY_6AM_UTC + 3600.0
        assert sim.cfg.base.drive.max_speed_mps == 0.4 and sim.cfg.laser.scan_period_s == 0.05
        assert sim.can is not None and sim.laser is not None
    finally:
        sim.close()


def test_refuses_a_world_in_another_time_zone_than_the_stack() -> None:
    cfg = SimNodeConfig(world_path=WORLD, can_port=0, laser_port=0)
    with pytest.raises(ConfigError, match="utc_offset_s"):
        build_robot(StackConfig(utc_offset_s=3600.0, source="stack.yaml"), cfg)


def test_refuses_a_bad_start_time() -> None:
    cfg = SimNodeConfig(world_path=WORLD, start_time="last tuesday", can_port=0, laser_port=0)
    with pytest.raises(ConfigError, match="nodes.sim.start_time"):
        build_robot(StackConfig(), cfg)


def test_pacing_settings_are_checked_with_the_config() -> None:
    with pytest.raises(ValueError):
        SimNodeConfig(real_time_factor=0.0)
    with pytest.raises(ValueError):
        SimNodeConfig(tick_period_s=0.0)
