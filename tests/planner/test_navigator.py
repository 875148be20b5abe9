"""The pure navigation sequencing: plan → follow → recover → give up, in a kinematic loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import plugins
from planner.costmap import CostmapConfig, build_costmap, raycast
from planner.global_planner import OmplPlanner, OmplPlannerConfig, seed_ompl
from planner.local import DwaController
from planner.navigator import NavFailure, Navigator, NavigatorConfig, NavInput, NavState
from planner.recovery import RecoveryAction, RecoveryConfig
from planner.robot import RobotModel
from planner.seams import Plan, PlanFailed, PlanFailure, Scan

RES = 0.1
ANGLES = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 361)
START = (1.0, 5.25, 0.0)
GOAL = (11.0, 5.25, 0.0)


def _grid(door: bool = False, split: bool = False) -> np.ndarray:
    """12 m x 6 m: a block in the middle, a short passage north (y 4.5..6), a long
    one south (y 0..1.5). ``door`` closes the north passage at x = 6; ``split`` walls
    the map in two at x = 6."""
    g = np.zeros((60, 120), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[15:45, 30:90] = 100
    if door:
        g[45:60, 60:61] = 100
    if split:
        g[:, 60:61] = 100
    return g


CM_CFG = CostmapConfig(inscribed_margin_m=0.10, inflation_radius_m=0.8)  # lethal within 0.45 m


def _costmap(**kw: bool):
    return build_costmap(_grid(**kw), RES, (0.0, 0.0, 0.0), CM_CFG)


def _nav(planner: OmplPlannerConfig | None = None, **kw: object) -> Navigator:
    """A navigator of the default plugins (OMPL, DWA) with quick settings."""
    base: dict[str, object] = {
        "recovery": RecoveryConfig(wait_s=0.5, rotate_angle_rad=1.0),
        "progress_time_allowance_s": 4.0,
        "blocked_timeout_s": 1.0,
    }
    base.update(kw)
    return plugins.make_navigator(
        NavigatorConfig(**base),  # type: ignore[arg-type]
        planner or OmplPlannerConfig(time_budget_s=0.5, refine_time_s=0.1),
    )


def _drive(nav: Navigator, world, pose, steps: int, t0: float = 0.0):
    """A kinematic unicycle following the commands; scans ray-cast in ``world``."""
    x, y, yaw = pose
    v = w = 0.0
    dt = nav.controller.control_period_s
    log = []
    for k in range(steps):
        t = t0 + k * dt
        laser = (x + 0.15 * math.cos(yaw), y + 0.15 * math.sin(yaw), yaw)
        scan = Scan(raycast(world, laser, ANGLES, 8.0), ANGLES, (0.15, 0.0, 0.0),
                    range_max_m=8.0)
        out = nav.step(NavInput(t, (x, y, yaw), (v, w), scan))
        log.append((x, y, yaw, out))
        if out.state in (NavState.SUCCEEDED, NavState.FAILED):
            break
        v, w = out.v_mps, out.w_radps
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw += w * dt
    return log


@pytest.fixture(scope="module", autouse=True)
def _seed() -> None:
    seed_ompl(5)


def test_plan_starts_and_ends_at_poses_and_is_collision_free() -> None:
    cm = _costmap()
    nav = _nav()
    nav.set_costmap(cm)
    nav.set_goal("g1", GOAL, 0.0)
    out = nav.step(NavInput(0.0, START))
    assert out.state is NavState.FOLLOWING and out.plan is not None and out.changed
    wps = out.plan.waypoints
    assert wps[0] == START and wps[-1] == GOAL
    assert OmplPlanner(costmap=cm).path_valid(np.array(wps))
    assert cm.is_free(*np.array(wps)[:, :2].T).all()
    # The short northern passage, not the long way round.
    assert min(p[1] for p in wps) > 4.0


@pytest.mark.parametrize(
    ("start", "goal", "split", "failure"),
    [
        ((6.0, 3.0, 0.0), GOAL, False, NavFailure.START_OCCUPIED),
        (START, (6.0, 3.0, 0.0), False, NavFailure.GOAL_OCCUPIED),
        (START, GOAL, True, NavFailure.NO_PATH),
    ],
)
def test_typed_failures_on_the_map_fail_at_once(start, goal, split, failure) -> None:
    nav = _nav()
    nav.set_costmap(_costmap(split=split))
    nav.set_goal("g", goal, 0.0)
    out = nav.step(NavInput(0.0, start))
    assert out.state is NavState.FAILED and out.failure == failure.value
    assert out.recoveries == 0 and nav.planning_failures == 1 and out.v_mps == 0.0


def test_timeout_goes_through_recovery_then_fails_typed() -> None:
    nav = _nav(
        planner=OmplPlannerConfig(time_budget_s=1e-6, refine_time_s=0.0, grid_fallback_s=0.0),
        recovery=RecoveryConfig(sequence=(RecoveryAction.REPLAN_WITH_SCAN,), cycles=1),
    )
    nav.set_costmap(_costmap())
    nav.set_goal("g", (11.0, 0.75, 0.0), 0.0)
    out = nav.step(NavInput(0.0, START))
    assert out.state is NavState.FAILED and out.failure == NavFailure.TIMEOUT.value
    assert out.recoveries == 1 and nav.planning_failures == 2


def test_waits_for_map_and_pose_and_cancels() -> None:
    nav = _nav()
    nav.set_goal("g", GOAL, 0.0)
    assert nav.step(NavInput(0.0, START)).message == "waiting for a map"
    nav.set_costmap(_costmap())
    assert nav.step(NavInput(0.0, None)).message == "waiting for a pose"
    assert nav.step(NavInput(0.0, (math.nan, 0.0, 0.0))).state is NavState.PLANNING
    nav.cancel()
    out = nav.step(NavInput(0.1, START))
    assert out.state is NavState.CANCELLED and (out.v_mps, out.w_radps) == (0.0, 0.0)


def test_closed_door_in_scan_stops_robot_counts_recovery_and_reroutes() -> None:
    nav = _nav()
    nav.set_costmap(_costmap())  # the map believes the north passage is open
    world = _costmap(door=True)  # ... but the door at x = 6 is closed
    nav.set_goal("door", GOAL, 0.0)
    log = _drive(nav, world, START, steps=900)
    final = log[-1][3]
    assert final.state is NavState.SUCCEEDED, final.message
    assert final.recoveries >= 1
    assert nav.recovery.counts.get(RecoveryAction.REPLAN_WITH_SCAN, 0) >= 1
    # The robot never came within its radius of the door (x = 6.0..6.1, y > 4.5).
    near = [math.hypot(max(6.0 - x, 0.0, x - 6.1), max(4.5 - y, 0.0)) for x, y, _, _ in log]
    assert min(near) >= RobotModel().radius_m
    # Stopped before the door, then the new route went round the south.
    assert any(o.v_mps == 0.0 and o.state is NavState.FOLLOWING for *_, o in log)
    assert min(y for _, y, _, _ in log) < 1.5
    assert nav.plan is not None and min(p[1] for p in nav.plan.waypoints) < 1.5


def test_a_door_shut_on_the_only_way_fails_no_path_after_one_look() -> None:
    """The map believes the way open; the laser sees it shut and there is no other:
    a replan with the scan marked in finds none, one wait (a person would have moved on)
    and a second look confirm it, and the goal fails ``no_path``, without rotating and
    backing up in front of a closed door."""
    nav = _nav()
    open_world = _grid()
    open_world[0:15, 60:61] = 100  # only the north passage remains
    nav.set_costmap(build_costmap(open_world, RES, (0.0, 0.0, 0.0), CM_CFG))
    shut = open_world.copy()
    shut[45:60, 60:61] = 100  # and its door is shut
    nav.set_goal("door", GOAL, 0.0)
    log = _drive(nav, build_costmap(shut, RES, (0.0, 0.0, 0.0), CM_CFG), START, steps=900)
    final = log[-1][3]
    assert final.state is NavState.FAILED and final.failure == NavFailure.NO_PATH.value
    assert final.recoveries == 2
    assert nav.recovery.counts == {RecoveryAction.REPLAN_WITH_SCAN: 1, RecoveryAction.WAIT: 1}


def test_a_door_predicted_shut_but_seen_open_is_driven_through_without_a_recovery() -> None:
    """The prediction shuts the only way (the map's door at x = 6), but the door stands
    open in front of the robot: the plan on what the scan sees goes through it, with no
    recovery, where the predicted map alone would fail ``no_path``."""
    only_north = _grid()
    only_north[0:15, 60:61] = 100
    shut = only_north.copy()
    shut[45:60, 60:61] = 100
    start = (4.5, 5.25, 0.0)  # 1.5 m before the door, facing it
    blind = _nav()
    blind.set_costmap(build_costmap(shut, RES, (0.0, 0.0, 0.0), CM_CFG))
    blind.set_goal("door", GOAL, 0.0)
    out = blind.step(NavInput(0.0, start))
    assert out.state is NavState.FAILED and out.failure == NavFailure.NO_PATH.value
    nav = _nav()
    nav.set_costmap(build_costmap(shut, RES, (0.0, 0.0, 0.0), CM_CFG))
    nav.set_goal("door", GOAL, 0.0)
    world = build_costmap(only_north, RES, (0.0, 0.0, 0.0), CM_CFG)
    log = _drive(nav, world, start, steps=600)
    final = log[-1][3]
    assert final.state is NavState.SUCCEEDED, final.message
    assert final.recoveries == 0 and nav.planning_failures == 1
    assert all(world.is_free(x, y) for x, y, _, _ in log)


def test_a_robot_stopped_in_a_doorway_predicted_shut_looks_before_failing() -> None:
    """Through a door the prediction shuts, seen open, the robot is stopped in the
    doorway (a bump, a cancel). On the map its centre is inside the door, so the next
    goal's first plan fails ``start_occupied``; the laser saw the door open on the way
    in (its leaf is beside and behind the robot now), and the plan on what it saw gets
    it out with no recovery."""
    only_north = _grid()
    only_north[0:15, 60:61] = 100
    shut = only_north.copy()
    shut[45:60, 60:61] = 100
    world = build_costmap(only_north, RES, (0.0, 0.0, 0.0), CM_CFG)
    nav = _nav()
    nav.set_costmap(build_costmap(shut, RES, (0.0, 0.0, 0.0), CM_CFG))
    nav.set_goal("in", GOAL, 0.0)
    log = _drive(nav, world, (4.5, 5.25, 0.0), steps=600)
    k = next(i for i, (x, *_rest) in enumerate(log) if x >= 6.05)
    x, y, yaw, _ = log[k]
    nav.cancel()
    assert not build_costmap(shut, RES, (0.0, 0.0, 0.0), CM_CFG).is_free(x, y)
    t = (k + 1) * nav.controller.control_period_s
    nav.set_goal("on", GOAL, t)
    final = _drive(nav, world, (x, y, yaw), steps=600, t0=t)[-1][3]
    assert final.state is NavState.SUCCEEDED, final.message
    assert final.recoveries == 0 and nav.planning_failures == 1
    # Without a scan to look with, the map's word stands.
    nav.set_goal("blind", GOAL, t)
    out = nav.step(NavInput(t, (x, y, yaw)))
    assert out.state is NavState.FAILED and out.failure == NavFailure.START_OCCUPIED.value


def _room_off_a_corridor() -> tuple[np.ndarray, np.ndarray]:
    """A corridor (y 4.1..5.9) and, south of it, a room (x 5.4..6.6, y 0.1..4.0) whose
    walls are flush with its door's jambs, like an office's: the prediction (first) and
    the world with the door open (second)."""
    shut = np.zeros((60, 120), dtype=np.int8)
    shut[0, :] = shut[-1, :] = shut[:, 0] = shut[:, -1] = 100
    shut[:41, :] = 100
    shut[1:40, 54:66] = 0
    open_door = shut.copy()
    open_door[40, 54:66] = 0
    return shut, open_door


@pytest.mark.parametrize("door_open", [True, False])
def test_a_doorway_seen_down_the_corridor_is_approached_and_looked_at_again(
        door_open: bool) -> None:
    """The prediction shuts the room's door. From 4.5 m down the corridor the laser sees
    the doorway at about 10 degrees: the beams past the far jamb's side end in the room's
    wall, so the look clears too little of the door for the robot to fit, and without an
    approach the goal fails ``no_path`` at once. The robot drives to the place nearest
    the goal it can reach, looks from there, and goes in through the open door; a shut
    one it sees shut, and gives up there. Neither is a recovery."""
    shut, open_door = _room_off_a_corridor()
    predicted = build_costmap(shut, RES, (0.0, 0.0, 0.0), CM_CFG)
    world = build_costmap(open_door if door_open else shut, RES, (0.0, 0.0, 0.0), CM_CFG)
    goal, start = (6.0, 2.0, -math.pi / 2), (1.0, 5.0, 0.0)
    far = _nav(approach_goal_within_m=0.0)
    far.set_costmap(predicted)
    far.set_goal("room", goal, 0.0)
    log = _drive(far, world, start, steps=10)
    assert len(log) == 1 and log[0][3].failure == NavFailure.NO_PATH.value
    nav = _nav()
    nav.set_costmap(predicted)
    nav.set_goal("room", goal, 0.0)
    log = _drive(nav, world, start, steps=900)
    final = log[-1][3]
    # The door leaves the robot's centre a 0.3 m band: the controller may leave the
    # plan's margin, but not touch a jamb.
    touch = build_costmap(open_door if door_open else shut, RES, (0.0, 0.0, 0.0),
                          CostmapConfig(inflation_radius_m=0.8))
    assert final.recoveries == 0 and all(touch.is_free(x, y) for x, y, _, _ in log)
    # On the prediction, on the look from afar, and on the look at a shut door.
    assert nav.planning_failures == (2 if door_open else 3)
    if door_open:
        assert final.state is NavState.SUCCEEDED, final.message
    else:
        assert final.state is NavState.FAILED and final.failure == NavFailure.NO_PATH.value
        x, y, _, _ = log[-1]
        assert abs(x - 6.0) < 0.6 and 4.1 < y < 5.0  # at the door, in the corridor


@pytest.mark.parametrize("memory_s", [600.0, 0.0])
def test_the_door_it_came_through_stays_open_behind_it(memory_s: float) -> None:
    """Through a door the prediction shuts, seen open, to a goal 2 m past it; the way
    back lies through the door, now in the laser's blind sector behind the robot. The
    free space the look saw on the way in, a few seconds ago, still clears it. With no
    memory the robot is shut in by its own map until it has turned to the door: it
    fails ``no_path`` where it stands unless it may drive up to the door and look."""
    only_north = _grid()
    only_north[0:15, 60:61] = 100
    shut = only_north.copy()
    shut[45:60, 60:61] = 100
    world = build_costmap(only_north, RES, (0.0, 0.0, 0.0), CM_CFG)
    for approach_m in (3.0, 0.0):
        nav = _nav(seen_memory_s=memory_s, approach_goal_within_m=approach_m)
        nav.set_costmap(build_costmap(shut, RES, (0.0, 0.0, 0.0), CM_CFG))
        nav.set_goal("in", (8.0, 5.25, 0.0), 0.0)
        log = _drive(nav, world, (4.5, 5.25, 0.0), steps=600)
        assert log[-1][3].state is NavState.SUCCEEDED, log[-1][3].message
        x, y, yaw, _ = log[-1]
        assert abs(math.remainder(yaw, 2 * math.pi)) < 0.5  # the door is behind it
        t = len(log) * nav.controller.control_period_s
        nav.set_goal("out", (4.5, 5.25, math.pi), t)
        back = _drive(nav, world, (x, y, yaw), steps=600, t0=t)
        final = back[-1][3]
        assert final.recoveries == 0
        if memory_s > 0 or approach_m > 0:
            assert final.state is NavState.SUCCEEDED, final.message
            assert all(world.is_free(x, y) for x, y, _, _ in back)
            # Remembered, the door is open on the first look; forgotten, on the second.
            assert nav.planning_failures == (1 if memory_s > 0 else 2)
        else:
            assert final.state is NavState.FAILED and final.failure == NavFailure.NO_PATH.value


def test_gives_up_as_stuck_when_nothing_helps() -> None:
    nav = _nav(recovery=RecoveryConfig(sequence=(RecoveryAction.WAIT,), cycles=1, wait_s=0.3))
    nav.set_costmap(_costmap())
    nav.set_goal("g", GOAL, 0.0)
    # The robot never moves (its wheels slip): no progress for 4 s, one wait, give up.
    x = nav.step(NavInput(0.0, START))
    assert x.state is NavState.FOLLOWING
    t, out = 0.0, x
    while out.state is not NavState.FAILED and t < 30.0:
        t += 0.1
        out = nav.step(NavInput(t, START))
    assert out.failure == NavFailure.STUCK.value and out.recoveries == 1
    assert 4.0 <= t < 10.0


def test_new_map_while_following_replans_without_counting() -> None:
    nav = _nav()
    nav.set_costmap(_costmap())
    nav.set_goal("g", GOAL, 0.0)
    first = nav.step(NavInput(0.0, START)).plan
    nav.set_costmap(_costmap(door=True))  # the new prediction has the door closed
    out = nav.step(NavInput(0.1, START))
    assert out.plan is not None and out.plan is not first and out.recoveries == 0
    assert min(p[1] for p in out.plan.waypoints) < 1.5


class StraightLine:
    """A GlobalPlanner plugin that draws a straight line (or fails as told)."""

    def __init__(self, failure: PlanFailed | None = None) -> None:
        self.failure = failure
        self.costmaps: list[object] = []
        self.times: list[float] = []

    def set_costmap(self, costmap: object) -> None:
        self.costmaps.append(costmap)

    def plan(self, start, goal, now_s: float) -> Plan | PlanFailed:
        self.times.append(now_s)
        if self.failure is not None:
            return self.failure
        n = 50
        wps = [(start[0] + (goal[0] - start[0]) * k / n, start[1] + (goal[1] - start[1]) * k / n,
                0.0) for k in range(n + 1)]
        d = math.hypot(goal[0] - start[0], goal[1] - start[1])
        return Plan(wps, d, d, 0.0, 0.0, "line")


def test_any_plugin_that_satisfies_the_seams_drives_the_navigator() -> None:
    free = build_costmap(np.zeros((40, 80), dtype=np.int8), RES)  # 8 m x 4 m, empty
    line = StraightLine()
    nav = Navigator(NavigatorConfig(), planner=line, controller=DwaController(),
                    recoveries=plugins.recoveries(RecoveryConfig(), RobotModel()))
    nav.set_costmap(free)
    nav.set_goal("g", (6.0, 2.0, 0.0), 10.0)
    log = _drive(nav, free, (1.0, 2.0, 0.0), steps=300, t0=10.0)
    assert log[-1][3].state is NavState.SUCCEEDED
    assert line.costmaps[0] is free and line.times[0] == 10.0
    failing = Navigator(NavigatorConfig(), planner=StraightLine(PlanFailed(PlanFailure.NO_PATH, "x")),
                        controller=DwaController(),
                        recoveries=plugins.recoveries(RecoveryConfig(), RobotModel()))
    failing.set_costmap(free)
    failing.set_goal("g", (6.0, 2.0, 0.0), 0.0)
    out = failing.step(NavInput(0.0, (1.0, 2.0, 0.0)))
    assert out.state is NavState.FAILED and out.failure == "no_path" and out.message == "no_path: x"


def test_a_recovery_in_the_sequence_needs_a_behaviour() -> None:
    with pytest.raises(ValueError, match="rotate"):
        Navigator(NavigatorConfig(), planner=StraightLine(), controller=DwaController(),
                  recoveries={})


def test_a_hold_extends_a_straight_moves_time_limit() -> None:
    from planner.straight import StraightMoveConfig

    nav = Navigator(NavigatorConfig(straight=StraightMoveConfig(timeout_s=5.0)),
                    planner=StraightLine(), controller=DwaController(),
                    recoveries=plugins.recoveries(RecoveryConfig(), RobotModel()))
    nav.set_costmap(build_costmap(np.zeros((40, 80), dtype=np.int8), RES))
    nav.set_goal("u", (3.0, 2.0, 0.0), 0.0, straight=True)
    assert nav.step(NavInput(0.0, (2.0, 2.0, 0.0))).state is NavState.FOLLOWING
    nav.resume_after_hold((2.0, 2.0, 0.0), 60.0, 59.0)  # held from 1 s to 60 s
    step = nav.step(NavInput(60.1, (2.05, 2.0, 0.0)))
    assert step.state is NavState.FOLLOWING and step.failure == "", step



def test_a_robot_pushed_into_the_margin_backs_out_of_it() -> None:
    """Following along the north passage, the robot is shoved to 0.35 m from the wall
    (inside the 0.45 m lethal zone, its body touching, facing the wall) and bumps it. A
    planner with no escape from the lethal zone fails ``start_occupied`` from there, on
    every replan. Backing up is blind, so it stops before the lethal zone; but a robot
    already in it backs up through it while its body clears every obstacle: it backs out,
    and the plan from there reaches the goal. Backing up to within its radius of an
    obstacle behind it, it stops first."""
    cm = _costmap()
    goal = (4.0, 5.25, 0.0)
    nav = _nav(OmplPlannerConfig(time_budget_s=0.5, refine_time_s=0.1, start_escape_m=0.0))
    nav.set_costmap(cm)
    nav.set_goal("g", goal, 0.0)
    assert nav.step(NavInput(0.0, (1.0, 5.25, 0.0))).state is NavState.FOLLOWING
    pushed = (1.5, 5.6, math.pi / 2)
    assert not cm.is_free(pushed[0], pushed[1])
    nav.resume_after_hold(pushed, 0.1, 0.0, contact=True)
    log = _drive(nav, cm, pushed, steps=900, t0=0.2)
    final = log[-1][3]
    assert final.state is NavState.SUCCEEDED, final.message
    assert nav.recovery.counts.get(RecoveryAction.BACK_UP, 0) >= 1
    out_at = next(i for i, (x, y, _, _) in enumerate(log) if cm.is_free(x, y))
    assert all(o.state is NavState.RECOVERING for *_, o in log[:out_at])
    # Never nearer the wall (its cells' centres at y = 5.95 m) than where it was pushed.
    assert max(y for _, y, _, _ in log) <= pushed[1] + 1e-9
    # Facing away from the wall, the same push puts the wall behind it: backing up
    # would touch it, so the robot does not.
    toward = (1.5, 5.6, -math.pi / 2)
    assert nav._unsafe(toward, -0.1)
    assert not nav._unsafe(pushed, -0.1) and not nav._unsafe(toward, 0.1)
