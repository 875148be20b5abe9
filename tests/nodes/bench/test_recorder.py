"""``fremen-nav bench recorder``'s measurements, short: the recorder keeps every message
at 10× the demo's rates (the figure the bench reports), and a fast replay delivers them."""

from __future__ import annotations

from pathlib import Path

import pytest

from nodes.bench.recorder import measure_recorder, measure_replay

pytestmark = pytest.mark.system


def test_the_recorder_keeps_every_message_at_10x_and_the_replay_delivers_them(tmp_path: Path) -> None:
    run = measure_recorder(20.0, speedup=10.0, workdir=tmp_path)
    assert sum(run.published.values()) > 2000
    assert run.dropped == 0 and all(run.recorded[k] == n for k, n in run.published.items())
    assert run.rrd_bytes > run.payload_bytes > 0
    delivered, wall = measure_replay(run.rrd_path)
    assert delivered >= sum(run.recorded.values()) and wall > 0
