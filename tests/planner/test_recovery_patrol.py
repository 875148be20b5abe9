"""Recovery sequence and patrol executive state machines."""

from __future__ import annotations

import math

import pytest

from planner.patrol import (
    NavOutcome,
    NavResult,
    PatrolConfig,
    PatrolExecutive,
    PatrolInput,
    PatrolPhase,
    PatrolSchedule,
)
from planner.recovery import BackUp, RecoveryAction, RecoveryConfig, RecoveryManager, Rotate, Wait

A = RecoveryAction


def test_recovery_sequence_counts_and_gives_up() -> None:
    rm = RecoveryManager(RecoveryConfig(cycles=1))
    rm.new_goal(7)
    seq = [rm.next_action() for _ in range(5)]
    assert seq == [A.REPLAN_WITH_SCAN, A.ROTATE, A.BACK_UP, A.WAIT, A.GIVE_UP]
    assert rm.events == 4 and rm.counts[A.ROTATE] == 1
    rm.new_goal(8)
    assert rm.events == 0 and rm.next_action() is A.REPLAN_WITH_SCAN


def test_progress_restarts_sequence_within_cycle_limit() -> None:
    rm = RecoveryManager(RecoveryConfig(cycles=2, max_events_per_goal=5))
    rm.new_goal(1)
    assert rm.next_action() is A.REPLAN_WITH_SCAN
    rm.progress_made()
    assert rm.next_action() is A.REPLAN_WITH_SCAN  # second cycle starts over
    assert [rm.next_action() for _ in range(4)] == [A.ROTATE, A.BACK_UP, A.WAIT, A.GIVE_UP]
    assert rm.events == 5


def test_behaviours() -> None:
    cfg = RecoveryConfig(rotate_angle_rad=math.pi, backup_distance_m=0.2, wait_s=2.0)
    rot = Rotate(cfg)
    rot.start((0.0, 0.0, 3.0), 0.0)
    yaw, t, step = 3.0, 0.0, rot.step((0.0, 0.0, 3.0), 0.0)
    while not step.done:
        yaw = math.remainder(yaw + step.w_radps * 0.1, 2 * math.pi)  # wraps through ±pi
        t += 0.1
        step = rot.step((0.0, 0.0, yaw), t)
    assert step.succeeded and 4.0 < t < 6.0
    back = BackUp(cfg)
    back.start((1.0, 1.0, 0.0), 0.0)
    s = back.step((1.0, 1.0, 0.0), 0.0)
    assert s.v_mps < 0 and not s.done
    assert back.step((0.79, 1.0, 0.0), 3.0).succeeded
    back.start((1.0, 1.0, 0.0), 0.0)  # a behaviour is started afresh each time
    s = back.step((math.nan, 1.0, 0.0), 100.0)
    assert s.done and not s.succeeded
    wait = Wait(cfg)
    wait.start((0.0, 0.0, 0.0), 10.0)
    assert not wait.step((0.0, 0.0, 0.0), 11.0).done
    assert wait.step((0.0, 0.0, 0.0), 12.0).succeeded


# 2016-03-07 (a Monday) 06:00 UTC.
MONDAY_6 = 1457330400.0
WPS = ((2.0, 0.0, 0.0), (4.0, 0.0, 0.0), (6.0, 0.0, 0.0))


def _exec(**kw: object) -> PatrolExecutive:
    sched = PatrolSchedule(period_s=600.0, start_hour=8.0, end_hour=18.0, weekdays=(0, 1, 2, 3, 4))
    return PatrolExecutive(
        PatrolConfig(waypoints=WPS, dock_pose=(0.0, 0.0, 0.0), schedule=sched, **kw)
    )  # type: ignore[arg-type]


def _done(goal_id: int, ok: bool = True, rec: int = 0, pf: int = 0) -> NavResult:
    return NavResult(goal_id, NavOutcome.SUCCEEDED if ok else NavOutcome.FAILED, rec, pf)


def test_schedule() -> None:
    s = PatrolSchedule(period_s=600.0, start_hour=8.0, end_hour=18.0, weekdays=(0, 1, 2, 3, 4))
    assert not s.is_due(MONDAY_6, None)
    assert s.is_due(MONDAY_6 + 2 * 3600, None)
    assert not s.is_due(MONDAY_6 + 2 * 3600 + 300, MONDAY_6 + 2 * 3600)
    assert s.is_due(MONDAY_6 + 2 * 3600 + 600, MONDAY_6 + 2 * 3600)
    assert not s.is_due(MONDAY_6 + 5 * 86400 + 3 * 3600, None)  # Saturday
    assert not s.is_due(math.nan, None)
    # Local time is the stack's time zone: 06:00 UTC is 08:00 two hours east.
    assert s.is_due(MONDAY_6, None, utc_offset_s=7200.0)
    assert not s.is_due(MONDAY_6 + 11 * 3600, None, utc_offset_s=7200.0)


def test_full_patrol_with_a_skipped_waypoint() -> None:
    ex = _exec()
    t = MONDAY_6 + 3 * 3600
    out = ex.step(PatrolInput(MONDAY_6, pose=(0.0, 0.0, 0.0), battery_fraction=1.0))
    assert out.phase is PatrolPhase.IDLE and not out.mapping_active and out.goal is None
    out = ex.step(PatrolInput(t, pose=(0.0, 0.0, 0.0), battery_fraction=1.0, map_used="fremen@t"))
    assert out.phase is PatrolPhase.UNDOCKING and out.mapping_active
    assert out.goal is not None and out.goal.purpose == "undock"
    g = out.goal
    purposes = []
    poses = [(0.6, 0.0, 0.0), (2.0, 0.0, 0.0), (3.0, 0.0, 0.0), (6.0, 0.0, 0.0), (0.6, 0.0, 0.0),
             (0.0, 0.0, 0.0)]
    results = [True, True, False, True, True, True]
    for k, (pose, ok) in enumerate(zip(poses, results, strict=True)):
        t += 10
        # An ACTIVE status first: nothing happens.
        assert (
            ex.step(PatrolInput(t, pose=pose, nav=NavResult(g.goal_id, NavOutcome.ACTIVE))).goal
            is None
        )
        out = ex.step(PatrolInput(t + 1, pose=pose, nav=_done(g.goal_id, ok, rec=k % 2, pf=1 - ok)))
        if out.goal is not None:
            purposes.append(out.goal.purpose)
            g = out.goal
    assert purposes == ["waypoint 0", "waypoint 1", "waypoint 2", "pre-dock", "dock"]
    rep = out.report
    assert rep is not None and out.phase is PatrolPhase.IDLE and rep.docked
    assert rep.waypoints_visited == 2 and rep.waypoints_missed == 1
    assert rep.recovery_events == 3 and rep.planning_failures == 1
    assert rep.map_used == "fremen@t"
    assert math.isclose(rep.distance_m, 0.6 + 1.4 + 1.0 + 3.0 + 5.4 + 0.6)
    assert rep.average_speed_mps > 0 and rep.end_s > rep.start_s
    # Not due again until the period has passed.
    assert ex.step(PatrolInput(t + 20, pose=(0.0, 0.0, 0.0))).goal is None


def test_low_battery_goes_home_and_estop_pauses() -> None:
    ex = _exec()
    t = MONDAY_6 + 3 * 3600
    g = ex.step(PatrolInput(t, pose=(0.0, 0.0, 0.0), battery_fraction=0.9)).goal
    assert g is not None
    g = ex.step(PatrolInput(t + 5, nav=_done(g.goal_id), battery_fraction=0.9)).goal
    assert g is not None and g.purpose == "waypoint 0"
    paused = ex.step(PatrolInput(t + 6, estop=True))
    assert paused.phase is PatrolPhase.PAUSED and paused.cancel and paused.mapping_active
    assert ex.step(PatrolInput(t + 7, estop=True, nav=_done(g.goal_id, False))).goal is None
    resumed = ex.step(PatrolInput(t + 20, estop=False))
    assert resumed.phase is PatrolPhase.PATROLLING
    assert resumed.goal is not None and resumed.goal.pose == g.pose
    assert resumed.goal.goal_id != g.goal_id
    home = ex.step(PatrolInput(t + 21, battery_fraction=0.1))
    assert home.phase is PatrolPhase.RETURNING and home.cancel
    assert home.goal is not None and home.goal.purpose == "pre-dock"
    # A late status for the cancelled goal is ignored.
    assert ex.step(PatrolInput(t + 22, nav=_done(resumed.goal.goal_id, True))).report is None
    dock = ex.step(PatrolInput(t + 30, nav=_done(home.goal.goal_id)))
    assert dock.phase is PatrolPhase.DOCKING and dock.goal is not None and dock.goal.straight
    # A failed docking is tried again from the pre-dock pose, up to dock_attempts times.
    goal = dock.goal
    for k in range(5):
        end = ex.step(PatrolInput(t + 40 + 10 * k, pose=(0.6, 0.0, 0.0),
                                  nav=_done(goal.goal_id, False)))
        if end.report is not None:
            break
        assert end.goal is not None
        goal = end.goal
    assert end.report is not None and not end.report.docked
    assert k == 4  # dock, pre-dock, dock, pre-dock, dock: three attempts in all
    assert end.report.low_battery and end.report.waypoints_missed == 3 and end.report.estops == 1


def _end_undocked(ex: PatrolExecutive, t: float) -> float:
    g = ex.step(PatrolInput(t, pose=(0.0, 0.0, 0.0), battery_fraction=0.9)).goal
    assert g is not None and g.purpose == "undock"
    out = ex.step(PatrolInput(t + 1, nav=_done(g.goal_id, False)))  # cannot leave the dock
    purposes = []
    while out.report is None:  # nor get back onto it: every goal fails
        assert out.goal is not None
        purposes.append(out.goal.purpose)
        t += 1
        out = ex.step(PatrolInput(t + 1, nav=_done(out.goal.goal_id, False)))
    assert purposes == ["dock", "pre-dock", "pre-dock"], purposes
    assert not out.report.docked
    return t + 1


def test_a_patrol_that_cannot_leave_the_dock_ends_back_on_the_charger() -> None:
    ex = _exec()
    t = MONDAY_6 + 3 * 3600
    g = ex.step(PatrolInput(t, pose=(0.0, 0.0, 0.0), battery_fraction=0.9)).goal
    assert g is not None and g.purpose == "undock"
    out = ex.step(PatrolInput(t + 30, pose=(0.05, 0.0, 0.0), nav=_done(g.goal_id, False)))
    assert out.report is None and out.goal is not None
    assert out.goal.purpose == "dock" and out.goal.straight
    end = ex.step(PatrolInput(t + 32, pose=(0.0, 0.0, 0.0), nav=_done(out.goal.goal_id)))
    rep = end.report
    assert rep is not None and rep.docked and end.phase is PatrolPhase.IDLE
    assert rep.waypoints_visited == 0 and rep.waypoints_missed == len(WPS)


def test_a_patrol_ended_off_the_charger_is_followed_by_docking_again_while_idle() -> None:
    ex = _exec(redock_period_s=120.0)
    t = _end_undocked(ex, MONDAY_6 + 3 * 3600)
    assert ex.step(PatrolInput(t + 119, pose=(2.0, 0.0, 0.0))).goal is None
    home = ex.step(PatrolInput(t + 121, pose=(2.0, 0.0, 0.0)))
    assert home.phase is PatrolPhase.IDLE and not home.mapping_active
    assert home.goal is not None and home.goal.purpose == "pre-dock"
    # A failed way home waits another period; a later one goes on to the docking move.
    failed = ex.step(PatrolInput(t + 130, pose=(2.0, 0.0, 0.0), nav=_done(home.goal.goal_id, False)))
    assert failed.goal is None and failed.report is None
    assert ex.step(PatrolInput(t + 200, pose=(2.0, 0.0, 0.0))).goal is None
    again = ex.step(PatrolInput(t + 251, pose=(2.0, 0.0, 0.0))).goal
    assert again is not None and again.purpose == "pre-dock"
    dock = ex.step(PatrolInput(t + 260, pose=(0.6, 0.0, 0.0), nav=_done(again.goal_id))).goal
    assert dock is not None and dock.purpose == "dock" and dock.straight
    done = ex.step(PatrolInput(t + 265, pose=(0.0, 0.0, 0.0), nav=_done(dock.goal_id)))
    assert done.goal is None and done.report is None and done.phase is PatrolPhase.IDLE
    # On the charger: no more tries.
    assert ex.step(PatrolInput(t + 1000, pose=(0.0, 0.0, 0.0), battery_fraction=0.3)).goal is None


def test_a_patrol_due_ends_the_way_home_and_a_zero_period_never_tries() -> None:
    ex = _exec(redock_period_s=60.0)
    t = _end_undocked(ex, MONDAY_6 + 3 * 3600)
    home = ex.step(PatrolInput(t + 61, pose=(2.0, 0.0, 0.0))).goal
    assert home is not None
    start = ex.step(PatrolInput(t + 600, pose=(2.0, 0.0, 0.0), battery_fraction=0.9))
    assert start.cancel and start.goal is not None and start.goal.purpose == "undock"
    assert start.phase is PatrolPhase.UNDOCKING
    never = _exec(redock_period_s=0.0)
    t = _end_undocked(never, MONDAY_6 + 3 * 3600)
    assert never.step(PatrolInput(t + 100_000, pose=(2.0, 0.0, 0.0), battery_fraction=0.1)).goal is None


def test_no_start_on_low_battery_or_estop() -> None:
    ex = _exec()
    t = MONDAY_6 + 3 * 3600
    assert ex.step(PatrolInput(t, battery_fraction=0.3)).goal is None
    assert ex.step(PatrolInput(t, estop=True)).goal is None
    assert ex.step(PatrolInput(t, battery_fraction=None)).goal is not None


def test_a_schedule_of_times_of_day_starts_once_per_slot() -> None:
    sched = PatrolSchedule(weekdays=(0, 1, 2, 3, 4), times_h=(6.5, 15.0), grace_s=1800.0)
    assert sched.slot(MONDAY_6, 0.0) is None
    assert sched.slot(MONDAY_6 + 1800.0, 0.0) == MONDAY_6 + 1800.0
    assert sched.is_due(MONDAY_6 + 1900.0, None)
    assert not sched.is_due(MONDAY_6 + 1900.0, MONDAY_6 + 1850.0)  # started in this slot
    assert not sched.is_due(MONDAY_6 + 1800.0 + 1800.0, None)  # the grace window is over
    assert sched.is_due(MONDAY_6 + 9 * 3600.0 + 60.0, MONDAY_6 + 1850.0)  # 15:01
    saturday = MONDAY_6 + 5 * 86400.0 + 1800.0
    assert not sched.is_due(saturday, None)
    # A time zone an hour east: 06:30 local is 05:30 UTC.
    assert sched.slot(MONDAY_6 + 1800.0 - 3600.0, 3600.0) == MONDAY_6 + 1800.0 - 3600.0


def test_a_schedule_ends_at_until() -> None:
    sched = PatrolSchedule(times_h=(6.5, 15.0), until_s=MONDAY_6 + 9 * 3600.0)  # Mon 15:00
    assert sched.is_due(MONDAY_6 + 1900.0, None)
    assert not sched.is_due(MONDAY_6 + 9 * 3600.0 + 60.0, MONDAY_6 + 1850.0)
    with pytest.raises(ValueError, match="until_s"):
        PatrolSchedule(until_s=math.inf)
