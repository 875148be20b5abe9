"""Navigation on the static and the predicted map (§V-C, Table I).

Protocol (``fremen-nav experiment navigation``):

1. **Training** as in :mod:`nodes.experiments.localisation`: the in-process stack with the
   demo's node settings patrols the office for two simulated weeks from its start, every
   patrol map through the gate; the same training and the same *static* map (a patrol on
   the first quiet night after training, every door and cupboard shut).
2. **Runs.** 60 patrols of the five waypoints of :data:`~nodes.experiments.office.ROUTINE`,
   each from the dock, each its own seed, after the night:

   * 20 at weekends (10:00-16:00) with the static map,
   * 20 on weekday afternoons (13:00-17:00) with the static map,
   * 20 on weekday afternoons with the predicted map: the map server's FreMEn
     prediction for the patrol's start (and, after an accepted map, for then).

   The localiser and the planner get the same map; the mapper, the gate and the patrol
   executive run as in the live stack.
3. **Figures**, from the patrol executive's reports: average speed (the patrol's distance
   over its duration) and the recovery events, summed per condition, beside Table I's
   0.21 / 0.15 / 0.18 m/s and 1 / 21 / 12. Targets: the predicted map at least halves the
   weekday recoveries, and wins back at least 70 % of the speed the weekday changes cost,
   ``(v_pred − v_static) / (v_weekend − v_static)``.

``--quick`` trains one day and runs two patrols per condition; its figures say so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nodes.experiments import office as office_mod
from nodes.experiments.loop import demo_settings
from nodes.experiments.parallel import fork_map
from nodes.harness import Figure, Panel, Progress, report_experiment, write_plot

__all__ = ["CONDITIONS", "NavigationResult", "figures", "main", "run"]

CONDITIONS = ("weekend, static map", "weekday afternoon, static map",
              "weekday afternoon, predicted map")
#: Table I of the paper: average speed (m/s) and recovery events per condition.
PAPER_TABLE1 = {CONDITIONS[0]: (0.21, 1), CONDITIONS[1]: (0.15, 21), CONDITIONS[2]: (0.18, 12)}


@dataclass
class NavigationResult:
    speeds_mps: dict[str, list[float]]
    recoveries: dict[str, list[int]]
    missed: dict[str, list[int]]
    times_s: dict[str, list[float]]
    training_days: float

    def speed(self, c: str) -> float:
        return float(np.mean(self.speeds_mps[c])) if self.speeds_mps[c] else math.nan

    def total_recoveries(self, c: str) -> int:
        return int(sum(self.recoveries[c]))

    def speed_se(self, a: str, b: str) -> float:
        """Standard error (m/s) of the difference of two conditions' mean speeds; 0 with
        fewer than two patrols in either."""
        va, vb = self.speeds_mps[a], self.speeds_mps[b]
        if len(va) < 2 or len(vb) < 2:
            return 0.0
        return float(math.sqrt(np.var(va, ddof=1) / len(va) + np.var(vb, ddof=1) / len(vb)))

    def win_back(self) -> float:
        we, st, pr = (self.speed(c) for c in CONDITIONS)
        lost = we - st
        return (pr - st) / lost if lost > 0 else math.nan


def run(seed: int = 0, quick: bool = False, progress: bool = True) -> NavigationResult:
    off = office_mod.setup()
    days = 1.0 if quick else office_mod.TRAINING_DAYS
    n = 2 if quick else 20
    settings = demo_settings(off.robot, hours=office_mod.TRAIN_HOURS,
                             waypoints=office_mod.ROUTINE, seed=seed)
    grid, _ = office_mod.trained(off, settings, seed, days, progress=progress)
    night, static_cells = office_mod.static_map(off, settings, grid, seed,
                                                off.start_s + days * office_mod.DAY_S)
    world = off.world
    weekend = office_mod.local_times(world, night, n, (10.0, 16.0), weekend=True,
                                     spacing_s=5400.0)
    weekday = office_mod.local_times(world, night, 2 * n, (13.0, 17.0), weekend=False,
                                     spacing_s=5400.0)
    times = {CONDITIONS[0]: weekend, CONDITIONS[1]: weekday[0::2],
             CONDITIONS[2]: weekday[1::2]}
    tasks = [(c, t, seed * 1000 + 100 * i + k) for i, c in enumerate(CONDITIONS)
             for k, t in enumerate(times[c])]

    def one(task: tuple[str, float, int]) -> tuple[float, int, int]:
        c, t, s = task
        source = None if c == CONDITIONS[2] else (lambda _t: static_cells)
        r = office_mod.patrol_at(off, settings, grid, t, s, map_source=source).report
        return r.average_speed_mps, r.recovery_events, r.waypoints_missed

    stream = None if progress else office_mod.quiet()
    label = "navigation: patrols" + (" (quick)" if quick else "")
    with Progress(len(tasks), label, stream=stream) as bar:
        out = fork_map(one, tasks, on_result=lambda i: bar.step())
    res = NavigationResult({c: [] for c in CONDITIONS}, {c: [] for c in CONDITIONS},
                           {c: [] for c in CONDITIONS}, times, days)
    for (c, _, _), (v, rec, miss) in zip(tasks, out, strict=True):
        res.speeds_mps[c].append(v)
        res.recoveries[c].append(rec)
        res.missed[c].append(miss)
    return res


def figures(res: NavigationResult) -> list[Figure]:
    figs = [Figure("training: simulated days", res.training_days, "d",
                   "-" if res.training_days < office_mod.TRAINING_DAYS else ">= 14")]
    for c in CONDITIONS:
        figs.append(Figure(f"{c}: patrols", len(res.speeds_mps[c]), "", "-"))
        figs.append(Figure(f"{c}: average speed", res.speed(c), "m/s", "-"))
        figs.append(Figure(f"{c}: recovery events", res.total_recoveries(c), "", "-"))
        figs.append(Figure(f"{c}: waypoints missed", int(sum(res.missed[c])), "", "-"))
    st, pr = res.total_recoveries(CONDITIONS[1]), res.total_recoveries(CONDITIONS[2])
    figs.append(Figure("predicted / static recoveries, weekday afternoons",
                       pr / st if st else (0.0 if pr == 0 else math.inf), "", "<= 0.5"))
    # The share won back is a target only where the weekday changes cost speed beyond
    # the patrols' own spread (two standard errors of the difference): a short run's few
    # patrols, none of them slowed by a change, have nothing to win back, and the
    # ratio of two differences within the noise says nothing.
    we_v, st_v, pr_v = (res.speed(c) for c in CONDITIONS)
    costs = we_v - st_v > 2.0 * res.speed_se(CONDITIONS[0], CONDITIONS[1])
    figs.append(Figure("speed the changes cost, won back by the predicted map",
                       100.0 * res.win_back(), "%", ">= 70" if costs else "-"))
    figs.append(Figure("weekday changes' speed cost beyond two standard errors",
                       1.0 if costs else 0.0, "", "-"))
    figs.append(Figure("predicted / static map speed, weekday afternoons",
                       pr_v / st_v if st_v > 0 else math.nan, "", "-"))
    return figs


def table(res: NavigationResult) -> str:
    lines = ["condition | patrols | speed (m/s) | recoveries | paper speed | paper recoveries",
             "---|---|---|---|---|---"]
    for c in CONDITIONS:
        pv, prc = PAPER_TABLE1[c]
        lines.append(f"{c} | {len(res.speeds_mps[c])} | {res.speed(c):.3f} | "
                     f"{res.total_recoveries(c)} | {pv:.2f} | {prc}")
    lines.append(f"speed won back | | {100 * res.win_back():.0f} % | | 50 % |")
    return "\n".join(lines)


def plot(res: NavigationResult, path: str) -> None:
    short = ("weekend/static", "weekday/static", "weekday/predicted")
    write_plot(path, [
        Panel("average speed (m/s), ours", bars=tuple(
            (s, res.speed(c)) for s, c in zip(short, CONDITIONS, strict=True))),
        Panel("recovery events, ours", bars=tuple(
            (s, float(res.total_recoveries(c))) for s, c in zip(short, CONDITIONS, strict=True))),
        Panel("Table I of the paper: speed (m/s)", bars=tuple(
            (s, PAPER_TABLE1[c][0]) for s, c in zip(short, CONDITIONS, strict=True))),
    ], title="fremen-nav experiment navigation")


def main(json_path: str | None, plot_path: str | None, quick: bool = False,
         seed: int = 0) -> int:
    res = run(seed, quick)
    return report_experiment(
        "navigation", "navigation on the static and the predicted map (§V-C, Table I)",
        figures(res), table(res), json_path, lambda p: plot(res, p), plot_path, seed, quick,
        {"times_s": res.times_s})
