"""End to end: the default demo, seven simulated days, held to what the README states.

The README's seven-day table is this run (seed 0). Where the demo meets its target the
test asserts the target. Where it does not, the test asserts a bound above the figures
measured (README), for the run-to-run spread of a live stack whose thread timing moves
the filter's resampling, so that they cannot get worse unseen:

* localisation p95 ≤ 0.25 m (measured 0.116 m on the training seed and 0.161 m on
  seed 0; target 0.10 m, not met) and max ≤ 0.75 m (measured 0.27 m and 0.44 m; target
  0.25 m): a patrol that meets every door shut where the prediction has it open is
  pulled off by tens of centimetres (the first evening once reached 0.53 m in CI), so
  the bound on the maximum only catches a lost robot;
* the gate on the run's own maps: shifts of 0.3-1 m rejected ≥ 75 % (measured 93 %;
  target 100 %, not met).

FreMEn / static on the changing cells meets its target (0.744 ≤ 0.75, and 0.741 on the
training seed) by too little for a second run to be sure of; the test holds it at ≤ 0.85.
The one-day test (``test_demo_e2e.py``) runs the same loop in a minute; this one takes
about seven.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import REPO

pytestmark = pytest.mark.system


def test_the_default_demo_for_a_week(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "nodes.cli", "demo", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(proc.stdout[-6000:])
    summary = json.loads((out / "summary.json").read_text())
    fig = {f["name"]: f["value"] for f in summary["figures"]}
    rows = summary["patrols"]
    assert len(rows) == 28
    # Met: asserted at the targets.
    assert fig["patrols docked"] == 100.0
    assert fig["normal patrol maps accepted"] >= 95.0
    assert fig["achieved real-time factor while patrolling"] >= 10.0
    assert fig["FreMEn error / averaged error"] <= 1.0
    assert fig["gate: normal maps passed, held-out half"] >= 95.0
    for deg in (5, 10, 20):
        assert fig[f"gate: rejected, knocked 0 m {deg} deg"] == 100.0
    assert fig["gate: rejected, knocked 0.5 m 10 deg"] == 100.0
    # Not met, or met by too little: held above the README's figures.
    assert fig["localisation error p95, all patrols"] <= 0.25
    assert fig["localisation error max, all patrols"] <= 0.75
    assert fig["FreMEn error / static error"] <= 0.85
    for shift in ("0.3", "0.5", "1"):
        assert fig[f"gate: rejected, knocked {shift} m 0 deg"] >= 75.0
