"""The per-map records of observation gaps (fremen/gaps.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen.gaps import RUN_MIN, GapLog, GapLogError, decode_cells, encode_cells


@st.composite
def cell_sets(draw, n_max=3000):
    """Sorted flat indices mixing scattered cells, long runs and large jumps."""
    n = draw(st.integers(1, n_max))
    mask = np.zeros(n, dtype=bool)
    for _ in range(draw(st.integers(0, 4))):
        a = draw(st.integers(0, n - 1))
        mask[a : a + draw(st.integers(1, 3 * RUN_MIN))] = True
    picks = draw(st.lists(st.integers(0, n - 1), max_size=60))
    mask[picks] = True
    if draw(st.booleans()):
        big = np.zeros(n + 100_000, dtype=bool)
        big[:n] = mask
        big[-1] = True
        mask = big
    return mask


@settings(max_examples=200, deadline=None)
@given(cell_sets(), st.data())
def test_encoded_sets_round_trip_and_answer_membership(mask, data):
    idx = np.flatnonzero(mask)
    cs = decode_cells(encode_cells(idx))
    assert cs.size == idx.size
    expanded = np.sort(np.concatenate(
        [cs.singles] + [np.arange(a, b) for a, b in zip(cs.starts, cs.ends, strict=True)]
    ))
    np.testing.assert_array_equal(expanded, idx)
    q = np.array(data.draw(st.lists(st.integers(0, mask.size - 1), max_size=50)), dtype=np.int64)
    np.testing.assert_array_equal(cs.contains(q), mask[q])


def test_closed_room_costs_a_few_bytes():
    room = np.zeros((100, 120), dtype=bool)
    room[20:80, 30:90] = True
    blob = encode_cells(np.flatnonzero(room))
    assert len(blob) < 100  # 3600 cells


def test_scattered_misses_compress_near_their_entropy():
    rng = np.random.default_rng(0)
    p = 0.03
    mask = rng.random(200_000) < p
    entropy_bytes = mask.size * -(p * np.log2(p) + (1 - p) * np.log2(1 - p)) / 8
    assert len(encode_cells(np.flatnonzero(mask))) < 1.1 * entropy_bytes


@pytest.mark.parametrize("damage", ["zlib", "length", "overflow"])
def test_damaged_records_are_refused(damage):
    import zlib

    good = encode_cells(np.array([3, 7, 9, 1000, 5000]))
    raw = bytearray(zlib.decompress(good))
    if damage == "zlib":
        blob = good[:-3]
    elif damage == "length":
        blob = zlib.compress(bytes(raw[:-1]))
    else:
        raw[12] = 255  # claims an overflow value the header does not count
        blob = zlib.compress(bytes(raw))
    with pytest.raises(GapLogError):
        decode_cells(blob)


def _brute_gap_sums(unknown, cells, after, before, phasors):
    count = np.zeros(cells.size, dtype=np.int64)
    sums = np.zeros((cells.size, phasors.shape[1]), dtype=complex)
    for i, c in enumerate(cells):
        for j in range(unknown.shape[0]):
            if after[i] < j < before[i] and unknown[j, c]:
                count[i] += 1
                sums[i] += phasors[j]
    return count, sums


@settings(max_examples=100, deadline=None)
@given(cell_sets(), st.integers(1, 5000))
def test_records_cut_into_pieces_decode_to_the_same_set(mask, chunk_cells):
    log = GapLog(mask.size, chunk_cells)
    idx = np.flatnonzero(mask)
    cs = log.decode(log.encode(idx))
    expanded = np.sort(np.concatenate(
        [cs.singles] + [np.arange(a, b) for a, b in zip(cs.starts, cs.ends, strict=True)]
    ))
    np.testing.assert_array_equal(expanded, idx)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 40), st.integers(1, 30), st.data())
def test_gap_sums_equal_brute_force_whatever_record_kinds(n_cells, n_maps, data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    chunk_cells = data.draw(st.sampled_from([1, 3, 16, 1 << 16]))
    p = data.draw(st.sampled_from([0.0, 0.1, 0.5, 0.9]))
    unknown = rng.random((n_maps, n_cells)) < p
    # Some cells are unknown for long stretches, which delta records encode smaller.
    for c in rng.choice(n_cells, size=n_cells // 3, replace=False):
        a = int(rng.integers(0, n_maps))
        unknown[a : a + int(rng.integers(1, n_maps + 1)), c] = True
    log = GapLog(n_cells, chunk_cells)
    for j in range(n_maps):
        prev = unknown[j - 1] if j else np.zeros(n_cells, dtype=bool)
        log.append(unknown[j], lambda j=j, prev=prev: unknown[j] ^ prev)
    phasors = np.exp(-1j * np.outer(np.arange(n_maps) * 977.0, [1e-4, 3e-5]))
    cells = rng.choice(n_cells, size=int(rng.integers(1, n_cells + 1)), replace=False)
    after = rng.integers(-1, n_maps, size=cells.size)
    before = after + rng.integers(0, n_maps + 2, size=cells.size)
    count, sums = log.gap_sums(cells, after, before, phasors)
    b_count, b_sums = _brute_gap_sums(unknown, cells, after, before, phasors)
    np.testing.assert_array_equal(count, b_count)
    np.testing.assert_allclose(sums, b_sums, atol=1e-12)
    # The arrays written to disk rebuild the same log.
    again = GapLog.from_arrays(n_cells, **{k[4:]: v for k, v in log.to_arrays().items()})
    assert again.records() == log.records()


def test_log_arrays_that_do_not_tile_are_refused():
    log = GapLog(10, chunk_cells=4)
    log.append(np.ones(10, dtype=bool), lambda: np.ones(10, dtype=bool))
    a = {k[4:]: v for k, v in log.to_arrays().items()}
    with pytest.raises(GapLogError, match="tile"):
        GapLog.from_arrays(10, **(a | {"blob": a["blob"][:-1]}))
    with pytest.raises(GapLogError, match="outside the grid"):
        GapLog.from_arrays(9, **a)
    with pytest.raises(GapLogError, match="table of pieces"):
        GapLog.from_arrays(10, **(a | {"chunk_cells": np.array([2])}))
