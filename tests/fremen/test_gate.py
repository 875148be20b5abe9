"""The anomaly gate and alternative hypotheses (fremen/gate.py), §III-C."""

from __future__ import annotations

import numpy as np
import pytest

from fremen.gate import GateConfig, MapGate
from fremen.grid import FremenGrid, GridMismatchError, ObservationError

T0 = 1_700_000_000.0
SHAPE = (20, 30)


def office(shift: int = 0, door_closed: bool = False) -> np.ndarray:
    m = np.zeros(SHAPE, np.int8)
    m[0, :] = m[-1, :] = 100
    m[:, 0] = m[:, -1] = 100
    m[:, 15] = 100
    m[8:12, 15] = 100 if door_closed else 0  # a door in the middle wall
    m[5, 5:10] = 100  # a cupboard
    return np.roll(m, shift, axis=1)


def make_gate(tmp_path=None, **kw) -> MapGate:
    g = FremenGrid(SHAPE, 0.05)
    # The fixture's 3-cell shift scores 0.21 (a 1.5 m room has little structure), under
    # the office-calibrated default: the gate's mechanics are tested at a threshold below.
    kw.setdefault("max_score", 0.15)
    cfg = GateConfig(min_observed_cells=10, **kw)
    return MapGate(g, cfg, hypothesis_dir=None if tmp_path is None else tmp_path / "hyp")


def test_first_map_seeds_and_consistent_maps_are_accepted():
    gate = make_gate()
    r = gate.submit(office(), T0)
    assert r.accepted and "first map" in r.reason
    for i in range(1, 5):
        r = gate.submit(office(door_closed=i % 2 == 0), T0 + 600 * i)
        assert r.accepted, r
        assert 0 <= r.score <= gate.config.max_score
    assert gate.grid.maps_integrated == 5


def test_misregistered_map_is_rejected_with_score_and_reason(tmp_path):
    gate = make_gate(tmp_path)
    gate.submit(office(), T0)
    gate.submit(office(), T0 + 600)
    r = gate.submit(office(shift=3), T0 + 1200)
    assert not r.accepted
    assert r.score > gate.config.max_score
    assert "anomalous" in r.reason and "hypothesis" in r.reason
    assert gate.grid.maps_integrated == 2
    assert len(list((tmp_path / "hyp" / "pending").glob("*.map"))) == 1


def test_hypothesis_is_promoted_when_the_place_really_changed(tmp_path):
    gate = make_gate(tmp_path, promote_after=2)
    gate.submit(office(), T0)
    gate.submit(office(), T0 + 600)
    moved = [gate.submit(office(shift=3), T0 + 1200 * (i + 1) + 600) for i in range(3)]
    assert [r.accepted for r in moved] == [False, False, True]
    assert moved[1].hypothesis_maps == 2
    assert moved[2].promoted == 3 and "promoted" in moved[2].reason
    assert gate.grid.maps_integrated == 5
    assert gate.pending_hypothesis == []
    assert len(list((tmp_path / "hyp" / "archive").glob("*.map"))) == 3


def test_hypothesis_is_discarded_when_the_model_is_confirmed(tmp_path):
    gate = make_gate(tmp_path, promote_after=3)
    gate.submit(office(), T0)
    gate.submit(office(shift=3), T0 + 600)
    assert gate.pending_hypothesis == [T0 + 600]
    r = gate.submit(office(), T0 + 1200)
    assert r.accepted and "discarded" in r.reason
    assert gate.pending_hypothesis == []


def test_pending_hypothesis_survives_a_restart(tmp_path):
    gate = make_gate(tmp_path, promote_after=2)
    gate.submit(office(), T0)
    gate.submit(office(shift=3), T0 + 600)
    gate.submit(office(shift=3), T0 + 1200)
    reborn = MapGate(gate.grid, gate.config, hypothesis_dir=tmp_path / "hyp")
    assert reborn.pending_hypothesis == [T0 + 600, T0 + 1200]
    assert reborn.submit(office(shift=3), T0 + 1800).promoted == 3


def test_corrupt_hypothesis_file_is_set_aside(tmp_path):
    gate = make_gate(tmp_path)
    gate.submit(office(), T0)
    gate.submit(office(shift=3), T0 + 600)
    (path,) = (tmp_path / "hyp" / "pending").glob("*.map")
    path.write_bytes(b"garbage")
    reborn = MapGate(gate.grid, gate.config, hypothesis_dir=tmp_path / "hyp")
    assert reborn.pending_hypothesis == []
    assert len(list((tmp_path / "hyp" / "pending").glob("*.corrupt"))) == 1


def test_mismatched_and_bad_maps_are_refused():
    gate = make_gate()
    gate.submit(office(), T0)
    with pytest.raises(GridMismatchError, match="shape"):
        gate.submit(np.zeros((10, 10), np.int8), T0 + 1)
    with pytest.raises(GridMismatchError, match="resolution"):
        gate.submit(office(), T0 + 1, resolution_m=0.1)
    with pytest.raises(GridMismatchError, match="origin"):
        gate.submit(office(), T0 + 1, origin=(1.0, 0.0, 0.0))
    with pytest.raises(ObservationError):
        gate.submit(office(), T0 - 5)
    r = gate.submit(np.full(SHAPE, -1, np.int8), T0 + 60)
    assert not r.accepted and "observes only" in r.reason


def test_a_map_older_than_the_pending_hypothesis_archives_it(tmp_path):
    gate = make_gate(tmp_path)
    gate.submit(office(), T0)
    gate.submit(office(shift=3), 2.0**31 - 1)  # a bogus stamp, rejected as anomalous
    assert gate.pending_hypothesis == [2.0**31 - 1]
    r = gate.submit(office(), T0 + 300)
    assert r.accepted and gate.pending_hypothesis == []
    assert len(list((tmp_path / "hyp" / "archive").glob("*.map"))) == 1
    with pytest.raises(ObservationError, match="finite"):
        gate.submit(office(), float("nan"))
