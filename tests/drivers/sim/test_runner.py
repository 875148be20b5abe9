"""Pacing the simulated robot against a wall clock, with injected wall time."""

from __future__ import annotations

import pytest

from drivers.scitos_can import ScitosCodec, VelocityCommand
from drivers.sim.raycast import Pose2D
from drivers.sim.robot import SimulatedRobot
from drivers.sim.runner import RunnerConfig, SimRunner
from tests.drivers.sim.fixtures import box_sim


def at(t_s: float) -> object:
    """Equal to ``t_s`` within a millisecond (the physics steps 20 ms; a relative
    tolerance would be hours at Unix times)."""
    return pytest.approx(t_s, abs=1e-3)


def robot(pose: Pose2D | None = None) -> SimulatedRobot:
    return SimulatedRobot(box_sim(), serve=False, start_pose=pose)


def test_follows_the_wall_clock_at_the_real_time_factor() -> None:
    r = robot()
    t0 = r.t_s
    run = SimRunner(r, RunnerConfig(real_time_factor=2.0), wall_s=100.0)
    assert run.tick(100.5).t_s == at(t0 + 1.0)
    assert run.tick(101.0).t_s == at(t0 + 2.0)


def test_aligned_warps_end_on_the_hour_of_local_time() -> None:
    r = robot()
    cfg = RunnerConfig(warp_when_docked_s=7200.0, warp_idle_s=2.0, warp_align_s=3600.0)
    run = SimRunner(r, cfg, wall_s=0.0)
    ends = []
    for k in range(1, 40):
        tick = run.tick(0.5 * k)
        if tick.warped_s:
            ends.append(tick.t_s)
    assert len(ends) >= 2
    local = [t + r.world.utc_offset_s for t in ends]
    assert all(abs(t % 3600.0) < 1e-6 or abs(t % 3600.0 - 3600.0) < 1e-6 for t in local)
    assert all(b - a == pytest.approx(3600.0) for a, b in zip(ends, ends[1:], strict=False))


def test_warps_end_at_the_schedules_hours() -> None:
    r = robot()
    cfg = RunnerConfig(warp_when_docked_s=86400.0, warp_idle_s=2.0, warp_hours=(10.0, 15.0))
    run = SimRunner(r, cfg, wall_s=0.0)
    ends = []
    for k in range(1, 40):
        tick = run.tick(0.5 * k)
        if tick.warped_s:
            ends.append((tick.t_s + r.world.utc_offset_s) % 86400.0 / 3600.0)
    assert len(ends) >= 3
    assert all(min(abs(h - 10.0), abs(h - 15.0)) < 1e-6 for h in ends)


def test_falling_behind_re_anchors_instead_of_spiralling() -> None:
    r = robot()
    t0 = r.t_s
    # 5 s of sim time per tick at most: asked for 100 s, it does 5 and starts afresh.
    run = SimRunner(r, RunnerConfig(real_time_factor=100.0, max_advance_s=5.0), wall_s=0.0)
    assert run.tick(1.0).t_s == at(t0 + 5.0)
    assert run.tick(1.01).t_s == at(t0 + 6.0)  # 0.01 s later, at 100x


def test_warps_after_idling_on_the_dock_and_not_while_driving() -> None:
    r = robot()
    cfg = RunnerConfig(warp_when_docked_s=600.0, warp_idle_s=2.0)
    run = SimRunner(r, cfg, wall_s=0.0)
    ticks = [run.tick(0.5 * k) for k in range(1, 8)]
    warped = [t.warped_s for t in ticks]
    assert warped.count(600.0) == 1 and run.warps == 1
    assert ticks[-1].t_s > r.t0_s + 600.0
    away = robot(Pose2D(3.0, 2.0, 0.0))
    run = SimRunner(away, cfg, wall_s=0.0)
    away.base.handle_frame(*ScitosCodec().encode(VelocityCommand(0.2, 0.0, 1)))
    assert all(run.tick(0.5 * k).warped_s == 0.0 for k in range(1, 8))


def test_laser_drops_and_reports_on_schedule() -> None:
    run = SimRunner(robot(), RunnerConfig(laser_drop_period_s=1.0, report_period_s=2.0),
                    wall_s=0.0)
    ticks = [run.tick(0.3 * k) for k in range(1, 12)]  # 3.3 s; drops due at 1 s, ~2.2 s
    assert [k for k, t in enumerate(ticks, 1) if t.drop_laser] == [4, 8]
    reports = [t.report for t in ticks if t.report is not None]
    assert len(reports) == 1 and reports[0][1] == pytest.approx(1.0)


def test_bad_pacing_is_refused() -> None:
    with pytest.raises(ValueError):
        RunnerConfig(real_time_factor=0.0)
    with pytest.raises(ValueError):
        RunnerConfig(laser_drop_period_s=-1.0)


def test_no_warp_while_held_nor_before_the_wall_time_idle() -> None:
    r = robot()
    cfg = RunnerConfig(warp_when_docked_s=600.0, warp_idle_s=2.0, warp_idle_wall_s=3.0,
                       real_time_factor=10.0)
    run = SimRunner(r, cfg, wall_s=0.0)
    run.hold_warps = True  # a patrol under way, the robot not yet off the dock
    assert all(run.tick(0.5 * k).warped_s == 0.0 for k in range(1, 20))
    run.hold_warps = False
    # 2 sim s of idleness pass in 0.2 wall s at 10x: the warp waits for 3 wall s.
    t_free = 0.5 * 19
    warps = [(w, run.tick(w).warped_s) for w in (t_free + 0.1 * k for k in range(1, 40))]
    first = next(w for w, jump in warps if jump)
    assert first - t_free >= 3.0


def test_the_clock_slows_to_real_time_for_a_stack_that_lags() -> None:
    r = robot()
    t0 = r.t_s
    cfg = RunnerConfig(real_time_factor=10.0, max_stack_lag_s=2.0, stack_silent_wall_s=3.0)
    run = SimRunner(r, cfg, wall_s=0.0)
    run.stack_answered(t0, wall_s=0.0)
    # 10 s of sim time are due after 1 wall s, but the stack last answered at t0: the
    # clock runs to t0 + 2 and then at real time (lagging_real_time_factor 1).
    assert run.tick(1.0).t_s == at(t0 + 2.0)
    assert run.tick(1.5).t_s == at(t0 + 2.5)
    assert run.tick(1.52).t_s == at(t0 + 2.52)  # less than a physics step a tick adds up
    assert run.slowed == 1 and run.slowed_wall_s == pytest.approx(0.52)
    # It answers for t0 + 2.0: the clock runs at 10x again, from where it is, not
    # rushing through the 12 s it fell behind.
    run.stack_answered(t0 + 2.0, wall_s=1.6)
    assert run.tick(1.6).t_s == at(t0 + 3.32)
    run.stack_answered(t0 + 3.3, wall_s=1.6)
    assert run.tick(1.7).t_s == at(t0 + 4.32)
    assert run.slowed == 1
    # An older stamp than one already seen does not pull the limit back.
    run.stack_answered(t0, wall_s=1.7)
    assert run.tick(1.75).t_s == at(t0 + 4.82)


def test_a_silent_stack_is_not_waited_for() -> None:
    r = robot()
    t0 = r.t_s
    cfg = RunnerConfig(real_time_factor=10.0, max_stack_lag_s=2.0, stack_silent_wall_s=3.0,
                       max_advance_s=30.0)
    run = SimRunner(r, cfg, wall_s=0.0)
    assert run.tick(0.5).t_s == at(t0 + 5.0)  # nothing heard yet: no wait
    run.stack_answered(t0 + 5.0, wall_s=0.5)
    assert run.tick(1.5).t_s == at(t0 + 7.0)  # 2 s ahead of it, and slowed
    # Silent for more than 3 wall s (the localiser died): the clock runs at its rate.
    assert run.tick(3.6).t_s == at(t0 + 7.0 + 10.0 * (3.6 - 1.5))
    off = SimRunner(robot(), RunnerConfig(real_time_factor=10.0), wall_s=0.0)
    off.stack_answered(off.robot.t_s, wall_s=0.0)
    assert off.tick(0.5).t_s == at(off.robot.t0_s + 5.0)  # waiting is off


def test_a_warp_forgets_the_stacks_last_answer() -> None:
    r = robot()
    cfg = RunnerConfig(real_time_factor=10.0, warp_when_docked_s=600.0, warp_idle_s=2.0,
                       max_stack_lag_s=2.0)
    run = SimRunner(r, cfg, wall_s=0.0)
    answered, wall = r.t_s, 0.0
    for k in range(1, 40):
        wall = 0.1 * k
        run.stack_answered(answered, wall_s=wall)
        tick = run.tick(wall)
        answered = tick.t_s  # a stack that keeps up
        if tick.warped_s:
            break
    assert run.warps == 1
    jumped = tick.t_s
    # A pose stamped before the jump arrives late: the clock still runs.
    run.stack_answered(jumped - 600.0, wall_s=wall + 0.05)
    assert run.tick(wall + 0.1).t_s == at(jumped + 1.0)


def test_bad_stack_pacing_is_refused() -> None:
    with pytest.raises(ValueError):
        RunnerConfig(max_stack_lag_s=-1.0)
    with pytest.raises(ValueError):
        RunnerConfig(stack_silent_wall_s=0.0)
    with pytest.raises(ValueError):
        RunnerConfig(lagging_real_time_factor=0.0)
