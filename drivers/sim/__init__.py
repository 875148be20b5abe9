"""The simulated office and robot: world, schedules, laser ray-caster, base physics, and
the emulated devices.

The modules exported here are pure: no I/O, no clock and no global random state; times
and generators (or seeds) are always arguments. The devices are pure state machines too
(:mod:`~drivers.sim.base_device`, :mod:`~drivers.sim.scip_device`,
:mod:`~drivers.sim.s300_device`); :mod:`~drivers.sim.transports` and
:mod:`~drivers.sim.lasers` put them on loopback sockets and pseudo-terminals, and
:mod:`~drivers.sim.robot` ties them to the world for the sim node.
"""

from drivers.sim.physics import (
    BaseConfig,
    BaseState,
    BatteryConfig,
    DiffDriveConfig,
    OdometryNoise,
    advance,
    at_dock,
    battery_current_a,
    battery_voltage_v,
    footprint_clearance_m,
    reset_stop,
    step,
    warp,
)
from drivers.sim.raycast import LaserConfig, Pose2D, cast, laser_pose, scan
from drivers.sim.schedule import (
    BinarySchedule,
    ChoiceSchedule,
    OpenProbability,
    WalkSchedule,
    local_day_and_hour,
    object_id,
    slot_uniform,
)
from drivers.sim.world import (
    SimConfig,
    World,
    WorldState,
    make_world,
    rasterise_segments,
)

__all__ = [
    "BaseConfig",
    "BaseState",
    "BatteryConfig",
    "BinarySchedule",
    "ChoiceSchedule",
    "DiffDriveConfig",
    "LaserConfig",
    "OdometryNoise",
    "OpenProbability",
    "Pose2D",
    "SimConfig",
    "WalkSchedule",
    "World",
    "WorldState",
    "advance",
    "at_dock",
    "battery_current_a",
    "battery_voltage_v",
    "cast",
    "footprint_clearance_m",
    "laser_pose",
    "local_day_and_hour",
    "make_world",
    "object_id",
    "rasterise_segments",
    "reset_stop",
    "scan",
    "slot_uniform",
    "step",
    "warp",
]
