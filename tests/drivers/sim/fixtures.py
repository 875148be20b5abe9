"""A tiny literal world for the simulator's tests: a 6 m x 4 m room with a dock."""

from __future__ import annotations

from drivers.sim.physics import BaseConfig
from drivers.sim.raycast import LaserConfig, Pose2D
from drivers.sim.world import SimConfig, World, make_world

MONDAY_6AM = 1457330400.0  # 2016-03-07T06:00:00Z
DOCK = Pose2D(0.6, 2.0, 0.0)


def box_world() -> World:
    return make_world(
        name="box", start_time_s=MONDAY_6AM, utc_offset_s=0.0, seed=1,
        bounds_m=(0.0, 0.0, 6.0, 4.0), dock=DOCK,
        walls=[(0, 0, 6, 0), (6, 0, 6, 4), (6, 4, 0, 4), (0, 4, 0, 0)],
        boxes=[(0.0, 1.75, 0.1, 2.25)])  # the charger


def box_sim() -> SimConfig:
    return SimConfig(box_world(), BaseConfig(), LaserConfig(mount_x_m=0.15))
