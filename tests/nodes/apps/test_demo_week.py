"""End to end: the default demo, seven simulated days, held to what the README states.

The README's seven-day table is this run (seed 0). Where the demo meets its target the
test asserts the target. Where it does not, or meets it on one seed and not the other,
the test asserts a bound above the figures measured (README), for the run-to-run spread
of a live stack whose thread timing moves the filter's resampling, so that they cannot
get worse unseen:

* localisation p95 ≤ 0.13 m (target 0.10 m; measured 0.070 and 0.091 m on seed 0 here
  and 0.095 m on seed 1; 0.088, 0.104, 0.112 and 0.1006 m in four clean-clone CI runs
  of seed 0; 0.080–0.109 m over five seed-0 runs before each CAN cycle carried its own
  time): met here, missed in three of the four CI runs;
* localisation max ≤ 0.30 m (target 0.25 m; measured 0.170 and 0.190 m here, 0.167–
  0.220 m in CI, 0.210 m on seed 1; before the stamping fix 0.152–0.244 m on seed 0
  and 0.301 m on seed 1; CI's runs of older code gave 0.285, 0.316 and 0.358 m): one
  pose of one shut-door patrol.

Recoveries are held to the one-day test's bounds, ≤ 3 a patrol on average and ≤ 8 in
any (a navigator gives up a goal after 8): measured 0.3 and 2 (seed 0), 0.6 and 4
(seed 1), earlier 0.5 and 6, 1.1 and 5 (and a patrol of 18 that the escape from a
contact has since fixed).

Bumper contacts are held to ≤ 7 over the week, one a simulated day: a person who walks
into the robot is one too (the simulated people do not give way), so no target of 0.
Measured 2 here (both at office_a's doorway, one patrol), and 2-5 in the CI runs that
were counted from their recordings.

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
    assert fig["FreMEn error / static error"] <= 0.75
    assert fig["FreMEn error / averaged error"] <= 1.0
    assert fig["gate: normal maps passed, held-out half"] >= 95.0
    for fault in ("0.3 m 0", "0.5 m 0", "1 m 0", "0 m 5", "0 m 10", "0 m 20", "0.5 m 10"):
        assert fig[f"gate: rejected, knocked {fault} deg"] == 100.0, fault
    wps = summary["waypoints"]
    assert len(wps) == 28 * 4, len(wps)
    assert fig["waypoints missed though reachable"] == 0, [w for w in wps if not w["reached"]]
    assert fig["recoveries before an unreachable waypoint failed, most"] <= 2
    # Not met, or met on one seed only: held above the README's figures.
    assert fig["localisation error p95, all patrols"] <= 0.13
    assert fig["localisation error max, all patrols"] <= 0.30
    recoveries = [r["recoveries"] for r in rows]
    assert sum(recoveries) <= 3 * len(rows) and max(recoveries) <= 8, recoveries
    assert fig["bumper contacts while patrolling"] <= 7, summary["bumps"]
