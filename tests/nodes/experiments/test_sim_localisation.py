"""The simulation accuracy experiments (nodes/experiments/sim_localisation.py), quick mode.

The quick run (three trials of each kind, the west end of the corridor) is asserted at the
README's thresholds: every global-localisation and kidnapping trial converges, the patrol
map agrees with the truth on at least 97 % of its observed cells, and no cell out of the
sensor's reach is marked.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.physics import footprint_clearance_m
from nodes.cli import build_parser
from nodes.experiments import sim_localisation as ls
from nodes.runtime.worldfile import load_sim_config

CFG = load_sim_config()


@pytest.fixture(scope="module")
def quick() -> list[ls.Figure]:
    return ls.run(trials=3, seed=0, quick=True)


def _by_name(figures: list[ls.Figure]) -> dict[str, ls.Figure]:
    return {f.name: f for f in figures}


def test_quick_run_returns_every_figure_with_sane_values(quick: list[ls.Figure]) -> None:
    f = _by_name(quick)
    for name in (
        "tracking: position RMSE",
        "tracking: heading RMSE",
        "patrol map: observed cells agreeing with truth",
        "global localisation: within 10 m of travel, of 3",
        "kidnapping: recovered: within 20 m of travel, of 3",
    ):
        assert name in f, name
        assert f[name].target != "-"
    assert all(isinstance(x.value, float | int) for x in quick)
    assert f["patrol: distance driven"].value > 30.0
    assert f["patrol: rooms entered (door open)"].value >= 1
    assert f["patrol map: observed cells"].value > 10_000
    # The quick patrol stays at the west end: much of the office is beyond 20 m.
    assert f["patrol map: cells beyond range_max of the track"].value > 10_000
    table = ls.format_table("t", quick)
    assert "tracking: position RMSE" in table and "target" in table


def test_quick_run_meets_the_targets(quick: list[ls.Figure]) -> None:
    f = _by_name(quick)
    assert f["global localisation: within 10 m of travel, of 3"].value == 3
    assert f["kidnapping: recovered: within 20 m of travel, of 3"].value == 3
    assert f["patrol map: observed cells agreeing with truth"].value >= 97.0
    assert f["tracking: position RMSE"].value <= 0.05
    assert f["tracking: heading RMSE"].value <= 2.0
    out_of_reach = [x for x in quick if "not unknown" in x.name]
    assert len(out_of_reach) == 3  # beyond range_max, outside the building, sealed rooms
    assert all(x.value == 0 for x in out_of_reach), [(x.name, x.value) for x in out_of_reach]
    missed = [(x.name, x.value, x.target) for x in quick if x.met() is False]
    assert missed == []


def test_quick_run_is_deterministic(quick: list[ls.Figure]) -> None:
    again = ls.run(trials=3, seed=0, quick=True)
    assert [(f.name, f.unit, f.target) for f in again] == [(f.name, f.unit, f.target) for f in quick]
    for a, b in zip(again, quick, strict=True):
        assert a.value == b.value or (math.isnan(a.value) and math.isnan(b.value)), a.name


def test_laser_is_the_20m_ust10lx() -> None:
    laser = ls.laser_20m(CFG.laser)
    assert laser.num_beams == 1081
    assert math.isclose(laser.fov_rad, math.radians(270.0))
    assert laser.range_max_m == 20.0
    assert laser.mount_x_m == CFG.laser.mount_x_m  # the mount is kept


def _obstacles() -> np.ndarray:
    """Static segments, every open door leaf and every chair at every position."""
    w = CFG.world
    parts = [w.static_segments]
    parts.append(np.array([d.open_m for d in w.doors if d.open_m is not None]))
    for c in w.chairs:
        h = 0.5 * c.size_m
        for cx, cy in c.positions_m:
            x0, y0, x1, y1 = cx - h, cy - h, cx + h, cy + h
            parts.append(
                np.array([[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]])
            )
    return np.concatenate(parts)


def test_room_routes_keep_clear_of_furniture_chairs_and_door_leaves() -> None:
    seg = _obstacles()
    need = CFG.base.drive.radius_m + 0.1
    for door, front, inside in ls.ROOMS:
        pts = [front, *inside]
        for (ax, ay), (bx, by) in zip(pts[:-1], pts[1:], strict=True):
            for s in np.linspace(0.0, 1.0, 40):
                xy = (ax + s * (bx - ax), ay + s * (by - ay))
                assert footprint_clearance_m(seg, xy) >= need, (door, xy)


def test_converged_at_needs_the_error_to_stay_small() -> None:
    ok, travel = ls._converged_at([(0.0, 3.0, 0.1), (2.0, 0.1, 0.05), (4.0, 0.2, 0.0)], 10.0)
    assert ok and travel == 2.0
    ok, travel = ls._converged_at([(0.0, 0.1, 0.0), (2.0, 1.0, 0.0)], 10.0)
    assert not ok and math.isinf(travel)
    ok, travel = ls._converged_at([(0.0, 3.0, 0.0), (12.0, 0.1, 0.0)], 10.0)
    assert not ok and travel == 12.0
    ok, _ = ls._converged_at([(0.0, 0.1, math.radians(20))], 10.0)
    assert not ok


def test_figure_targets() -> None:
    assert ls.Figure("a", 0.04, "m", "<= 0.05").met() is True
    assert ls.Figure("a", 8, "trials", ">= 9").met() is False
    assert ls.Figure("a", 1.0, "m", "-").met() is None


def test_cli_subcommand_parses() -> None:
    args = build_parser().parse_args(
        ["experiment", "sim-localisation", "--trials", "4", "--seed", "7", "--quick"]
    )
    assert (args.trials, args.seed, args.quick, args.json) == (4, 7, True, None)
    assert args.func.__name__ == "cmd_experiment_sim_localisation"
