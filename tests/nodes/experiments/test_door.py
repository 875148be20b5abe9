"""The door benchmark's protocol: choices on the training data only, test weeks scored once."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from fremen.grid import DAY_S, WEEK_S
from nodes.cli import main
from nodes.experiments import door
from tests.helpers import DOOR, needs_door

T0 = 1457308800.0  # a Monday, 00:00 UTC
STEP_S = 1200.0


def _door(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Open on weekday mornings 8-12 h and Tuesday afternoons 14-16 h; 5 % of samples flipped."""
    hour = (t % DAY_S) / 3600
    day = ((t - T0) // DAY_S) % 7
    open_ = ((8 <= hour) & (hour < 12) & (day < 5)) | ((14 <= hour) & (hour < 16) & (day == 1))
    flip = rng.random(t.size) < 0.05
    return (open_ ^ flip).astype(int)


def _write_dataset(folder: Path, train_weeks: int = 6, test_weeks: tuple[int, ...] = (1, 2)) -> Path:
    rng = np.random.default_rng(7)
    train_t = T0 + np.arange(0, train_weeks * WEEK_S, STEP_S)
    np.savetxt(folder / "training_data.txt", np.c_[train_t, _door(train_t, rng)], fmt="%d")
    for k in test_weeks:
        start = T0 + (train_weeks + k) * WEEK_S
        t = start + np.arange(0, WEEK_S, STEP_S)
        np.savetxt(folder / f"test_times_{k}.txt", t, fmt="%d")
        np.savetxt(folder / f"test_data_{k}.txt", _door(t, rng), fmt="%d")
    return folder


def test_selection_never_reads_the_test_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = tmp_path / "door"
    data.mkdir()
    _write_dataset(data)
    hidden = tmp_path / "hidden"
    hidden.mkdir()
    opened: list[tuple[str, str]] = []
    phase = ["before"]
    real_loadtxt = np.loadtxt

    def spy_loadtxt(path, *a, **kw):  # type: ignore[no-untyped-def]
        opened.append((phase[0], Path(path).name))
        return real_loadtxt(path, *a, **kw)

    real_select = door.select_models

    def select_without_test_files(*a, **kw):  # type: ignore[no-untyped-def]
        # The test files are absent while the choices are made: touching them would fail.
        for p in data.glob("test_*"):
            shutil.move(str(p), hidden / p.name)
        phase[0] = "selection"
        try:
            return real_select(*a, **kw)
        finally:
            phase[0] = "after"
            for p in hidden.iterdir():
                shutil.move(str(p), data / p.name)

    monkeypatch.setattr(door.np, "loadtxt", spy_loadtxt)
    monkeypatch.setattr(door, "select_models", select_without_test_files)
    rep = door.run_door_experiment(data, door.DoorProtocol(quick=True))
    assert not [name for ph, name in opened if ph != "after" and name.startswith("test_")]
    assert {name for ph, name in opened if ph == "after"} == {
        "test_times_1.txt", "test_data_1.txt", "test_times_2.txt", "test_data_2.txt"}
    names = {f.name for f in rep.figures}
    assert {"selected model MSE", "fremen order 2 MSE"} <= names
    # A door this regular is predicted better than by its mean or its last state.
    sel = rep.row("selected model")
    assert sel.mse < rep.row("averaged").mse and sel.mse < rep.row("static").mse
    assert sel.error_rate < rep.row("averaged").error_rate


def test_folds_train_before_their_origin_and_validate_after() -> None:
    times = T0 + np.arange(0, 10 * WEEK_S, 3600.0)
    folds = door.rolling_folds(times, door.DoorProtocol(first_origin_weeks=4, horizon_weeks=2))
    assert [round((f.origin_s - T0) / WEEK_S) for f in folds] == [4, 5, 6, 7, 8, 9]
    for f in folds:
        assert times[f.train_end - 1] < f.origin_s <= times[f.validate[0]]
        assert times[f.validate[-1]] < f.origin_s + 2 * WEEK_S
    with pytest.raises(door.DoorDataError, match="too short"):
        door.rolling_folds(times[:100], door.DoorProtocol())


def test_every_test_pair_is_read_in_order(tmp_path: Path) -> None:
    data = _write_dataset(tmp_path, test_weeks=(1, 2, 10))
    weeks = door.load_test_weeks(data)
    assert [k for k, _, _ in weeks] == [1, 2, 10]
    (data / "test_data_10.txt").unlink()
    with pytest.raises(door.DoorDataError, match="test_data_10.txt"):
        door.load_test_weeks(data)


def test_cli_writes_the_figures_and_a_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "door"
    data.mkdir()
    _write_dataset(data)
    out, png = tmp_path / "door.json", tmp_path / "door.png"
    assert main(["experiment", "door", "--data", str(data), "--quick", "--json", str(out),
                 "--plot", str(png), "--seed", "3"]) == 0
    doc = json.loads(out.read_text())
    figs = {f["name"]: f for f in doc["figures"]}
    assert {"selected model MSE", "fremen order 2 MSE"} <= set(figs)
    assert all({"name", "value", "unit", "target", "met"} <= set(f) for f in doc["figures"])
    assert figs["selected model MSE / fremen order 2 MSE"]["target"] == "<= 0.95"
    assert doc["seed"] == 3 and doc["quick"] is True
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fremen order 2" in capsys.readouterr().out


def test_bad_data_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "training_data.txt").write_text("1 0\nnot a number\n")
    assert main(["experiment", "door", "--data", str(tmp_path)]) == 1
    assert "training_data.txt" in capsys.readouterr().err


@needs_door
def test_greg_door_quick_meets_the_target() -> None:
    rep = door.run_door_experiment(DOOR, door.DoorProtocol(quick=True))
    figs = {f.name: f for f in rep.figures}
    assert figs["fremen order 2 MSE"].value == pytest.approx(0.0720, abs=5e-4)
    assert figs["selected model MSE"].met()
    assert figs["selected model MSE / fremen order 2 MSE"].value <= door.TARGET_RATIO
    assert figs["test weeks"].value == 3
