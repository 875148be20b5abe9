"""The in-process stack against the live one on the same patrols.

The §V experiments run the cores in one process (:mod:`nodes.experiments.loop`). This
check runs ``fremen-nav demo`` (every node its own process behind Zenoh, the simulator
time-warped) for one simulated day at the demo's four patrol hours, then the in-process stack
with the demo's settings (:func:`~nodes.experiments.loop.demo_settings`) from the same
instant and the same seed, and compares the patrols' average speed and localisation
error (p95). Target: the in-process average speed within 20 % of the live one.

The in-process stack has no latency: a command acts on the next physics step. The live
stack's latencies are wall time, and a time-warped simulator multiplies them: at the
demo's 12x, 10 ms of wall is 120 ms of sim time, and the robot brakes and replans more.
The check therefore runs the live stack at ``--rtf`` (default 4x, where its latencies
stay a small part of the 100 ms control period), the case the in-process experiments
stand for: a robot at real time. The error's p95 is reported beside it.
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

DEFAULT_RTF = 4.0


def run_live(out: Path, seed: int, rtf: float = DEFAULT_RTF,
             timeout_s: float = 1800.0) -> list[dict[str, Any]]:
    """``fremen-nav demo --days 1 --rtf R`` (the demo's four patrol hours); its patrol
    rows."""
    cmd = [sys.executable, "-m", "nodes.cli", "demo", "--days", "1", "--patrols-per-day",
           str(len(office_mod.TRAIN_HOURS)), "--rtf", f"{rtf:g}", "--seed", str(seed),
           "--out", str(out)]
    subprocess.run(cmd, check=True, timeout=timeout_s, stdout=subprocess.DEVNULL)
    doc = json.loads((out / "summary.json").read_text())
    rows: list[dict[str, Any]] = doc["patrols"]
    return rows


def run_in_process(first_start_s: float, n: int, seed: int) -> list[tuple[float, float]]:
    """(speed m/s, error p95 m) of ``n`` patrols from the demo's start before
    ``first_start_s`` (the half hour before its first patrol hour), at the demo's four
    patrol hours."""
    off = office_mod.setup()
    start = math.floor(first_start_s / 3600.0) * 3600.0 - 1800.0
    s = demo_settings(off.robot, hours=office_mod.TRAIN_HOURS, waypoints=DEMO_WAYPOINTS,
                      seed=seed)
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


def main(json_path: str | None, seed: int = 0, rtf: float = DEFAULT_RTF) -> int:
    with tempfile.TemporaryDirectory(prefix="livecheck-") as tmp:
        live = run_live(Path(tmp), seed, rtf)
    if not live:
        print("livecheck: the live demo finished no patrol", file=sys.stderr)
        return 1
    inproc = run_in_process(float(live[0]["start"]), len(live), seed)
    meta = {"seed": seed, "rtf": rtf, "inprocess": [list(x) for x in inproc],
            "command": f"fremen-nav experiment livecheck --seed {seed} --rtf {rtf:g}",
            "live": live}
    return report("the in-process stack against the live stack (fremen-nav demo)",
                  "experiment-livecheck", compare(live, inproc), json_path, meta)
