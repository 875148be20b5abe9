"""Recovery behaviours as pure state machines, each event counted per goal.

The sequence (Nav2-like, and Table I's "recovery events" in Krajník et al. 2016):
add the live obstacles and replan → rotate in place → back up → wait → give up.
:class:`RecoveryManager` decides *which* recovery runs next. The navigator itself
replans with the scan; the motion recoveries are :class:`~planner.seams.Recovery`
plugins (:class:`Rotate`, :class:`BackUp`, :class:`Wait`, registered by action name in
:mod:`planner.plugins`), which turn poses and times (given by the caller, seconds) into
velocity commands in ``base_link`` (``v`` m/s, ``w`` rad/s).

A recovery counts as one event when it is started. ``GIVE_UP`` is the outcome when
the sequence is exhausted and is not itself counted as an event.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from planner.seams import BehaviourStep

__all__ = [
    "BackUp",
    "RecoveryAction",
    "RecoveryConfig",
    "RecoveryManager",
    "Rotate",
    "Wait",
]

Pose2D = tuple[float, float, float]


class RecoveryAction(enum.Enum):
    REPLAN_WITH_SCAN = "replan_with_scan"  # mark the live scan into the costmap, replan
    ROTATE = "rotate"
    BACK_UP = "back_up"
    WAIT = "wait"
    GIVE_UP = "give_up"


@dataclass(frozen=True)
class RecoveryConfig:
    """The recovery sequence and the behaviours' parameters (``recovery:`` in config).

    Attributes:
        sequence: the recoveries in the order they are tried; each motion recovery is
            the plugin registered under its name.
        cycles: how many times the whole sequence may run for one goal (progress in
            between restarts the sequence but not the count limit).
        max_events_per_goal: give up after this many recovery events.
        rotate_angle_rad, rotate_speed_radps: ``rotate`` turns this far this fast.
        backup_distance_m, backup_speed_mps: ``back_up`` reverses this far this fast.
        wait_s: ``wait`` stands still this long.
        behaviour_timeout_s: a rotate or back-up that has not finished by then fails.
    """

    sequence: tuple[RecoveryAction, ...] = (
        RecoveryAction.REPLAN_WITH_SCAN,
        RecoveryAction.ROTATE,
        RecoveryAction.BACK_UP,
        RecoveryAction.WAIT,
    )
    cycles: int = 2
    max_events_per_goal: int = 8
    rotate_angle_rad: float = 2.0 * math.pi
    rotate_speed_radps: float = 0.6
    backup_distance_m: float = 0.3
    backup_speed_mps: float = 0.1
    wait_s: float = 5.0
    behaviour_timeout_s: float = 20.0

    def __post_init__(self) -> None:
        if RecoveryAction.GIVE_UP in self.sequence:
            raise ValueError("GIVE_UP is implicit at the end of the sequence")
        if self.cycles < 1 or self.max_events_per_goal < 1:
            raise ValueError("cycles and max_events_per_goal must be >= 1")
        if self.rotate_speed_radps <= 0 or self.backup_speed_mps <= 0:
            raise ValueError("recovery speeds must be positive")


@dataclass
class RecoveryManager:
    """Which recovery to run next for the current goal, with per-goal counts."""

    config: RecoveryConfig = field(default_factory=RecoveryConfig)
    goal_id: int | None = None
    events: int = 0
    counts: dict[RecoveryAction, int] = field(default_factory=dict)
    _index: int = 0
    _cycle: int = 0

    def new_goal(self, goal_id: int) -> None:
        """Start counting for a new goal."""
        self.goal_id = goal_id
        self.events = 0
        self.counts = {}
        self._index = 0
        self._cycle = 0

    def progress_made(self) -> None:
        """The robot moved on after a recovery: the next trouble starts the sequence over."""
        if self._index:
            self._index = 0
            self._cycle += 1

    def record(self, action: RecoveryAction) -> None:
        """Count a recovery the navigator chose itself, outside the sequence."""
        self.events += 1
        self.counts[action] = self.counts.get(action, 0) + 1

    def next_action(self) -> RecoveryAction:
        """The robot is stuck (or the plan failed): the recovery to run now, counted."""
        seq = self.config.sequence
        if self._index >= len(seq):
            self._index = 0
            self._cycle += 1
        if (
            not seq
            or self._cycle >= self.config.cycles
            or (self.events >= self.config.max_events_per_goal)
        ):
            return RecoveryAction.GIVE_UP
        action = seq[self._index]
        self._index += 1
        self.events += 1
        self.counts[action] = self.counts.get(action, 0) + 1
        return action


class Rotate:
    """``rotate``: turn on the spot by ``rotate_angle_rad`` (counted from the yaw
    actually turned, so it ends when the robot has turned, however slowly)."""

    def __init__(self, config: RecoveryConfig) -> None:
        self.config = config
        self._start_t = 0.0
        self._last_yaw = 0.0
        self._turned = 0.0

    def start(self, pose: Pose2D, now_s: float) -> None:
        self._start_t = now_s
        self._last_yaw = pose[2]
        self._turned = 0.0

    def step(self, pose: Pose2D, now_s: float) -> BehaviourStep:
        cfg = self.config
        if all(math.isfinite(v) for v in pose):
            self._turned += abs(math.remainder(pose[2] - self._last_yaw, 2.0 * math.pi))
            self._last_yaw = pose[2]
        if self._turned >= cfg.rotate_angle_rad:
            return BehaviourStep(0.0, 0.0, True, True)
        if now_s - self._start_t >= cfg.behaviour_timeout_s:
            return BehaviourStep(0.0, 0.0, True, False)
        return BehaviourStep(0.0, cfg.rotate_speed_radps, False, False)


class BackUp:
    """``back_up``: reverse ``backup_distance_m``. Blind (the laser looks forward), so
    short and slow by default; the navigator also stops it before a lethal cell."""

    def __init__(self, config: RecoveryConfig) -> None:
        self.config = config
        self._start_pose: Pose2D = (0.0, 0.0, 0.0)
        self._start_t = 0.0

    def start(self, pose: Pose2D, now_s: float) -> None:
        self._start_pose = pose
        self._start_t = now_s

    def step(self, pose: Pose2D, now_s: float) -> BehaviourStep:
        cfg = self.config
        moved = (
            math.hypot(pose[0] - self._start_pose[0], pose[1] - self._start_pose[1])
            if all(math.isfinite(v) for v in pose)
            else 0.0
        )
        if moved >= cfg.backup_distance_m:
            return BehaviourStep(0.0, 0.0, True, True)
        if now_s - self._start_t >= cfg.behaviour_timeout_s:
            return BehaviourStep(0.0, 0.0, True, False)
        return BehaviourStep(-cfg.backup_speed_mps, 0.0, False, False)


class Wait:
    """``wait``: stand still for ``wait_s`` (a person may step out of the way)."""

    def __init__(self, config: RecoveryConfig) -> None:
        self.config = config
        self._start_t = 0.0

    def start(self, pose: Pose2D, now_s: float) -> None:
        self._start_t = now_s

    def step(self, pose: Pose2D, now_s: float) -> BehaviourStep:
        done = now_s - self._start_t >= self.config.wait_s
        return BehaviourStep(0.0, 0.0, done, done)
