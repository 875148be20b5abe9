"""World files (``configs/office.yaml``): YAML into the simulator's typed world, strictly.

A world file describes the simulated building (walls, furniture, doors, chairs, people
and their schedules) and, under ``sim:``, what only the simulator needs: the physics
step, bumper latching, the odometry noise and battery models and the laser's range
noise. The robot's limits, footprint and laser geometry come from the robot description
(:mod:`nodes.runtime.robot`), never from the world file; :func:`sim_config` combines the
two. Reading goes through :func:`nodes.runtime.config.from_mapping`, so an unknown key or a
bad value is an error naming the file and the key path; ``world.start`` is read by
:func:`nodes.runtime.timebase.parse_time` (a naive time is in ``world.utc_offset_s``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path
from typing import Literal

from drivers.sim.physics import BaseConfig, BatteryConfig, DiffDriveConfig, OdometryNoise
from drivers.sim.raycast import LaserConfig, Pose2D
from drivers.sim.schedule import (
    DAY_NAMES,
    BinarySchedule,
    ChoiceSchedule,
    OpenProbability,
    WalkSchedule,
)
from drivers.sim.world import (
    Chair,
    Cupboard,
    Door,
    Person,
    Room,
    SimConfig,
    World,
    make_world,
    path_length_m,
)
from nodes.runtime.config import ConfigError, from_mapping, read_yaml
from nodes.runtime.robot import RobotDescription, load_robot
from nodes.runtime.timebase import TimeFormatError, parse_time

__all__ = [
    "DEFAULT_WORLD_PATH",
    "SimSection",
    "WorldFile",
    "default_world_path",
    "load_sim_config",
    "load_world",
    "read_world_file",
    "sim_config",
]

#: The simulated office shipped with the stack.
DEFAULT_WORLD_PATH = Path(__file__).resolve().parents[2] / "configs" / "office.yaml"

Rect = tuple[float, float, float, float]
XY = tuple[float, float]
Steps = tuple[tuple[float, float], ...]


def default_world_path() -> Path:
    """``configs/office.yaml`` in the source tree."""
    return DEFAULT_WORLD_PATH


# --------------------------------------------------------------------------- schema


@dataclass(frozen=True)
class WorldSpec:
    """``world:``: ``start`` is ISO 8601 or Unix s; naive means ``utc_offset_s``."""

    name: str
    start: str | float
    bounds_m: Rect
    utc_offset_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed}")


@dataclass(frozen=True)
class DockSpec:
    pose: tuple[float, float, float]


@dataclass(frozen=True)
class ProfileSpec:
    """Step changes ``[hour, p]`` over local time; ``weekday`` is Mon-Fri, ``weekend``
    Sat-Sun (default: ``weekday``), and a named day overrides that day."""

    weekday: Steps
    weekend: Steps | None = None
    mon: Steps | None = None
    tue: Steps | None = None
    wed: Steps | None = None
    thu: Steps | None = None
    fri: Steps | None = None
    sat: Steps | None = None
    sun: Steps | None = None


@dataclass(frozen=True)
class RoomSpec:
    name: str
    rect_m: Rect


@dataclass(frozen=True)
class BoxSpec:
    name: str
    rect_m: Rect


@dataclass(frozen=True)
class CupboardSpec:
    name: str
    rect_m: Rect
    front: Literal["north", "south", "east", "west"]


@dataclass(frozen=True)
class CupboardsSpec:
    profile: str
    items: tuple[CupboardSpec, ...]
    slot_s: float = 1200.0


@dataclass(frozen=True)
class DoorSpec:
    name: str
    closed_m: Rect
    profile: str
    open_m: Rect | None = None
    slot_s: float = 900.0


@dataclass(frozen=True)
class ChairSpec:
    name: str
    positions_m: tuple[XY, ...]
    profile: str
    size_m: float = 0.5
    slot_s: float = 1800.0


@dataclass(frozen=True)
class PersonSpec:
    name: str
    paths_m: tuple[tuple[XY, ...], ...]
    profile: str
    radius_m: float = 0.25
    speed_mps: float = 1.0
    slot_s: float = 1800.0


@dataclass(frozen=True)
class BatterySpec:
    """The battery model (see :class:`drivers.sim.physics.BatteryConfig`); the dock
    tolerances are the robot description's."""

    capacity_wh: float = 1440.0
    idle_power_w: float = 40.0
    drive_power_w: float = 60.0
    charge_power_w: float = 300.0
    voltage_empty_v: float = 23.0
    voltage_full_v: float = 28.8

    def __post_init__(self) -> None:
        BatteryConfig(**dataclasses.asdict(self))  # its checks


@dataclass(frozen=True)
class SimSection:
    """``sim:``, what only the simulator needs.

    Attributes:
        step_s: the physics step, s.
        bumper_latches: a bumper contact holds the motors stopped until a reset.
        odometry: the wheel-odometry error model.
        battery: the battery and charger model.
        laser_noise_sigma_m: standard deviation of the simulated range noise, m.
    """

    step_s: float = 0.02
    bumper_latches: bool = True
    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    battery: BatterySpec = field(default_factory=BatterySpec)
    laser_noise_sigma_m: float = 0.01

    def __post_init__(self) -> None:
        if not self.step_s > 0:
            raise ValueError("step_s must be positive")
        if not self.laser_noise_sigma_m >= 0:
            raise ValueError("laser_noise_sigma_m must be non-negative")


@dataclass(frozen=True)
class WorldFileSpec:
    world: WorldSpec
    dock: DockSpec
    profiles: dict[str, ProfileSpec]
    walls: tuple[Rect, ...]
    rooms: tuple[RoomSpec, ...] = ()
    boxes: tuple[BoxSpec, ...] = ()
    cupboards: CupboardsSpec | None = None
    doors: tuple[DoorSpec, ...] = ()
    chairs: tuple[ChairSpec, ...] = ()
    people: tuple[PersonSpec, ...] = ()
    sim: SimSection = field(default_factory=SimSection)


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class WorldFile:
    """A world file, read: the world and the simulator's parameters."""

    world: World
    sim: SimSection
    source: str


def read_world_file(path: str | Path | None = None) -> WorldFile:
    """Read a world file strictly (default: :data:`DEFAULT_WORLD_PATH`)."""
    p = Path(path) if path is not None else DEFAULT_WORLD_PATH
    source = str(p)
    data = read_yaml(p)
    for key in ("robot", "laser"):
        if key in data:
            raise ConfigError(
                f"{source}: unknown key '{key}': the robot's limits, footprint and laser "
                "come from the robot description (configs/robots/*.yaml); the world file's "
                "'sim' section holds the simulation-only parameters")
    spec = from_mapping(WorldFileSpec, data, source)
    return WorldFile(_build(spec, source), spec.sim, source)


def load_world(path: str | Path | None = None) -> World:
    """Only the world of a world file (see :func:`read_world_file`)."""
    return read_world_file(path).world


def load_sim_config(
    path: str | Path | None = None, robot: RobotDescription | None = None
) -> SimConfig:
    """The simulator's world, base and laser: a world file with a robot description
    (default: the stack's shipped robot)."""
    wf = read_world_file(path)
    return sim_config(wf.world, wf.sim, robot if robot is not None else load_robot())


def sim_config(world: World, sim: SimSection, robot: RobotDescription) -> SimConfig:
    """The simulator's base and laser models: limits, footprint, dock tolerances and laser
    geometry from ``robot``, the rest from the world file's ``sim`` section."""
    lim, las = robot.limits, robot.laser
    drive = DiffDriveConfig(
        max_speed_mps=lim.max_speed_mps,
        max_reverse_speed_mps=lim.max_reverse_speed_mps,
        max_yaw_rate_radps=lim.max_yaw_rate_radps,
        max_accel_mps2=lim.max_accel_mps2,
        max_decel_mps2=lim.max_decel_mps2,
        max_yaw_accel_radps2=lim.max_yaw_accel_radps2,
        radius_m=robot.footprint.radius_m,
        step_s=sim.step_s,
        bumper_latches=sim.bumper_latches,
    )
    battery = BatteryConfig(
        **dataclasses.asdict(sim.battery),
        dock_tolerance_m=robot.dock.tolerance_m,
        dock_yaw_tolerance_rad=robot.dock.yaw_tolerance_rad,
    )
    laser = LaserConfig(
        num_beams=las.num_beams,
        fov_rad=las.fov_rad,
        range_min_m=las.range_min_m,
        range_max_m=las.range_max_m,
        noise_sigma_m=sim.laser_noise_sigma_m,
        scan_period_s=las.scan_period_s,
        mount_x_m=las.mount[0],
        mount_y_m=las.mount[1],
        mount_yaw_rad=las.mount[2],
    )
    return SimConfig(world=world, base=BaseConfig(drive, sim.odometry, battery), laser=laser)


# --------------------------------------------------------------------------- building


def _start_s(value: str | float, utc_offset_s: float, source: str) -> float:
    where = f"{source}: world.start"
    try:
        t = parse_time(value, utc_offset_s)
    except TimeFormatError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    if isinstance(value, str):
        try:
            offset = datetime.fromisoformat(value.strip()).utcoffset()
        except ValueError:
            offset = None  # Unix seconds as text
        if offset is not None and offset != timedelta(seconds=utc_offset_s):
            raise ConfigError(
                f"{where}: the offset of {value!r} disagrees with world.utc_offset_s = "
                f"{utc_offset_s}")
    return t


def _build(spec: WorldFileSpec, source: str) -> World:
    def error(where: str, msg: str) -> ConfigError:
        return ConfigError(f"{source}: {where}: {msg}")

    profiles: dict[str, OpenProbability] = {}
    for pname, prof in spec.profiles.items():
        days = {d: getattr(prof, d) for d in DAY_NAMES if getattr(prof, d) is not None}
        try:
            profiles[pname] = OpenProbability.from_steps(
                prof.weekday, prof.weekend, days, where=f"profiles.{pname}")
        except ValueError as exc:
            raise ConfigError(f"{source}: {exc}") from None

    def profile(name: str, where: str) -> OpenProbability:
        if name not in profiles:
            raise error(where, f"unknown profile {name!r} (defined: {', '.join(sorted(profiles))})")
        return profiles[name]

    names: set[str] = set()

    def claim(name: str, where: str) -> str:
        if not name:
            raise error(where, "expected a non-empty name")
        if name in names:
            raise error(where, f"duplicate object name {name!r}")
        names.add(name)
        return name

    for i, b in enumerate(spec.boxes):
        claim(b.name, f"boxes[{i}].name")

    cupboards: list[tuple[Cupboard, BinarySchedule]] = []
    if spec.cupboards is not None:
        c = spec.cupboards
        prob = profile(c.profile, "cupboards.profile")
        try:
            sched = BinarySchedule(prob, c.slot_s)
        except ValueError as exc:
            raise error("cupboards", str(exc)) from None
        for i, item in enumerate(c.items):
            name = claim(item.name, f"cupboards.items[{i}].name")
            cupboards.append((Cupboard(name, item.rect_m, item.front), sched))

    doors: list[Door] = []
    for i, d in enumerate(spec.doors):
        where = f"doors[{i}]"
        name = claim(d.name, f"{where}.name")
        prob = profile(d.profile, f"{where}.profile")
        try:
            sched = BinarySchedule(prob, d.slot_s)
        except ValueError as exc:
            raise error(where, str(exc)) from None
        doors.append(Door(name, d.closed_m, d.open_m, sched))

    chairs: list[Chair] = []
    for i, ch in enumerate(spec.chairs):
        where = f"chairs[{i}]"
        name = claim(ch.name, f"{where}.name")
        if not ch.positions_m:
            raise error(f"{where}.positions_m", "needs at least one position")
        prob = profile(ch.profile, f"{where}.profile")
        try:
            choice = ChoiceSchedule(prob, len(ch.positions_m), ch.slot_s)
        except ValueError as exc:
            raise error(where, str(exc)) from None
        chairs.append(Chair(name, ch.positions_m, ch.size_m, choice))

    people: list[Person] = []
    for i, pe in enumerate(spec.people):
        where = f"people[{i}]"
        name = claim(pe.name, f"{where}.name")
        if not pe.paths_m:
            raise error(f"{where}.paths_m", "needs at least one path")
        for j, path in enumerate(pe.paths_m):
            if len(path) < 2:
                raise error(f"{where}.paths_m[{j}]", "a path needs at least two points")
        prob = profile(pe.profile, f"{where}.profile")
        try:
            walks = WalkSchedule(prob, tuple(path_length_m(p) for p in pe.paths_m),
                                 pe.speed_mps, pe.slot_s)
        except ValueError as exc:
            raise error(where, str(exc)) from None
        people.append(Person(name, pe.radius_m, pe.paths_m, walks))

    w = spec.world
    start_s = _start_s(w.start, w.utc_offset_s, source)
    try:
        return make_world(
            name=w.name,
            start_time_s=start_s,
            utc_offset_s=w.utc_offset_s,
            seed=w.seed,
            bounds_m=w.bounds_m,
            dock=Pose2D(*spec.dock.pose),
            walls=spec.walls,
            rooms=[Room(r.name, r.rect_m) for r in spec.rooms],
            boxes=[b.rect_m for b in spec.boxes],
            cupboards=cupboards,
            doors=doors,
            chairs=chairs,
            people=people,
        )
    except ValueError as exc:
        raise ConfigError(f"{source}: {exc}") from None
