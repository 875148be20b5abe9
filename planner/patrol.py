"""The patrol executive's pure logic: schedule, undock → waypoints → dock, reports.

Time is Unix seconds given by the caller (the robot's clock, or ``{ns}/clock`` in
simulation); hours of the schedule are local time, ``PatrolConfig.utc_offset_s`` east of
UTC. Poses are ``(x_m, y_m, yaw_rad)`` in the ``map`` frame.

The executive never talks to anything: :meth:`PatrolExecutive.step` takes the latest
inputs and returns what the node should do (send a goal, cancel, publish the mapping
state, publish a report).

Behaviour:

* When the schedule is due and the robot is idle: start a patrol (mapping on), move
  straight off the charger to the undock pose, visit the waypoints in order, return to
  the undock pose (the pre-dock pose) and move straight back onto the charger
  (:mod:`planner.straight`: a costmap makes the dock itself lethal). The report says
  whether docking succeeded.
* A waypoint that fails is skipped (counted in ``waypoints_missed``).
* An undock that fails (something in the way for the move's time limit) misses every
  waypoint, and the patrol ends with the straight move back onto the charger.
* Battery below ``low_battery_fraction``: the remaining waypoints are missed and the
  robot returns to the dock.
* E-stop: the current goal is cancelled and the patrol pauses; on release, the goal is
  sent again. Paused time counts in the patrol's duration but not in the average speed.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

__all__ = [
    "GoalRequest",
    "NavOutcome",
    "NavResult",
    "PatrolConfig",
    "PatrolExecutive",
    "PatrolInput",
    "PatrolOutput",
    "PatrolPhase",
    "PatrolReport",
    "PatrolSchedule",
]

Pose2D = tuple[float, float, float]
_DAY_S = 86400.0


@dataclass(frozen=True)
class PatrolSchedule:
    """When patrols start, in local time (the stack's ``utc_offset_s``, so that a schedule
    and a naive ISO time agree) on the listed weekdays (0 = Monday).

    With ``times_h`` empty, a patrol starts every ``period_s`` while the time of day is
    within ``[start_hour, end_hour)``. With ``times_h``, at each of those hours of the day
    (e.g. ``[6.5, 10, 15, 19]``): a start is due from that hour until ``grace_s`` after it,
    once (a robot busy or charging at 10:00 still patrols at 10:20, not at 10:50).
    With ``until_s`` (Unix s), no patrol starts at or after it: a run of a given length.
    """

    period_s: float = 600.0
    start_hour: float = 0.0
    end_hour: float = 24.0
    weekdays: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
    times_h: tuple[float, ...] = ()
    grace_s: float = 1800.0
    until_s: float | None = None

    def __post_init__(self) -> None:
        if self.until_s is not None and not math.isfinite(self.until_s):
            raise ValueError("until_s must be finite (or None)")
        if self.period_s <= 0:
            raise ValueError("period_s must be positive")
        if not 0.0 <= self.start_hour < self.end_hour <= 24.0:
            raise ValueError("need 0 <= start_hour < end_hour <= 24")
        if any(not 0.0 <= h < 24.0 for h in self.times_h):
            raise ValueError("times_h must lie within [0, 24)")
        if self.grace_s <= 0:
            raise ValueError("grace_s must be positive")
        if any(not 0 <= d <= 6 for d in self.weekdays):
            raise ValueError("weekdays are 0 (Monday) .. 6 (Sunday)")

    def slot(self, now_s: float, utc_offset_s: float = 0.0) -> float | None:
        """With ``times_h``: the scheduled start (Unix s) whose grace window holds
        ``now_s``, or None."""
        local = now_s + utc_offset_s
        day0 = math.floor(local / _DAY_S) * _DAY_S
        for d in (day0, day0 - _DAY_S):
            weekday = (int(d // _DAY_S) + 3) % 7  # 1970-01-01 was a Thursday
            if weekday not in self.weekdays:
                continue
            for h in sorted(self.times_h, reverse=True):
                start = d + h * 3600.0
                if start <= local < start + self.grace_s:
                    return start - utc_offset_s
        return None

    def in_hours(self, now_s: float, utc_offset_s: float = 0.0) -> bool:
        local = now_s + utc_offset_s
        hour = (local % _DAY_S) / 3600.0
        # 1970-01-01 was a Thursday (weekday 3).
        weekday = (int(local // _DAY_S) + 3) % 7
        return weekday in self.weekdays and self.start_hour <= hour < self.end_hour

    def is_due(self, now_s: float, last_start_s: float | None, utc_offset_s: float = 0.0) -> bool:
        if not math.isfinite(now_s) or (self.until_s is not None and now_s >= self.until_s):
            return False
        if self.times_h:
            slot = self.slot(now_s, utc_offset_s)
            return slot is not None and (last_start_s is None or last_start_s < slot)
        if not self.in_hours(now_s, utc_offset_s):
            return False
        return last_start_s is None or now_s - last_start_s >= self.period_s


@dataclass(frozen=True)
class PatrolConfig:
    """The routine.

    Attributes:
        waypoints: visited in order (map frame).
        dock_pose: base_link on the charger (map frame).
        undock_distance_m: the undock goal is this far ahead of the dock pose.
        schedule: when patrols start.
        utc_offset_s: the time zone of the schedule's hours, east of UTC.
        low_battery_fraction: below it the patrol goes home.
        start_battery_fraction: no patrol starts below it.
        dock_attempts: how many times the return to the pre-dock pose and the docking
            move are tried before the patrol ends undocked (a person in the way, a
            charger missed).
        dock_approach_m: the docking move starts only within this of the pre-dock pose;
            farther, the robot goes there again first.
        redock_period_s: after a patrol has ended off the charger, the way home and the
            docking move are tried again this often (s) while idle, without mapping, so
            that a robot left beside its charger (a person was in the way) charges before
            the next patrol rather than wait there for it (0: never).
    """

    waypoints: tuple[Pose2D, ...]
    dock_pose: Pose2D
    undock_distance_m: float = 0.6
    schedule: PatrolSchedule = field(default_factory=PatrolSchedule)
    utc_offset_s: float = 0.0
    low_battery_fraction: float = 0.2
    start_battery_fraction: float = 0.5
    dock_attempts: int = 3
    dock_approach_m: float = 0.5
    redock_period_s: float = 120.0

    @property
    def undock_pose(self) -> Pose2D:
        x, y, yaw = self.dock_pose
        d = self.undock_distance_m
        return (x + d * math.cos(yaw), y + d * math.sin(yaw), yaw)


class PatrolPhase(enum.Enum):
    IDLE = "idle"
    UNDOCKING = "undocking"
    PATROLLING = "patrolling"
    RETURNING = "returning"
    DOCKING = "docking"
    PAUSED = "paused"


class NavOutcome(enum.Enum):
    ACTIVE = "active"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


@dataclass(frozen=True)
class NavResult:
    """The navigator's status for one goal (from ``{ns}/nav/status``)."""

    goal_id: int
    outcome: NavOutcome
    recovery_events: int = 0
    planning_failures: int = 0


@dataclass(frozen=True)
class GoalRequest:
    goal_id: int
    pose: Pose2D
    purpose: str  # "undock", "waypoint <i>", "pre-dock", "dock"
    straight: bool = False  # a straight move (off or onto the charger), not a plan


@dataclass(frozen=True)
class PatrolInput:
    now_s: float
    pose: Pose2D | None = None
    battery_fraction: float | None = None
    estop: bool = False
    nav: NavResult | None = None
    map_used: str = ""


@dataclass(frozen=True)
class PatrolReport:
    patrol_id: int
    start_s: float
    end_s: float
    distance_m: float
    average_speed_mps: float  # distance over the time not paused
    recovery_events: int
    planning_failures: int
    waypoints_visited: int
    waypoints_missed: int
    map_used: str
    low_battery: bool
    estops: int
    docked: bool = False
    # What the map server did with this patrol's map ({ns}/map/events); unknown until then.
    patrol_map_judged: bool = False
    patrol_map_accepted: bool = False
    patrol_map_score: float = float("nan")
    patrol_map_result: str = ""


@dataclass(frozen=True)
class PatrolOutput:
    phase: PatrolPhase
    mapping_active: bool  # goes to {ns}/patrol/state: the mapper records while True
    goal: GoalRequest | None = None  # a new goal to send now
    cancel: bool = False  # cancel the current goal now
    report: PatrolReport | None = None


@dataclass
class _PatrolStats:
    patrol_id: int
    start_s: float
    map_used: str
    distance_m: float = 0.0
    paused_s: float = 0.0
    recovery_events: int = 0
    planning_failures: int = 0
    visited: int = 0
    missed: int = 0
    low_battery: bool = False
    estops: int = 0
    docked: bool = False
    dock_tries: int = 0
    # Counts per goal, so that repeated status messages for one goal aren't summed.
    per_goal: dict[int, tuple[int, int]] = field(default_factory=dict)


class PatrolExecutive:
    """See the module docstring. Call :meth:`step` at any rate (e.g. 2 Hz)."""

    def __init__(self, config: PatrolConfig) -> None:
        self.config = config
        self.phase = PatrolPhase.IDLE
        self._paused_from = PatrolPhase.IDLE
        self._paused_at = 0.0
        self._last_start: float | None = None
        self._next_goal_id = 1
        self._goal: GoalRequest | None = None
        self._wp_index = 0
        self._stats: _PatrolStats | None = None
        self._patrols = 0
        self._last_pose: Pose2D | None = None
        self._redock_at: float | None = None

    @property
    def current_goal(self) -> GoalRequest | None:
        return self._goal

    def _new_goal(self, pose: Pose2D, purpose: str, straight: bool = False) -> GoalRequest:
        g = GoalRequest(self._next_goal_id, pose, purpose, straight)
        self._next_goal_id += 1
        self._goal = g
        return g

    def _out(self, **kw: object) -> PatrolOutput:
        return PatrolOutput(
            phase=self.phase,
            mapping_active=self.phase is not PatrolPhase.IDLE,
            **kw,  # type: ignore[arg-type]
        )

    def _track(self, inp: PatrolInput) -> None:
        pose = inp.pose
        if pose is None or not all(math.isfinite(v) for v in pose):
            return
        if self._stats is not None and self._last_pose is not None:
            self._stats.distance_m += math.hypot(
                pose[0] - self._last_pose[0], pose[1] - self._last_pose[1]
            )
        self._last_pose = pose

    def _account(self, nav: NavResult) -> None:
        st = self._stats
        if st is None:
            return
        st.per_goal[nav.goal_id] = (nav.recovery_events, nav.planning_failures)
        st.recovery_events = sum(r for r, _ in st.per_goal.values())
        st.planning_failures = sum(p for _, p in st.per_goal.values())

    def _next_waypoint_or_home(self) -> GoalRequest:
        if self._wp_index < len(self.config.waypoints):
            self.phase = PatrolPhase.PATROLLING
            return self._new_goal(
                self.config.waypoints[self._wp_index], f"waypoint {self._wp_index}"
            )
        self.phase = PatrolPhase.RETURNING
        return self._new_goal(self.config.undock_pose, "pre-dock")

    def _retry_dock(self, now_s: float) -> PatrolOutput:
        """The way home or onto the charger failed: try again from the pre-dock pose,
        up to ``dock_attempts`` times, then end the patrol undocked."""
        st = self._stats
        assert st is not None
        st.dock_tries += 1
        if st.dock_tries >= self.config.dock_attempts:
            return self._finish(now_s)
        self.phase = PatrolPhase.RETURNING
        return self._out(goal=self._new_goal(self.config.undock_pose, "pre-dock"))

    def _finish(self, now_s: float) -> PatrolOutput:
        st = self._stats
        assert st is not None
        duration = max(now_s - st.start_s, 0.0)
        moving = max(duration - st.paused_s, 1e-9)
        report = PatrolReport(
            patrol_id=st.patrol_id,
            start_s=st.start_s,
            end_s=now_s,
            distance_m=st.distance_m,
            average_speed_mps=st.distance_m / moving if duration > 0 else 0.0,
            recovery_events=st.recovery_events,
            planning_failures=st.planning_failures,
            waypoints_visited=st.visited,
            waypoints_missed=st.missed,
            map_used=st.map_used,
            low_battery=st.low_battery,
            estops=st.estops,
            docked=st.docked,
        )
        self.phase = PatrolPhase.IDLE
        self._goal = None
        self._stats = None
        period = self.config.redock_period_s
        self._redock_at = now_s + period if not st.docked and period > 0 else None
        return self._out(report=report)

    def _near_pre_dock(self, pose: Pose2D | None) -> bool:
        cfg = self.config
        return pose is not None and math.hypot(
            pose[0] - cfg.undock_pose[0], pose[1] - cfg.undock_pose[1]) <= cfg.dock_approach_m

    def _home(self, inp: PatrolInput, nav: NavResult | None) -> PatrolOutput:
        """Idle off the charger: the pre-dock pose, then the docking move, every
        ``redock_period_s`` until the robot is on the charger."""
        cfg = self.config
        goal = self._goal
        if goal is not None:
            if nav is None or nav.outcome is NavOutcome.ACTIVE:
                return self._out()
            ok = nav.outcome is NavOutcome.SUCCEEDED
            if goal.purpose == "pre-dock" and (ok or self._near_pre_dock(inp.pose or self._last_pose)):
                return self._out(goal=self._new_goal(cfg.dock_pose, "dock", straight=True))
            self._goal = None
            docked = ok and goal.purpose == "dock"
            self._redock_at = None if docked else inp.now_s + cfg.redock_period_s
            return self._out()
        if self._redock_at is not None and inp.now_s >= self._redock_at:
            return self._out(goal=self._new_goal(cfg.undock_pose, "pre-dock"))
        return self._out()

    def step(self, inp: PatrolInput) -> PatrolOutput:
        self._track(inp)
        nav = inp.nav
        goal = self._goal
        if nav is not None and goal is not None and nav.goal_id == goal.goal_id:
            self._account(nav)
        else:
            nav = None  # status for an old goal: ignore

        # E-stop: pause from any active phase, resume where we were.
        if self.phase is PatrolPhase.PAUSED:
            if inp.estop:
                return self._out()
            self.phase = self._paused_from
            if self._stats is not None:
                self._stats.paused_s += max(inp.now_s - self._paused_at, 0.0)
            if goal is not None:
                return self._out(goal=self._new_goal(goal.pose, goal.purpose, goal.straight))
            return self._out()
        if inp.estop and self.phase is not PatrolPhase.IDLE:
            self._paused_from = self.phase
            self._paused_at = inp.now_s
            self.phase = PatrolPhase.PAUSED
            if self._stats is not None:
                self._stats.estops += 1
            return self._out(cancel=True)

        battery = inp.battery_fraction
        if self.phase is PatrolPhase.IDLE:
            if inp.estop:
                return self._out()
            if (battery is not None and battery < self.config.start_battery_fraction) or \
                    not self.config.schedule.is_due(inp.now_s, self._last_start,
                                                    self.config.utc_offset_s):
                return self._home(inp, nav)
            # A patrol that falls due ends a way home under way.
            homing = self._goal is not None
            self._redock_at = None
            self._last_start = inp.now_s
            self._patrols += 1
            self._stats = _PatrolStats(self._patrols, inp.now_s, inp.map_used)
            self._wp_index = 0
            self.phase = PatrolPhase.UNDOCKING
            return self._out(cancel=homing,
                             goal=self._new_goal(self.config.undock_pose, "undock",
                                                 straight=True))

        st = self._stats
        assert st is not None
        low = battery is not None and battery < self.config.low_battery_fraction
        if low and self.phase in (PatrolPhase.UNDOCKING, PatrolPhase.PATROLLING):
            st.low_battery = True
            if self.phase is PatrolPhase.PATROLLING:
                st.missed += len(self.config.waypoints) - self._wp_index
            else:
                st.missed += len(self.config.waypoints)
            self._wp_index = len(self.config.waypoints)
            self.phase = PatrolPhase.RETURNING
            return self._out(cancel=True,
                             goal=self._new_goal(self.config.undock_pose, "pre-dock"))

        if nav is None or nav.outcome is NavOutcome.ACTIVE:
            return self._out()
        ok = nav.outcome is NavOutcome.SUCCEEDED
        if self.phase is PatrolPhase.UNDOCKING:
            if not ok:
                # Could not leave the dock (something in the way): nothing else is
                # reachable either. The move may have left the contacts, so
                # the patrol ends with the move back onto the charger.
                st.missed += len(self.config.waypoints)
                self._wp_index = len(self.config.waypoints)
                self.phase = PatrolPhase.DOCKING
                return self._out(goal=self._new_goal(self.config.dock_pose, "dock",
                                                     straight=True))
            return self._out(goal=self._next_waypoint_or_home())
        if self.phase is PatrolPhase.PATROLLING:
            if ok:
                st.visited += 1
            else:
                st.missed += 1
            self._wp_index += 1
            return self._out(goal=self._next_waypoint_or_home())
        cfg = self.config
        if self.phase is PatrolPhase.RETURNING:
            if ok or self._near_pre_dock(inp.pose or self._last_pose):
                self.phase = PatrolPhase.DOCKING
                return self._out(goal=self._new_goal(cfg.dock_pose, "dock", straight=True))
            return self._retry_dock(inp.now_s)
        # DOCKING
        if ok:
            st.docked = True
            return self._finish(inp.now_s)
        return self._retry_dock(inp.now_s)
