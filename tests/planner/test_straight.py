"""The straight move onto and off the charger, on unicycle kinematics."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.seams import Scan
from planner.straight import StraightMove, StraightMoveConfig

DT = 0.1
CFG = StraightMoveConfig()


def drive(move: StraightMove, pose: tuple[float, float, float], scan: Scan | None = None,
          steps: int = 600,
          contacts: Callable[[tuple[float, float, float]], bool] | None = None,
          ) -> tuple[tuple[float, float, float], list, float]:
    """Unicycle kinematics under the move; ``contacts`` gives the charger's report at a
    pose (None: the base reports none)."""
    x, y, yaw = pose
    t = 0.0
    trace = []
    for _ in range(steps):
        docked = None if contacts is None else contacts((x, y, yaw))
        s = move.step((x, y, yaw), t, scan, docked)
        trace.append(s)
        if s.done or s.failure:
            break
        x += s.v_mps * math.cos(yaw) * DT
        y += s.v_mps * math.sin(yaw) * DT
        yaw = math.remainder(yaw + s.w_radps * DT, 2 * math.pi)
        t += DT
    return (x, y, yaw), trace, t


def test_docking_backs_onto_the_charger_without_turning_round() -> None:
    dock, predock = (0.55, 9.75, 0.0), (1.15, 9.75, 0.0)
    move = StraightMove(CFG, predock, dock, 0.35, 0.0)
    assert move.reverse
    end, trace, _ = drive(move, predock)
    assert trace[-1].done
    assert math.hypot(end[0] - dock[0], end[1] - dock[1]) <= CFG.position_tolerance_m + 0.02
    assert abs(end[2]) <= CFG.yaw_tolerance_rad
    assert all(s.v_mps <= 0.0 for s in trace)


def test_undocking_drives_forward() -> None:
    move = StraightMove(CFG, (0.55, 9.75, 0.0), (1.15, 9.75, 0.0), 0.35, 0.0)
    assert not move.reverse
    end, trace, _ = drive(move, (0.55, 9.75, 0.0))
    assert trace[-1].done and all(s.v_mps >= 0.0 for s in trace)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.2, 1.5), st.floats(-math.pi, math.pi), st.floats(-0.1, 0.1),
       st.floats(-0.3, 0.3), st.booleans())
def test_arrives_from_an_imperfect_start(length: float, line_yaw: float, lateral: float,
                                         heading_error: float, backwards: bool) -> None:
    goal = (0.0, 0.0, line_yaw)
    sx = -length * math.cos(line_yaw) - lateral * math.sin(line_yaw)
    sy = -length * math.sin(line_yaw) + lateral * math.cos(line_yaw)
    yaw = line_yaw + heading_error + (math.pi if backwards else 0.0)
    move = StraightMove(CFG, (sx, sy, line_yaw), goal, 0.35, 0.0)
    end, trace, _ = drive(move, (sx, sy, yaw))
    assert trace[-1].done, trace[-1].message
    assert math.hypot(end[0], end[1]) <= CFG.position_tolerance_m + 0.02
    assert abs(math.remainder(end[2] - line_yaw, 2 * math.pi)) <= CFG.yaw_tolerance_rad


def _wall_ahead(distance_m: float) -> Scan:
    angles = np.linspace(-2.0, 2.0, 81)
    ranges = np.where(np.abs(angles) < 0.3, distance_m / np.cos(angles), np.inf)
    return Scan(ranges, angles, (0.15, 0.0, 0.0), 0.05, 10.0)


def test_forward_stops_for_what_the_laser_sees_and_times_out() -> None:
    move = StraightMove(CFG, (0.0, 0.0, 0.0), (0.6, 0.0, 0.0), 0.35, 0.0)
    end, trace, t = drive(move, (0.0, 0.0, 0.0), _wall_ahead(0.5))
    assert trace[-1].failure == "stuck"
    assert t >= CFG.timeout_s - DT and end[0] < 0.01
    # Nothing in the corridor: it goes.
    move = StraightMove(CFG, (0.0, 0.0, 0.0), (0.6, 0.0, 0.0), 0.35, 0.0)
    assert drive(move, (0.0, 0.0, 0.0), _wall_ahead(3.0))[1][-1].done


def test_far_off_the_line_is_a_failure() -> None:
    move = StraightMove(CFG, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.35, 0.0)
    s = move.step((0.5, 0.5, 0.0), 1.0)
    assert s.failure == "stuck" and "off the straight line" in s.message


def test_docking_ends_when_the_charger_reports_contact() -> None:
    move = StraightMove(CFG, (1.15, 9.75, 0.0), (0.55, 9.75, 0.0), 0.35, 0.0)
    assert move.step((1.15, 9.75, 0.0), 0.0, docked=False).v_mps < 0
    # The estimate says 10 cm to go; the contacts say the robot is on the charger: it
    # seats itself a few centimetres further, slowly, and is done.
    s = move.step((0.65, 9.75, 0.0), 1.0, docked=True)
    assert not s.done and -CFG.speed_mps / 2 < s.v_mps < 0
    s = move.step((0.60, 9.75, 0.0), 1.5, docked=True)
    assert s.done and s.v_mps == 0.0 and "charger" in s.message
    # Undocking starts on the charger: its contacts do not end the move.
    off = StraightMove(CFG, (0.55, 9.75, 0.0), (1.15, 9.75, 0.0), 0.35, 0.0)
    assert off.step((0.55, 9.75, 0.0), 0.0, docked=True).v_mps > 0


def _dock_with_contact_at(contact_x: float, onto_charger: bool = True,
                          steps: int = 900) -> tuple[float, list]:
    """Back from the pre-dock pose onto a charger whose contacts close at ``contact_x``
    of the estimate (the estimate being off along the corridor)."""
    move = StraightMove(CFG, (1.15, 9.75, 0.0), (0.55, 9.75, 0.0), 0.35, 0.0,
                        onto_charger=onto_charger)
    x, t, trace = 1.15, 0.0, []
    for _ in range(steps):
        s = move.step((x, 9.75, 0.0), t, docked=x <= contact_x)
        trace.append(s)
        if s.done or s.failure:
            break
        x += s.v_mps * DT
        t += DT
    return x, trace


def test_docking_short_by_the_estimate_looks_on_for_the_contacts() -> None:
    # The estimate is 12 cm behind the truth: it reaches the dock pose while the robot
    # is still short of the contacts, and goes on slowly until they close.
    x, trace = _dock_with_contact_at(0.55 - 0.12)
    assert trace[-1].done and "charger reports contact" in trace[-1].message
    assert 0.55 - 0.12 - CFG.seat_m - 0.02 <= x <= 0.55 - 0.12
    assert any("looking for the charger" in s.message for s in trace)


def test_docking_without_any_contact_fails_rather_than_counting_as_docked() -> None:
    x, trace = _dock_with_contact_at(-10.0)
    assert trace[-1].failure == "no_contact" and not trace[-1].done
    assert 0.55 - CFG.contact_search_m - 0.02 <= x <= 0.55 - CFG.contact_search_m + 0.02


def _on_charger(pose: tuple[float, float, float], dock: tuple[float, float, float]) -> bool:
    """The simulated charger's contacts: within 0.1 m and 0.2 rad of the dock pose."""
    return (math.hypot(pose[0] - dock[0], pose[1] - dock[1]) <= 0.1
            and abs(math.remainder(pose[2] - dock[2], 2 * math.pi)) <= 0.2)


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.12, 0.12), st.floats(0.4, 0.7), st.floats(-0.1, 0.1))
def test_docking_meets_the_chargers_axis_from_beside_it(lateral: float, out: float,
                                                        heading_error: float) -> None:
    # The pre-dock goal was reached some centimetres beside the charger's axis. Backing
    # along the line from there, 8 cm beside it and 0.4 m out arrives 11 degrees askew,
    # at the edge of what the contacts take: they close, and open again as it seats.
    dock = (0.55, 9.75, 0.0)
    start = (dock[0] + out, dock[1] + lateral, heading_error)
    move = StraightMove(CFG, start, dock, 0.35, 0.0, onto_charger=True)
    (x, y, yaw), trace, _ = drive(move, start, steps=900,
                                  contacts=lambda p: _on_charger(p, dock))
    assert trace[-1].done, trace[-1].message
    assert _on_charger((x, y, yaw), dock)
    assert abs(yaw) <= 0.08 and abs(y - dock[1]) <= 0.02
    assert all(s.v_mps <= 0.0 for s in trace)


def test_a_contact_lost_while_seating_is_looked_for_and_not_counted_as_docked() -> None:
    move = StraightMove(CFG, (1.15, 9.75, 0.0), (0.55, 9.75, 0.0), 0.35, 0.0,
                        onto_charger=True)
    assert move.step((1.15, 9.75, 0.0), 0.0, docked=False).v_mps < 0
    assert move.step((0.65, 9.75, 0.0), 1.0, docked=True).v_mps < 0
    # Past the seating distance, with the contacts open again: not done, it goes on.
    s = move.step((0.60, 9.75, 0.0), 1.5, docked=False)
    assert not s.done and not s.failure and s.v_mps < 0 and "lost" in s.message
    # They close again: done.
    assert move.step((0.58, 9.75, 0.0), 2.0, docked=True).done
    # They never close again: it fails, and the caller tries again.
    move = StraightMove(CFG, (1.15, 9.75, 0.0), (0.55, 9.75, 0.0), 0.35, 0.0,
                        onto_charger=True)
    move.step((1.15, 9.75, 0.0), 0.0, docked=False)
    move.step((0.65, 9.75, 0.0), 1.0, docked=True)
    x, t, s = 0.65, 1.0, None
    for _ in range(400):
        t += DT
        s = move.step((x, 9.75, 0.0), t, docked=False)
        if s.done or s.failure:
            break
        x += s.v_mps * DT
    assert s is not None and s.failure == "no_contact" and not s.done
    assert 0.65 - x == pytest.approx(CFG.seat_m + CFG.contact_search_m, abs=0.02)


def test_a_straight_move_elsewhere_arrives_without_contacts() -> None:
    # Not the charger (an undock after a failed docking starts off it, too): arrival by
    # the estimate ends the move, contacts or not.
    x, trace = _dock_with_contact_at(-10.0, onto_charger=False)
    assert trace[-1].done and abs(x - 0.55) <= CFG.position_tolerance_m + 0.01


def test_a_clock_jump_between_steps_is_not_time_spent_driving() -> None:
    # The demo warps the sim clock while docked; the undock goal can reach the controller
    # on the new clock while its own clock still reads the old one (seen in CI: the
    # undock failed "stuck" 50 ms after the goal, and the patrol never left the dock).
    move = StraightMove(CFG, (0.0, 0.0, 0.0), (0.6, 0.0, 0.0), 0.35, 1000.0)
    first = move.step((0.0, 0.0, 0.0), 1000.0 + 10_657.0)
    assert not first.failure and first.v_mps > 0.0
    assert move.elapsed_s <= CFG.max_step_s
    # A clock that steps back counts nothing either.
    assert not move.step((0.0, 0.0, 0.0), 900.0).failure
    # Time actually spent still counts: it times out after timeout_s of steps.
    move = StraightMove(CFG, (0.0, 0.0, 0.0), (0.6, 0.0, 0.0), 0.35, 0.0)
    end, trace, t = drive(move, (0.0, 0.0, 0.0), _wall_ahead(0.5))
    assert trace[-1].failure == "stuck" and t >= CFG.timeout_s - DT


def test_a_hold_does_not_count_towards_the_time_limit() -> None:
    move = StraightMove(CFG, (0.0, 0.0, 0.0), (0.6, 0.0, 0.0), 0.35, 0.0)
    move.step((0.0, 0.0, 0.0), 0.0, _wall_ahead(0.5))
    move.held_until(25.0)
    # 29.4 s of steps after a 25 s hold: under the 30 s limit only if the hold is
    # excluded (the clock-jump clamp alone would count a second of it).
    for k in range(1, 295):
        assert not move.step((0.0, 0.0, 0.0), 25.0 + 0.1 * k, _wall_ahead(0.5)).failure


def _corridor_scan(pose: tuple[float, float, float], south_y: float = 9.0,
                   north_y: float = 10.5) -> Scan:
    """The corridor's two long walls (map y = south_y, north_y) seen from ``pose``."""
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 541)
    lx = 0.15
    ly_map = pose[1] + lx * math.sin(pose[2])
    s = np.sin(pose[2] + angles)
    with np.errstate(divide="ignore"):
        r = np.where(s < -1e-3, (south_y - ly_map) / s,
                     np.where(s > 1e-3, (north_y - ly_map) / s, np.inf))
    return Scan(np.minimum(r, 9.9), angles, (lx, 0.0, 0.0), 0.05, 10.0)


def test_an_undock_that_faces_the_corridors_wall_turns_back_to_the_line() -> None:
    """An alignment overshot to 26 degrees off the line puts the corridor's wall in the
    swept box ahead of the robot: it turns back to the line and drives, rather than
    waiting for the wall to go until the move's time is up."""
    move = StraightMove(CFG, (0.59, 9.74, 0.0), (1.15, 9.75, 0.0), 0.35, 0.0)
    # The alignment ends on a late pose that says the robot faces along the line ...
    first = move.step((0.59, 9.74, 0.0), 0.0, _corridor_scan((0.59, 9.74, 0.0)))
    assert first.message == "driving straight"
    # ... while it has turned on to 26 degrees off it.
    x, y, yaw = 0.59, 9.74, math.radians(-26.0)
    t, trace = DT, []
    for _ in range(300):
        s = move.step((x, y, yaw), t, _corridor_scan((x, y, yaw)))
        trace.append(s)
        if s.done or s.failure:
            break
        x += s.v_mps * math.cos(yaw) * DT
        y += s.v_mps * math.sin(yaw) * DT
        yaw += s.w_radps * DT
        t += DT
    assert trace[-1].done, trace[-1].message
    assert not any("waiting" in s.message for s in trace)
    assert abs(x - 1.15) <= CFG.position_tolerance_m + 0.02 and t < 15.0


def test_turning_on_a_late_pose_does_not_overshoot_by_the_lag_times_full_rate() -> None:
    """The pose the move steers by is 0.5 s old. Starting 5.5 degrees off the line, the
    true heading never gets more than 5 degrees off it the other way (at a full 0.5 rad/s
    the lag alone would carry it 14 degrees past)."""
    lag = 5  # steps of DT
    move = StraightMove(CFG, (0.59, 9.74, 0.0), (1.15, 9.75, 0.0), 0.35, 0.0)
    x, y, yaw = 0.59, 9.74, math.radians(5.5)
    history = [(x, y, yaw)] * lag
    t, worst = 0.0, 0.0
    for _ in range(300):
        s = move.step(history[-lag], t)
        if s.done or s.failure:
            break
        x += s.v_mps * math.cos(yaw) * DT
        y += s.v_mps * math.sin(yaw) * DT
        yaw += s.w_radps * DT
        history.append((x, y, yaw))
        worst = min(worst, yaw)
        t += DT
    assert s.done, s.message
    assert math.degrees(worst) > -5.0


def test_a_small_heading_error_is_turned_slowly() -> None:
    move = StraightMove(CFG, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.35, 0.0)
    assert move.step((0.0, 0.0, 0.1), 0.0).w_radps == -CFG.heading_gain * 0.1
    assert move.step((0.0, 0.0, 0.06), 0.1).w_radps == -CFG.min_yaw_rate_radps
    assert move.step((0.0, 0.0, 1.0), 0.2).w_radps == -CFG.yaw_rate_radps
