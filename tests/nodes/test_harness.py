"""The shared figure, progress and plot helpers of every bench and experiment."""

from __future__ import annotations

import io
import json
from pathlib import Path

from PIL import Image

from nodes.harness import Figure, Panel, Progress, Series, write_json, write_plot


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_off_a_terminal_writes_a_line_per_quarter() -> None:
    out = io.StringIO()
    with Progress(100, "job", stream=out) as bar:
        for _ in range(100):
            bar.step()
    lines = out.getvalue().splitlines()
    assert len(lines) == 5
    assert lines[0].startswith("job: 0/100") and lines[-1].startswith("job: 100/100 (100%)")


def test_progress_on_a_terminal_redraws_one_line() -> None:
    out = _Tty()
    with Progress(3, "job", stream=out) as bar:
        bar.step(note="a")
        bar.step(note="b")
    text = out.getvalue()
    assert text.count("\r") == 4 and text.endswith("\n") and text.count("\n") == 1
    assert "3/3" in text.split("\r")[-1]


def test_figures_say_whether_they_met_their_targets(tmp_path: Path) -> None:
    figs = [Figure("a", 0.05, "m", "<= 0.08"), Figure("b", 0.5, "share", ">= 0.8"),
            Figure("c", 1.0, "-", "-")]
    assert [f.met() for f in figs] == [True, False, None]
    write_json(tmp_path / "f.json", "kind", figs, {"seed": 1})
    doc = json.loads((tmp_path / "f.json").read_text())
    assert doc["name"] == "kind" and doc["seed"] == 1
    assert [f["met"] for f in doc["figures"]] == [True, False, None]


def test_plot_draws_lines_and_bars(tmp_path: Path) -> None:
    path = tmp_path / "p.png"
    write_plot(path, [
        Panel("lines κ Ω", "x", "y", (Series("one", [0, 1, 2], [0.0, 1.0, float("nan")]),
                                      Series("two", [0, 2], [1.0, 0.0], (0, 0, 0)))),
        Panel("bars", bars=(("a", 1.0), ("b", 2.0))),
        Panel("empty"),
    ], title="t", panel_size=(400, 200))
    img = Image.open(path)
    assert img.size == (400, 24 + 3 * 200)
    # Something other than white was drawn inside the lines' and the bars' frames.
    for k in range(2):
        crop = img.crop((80, 24 + k * 200 + 30, 380, 24 + k * 200 + 160))
        assert crop.convert("L").getextrema()[0] < 255
