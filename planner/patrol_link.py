"""The patrol executive on the wire: goal stamps and ids, nav/status, patrol/state.

:class:`PatrolLink` wraps :class:`~planner.patrol.PatrolExecutive` with the bookkeeping
between it and the messages, as one event-in, outputs-out step:

* **Goals.** Every goal sent, a cancel too, gets its own header stamp: the node's time
  in integer nanoseconds, bumped by one if need be. ``NavStatus.goal_id`` names a goal
  by that stamp, ``"<sec>.<nanosec>"`` with nine digits (:func:`goal_id`); status for
  any goal other than the current one is ignored.
* **A navigator that lost the goal.** A status IDLE for no goal, stamped
  ``lost_after_s`` after the current goal was sent, comes from a navigator that never
  had it or has restarted since: the goal is sent again (a fresh stamp), up to
  ``max_resends`` times, and then counts as failed (``lost``).
* **NavStatus → NavResult.** SUCCEEDED and FAILED end a goal, any other state leaves it
  active. A goal that fails for a reason of planning (:data:`PLANNING_FAILURES`; not
  ``stuck``) counts as one planning failure of the patrol.
* **The patrol map's fate.** A patrol's report waits, up to ``report_wait_s``, for the
  map server's verdict on that patrol's map (``{ns}/map/events``, matched by the map's
  stamp, which is the patrol's end) and then carries it.
* **PatrolState.** The phase as ``PatrolState.state``'s number (:data:`PHASE_STATE`),
  the patrol id (patrols reported so far, plus the one running), ``mapping``; sent on
  every change and every ``state_period_s``.

Times are seconds of the node's clock; poses ``(x_m, y_m, yaw_rad)`` in the map frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from planner.navigator import NavFailure, NavState
from planner.patrol import (
    NavOutcome,
    NavResult,
    PatrolConfig,
    PatrolExecutive,
    PatrolInput,
    PatrolOutput,
    PatrolPhase,
    PatrolReport,
)

__all__ = [
    "PHASE_STATE",
    "PLANNING_FAILURES",
    "GoalMessage",
    "MapEvent",
    "NavStatusIn",
    "PatrolLink",
    "PatrolLinkOutput",
    "PatrolStateMessage",
    "goal_id",
]

Pose2D = tuple[float, float, float]

#: ``NavStatus.failure`` values that are failures of planning.
PLANNING_FAILURES = frozenset(
    f.value
    for f in (NavFailure.START_OCCUPIED, NavFailure.GOAL_OCCUPIED, NavFailure.NO_PATH,
              NavFailure.TIMEOUT)
)
#: ``PatrolState.state`` for each phase (nodes/runtime/msgs/PatrolState.msg).
PHASE_STATE = {
    PatrolPhase.IDLE: 0,
    PatrolPhase.UNDOCKING: 1,
    PatrolPhase.PATROLLING: 2,
    PatrolPhase.RETURNING: 3,
    PatrolPhase.DOCKING: 4,
    PatrolPhase.PAUSED: 5,
}
_NS_PER_S = 1_000_000_000


def goal_id(stamp_ns: int) -> str:
    """``NavStatus.goal_id`` of a goal stamped ``stamp_ns``: ``"<sec>.<nanosec>"``."""
    return f"{stamp_ns // _NS_PER_S}.{stamp_ns % _NS_PER_S:09d}"


@dataclass(frozen=True)
class NavStatusIn:
    """The fields of a ``NavStatus`` message the patrol uses."""

    goal_id: str
    state: int
    failure: str = ""
    recoveries: int = 0
    stamp_s: float = math.nan  # the status's header stamp


@dataclass(frozen=True)
class GoalMessage:
    """A ``{ns}/goal`` to send: a goal in the map frame, or a cancel."""

    stamp_ns: int
    pose: Pose2D
    cancel: bool
    purpose: str
    straight: bool = False  # a straight move: frame ``dock``

    @property
    def goal_id(self) -> str:
        return goal_id(self.stamp_ns)


@dataclass(frozen=True)
class MapEvent:
    """One ``{ns}/map/events`` sample: the judged map's stamp and the verdict."""

    map_stamp_s: float
    accepted: bool
    score: float
    reason: str


@dataclass(frozen=True)
class PatrolStateMessage:
    patrol_id: int
    state: int
    mapping: bool


@dataclass(frozen=True)
class PatrolLinkOutput:
    executive: PatrolOutput
    goals: tuple[GoalMessage, ...]  # to send in this order (a cancel before a new goal)
    state: PatrolStateMessage | None  # to publish now
    report: PatrolReport | None  # to publish now (held until its map is judged)


class PatrolLink:
    """See the module docstring. Call :meth:`step` at any rate, from one thread."""

    def __init__(self, config: PatrolConfig, state_period_s: float = 1.0,
                 report_wait_s: float = 60.0, lost_after_s: float = 5.0,
                 max_resends: int = 3) -> None:
        self.executive = PatrolExecutive(config)
        self.state_period_s = state_period_s
        self.report_wait_s = report_wait_s
        self.lost_after_s = lost_after_s
        self.max_resends = max_resends
        self._sent: GoalMessage | None = None  # the current goal as last sent
        self._resends = 0
        #: Goals sent again to a navigator that had lost them.
        self.resent = 0
        self._held: tuple[PatrolReport, float] | None = None  # report, deadline
        self._events: list[MapEvent] = []
        self.reports = 0
        self._current: tuple[str, int] | None = None  # goal_id, the executive's goal id
        self._last_stamp_ns = -1
        self._last_state: PatrolStateMessage | None = None
        self._last_state_t = -math.inf

    def _lost(self, status: NavStatusIn | None) -> bool:
        sent = self._sent
        return (status is not None and sent is not None and status.state == NavState.IDLE
                and status.goal_id != sent.goal_id
                and status.stamp_s * _NS_PER_S >= sent.stamp_ns + self.lost_after_s * _NS_PER_S)

    def nav_result(self, status: NavStatusIn | None) -> NavResult | None:
        """The executive's view of a status; None unless it is for the current goal."""
        cur = self._current
        if cur is not None and self._lost(status) and self._resends >= self.max_resends:
            self._sent = None
            return NavResult(cur[1], NavOutcome.FAILED, 0, 0)
        if status is None or cur is None or status.goal_id != cur[0]:
            return None
        if status.state == NavState.SUCCEEDED:
            outcome = NavOutcome.SUCCEEDED
        elif status.state == NavState.FAILED:
            outcome = NavOutcome.FAILED
        else:
            outcome = NavOutcome.ACTIVE
        if outcome is not NavOutcome.ACTIVE:
            self._sent = None
        failures = int(outcome is NavOutcome.FAILED and status.failure in PLANNING_FAILURES)
        return NavResult(cur[1], outcome, int(status.recoveries), failures)

    def stamp(self, now_s: float) -> int:
        """A fresh header stamp (ns) for a goal sent at ``now_s``: later than every one
        given before, even when the clock stands still or steps back."""
        ns = int(round(now_s * 1e9)) if math.isfinite(now_s) else 0
        self._last_stamp_ns = max(ns, self._last_stamp_ns + 1)
        return self._last_stamp_ns

    def step(
        self,
        now_s: float,
        *,
        pose: Pose2D | None = None,
        battery_fraction: float | None = None,
        estop: bool = False,
        status: NavStatusIn | None = None,
        map_used: str = "",
    ) -> PatrolLinkOutput:
        lost = self._lost(status) and self._resends < self.max_resends
        out = self.executive.step(PatrolInput(now_s, pose, battery_fraction, estop,
                                              self.nav_result(status), map_used))
        if out.report is not None:
            # The previous report goes out now, whatever became of its map.
            ready = self._release(now_s, force=True)
            self._held = (out.report, now_s + self.report_wait_s)
        else:
            ready = self._release(now_s)
        goals: list[GoalMessage] = []
        if out.cancel:
            goals.append(GoalMessage(self.stamp(now_s), (0.0, 0.0, 0.0), True, "cancel"))
        if out.goal is not None:
            g = GoalMessage(self.stamp(now_s), out.goal.pose, False, out.goal.purpose,
                            out.goal.straight)
            self._current = (g.goal_id, out.goal.goal_id)
            self._sent, self._resends = g, 0
            goals.append(g)
        elif out.cancel or out.phase is PatrolPhase.IDLE:
            self._sent = None
        elif lost and self._sent is not None and self._current is not None:
            g = replace(self._sent, stamp_ns=self.stamp(now_s))
            self._current = (g.goal_id, self._current[1])
            self._sent = g
            self._resends += 1
            self.resent += 1
            goals.append(g)
        if out.report is not None:
            self.reports += 1
        state = PatrolStateMessage(self.reports + (out.phase is not PatrolPhase.IDLE),
                                   PHASE_STATE[out.phase], out.mapping_active)
        due = state != self._last_state or now_s - self._last_state_t >= self.state_period_s
        if due:
            self._last_state, self._last_state_t = state, now_s
        return PatrolLinkOutput(out, tuple(goals), state if due else None, ready)

    def on_map_event(self, event: MapEvent) -> None:
        """A verdict of the map server (any patrol's; the held report takes its own)."""
        self._events = [*self._events[-15:], event]

    def _release(self, now_s: float, force: bool = False) -> PatrolReport | None:
        if self._held is None:
            return None
        report, deadline = self._held
        mine = [e for e in self._events if abs(e.map_stamp_s - report.end_s) < 1e-3]
        if mine:
            e = mine[-1]
            report = replace(report, patrol_map_judged=True, patrol_map_accepted=e.accepted,
                             patrol_map_score=e.score, patrol_map_result=e.reason)
        elif not (force or now_s >= deadline or now_s < report.end_s):
            return None
        elif not mine:
            report = replace(report, patrol_map_result="no verdict on the patrol map "
                             f"within {self.report_wait_s:.0f} s")
        self._held = None
        return report
