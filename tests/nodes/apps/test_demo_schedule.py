"""The demo's schedule (its patrols, and no patrol after them) and its reachability
check (a missed waypoint is the stack's failure only if the robot could get there)."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from nodes.apps.demo import (
    WAYPOINTS,
    DemoConfig,
    on_charger,
    reachable,
    schedule_end_s,
    summary_figures,
    waypoint_outcomes,
)


def _t(s: str) -> float:
    return datetime.fromisoformat(s).replace(tzinfo=UTC).timestamp()


def test_the_schedule_ends_at_the_slot_after_the_last_patrol(tmp_path) -> None:
    # From Wednesday 09:30, 4 a day at 7, 10, 15 and 19 h: day 1 has three, so the 28th
    # patrol of seven days is the eighth morning's 07:00, and 10:00 then is the end.
    cfg = DemoConfig(out=tmp_path, days=7, patrols_per_day=4)
    assert cfg.start.startswith("2016-03-09T09:30")
    assert schedule_end_s(cfg, _t("2016-03-09T09:30:00"), 0.0) == _t("2016-03-16T10:00:00")
    one = DemoConfig(out=tmp_path, days=1, patrols_per_day=4)
    assert schedule_end_s(one, _t("2016-03-09T09:30:00"), 0.0) == _t("2016-03-10T10:00:00")
    # An hour east of UTC: the same local times, an hour earlier in Unix time.
    assert schedule_end_s(one, _t("2016-03-09T08:30:00"), 3600.0) == _t("2016-03-10T09:00:00")


def test_reachable_needs_a_gap_wider_than_the_robot() -> None:
    """A wall across a 2 m x 1 m grid at x = 1 m with a gap: a disc of 0.2 m passes a
    0.6 m gap, not a 0.3 m one, and unknown cells block like walls."""
    res, origin = 0.05, (0.0, 0.0)
    g = np.zeros((20, 40), dtype=np.int8)
    g[:, 20] = 100
    wide, narrow, unknown = g.copy(), g.copy(), g.copy()
    wide[7:19, 20] = 0       # y 0.35..0.95: 12 cells; 10 of them clear of the walls' centres
    narrow[7:13, 20] = 0     # 6 cells
    unknown[7:19, 20] = -1
    a, b = (0.5, 0.5), (1.5, 0.5)
    assert reachable(wide, res, origin, a, b, 0.2)
    assert not reachable(narrow, res, origin, a, b, 0.2)
    assert not reachable(unknown, res, origin, a, b, 0.2)
    assert not reachable(g, res, origin, a, b, 0.2)
    assert reachable(g, res, origin, a, (0.6, 0.6), 0.2)
    assert not reachable(wide, res, origin, a, (5.0, 0.5), 0.2)  # off the grid


class _Observer:
    """The observer's queries that :func:`waypoint_outcomes` and the figures use, from
    literals."""

    def __init__(self, goals, truth) -> None:
        self._goals, self._truth = goals, truth

    def goal_outcomes(self):
        return self._goals

    def truth_at(self, t: float):
        return self._truth

    def real_time_factor(self) -> float:
        return 12.0


class _World:
    """A 10 m x 10 m room split at x = 8.5 m by a wall whose door (y 6.5..7.5) is shut
    from t = 100 s on."""

    def rasterise(self, t, res, origin, shape):
        g = np.zeros(shape, dtype=np.int8)
        g[:, 170] = 100
        if t < 100.0:
            g[130:150, 170] = 0
        return g


def test_a_missed_waypoint_counts_against_the_stack_only_if_it_was_reachable() -> None:
    office_a = WAYPOINTS[1]
    goals = [
        (("1.0", 10.0, *office_a[:2], "map"), (5, "no_path", 0, 20.0)),      # door open
        (("2.0", 200.0, *office_a[:2], "map"), (5, "no_path", 2, 210.0)),    # door shut
        (("3.0", 90.0, *office_a[:2], "map"), (5, "no_path", 0, 150.0)),     # shut on the way
        (("4.0", 300.0, *WAYPOINTS[0][:2], "map"), (4, "", 0, 320.0)),        # reached
        (("5.0", 400.0, 1.15, 9.75, "map"), (5, "stuck", 3, 420.0)),          # not a waypoint
        (("6.0", 500.0, *WAYPOINTS[2][:2], "map"), None),                     # not ended
    ]
    obs = _Observer(goals, (9.5, 7.0))  # the robot east of the wall, office_a west of it
    out = waypoint_outcomes(obs, _World(), (0.0, 0.0), (200, 200), 0.35)  # type: ignore[arg-type]
    assert [(w["goal_id"], w["reached"], w["reachable"]) for w in out] == [
        ("1.0", False, True), ("2.0", False, False), ("3.0", False, False), ("4.0", True, True)]
    figs = {f.name: f for f in summary_figures(DemoConfig(out=Path("x")), [], obs, {}, out)}  # type: ignore[arg-type]
    assert figs["waypoints missed though reachable"].value == 1.0
    assert figs["waypoints missed though reachable"].met() is False
    assert figs["waypoints missed behind a shut door"].value == 2.0
    assert figs["recoveries before an unreachable waypoint failed, most"].value == 2.0


class _Truth:
    """An observer whose ground truth is one pose at every time."""

    def __init__(self, pose: tuple[float, float, float] | None) -> None:
        self.pose = pose

    def truth_pose_at(self, t: float, max_gap_s: float = 1.0):
        return self.pose


def test_docked_means_on_the_charger_by_ground_truth() -> None:
    # The robot description's dock: (0.55, 9.75, 0), within 0.1 m and 0.2 rad.
    assert on_charger(_Truth((0.57, 9.76, 0.05)), 0.0)
    # A seed-1 run's patrol ended "docked" 2 cm from the dock pose but 0.2003 rad
    # askew, where the contacts had opened again.
    assert not on_charger(_Truth((0.574, 9.750, -0.2003)), 0.0)
    assert not on_charger(_Truth((0.70, 9.75, 0.0)), 0.0)
    assert not on_charger(_Truth((0.55, 9.75, math.pi)), 0.0)
    assert not on_charger(_Truth(None), 0.0)  # no ground truth: not shown docked
