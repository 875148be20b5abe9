"""Planner benchmark (pure): plan time, success, path quality, controller step time.

:func:`run_planner_bench` takes costmaps and a numpy ``Generator`` and returns a list of
``{"name", "value", "unit", "target"}`` dicts; it prints nothing. For each map:

* ``<map>.plan_time_first_solution_median``: median wall time from the query to
  OMPL's first exact solution, over random start/goal pairs (target ≤ 100 ms).
* ``<map>.success_rate``: share of pairs, all of which the grid search proves reachable,
  that the planner solves within its time budget (target 100 %).
* ``<map>.path_length_ratio_median`` / ``_p90``: final path length over the grid-search
  optimum (:mod:`planner.gridsearch`; an upper bound on the true optimum, so the ratio
  errs against the planner). Target ≤ 1.15. Note that the planner optimises length
  *plus* costmap cost, so it trades some length for clearance by design.
* ``<map>.controller_step_time_median`` / ``_p99``: one :class:`DwaController` step
  with a 1081-beam scan ray-cast in the map (target ≤ 5 ms).
* ``<map>.astar.*``: the ``astar`` plugin (:mod:`planner.astar`) on the same pairs:
  ``plan_time_median`` / ``_max`` (the whole query, search and corner pulling; target
  ≤ 100 ms), ``success_rate`` (100 %), ``path_length_ratio_median`` / ``_p90``
  (≤ 1.15), and ``cost_ratio_median``, its objective over OMPL's on the pairs both
  solve (below 1: A* found the cheaper path).

OMPL (through nanobind) prints reference-leak reports when the interpreter exits. A
command-line wrapper should keep them from users: flush its output and leave with
``os._exit(code)`` (skipping interpreter finalisation, where nanobind prints them), as
:func:`main` does, or run the benchmark in a child process and drop its stderr lines
that start with ``nanobind:`` or `` - leaked``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from planner import gridsearch
from planner.astar import AStarPlanner, AStarPlannerConfig
from planner.costmap import Costmap, raycast
from planner.global_planner import OmplPlanner, OmplPlannerConfig, StateSpaceType
from planner.local import DwaConfig, DwaController
from planner.seams import PlanFailed, Scan

__all__ = ["run_planner_bench"]

Metric = dict[str, object]


def _metric(name: str, value: float, unit: str, target: str | None) -> Metric:
    return {"name": name, "value": float(value), "unit": unit, "target": target}


def _sample_pairs(
    costmap: Costmap,
    planner: OmplPlanner,
    rng: np.random.Generator,
    n: int,
    min_separation_m: float,
) -> list[tuple[tuple[int, int], tuple[int, int], float]]:
    """Start/goal cells in one 4-connected free component (so provably reachable),
    both valid for the planner, at least ``min_separation_m`` apart, with a start yaw."""
    labels = gridsearch.components(costmap.free)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    cells = np.argwhere(labels == int(np.argmax(sizes)))
    out: list[tuple[tuple[int, int], tuple[int, int], float]] = []
    for _ in range(200 * n):
        if len(out) >= n or len(cells) < 2:
            break
        a, b = cells[rng.integers(len(cells), size=2)]
        ax, ay = costmap.cell_to_world(a[0], a[1])
        bx, by = costmap.cell_to_world(b[0], b[1])
        if math.hypot(float(bx - ax), float(by - ay)) < min_separation_m:
            continue
        yaw = float(rng.uniform(-math.pi, math.pi))
        if planner.is_valid((float(ax), float(ay), yaw)) and planner.is_valid(
            (float(bx), float(by), yaw)
        ):
            out.append(((int(a[0]), int(a[1])), (int(b[0]), int(b[1])), yaw))
    return out


def run_planner_bench(
    maps: Sequence[tuple[str, Costmap]],
    rng: np.random.Generator,
    pairs_per_map: int = 20,
    planner_config: OmplPlannerConfig | None = None,
    controller_config: DwaConfig | None = None,
    controller_steps: int = 200,
    min_separation_m: float = 2.0,
    astar_config: AStarPlannerConfig | None = None,
) -> list[Metric]:
    """Run the benchmark (see the module docstring) and return its metrics."""
    pcfg = planner_config or OmplPlannerConfig()
    acfg = astar_config or AStarPlannerConfig(cost_weight=pcfg.cost_weight)
    ctrl = DwaController(controller_config)
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 1081)
    results: list[Metric] = []
    for name, cm in maps:
        # OMPL's own success: its grid fallback is the A* measured beside it.
        planner = OmplPlanner(replace(pcfg, grid_fallback_s=0.0), costmap=cm)
        astar = AStarPlanner(acfg, costmap=cm)
        graph = gridsearch.build_graph(cm)
        pairs = _sample_pairs(cm, planner, rng, pairs_per_map, min_separation_m)
        first_s: list[float] = []
        ratios: list[float] = []
        a_time: list[float] = []
        a_ratios: list[float] = []
        cost_ratios: list[float] = []
        ok = a_ok = 0
        for a, b, yaw in pairs:
            sx, sy = (float(v) for v in cm.cell_to_world(a[0], a[1]))
            gx, gy = (float(v) for v in cm.cell_to_world(b[0], b[1]))
            ref = gridsearch.shortest_path(graph, a, [b])[0]
            ref_len = ref.length_m if ref is not None and ref.length_m > 0 else math.nan
            plan = planner.plan((sx, sy, yaw), (gx, gy, yaw))
            if not isinstance(plan, PlanFailed):
                ok += 1
                first_s.append(plan.time_to_first_solution_s)
                ratios.append(plan.length_m / ref_len)
            other = astar.plan((sx, sy, yaw), (gx, gy, yaw))
            if not isinstance(other, PlanFailed):
                a_ok += 1
                a_time.append(other.planning_time_s)
                a_ratios.append(other.length_m / ref_len)
                if not isinstance(plan, PlanFailed) and plan.cost > 0:
                    cost_ratios.append(other.cost / plan.cost)
        ratios = [r for r in ratios if math.isfinite(r)]
        a_ratios = [r for r in a_ratios if math.isfinite(r)]
        n = max(len(pairs), 1)
        results += [
            _metric(f"{name}.pairs", len(pairs), "count", None),
            _metric(
                f"{name}.plan_time_first_solution_median",
                1e3 * float(np.median(first_s)) if first_s else math.nan,
                "ms",
                "<= 100",
            ),
            _metric(f"{name}.success_rate", 100.0 * ok / n, "%", "100"),
            _metric(
                f"{name}.path_length_ratio_median",
                float(np.median(ratios)) if ratios else math.nan,
                "x",
                "<= 1.15",
            ),
            _metric(
                f"{name}.path_length_ratio_p90",
                float(np.percentile(ratios, 90)) if ratios else math.nan,
                "x",
                None,
            ),
        ]
        results += [
            _metric(f"{name}.astar.plan_time_median", _ms_median(a_time), "ms", "<= 100"),
            _metric(f"{name}.astar.plan_time_max", 1e3 * max(a_time) if a_time else math.nan,
                    "ms", None),
            _metric(f"{name}.astar.success_rate", 100.0 * a_ok / n, "%", "100"),
            _metric(f"{name}.astar.path_length_ratio_median", _median(a_ratios), "x", "<= 1.15"),
            _metric(f"{name}.astar.path_length_ratio_p90",
                    float(np.percentile(a_ratios, 90)) if a_ratios else math.nan, "x", None),
            _metric(f"{name}.astar.cost_ratio_median", _median(cost_ratios), "x", None),
        ]
        results += _controller_bench(name, cm, planner, ctrl, angles, rng, controller_steps)
    return results


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else math.nan


def _ms_median(values_s: list[float]) -> float:
    return 1e3 * _median(values_s)


def _controller_bench(
    name: str,
    cm: Costmap,
    planner: OmplPlanner,
    ctrl: DwaController,
    angles: npt.NDArray[np.float64],
    rng: np.random.Generator,
    steps: int,
) -> list[Metric]:
    free = np.argwhere(cm.free)
    times: list[float] = []
    plan_xy: npt.NDArray[np.float64] | None = None
    for _ in range(50):
        a, b = free[rng.integers(len(free), size=2)]
        sx, sy = (float(v) for v in cm.cell_to_world(a[0], a[1]))
        gx, gy = (float(v) for v in cm.cell_to_world(b[0], b[1]))
        plan = planner.plan((sx, sy, 0.0), (gx, gy, 0.0))
        if isinstance(plan, PlanFailed):
            continue
        plan_xy = np.array(plan.waypoints)
        break
    if plan_xy is None:
        return [_metric(f"{name}.controller_step_time_median", math.nan, "ms", "<= 5")]
    idx = rng.integers(len(plan_xy), size=steps)
    for i in idx:
        pose = (float(plan_xy[i, 0]), float(plan_xy[i, 1]), float(plan_xy[i, 2]))
        ranges = raycast(cm, pose, angles)
        # A few invalid beams, as real scanners produce.
        ranges[rng.integers(len(ranges), size=10)] = np.nan
        scan = Scan(ranges, angles)
        t0 = time.perf_counter()
        ctrl.compute(pose, (0.3, 0.0), plan_xy, scan, cm)
        times.append(time.perf_counter() - t0)
    return [
        _metric(f"{name}.controller_step_time_median", 1e3 * float(np.median(times)), "ms", "<= 5"),
        _metric(
            f"{name}.controller_step_time_p99", 1e3 * float(np.percentile(times, 99)), "ms", None
        ),
    ]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m nodes.bench.planner_cases MAP_YAML... [--pairs N] [--seed S] [--planner P]``;
    prints JSON. Exits with ``os._exit`` so that OMPL's leak reports never print."""
    import argparse
    import json
    import os
    import sys

    from fremen.mapio import load_map_yaml
    from planner.costmap import build_costmap
    from planner.global_planner import PlannerType, seed_ompl

    ap = argparse.ArgumentParser(prog="nodes.bench.planner_cases")
    ap.add_argument("maps", nargs="+")
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--planner", default=OmplPlannerConfig().planner.value)
    ap.add_argument("--se2", action="store_true")
    ap.add_argument("--cost-weight", type=float, default=OmplPlannerConfig().cost_weight)
    args = ap.parse_args(argv)
    seed_ompl(args.seed)
    maps = []
    for path in args.maps:
        grid, meta = load_map_yaml(path)
        label = os.path.splitext(os.path.basename(path))[0]
        maps.append((label, build_costmap(grid, meta.resolution_m, meta.origin)))
    cfg = replace(
        OmplPlannerConfig(),
        planner=PlannerType(args.planner),
        state_space=StateSpaceType.SE2 if args.se2 else StateSpaceType.R2,
        cost_weight=args.cost_weight,
    )
    res = run_planner_bench(maps, np.random.default_rng(args.seed), args.pairs, cfg)
    sys.stdout.write(json.dumps(res, indent=1) + "\n")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
