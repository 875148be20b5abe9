"""The anomaly gate over a hundred patrols: a mapping failure and a lasting change (§III-C,
§V-D, Fig. 7).

Protocol (``fremen-nav experiment anomaly``):

1. The in-process stack (:mod:`nodes.experiments.loop`, the demo's node settings, the
   patrol of :data:`WAYPOINTS`) patrols the office from its start at the demo's four patrol hours,
   100 consecutive patrols, the map server's gate on.
2. **Mapping failure.** In patrol :data:`FAULT_RUN` (36) the localiser is knocked 0.5 m
   and 10° off as the mapper sees it (the live ``--inject-failure`` path,
   :attr:`fremen.mapping.patrol.PatrolMapperConfig.pose_faults`): the patrol map is built
   misregistered. From that patrol on, three branches run from the same state: without
   the failure (gate on), with it and the gate on, with it and the gate off (every map
   integrated).
3. **Lasting change.** Before patrol :data:`MOVE_RUN` (60) a row of cabinets is put along
   the corridor for good (:data:`MOVED`). It should be accepted,
   within a few patrols: a patrol map showing it integrated (straight away, or promoted
   from the gate's alternative-hypothesis store), and the number of patrols until the
   FreMEn prediction itself shows it (p > 0.5), which takes as long as the change
   needs to outweigh the history.
4. **Figures.** Per patrol, the changes detected: the patrol map's observed cells that
   disagree with the model's prediction for its time thresholded at 0.5, and the gate's
   score. The final model's agreement with the ground truth: over the cells the patrols
   observed, the share where the prediction thresholded at 0.5 matches the office
   rasterised at the four patrol hours of the day after. Targets: with the gate, the
   agreement within 10 % of the run without the failure; the rearrangement shown by the
   model within :data:`ACCEPT_WITHIN` patrols.
5. **The score's ROC.** The no-failure branch's patrol maps, knocked rigidly about their
   start pose by 0.1-1.0 m and 2-20° (:func:`nodes.experiments.gate.gate_roc`), scored
   against the model before each; the first half calibrates, the second is reported, at
   the live gate's threshold, with the area under each fault's ROC.

``--quick`` runs 8 patrols (failure at 3, rearrangement at 5); its figures say so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from drivers.sim.world import World, box_segments
from fremen.gate import GateConfig
from nodes.experiments import office as office_mod
from nodes.experiments.gate import FAULTS, PatrolMapRecord, gate_roc, roc_figures
from nodes.experiments.loop import InProcessStack, PatrolRun, demo_settings
from nodes.experiments.office import ROUTINE
from nodes.experiments.parallel import fork_map
from nodes.harness import Figure, Panel, Progress, Series, report_experiment, write_plot

__all__ = ["BRANCHES", "AnomalyResult", "figures", "main", "run"]

BRANCHES = ("no failure", "failure, gate on", "failure, gate off")
FAULT_RUN = 36
MOVE_RUN = 60
N_RUNS = 100
FAULT = (0.5, 0.0, math.radians(10.0))
#: The patrol: the corridor past the cupboards to x = 28.5 m and back (the routine of the
#: localisation and navigation experiments without its last leg).
WAYPOINTS = (*ROUTINE[:3], (28.5, 9.75, math.pi))
#: A 7 m row of low cabinets put along the corridor's north wall between two doorways.
MOVED = ((23.5, 10.25, 30.5, 10.5),)
ACCEPT_WITHIN = 5
#: A patrol here takes about 150 s; one still out after this is lost (a corrupted map).
PATROL_MAX_S = 600.0


@dataclass(frozen=True)
class RunRow:
    run: int
    t_s: float
    changes: int
    score: float
    accepted: bool
    promoted: int
    reason: str


@dataclass
class BranchResult:
    rows: list[RunRow]
    agreement: float
    integrated_at: int | None  # the first patrol whose map with the change was integrated
    shown_at: int | None  # the first patrol after which the prediction shows the change
    via_hypothesis: bool  # that integration was a promoted alternative hypothesis
    maps: list[PatrolMapRecord]


@dataclass
class AnomalyResult:
    n_runs: int
    fault_run: int
    move_run: int
    shared: list[RunRow]
    branches: dict[str, BranchResult]
    roc_figures: list[Figure]
    roc_auc: dict[tuple[float, float], float]


def moved_world(world: World) -> World:
    extra = np.vstack([box_segments(r) for r in MOVED])
    return replace(world, static_segments=np.vstack([world.static_segments, extra]))


def _changes(before: npt.NDArray[np.float64], cells: npt.NDArray[np.int8]) -> int:
    seen = (cells >= 0) & np.isfinite(before)
    return int(np.count_nonzero(seen & ((cells == 100) != (before > 0.5))))


def _patrol(stack: InProcessStack, k: int) -> tuple[PatrolRun, RunRow]:
    before = stack.grid.copy()
    r = stack.run_patrol(max_s=PATROL_MAX_S)
    pm = r.patrol_map
    if pm is None:
        return r, RunRow(k, stack.t_s, 0, math.nan, False, 0, "no map")
    pred = before.predict(pm.t_s)
    score = before.score(pm.cells, pm.t_s, config=stack.settings.gate.score
                         if stack.settings.gate is not None else None).score
    res = r.result
    return r, RunRow(k, pm.t_s, _changes(pred, pm.cells), float(score),
                     bool(res.accepted) if res is not None else False,
                     int(res.promoted) if res is not None else 0,
                     res.reason if res is not None else "")


def _occupied(p: npt.NDArray[np.float64]) -> npt.NDArray[np.int8]:
    out = np.full(p.shape, -1, dtype=np.int8)
    known = np.isfinite(p)
    out[known] = np.where(p[known] > 0.5, 100, 0)
    return out


def _shows(cells: npt.NDArray[np.int8], new: npt.NDArray[np.bool_]) -> bool:
    """Whether ``cells`` mark the new structure (the cabinets, rows along x) as occupied
    over at least half of its length (a patrol sees their front only), with two cells of
    tolerance: the patrol maps put the cabinets' front up to 0.1 m behind the outline
    the world rasterises."""
    occ = ndimage.binary_dilation(cells == 100, iterations=2)
    cols = np.unique(np.nonzero(new)[1])
    hit = np.unique(np.nonzero(new & occ)[1])
    return bool(cols.size and hit.size >= 0.5 * cols.size)


def _record(r: PatrolRun) -> PatrolMapRecord | None:
    if r.patrol_map is None or r.start_pose is None:
        return None
    return PatrolMapRecord(r.patrol_map.t_s, r.patrol_map.cells, r.start_pose)


def auc(normal: list[float], faulty: list[float]) -> float:
    """Area under the ROC of a score separating faulty from normal maps (ties count half)."""
    if not normal or not faulty:
        return math.nan
    a = np.asarray(faulty)[:, None]
    b = np.asarray(normal)[None, :]
    return float(np.mean((a > b) + 0.5 * (a == b)))


def run(seed: int = 0, quick: bool = False, progress: bool = True) -> AnomalyResult:
    off = office_mod.setup()
    n_runs, fault_run, move_run = (8, 3, 5) if quick else (N_RUNS, FAULT_RUN, MOVE_RUN)
    settings = demo_settings(off.robot, hours=office_mod.TRAIN_HOURS,
                             waypoints=WAYPOINTS, seed=seed)
    world2 = moved_world(off.world)
    stack = off.stack(settings, off.start_s, seed)
    shared: list[RunRow] = []
    shared_maps: list[PatrolMapRecord] = []
    stream = None if progress else office_mod.quiet()
    with Progress(fault_run - 1, "anomaly: patrols before the failure", stream=stream) as bar:
        for k in range(1, fault_run):
            r, row = _patrol(stack, k)
            shared.append(row)
            rec = _record(r)
            if rec is not None:
                shared_maps.append(rec)
            bar.step()
    new_cells = (off.truth(off.start_s, world2) == 100) & (off.truth(off.start_s) != 100)

    def branch(name: str) -> BranchResult:
        st = stack
        if name != BRANCHES[0]:
            st.mapper.config = replace(st.mapper.config, pose_faults={fault_run: FAULT})
        if name == BRANCHES[2]:
            st.gate = None
        rows: list[RunRow] = []
        maps = list(shared_maps)
        shown_at: int | None = None
        integrated_at: int | None = None
        via = False
        for k in range(fault_run, n_runs + 1):
            if k == move_run:
                st.set_world(world2)
            try:
                r, row = _patrol(st, k)
            except RuntimeError as e:
                # A robot lost on a corrupted map does not come home: the run counts as
                # failed and the robot is put back on its dock, the model kept.
                rows.append(RunRow(k, st.t_s, 0, math.nan, False, 0, f"failed: {e}"))
                st = _restarted(off, st, seed * 1000 + k)
                continue
            rows.append(row)
            rec = _record(r)
            if rec is not None:
                maps.append(rec)
            if k >= move_run and r.patrol_map is not None:
                if integrated_at is None and (row.accepted or row.promoted > 0) and \
                        _shows(r.patrol_map.cells, new_cells):
                    integrated_at = k
                    via = row.promoted > 0
                if shown_at is None and _shows(_occupied(st.grid.predict(st.t_s)), new_cells):
                    shown_at = k
        agreement = _agreement(off, st, world2, maps)
        return BranchResult(rows, agreement, integrated_at, shown_at, via,
                            maps if name == BRANCHES[0] else [])

    with Progress(len(BRANCHES), "anomaly: branches", stream=stream) as bar:
        out = fork_map(branch, list(BRANCHES), workers=min(3, max(2, len(BRANCHES))),
                       on_result=lambda i: bar.step())
    branches = dict(zip(BRANCHES, out, strict=True))
    maps = branches[BRANCHES[0]].maps
    roc = gate_roc(off.seed_plan, off.start_s - 3600.0, maps, office_mod.RESOLUTION_M,
                   off.origin, settings.periods_s, faults=FAULTS)
    gate_cfg = settings.gate
    live = (gate_cfg or GateConfig()).max_score
    aucs = {f: auc(roc.normal_scores, s) for f, s in roc.fault_scores.items()}
    return AnomalyResult(n_runs, fault_run, move_run, shared, branches,
                         roc_figures(roc, live), aucs)


def _restarted(off: office_mod.Office, old: InProcessStack, seed: int) -> InProcessStack:
    """A stack on the dock an hour after ``old`` stopped, serving ``old``'s model and gate
    (with its pending hypothesis), in ``old``'s world; no pose fault."""
    st = off.stack(old.settings, old.t_s + 3600.0, seed)
    st.set_world(old.world)
    st.grid, st.gate = old.grid, old.gate
    st.publish_map(st.t_s)
    return st


def _agreement(off: office_mod.Office, stack: InProcessStack, world: World,
               maps: list[PatrolMapRecord]) -> float:
    """Share of observed cells where the final model (thresholded at 0.5) matches the
    truth at the patrol hours of the next day."""
    seen = np.zeros(off.shape, dtype=bool)
    for m in maps:
        seen |= m.cells >= 0
    day = math.floor((stack.t_s + world.utc_offset_s) / office_mod.DAY_S) + 1
    shares = []
    for h in office_mod.TRAIN_HOURS:
        t = day * office_mod.DAY_S + h * 3600.0 - world.utc_offset_s
        truth = off.truth(t, world)
        pred = stack.grid.predict(t)
        ok = seen & (truth >= 0) & np.isfinite(pred)
        shares.append(float(np.mean((pred[ok] > 0.5) == (truth[ok] == 100))))
    return float(np.mean(shares))


def figures(res: AnomalyResult) -> list[Figure]:
    b = res.branches
    full = res.n_runs >= N_RUNS
    figs = [Figure("patrols", res.n_runs, "", ">= 100" if full else "-"),
            Figure("patrol of the mapping failure", res.fault_run, "", "-"),
            Figure("patrol of the rearrangement", res.move_run, "", "-")]
    for name in BRANCHES:
        br = b[name]
        fault_row = next((r for r in br.rows if r.run == res.fault_run), None)
        figs.append(Figure(f"{name}: changes detected, failed patrol",
                           fault_row.changes if fault_row else math.nan, "cells", "-"))
        figs.append(Figure(f"{name}: final model agreement with the truth",
                           100.0 * br.agreement, "%", "-"))
    ref = b[BRANCHES[0]].agreement
    on, offg = b[BRANCHES[1]], b[BRANCHES[2]]
    fault_on = next((r for r in on.rows if r.run == res.fault_run), None)
    figs.append(Figure("failure, gate on: the failed map rejected",
                       0.0 if fault_on is None or fault_on.accepted else 1.0, "", ">= 1"))
    figs.append(Figure("gate on: agreement off the no-failure run's",
                       100.0 * abs(on.agreement - ref) / ref, "%", "<= 10"))
    figs.append(Figure("gate off: agreement off the no-failure run's",
                       100.0 * abs(offg.agreement - ref) / ref, "%", "-"))
    integ = on.integrated_at
    figs.append(Figure("gate on: patrols until a map with the rearrangement is integrated",
                       (integ - res.move_run + 1) if integ is not None else math.inf, "",
                       f"<= {ACCEPT_WITHIN}"))
    for name in BRANCHES:
        sh = b[name].shown_at
        figs.append(Figure(f"{name}: patrols until the prediction shows the rearrangement",
                           (sh - res.move_run + 1) if sh is not None else math.inf, "", "-"))
    for name in BRANCHES:
        figs.append(Figure(f"{name}: patrols that did not come home",
                           sum(1 for r in b[name].rows if r.reason.startswith("failed")), "",
                           "-"))
    figs.append(Figure("gate on: the rearrangement came through the hypothesis store",
                       1.0 if on.via_hypothesis else 0.0, "", "-"))
    figs.extend(res.roc_figures)
    for (d, deg), a in res.roc_auc.items():
        figs.append(Figure(f"score ROC AUC, knocked {d:g} m {deg:g} deg", a, "", "-"))
    return figs


def table(res: AnomalyResult) -> str:
    lines = ["branch | failed map | changes at the failure | final agreement | "
             "patrols until the change is integrated | until the prediction shows it",
             "---|---|---|---|---|---"]
    for name in BRANCHES:
        br = res.branches[name]
        row = next((r for r in br.rows if r.run == res.fault_run), None)
        verdict = "-" if row is None else ("accepted" if row.accepted else "rejected")
        integ = "never" if br.integrated_at is None else \
            f"{br.integrated_at - res.move_run + 1}"
        shown = "never" if br.shown_at is None else f"{br.shown_at - res.move_run + 1}"
        lines.append(f"{name} | {verdict} | {row.changes if row else '-'} | "
                     f"{100 * br.agreement:.2f} % | {integ} | {shown}")
    lines.append("paper (Fig. 7) | rejected by the gate | a spike at the failure | "
                 "gate keeps the model intact | - | - |")
    return "\n".join(lines)


def plot(res: AnomalyResult, path: str) -> None:
    lines = []
    for name in BRANCHES:
        rows = res.shared + res.branches[name].rows
        lines.append(Series(name, [r.run for r in rows], [float(r.changes) for r in rows]))
    scores = [Series(name, [r.run for r in res.shared + res.branches[name].rows],
                     [r.score for r in res.shared + res.branches[name].rows])
              for name in BRANCHES[:2]]
    write_plot(path, [
        Panel(f"changes detected per patrol (failure at {res.fault_run}, "
              f"rearrangement at {res.move_run})", "patrol", "cells", tuple(lines)),
        Panel("gate score per patrol", "patrol", "score", tuple(scores)),
    ], title="fremen-nav experiment anomaly")


def main(json_path: str | None, plot_path: str | None, quick: bool = False,
         seed: int = 0) -> int:
    res = run(seed, quick)
    per_run = {name: [r.__dict__ for r in res.shared + res.branches[name].rows]
               for name in BRANCHES}
    return report_experiment(
        "anomaly", "the anomaly gate over consecutive patrols (§III-C, Fig. 7)",
        figures(res), table(res), json_path, lambda p: plot(res, p), plot_path, seed, quick,
        {"runs": per_run})
