"""The door benchmark: predicting a real office door's state (FreMEn benchmark format).

Data: a folder with ``training_data.txt`` (``unix_time state`` per line) and, per test
week N, ``test_times_N.txt`` and ``test_data_N.txt``. The models are trained on the
training data alone and predict each test time; we report the mean squared error and
the error rate of the prediction thresholded at 0.5, per week and on average.

The same run compares candidate period sets Ω, which is how the grid's default Ω is
chosen (see ``fremen.grid.DEFAULT_PERIODS_S``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fremen.grid import DAY_S, DEFAULT_PERIODS_S, WEEK_S, FremenGrid

OMEGA_CANDIDATES: dict[str, tuple[float, ...]] = {
    "week/k, k=1..7 (week to day)": tuple(WEEK_S / k for k in range(1, 8)),
    "day/k, k=1..24 (daily rhythm only)": tuple(DAY_S / k for k in range(1, 25)),
    "week/k, k=1..28 (default)": DEFAULT_PERIODS_S,
    "week/k, k=1..168 (reference CFrelement)": tuple(WEEK_S / k for k in range(1, 169)),
}


class DoorDataError(ValueError):
    """A data file is missing or not in the ``unix_time state`` format."""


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


def load_door_data(folder: Path) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """(train times, train states, [(test times, test states), ...]) from ``folder``."""
    train = _load(folder / "training_data.txt", 2)
    order = np.argsort(train[:, 0], kind="stable")
    train = train[order]
    weeks = []
    n = 1
    while (folder / f"test_times_{n}.txt").exists():
        t = _load(folder / f"test_times_{n}.txt", 1)[:, 0]
        s = _load(folder / f"test_data_{n}.txt", 1)[:, 0]
        if t.size != s.size:
            raise DoorDataError(f"test week {n}: {t.size} times but {s.size} states")
        weeks.append((t, s))
        n += 1
    if not weeks:
        raise DoorDataError(f"{folder}: no test_times_1.txt")
    states = np.clip(train[:, 1], 0.0, 1.0)
    return train[:, 0], states, weeks


def train_cell(times: np.ndarray, states: np.ndarray, periods: tuple[float, ...]) -> FremenGrid:
    """A one-cell grid trained on a state series (states in [0, 1])."""
    grid = FremenGrid((1, 1), 1.0, periods_s=periods)
    cells = np.rint(states * 100).astype(np.int8)
    for t, v in zip(times, cells, strict=True):
        grid.integrate(np.array([v], dtype=np.int8), float(t))
    return grid


def _scores(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    return {
        "mse": float(np.mean((pred - truth) ** 2)),
        "error_rate": float(np.mean((pred >= 0.5) != (truth >= 0.5))),
    }


def run_door_experiment(folder: Path, orders: range = range(6)) -> dict[str, Any]:
    """Train on the training data, evaluate every model on every test week."""
    times, states, weeks = load_door_data(folder)
    rows: list[dict[str, Any]] = []

    def add(name: str, predict: Any) -> None:
        per_week = []
        for i, (tt, st) in enumerate(weeks, start=1):
            s = _scores(np.asarray(predict(tt)), st)
            per_week.append({"week": i, **s})
        rows.append({
            "model": name,
            "weeks": per_week,
            "mse": float(np.mean([w["mse"] for w in per_week])),
            "error_rate": float(np.mean([w["error_rate"] for w in per_week])),
        })

    grid = train_cell(times, states, DEFAULT_PERIODS_S)
    last = float(states[-1])
    add("static", lambda tt: np.full(tt.size, last))
    add("averaged", lambda tt: grid.predict_series([0], tt, model="averaged")[0])
    for m in orders:
        for persist in (False, True):
            label = f"fremen order={m}{' +persistence' if persist else ''}"
            add(label, lambda tt, m=m, p=persist: grid.predict_series(
                [0], tt, order=m, persistence=p)[0])

    omega = []
    for name, periods in OMEGA_CANDIDATES.items():
        g = grid if periods == DEFAULT_PERIODS_S else train_cell(times, states, periods)
        per_order = []
        for m in orders:
            err = [_scores(g.predict_series([0], tt, order=m, persistence=False)[0], st)
                   for tt, st in weeks]
            per_order.append({
                "order": m,
                "mse": float(np.mean([e["mse"] for e in err])),
                "error_rate": float(np.mean([e["error_rate"] for e in err])),
            })
        best = min(per_order, key=lambda r: r["mse"])
        omega.append({"omega": name, "periods": len(periods), "best_order": best["order"],
                      "best_mse": best["mse"], "orders": per_order})

    base = {r["model"]: r for r in rows}
    fremen_rows = [r for r in rows if r["model"].startswith("fremen") and "order=0" not in r["model"]]
    best_f = min(fremen_rows, key=lambda r: r["mse"])
    return {
        "dataset": str(folder),
        "training_samples": int(times.size),
        "training_span_days": float((times[-1] - times[0]) / DAY_S),
        "test_weeks": len(weeks),
        "models": rows,
        "omega_comparison": omega,
        "best_fremen": best_f["model"],
        "fremen_beats_static_and_averaged": bool(
            best_f["mse"] < base["static"]["mse"] and best_f["mse"] < base["averaged"]["mse"]
            and base["fremen order=2"]["mse"] < min(base["static"]["mse"], base["averaged"]["mse"])
        ),
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table (MSE and 0.5-threshold error rate per week)."""
    weeks = report["test_weeks"]
    head = f"{'model':<34}" + "".join(f"  wk{i} mse  wk{i} err" for i in range(1, weeks + 1))
    head += "   mean mse  mean err"
    lines = [f"door benchmark: {report['training_samples']} training samples over "
             f"{report['training_span_days']:.1f} days, {weeks} test weeks", head, "-" * len(head)]
    for r in report["models"]:
        cells = "".join(f"  {w['mse']:7.4f}  {w['error_rate']:7.3f}" for w in r["weeks"])
        lines.append(f"{r['model']:<34}{cells}   {r['mse']:8.4f}  {r['error_rate']:8.3f}")
    lines.append("")
    lines.append(f"{'candidate Ω':<44}{'periods':>8}{'best m':>8}{'best mse':>10}")
    for o in report["omega_comparison"]:
        lines.append(f"{o['omega']:<44}{o['periods']:>8}{o['best_order']:>8}{o['best_mse']:>10.4f}")
    lines.append("")
    lines.append(f"best FreMEn model: {report['best_fremen']}; FreMEn beats static and averaged: "
                 f"{report['fremen_beats_static_and_averaged']}")
    return "\n".join(lines)
