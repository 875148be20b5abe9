"""The robot description: footprint, wheels, limits, laser mount, dock and odometry error,
in one file.

Every node and the simulator read the same :class:`RobotDescription` (a stack config
names the file with ``robot:``), so the footprint the planner inflates by, the laser pose
the localiser and mapper project scans with, the limits the driver clamps to and the
simulator drives within cannot disagree. Frames: ``base_link`` midway between the drive
wheels, x forward; the laser mount is the ``laser`` frame in ``base_link``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from fremen.localisation.motion import OdometryMotionConfig
from nodes.runtime.config import from_mapping, read_yaml

Pose = tuple[float, float, float]

#: The robot this stack ships for, used when a stack config names none.
DEFAULT_ROBOT_PATH = Path(__file__).resolve().parents[2] / "configs" / "robots" / "scitos_g5.yaml"


def _positive(owner: object, *names: str) -> None:
    for n in names:
        v = getattr(owner, n)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{n} must be positive and finite, got {v}")


@dataclass(frozen=True)
class Footprint:
    """A round base of ``radius_m``; ``length_m`` × ``width_m`` is the rectangle SE(2)
    collision checks sweep (along base_link x and y)."""

    radius_m: float = 0.35
    length_m: float = 0.70
    width_m: float = 0.60

    def __post_init__(self) -> None:
        _positive(self, "radius_m", "length_m", "width_m")


@dataclass(frozen=True)
class Wheels:
    """Differential drive: wheel ``track_m`` apart, of ``radius_m``."""

    track_m: float = 0.60
    radius_m: float = 0.0825

    def __post_init__(self) -> None:
        _positive(self, "track_m", "radius_m")


@dataclass(frozen=True)
class Limits:
    """Velocity and acceleration limits of the base (m/s, rad/s, m/s², rad/s²)."""

    max_speed_mps: float = 0.6
    max_reverse_speed_mps: float = 0.3
    max_yaw_rate_radps: float = 1.0
    max_accel_mps2: float = 0.5
    max_decel_mps2: float = 1.0
    max_yaw_accel_radps2: float = 1.5

    def __post_init__(self) -> None:
        _positive(self, "max_speed_mps", "max_yaw_rate_radps", "max_accel_mps2",
                  "max_decel_mps2", "max_yaw_accel_radps2")
        if not (math.isfinite(self.max_reverse_speed_mps) and self.max_reverse_speed_mps >= 0):
            raise ValueError("max_reverse_speed_mps must be >= 0")


@dataclass(frozen=True)
class LaserMount:
    """The laser: its pose in base_link (x_m, y_m, yaw_rad) and its nominal geometry
    (beams over ``fov_rad`` centred on the laser's x axis, ranges in m, period in s)."""

    mount: Pose = (0.15, 0.0, 0.0)
    frame_id: str = "laser"
    num_beams: int = 1081
    fov_rad: float = 1.5 * math.pi
    range_min_m: float = 0.06
    range_max_m: float = 10.0
    scan_period_s: float = 0.025

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.mount):
            raise ValueError("laser.mount must be finite")
        if self.num_beams < 1 or not 0 < self.fov_rad <= 2 * math.pi:
            raise ValueError("laser needs num_beams >= 1 and 0 < fov_rad <= 2 pi")
        if not 0 <= self.range_min_m < self.range_max_m:
            raise ValueError("laser needs 0 <= range_min_m < range_max_m")
        _positive(self, "scan_period_s")


@dataclass(frozen=True)
class Dock:
    """The charging station: base_link's pose on it (map frame), the straight undock
    move, and how close counts as docked."""

    pose: Pose = (0.55, 9.75, 0.0)
    undock_distance_m: float = 0.6
    tolerance_m: float = 0.1
    yaw_tolerance_rad: float = 0.2

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.pose):
            raise ValueError("dock.pose must be finite")
        _positive(self, "undock_distance_m", "tolerance_m", "yaw_tolerance_rad")


@dataclass(frozen=True)
class RobotDescription:
    """The robot: every node and the simulator read it (``configs/robots/*.yaml``).

    ``odometry`` is the wheel odometry's error as the localiser's odometry motion model
    takes it (nav2_amcl's alpha1..alpha4, variances per squared motion of each filter
    update): a property of the base, measured on it, that the localiser uses in place of
    its generic prior. None: the localiser's prior.
    """

    name: str = "scitos_g5"
    footprint: Footprint = field(default_factory=Footprint)
    wheels: Wheels = field(default_factory=Wheels)
    limits: Limits = field(default_factory=Limits)
    laser: LaserMount = field(default_factory=LaserMount)
    dock: Dock = field(default_factory=Dock)
    odometry: OdometryMotionConfig | None = None
    source: str = field(default="<defaults>", compare=False)


def load_robot(path: str | Path | None = None) -> RobotDescription:
    """Read a robot description strictly (an unknown key is an error naming the file)."""
    p = Path(path) if path is not None else DEFAULT_ROBOT_PATH
    data = read_yaml(p)
    if "source" in data:
        from nodes.runtime.config import ConfigError

        raise ConfigError(f"{p}: unknown key 'source'")
    robot = from_mapping(RobotDescription, data, str(p))
    return replace(robot, source=str(p))
