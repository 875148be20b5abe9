"""Grid A* (the ``astar`` plugin): free, optimal on the lattice, typed failures,
deterministic, and no worse than the lattice path after corner pulling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planner.astar import AStarPlanner, AStarPlannerConfig
from planner.costmap import Costmap, CostmapConfig, build_costmap
from planner.seams import Plan, PlanFailed, PlanFailure

RES = 0.05
#: No inflation beyond the footprint: the property tests' random walls stay passable.
CM_CFG = CostmapConfig(inscribed_margin_m=0.0, inflation_radius_m=0.2)


def _room(width_m: float, height_m: float) -> np.ndarray:
    h, w = int(height_m / RES), int(width_m / RES)
    p = np.zeros((h, w))
    p[:2, :] = p[-2:, :] = p[:, :2] = p[:, -2:] = 1.0
    return p


def _wall_map() -> Costmap:
    """8 m x 4 m with a wall at x = 4 m open only at y 3.0-3.8 m."""
    p = _room(8.0, 4.0)
    p[: int(3.0 / RES), int(4.0 / RES) - 1: int(4.0 / RES) + 1] = 1.0
    return build_costmap(p, RES, config=CM_CFG, robot_radius_m=0.2)


def _dense_free(cm: Costmap, waypoints: list[tuple[float, float, float]]) -> bool:
    xy = np.array([(w[0], w[1]) for w in waypoints])
    seg = np.diff(xy, axis=0)
    t = np.linspace(0.0, 1.0, 50)[None, :, None]
    pts = (xy[:-1, None, :] + seg[:, None, :] * t).reshape(-1, 2)
    return bool(cm.is_free(pts[:, 0], pts[:, 1]).all())


def test_plans_through_the_gap_collision_free_with_its_ends() -> None:
    cm = _wall_map()
    plan = AStarPlanner(costmap=cm).plan((1.0, 1.0, 0.0), (7.0, 1.0, math.pi))
    assert isinstance(plan, Plan) and plan.planner == "astar"
    assert plan.waypoints[0] == (1.0, 1.0, 0.0) and plan.waypoints[-1] == (7.0, 1.0, math.pi)
    assert _dense_free(cm, plan.waypoints)
    assert max(w[1] for w in plan.waypoints) > 2.9  # through the gap
    steps = np.hypot(*np.diff(np.array([w[:2] for w in plan.waypoints]), axis=0).T)
    assert steps.max() <= 0.1 + 1e-9
    assert plan.length_m == pytest.approx(float(steps.sum()), rel=1e-9)


def test_typed_failures() -> None:
    cm = _wall_map()
    planner = AStarPlanner(AStarPlannerConfig(start_escape_m=0.0), costmap=cm)
    inside = (4.0, 1.0, 0.0)
    assert planner.plan(inside, (7.0, 1.0, 0.0)).failure is PlanFailure.START_OCCUPIED
    assert planner.plan((1.0, 1.0, 0.0), inside).failure is PlanFailure.GOAL_OCCUPIED
    assert planner.plan((99.0, 1.0, 0.0), (7.0, 1.0, 0.0)).failure is PlanFailure.START_OCCUPIED
    assert planner.plan((math.nan, 1.0, 0.0), (7.0, 1.0, 0.0)).failure is \
        PlanFailure.START_OCCUPIED
    p = _room(8.0, 4.0)
    p[:, int(4.0 / RES) - 1: int(4.0 / RES) + 1] = 1.0  # no gap
    closed = AStarPlanner(costmap=build_costmap(p, RES, config=CM_CFG, robot_radius_m=0.2))
    got = closed.plan((1.0, 1.0, 0.0), (7.0, 1.0, 0.0))
    assert isinstance(got, PlanFailed) and got.failure is PlanFailure.NO_PATH


def test_a_start_in_the_inflated_zone_escapes_to_the_nearest_free_cell() -> None:
    cm = _wall_map()
    start = (3.8, 1.0, 0.0)  # within the robot radius (0.2 m) of the wall at 3.95 m
    assert not bool(cm.is_free(start[0], start[1]))
    plan = AStarPlanner(costmap=cm).plan(start, (1.0, 1.0, 0.0))
    assert isinstance(plan, Plan) and plan.waypoints[0] == start
    assert _dense_free(cm, plan.waypoints[2:])


def test_cost_weight_trades_length_for_clearance() -> None:
    """A 1.0 m door beside a 3 m opening: weighted, the plan takes the wide way."""
    p = _room(10.0, 6.0)
    x = slice(int(5.0 / RES) - 1, int(5.0 / RES) + 1)
    p[:, x] = 1.0
    p[int(1.0 / RES): int(2.0 / RES), x] = 0.0
    p[int(3.0 / RES): int(5.9 / RES), x] = 0.0
    cm = build_costmap(p, RES, config=CostmapConfig(inflation_radius_m=1.0), robot_radius_m=0.3)
    mean_y = {}
    for w in (0.0, 10.0):
        plan = AStarPlanner(AStarPlannerConfig(cost_weight=w), costmap=cm).plan(
            (1.0, 1.5, 0.0), (9.0, 1.5, 0.0))
        assert isinstance(plan, Plan)
        mid = [wp[1] for wp in plan.waypoints if abs(wp[0] - 5.0) < 0.1]
        mean_y[w] = float(np.mean(mid))
    assert mean_y[0.0] < 2.0 < 3.0 < mean_y[10.0]


def _lattice_distance(cm: Costmap, a: tuple[int, int], b: tuple[int, int]) -> float:
    """Dijkstra on the 8-connected lattice of free cells, a diagonal only where both
    cells beside it are free (m; inf when unreachable)."""
    free = cm.free
    h, w = free.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, vals = [], [], []
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == dc == 0:
                continue
            for r in range(max(0, -dr), min(h, h - dr)):
                for c in range(max(0, -dc), min(w, w - dc)):
                    if not (free[r, c] and free[r + dr, c + dc]):
                        continue
                    if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                        continue
                    rows.append(idx[r, c])
                    cols.append(idx[r + dr, c + dc])
                    vals.append(math.hypot(dr, dc) * cm.resolution_m)
    g = coo_matrix((vals, (rows, cols)), shape=(h * w, h * w)).tocsr()
    return float(dijkstra(g, indices=idx[a])[idx[b]])


@st.composite
def _maps(draw: st.DrawFn) -> tuple[Costmap, tuple[int, int], tuple[int, int]]:
    """A 2 m x 2 m room with a few random wall blocks, and two free cells."""
    p = _room(2.0, 2.0)
    h, w = p.shape
    for _ in range(draw(st.integers(0, 4))):
        r = draw(st.integers(2, h - 8))
        c = draw(st.integers(2, w - 8))
        p[r: r + draw(st.integers(1, 20)), c: c + draw(st.integers(1, 6))] = 1.0
    cm = build_costmap(p, RES, config=CM_CFG, robot_radius_m=0.1)
    free = np.argwhere(cm.free)
    i = draw(st.integers(0, len(free) - 1))
    j = draw(st.integers(0, len(free) - 1))
    return cm, (int(free[i][0]), int(free[i][1])), (int(free[j][0]), int(free[j][1]))


@settings(max_examples=40, deadline=None)
@given(_maps())
def test_optimal_on_the_lattice_free_and_deterministic(case) -> None:
    cm, a, b = case
    start = tuple(float(v) for v in cm.cell_to_world(*a)) + (0.0,)
    goal = tuple(float(v) for v in cm.cell_to_world(*b)) + (0.0,)
    raw = AStarPlanner(AStarPlannerConfig(cost_weight=0.0, smooth=False), costmap=cm)
    ref = _lattice_distance(cm, a, b)
    got = raw.plan(start, goal)
    if not math.isfinite(ref):
        assert isinstance(got, PlanFailed) and got.failure is PlanFailure.NO_PATH
        return
    assert isinstance(got, Plan)
    # The octile heuristic is admissible: the lattice optimum, no shorter than a straight line.
    assert got.length_m == pytest.approx(ref, abs=1e-6)
    assert got.length_m >= math.dist(start[:2], goal[:2]) - 1e-9
    assert _dense_free(cm, got.waypoints)
    smooth = AStarPlanner(AStarPlannerConfig(cost_weight=0.0), costmap=cm)
    pulled = smooth.plan(start, goal)
    assert isinstance(pulled, Plan) and _dense_free(cm, pulled.waypoints)
    assert pulled.cost <= got.cost + 1e-6
    assert smooth.plan(start, goal).waypoints == pulled.waypoints


def test_keeps_the_previous_costmap_tables() -> None:
    a, b = _wall_map(), build_costmap(_room(4.0, 4.0), RES, config=CM_CFG, robot_radius_m=0.2)
    planner = AStarPlanner(costmap=a)
    first = planner._current
    planner.set_costmap(b)
    planner.set_costmap(a)
    assert planner._current is first and planner.costmap is a


def test_config_refuses_bad_values() -> None:
    for bad in ({"cost_weight": -1.0}, {"waypoint_spacing_m": 0.0},
                {"start_escape_m": math.inf}, {"time_budget_s": 0.0}):
        with pytest.raises(ValueError):
            AStarPlannerConfig(**bad)
