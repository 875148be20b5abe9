"""The in-process stack of the §V experiments against the live stack (``experiment
livecheck``): ``fremen-nav demo`` for a day of four patrols at 4x, every node its own
process, then the in-process stack from the same instant and seed.

Asserted at the issue's threshold: the in-process average speed within 20 % of the live
one (2.6 % in the README's run). The live run's timing is not deterministic, so the
figure moves from run to run; at the demo's 12x the live robot drives about a fifth
slower than at 4x, which this test does not cover (see the module docstring of
:mod:`nodes.experiments.livecheck`).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nodes.experiments import livecheck

pytestmark = pytest.mark.system


def test_the_in_process_stack_drives_as_the_live_one(tmp_path: Path) -> None:
    out = tmp_path / "livecheck.json"
    assert livecheck.main(str(out), seed=0, rtf=livecheck.DEFAULT_RTF) == 0
    doc = json.loads(out.read_text())
    fig = {f["name"]: f for f in doc["figures"]}
    assert fig["patrols, live / in-process"]["value"] == 4.0, doc["live"]
    off = fig["average speed: in process off the live stack"]
    assert off["value"] <= 20.0, (doc["live"], doc["inprocess"])
    # Both stacks localise: a lost robot would also drive at some speed.
    assert fig["localisation error p95, live stack"]["value"] <= 0.25, doc["live"]
    assert fig["localisation error p95, in process"]["value"] <= 0.25, doc["inprocess"]
