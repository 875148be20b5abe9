"""Navigation sequencing as a pure state machine: plan → follow → recover → give up.

:class:`Navigator` owns one goal at a time. The caller (the planner node) feeds it the
latest costmap (:meth:`Navigator.set_costmap`), goals (:meth:`Navigator.set_goal`,
:meth:`Navigator.cancel`) and, at the control rate, the robot's pose, velocity and scan
with the time (:meth:`Navigator.step`); each step returns the velocity command and the
status for ``{ns}/nav/status``. Nothing here talks to anything or reads a clock.

It plans, controls and recovers through the plugin seams of :mod:`planner.seams`: a
:class:`~planner.seams.GlobalPlanner`, a :class:`~planner.seams.Controller` and a
:class:`~planner.seams.Recovery` per motion recovery in the sequence, given as instances
(:mod:`planner.plugins` makes them from config by name).

Frames and units as in :mod:`planner.local`: poses ``(x_m, y_m, yaw_rad)`` in the map
frame, velocities in ``base_link``, times in seconds (any epoch; the node's clock).

Sequencing:

* **Planning** runs on the costmap from the predicted map; once the live scan has been
  put in (recovery ``REPLAN_WITH_SCAN``: the free space it sees cleared, its hits
  marked), on that costmap for the rest of the goal. A new map rebuilds the base
  costmap and, while following, replans (not a recovery; on failure the old plan is
  kept).
* **Typed failures.** A first plan that fails with ``start_occupied``, ``goal_occupied``
  or ``no_path`` on the map fails the goal at once with that failure: the map says it
  is impossible and moving about cannot change that. Before ``no_path`` or
  ``start_occupied`` the navigator plans once more on the map with the free space that
  this scan and the looks of the last ``seen_memory_s`` saw cleared (a known obstacle
  only where a beam came out of it: :func:`~planner.costmap.scan_cells`), and this
  scan's hits marked (not a recovery): a door predicted shut may be seen open, ahead of
  the robot or around it when it stands in the doorway. If that finds no way either,
  and the robot can reach a place within ``approach_goal_within_m`` of the goal, it
  drives there, facing the goal, and looks again (not a recovery either): a doorway
  seen from down a corridor shows too little of itself open. Only then does the goal
  fail. ``timeout``, and any planning failure during recovery, moves on to the next
  recovery.
* **Stuck** is no progress for ``progress_time_allowance_s`` (:class:`ProgressMonitor`)
  or the controller finding no admissible trajectory for ``blocked_timeout_s`` (e.g. a
  closed door in the scan); turning on the spot to face the path is neither. Either starts the next recovery from
  :class:`RecoveryManager` (every event counted); when the sequence is exhausted the
  goal fails with the last planning failure, or ``stuck``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from planner.costmap import Costmap, clear_cells, mark_scan, scan_cells
from planner.local import ProgressMonitor
from planner.recovery import RecoveryAction, RecoveryConfig, RecoveryManager
from planner.seams import (
    Controller,
    GlobalPlanner,
    Plan,
    PlanFailed,
    Recovery,
    Scan,
    step_time,
)
from planner.straight import StraightMove, StraightMoveConfig

__all__ = [
    "TERMINAL",
    "NavFailure",
    "NavInput",
    "NavState",
    "NavStep",
    "Navigator",
    "NavigatorConfig",
]

Pose2D = tuple[float, float, float]


class NavState(enum.IntEnum):
    """The values of ``NavStatus.state``."""

    IDLE = 0
    PLANNING = 1
    FOLLOWING = 2
    RECOVERING = 3
    SUCCEEDED = 4
    FAILED = 5
    CANCELLED = 6


TERMINAL = (NavState.IDLE, NavState.SUCCEEDED, NavState.FAILED, NavState.CANCELLED)


class NavFailure(enum.Enum):
    """The values of ``NavStatus.failure`` (empty string: none)."""

    START_OCCUPIED = "start_occupied"
    GOAL_OCCUPIED = "goal_occupied"
    NO_PATH = "no_path"
    TIMEOUT = "timeout"
    STUCK = "stuck"
    NO_CONTACT = "no_contact"


_FATAL_ON_MAP = (NavFailure.START_OCCUPIED, NavFailure.GOAL_OCCUPIED, NavFailure.NO_PATH)
#: First-plan failures on the prediction that a look with the scan may undo.
_LOOK_FIRST = (NavFailure.START_OCCUPIED, NavFailure.NO_PATH)


@dataclass(frozen=True)
class NavigatorConfig:
    """The sequencing's parameters.

    Attributes:
        recovery: the recovery sequence (and the behaviours' parameters).
        progress_required_movement_m, progress_time_allowance_s: stuck when the robot
            has not moved this far (m) for this long (s).
        blocked_timeout_s: stuck when the controller finds no admissible trajectory
            this long (s).
        max_step_s: the stuck and blocked clocks count at most this much (s) per control
            step. A longer gap is the loop stalled, not the robot: a plan that takes the
            global planner's second of wall time is 12 s of sim time at the demo's
            real-time factor, more than the progress allowance.
        backup_lookahead_m: a backing-up recovery stops when this far behind is lethal.
        straight: how a straight goal (onto or off the charger) drives.
        robot_radius_m: the base's radius, for the straight move's clearance check.
        dock_pose: the charger's pose (map frame), if the robot has one: a straight goal
            within ``dock_tolerance_m`` of it is a move onto the charger, which ends on
            the contacts' report (:mod:`planner.straight`).
        dock_tolerance_m: see ``dock_pose``.
        clear_margin_m: a look with the scan clears the cells its beams crossed up to
            this far (m) short of their hits (:func:`planner.costmap.scan_cells`).
        seen_memory_s: a look clears what the looks of this long (s) before saw free,
            over goals, unless seen occupied since: a robot in a room, its back to the
            door it came through, still knows the door open.
        approach_goal_within_m: when a first plan finds no way even on what the scan
            sees, and the robot can reach a place this near the goal (m), it drives
            there, facing the goal, and looks again before it gives up: from down a
            corridor a doorway is seen at a grazing angle, and the beams that pass the
            far jamb's side of it end in the room's wall, so they clear none of the door
            the prediction draws shut. 0: fail at once.
        approach_min_travel_m: only a place at least this far (m) from the robot is
            worth the drive.
        approach_clearance_m: the place keeps this far (m) inside the free space the
            robot's centre may use, so that the controller can stop on it.
    """

    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    progress_required_movement_m: float = 0.3
    progress_time_allowance_s: float = 10.0
    blocked_timeout_s: float = 2.0
    max_step_s: float = 1.0
    backup_lookahead_m: float = 0.1
    straight: StraightMoveConfig = field(default_factory=StraightMoveConfig)
    robot_radius_m: float = 0.35
    dock_pose: Pose2D | None = None
    dock_tolerance_m: float = 0.1
    clear_margin_m: float = 0.1
    seen_memory_s: float = 600.0
    approach_goal_within_m: float = 3.0
    approach_min_travel_m: float = 0.5
    approach_clearance_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("approach_goal_within_m", "approach_min_travel_m", "approach_clearance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0")
        if not (math.isfinite(self.clear_margin_m) and self.clear_margin_m >= 0):
            raise ValueError("clear_margin_m must be finite and >= 0")
        if not self.seen_memory_s >= 0:
            raise ValueError("seen_memory_s must be >= 0")
        if self.progress_time_allowance_s <= 0 or self.blocked_timeout_s <= 0 or \
                not self.max_step_s > 0:
            raise ValueError("progress_time_allowance_s, blocked_timeout_s and max_step_s "
                             "must be > 0")


@dataclass(frozen=True)
class NavInput:
    now_s: float
    pose: Pose2D | None
    velocity: tuple[float, float] = (0.0, 0.0)  # measured (v_mps, w_radps)
    scan: Scan | None = None
    docked: bool | None = None  # the charger's contacts, when the base reports them


@dataclass(frozen=True)
class NavStep:
    """One step's command and status."""

    v_mps: float
    w_radps: float
    state: NavState
    goal_id: str
    failure: str  # a NavFailure value, or ""
    recoveries: int  # recovery events for this goal
    message: str
    plan: Plan | None = None  # a new plan made in this step (to publish)
    changed: bool = False  # state, failure or recovery count changed in this step


class Navigator:
    """See the module docstring. Not thread-safe: call from one thread.

    Args:
        config: the sequencing's parameters.
        planner: the global planner; :meth:`set_costmap` may replace it.
        controller: the local controller.
        recoveries: the motion recovery for each action of the sequence other than
            ``replan_with_scan`` (which the navigator does itself).
    """

    def __init__(
        self,
        config: NavigatorConfig | None = None,
        *,
        planner: GlobalPlanner,
        controller: Controller,
        recoveries: Mapping[RecoveryAction, Recovery],
    ) -> None:
        self.config = cfg = config or NavigatorConfig()
        missing = {
            a for a in cfg.recovery.sequence if a is not RecoveryAction.REPLAN_WITH_SCAN
        } - set(recoveries)
        if missing:
            raise ValueError(f"no recovery behaviour for {sorted(a.value for a in missing)}")
        self.planner = planner
        self.controller = controller
        self.recoveries = dict(recoveries)
        self.recovery = RecoveryManager(cfg.recovery)
        self.progress = ProgressMonitor(
            cfg.progress_required_movement_m, cfg.progress_time_allowance_s, cfg.max_step_s
        )
        self.state = NavState.IDLE
        self.goal_id = ""
        self.goal: Pose2D | None = None
        self.failure: NavFailure | None = None
        self.message = ""
        self.plan: Plan | None = None
        self.planning_failures = 0
        self._costmap: Costmap | None = None
        self._marked: Costmap | None = None  # the map with live scans marked in
        self._replan = False
        self._in_recovery = False
        self._last_failure: NavFailure | None = None
        self._behaviour: Recovery | None = None
        self._blocked_last_s: float | None = None  # the last blocked step, None: not blocked
        self._blocked_s = 0.0  # how long blocked, at most max_step_s per step
        self._recovered_at: Pose2D | None = None
        self._goal_seq = 0
        self._straight_goal = False
        self._straight: StraightMove | None = None
        self._looked_again = False
        self._approach: Pose2D | None = None  # where the robot drives to look again
        self._approached = False
        self._recover_next = False  # a bump: start the next recovery at the next step
        # When each cell was last seen free (s; -inf: not seen, or seen occupied since),
        # over goals, on the base costmap's grid (_seen_key).
        self._seen_free_s: np.ndarray | None = None
        self._seen_key: object = None

    # -- inputs ---------------------------------------------------------------------

    @property
    def costmap(self) -> Costmap | None:
        return self._costmap

    def set_costmap(self, costmap: Costmap, planner: GlobalPlanner | None = None) -> None:
        """A new base costmap (a new predicted map). ``planner``, if given, replaces the
        global planner and has been given this costmap already (so the node can prepare
        it away from the control thread)."""
        self._costmap = costmap
        if planner is not None:
            self.planner = planner
        if self.state is NavState.FOLLOWING:
            self._replan = True

    def set_goal(self, goal_id: str, goal: Pose2D, now_s: float, straight: bool = False) -> None:
        """Start a new goal (replacing any current one). A ``straight`` goal is driven
        along the line from the robot to it, without a plan or a costmap
        (:mod:`planner.straight`): onto the charger, or off it."""
        self._goal_seq += 1
        self.recovery.new_goal(self._goal_seq)
        self.goal_id = goal_id
        self.goal = (float(goal[0]), float(goal[1]), float(goal[2]))
        self.state = NavState.PLANNING
        self.failure = None
        self.message = "planning"
        self.plan = None
        self.planning_failures = 0
        self._marked = None
        self._replan = False
        self._in_recovery = False
        self._last_failure = None
        self._behaviour = None
        self._blocked_last_s = None
        self._recovered_at = None
        self._straight_goal = straight
        self._straight = None
        self._looked_again = False
        self._approach = None
        self._approached = False
        self._recover_next = False
        if straight:
            self.state = NavState.FOLLOWING
            self.message = "straight move"

    def cancel(self) -> None:
        if self.state not in TERMINAL:
            self.state = NavState.CANCELLED
            self.message = "cancelled"
            self._behaviour = None

    # -- the step -------------------------------------------------------------------

    def step(self, inp: NavInput) -> NavStep:
        before = (self.state, self.failure, self.recovery.events)
        v, w, plan = self._step(inp)
        after = (self.state, self.failure, self.recovery.events)
        return NavStep(
            v_mps=v,
            w_radps=w,
            state=self.state,
            goal_id=self.goal_id,
            failure=self.failure.value if self.failure is not None else "",
            recoveries=self.recovery.events,
            message=self.message,
            plan=plan,
            changed=before != after or plan is not None,
        )

    def _step(self, inp: NavInput) -> tuple[float, float, Plan | None]:
        if self.state in TERMINAL or self.goal is None:
            return 0.0, 0.0, None
        pose = inp.pose
        if pose is None or not all(math.isfinite(p) for p in pose):
            self.message = "waiting for a pose"
            return 0.0, 0.0, None
        if self._straight_goal:
            if self._recover_next:
                self._recover_next = False
                self.message = "bumped on the straight move"
                self.state = NavState.FAILED
                self.failure = NavFailure.STUCK
                return 0.0, 0.0, None
            return self._drive_straight(pose, inp)
        if self._costmap is None:
            self.message = "waiting for a map"
            return 0.0, 0.0, None
        if self._recover_next:
            self._recover_next = False
            if self.state in (NavState.FOLLOWING, NavState.RECOVERING):
                self._behaviour = None
                self._last_failure = None
                return self._next_recovery(pose, inp, replan_now=False)
        if self.state is NavState.PLANNING:
            return self._plan_now(pose, inp)
        if self.state is NavState.RECOVERING:
            return self._recover(pose, inp)
        return self._follow(pose, inp)

    def _drive_straight(self, pose: Pose2D, inp: NavInput) -> tuple[float, float, Plan | None]:
        assert self.goal is not None
        if self._straight is None:
            dock = self.config.dock_pose
            onto = dock is not None and math.hypot(
                self.goal[0] - dock[0], self.goal[1] - dock[1]) <= self.config.dock_tolerance_m
            self._straight = StraightMove(self.config.straight, pose, self.goal,
                                          self.config.robot_radius_m, inp.now_s,
                                          onto_charger=onto)
        step = self._straight.step(pose, inp.now_s, inp.scan, inp.docked)
        self.message = step.message
        if step.done:
            self.state = NavState.SUCCEEDED
            return 0.0, 0.0, None
        if step.failure:
            self.state = NavState.FAILED
            self.failure = NavFailure(step.failure)
            return 0.0, 0.0, None
        return step.v_mps, step.w_radps, None

    # -- planning -------------------------------------------------------------------

    def _try_plan(self, pose: Pose2D, now_s: float, count: bool = True) -> Plan | NavFailure:
        assert self._costmap is not None and self.goal is not None
        self.planner.set_costmap(self._marked if self._marked is not None else self._costmap)
        target = self._approach if self._approach is not None else self.goal
        result = self.planner.plan(pose, target, now_s)
        if isinstance(result, PlanFailed):
            if count:
                self.planning_failures += 1
                self.message = str(result)
            return NavFailure(result.failure.value)
        return result

    def _plan_now(self, pose: Pose2D, inp: NavInput) -> tuple[float, float, Plan | None]:
        result = self._try_plan(pose, inp.now_s)
        if isinstance(result, Plan):
            self._start_following(result, pose, inp.now_s)
            return 0.0, 0.0, result
        self._last_failure = result
        if (result in _LOOK_FIRST and not self._in_recovery and self._marked is None
                and inp.scan is not None):
            # The prediction shuts every way, or puts the robot inside an obstacle, but
            # it is a prediction: a door it expects shut may stand open in front of the
            # robot, or around it when it stands in the doorway. Plan once more on what
            # the laser sees (not a recovery: nothing moves); only if that fails too is
            # the goal unreachable.
            looked = self._look_and_plan(pose, inp, "open")
            if isinstance(looked, Plan):
                return 0.0, 0.0, looked
            result = looked
            if result is NavFailure.NO_PATH and not self._approached:
                self._approached = True
                approach = self._approach_pose(pose)
                if approach is not None:
                    self._approach = approach
                    plan = self._try_plan(pose, inp.now_s, count=False)
                    if isinstance(plan, Plan):
                        self._start_following(plan, pose, inp.now_s)
                        self.message = (f"no way seen to the goal; driving {plan.length_m:.1f} m"
                                        f" to ({approach[0]:.2f}, {approach[1]:.2f}) to look")
                        return 0.0, 0.0, plan
                    self._approach = None
        if not self._in_recovery and result in _FATAL_ON_MAP:
            return self._fail(result)
        if result is NavFailure.NO_PATH and self._marked is not None:
            # No way through with what the laser sees marked in. A person in a doorway
            # moves on, so look once more after a wait; a door shut since the map was
            # predicted does not, and rotating or backing up will not open it.
            wait = self.recoveries.get(RecoveryAction.WAIT)
            if self._looked_again or wait is None:
                return self._fail(result)
            self._looked_again = True
            self.recovery.record(RecoveryAction.WAIT)
            self.state = NavState.RECOVERING
            self.message = f"recovery {self.recovery.events}: wait, the way looks shut"
            self._behaviour = wait
            wait.start(pose, inp.now_s)
            return self._recover(pose, inp)
        return self._next_recovery(pose, inp)

    def resume_after_hold(self, pose: Pose2D | None, now_s: float, held_s: float,
                          contact: bool = False) -> None:
        """The robot was held still from outside (no scan to drive on, its motors cut)
        for ``held_s`` until ``now_s``: the hold is not the robot's lack of progress, so
        the stuck clocks restart and a straight move's time limit is extended by the
        hold. ``contact``: the hold was a bump; the robot touched something on the way it
        was driving, so the next step starts the next recovery (once, counted) rather
        than driving on into it, and a straight move, which has no recoveries (onto the
        charger it looks for contact by driving on), fails ``stuck`` for its caller to
        try again from the start of its line."""
        if pose is not None:
            self.progress.reset(pose, now_s)
        self._blocked_last_s = None
        if self._straight_goal:
            if self._straight is not None:
                self._straight.held_until(now_s)
            self._recover_next = contact
        elif contact and self.state in (NavState.FOLLOWING, NavState.RECOVERING):
            self._recover_next = True

    def _start_following(self, plan: Plan, pose: Pose2D, now_s: float) -> None:
        self.plan = plan
        self.state = NavState.FOLLOWING
        self.message = f"following a {plan.length_m:.1f} m plan ({plan.planner})"
        self.progress.reset(pose, now_s)
        self._blocked_last_s = None

    def _fail(self, failure: NavFailure) -> tuple[float, float, Plan | None]:
        self.state = NavState.FAILED
        self.failure = failure
        if failure is NavFailure.STUCK or not self.message:
            self.message = f"gave up after {self.recovery.events} recoveries"
        self._behaviour = None
        return 0.0, 0.0, None

    # -- following ------------------------------------------------------------------

    def _follow(self, pose: Pose2D, inp: NavInput) -> tuple[float, float, Plan | None]:
        assert self.plan is not None and self.goal is not None
        new_plan: Plan | None = None
        if self._replan:
            self._replan = False
            # On failure the old plan stands.
            result = self._try_plan(pose, inp.now_s, count=False)
            if isinstance(result, Plan):
                self.plan = new_plan = result
                self.message = f"replanned on the new map: {result.length_m:.1f} m"
        target = self._approach if self._approach is not None else self.goal
        if self.controller.goal_reached(pose, target):
            return self._arrived(pose, inp, new_plan)
        self._note_progress(pose)
        cm = self._marked if self._marked is not None else self._costmap
        path = np.asarray(self.plan.waypoints, dtype=float)
        out = self.controller.compute(pose, inp.velocity, path, inp.scan, cm)
        if out.goal_reached:
            return self._arrived(pose, inp, new_plan)
        if out.turning_in_place:
            self._blocked_last_s = None
            self.progress.update(pose, inp.now_s)
            return out.v_mps, out.w_radps, new_plan
        if out.blocked:
            if self._blocked_last_s is None:
                self._blocked_last_s = inp.now_s
                self._blocked_s = 0.0
            else:
                self._blocked_s += step_time(inp.now_s, self._blocked_last_s,
                                             self.config.max_step_s)
                self._blocked_last_s = inp.now_s
        else:
            self._blocked_last_s = None
        stuck = self.progress.update(pose, inp.now_s)
        blocked = (
            self._blocked_last_s is not None
            and self._blocked_s >= self.config.blocked_timeout_s
        )
        if stuck or blocked:
            self.message = "blocked by an obstacle in the scan" if blocked else "no progress"
            self._last_failure = None
            v, w, plan = self._next_recovery(pose, inp, replan_now=False)
            return v, w, plan if plan is not None else new_plan
        return out.v_mps, out.w_radps, new_plan

    def _arrived(self, pose: Pose2D, inp: NavInput,
                 new_plan: Plan | None) -> tuple[float, float, Plan | None]:
        if self._approach is None:
            self.state = NavState.SUCCEEDED
            self.message = "goal reached"
            return 0.0, 0.0, new_plan
        # At the place it drove to for a closer look: plan to the goal on what the laser
        # sees from here, or give up. This look faces the doorway; waiting or turning
        # will not open a door it sees shut.
        self._approach = None
        looked = self._look_and_plan(pose, inp, "open from closer")
        if isinstance(looked, Plan):
            return 0.0, 0.0, looked
        return self._fail(looked)

    def _look_and_plan(self, pose: Pose2D, inp: NavInput, seen: str) -> Plan | NavFailure:
        """Put this scan into the map (:meth:`_mark`) and plan on it: the plan, being
        followed, or the failure (kept as the last)."""
        self._mark(pose, inp.scan, inp.now_s)
        result = self._try_plan(pose, inp.now_s)
        if isinstance(result, Plan):
            self._start_following(result, pose, inp.now_s)
            self.message += f", through what the scan sees {seen}"
            return result
        self._last_failure = result
        return result

    def _approach_pose(self, pose: Pose2D) -> Pose2D | None:
        """The place the robot can reach nearest the goal, facing the goal (map frame),
        if it is within ``approach_goal_within_m`` of the goal and at least
        ``approach_min_travel_m`` from the robot; reachable on the costmap with the scan
        marked in, through the free space of the robot's centre (4-connected), and
        ``approach_clearance_m`` inside it."""
        cfg = self.config
        cm = self._marked if self._marked is not None else self._costmap
        assert cm is not None and self.goal is not None
        if cfg.approach_goal_within_m <= 0:
            return None
        row, col, inside = cm.world_to_cell(pose[0], pose[1])
        free = cm.free
        if not (bool(inside) and free[row, col]):
            return None
        labels, _ = ndimage.label(free)
        region = labels == labels[row, col]
        cells = math.ceil(cfg.approach_clearance_m / cm.resolution_m - 1e-9)
        if cells > 0:
            region &= ndimage.binary_erosion(free, iterations=cells, border_value=0)
        rows, cols = np.nonzero(region)
        if rows.size == 0:
            return None
        xs, ys = cm.cell_to_world(rows, cols)
        gx, gy, _ = self.goal
        to_goal = np.hypot(xs - gx, ys - gy)
        k = int(np.argmin(to_goal))
        x, y = float(xs[k]), float(ys[k])
        if to_goal[k] > cfg.approach_goal_within_m or \
                math.hypot(x - pose[0], y - pose[1]) < cfg.approach_min_travel_m:
            return None
        return (x, y, math.atan2(gy - y, gx - x))

    def _note_progress(self, pose: Pose2D) -> None:
        ref = self._recovered_at
        if ref is None:
            return
        if math.hypot(pose[0] - ref[0], pose[1] - ref[1]) >= self.config.progress_required_movement_m:
            self.recovery.progress_made()
            self._recovered_at = None
            self._in_recovery = False

    # -- recovery -------------------------------------------------------------------

    def _next_recovery(
        self, pose: Pose2D, inp: NavInput, replan_now: bool = True
    ) -> tuple[float, float, Plan | None]:
        """Start the next recovery. ``replan_now=False`` (stuck while following): a
        REPLAN_WITH_SCAN marks the scan now and stays RECOVERING for this step, so that
        the state is reported; the replan runs on the next step."""
        action = self.recovery.next_action()
        self._in_recovery = True
        self._recovered_at = pose
        self._blocked_last_s = None
        if action is RecoveryAction.GIVE_UP:
            return self._fail(self._last_failure or NavFailure.STUCK)
        self.state = NavState.RECOVERING
        self.message = f"recovery {self.recovery.events}: {action.value}"
        if action is RecoveryAction.REPLAN_WITH_SCAN:
            self._mark(pose, inp.scan, inp.now_s)
            if not replan_now:
                self._behaviour = None  # _recover replans on the next step
                return 0.0, 0.0, None
            self.state = NavState.PLANNING
            return self._plan_now(pose, inp)
        self._behaviour = self.recoveries[action]
        self._behaviour.start(pose, inp.now_s)
        return self._recover(pose, inp)

    def _mark(self, pose: Pose2D, scan: Scan | None, now_s: float) -> None:
        # What the laser sees now, on the predicted map: the free space seen in the last
        # seen_memory_s cleared (the doorway the robot came in by, now behind it and out
        # of the laser's view), then this scan's hits marked. Marks are not kept from one
        # look to the next: accumulated ones would keep every place a person once stood
        # lethal.
        assert self._costmap is not None
        base = self._costmap
        if scan is None:
            self._marked = base
            return
        lx, ly, lyaw = scan.laser_pose
        c, s = math.cos(pose[2]), math.sin(pose[2])
        laser = (pose[0] + c * lx - s * ly, pose[1] + s * lx + c * ly, pose[2] + lyaw)
        beams = (scan.ranges_m, scan.angles_rad, laser, scan.range_min_m, scan.range_max_m)
        cells = scan_cells(base, *beams, margin_m=self.config.clear_margin_m)
        key = (base.shape, base.resolution_m, base.origin)
        if self._seen_free_s is None or self._seen_key != key:
            self._seen_free_s = np.full(base.shape, -np.inf)
            self._seen_key = key
        seen = self._seen_free_s
        seen[cells.free] = now_s
        seen[cells.hit] = -np.inf
        with np.errstate(invalid="ignore"):
            recent = now_s - seen <= self.config.seen_memory_s
        self._marked = mark_scan(clear_cells(base, recent), *beams).costmap

    def _unsafe(self, pose: Pose2D, v_mps: float) -> bool:
        """Backing up is blind: stop before the cell a step behind is lethal on the map
        (with the scans marked so far). A robot already inside the lethal zone (pushed
        there, or overshooting a doorway) may back up through it, as long as its body
        (``robot_radius_m``, no margin) would touch no obstacle cell a step behind."""
        if v_mps >= 0.0:
            return False
        cm = self._marked if self._marked is not None else self._costmap
        assert cm is not None
        step = max(self.config.backup_lookahead_m, cm.resolution_m)
        bx = pose[0] - step * math.cos(pose[2])
        by = pose[1] - step * math.sin(pose[2])
        if bool(cm.is_free(bx, by)):
            return False
        if bool(cm.is_free(pose[0], pose[1])):
            return True
        return _touches(cm, bx, by, self.config.robot_radius_m)

    def _recover(self, pose: Pose2D, inp: NavInput) -> tuple[float, float, Plan | None]:
        b = self._behaviour
        if b is None:
            self.state = NavState.PLANNING
            return self._plan_now(pose, inp)
        st = b.step(pose, inp.now_s)
        if not st.done and not self._unsafe(pose, st.v_mps):
            return st.v_mps, st.w_radps, None
        self._behaviour = None
        # Replan from where the behaviour left the robot, with what it sees now.
        self._mark(pose, inp.scan, inp.now_s)
        self.state = NavState.PLANNING
        return self._plan_now(pose, inp)


def _touches(cm: Costmap, x: float, y: float, radius_m: float) -> bool:
    """Whether a disc of ``radius_m`` at map-frame ``(x, y)`` covers an obstacle cell's
    centre or leaves the map."""
    res = cm.resolution_m
    gc, gr = cm.world_to_grid_f(x, y)
    h, w = cm.shape
    if min(float(gc), float(gr), w - float(gc), h - float(gr)) * res < radius_m:
        return True
    n = int(math.ceil(radius_m / res)) + 1
    r0, c0 = int(gr), int(gc)
    rr, cc = np.mgrid[max(r0 - n, 0):min(r0 + n + 1, h), max(c0 - n, 0):min(c0 + n + 1, w)]
    hit = cm.obstacle[rr, cc]
    if not hit.any():
        return False
    cx, cy = cm.cell_to_world(rr[hit], cc[hit])
    return bool((np.hypot(cx - x, cy - y) <= radius_m).any())
