"""The in-process stack against the live one on the same patrols.

The §V experiments run the cores in one process (:mod:`nodes.experiments.loop`). This
check runs ``fremen-nav demo`` (every node its own process behind Zenoh, the simulator
time-warped) for one simulated day of one patrol, then the in-process stack with the
demo's settings (:func:`~nodes.experiments.loop.demo_settings`) from the same instant and
the same seed, and compares the patrols' average speed and localisation error (p95).
Target: the in-process average speed within 20 % of the live one. The error's p95 is
reported beside it (it depends on the live loop's latencies, which one process lacks).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from nodes.experiments import office as office_mod
from nodes.experiments.loop import DEMO_WAYPOINTS, InProcessStack, demo_settings
from nodes.harness import Figure, report

__all__ = ["compare", "main", "run_live"]

HOURS = (10.0,)  # the demo's first patrol hour


def run_live(out: Path, seed: int, timeout_s: float = 1800.0) -> list[dict[str, Any]]:
    """``fremen-nav demo --days 1 --patrols-per-day 1``; its patrol rows."""
    cmd = [sys.executable, "-m", "nodes.cli", "demo", "--days", "1", "--patrols-per-day", "1",
           "--seed", str(seed), "--out", str(out)]
    subprocess.run(cmd, check=True, timeout=timeout_s, stdout=subprocess.DEVNULL)
    doc = json.loads((out / "summary.json").read_text())
    rows: list[dict[str, Any]] = doc["patrols"]
    return rows


def run_in_process(first_start_s: float, n: int, seed: int) -> list[tuple[float, float]]:
    """(speed m/s, error p95 m) of ``n`` patrols from the demo's start before
    ``first_start_s`` (the half hour before its first patrol hour)."""
    off = office_mod.setup()
    start = math.floor(first_start_s / 3600.0) * 3600.0 - 1800.0
    s = demo_settings(off.robot, hours=HOURS, waypoints=DEMO_WAYPOINTS, seed=seed)
    stack = InProcessStack(off.sim, off.robot, s, start, seed, off.seed_plan, start - 3600.0,
                           geometry=(off.origin, off.shape), anchor=off.floor_plan == 100)
    out = []
    for _ in range(n):
        r = stack.run_patrol()
        out.append((r.report.average_speed_mps, r.error_percentile(95)))
    return out


def compare(live: list[dict[str, Any]], inproc: list[tuple[float, float]]) -> list[Figure]:
    v_live = float(np.mean([r["speed_mps"] for r in live]))
    v_in = float(np.mean([v for v, _ in inproc]))
    e_live = float(np.nanmean([r["err_p95_m"] for r in live]))
    e_in = float(np.nanmean([e for _, e in inproc]))
    return [
        Figure("patrols, live / in-process", float(len(live)), "", "-"),
        Figure("average speed, live stack", v_live, "m/s", "-"),
        Figure("average speed, in process", v_in, "m/s", "-"),
        Figure("average speed: in process off the live stack", 100.0 * abs(v_in - v_live)
               / v_live, "%", "<= 20"),
        Figure("localisation error p95, live stack", e_live, "m", "-"),
        Figure("localisation error p95, in process", e_in, "m", "-"),
    ]


def main(json_path: str | None, seed: int = 0) -> int:
    with tempfile.TemporaryDirectory(prefix="livecheck-") as tmp:
        live = run_live(Path(tmp), seed)
    if not live:
        print("livecheck: the live demo finished no patrol", file=sys.stderr)
        return 1
    inproc = run_in_process(float(live[0]["start"]), len(live), seed)
    meta = {"seed": seed, "command": f"fremen-nav experiment livecheck --seed {seed}",
            "live": live}
    return report("the in-process stack against the live stack (fremen-nav demo)",
                  "experiment-livecheck", compare(live, inproc), json_path, meta)
