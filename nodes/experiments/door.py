"""``fremen-nav experiment door``: predicting a real office door's state, held out honestly.

Data (the FreMEn benchmark format): a folder with ``training_data.txt`` (``unix_time
state`` per line) and test weeks as ``test_times_K.txt`` / ``test_data_K.txt`` pairs,
however many there are.

Protocol. Every choice is made on the training data alone, by rolling-origin
cross-validation inside it: fold k trains on the training samples before
``t₀ + k weeks`` and validates on the ``horizon_weeks`` after that origin (k from
``first_origin_weeks`` up to the last whole week). The candidates are

* FreMEn (:class:`fremen.grid.FremenGrid`, the map server's model, one cell): the period
  sets Ω of :data:`OMEGA_SETS`, orders m and persistence on/off;
* warped hypertime with Gaussian mixtures (:class:`fremen.temporal.HyperTimeGmm`, Krajník
  et al. 2019): circles, clusters and covariance regularisation;
* a kernel density on the circles of the day and the week
  (:class:`fremen.temporal.PeriodicKde`): concentrations, forgetting time, pseudo-count;
* convex blends of the best FreMEn and the best other model, the weight also chosen by
  cross-validation.

The candidate with the lowest mean validation MSE is the *selected model*; it and the
best of each family are refitted on all the training data. Only then are the test files
opened, and every model is scored on them once, beside fixed baselines that need no
choice: the static model (the last training state), the averaged model (μ, FreMEn
order 0) and FreMEn order 2 with the reference implementation's 168 harmonics.
"""

from __future__ import annotations

import itertools
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fremen.grid import DAY_S, WEEK_S, FremenGrid
from fremen.temporal import HyperTimeGmm, HyperTimeGmmConfig, PeriodicKde, PeriodicKdeConfig
from nodes.harness import Figure, Panel, Progress, Series, write_json, write_plot
from nodes.harness import format_table as figure_table

Predictor = Callable[[np.ndarray], np.ndarray]

#: Candidate period sets Ω of the FreMEn family.
OMEGA_SETS: dict[str, tuple[float, ...]] = {
    "week/k, k=1..7": tuple(WEEK_S / k for k in range(1, 8)),
    "day/k, k=1..24": tuple(DAY_S / k for k in range(1, 25)),
    "week/k, k=1..28": tuple(WEEK_S / k for k in range(1, 29)),
    "week/k, k=1..168": tuple(WEEK_S / k for k in range(1, 169)),
}
#: The reference implementation's Ω (the week and its 168 hourly harmonics).
REFERENCE_OMEGA = "week/k, k=1..168"
#: The share of FreMEn order 2's test MSE the selected model must stay within.
TARGET_RATIO = 0.95


class DoorDataError(ValueError):
    """A data file is missing or not in the ``unix_time state`` format."""


@dataclass(frozen=True)
class DoorProtocol:
    """The selection protocol and the candidate grids.

    Attributes:
        first_origin_weeks: the first fold trains on this many weeks.
        horizon_weeks: each fold validates on this many weeks after its origin.
        quick: smaller candidate grids (CI).
        seed: seeds the mixtures' initialisation.
    """

    first_origin_weeks: int = 4
    horizon_weeks: int = 3
    quick: bool = False
    seed: int = 0

    def omegas(self) -> dict[str, tuple[float, ...]]:
        keep = ("week/k, k=1..28", REFERENCE_OMEGA) if self.quick else tuple(OMEGA_SETS)
        return {k: OMEGA_SETS[k] for k in keep}

    def orders(self) -> tuple[int, ...]:
        return tuple(range(0, 11)) + ((12, 16) if self.quick else (12, 14, 16, 20, 24, 32))

    def kde_grid(self) -> list[PeriodicKdeConfig]:
        if self.quick:
            axes: tuple[tuple[float, ...], ...] = (
                (300.0, 1000.0), (3.0, 10.0, 30.0), (14 * DAY_S, 28 * DAY_S, math.inf),
                (3.0, 10.0))
        else:
            axes = ((100.0, 300.0, 1000.0, 3000.0), (0.0, 3.0, 10.0, 30.0),
                    (7 * DAY_S, 14 * DAY_S, 28 * DAY_S, math.inf), (1.0, 3.0, 10.0, 30.0))
        return [PeriodicKdeConfig(kappa_day=a, kappa_week=b, forget_s=c, prior_count=d)
                for a, b, c, d in itertools.product(*axes)]

    def gmm_grid(self) -> list[HyperTimeGmmConfig]:
        if self.quick:
            return [HyperTimeGmmConfig(n_periods=2, clusters=4, reg=0.03)]
        return [HyperTimeGmmConfig(n_periods=3, clusters=c, reg=r)
                for c, r in itertools.product((2, 4, 8), (0.003, 0.03, 0.1))]


# ---------------------------------------------------------------------- data
def _load(path: Path, columns: int) -> np.ndarray:
    try:
        arr = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as exc:
        raise DoorDataError(f"{path}: cannot read ({exc})") from exc
    if arr.shape[1] != columns or arr.shape[0] == 0:
        raise DoorDataError(f"{path}: expected {columns} column(s), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise DoorDataError(f"{path}: holds non-finite values")
    return arr


def load_training(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times_s, states in [0, 1]) of ``folder/training_data.txt``, in time order."""
    train = _load(Path(folder) / "training_data.txt", 2)
    train = train[np.argsort(train[:, 0], kind="stable")]
    return train[:, 0], np.clip(train[:, 1], 0.0, 1.0)


_TEST_NAME = re.compile(r"test_times_(\d+)\.txt")


def load_test_weeks(folder: Path) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Every ``test_times_K.txt`` / ``test_data_K.txt`` pair: [(K, times_s, states)], by K."""
    folder = Path(folder)
    found = sorted((int(m.group(1)), p) for p in folder.glob("test_times_*.txt")
                   if (m := _TEST_NAME.fullmatch(p.name)))
    if not found:
        raise DoorDataError(f"{folder}: no test_times_K.txt files")
    weeks = []
    for k, times_path in found:
        data_path = folder / f"test_data_{k}.txt"
        if not data_path.exists():
            raise DoorDataError(f"{times_path}: no matching {data_path.name}")
        t = _load(times_path, 1)[:, 0]
        s = _load(data_path, 1)[:, 0]
        if t.size != s.size:
            raise DoorDataError(f"test week {k}: {t.size} times but {s.size} states")
        weeks.append((k, t, np.clip(s, 0.0, 1.0)))
    return weeks


def train_cell(times: np.ndarray, states: np.ndarray, periods: tuple[float, ...]) -> FremenGrid:
    """A one-cell grid trained on a state series (states in [0, 1])."""
    grid = FremenGrid((1, 1), 1.0, periods_s=periods)
    _integrate(grid, times, np.rint(states * 100).astype(np.int8))
    return grid


def _integrate(grid: FremenGrid, times: np.ndarray, cells: np.ndarray) -> None:
    for t, v in zip(times, cells, strict=True):
        grid.integrate(np.array([v], dtype=np.int8), float(t))


# ---------------------------------------------------------------------- selection
@dataclass(frozen=True)
class Fold:
    """Training samples [0, train_end) and the validation samples' indices."""

    origin_s: float
    train_end: int
    validate: np.ndarray


def rolling_folds(times: np.ndarray, protocol: DoorProtocol) -> list[Fold]:
    """Rolling-origin folds over the training data (see the module notes)."""
    folds = []
    k = protocol.first_origin_weeks
    while True:
        origin = float(times[0] + k * WEEK_S)
        if origin >= times[-1]:
            break
        lo = int(np.searchsorted(times, origin, side="left"))
        hi = int(np.searchsorted(times, origin + protocol.horizon_weeks * WEEK_S, side="left"))
        if hi > lo and lo > 0:
            folds.append(Fold(origin, lo, np.arange(lo, hi)))
        k += 1
    if not folds:
        raise DoorDataError(
            f"the training data spans {(times[-1] - times[0]) / DAY_S:.1f} days: too short "
            f"for a fold after {protocol.first_origin_weeks} weeks")
    return folds


@dataclass
class Candidate:
    """A model with its cross-validation result and how to refit it."""

    family: str
    label: str
    fold_mse: list[float]
    fit: Callable[[np.ndarray, np.ndarray], Predictor] | None = None
    fold_pred: list[np.ndarray] = field(default_factory=list, repr=False)

    @property
    def cv_mse(self) -> float:
        return float(np.mean(self.fold_mse))


class Selection:
    """The cross-validated candidates; keeps fold predictions of each family's best."""

    def __init__(self, folds: list[Fold], states: np.ndarray) -> None:
        self.folds = folds
        self.truth = [states[f.validate] for f in folds]
        self.candidates: list[Candidate] = []
        self.best: dict[str, Candidate] = {}

    def add(self, family: str, label: str, preds: list[np.ndarray],
            fit: Callable[[np.ndarray, np.ndarray], Predictor] | None = None) -> Candidate:
        mse = [float(np.mean((p - y) ** 2)) for p, y in zip(preds, self.truth, strict=True)]
        cand = Candidate(family, label, mse, fit)
        self.candidates.append(cand)
        best = self.best.get(family)
        if best is None or cand.cv_mse < best.cv_mse:
            cand.fold_pred = preds
            self.best[family] = cand
        return cand

    def selected(self) -> Candidate:
        return min(self.candidates, key=lambda c: c.cv_mse)


def _fremen_candidates(sel: Selection, times: np.ndarray, states: np.ndarray,
                       protocol: DoorProtocol, bar: Progress) -> dict[str, FremenGrid]:
    """One incremental pass per Ω: predict each fold at its origin, then go on to the end.

    The grid after the pass holds all the training data: it is the refitted model.
    """
    cells = np.rint(states * 100).astype(np.int8)
    grids = {}
    for name, periods in protocol.omegas().items():
        grid = FremenGrid((1, 1), 1.0, periods_s=periods)
        done = 0
        preds: dict[tuple[int, bool], list[np.ndarray]] = {}
        for fold in sel.folds:
            _integrate(grid, times[done:fold.train_end], cells[done:fold.train_end])
            done = fold.train_end
            tv = times[fold.validate]
            for m, persist in itertools.product(protocol.orders(), (False, True)):
                preds.setdefault((m, persist), []).append(
                    grid.predict_series([0], tv, order=m, persistence=persist)[0])
        _integrate(grid, times[done:], cells[done:])
        grids[name] = grid
        for (m, persist), p in preds.items():
            sel.add("fremen", f"FreMEn Ω={name} m={m}{' +persistence' if persist else ''}", p,
                    _grid_fit(grid, m, persist))
        bar.step(note=f"FreMEn Ω={name}")
    return grids


def _grid_fit(grid: FremenGrid, order: int, persist: bool) -> Callable[..., Predictor]:
    # The pass has already trained the grid on all the data.
    def fit(_t: np.ndarray, _s: np.ndarray) -> Predictor:
        return lambda tt: grid.predict_series([0], tt, order=order, persistence=persist)[0]
    return fit


def _kde_candidates(sel: Selection, times: np.ndarray, states: np.ndarray,
                    protocol: DoorProtocol, bar: Progress) -> None:
    for cfg in protocol.kde_grid():
        preds = [PeriodicKde(cfg).fit(times[:f.train_end], states[:f.train_end])
                 .predict(times[f.validate]) for f in sel.folds]
        forget = "∞" if math.isinf(cfg.forget_s) else f"{cfg.forget_s / DAY_S:.0f} d"
        label = (f"periodic KDE κ_day={cfg.kappa_day:g} κ_week={cfg.kappa_week:g} "
                 f"forget={forget} prior={cfg.prior_count:g}")

        def fit(t: np.ndarray, s: np.ndarray, cfg: PeriodicKdeConfig = cfg) -> Predictor:
            return PeriodicKde(cfg).fit(t, s).predict
        sel.add("periodic KDE", label, preds, fit)
    bar.step(note="periodic KDE")


def _gmm_candidates(sel: Selection, times: np.ndarray, states: np.ndarray,
                    protocol: DoorProtocol, bar: Progress) -> None:
    for ci, cfg in enumerate(protocol.gmm_grid()):
        per_n: dict[int, list[np.ndarray]] = {}
        for fi, f in enumerate(sel.folds):
            rng = np.random.default_rng([protocol.seed, ci, fi])
            model = HyperTimeGmm(cfg, rng).fit(times[:f.train_end], states[:f.train_end])
            for n in range(1, cfg.n_periods + 1):
                per_n.setdefault(n, []).append(model.predict(times[f.validate], n_periods=n))
        for n, preds in per_n.items():
            def fit(t: np.ndarray, s: np.ndarray, cfg: HyperTimeGmmConfig = cfg, n: int = n,
                    ci: int = ci) -> Predictor:
                rng = np.random.default_rng([protocol.seed, ci, len(sel.folds)])
                model = HyperTimeGmm(cfg, rng).fit(t, s)
                return lambda tt: model.predict(tt, n_periods=n)
            sel.add("hypertime GMM",
                    f"hypertime GMM circles={n} clusters={cfg.clusters} reg={cfg.reg:g}",
                    preds, fit)
        bar.step(note=f"hypertime GMM {ci + 1}")


def _blend_candidates(sel: Selection) -> None:
    """w·(best FreMEn) + (1 − w)·(best other model), w on a 0.1 lattice inside (0, 1)."""
    fremen = sel.best["fremen"]
    others = [c for fam, c in sel.best.items() if fam != "fremen"]
    if not others:
        return
    other = min(others, key=lambda c: c.cv_mse)
    for w in np.round(np.arange(0.1, 1.0, 0.1), 1):
        preds = [w * a + (1 - w) * b
                 for a, b in zip(fremen.fold_pred, other.fold_pred, strict=True)]

        def fit(t: np.ndarray, s: np.ndarray, w: float = float(w)) -> Predictor:
            assert fremen.fit is not None and other.fit is not None
            pa, pb = fremen.fit(t, s), other.fit(t, s)
            return lambda tt: w * pa(tt) + (1 - w) * pb(tt)
        sel.add("blend", f"blend {w:.1f}·[{fremen.label}] + {1 - w:.1f}·[{other.label}]",
                preds, fit)


def select_models(times: np.ndarray, states: np.ndarray, protocol: DoorProtocol,
                  bar: Progress | None = None) -> tuple[Selection, dict[str, FremenGrid]]:
    """Cross-validate every candidate on the training series; nothing else is read."""
    folds = rolling_folds(times, protocol)
    sel = Selection(folds, states)
    own = bar or Progress(selection_steps(protocol), "door: cross-validation")
    grids = _fremen_candidates(sel, times, states, protocol, own)
    _kde_candidates(sel, times, states, protocol, own)
    _gmm_candidates(sel, times, states, protocol, own)
    _blend_candidates(sel)
    return sel, grids


def selection_steps(protocol: DoorProtocol) -> int:
    return len(protocol.omegas()) + 1 + len(protocol.gmm_grid())


# ---------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class ModelRow:
    """One model's test scores: per week (K, MSE, 0.5-threshold error rate) and means."""

    model: str
    chosen: str
    cv_mse: float | None
    weeks: tuple[tuple[int, float, float], ...]

    @property
    def mse(self) -> float:
        return float(np.mean([w[1] for w in self.weeks]))

    @property
    def error_rate(self) -> float:
        return float(np.mean([w[2] for w in self.weeks]))


def _score(name: str, chosen: str, cv: float | None, predict: Predictor,
           weeks: list[tuple[int, np.ndarray, np.ndarray]]) -> ModelRow:
    out = []
    for k, t, s in weeks:
        p = np.asarray(predict(t), dtype=np.float64)
        out.append((k, float(np.mean((p - s) ** 2)), float(np.mean((p >= 0.5) != (s >= 0.5)))))
    return ModelRow(name, chosen, cv, tuple(out))


@dataclass
class DoorReport:
    dataset: str
    training_samples: int
    training_span_days: float
    folds: int
    candidates: int
    selected: str
    rows: list[ModelRow]
    figures: list[Figure]
    predictions: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    runtime_s: float

    def row(self, model: str) -> ModelRow:
        return next(r for r in self.rows if r.model == model)


def run_door_experiment(folder: str | Path, protocol: DoorProtocol | None = None) -> DoorReport:
    """Select on the training data by cross-validation, then score on the test weeks once."""
    t_start = time.perf_counter()
    proto = protocol or DoorProtocol()
    folder = Path(folder)
    times, states = load_training(folder)
    with Progress(selection_steps(proto) + 1, "door: cross-validation, then test") as bar:
        sel, grids = select_models(times, states, proto, bar)
        chosen = sel.selected()
        models: list[tuple[str, str, float | None, Predictor]] = []
        # Refit on all the training data, before any test file is opened.
        for name, cand in [("selected model", chosen)] + [
                (f"best {fam} (CV)", c) for fam, c in sel.best.items()]:
            assert cand.fit is not None
            models.append((name, cand.label, cand.cv_mse, cand.fit(times, states)))
        ref = grids.get(REFERENCE_OMEGA) or train_cell(times, states, OMEGA_SETS[REFERENCE_OMEGA])
        f2_cv = next((c.cv_mse for c in sel.candidates
                      if c.label == f"FreMEn Ω={REFERENCE_OMEGA} m=2"), None)
        last = float(states[-1])
        models += [
            ("fremen order 2", f"fixed: Ω = {REFERENCE_OMEGA} (reference)", f2_cv,
             lambda tt: ref.predict_series([0], tt, order=2, persistence=False)[0]),
            ("averaged", "fixed: μ (FreMEn order 0)", None,
             lambda tt: ref.predict_series([0], tt, model="averaged")[0]),
            ("static", "fixed: the last training state", None,
             lambda tt: np.full(tt.size, last)),
        ]
        weeks = load_test_weeks(folder)
        rows = [_score(n, c, cv, p, weeks) for n, c, cv, p in models]
        first = weeks[0]
        predictions = {n: (first[1], first[2], np.asarray(p(first[1]))) for n, _, _, p in models
                       if n in ("selected model", "fremen order 2")}
        bar.step(note="test weeks")
    report = DoorReport(
        dataset=str(folder), training_samples=int(times.size),
        training_span_days=float((times[-1] - times[0]) / DAY_S), folds=len(sel.folds),
        candidates=len(sel.candidates), selected=chosen.label, rows=rows, figures=[],
        predictions=predictions, runtime_s=0.0)
    report.figures = _figures(report)
    report.runtime_s = time.perf_counter() - t_start
    return report


def _figures(rep: DoorReport) -> list[Figure]:
    sel, f2 = rep.row("selected model"), rep.row("fremen order 2")
    figs = [
        Figure("selected model MSE", sel.mse, "-", f"<= {TARGET_RATIO * f2.mse:.4f}"),
        Figure("fremen order 2 MSE", f2.mse, "-", "-"),
        Figure("selected model MSE / fremen order 2 MSE", sel.mse / f2.mse, "ratio",
               f"<= {TARGET_RATIO}"),
        Figure("selected model 0.5-threshold error rate", sel.error_rate, "share", "-"),
        Figure("fremen order 2 0.5-threshold error rate", f2.error_rate, "share", "-"),
    ]
    for r in rep.rows:
        if r.model not in ("selected model", "fremen order 2"):
            figs.append(Figure(f"{r.model} MSE", r.mse, "-", "-"))
    if sel.cv_mse is not None:
        figs.append(Figure("selected model cross-validation MSE", sel.cv_mse, "-", "-"))
    if f2.cv_mse is not None:
        figs.append(Figure("fremen order 2 cross-validation MSE", f2.cv_mse, "-", "-"))
    for k, mse, _ in sel.weeks:
        figs.append(Figure(f"selected model MSE, test week {k}", mse, "-", "-"))
    figs.append(Figure("test weeks", float(len(sel.weeks)), "weeks", "-"))
    return figs


def format_report(rep: DoorReport) -> str:
    """The models' table (MSE and 0.5-threshold error rate per test week) and the figures."""
    ks = [k for k, _, _ in rep.rows[0].weeks]
    head = f"{'model':<28}{'cv mse':>9}" + "".join(f"  wk{k} mse  wk{k} err" for k in ks)
    head += "   mean mse  mean err"
    lines = [f"door benchmark: {rep.training_samples} training samples over "
             f"{rep.training_span_days:.1f} days; {rep.candidates} candidates chosen by "
             f"{rep.folds}-fold rolling-origin cross-validation on the training data; "
             f"{len(ks)} test weeks scored once", head, "-" * len(head)]
    for r in rep.rows:
        cv = f"{r.cv_mse:9.4f}" if r.cv_mse is not None else f"{'-':>9}"
        cells = "".join(f"  {mse:7.4f}  {err:7.3f}" for _, mse, err in r.weeks)
        lines.append(f"{r.model:<28}{cv}{cells}   {r.mse:8.4f}  {r.error_rate:8.3f}")
    lines.append("")
    lines += [f"{r.model}: {r.chosen}" for r in rep.rows]
    lines.append("")
    lines.append("published comparison: FreMEn order 2 with the reference CFrelement's 168 "
                 "harmonics (the 'fremen order 2' row)")
    lines.append(figure_table("figures", rep.figures))
    return "\n".join(lines)


def plot_report(rep: DoorReport, path: str | Path) -> None:
    """The first test week (truth, selected model, FreMEn order 2) and the mean test MSEs."""
    lines = []
    t, truth, _ = next(iter(rep.predictions.values()))
    days = (t - t[0]) / DAY_S
    lines.append(Series("door open (truth)", days.tolist(), truth.tolist(), (200, 200, 200)))
    for name, (_, _, p) in rep.predictions.items():
        lines.append(Series(name, days.tolist(), p.tolist()))
    panels = [
        Panel(f"first test week: p(open), {rep.selected[:90]}", "days", "p", tuple(lines),
              ylim=(0.0, 1.0)),
        Panel("mean MSE over the test weeks", "", "MSE",
              bars=tuple((r.model.replace("best ", "").replace(" (CV)", ""), r.mse)
                         for r in rep.rows)),
    ]
    write_plot(path, panels, title=f"fremen-nav experiment door: {rep.dataset}")


def main(data: str, json_path: str | None = None, plot_path: str | None = None,
         quick: bool = False, seed: int = 0) -> int:
    rep = run_door_experiment(Path(data), DoorProtocol(quick=quick, seed=seed))
    print(format_report(rep))
    print(f"ran in {rep.runtime_s:.1f} s")
    if json_path:
        meta: dict[str, Any] = {
            "dataset": rep.dataset, "seed": seed, "quick": quick,
            "runtime_s": round(rep.runtime_s, 1), "selected": rep.selected,
            "folds": rep.folds, "candidates": rep.candidates,
            "models": [{"model": r.model, "chosen": r.chosen, "cv_mse": r.cv_mse,
                        "mse": r.mse, "error_rate": r.error_rate,
                        "weeks": [{"week": k, "mse": m, "error_rate": e}
                                  for k, m, e in r.weeks]} for r in rep.rows],
        }
        write_json(json_path, "door", rep.figures, meta)
        print(f"wrote {json_path}")
    if plot_path:
        plot_report(rep, plot_path)
        print(f"wrote {plot_path}")
    return 0
