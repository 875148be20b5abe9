"""The ``fremen-nav`` command line (nodes/cli.py) on real files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from fremen import mapio
from fremen.grid import FremenGrid
from nodes.cli import main
from tests.helpers import MAPS, needs_maps


@needs_maps
def test_map_import_info_and_predict(tmp_path, capsys):
    grid_path = tmp_path / "sandbox.fremen"
    assert main(["map", "import", str(MAPS / "tb3_sandbox.yaml"), "--out", str(grid_path),
                 "--time", "2016-03-07T06:00:00+00:00"]) == 0
    g = FremenGrid.load(grid_path)
    cells, meta = mapio.load_map_yaml(MAPS / "tb3_sandbox.yaml")
    assert g.shape == cells.shape and g.origin == meta.origin
    capsys.readouterr()
    assert main(["map", "info", str(grid_path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["maps_integrated"] == 1 and info["shape"] == [384, 384]
    png = tmp_path / "p.png"
    assert main(["map", "predict", str(grid_path), "--at", "2016-03-08T10:00", "--out", str(png)]) == 0
    img = Image.open(png)
    assert img.size == (384, 384)
    out_yaml = tmp_path / "p.yaml"
    assert main(["map", "predict", str(grid_path), "--at", "1457431200", "--out", str(out_yaml)]) == 0
    back, _ = mapio.load_map_yaml(out_yaml)
    # A single seed map predicts itself.
    np.testing.assert_array_equal(back, cells)


def test_map_commands_report_bad_input_without_a_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.fremen"
    bad.write_bytes(b"not a grid")
    assert main(["map", "info", str(bad)]) == 1
    assert "bad magic" in capsys.readouterr().err
    assert main(["map", "predict", str(bad), "--at", "now", "--out", str(tmp_path / "x.png")]) == 1


@pytest.mark.system
def test_bench_fremen_quick_writes_one_object_per_figure(tmp_path):
    out = tmp_path / "b.json"
    assert main(["bench", "fremen", "--quick", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    names = {f["name"] for f in doc["figures"]}
    assert {"integrate, median", "predict, median", "predict round trip over Zenoh, median"} <= names
    for f in doc["figures"]:
        assert set(f) >= {"name", "value", "unit", "target"}


def test_map_from_sim_writes_a_loadable_seed_map(tmp_path):
    out = tmp_path / "office.yaml"
    assert main(["map", "from-sim", "--out", str(out), "--resolution", "0.1"]) == 0
    cells, meta = mapio.load_map_yaml(out)
    assert meta.resolution_m == pytest.approx(0.1)
    assert (cells == 100).any() and (cells == 0).any() and (cells == -1).any()


def test_map_from_sim_writes_the_floor_plan_with_its_doors_unknown(tmp_path):
    plan, truth = tmp_path / "plan.yaml", tmp_path / "truth.yaml"
    assert main(["map", "from-sim", "--floor-plan", "--out", str(plan)]) == 0
    assert main(["map", "from-sim", "--out", str(truth)]) == 0
    p, meta = mapio.load_map_yaml(plan)
    t, _ = mapio.load_map_yaml(truth)
    # office_a's door leaf, shut at 06:00, is in the ground truth and unknown in the plan.
    row = int(round((9.0 - meta.origin[1]) / meta.resolution_m))
    col = int(round((7.5 - meta.origin[0]) / meta.resolution_m))
    assert (t[row - 1 : row + 2, col] == 100).any()
    assert (p[row - 1 : row + 2, col] == -1).any() and not (p[row - 1 : row + 2, col] == 100).any()
    assert ((t == 100) | (p != 100)).all()  # every fixed wall of the plan is in the truth


def test_bench_fuzz_quick_finds_no_crash(tmp_path, capsys):
    out = tmp_path / "fuzz.json"
    assert main(["bench", "fuzz", "--quick", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    figures = {f["name"]: f for f in doc["figures"]}
    assert figures["all targets: inputs"]["value"] > 2000
    assert figures["all targets: crashes"]["value"] == 0
    assert all(f["met"] is not False for f in doc["figures"]), capsys.readouterr().out
