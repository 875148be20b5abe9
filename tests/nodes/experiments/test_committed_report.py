"""The committed full report (``docs/report/``) says what the README says of it.

The full protocols take about 35 min here and do not run in CI; their one committed run
(``fremen-nav report --seed 0``) is what the README quotes. These tests hold that run to
its targets: every figure with a target is met, except the misses the README names,
which must still be misses (a rerun that meets them, or misses another, fails here until
the README and this list are brought up to date).
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from tests.helpers import REPO

REPORT = REPO / "docs" / "report"
SECTIONS = ("localisation", "navigation", "anomaly", "door", "carmen")

#: The targets the committed run misses, as the README's experiments section says.
KNOWN_MISSES = {
    ("carmen", "localisation, first traversal / revisits, odometry noise 10 %: position "
               "RMSE within coverage"),
}


def _doc(name: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((REPORT / f"{name}.json").read_text())
    return doc


def _targets(name: str) -> dict[str, dict[str, Any]]:
    return {f["name"]: f for f in _doc(name)["figures"] if f["met"] is not None}


def test_the_committed_report_is_a_full_run() -> None:
    assert "(full run)" in (REPORT / "report.md").read_text().splitlines()[0]
    for name in SECTIONS:
        doc = _doc(name)
        assert doc["quick"] is False and doc["seed"] == 0, name


@pytest.mark.parametrize("name", SECTIONS)
def test_the_committed_report_meets_its_targets_but_the_named_misses(name: str) -> None:
    figs = _targets(name)
    assert figs, name
    for fname, f in figs.items():
        assert f["met"] is ((name, fname) not in KNOWN_MISSES), f


def test_the_named_misses_are_in_the_report() -> None:
    for name, fname in KNOWN_MISSES:
        assert fname in _targets(name), (name, fname)


def test_the_headline_figures_are_the_readmes() -> None:
    loc = _targets("localisation")["4 m laser: predicted / static error"]
    assert loc["value"] <= 0.7
    nav = _targets("navigation")
    # 1 of 2 (README): half as many recoveries on the predicted map, on counts this small.
    assert nav["predicted / static recoveries, weekday afternoons"]["value"] <= 0.5
    figs = {f["name"]: f for f in _doc("navigation")["figures"]}
    # The weekday changes cost speed within the patrols' spread: no win-back target.
    assert figs["weekday changes' speed cost beyond two standard errors"]["value"] == 0.0
    assert figs["speed the changes cost, won back by the predicted map"]["met"] is None
    door = _targets("door")
    assert door["selected model MSE / fremen order 2 MSE"]["value"] <= 0.95


def test_the_committed_livecheck_is_within_its_target() -> None:
    doc = json.loads((REPORT / "livecheck.json").read_text())
    fig = {f["name"]: f for f in doc["figures"]}
    assert doc["rtf"] == 4.0
    assert fig["average speed: in process off the live stack"]["met"] is True
