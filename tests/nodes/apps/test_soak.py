"""The soak: its figures (pure) and a short run of the demo's stack (two simulated days
of four patrols, each node's memory peak over the second day against the first: about
2.5 min on a quiet 2-core machine) asserted at the thresholds."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from nodes.apps.soak import MAX_RSS_GROWTH_PCT, SoakConfig, _day_peak, soak_figures
from tests.helpers import REPO


def test_the_figures_hold_the_worst_node_to_the_growth_limit() -> None:
    figs = {f.name: f for f in soak_figures({"a": 100_000_000, "b": 200_000_000},
                                            {"a": 105_000_000, "b": 230_000_000}, 3, 3,
                                            {"stale_stamp": 4}, 0, 0.2)}
    worst = figs["RSS growth first day -> last day, worst node"]
    assert worst.value == pytest.approx(15.0) and worst.met() is False
    assert figs["RSS a: peak first day -> peak last day"].met()
    assert not figs["RSS b: peak first day -> peak last day"].met()
    assert figs["patrols completed"].met() and figs["stalls over 1 s once warm"].met()
    assert figs["messages dropped (all nodes, all reasons)"].value == 4


def test_memory_is_compared_day_for_day() -> None:
    """The first day's peak against the last day's; a sample counts to the day whose
    patrols were running, the one after the last patrol to the last day. A peak in the
    first day's last patrol (a shut door's looks) is met again by the same patrol of the
    last day, not by the start of that day's first."""
    rss = [(0, 100), (1, 150), (3, 120), (4, 110), (5, 140), (7, 145), (8, 149)]
    samples = [{"patrols": p, "stats": {"a": {"rss_bytes": r}}} for p, r in rss]
    assert _day_peak(samples, "a", 0, 4, 2) == 150
    assert _day_peak(samples, "a", 1, 4, 2) == 149
    assert _day_peak(samples, "b", 1, 4, 2) is None
    with pytest.raises(ValueError, match="days"):
        SoakConfig(days=1)


@pytest.fixture(scope="module")
def soak(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("soak")
    proc = subprocess.run([sys.executable, "-m", "nodes.cli", "soak", "--out", str(out),
                           "--days", "2", "--patrols-per-day", "4", "--sample-period-s", "2"],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    print(proc.stdout[-3000:])
    doc = json.loads((out / "soak.json").read_text())
    doc["returncode"] = proc.returncode
    return dict(doc)


@pytest.mark.system
def test_a_short_soak_completes_its_patrols_with_no_node_restarted(soak: dict[str, Any]) -> None:
    fig = {f["name"]: f for f in soak["figures"]}
    assert fig["patrols completed"]["met"] and fig["patrols that ended on the dock"]["met"]
    assert not soak["restarted"]
    assert set(soak["rss_bytes"]) >= {"sim", "driver", "map_server", "localiser", "mapper",
                                      "planner", "patrol"}


@pytest.mark.system
def test_a_short_soak_stays_within_the_memory_and_stall_limits(soak: dict[str, Any]) -> None:
    fig = {f["name"]: f for f in soak["figures"]}
    assert fig["RSS growth first day -> last day, worst node"]["value"] <= MAX_RSS_GROWTH_PCT
    assert fig["stalls over 1 s once warm"]["value"] == 0
    assert soak["returncode"] == 0
