"""What the planner needs to know of the robot: its footprint and its motion limits.

The stack's robot description (``configs/robots/*.yaml``) is read by the node runtime;
the planner node hands the planner cores this plain copy of it, so the cores stay free
of the runtime. Frame: ``base_link``, midway between the drive wheels, x forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

__all__ = ["RobotModel"]


class _Footprint(Protocol):
    @property
    def radius_m(self) -> float: ...
    @property
    def length_m(self) -> float: ...
    @property
    def width_m(self) -> float: ...


class _Limits(Protocol):
    @property
    def max_speed_mps(self) -> float: ...
    @property
    def max_yaw_rate_radps(self) -> float: ...
    @property
    def max_accel_mps2(self) -> float: ...
    @property
    def max_decel_mps2(self) -> float: ...
    @property
    def max_yaw_accel_radps2(self) -> float: ...


@dataclass(frozen=True)
class RobotModel:
    """The base as the planner sees it; defaults are the SCITOS-G5's.

    Attributes:
        radius_m: the round footprint the controller and the costmap use.
        length_m, width_m: the rectangle SE(2) collision checks sweep (along x and y).
        max_speed_mps, max_yaw_rate_radps: velocity limits (forward m/s, |yaw rate| rad/s).
        max_accel_mps2, max_decel_mps2, max_yaw_accel_radps2: acceleration limits.
    """

    radius_m: float = 0.35
    length_m: float = 0.70
    width_m: float = 0.60
    max_speed_mps: float = 0.6
    max_yaw_rate_radps: float = 1.0
    max_accel_mps2: float = 0.5
    max_decel_mps2: float = 1.0
    max_yaw_accel_radps2: float = 1.5

    def __post_init__(self) -> None:
        for name in ("radius_m", "length_m", "width_m", "max_speed_mps", "max_yaw_rate_radps",
                     "max_accel_mps2", "max_decel_mps2", "max_yaw_accel_radps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v}")

    @classmethod
    def of(cls, footprint: _Footprint, limits: _Limits) -> RobotModel:
        """The model of a robot description's footprint and limits."""
        return cls(footprint.radius_m, footprint.length_m, footprint.width_m,
                   limits.max_speed_mps, limits.max_yaw_rate_radps, limits.max_accel_mps2,
                   limits.max_decel_mps2, limits.max_yaw_accel_radps2)
