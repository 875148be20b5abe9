"""The planner benchmark function and the grid-search reference."""

from __future__ import annotations

import math

import numpy as np

from nodes.bench.planner_cases import run_planner_bench
from planner import gridsearch
from planner.costmap import build_costmap, raycast
from planner.global_planner import OmplPlannerConfig, seed_ompl


def _map() -> np.ndarray:
    p = np.zeros((80, 120))
    p[:2, :] = p[-2:, :] = p[:, :2] = p[:, -2:] = 1.0
    p[:50, 60:62] = 1.0
    return p


def test_grid_search_optimum_and_reachability() -> None:
    cm = build_costmap(np.zeros((40, 60)), 0.05)
    g = gridsearch.build_graph(cm)
    res = gridsearch.shortest_path(g, (20, 10), [(20, 50), (30, 50)])
    assert res[0] is not None and math.isclose(res[0].length_m, 2.0, rel_tol=1e-6)
    assert res[1] is not None and abs(res[1].length_m - math.hypot(2.0, 0.5)) < 0.02
    assert res[1].lattice_length_m >= res[1].length_m
    walled = np.zeros((40, 60))
    walled[:, 30] = 1.0
    cm2 = build_costmap(walled, 0.05)
    labels = gridsearch.components(cm2.free)
    assert labels[20, 5] != labels[20, 55]
    assert gridsearch.shortest_path(gridsearch.build_graph(cm2), (20, 5), [(20, 55)]) == [None]


def test_raycast() -> None:
    cm = build_costmap(_map(), 0.05)
    r = raycast(cm, (1.0, 1.0, 0.0), np.array([0.0, math.pi]))
    assert abs(r[0] - 2.0) < 0.06 and abs(r[1] - 0.9) < 0.06


def test_run_planner_bench_shape() -> None:
    seed_ompl(1234)
    cm = build_costmap(_map(), 0.05)
    res = run_planner_bench(
        [("toy", cm)],
        np.random.default_rng(0),
        pairs_per_map=3,
        planner_config=OmplPlannerConfig(refine_time_s=0.05),
        controller_steps=10,
    )
    by = {m["name"]: m for m in res}
    assert by["toy.success_rate"]["value"] == 100.0
    assert by["toy.path_length_ratio_median"]["value"] < 1.3
    # The grid A* plugin on the same pairs, at the thresholds the bench's targets state.
    assert by["toy.astar.success_rate"]["value"] == 100.0
    assert by["toy.astar.path_length_ratio_median"]["value"] <= 1.15
    assert by["toy.astar.cost_ratio_median"]["value"] <= 1.0 + 1e-6
    for m in res:
        assert set(m) == {"name", "value", "unit", "target"}
