"""The map store under bad input and failing disks (fremen/storage.py, and the grid and
hypothesis files written through it)."""

from __future__ import annotations

import errno
import os
import tempfile
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen import storage
from fremen.gate import GateConfig, MapGate
from fremen.grid import FremenGrid

T0 = 1_700_000_000.0


@cache
def grid_file() -> bytes:
    """A small grid with tracked cells, gaps and several maps."""
    rng = np.random.default_rng(5)
    g = FremenGrid((6, 7), 0.05, origin=(1.0, -2.0, 0.0))
    base = rng.choice([0, 100], size=42).astype(np.int8)
    for i in range(9):
        m = base.copy()
        m[rng.random(42) < 0.2] = -1
        m[:5] = rng.choice([0, 100], size=5)
        g.integrate(m, T0 + 3600.0 * i)
    return g.to_bytes()


def _world(shift: int = 0) -> np.ndarray:
    m = np.zeros((10, 12), np.int8)
    m[:, ::4] = 100
    return np.roll(m, shift, axis=1)


@cache
def hypothesis_file() -> bytes:
    """A pending hypothesis, as the gate keeps a rejected map."""
    with tempfile.TemporaryDirectory() as tmp:
        g = FremenGrid((10, 12), 0.05)
        gate = MapGate(g, GateConfig(min_observed_cells=10), hypothesis_dir=tmp)
        assert gate.submit(_world(), T0).accepted
        assert not gate.submit(_world(shift=3), T0 + 60).accepted
        (path,) = (p for p in os.scandir(os.path.join(tmp, "pending")))
        with open(path.path, "rb") as fh:
            return fh.read()


def _load_grid(tmp_path, data: bytes) -> None:
    path = tmp_path / "damaged.fremen"
    path.write_bytes(data)
    FremenGrid.load(path)


def _load_hypothesis(tmp_path, data: bytes) -> None:
    gate = MapGate(FremenGrid((10, 12), 0.05))
    path = tmp_path / "damaged.map"
    path.write_bytes(data)
    gate._read(path)


LOADERS = {"grid": (_load_grid, grid_file), "hypothesis": (_load_hypothesis, hypothesis_file)}


@pytest.mark.parametrize("kind", sorted(LOADERS))
@settings(max_examples=120, deadline=None)
@given(cut=st.floats(0.0, 1.0, exclude_max=True))
def test_a_truncated_file_is_refused_naming_the_file(tmp_path_factory, kind, cut):
    load, make = LOADERS[kind]
    data = make()
    with pytest.raises(storage.StorageError, match="damaged"):
        load(tmp_path_factory.mktemp("t"), data[: int(cut * len(data))])


@pytest.mark.parametrize("kind", sorted(LOADERS))
@settings(max_examples=200, deadline=None)
@given(where=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_a_flipped_bit_is_refused_naming_the_file(tmp_path_factory, kind, where, bit):
    load, make = LOADERS[kind]
    data = bytearray(make())
    data[int(where * len(data))] ^= 1 << bit
    with pytest.raises(storage.StorageError, match="damaged"):
        load(tmp_path_factory.mktemp("f"), bytes(data))


def test_the_undamaged_files_load(tmp_path):
    for load, make in LOADERS.values():
        load(tmp_path, make())


def test_a_consistent_looking_file_from_a_buggy_writer_is_refused(tmp_path):
    """Valid checksums over tables that contradict each other."""
    _, meta, arrays = storage.unpack(grid_file(), FremenGrid.FORMAT_KIND, (2,))
    tracked = np.flatnonzero(arrays["state"] >= 128)
    broken = {
        "cells": {**arrays, "cells": np.roll(arrays["cells"], 1) + 1},
        "times": {**arrays, "times": arrays["times"][::-1].copy()},
        "state": {**arrays, "state": np.where(arrays["state"] == 127, 0, 127).astype(np.uint8)},
        "gaps": {**arrays, "gap_offsets": arrays["gap_offsets"] * 2},
        "nan": {**arrays, "spec_s": np.full_like(arrays["spec_s"], np.nan)},
        "dtype": {**arrays, "first": arrays["first"].astype("U4")},
    }
    assert tracked.size
    for what, a in broken.items():
        path = tmp_path / f"{what}.fremen"
        path.write_bytes(storage.pack(FremenGrid.FORMAT_KIND, 2, meta, a))
        with pytest.raises(storage.StorageError, match=f"{what}.fremen"):
            FremenGrid.load(path)
    path = tmp_path / "geometry.fremen"
    path.write_bytes(storage.pack(FremenGrid.FORMAT_KIND, 2, {**meta, "shape": [10**9, 10**9]},
                                  arrays))
    with pytest.raises(storage.StorageError, match="does not match"):
        FremenGrid.load(path)


def _saved(tmp_path) -> tuple[FremenGrid, os.PathLike[str], bytes]:
    g = FremenGrid.from_bytes(grid_file())
    path = tmp_path / "grid.fremen"
    g.save(path)
    g.integrate(np.zeros(42, np.int8), T0 + 1e6)
    return g, path, path.read_bytes()


def _unchanged(tmp_path, path, before: bytes) -> None:
    assert path.read_bytes() == before
    assert FremenGrid.load(path).maps_integrated == 9
    assert [p.name for p in tmp_path.iterdir()] == ["grid.fremen"]


def test_a_full_disk_during_the_write_keeps_the_saved_file(tmp_path, monkeypatch):
    g, path, before = _saved(tmp_path)
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, _data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fdopen", lambda fd, mode: Full(real_fdopen(fd, mode)))
    with pytest.raises(storage.StorageError, match=r"grid\.fremen: cannot write \(No space left"):
        g.save(path)
    monkeypatch.undo()
    _unchanged(tmp_path, path, before)


def test_a_full_disk_at_fsync_keeps_the_saved_file(tmp_path, monkeypatch):
    g, path, before = _saved(tmp_path)

    def full(_fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(storage.StorageWriteError) as info:
        g.save(path)
    assert info.value.errno == errno.ENOSPC and isinstance(info.value, OSError)
    monkeypatch.undo()
    _unchanged(tmp_path, path, before)


def test_a_read_only_store_refuses_the_save_and_keeps_the_file(tmp_path, monkeypatch):
    g, path, before = _saved(tmp_path)
    if os.geteuid() == 0:
        # Permission bits do not stop root: fail where the kernel would, at the temp file.
        def read_only(*_a, **_kw):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))

        monkeypatch.setattr(tempfile, "mkstemp", read_only)
    else:
        tmp_path.chmod(0o555)
    try:
        with pytest.raises(storage.StorageError, match=r"grid\.fremen: cannot write"):
            g.save(path)
    finally:
        tmp_path.chmod(0o755)
        monkeypatch.undo()
    _unchanged(tmp_path, path, before)


def test_a_hypothesis_that_cannot_be_kept_leaves_the_gate_as_it_was(tmp_path, monkeypatch):
    g = FremenGrid((10, 12), 0.05)
    gate = MapGate(g, GateConfig(min_observed_cells=10), hypothesis_dir=tmp_path)
    assert gate.submit(_world(), T0).accepted

    def full(*_a, **_kw):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(tempfile, "mkstemp", full)
    with pytest.raises(storage.StorageError, match="No space left"):
        gate.submit(_world(shift=3), T0 + 60)
    monkeypatch.undo()
    assert gate.pending_hypothesis == []
    assert g.maps_integrated == 1


def test_damaged_and_stale_hypotheses_are_moved_aside_on_start(tmp_path):
    g = FremenGrid((10, 12), 0.05)
    gate = MapGate(g, GateConfig(min_observed_cells=10), hypothesis_dir=tmp_path)
    assert gate.submit(_world(), T0).accepted
    assert not gate.submit(_world(shift=3), T0 + 60).accepted
    (kept,) = (tmp_path / "pending").iterdir()
    data = bytearray(kept.read_bytes())
    data[-5] ^= 0x10
    kept.write_bytes(bytes(data))
    assert MapGate(g, GateConfig(), hypothesis_dir=tmp_path).pending_hypothesis == []
    assert [p.suffix for p in (tmp_path / "pending").iterdir()] == [".corrupt"]
    # A hypothesis no later than the model's last map cannot be continued.
    assert not gate.submit(_world(shift=3), T0 + 120).accepted
    g.integrate(_world(), T0 + 180)
    assert MapGate(g, GateConfig(), hypothesis_dir=tmp_path).pending_hypothesis == []
    assert any((tmp_path / "archive").iterdir())


def test_a_hypothesis_file_with_a_time_too_large_for_a_float_is_refused(tmp_path):
    data = storage.pack(MapGate.KIND, MapGate.VERSION, {"t_s": 10**400},
                        {"data": np.zeros(120, np.int8)})
    path = tmp_path / "huge.map"
    path.write_bytes(data)
    with pytest.raises(storage.StorageError, match="huge.map: hypothesis map without a valid"):
        MapGate(FremenGrid((10, 12), 0.05))._read(path)


def test_stale_temporary_files_of_a_killed_save_are_removed_and_nothing_else(tmp_path):
    path = tmp_path / "grid.fremen"
    storage.atomic_write_bytes(path, b"complete")
    stale = tmp_path / ".grid.fremen.abc123.tmp"
    stale.write_bytes(b"half")
    other = tmp_path / ".other.fremen.x.tmp"
    other.write_bytes(b"not ours")
    assert storage.remove_stale_temps(path) == [stale]
    assert path.read_bytes() == b"complete" and other.exists() and not stale.exists()
