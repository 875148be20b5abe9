"""Localisation on static, averaged and predicted maps with a shortened laser (§V-B, Fig. 6).

Protocol (``fremen-nav experiment localisation``):

1. **Training.** The in-process stack (:mod:`nodes.experiments.loop`, the demo's node
   settings) patrols the office from its start, a Monday 06:00, at the demo's four
   patrol hours for :data:`~nodes.experiments.office.TRAINING_DAYS` (two weeks), every
   patrol map judged by the gate and integrated into the FreMEn grid.
2. **Static map.** One patrol on the first night after training with every door and
   cupboard shut and nobody about (:func:`~nodes.experiments.office.quiet_night`), its
   map integrated into a fresh grid seeded with the floor plan: the world as a map built
   once, at night, shows it.
3. **Passes.** On weekday afternoons after the night, at instants with every cupboard
   open, the robot patrols once with its laser at 20 m. The localiser's inputs (the
   odometry at 50 Hz, the scans at 10 Hz) are recorded with the true pose at every scan.
4. **Scoring.** For each map (static; averaged: the trained grid's order 0, μ alone;
   predicted: FreMEn for the pass's start) and each laser cut (2, 4, 6, 8, 12, 20 m), the
   localiser core (:class:`fremen.localisation.localiser.Localiser`, the demo's filter)
   is run again on the recorded inputs of the stretch ``x`` 9-23 m of the corridor
   (outbound), its particles spread about the true pose by :data:`INITIAL_STD` (0.5 m
   along the corridor, 0.2 m across, 0.1 rad): the map, not the odometry, has to place
   the robot along the corridor. (With the demo's 5 cm spread the filter tracks to
   2-3 cm on every map and at every range: the sim's odometry alone carries it through
   the stretch, and the maps cannot differ.) The scans it sees are cut as :meth:`~fremen.localisation.common.LaserScan.limited` cuts
   them (longer readings become no-returns). The position error is sampled at every scan
   past the cupboards (``x`` 12-20 m).

Figures: mean and standard deviation over passes of each pass's mean error, per map and
range; the target, at 4 m the predicted map's error at most 0.7 × the static map's.
Nothing here is chosen on the scored passes: the filter is the demo's, the ranges and the
target are the issue's.

``--quick`` trains one day and scores two passes at three ranges; its figures say so.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from fremen.grid import FremenGrid
from fremen.localisation.common import LaserScan
from fremen.localisation.localiser import Localiser, ScanOutputs
from fremen.localisation.stamped import OdomSample
from nodes.experiments import office as office_mod
from nodes.experiments.loop import InProcessStack, StackSettings, demo_settings, occupancy_cells
from nodes.experiments.office import Office
from nodes.experiments.parallel import fork_map
from nodes.harness import Figure, Panel, Progress, Series, report_experiment, write_plot

__all__ = ["FULL_RANGES_M", "LocalisationResult", "main", "run"]

FULL_RANGES_M = (2.0, 4.0, 6.0, 8.0, 12.0, 20.0)
QUICK_RANGES_M = (2.0, 4.0, 20.0)
MAPS = ("static", "averaged", "predicted")
#: The paper's Fig. 6 (read off the plot, m): mean error at 2/4/6/8/12/20 m laser range.
PAPER_FIG6 = {"static": (1.4, 1.0, 0.55, 0.35, 0.2, 0.15),
              "averaged": (1.1, 0.7, 0.4, 0.3, 0.2, 0.15),
              "predicted": (0.7, 0.35, 0.25, 0.2, 0.15, 0.15)}
REPLAY_X_M = (9.0, 23.0)
SCORE_X_M = (12.0, 20.0)
CORRIDOR_Y_M = (9.0, 10.5)
RECORD_RANGE_M = 20.0
INITIAL_STD = (0.5, 0.2, 0.1)


@dataclass(frozen=True)
class PassRecord:
    """One pass's localiser inputs through the corridor stretch, with the truth per scan."""

    t_s: float
    odom: list[OdomSample]
    scans: list[tuple[float, LaserScan, tuple[float, float, float]]]


class _Recorder(Localiser):
    """The stack's localiser, recording what it is fed."""

    stack: InProcessStack | None = None

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self.odom_log: list[OdomSample] = []
        self.scan_log: list[tuple[float, LaserScan, tuple[float, float, float]]] = []

    def on_odom(self, sample: OdomSample) -> None:
        self.odom_log.append(sample)
        super().on_odom(sample)

    def on_scan(self, scan: LaserScan, t_s: float) -> ScanOutputs:
        assert self.stack is not None
        p = self.stack.true_pose
        self.scan_log.append((t_s, scan, (p.x_m, p.y_m, p.yaw_rad)))
        return super().on_scan(scan, t_s)


def _in_corridor(p: tuple[float, float, float], xs: tuple[float, float]) -> bool:
    return xs[0] <= p[0] <= xs[1] and CORRIDOR_Y_M[0] <= p[1] <= CORRIDOR_Y_M[1]


def record_pass(off: Office, settings: StackSettings, grid: FremenGrid, t_s: float,
                seed: int) -> PassRecord:
    """One patrol starting at ``t_s`` on the predicted map, its corridor stretch kept."""
    h = ((t_s + off.world.utc_offset_s) % office_mod.DAY_S) / 3600.0
    s = replace(settings, hours=(h,), laser_range_m=RECORD_RANGE_M)
    stack = off.stack(s, t_s - 120.0, seed)
    rec = _Recorder(s.localiser, np.random.default_rng([seed, 5]))
    rec.stack = stack
    stack.localiser = rec
    stack.adopt(grid.copy())
    stack.run_patrol()
    scans = rec.scan_log
    inside = [k for k, (_, _, p) in enumerate(scans) if _in_corridor(p, REPLAY_X_M)]
    if not inside:
        raise RuntimeError(f"the pass at {t_s:.0f} never entered the corridor stretch")
    k0 = inside[0]
    k1 = k0
    while k1 + 1 < len(scans) and _in_corridor(scans[k1 + 1][2], REPLAY_X_M):
        k1 += 1
    t0, t1 = scans[k0][0], scans[k1][0]
    odom = [o for o in rec.odom_log if t0 - 1.0 <= o.t_s <= t1]
    return PassRecord(t_s, odom, scans[k0:k1 + 1])


def replay(off: Office, settings: StackSettings, rec: PassRecord, cells: npt.NDArray[np.int8],
           range_m: float, seed: int) -> float:
    """The localiser core on a recorded pass with scans cut at ``range_m``: mean position
    error (m) past the cupboards."""
    t0, _, truth0 = rec.scans[0]
    cfg = replace(settings.localiser, initial_pose=truth0, initial_std=INITIAL_STD)
    loc = Localiser(cfg, np.random.default_rng([seed, int(range_m * 10)]))
    geo = off.stack_geometry
    odom = iter(rec.odom)
    nxt = next(odom, None)
    while nxt is not None and nxt.t_s <= t0:
        loc.on_odom(nxt)
        nxt = next(odom, None)
    loc.on_map(loc.prepare_map(cells, geo))
    errs: list[float] = []
    for t, scan, truth in rec.scans:
        while nxt is not None and nxt.t_s <= t:
            loc.on_odom(nxt)
            nxt = next(odom, None)
        out = loc.on_scan(scan.limited(range_m), t)
        if out.pose is not None and _in_corridor(truth, SCORE_X_M):
            errs.append(math.hypot(float(out.pose.pose[0]) - truth[0],
                                   float(out.pose.pose[1]) - truth[1]))
    return float(np.mean(errs)) if errs else math.nan


@dataclass
class LocalisationResult:
    ranges_m: tuple[float, ...]
    pass_times_s: list[float]
    #: errors[map][range index] = per-pass mean error (m)
    errors: dict[str, list[list[float]]]
    training_days: float
    training_patrols: int
    training_accepted: int

    def mean(self, m: str, i: int) -> float:
        return float(np.nanmean(self.errors[m][i]))

    def spread(self, m: str, i: int) -> float:
        return float(np.nanstd(self.errors[m][i]))


def run(seed: int = 0, quick: bool = False, progress: bool = True) -> LocalisationResult:
    off = office_mod.setup()
    days = 1.0 if quick else office_mod.TRAINING_DAYS
    n_pass = 2 if quick else 20
    ranges = QUICK_RANGES_M if quick else FULL_RANGES_M
    settings = demo_settings(off.robot, hours=office_mod.TRAIN_HOURS,
                             waypoints=office_mod.ROUTINE, seed=seed)
    grid, runs = office_mod.trained(off, settings, seed, days, progress=progress)
    world = off.world
    night, static_cells = office_mod.static_map(off, settings, grid, seed,
                                                off.start_s + days * office_mod.DAY_S)
    cup = np.array([d.kind == "cupboard" for d in world.doors])

    def all_open(t: float) -> bool:
        return bool(world.door_states(t)[cup].all())

    times = office_mod.local_times(world, night, n_pass, (13.0, 17.0), weekend=False,
                                   spacing_s=5400.0, accept=all_open)
    tasks = [(t, seed * 1000 + k) for k, t in enumerate(times)]
    label = "localisation: passes" + (" (quick)" if quick else "")
    with Progress(len(tasks), label, stream=None if progress else office_mod.quiet()) as bar:
        done = fork_map(lambda task: record_pass(off, settings, grid, task[0], task[1]),
                        tasks, on_result=lambda i: bar.step())
    passes = list(done)
    jobs = []
    for k, rec in enumerate(passes):
        maps = {"static": static_cells,
                "averaged": occupancy_cells(grid.predict(rec.t_s, order=0)),
                "predicted": occupancy_cells(grid.predict(rec.t_s))}
        for m in MAPS:
            for i, r in enumerate(ranges):
                jobs.append((k, m, i, maps[m], r))
    with Progress(len(jobs), "localisation: replays",
                  stream=None if progress else office_mod.quiet()) as bar:
        errs = fork_map(lambda j: replay(off, settings, passes[j[0]], j[3], j[4], seed + j[0]),
                        jobs, on_result=lambda i: bar.step())
    errors: dict[str, list[list[float]]] = {m: [[] for _ in ranges] for m in MAPS}
    for (_, m, i, _, _), e in zip(jobs, errs, strict=True):
        errors[m][i].append(e)
    accepted = sum(1 for r in runs if r.result is not None and r.result.accepted)
    return LocalisationResult(ranges, times, errors, days, len(runs), accepted)


def figures(res: LocalisationResult) -> list[Figure]:
    figs = [Figure("training: simulated days", res.training_days, "d",
                   "-" if res.training_days < office_mod.TRAINING_DAYS else ">= 14"),
            Figure("training: patrol maps accepted by the gate", res.training_accepted, "",
                   "-"),
            Figure("passes scored", len(res.pass_times_s), "", "-")]
    for i, r in enumerate(res.ranges_m):
        for m in MAPS:
            figs.append(Figure(f"{m}, {r:g} m laser: mean error", res.mean(m, i), "m", "-"))
            figs.append(Figure(f"{m}, {r:g} m laser: spread (std over passes)",
                               res.spread(m, i), "m", "-"))
    if 4.0 in res.ranges_m:
        i = res.ranges_m.index(4.0)
        ratio = res.mean("predicted", i) / res.mean("static", i)
        figs.append(Figure("4 m laser: predicted / static error", ratio, "", "<= 0.7"))
    return figs


def table(res: LocalisationResult) -> str:
    """Mean ± spread per range and map beside the paper's Fig. 6."""
    lines = ["range | " + " | ".join(f"{m} (ours)" for m in MAPS) + " | "
             + " | ".join(f"{m} (paper)" for m in MAPS),
             "---|" + "---|" * (2 * len(MAPS))]
    for i, r in enumerate(res.ranges_m):
        ours = [f"{res.mean(m, i):.3f} ± {res.spread(m, i):.3f}" for m in MAPS]
        j = FULL_RANGES_M.index(r)
        paper = [f"~{PAPER_FIG6[m][j]:.2f}" for m in MAPS]
        lines.append(f"{r:g} m | " + " | ".join(ours) + " | " + " | ".join(paper))
    return "\n".join(lines)


def plot(res: LocalisationResult, path: str) -> None:
    lines = tuple(Series(m, list(res.ranges_m), [res.mean(m, i) for i in range(len(res.ranges_m))])
                  for m in MAPS)
    paper = tuple(Series(f"paper {m}", list(FULL_RANGES_M), list(PAPER_FIG6[m])) for m in MAPS)
    write_plot(path, [Panel("position error vs laser range (ours)", "laser range (m)",
                            "mean error (m)", lines),
                      Panel("Fig. 6 of the paper (read off the plot)", "laser range (m)",
                            "mean error (m)", paper)],
               title="fremen-nav experiment localisation")


def main(json_path: str | None, plot_path: str | None, quick: bool = False,
         seed: int = 0) -> int:
    res = run(seed, quick)
    rc = report_experiment(
        "localisation", "localisation on static / averaged / predicted maps (§V-B, Fig. 6)",
        figures(res), table(res), json_path, lambda p: plot(res, p), plot_path, seed, quick,
        {"pass_times_s": res.pass_times_s})
    sys.stdout.flush()
    return rc
