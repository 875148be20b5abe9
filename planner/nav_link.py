"""The navigator on the wire: what the planner node does with each map and each tick.

:class:`PlannerConfig` is the planner node's configuration; :func:`build` makes from it
two pure pieces, so that the node only decodes, calls them and publishes:

* :class:`MapIntake` turns each new map into a costmap and a global planner already set
  to it (work for the node's map thread, away from control). A map with the same cells
  and geometry as the last one built is skipped: the map server republishes its
  prediction.
* :class:`NavLink` runs one :class:`~planner.navigator.Navigator` step per control
  period from the latest inputs and what arrived since the last step, and says what to
  send: ``cmd_vel`` while a goal is active and ``zero_commands`` zero commands when it
  ends; each new plan; ``nav/status`` on every change (state, failure, recovery count,
  new plan, a new goal, a cancel) and every ``status_period_s``. The velocity the
  controller starts from is the odometry's when it is at most ``odom_max_age_s`` old,
  else the last command sent.

While a goal is being driven, the link holds the robot (zero velocity, a status that
says why, the navigator's clocks stopped) when the laser has gone silent, and while the
base has cut its motors (a bump or the emergency stop: :func:`motors_cut_reason`). A
robot that cannot move makes no progress whatever it does, so recoveries there only
burn the sequence: a person who walks into the robot at 12x real time stops it for a
minute of robot time until the driver resets the bump. A bump is contact with what lay
on the way, so when the motors come back the navigator starts its next recovery, once,
instead of driving on into it.

Times are seconds of the node's clock; poses ``(x_m, y_m, yaw_rad)`` in the map frame.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from planner import plugins
from planner.costmap import Costmap, CostmapConfig, build_costmap, inscribed_radius
from planner.global_planner import OmplPlannerConfig
from planner.navigator import TERMINAL, Navigator, NavigatorConfig, NavInput, NavState, NavStep
from planner.recovery import RecoveryConfig
from planner.robot import RobotModel
from planner.seams import GlobalPlanner, Scan
from planner.straight import StraightMoveConfig

__all__ = [
    "BUMPED",
    "MapIntake",
    "NavEvents",
    "NavLink",
    "NavLinkConfig",
    "NavLinkOutput",
    "PlannerConfig",
    "Prepared",
    "build",
    "motors_cut_reason",
]

Pose2D = tuple[float, float, float]


@dataclass(frozen=True)
class PlannerConfig:
    """The planner node's settings (``nodes.planner`` in a stack config). The footprint
    and the limits are the robot's (:class:`~planner.robot.RobotModel`).

    Attributes:
        costmap: :class:`~planner.costmap.CostmapConfig`; the lethal zone is the robot's
            radius plus ``inscribed_margin_m``, 0.08 m by default: what the controller
            treats as contact (0.05) plus a 5 cm cell's error (a valid cell's centre is
            within its lethal radius of a wall, its edge up to 3.5 cm nearer), so that
            plans keep a driveable distance from door frames and corners.
        global_planner: the global planner plugin and its parameters, e.g.
            ``{plugin: ompl, planner: rrtconnect, time_budget_s: 1.0}``
            (:mod:`planner.plugins`; ``plugin`` defaults to ``ompl``).
        controller: the controller plugin and its parameters, e.g.
            ``{plugin: dwa, lookahead_m: 0.5}`` (``plugin`` defaults to ``dwa``).
        recovery: the recovery sequence and the behaviours' parameters, e.g.
            ``{sequence: [replan_with_scan, rotate, back_up, wait], cycles: 2}``.
        ompl_seed: OMPL's process-wide seed, for repeatable runs.
        progress_required_movement_m, progress_time_allowance_s: stuck when the robot
            has not moved this far (m) for this long (s).
        blocked_timeout_s: stuck when the controller finds no admissible trajectory
            this long (s).
        status_period_s: republish ``nav/status`` this often (s of the node's clock).
        odom_max_age_s: an odometry velocity older than this (s) is not used; the last
            command is used instead.
        scan_max_age_s: while a goal is being followed, a robot that has had no scan
            for longer than this (s; a silent laser) is held still, and ``nav/status``
            says so, until scans come again (<= 0: never held).
    """

    costmap: CostmapConfig = field(default_factory=lambda: CostmapConfig(inscribed_margin_m=0.08))
    global_planner: plugins.GlobalPlannerConfig = field(
        default_factory=OmplPlannerConfig)
    ompl_seed: int | None = None
    controller: plugins.ControllerConfig = field(
        default_factory=lambda: plugins.ControllerConfig(safety_margin_m=0.03))
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    progress_required_movement_m: float = 0.3
    progress_time_allowance_s: float = 10.0
    blocked_timeout_s: float = 2.0
    straight: StraightMoveConfig = field(default_factory=StraightMoveConfig)
    status_period_s: float = 0.5
    odom_max_age_s: float = 0.5
    scan_max_age_s: float = 1.0


def build(config: PlannerConfig, robot: RobotModel, dock_pose: Pose2D | None = None,
          dock_tolerance_m: float = 0.1) -> tuple[NavLink, MapIntake]:
    """The link (with a navigator of the configured plugins) and the map intake;
    ``dock_pose`` (map frame) is the charger's, whose contacts end a docking move.
    Raises ValueError on a configuration the robot cannot have (an inscribed radius
    beyond the inflation radius)."""
    inscribed_radius(config.costmap, robot.radius_m)
    nav = plugins.make_navigator(
        NavigatorConfig(config.recovery, config.progress_required_movement_m,
                        config.progress_time_allowance_s, config.blocked_timeout_s,
                        straight=config.straight, robot_radius_m=robot.radius_m,
                        dock_pose=dock_pose, dock_tolerance_m=dock_tolerance_m),
        config.global_planner, config.controller, robot)
    link = NavLink(nav, NavLinkConfig(config.status_period_s, config.odom_max_age_s,
                                      scan_max_age_s=config.scan_max_age_s))
    return link, MapIntake(config.costmap, robot,
                           lambda: plugins.global_planner(config.global_planner, robot))


@dataclass(frozen=True)
class Prepared:
    """A costmap and a global planner already set to it."""

    costmap: Costmap
    planner: GlobalPlanner


class MapIntake:
    """See the module docstring. ``make_planner`` makes a fresh global planner."""

    def __init__(
        self,
        config: CostmapConfig,
        robot: RobotModel,
        make_planner: Callable[[], GlobalPlanner],
    ) -> None:
        self.config = config
        self.robot = robot
        self._make_planner = make_planner
        self._digest = b""

    def prepare(
        self, cells: npt.NDArray[np.int8], resolution_m: float, origin: Pose2D
    ) -> Prepared | None:
        """The costmap and planner for an OccupancyGrid's cells (0..100, -1 unknown), or
        None for the map already built. Raises :class:`~planner.costmap.CostmapError`
        on a map that cannot be one."""
        digest = hashlib.sha1(cells.tobytes() + repr((resolution_m, origin)).encode()).digest()
        if digest == self._digest:
            return None
        cm = build_costmap(cells, resolution_m, origin, self.config, self.robot.radius_m)
        planner = self._make_planner()
        planner.set_costmap(cm)
        self._digest = digest
        return Prepared(cm, planner)


#: :func:`motors_cut_reason` for a bump: the robot touched something.
BUMPED = "the bumper is pressed (motors cut until the base is reset)"


def motors_cut_reason(*, bumper: bool, estop_latched: bool, estop_button: bool,
                      motors_enabled: bool = True) -> str | None:
    """Why the base will not move whatever it is sent (``{ns}/base/state``'s bits), or
    None when it will."""
    if estop_button:
        return "the emergency stop button is pressed"
    if estop_latched:
        return "the emergency stop is latched"
    if bumper:
        return BUMPED
    if not motors_enabled:
        return "the motors are disabled"
    return None


@dataclass(frozen=True)
class NavLinkConfig:
    """Attributes:
    status_period_s: republish ``nav/status`` this often (s).
    odom_max_age_s: an odometry velocity older than this is not used (s).
    zero_commands: zero ``cmd_vel`` sent when a goal ends.
    scan_max_age_s: hold the robot while no scan has come for longer than this (s;
        <= 0: never).
    """

    status_period_s: float = 0.5
    odom_max_age_s: float = 0.5
    zero_commands: int = 3
    scan_max_age_s: float = 1.0


@dataclass(frozen=True)
class NavEvents:
    """What arrived since the last step: the newest goal (id and pose) or a cancel, and
    a new map's costmap and planner."""

    goal: tuple[str, Pose2D] | None = None
    cancel: bool = False
    map: Prepared | None = None
    straight: bool = False  # the goal is a straight move (onto or off the charger)


@dataclass(frozen=True)
class NavLinkOutput:
    step: NavStep
    cmd: tuple[float, float] | None  # send this (v_mps, w_radps) on cmd_vel
    publish_status: bool
    finished: bool  # the goal has just succeeded or failed


class NavLink:
    """See the module docstring. Call :meth:`step` from one thread."""

    def __init__(self, navigator: Navigator, config: NavLinkConfig | None = None) -> None:
        self.nav = navigator
        self.config = config or NavLinkConfig()
        self._last_cmd = (0.0, 0.0)
        self._zeros_left = 0
        self._last_status = -math.inf
        self._last_step: NavStep | None = None
        self._held_since: float | None = None
        self._bumped = False  # the hold under way was (or included) a bump
        # The bumper was already latched when the goal came (a docking's bump that the
        # driver has not reset yet): that contact is not one on this goal's way.
        self._bump_predates_goal = False

    def _hold(self, now_s: float, silent_s: float | None,
              motors_cut: str | None) -> NavLinkOutput | None:
        """Zero velocity and a status saying why, while the robot moves on a goal with
        no fresh scan or with its motors cut; None when it may drive."""
        limit = self.config.scan_max_age_s
        last = self._last_step
        if last is None or last.state not in (NavState.FOLLOWING, NavState.RECOVERING):
            return None
        if motors_cut is not None:
            why = motors_cut
        # A stack without a laser (silent_s None) is not held: only a laser gone silent.
        elif limit > 0 and silent_s is not None and silent_s > limit:
            why = f"no scan for {silent_s:.1f} s (laser silent)"
        else:
            return None
        entering = self._held_since is None
        if self._held_since is None:
            self._held_since = now_s
        self._bumped = self._bumped or (motors_cut == BUMPED and not self._bump_predates_goal)
        message = f"holding: {why}"
        step = replace(last, v_mps=0.0, w_radps=0.0, plan=None,
                       changed=entering or message != last.message, message=message)
        self._last_step = step
        publish = entering or now_s - self._last_status >= self.config.status_period_s
        if publish:
            self._last_status = now_s
        self._last_cmd = (0.0, 0.0)
        return NavLinkOutput(step, (0.0, 0.0), publish, False)

    def velocity(self, now_s: float, odom: tuple[float, float, float] | None) -> tuple[float, float]:
        """The measured ``(v_mps, w_radps)`` from ``odom`` = (v, w, stamp_s) if fresh,
        else the last command."""
        if odom is not None and abs(now_s - odom[2]) <= self.config.odom_max_age_s:
            return odom[0], odom[1]
        return self._last_cmd

    def step(
        self,
        now_s: float,
        pose: Pose2D | None,
        scan: Scan | None,
        odom: tuple[float, float, float] | None,
        events: NavEvents,
        docked: bool | None = None,
        scan_silent_s: float | None = None,
        motors_cut: str | None = None,
    ) -> NavLinkOutput:
        """One control step at ``now_s``; ``scan_silent_s``: how long (s) no scan has
        come (None: the stack has no laser); ``motors_cut``: why the base will not move
        now (:func:`motors_cut_reason`), None when it will."""
        nav = self.nav
        if events.map is not None:
            nav.set_costmap(events.map.costmap, events.map.planner)
        if events.cancel:
            nav.cancel()
        if motors_cut != BUMPED:
            self._bump_predates_goal = False
        if events.goal is not None:
            nav.set_goal(events.goal[0], events.goal[1], now_s, straight=events.straight)
            self._bump_predates_goal = motors_cut == BUMPED
        elif not events.cancel:
            held = self._hold(now_s, scan_silent_s, motors_cut)
            if held is not None:
                return held
        if self._held_since is not None:
            nav.resume_after_hold(pose, now_s, now_s - self._held_since, contact=self._bumped)
            self._held_since = None
            self._bumped = False
        step = nav.step(NavInput(now_s, pose, self.velocity(now_s, odom), scan, docked))
        self._last_step = step
        cmd: tuple[float, float] | None = None
        if step.state not in TERMINAL:
            cmd = (step.v_mps, step.w_radps)
            self._zeros_left = self.config.zero_commands
        elif self._zeros_left > 0:
            self._zeros_left -= 1
            cmd = (0.0, 0.0)
        if cmd is not None:
            self._last_cmd = cmd
        publish = (
            step.changed
            or events.cancel
            or events.goal is not None
            or now_s - self._last_status >= self.config.status_period_s
        )
        if publish:
            self._last_status = now_s
        finished = publish and step.changed and step.state in (NavState.SUCCEEDED, NavState.FAILED)
        return NavLinkOutput(step, cmd, publish, finished)
