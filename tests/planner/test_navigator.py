"""The pure navigation sequencing: plan → follow → recover → give up, in a kinematic loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.costmap import CostmapConfig, build_costmap, raycast
from planner.global_planner import GlobalPlanner, GlobalPlannerConfig, seed_ompl
from planner.local import Scan
from planner.navigator import NavFailure, Navigator, NavigatorConfig, NavInput, NavState
from planner.recovery import RecoveryAction, RecoveryConfig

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


CM_CFG = CostmapConfig(inscribed_radius_m=0.45, circumscribed_radius_m=0.5, inflation_radius_m=0.8)


def _costmap(**kw: bool):
    return build_costmap(_grid(**kw), RES, (0.0, 0.0, 0.0), CM_CFG)


def _config(**kw: object) -> NavigatorConfig:
    base: dict[str, object] = {
        "planner": GlobalPlannerConfig(time_budget_s=0.5, refine_time_s=0.1),
        "recovery": RecoveryConfig(wait_s=0.5, rotate_angle_rad=1.0),
        "progress_time_allowance_s": 4.0,
        "blocked_timeout_s": 1.0,
    }
    base.update(kw)
    return NavigatorConfig(**base)  # type: ignore[arg-type]


def _drive(nav: Navigator, world, pose, steps: int, t0: float = 0.0):
    """A kinematic unicycle following the commands; scans ray-cast in ``world``."""
    x, y, yaw = pose
    v = w = 0.0
    dt = nav.config.controller.control_period_s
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
    nav = Navigator(_config())
    nav.set_costmap(cm)
    nav.set_goal("g1", GOAL, 0.0)
    out = nav.step(NavInput(0.0, START))
    assert out.state is NavState.FOLLOWING and out.plan is not None and out.changed
    wps = out.plan.waypoints
    assert wps[0] == START and wps[-1] == GOAL
    assert GlobalPlanner(cm).path_valid(np.array(wps))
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
    nav = Navigator(_config())
    nav.set_costmap(_costmap(split=split))
    nav.set_goal("g", goal, 0.0)
    out = nav.step(NavInput(0.0, start))
    assert out.state is NavState.FAILED and out.failure == failure.value
    assert out.recoveries == 0 and nav.planning_failures == 1 and out.v_mps == 0.0


def test_timeout_goes_through_recovery_then_fails_typed() -> None:
    cfg = _config(
        planner=GlobalPlannerConfig(time_budget_s=1e-6, refine_time_s=0.0),
        recovery=RecoveryConfig(sequence=(RecoveryAction.REPLAN_WITH_SCAN,), cycles=1),
    )
    nav = Navigator(cfg)
    nav.set_costmap(_costmap())
    nav.set_goal("g", (11.0, 0.75, 0.0), 0.0)
    out = nav.step(NavInput(0.0, START))
    assert out.state is NavState.FAILED and out.failure == NavFailure.TIMEOUT.value
    assert out.recoveries == 1 and nav.planning_failures == 2


def test_waits_for_map_and_pose_and_cancels() -> None:
    nav = Navigator(_config())
    nav.set_goal("g", GOAL, 0.0)
    assert nav.step(NavInput(0.0, START)).message == "waiting for a map"
    nav.set_costmap(_costmap())
    assert nav.step(NavInput(0.0, None)).message == "waiting for a pose"
    assert nav.step(NavInput(0.0, (math.nan, 0.0, 0.0))).state is NavState.PLANNING
    nav.cancel()
    out = nav.step(NavInput(0.1, START))
    assert out.state is NavState.CANCELLED and (out.v_mps, out.w_radps) == (0.0, 0.0)


def test_closed_door_in_scan_stops_robot_counts_recovery_and_reroutes() -> None:
    nav = Navigator(_config())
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
    assert min(near) >= nav.config.controller.robot_radius_m
    # Stopped before the door, then the new route went round the south.
    assert any(o.v_mps == 0.0 and o.state is NavState.FOLLOWING for *_, o in log)
    assert min(y for _, y, _, _ in log) < 1.5
    assert nav.plan is not None and min(p[1] for p in nav.plan.waypoints) < 1.5


def test_gives_up_as_stuck_when_nothing_helps() -> None:
    nav = Navigator(_config(recovery=RecoveryConfig(
        sequence=(RecoveryAction.WAIT,), cycles=1, wait_s=0.3)))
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
    nav = Navigator(_config())
    nav.set_costmap(_costmap())
    nav.set_goal("g", GOAL, 0.0)
    first = nav.step(NavInput(0.0, START)).plan
    nav.set_costmap(_costmap(door=True))  # the new prediction has the door closed
    out = nav.step(NavInput(0.1, START))
    assert out.plan is not None and out.plan is not first and out.recoveries == 0
    assert min(p[1] for p in out.plan.waypoints) < 1.5
