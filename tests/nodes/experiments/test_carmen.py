"""The real-data experiment: its pure parts on literal data, and a quick run on ACES."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nodes.cli import main
from nodes.experiments.carmen import (
    NOISE_LEVELS,
    REVISITS,
    first_traversal,
    relative_errors,
    synthesise_odometry,
)
from tests.helpers import ACES, needs_aces


def test_relative_errors_and_odometry_model() -> None:
    ref = np.array([[0.5 * i, 0.0, 0.0] for i in range(10)])
    t, r = relative_errors(ref, ref)
    assert t.size == 8 and np.all(t == 0) and np.all(r == 0)
    odo = synthesise_odometry(
        ref, np.random.default_rng(0), trans_noise=0.0, rot_per_m_rad=0.0, rot_noise=0.0
    )
    np.testing.assert_allclose(odo, ref - ref[0], atol=1e-12)
    noisy = synthesise_odometry(ref, np.random.default_rng(0))
    assert not np.allclose(noisy, odo)
    # A constant 10 % scale error is 0.1 m over every 1 m pair.
    t, _ = relative_errors(ref * np.array([1.1, 1.0, 1.0]), ref)
    np.testing.assert_allclose(t, 0.1, atol=1e-9)


def test_first_traversal_marks_the_second_lap() -> None:
    # Two laps of a 10 m × 10 m square, a pose every metre.
    side = np.arange(10.0)
    lap = np.concatenate([
        np.c_[side, np.zeros(10)], np.c_[np.full(10, 10.0), side],
        np.c_[10 - side, np.full(10, 10.0)], np.c_[np.zeros(10), 10 - side]])
    poses = np.c_[np.concatenate([lap, lap + 0.05]), np.zeros(80)]
    first = first_traversal(poses, radius_m=1.5, travel_m=10.0)
    # The first lap's last pose is already back within 1.5 m of the start.
    assert first[:39].all() and not first[39:].any()
    # Neighbours along the path are never revisits, however close.
    assert first_traversal(poses[:20], radius_m=5.0, travel_m=10.0).all()


def test_a_log_without_poses_is_a_clear_error(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "empty.log"
    p.write_text("ODOM 0 0 0 0 0 0 1 h 1\n")
    assert main(["experiment", "carmen", str(p), "--quick"]) == 1
    assert "laser messages with poses" in capsys.readouterr().err


@pytest.fixture(scope="module")
def aces_quick(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("carmen")
    js, png = out / "carmen.json", out / "carmen.png"
    assert main(["experiment", "carmen", str(ACES), "--quick", "--json", str(js),
                 "--plot", str(png), "--seed", "0"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return json.loads(js.read_text())


@needs_aces
def test_aces_quick_localisation_on_a_map_built_earlier(aces_quick: dict) -> None:
    figs = {f["name"]: f for f in aces_quick["figures"]}
    assert all({"name", "value", "unit", "target", "met"} <= set(f) for f in figs.values())
    # The 8 cm target is met at 5 % odometry noise; at 10 % the shipped filter (beam
    # skipping, chosen on the simulated office, not on this log) gives 8.5 cm, which the
    # README reports as missing it: held here at 9 cm so that it cannot get worse unseen.
    for lv, bound in zip(NOISE_LEVELS, (0.08, 0.09), strict=True):
        head = f"localisation, {REVISITS}, odometry noise {lv.name}"
        rmse = figs[f"{head}: position RMSE within coverage"]
        assert rmse["target"] == "<= 0.08" and rmse["value"] <= bound, rmse
        assert figs[f"{head}: scored scans"]["value"] >= 50
        assert 0.0 <= figs[f"{head}: share of scored scans outside coverage"]["value"] <= 0.5


@needs_aces
def test_aces_quick_global_localisation(aces_quick: dict) -> None:
    figs = {f["name"]: f for f in aces_quick["figures"]}
    share = next(f for n, f in figs.items() if n.startswith("global localisation (noise"))
    assert share["met"] and share["value"] >= 0.8
    assert figs["global localisation: starts"]["value"] == 4
    assert all(e is not None and e <= 0.5 for e in aces_quick["global_errors_m"])


@needs_aces
def test_aces_quick_bootstrap_beats_its_odometry(aces_quick: dict) -> None:
    figs = {f["name"]: f for f in aces_quick["figures"]}
    lv = NOISE_LEVELS[0].name
    boot = figs[f"bootstrap mapper, noise {lv}: relative translational error (1 m)"]
    odo = figs[f"odometry, noise {lv}: relative translational error (1 m)"]
    assert boot["met"] and boot["value"] < odo["value"]
    assert figs[f"bootstrap / odometry translational error, noise {lv}"]["value"] <= 1.0
    rot = figs[f"bootstrap mapper, noise {lv}: relative rotational error (1 m)"]["value"]
    assert rot < figs[f"odometry, noise {lv}: relative rotational error (1 m)"]["value"]
    assert math.isfinite(aces_quick["runtime_s"])
