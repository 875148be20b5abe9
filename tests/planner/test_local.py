"""DWA controller: the robot's limits, stopping for a scan obstacle, bad input, turning
towards the path; checkers. Its step time is a figure of ``fremen-nav bench planner``."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.local import DwaConfig, DwaController, GoalChecker, ProgressMonitor
from planner.robot import RobotModel
from planner.seams import Scan

ANGLES = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 1081)
PLAN = np.array([[x, 0.0, 0.0] for x in np.linspace(0.0, 10.0, 201)])


def _wall_scan(pose: list[float], wall_x: float | None) -> Scan:
    """A scan of a wall across the path at map x = ``wall_x`` (None: nothing seen)."""
    if wall_x is None:
        return Scan(np.full(ANGLES.shape, np.inf), ANGLES, range_max_m=29.0)
    a = pose[2] + ANGLES
    cos = np.cos(a)
    with np.errstate(divide="ignore"):
        r = (wall_x - pose[0]) / cos
    r = np.where((cos > 1e-3) & (r > 0), r, np.inf)
    return Scan(r, ANGLES, range_max_m=29.0)


def _drive(ctrl: DwaController, wall_at_step: int, wall_x: float, steps: int = 150):
    pose = [0.0, 0.0, 0.0]
    v = w = 0.0
    history = []
    for k in range(steps):
        scan = _wall_scan(pose, wall_x if k >= wall_at_step else None)
        out = ctrl.compute((pose[0], pose[1], pose[2]), (v, w), PLAN, scan)
        history.append((v, w, out))
        v, w = out.v_mps, out.w_radps
        dt = ctrl.config.control_period_s
        pose[0] += v * math.cos(pose[2]) * dt
        pose[1] += v * math.sin(pose[2]) * dt
        pose[2] += w * dt
    return pose, history


def test_stops_before_obstacle_that_appears_in_scan() -> None:
    ctrl = DwaController()
    cfg = ctrl.config
    # A free run tells where the robot is after 4 s (at full speed by then) ...
    _, free_run = _drive(ctrl, wall_at_step=10**9, wall_x=0.0, steps=40)
    x_at_40 = sum(h[2].v_mps for h in free_run) * cfg.control_period_s
    # ... then, in a second run, an obstacle appears 1.2 m ahead of that point.
    wall_x = x_at_40 + 1.2
    pose, hist = _drive(ctrl, wall_at_step=40, wall_x=wall_x)
    gap = wall_x - pose[0]
    assert gap >= ctrl.robot.radius_m  # never touches it
    assert abs(hist[-1][2].v_mps) < 1e-9  # stopped
    assert any(h[2].blocked for h in hist[40:])


@settings(max_examples=15, deadline=None)
@given(
    speed=st.floats(0.2, 1.2),
    yaw_rate=st.floats(0.3, 2.0),
    accel=st.floats(0.2, 2.0),
    decel=st.floats(0.2, 2.0),
    yaw_accel=st.floats(0.3, 3.0),
)
def test_the_robots_limits_are_respected(
    speed: float, yaw_rate: float, accel: float, decel: float, yaw_accel: float
) -> None:
    robot = RobotModel(max_speed_mps=speed, max_yaw_rate_radps=yaw_rate, max_accel_mps2=accel,
                       max_decel_mps2=decel, max_yaw_accel_radps2=yaw_accel)
    ctrl = DwaController(DwaConfig(yaw_accel_radps2=None), robot)
    cfg = ctrl.config
    _, hist = _drive(ctrl, wall_at_step=30, wall_x=4.0, steps=60)
    dt = cfg.control_period_s
    for v0, w0, out in hist:
        assert cfg.min_speed_mps - 1e-9 <= out.v_mps <= speed + 1e-9
        assert abs(out.w_radps) <= yaw_rate + 1e-9
        assert out.v_mps - v0 <= accel * dt + 1e-9
        assert v0 - out.v_mps <= decel * dt + 1e-9
        assert abs(out.w_radps - w0) <= yaw_accel * dt + 1e-9
    assert max(out.v_mps for _, _, out in hist) > min(0.5, 0.8 * speed)  # it does get going


def test_bad_scan_and_pose_do_not_crash() -> None:
    ctrl = DwaController()
    ranges = np.full(ANGLES.shape, np.nan)
    ranges[::3] = -1.0
    ranges[1::3] = np.inf
    out = ctrl.compute((0.0, 0.0, 0.0), (0.2, 0.0), PLAN, Scan(ranges, ANGLES))
    assert out.dropped_beams == len(ANGLES) and not out.blocked
    out = ctrl.compute((math.nan, 0.0, 0.0), (0.2, 0.0), PLAN, None)
    assert out.blocked and out.v_mps < 0.2
    out = ctrl.compute((0.0, 0.0, 0.0), (0.2, 0.0), np.zeros((0, 3)), None)
    assert out.blocked
    out = ctrl.compute((0.0, 0.0, 0.0), (math.nan, math.inf), PLAN, None)
    assert math.isfinite(out.v_mps) and math.isfinite(out.w_radps)


def test_turns_on_goal_and_reports_reached() -> None:
    ctrl = DwaController()
    goal_plan = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, math.pi / 2]])
    out = ctrl.compute((0.05, 0.0, 0.0), (0.0, 0.0), goal_plan, None)
    assert out.v_mps == 0.0 and out.w_radps > 0.0 and not out.goal_reached
    out = ctrl.compute((0.05, 0.0, math.pi / 2), (0.0, 0.0), goal_plan, None)
    assert out.goal_reached


def test_goal_checker_and_progress_monitor() -> None:
    gc = GoalChecker(0.2, 0.1)
    assert gc.reached((1.0, 1.0, 0.05), (1.1, 1.1, 0.0))
    assert not gc.reached((1.0, 1.0, 0.5), (1.1, 1.1, 0.0))
    assert gc.reached((0.0, 0.0, math.pi - 0.01), (0.0, 0.0, -math.pi + 0.01))
    pm = ProgressMonitor(required_movement_m=0.3, time_allowance_s=5.0)
    assert not pm.update((0.0, 0.0, 0.0), 100.0)
    # Control steps every 0.5 s, creeping 0.1 m in 4 s: not enough.
    assert not any(pm.update((0.0125 * k, 0.0, 0.0), 100.0 + 0.5 * k) for k in range(1, 9))
    assert not pm.update((0.1, 0.0, 0.0), 104.5)
    assert pm.update((0.2, 0.0, 0.0), 105.5)
    assert not pm.update((0.5, 0.0, 0.0), 106.0)  # moved: reference reset
    assert not pm.update((math.nan, 0.0, 0.0), 106.5)  # bad pose ignored
    assert any(pm.update((0.5, 0.0, 0.0), 106.5 + 0.5 * k) for k in range(1, 12))


def test_the_goal_position_latches_until_another_goal() -> None:
    gc = GoalChecker(0.2, 0.1, xy_hysteresis_m=0.1)
    goal = (1.0, 0.0, 0.0)
    assert not gc.xy_reached((1.25, 0.0, math.pi), goal)  # never reached: no latch
    assert gc.xy_reached((1.19, 0.0, math.pi), goal)
    assert gc.xy_reached((1.25, 0.02, -2.0), goal)  # jitter out of the tolerance
    assert not gc.xy_reached((1.31, 0.0, -2.0), goal)  # beyond the hysteresis
    assert gc.xy_reached((1.25, 0.0, -2.0), goal)  # still this goal's latch
    other = (5.0, 0.0, 0.0)
    assert not gc.xy_reached((1.25, 0.0, 0.0), other)
    assert not gc.xy_reached((1.25, 0.0, 0.0), goal)  # the latch went with the goal
    no_latch = GoalChecker(0.2, 0.1, xy_hysteresis_m=0.0)
    assert no_latch.xy_reached((1.2, 0.0, 0.0), goal)
    assert not no_latch.xy_reached((1.2001, 0.0, 0.0), goal)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.17, 0.2), st.lists(st.floats(-0.03, 0.03), min_size=5, max_size=20))
def test_turning_to_the_goal_heading_at_the_tolerance_edge_keeps_turning(
        d_m: float, jitter: list[float]) -> None:
    """Stopped just inside the tolerance, facing away from the goal's heading, and the
    estimate jittering by up to 3 cm as it turns: every step turns on the spot the same
    way until the heading is reached, and never drives back along the plan."""
    ctrl = DwaController()
    plan = np.array([[3.0, 0.0, math.pi], [2.0, 0.0, math.pi], [1.0, 0.0, 0.0]])
    yaw = math.pi - 0.05
    first = None
    for j in [0.0, *jitter]:
        out = ctrl.compute((1.0 + d_m + j, j, yaw), (0.0, 0.0), plan, None)
        if out.goal_reached:
            break
        assert out.v_mps == 0.0
        sign = math.copysign(1.0, out.w_radps)
        first = sign if first is None else first
        assert sign == first and out.w_radps != 0.0
        yaw = math.remainder(yaw + 0.3 * sign, 2 * math.pi)


def test_inside_the_safety_margin_it_can_still_turn_towards_the_plan() -> None:
    # A wall 0.37 m to the left: inside robot radius (0.35) + margin (0.05), outside the
    # radius. The plan turns away to the right; the controller must not freeze.
    ctrl = DwaController(DwaConfig())
    wall_y = 0.37
    a = ANGLES
    sin = np.sin(a)
    with np.errstate(divide="ignore"):
        r = wall_y / sin
    scan = Scan(np.where((sin > 1e-3) & (r > 0), r, np.inf), ANGLES, range_max_m=29.0)
    plan = np.array([[0.0, -y, -math.pi / 2] for y in np.linspace(0.0, 5.0, 101)])
    out = ctrl.compute((0.0, 0.0, 0.0), (0.0, 0.0), plan, scan)
    assert out.admissible > 0
    assert out.w_radps < 0.0  # turning right, away from the wall, towards the plan


def test_nearer_than_the_creep_clearance_it_creeps_along_the_edge_getting_no_closer() -> None:
    # A shut door met late leaves the robot 3.5 cm from contact, facing along it with the
    # plan ahead: it must not only turn on the spot for ever.
    ctrl = DwaController(DwaConfig())
    wall_y = 0.385
    pose = [0.0, 0.0, 0.0]
    v = w = 0.0
    for _ in range(40):
        a = pose[2] + ANGLES
        s = np.sin(a)
        with np.errstate(divide="ignore"):
            r = (wall_y - pose[1]) / s
        scan = Scan(np.where((s > 1e-3) & (r > 0), r, np.inf), ANGLES, range_max_m=29.0)
        out = ctrl.compute((pose[0], pose[1], pose[2]), (v, w), PLAN, scan)
        v, w = out.v_mps, out.w_radps
        dt = ctrl.config.control_period_s
        pose[0] += v * math.cos(pose[2]) * dt
        pose[1] += v * math.sin(pose[2]) * dt
        pose[2] += w * dt
        assert wall_y - pose[1] > ctrl.robot.radius_m  # never into contact
    assert pose[0] > 0.1  # it moved along the edge


def test_blocked_facing_away_from_the_path_turns_towards_it_on_the_spot() -> None:
    ctrl = DwaController()
    # Hemmed in just outside radius + margin: no way forward it could brake from.
    wall = Scan(np.full(ANGLES.shape, 0.41), ANGLES, range_max_m=29.0)
    behind = np.array([[x, 0.0, math.pi] for x in np.linspace(0.0, -5.0, 101)])
    out = ctrl.compute((0.0, 0.0, 0.0), (0.0, 0.0), behind, wall)
    assert out.turning_in_place and not out.blocked and out.v_mps == 0.0
    yaw_accel = ctrl.config.yaw_accel_radps2
    assert yaw_accel is not None
    assert 0.0 < abs(out.w_radps) <= yaw_accel * ctrl.control_period_s + 1e-9
    # Facing the path, or still moving: blocked for real.
    ahead = ctrl.compute((0.0, 0.0, 0.0), (0.0, 0.0), PLAN, wall)
    assert ahead.blocked and not ahead.turning_in_place
    moving = ctrl.compute((0.0, 0.0, 0.0), (0.2, 0.0), behind, wall)
    assert not moving.turning_in_place


def test_a_stalled_control_loop_is_not_a_robot_without_progress() -> None:
    # A plan that takes a second of wall time is 12 s of sim time at a real-time factor
    # of 12: the first step after it must not find the robot stuck.
    mon = ProgressMonitor(required_movement_m=0.3, time_allowance_s=10.0, max_step_s=1.0)
    mon.reset((0.0, 0.0, 0.0), 100.0)
    assert not mon.update((0.0, 0.0, 0.0), 112.7)
    # Standing still through steps that do come on time still runs the clock out.
    t = 112.7
    stuck = False
    for _ in range(200):
        t += 0.1
        stuck = mon.update((0.0, 0.0, 0.0), t)
        if stuck:
            break
    assert stuck and 112.7 + 8.9 <= t <= 112.7 + 10.1


def test_against_a_shut_door_met_late_it_leaves_the_contact_never_getting_closer() -> None:
    """A door shut in front of the robot as it turned into the doorway left it 1 cm from
    the leaf, the 1 cm laser noise putting hits inside its radius; its plan runs back
    along the corridor. Turning alone never freed it (18 recoveries in a live patrol)."""
    ctrl = DwaController(DwaConfig(safety_margin_m=0.03))
    rng = np.random.default_rng(3)
    plan = np.array([[x, 0.39, 0.0] for x in np.linspace(0.0, 12.0, 241)])
    for yaw_deg in (-30.0, 0.0, 23.0):
        pose = [0.0, 0.36, math.radians(yaw_deg)]  # the leaf is the line y = 0
        v = w = 0.0
        lowest = pose[1]
        for _ in range(100):
            a = pose[2] + ANGLES
            s = np.sin(a)
            with np.errstate(divide="ignore"):
                r = -pose[1] / s
            r = np.where(s < -1e-3, r + rng.normal(0.0, 0.01, r.shape), np.inf)
            out = ctrl.compute((pose[0], pose[1], pose[2]), (v, w), plan,
                               Scan(r, ANGLES, range_max_m=29.0))
            v, w = out.v_mps, out.w_radps
            pose[0] += v * math.cos(pose[2]) * 0.1
            pose[1] += v * math.sin(pose[2]) * 0.1
            pose[2] += w * 0.1
            lowest = min(lowest, pose[1])
        assert lowest > 0.36 - 1e-3, yaw_deg  # never nearer the leaf than it stood
        assert pose[1] > 0.35 + 0.03 and pose[0] > 0.5, (yaw_deg, pose)  # out, and away
