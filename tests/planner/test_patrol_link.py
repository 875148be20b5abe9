"""The patrol executive on the wire: goal stamps and ids, status mapping, state republish."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from planner.navigator import NavFailure, NavState
from planner.patrol import NavOutcome, PatrolConfig, PatrolPhase, PatrolSchedule
from planner.patrol_link import (
    PHASE_STATE,
    PLANNING_FAILURES,
    MapEvent,
    NavStatusIn,
    PatrolLink,
    goal_id,
)

MONDAY_9 = 1457341200.0  # 2016-03-07 09:00 UTC
DOCK = (0.0, 0.0, 0.0)
WPS = ((2.0, 0.0, 0.0), (4.0, 0.0, 0.0))


def _link(state_period_s: float = 1.0) -> PatrolLink:
    cfg = PatrolConfig(waypoints=WPS, dock_pose=DOCK, undock_distance_m=0.5,
                       schedule=PatrolSchedule(period_s=3600.0))
    return PatrolLink(cfg, state_period_s)


def _done(gid: str, failure: str = "", recoveries: int = 0) -> NavStatusIn:
    state = NavState.FAILED if failure else NavState.SUCCEEDED
    return NavStatusIn(gid, int(state), failure, recoveries)


def test_goal_ids_are_header_stamps() -> None:
    assert goal_id(1_457_341_200_000_000_005) == "1457341200.000000005"
    assert goal_id(0) == "0.000000000"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 2e9, allow_nan=False), min_size=1, max_size=30))
def test_every_goal_gets_its_own_increasing_stamp(times: list[float]) -> None:
    link = _link()
    stamps = [link.stamp(t) for t in times] + [link.stamp(math.nan)]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert len({goal_id(s) for s in stamps}) == len(stamps)


def test_a_patrol_on_the_wire() -> None:
    link = _link()
    t = MONDAY_9
    out = link.step(t, pose=DOCK, battery_fraction=0.9, map_used="m")
    (undock,) = out.goals
    assert not undock.cancel and undock.purpose == "undock" and undock.pose[0] == 0.5
    assert undock.stamp_ns == int(t * 1e9)
    assert out.state is not None
    assert (out.state.patrol_id, out.state.state, out.state.mapping) == (1, 1, True)
    # Status for another goal, or an active one, changes nothing; state is not resent.
    out = link.step(t + 0.5, status=_done("1.000000000"))
    assert out.goals == () and out.state is None
    out = link.step(t + 0.6, status=NavStatusIn(undock.goal_id, int(NavState.FOLLOWING)))
    assert out.goals == () and out.executive.phase is PatrolPhase.UNDOCKING
    # A planning failure counts, being stuck does not.
    out = link.step(t + 1.0, status=_done(undock.goal_id, recoveries=2))
    wp0 = out.goals[0]
    assert wp0.purpose == "waypoint 0" and wp0.stamp_ns > undock.stamp_ns
    assert out.state is not None and out.state.state == PHASE_STATE[PatrolPhase.PATROLLING]
    wp1 = link.step(t + 2.0, status=_done(wp0.goal_id, "no_path")).goals[0]
    predock = link.step(t + 3.0, status=_done(wp1.goal_id, "stuck", recoveries=3)).goals[0]
    assert predock.purpose == "pre-dock" and predock.pose == undock.pose
    assert not predock.straight and undock.straight
    out = link.step(t + 3.5, status=_done(predock.goal_id))
    (dock,) = out.goals
    assert dock.purpose == "dock" and dock.pose == DOCK and dock.straight
    assert out.state is not None and out.state.state == PHASE_STATE[PatrolPhase.DOCKING]
    out = link.step(t + 4.0, status=_done(dock.goal_id))
    # The report waits for the map server's verdict on this patrol's map.
    assert out.report is None and out.executive.phase is PatrolPhase.IDLE
    assert out.executive.report is not None
    end = out.executive.report.end_s
    link.on_map_event(MapEvent(end - 600.0, True, 0.01, "an older patrol's map"))
    assert link.step(t + 5.0).report is None
    link.on_map_event(MapEvent(end, False, 0.42, "anomalous"))
    report = link.step(t + 6.0).report
    assert report is not None and report.patrol_map_judged and not report.patrol_map_accepted
    assert report.patrol_map_score == 0.42 and report.patrol_map_result == "anomalous"
    assert report.planning_failures == 1 and report.recovery_events == 5
    assert (report.waypoints_visited, report.waypoints_missed) == (0, 2)
    assert report.docked
    assert out.state is not None and (out.state.patrol_id, out.state.state) == (1, 0)
    assert link.step(t + 7.0).report is None  # sent once
    assert not out.state.mapping


def test_estop_cancels_with_its_own_stamp_and_resends_the_goal() -> None:
    link = _link()
    t = MONDAY_9
    undock = link.step(t, battery_fraction=0.9).goals[0]
    out = link.step(t, estop=True)
    (cancel,) = out.goals
    assert cancel.cancel and cancel.stamp_ns == undock.stamp_ns + 1
    assert out.state is not None and out.state.state == PHASE_STATE[PatrolPhase.PAUSED]
    again = link.step(t + 5.0).goals[0]
    assert not again.cancel and again.pose == undock.pose and again.goal_id != undock.goal_id
    # The old goal's result is ignored now.
    assert link.nav_result(_done(undock.goal_id)) is None
    result = link.nav_result(_done(again.goal_id, "timeout", 1))
    assert result is not None and result.outcome is NavOutcome.FAILED
    assert result.planning_failures == 1 and result.recovery_events == 1


def test_planning_failures_are_the_navigators_planning_failures() -> None:
    # Stuck and no charger contact are failures of driving, not of planning.
    assert PLANNING_FAILURES == ({f.value for f in NavFailure}
                                 - {NavFailure.STUCK.value, NavFailure.NO_CONTACT.value})


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 3.0), min_size=1, max_size=40))
def test_state_is_sent_on_change_and_every_state_period(gaps: list[float]) -> None:
    link = _link(state_period_s=1.0)
    t = MONDAY_9
    last_sent = -math.inf
    for i, gap in enumerate(gaps):
        t += gap
        out = link.step(t, battery_fraction=0.1)  # too low to start: stays idle
        sent = out.state is not None
        assert sent == (i == 0 or t - last_sent >= 1.0)
        if sent:
            last_sent = t


def test_a_report_without_a_verdict_goes_out_after_the_wait() -> None:
    link = PatrolLink(_link().executive.config, report_wait_s=30.0)
    t = MONDAY_9
    goal = link.step(t, pose=DOCK, battery_fraction=0.9).goals[0]
    for k in range(20):
        out = link.step(t + 1.0 + k, status=_done(goal.goal_id))
        if out.goals:
            goal = out.goals[0]
        if out.executive.report is not None:
            break
    end = out.executive.report.end_s
    assert link.step(end + 29.0).report is None
    late = link.step(end + 30.0).report
    assert late is not None and not late.patrol_map_judged
    assert "no verdict" in late.patrol_map_result


def _idle(t: float) -> NavStatusIn:
    return NavStatusIn("", int(NavState.IDLE), stamp_s=t)


def test_a_goal_the_navigator_lost_is_sent_again_then_counts_as_failed() -> None:
    link = PatrolLink(_link().executive.config, lost_after_s=5.0, max_resends=2)
    t = MONDAY_9
    (undock,) = link.step(t, pose=DOCK, battery_fraction=0.9).goals
    wp0 = link.step(t + 1.0, status=_done(undock.goal_id)).goals[0]
    # A navigator still idle just after the goal went out has not had it yet.
    assert link.step(t + 2.0, status=_idle(t + 2.0)).goals == ()
    # Idle 5 s after it: it never had the goal, or has restarted since. The same goal
    # goes again under a new id, and that id is the one followed.
    (again,) = link.step(t + 6.5, status=_idle(t + 6.5)).goals
    assert again.pose == wp0.pose and again.purpose == wp0.purpose
    assert again.goal_id != wp0.goal_id and link.resent == 1
    assert link.step(t + 7.0, status=_idle(t + 7.0)).goals == ()  # not 5 s after the resend
    out = link.step(t + 8.0, status=_done(again.goal_id))
    assert out.goals[0].purpose == "waypoint 1"
    # A navigator that never takes the goal: after the resends, a failed goal (a missed
    # waypoint), and the patrol goes on.
    wp1 = out.goals[0]
    t1 = t + 8.0
    sent = [wp1]
    for k in range(1, 3):
        sent += link.step(t1 + 6.0 * k, status=_idle(t1 + 6.0 * k)).goals
    assert len(sent) == 3 and all(g.purpose == "waypoint 1" for g in sent)
    out = link.step(t1 + 30.0, status=_idle(t1 + 30.0))
    assert [g.purpose for g in out.goals] == ["pre-dock"]
