"""The planner node's core: map intake, commands, zero commands, status cadence, velocity."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.costmap import Costmap, CostmapConfig, CostmapError
from planner.nav_link import (
    MapIntake,
    NavEvents,
    NavLink,
    NavLinkConfig,
    PlannerConfig,
    build,
    motors_cut_reason,
)
from planner.navigator import Navigator, NavigatorConfig, NavState
from planner.recovery import RecoveryAction, RecoveryConfig
from planner.robot import RobotModel
from planner.seams import ControlOutput, Plan, PlanFailed, Scan

GOAL = (3.0, 1.0, 0.0)


class Line:
    """A GlobalPlanner: start → goal."""

    def __init__(self) -> None:
        self.costmap: Costmap | None = None

    def set_costmap(self, costmap: Costmap) -> None:
        self.costmap = costmap

    def plan(self, start, goal, now_s: float) -> Plan | PlanFailed:
        return Plan([start, goal], 1.0, 1.0, 0.0, 0.0, "line")


class Creep:
    """A Controller: 0.2 m/s ahead, goal reached within 0.1 m; records the velocity it
    was given."""

    control_period_s = 0.1

    def __init__(self) -> None:
        self.velocities: list[tuple[float, float]] = []

    def compute(self, pose, velocity, plan, scan: Scan | None, costmap=None) -> ControlOutput:
        self.velocities.append(velocity)
        return ControlOutput(0.2, 0.0, False, False, math.inf, 0, 1)

    def goal_reached(self, pose, goal) -> bool:
        return math.hypot(goal[0] - pose[0], goal[1] - pose[1]) < 0.1


def _grid() -> npt.NDArray[np.int8]:
    g = np.zeros((20, 40), dtype=np.int8)
    g[0, :] = 100
    return g


def _link(status_period_s: float = 0.5,
          recovery: RecoveryConfig | None = None) -> tuple[NavLink, Creep, MapIntake]:
    creep = Creep()
    nav = Navigator(NavigatorConfig(recovery or RecoveryConfig(sequence=())), planner=Line(),
                    controller=creep, recoveries={})
    intake = MapIntake(CostmapConfig(), RobotModel(), Line)
    return NavLink(nav, NavLinkConfig(status_period_s=status_period_s)), creep, intake


def test_map_intake_prepares_a_planner_and_skips_the_same_map() -> None:
    _, _, intake = _link()
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    assert prepared is not None and prepared.planner.costmap is prepared.costmap  # type: ignore[attr-defined]
    assert prepared.costmap.inscribed_radius_m == RobotModel().radius_m
    assert intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0)) is None
    assert intake.prepare(_grid(), 0.1, (1.0, 0.0, 0.0)) is not None  # moved: a new map
    with pytest.raises(CostmapError):
        intake.prepare(_grid(), 0.0, (0.0, 0.0, 0.0))


def test_commands_then_zeros_and_status_on_change() -> None:
    link, _, intake = _link()
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    out = link.step(0.0, (1.0, 1.0, 0.0), None, None,
                    NavEvents(goal=("g", GOAL), map=prepared))
    assert out.step.state is NavState.FOLLOWING and out.step.plan is not None
    assert out.cmd == (0.0, 0.0) and out.publish_status  # planned this step
    out = link.step(0.1, (1.0, 1.0, 0.0), None, None, NavEvents())
    assert out.cmd == (0.2, 0.0) and not out.publish_status
    out = link.step(0.2, GOAL, None, None, NavEvents())
    assert out.step.state is NavState.SUCCEEDED and out.finished and out.publish_status
    # Three zero commands when the goal ends, this step's included.
    zeros = [out.cmd] + [link.step(0.3 + 0.1 * k, GOAL, None, None, NavEvents()).cmd
                         for k in range(4)]
    assert zeros == [(0.0, 0.0)] * 3 + [None] * 2


def test_cancel_is_reported_at_once() -> None:
    link, _, intake = _link(status_period_s=100.0)
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    link.step(0.0, (1.0, 1.0, 0.0), None, None, NavEvents(goal=("g", GOAL), map=prepared))
    assert not link.step(0.1, (1.0, 1.0, 0.0), None, None, NavEvents()).publish_status
    out = link.step(0.2, (1.0, 1.0, 0.0), None, None, NavEvents(cancel=True))
    assert out.publish_status and out.step.state is NavState.CANCELLED and not out.finished


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 1.5), min_size=1, max_size=30))
def test_status_every_period_while_nothing_changes(gaps: list[float]) -> None:
    link, _, _ = _link(status_period_s=0.5)
    t, last = 0.0, -math.inf
    for gap in gaps:
        t += gap
        out = link.step(t, None, None, None, NavEvents())  # idle: nothing changes
        assert out.publish_status == (t - last >= 0.5) and out.cmd is None
        if out.publish_status:
            last = t


def test_velocity_is_the_fresh_odometry_or_the_last_command() -> None:
    link, creep, intake = _link()
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    link.step(0.0, (1.0, 1.0, 0.0), None, None, NavEvents(goal=("g", GOAL), map=prepared))
    link.step(0.1, (1.0, 1.0, 0.0), None, (0.15, 0.01, 0.05), NavEvents())
    link.step(0.2, (1.0, 1.0, 0.0), None, (0.15, 0.01, -1.0), NavEvents())  # stale
    assert creep.velocities == [(0.15, 0.01), (0.2, 0.0)]


def test_build_makes_the_configured_plugins_for_the_robot() -> None:
    robot = RobotModel(radius_m=0.3, max_speed_mps=0.4)
    link, intake = build(PlannerConfig(), robot)
    assert link.nav.controller.control_period_s == 0.1
    assert link.nav.controller.robot is robot  # type: ignore[attr-defined]
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    assert prepared is not None
    assert prepared.costmap.inscribed_radius_m == pytest.approx(0.38)  # 0.3 + 0.08
    with pytest.raises(ValueError, match="inscribed radius"):
        build(PlannerConfig(costmap=CostmapConfig(inflation_radius_m=0.2)), robot)


def test_a_silent_laser_holds_the_robot_says_why_and_it_goes_on_when_scans_return() -> None:
    link, creep, intake = _link(status_period_s=100.0)
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    link.step(0.0, (1.0, 1.0, 0.0), None, None, NavEvents(goal=("g", GOAL), map=prepared),
              scan_silent_s=0.0)
    out = link.step(0.1, (1.0, 1.0, 0.0), None, None, NavEvents(), scan_silent_s=0.05)
    assert out.cmd == (0.2, 0.0)
    # Past 1 s without a scan the robot is held, the status says so at once, and the
    # controller is not asked.
    asked = len(creep.velocities)
    held = link.step(1.2, (1.1, 1.0, 0.0), None, None, NavEvents(), scan_silent_s=1.15)
    assert held.cmd == (0.0, 0.0) and held.publish_status and held.step.changed
    assert "laser silent" in held.step.message and held.step.state is NavState.FOLLOWING
    again = link.step(1.3, (1.1, 1.0, 0.0), None, None, NavEvents(), scan_silent_s=1.25)
    assert again.cmd == (0.0, 0.0) and not again.publish_status
    assert len(creep.velocities) == asked
    # A long hold is not a lack of progress: with scans back the robot drives on.
    back = link.step(60.0, (1.1, 1.0, 0.0), None, None, NavEvents(), scan_silent_s=0.05)
    assert back.cmd == (0.2, 0.0) and back.step.state is NavState.FOLLOWING
    # A cancel goes through a hold.
    link.step(62.0, (1.1, 1.0, 0.0), None, None, NavEvents(), scan_silent_s=2.0)
    out = link.step(62.1, (1.1, 1.0, 0.0), None, None, NavEvents(cancel=True), scan_silent_s=2.1)
    assert out.step.state is NavState.CANCELLED


def test_motors_cut_by_a_bump_hold_the_goal_rather_than_fail_it_as_stuck() -> None:
    """A person walked into the robot: the base cut its motors for a minute of robot
    time until the driver's reset. Not moving then is not being stuck."""
    link, creep, intake = _link(status_period_s=100.0, recovery=RecoveryConfig(
        sequence=(RecoveryAction.REPLAN_WITH_SCAN,), cycles=1))
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    pose = (1.0, 1.0, 0.0)
    link.step(0.0, pose, None, None, NavEvents(goal=("g", GOAL), map=prepared))
    bump = motors_cut_reason(bumper=True, estop_latched=False, estop_button=False)
    assert bump is not None and "bumper" in bump
    asked = len(creep.velocities)
    first = link.step(0.1, pose, None, None, NavEvents(), motors_cut=bump)
    assert first.cmd == (0.0, 0.0) and first.publish_status and "bumper" in first.step.message
    for k in range(2, 600):  # 60 s standing still, with no recovery sequence to fall back on
        out = link.step(0.1 * k, pose, None, None, NavEvents(), motors_cut=bump)
        assert out.cmd == (0.0, 0.0) and out.step.state is NavState.FOLLOWING
    assert len(creep.velocities) == asked
    # Released: a bump is contact with what lay ahead, so one recovery (counted) before
    # it drives on, not straight back into it.
    back = link.step(60.0, pose, None, None, NavEvents())
    assert back.cmd == (0.0, 0.0) and back.step.state is NavState.RECOVERING
    assert back.step.recoveries == 1
    on = link.step(60.1, pose, None, None, NavEvents())
    assert on.step.state is NavState.FOLLOWING and on.step.recoveries == 1
    assert link.step(60.2, pose, None, None, NavEvents()).cmd == (0.2, 0.0)
    # An emergency stop released is no contact: the robot drives on at once.
    estop = motors_cut_reason(bumper=False, estop_latched=True, estop_button=False)
    link.step(61.0, pose, None, None, NavEvents(), motors_cut=estop)
    after = link.step(70.0, pose, None, None, NavEvents())
    assert after.cmd == (0.2, 0.0) and after.step.recoveries == 1
    # Without the hold the same minute fails the goal (the stuck clock runs).
    link2, _, intake2 = _link()
    link2.step(0.0, pose, None, None, NavEvents(goal=("g", GOAL), map=intake2.prepare(
        _grid(), 0.1, (0.0, 0.0, 0.0))))
    states = {link2.step(0.1 * k, pose, None, None, NavEvents()).step.state for k in range(1, 600)}
    assert NavState.FAILED in states


def test_a_bump_ends_a_straight_move_for_the_caller_to_try_again() -> None:
    """Reversing onto the charger at a wrong heading, the robot met the charger's back
    without contact. A straight move looks for contact by driving on, so resumed after
    the reset it met it again at once, every minute, for good."""
    link, _, _ = _link(status_period_s=100.0)
    pose = (1.15, 9.75, 0.0)
    link.step(0.0, pose, None, None, NavEvents(goal=("dock", (0.55, 9.75, 0.0)), straight=True))
    bump = motors_cut_reason(bumper=True, estop_latched=False, estop_button=False)
    held = link.step(0.1, pose, None, None, NavEvents(), motors_cut=bump)
    assert held.cmd == (0.0, 0.0) and held.step.state is NavState.FOLLOWING
    out = link.step(60.0, pose, None, None, NavEvents())
    assert out.step.state is NavState.FAILED and out.step.failure == "stuck"
    assert "bumped" in out.step.message and out.finished


def test_a_bump_latched_before_the_goal_came_is_waited_out_not_counted() -> None:
    """Docked against the charger, the bumper was still latched from the docking when
    the next patrol's undock began: that contact is not one on the undock's way, so the
    move waits for the reset and then drives, rather than failing ``stuck`` at once."""
    link, _, _ = _link(status_period_s=100.0)
    pose = (0.55, 9.75, 0.0)
    bump = motors_cut_reason(bumper=True, estop_latched=False, estop_button=False)
    link.step(0.0, pose, None, None, NavEvents(goal=("undock", (1.15, 9.75, 0.0)),
                                               straight=True), motors_cut=bump)
    held = link.step(0.1, pose, None, None, NavEvents(), motors_cut=bump)
    assert held.cmd == (0.0, 0.0) and held.step.state is NavState.FOLLOWING
    out = link.step(60.0, pose, None, None, NavEvents())
    assert out.step.state is NavState.FOLLOWING and out.cmd is not None and out.cmd[0] > 0
    # A bump that rises on the way after that still ends the move.
    link.step(61.0, pose, None, None, NavEvents(), motors_cut=bump)
    again = link.step(120.0, pose, None, None, NavEvents())
    assert again.step.state is NavState.FAILED and "bumped" in again.step.message


def test_what_cuts_the_motors() -> None:
    assert motors_cut_reason(bumper=False, estop_latched=False, estop_button=False) is None
    assert "button" in str(motors_cut_reason(bumper=True, estop_latched=True, estop_button=True))
    assert "latched" in str(motors_cut_reason(bumper=False, estop_latched=True, estop_button=False))
    assert "disabled" in str(motors_cut_reason(bumper=False, estop_latched=False,
                                               estop_button=False, motors_enabled=False))


def test_without_a_laser_the_robot_is_never_held() -> None:
    link, _, intake = _link()
    prepared = intake.prepare(_grid(), 0.1, (0.0, 0.0, 0.0))
    link.step(0.0, (1.0, 1.0, 0.0), None, None, NavEvents(goal=("g", GOAL), map=prepared))
    assert link.step(5.0, (1.0, 1.0, 0.0), None, None, NavEvents()).cmd == (0.2, 0.0)
