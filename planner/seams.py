"""The planner's plugin seams: what the Navigator needs of a global planner, a local
controller and a recovery behaviour, and the values they exchange.

Each seam is a Protocol; the implementations are chosen by name in config through the
registries of :mod:`planner.plugins` (like Nav2's planner, controller and behaviour
plugins). Poses are ``(x_m, y_m, yaw_rad)`` in the ``map`` frame (REP-103); velocities
are in ``base_link`` (``v`` forward m/s, ``w`` yaw rate rad/s); times are seconds of the
node's clock (any epoch).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from planner.costmap import Costmap

__all__ = [
    "BehaviourStep",
    "ControlOutput",
    "Controller",
    "GlobalPlanner",
    "Plan",
    "PlanFailed",
    "PlanFailure",
    "Pose2D",
    "Recovery",
    "Scan",
    "step_time",
]

Pose2D = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]


# -- global planning ----------------------------------------------------------------


class PlanFailure(enum.Enum):
    """Why a plan could not be made (reported in ``{ns}/nav/status``)."""

    START_OCCUPIED = "start_occupied"  # also: off the map, or not finite
    GOAL_OCCUPIED = "goal_occupied"
    NO_PATH = "no_path"  # proved: start and goal lie in different free regions
    TIMEOUT = "timeout"  # no exact solution within the time budget


@dataclass(frozen=True)
class PlanFailed:
    """A typed planning failure and what it was about (for ``NavStatus.message``)."""

    failure: PlanFailure
    detail: str = ""

    def __str__(self) -> str:
        return f"{self.failure.value}: {self.detail}" if self.detail else self.failure.value


@dataclass(frozen=True)
class Plan:
    """A planned path: waypoints ``(x_m, y_m, yaw_rad)`` in the map frame, start first."""

    waypoints: list[Pose2D]
    length_m: float
    cost: float  # the planner's objective for the final path, in metres-equivalent
    time_to_first_solution_s: float
    planning_time_s: float  # search + refinement + post-processing
    planner: str


class GlobalPlanner(Protocol):
    """Plans on the costmap it was last given. Not thread-safe: one call at a time."""

    def set_costmap(self, costmap: Costmap) -> None:
        """Plan on ``costmap`` from now on (cheap when it is already the current one)."""

    def plan(self, start: Pose2D, goal: Pose2D, now_s: float) -> Plan | PlanFailed:
        """A path from ``start`` to ``goal``, or why there is none. ``now_s`` is the
        node's clock, for planners whose costs depend on the time."""


# -- local control ------------------------------------------------------------------


@dataclass(frozen=True)
class Scan:
    """A laser scan: beams in the laser frame and the laser's pose in ``base_link``."""

    ranges_m: FloatArray
    angles_rad: FloatArray
    laser_pose: Pose2D = (0.0, 0.0, 0.0)
    range_min_m: float = 0.05
    range_max_m: float = 30.0


@dataclass(frozen=True)
class ControlOutput:
    """One controller step's command and diagnostics."""

    v_mps: float
    w_radps: float
    blocked: bool  # no admissible trajectory that moves forward
    goal_reached: bool
    clearance_m: float  # nearest scan hit from base_link's origin (inf if none)
    dropped_beams: int  # NaN / out-of-range / outside the local grid
    admissible: int  # number of admissible samples
    # Turning on the spot to face the path (after a replan, say): neither blocked nor
    # a lack of progress.
    turning_in_place: bool = False


class Controller(Protocol):
    """Follows a plan and avoids what the live scan shows, one step per control period."""

    @property
    def control_period_s(self) -> float:
        """How often :meth:`compute` is meant to run (s of the node's clock)."""

    def compute(
        self,
        pose: Pose2D,
        velocity: tuple[float, float],
        plan: npt.ArrayLike,
        scan: Scan | None,
        costmap: Costmap | None = None,
    ) -> ControlOutput:
        """The command for this step from the map-frame ``pose``, the measured
        ``(v_mps, w_radps)``, the plan's (N, 2|3) map-frame waypoints and the scan."""

    def goal_reached(self, pose: Pose2D, goal: Pose2D) -> bool:
        """Whether ``pose`` is at ``goal`` within the controller's tolerances."""


# -- recovery -----------------------------------------------------------------------


@dataclass(frozen=True)
class BehaviourStep:
    """A recovery behaviour's command for this control step."""

    v_mps: float
    w_radps: float
    done: bool
    succeeded: bool


class Recovery(Protocol):
    """A motion recovery (rotate, back up, wait): commands from poses and times."""

    def start(self, pose: Pose2D, now_s: float) -> None:
        """Begin at ``pose`` (map frame) at ``now_s``."""

    def step(self, pose: Pose2D, now_s: float) -> BehaviourStep:
        """The command for this control step; ``done`` once finished or timed out."""


def step_time(now_s: float, last_s: float, max_step_s: float) -> float:
    """The time (s) a control step counts since the previous one: ``now_s - last_s``,
    at least 0 (a clock that steps back) and at most ``max_step_s``. A longer gap is the
    loop stalled or the clock jumping (a slow plan at a simulator's real-time factor, a
    warp), not time the robot spent on its task; the stuck and time-limit clocks of the
    navigator and the straight move count steps this way."""
    return min(max(now_s - last_s, 0.0), max_step_s)
