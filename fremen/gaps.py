"""Observation gaps of the FreMEn grid's untracked cells, compressed per patrol map.

A cell that has only ever been seen with one value keeps a few dense bytes in
:class:`fremen.grid.FremenGrid`. Its sum Σ e^{−jωt} over its observation times is the
difference of two per-map prefix sums minus the phasors of the maps that left it unknown
between its first and last observation (its *gaps*). Those maps are recorded here, once
per integrated map rather than once per cell, and read back only when a cell changes
value and has to be promoted to the full table.

Record j describes the set G_j of cells unknown in map j among the cells seen before it.
Either it holds G_j itself ("absolute") or G_j △ G_{j−1} ("delta"), whichever encodes
smaller: a closed room or a corner the robot no longer visits is unknown map after map
and then costs nothing, while independent scattered misses are cheaper absolute. A set
is stored as its long runs of consecutive flat indices (a closed room is one run per
grid row) and the remaining single cells, delta-coded in bytes and deflated; scattered
misses come out within a few per cent of their entropy.

Only the records' contents for cells that are still untracked matter: a tracked cell is
never looked up again.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

#: A run of at least this many consecutive cells is stored as (start, length).
RUN_MIN = 8
#: Header of one record's plain bytes: singles, runs, overflow values (uint32 each).
_HEADER = np.dtype("<u4")
_HEADER_BYTES = 3 * _HEADER.itemsize


class GapLogError(ValueError):
    """A gap record does not decode: the log was damaged or written by a buggy writer."""


@dataclass(frozen=True)
class CellSet:
    """A decoded record: sorted single cells and half-open runs [start, end)."""

    singles: np.ndarray
    starts: np.ndarray
    ends: np.ndarray

    def contains(self, cells: np.ndarray) -> np.ndarray:
        """Membership of sorted or unsorted flat indices, as a bool array."""
        hit = np.zeros(cells.size, dtype=bool)
        s = self.singles
        if s.size:
            pos = np.minimum(np.searchsorted(s, cells), s.size - 1)
            hit |= s[pos] == cells
        if self.starts.size:
            k = np.searchsorted(self.starts, cells, side="right") - 1
            ok = k >= 0
            hit[ok] |= cells[ok] < self.ends[k[ok]]
        return hit

    @property
    def size(self) -> int:
        return int(self.singles.size + (self.ends - self.starts).sum())


def _pack_uints(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Non-negative ints as one byte each, 255 meaning "255 + the next overflow value"."""
    small = np.minimum(values, 255).astype(np.uint8)
    overflow = (values[values >= 255] - 255).astype(np.uint32)
    return small, overflow


def _boundaries(mask: np.ndarray) -> int:
    """Twice the number of runs of True in a bool mask, near enough."""
    return int(np.count_nonzero(mask[1:] != mask[:-1])) + int(mask[0]) + int(mask[-1])


def encode_cells(idx: np.ndarray) -> bytes:
    """Deflated runs and singles of strictly increasing flat indices (int64)."""
    idx = np.asarray(idx, dtype=np.int64)
    if idx.size == 0:
        return b""
    breaks = np.flatnonzero(np.diff(idx) != 1) + 1
    run_pos = np.concatenate(([0], breaks))
    run_len = np.diff(np.concatenate((run_pos, [idx.size])))
    long = run_len >= RUN_MIN
    singles = idx[np.repeat(~long, run_len)]
    starts = idx[run_pos[long]]
    lengths = run_len[long]
    # Gaps between consecutive singles, and from each run's end to the next start; a
    # strictly increasing sequence gives gaps >= 1, stored minus one so that a row of a
    # closed room is a row of zero bytes.
    d_single = np.diff(singles, prepend=-1) - 1
    ends = starts + lengths
    d_start = starts - np.concatenate(([0], ends[:-1]))
    small, overflow = _pack_uints(np.concatenate((d_single, d_start, lengths - RUN_MIN)))
    header = np.array([singles.size, starts.size, overflow.size], dtype=_HEADER)
    # Level 1: scattered misses are near their entropy already, and twice as fast.
    return zlib.compress(header.tobytes() + small.tobytes() + overflow.tobytes(), 1)


def decode_cells(blob: bytes) -> CellSet:
    """The inverse of :func:`encode_cells`; raises :class:`GapLogError` if damaged."""
    empty = np.empty(0, dtype=np.int64)
    if not blob:
        return CellSet(empty, empty, empty)
    try:
        raw = zlib.decompress(blob)
    except zlib.error as exc:
        raise GapLogError(f"gap record does not inflate ({exc})") from exc
    if len(raw) < _HEADER_BYTES:
        raise GapLogError("gap record shorter than its header")
    n_single, n_run, n_over = (int(v) for v in np.frombuffer(raw[:_HEADER_BYTES], _HEADER))
    n_small = n_single + 2 * n_run
    if len(raw) != _HEADER_BYTES + n_small + 4 * n_over:
        raise GapLogError("gap record length does not match its header")
    small = np.frombuffer(raw, np.uint8, n_small, _HEADER_BYTES).astype(np.int64)
    overflow = np.frombuffer(raw, "<u4", n_over, _HEADER_BYTES + n_small)
    big = small == 255
    if int(np.count_nonzero(big)) != n_over:
        raise GapLogError("gap record overflow count does not match its header")
    small[big] += overflow
    singles = np.cumsum(small[:n_single] + 1) - 1
    lengths = small[n_single + n_run :] + RUN_MIN
    d_start = small[n_single : n_single + n_run]
    # start_i = end_{i−1} + d_i and end_i = start_i + len_i, so both are prefix sums.
    ends = np.cumsum(d_start + lengths)
    starts = ends - lengths
    return CellSet(singles, starts, ends)


#: Cells per independently deflated piece of a record: a promotion reads only the pieces
#: holding its cells, at a cost of about 4 % of the records' size.
CHUNK_CELLS = 1 << 16


class GapLog:
    """One record per integrated map of the cells it left unknown among those seen.

    A record is cut into pieces of ``chunk_cells`` consecutive cells, each deflated on
    its own behind a table of their lengths, so that looking up a few cells (a piece of
    furniture that moved) inflates only their pieces.

    Args:
        n_cells: cells in the grid (flat indices 0..n_cells−1).
        chunk_cells: cells per piece.
    """

    def __init__(self, n_cells: int, chunk_cells: int = CHUNK_CELLS) -> None:
        if chunk_cells < 1:
            raise ValueError("chunk_cells must be >= 1")
        self.n_cells = int(n_cells)
        self.chunk_cells = int(chunk_cells)
        self.n_chunks = max(1, -(-self.n_cells // self.chunk_cells))
        self._blobs: list[bytes] = []
        self._absolute: list[bool] = []

    def __len__(self) -> int:
        return len(self._blobs)

    @property
    def nbytes(self) -> int:
        """Bytes of encoded records plus one flag and one pointer per record."""
        return sum(len(b) for b in self._blobs) + 9 * len(self._blobs)

    # ------------------------------------------------------------------ records
    def encode(self, idx: np.ndarray) -> bytes:
        """One record of strictly increasing flat indices: a table of piece lengths
        (uint32 each), then the pieces, each relative to its first cell; b"" if empty."""
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size == 0:
            return b""
        c = self.chunk_cells
        bounds = np.searchsorted(idx, np.arange(self.n_chunks + 1, dtype=np.int64) * c)
        lengths = np.zeros(self.n_chunks, dtype="<u4")
        pieces = []
        for k in np.flatnonzero(np.diff(bounds)):
            piece = encode_cells(idx[bounds[k] : bounds[k + 1]] - k * c)
            lengths[k] = len(piece)
            pieces.append(piece)
        return lengths.tobytes() + b"".join(pieces)

    def _pieces(self, blob: bytes) -> np.ndarray:
        """Start offsets of the pieces in a non-empty record (n_chunks + 1)."""
        head = 4 * self.n_chunks
        if len(blob) < head:
            raise GapLogError("gap record shorter than its table of pieces")
        lengths = np.frombuffer(blob, "<u4", self.n_chunks).astype(np.int64)
        offsets = head + np.concatenate(([0], np.cumsum(lengths)))
        if offsets[-1] != len(blob):
            raise GapLogError("gap record length does not match its table of pieces")
        return offsets

    def decode(self, blob: bytes) -> CellSet:
        """The whole set of one record (for checks and tests)."""
        empty = np.empty(0, dtype=np.int64)
        if not blob:
            return CellSet(empty, empty, empty)
        offsets = self._pieces(blob)
        sets = [(k, decode_cells(blob[offsets[k] : offsets[k + 1]]))
                for k in range(self.n_chunks) if offsets[k + 1] > offsets[k]]
        c = self.chunk_cells
        return CellSet(
            np.concatenate([empty] + [cs.singles + k * c for k, cs in sets]),
            np.concatenate([empty] + [cs.starts + k * c for k, cs in sets]),
            np.concatenate([empty] + [cs.ends + k * c for k, cs in sets]),
        )

    def append(self, unknown: np.ndarray, changed: Callable[[], np.ndarray]) -> None:
        """Record the next map.

        Args:
            unknown: bool (n_cells,), the cells seen before this map that it left
                unknown (G_j).
            changed: returns bool (n_cells,), G_j △ G_{j−1}; called only when that
                could encode smaller.
        """
        # The first record is always absolute: delta records are read from one. Which
        # of the two encodes smaller is judged by their number of runs (singles are
        # runs of one), which costs two passes instead of two encodings.
        if self._blobs and unknown.any():
            delta = changed()
            if _boundaries(delta) < _boundaries(unknown):
                self._blobs.append(self.encode(np.flatnonzero(delta)))
                self._absolute.append(False)
                return
        self._blobs.append(self.encode(np.flatnonzero(unknown)))
        self._absolute.append(True)

    def copy(self) -> GapLog:
        """An independent log (records are immutable bytes and are shared)."""
        log = GapLog(self.n_cells, self.chunk_cells)
        log._blobs = list(self._blobs)
        log._absolute = list(self._absolute)
        return log

    def append_encoded(self, blob: bytes, absolute: bool) -> None:
        self._blobs.append(bytes(blob))
        self._absolute.append(bool(absolute))

    # ------------------------------------------------------------------ look-ups
    def gap_sums(
        self, cells: np.ndarray, after: np.ndarray, before: np.ndarray, phasors: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per cell, the count and the phasor sum of its gaps strictly inside a window.

        Args:
            cells: flat indices (C,) of cells untracked so far.
            after, before: map indices (C,); a gap at map j counts if after < j < before.
            phasors: (M, K), e^{−jωt_j} of every map j recorded here.

        Returns:
            (count (C,) int64, Σ e^{−jωt_j} over the counted gaps (C, K) complex128).
        """
        c = np.asarray(cells, dtype=np.int64)
        count = np.zeros(c.size, dtype=np.int64)
        sums = np.zeros((c.size, phasors.shape[1]), dtype=np.complex128)
        if c.size == 0:
            return count, sums
        lo, hi = int(after.min()), int(before.max())
        stop = min(hi, len(self._blobs))
        # Delta records need the state from the latest absolute record at or before the
        # first map that can count.
        start = 0
        for j in range(min(lo + 1, stop - 1), -1, -1):
            if self._absolute[j]:
                start = j
                break
        # The queried cells, grouped by the piece of a record that holds them.
        chunk = c // self.chunk_cells
        order = np.argsort(chunk, kind="stable")
        keys, first = np.unique(chunk[order], return_index=True)
        groups = [(int(k), order[a:b], c[order[a:b]] - int(k) * self.chunk_cells)
                  for k, a, b in zip(keys, first, [*first[1:], c.size], strict=True)]
        state = np.zeros(c.size, dtype=bool)
        for j in range(start, stop):
            blob = self._blobs[j]
            if self._absolute[j]:
                state = self._contains(blob, groups, c.size)
            elif blob:
                state ^= self._contains(blob, groups, c.size)
            if j <= lo or not state.any():
                continue
            rows = np.flatnonzero(state & (after < j) & (j < before))
            if rows.size:
                count[rows] += 1
                sums[rows] += phasors[j]
        return count, sums

    def _contains(self, blob: bytes, groups: list[tuple[int, np.ndarray, np.ndarray]],
                  size: int) -> np.ndarray:
        hit = np.zeros(size, dtype=bool)
        if not blob:
            return hit
        offsets = self._pieces(blob)
        for k, where, local in groups:
            a, b = int(offsets[k]), int(offsets[k + 1])
            if b > a:
                hit[where] = decode_cells(blob[a:b]).contains(local)
        return hit

    def validate(self) -> None:
        """Decode every record; raises :class:`GapLogError` naming the first bad one."""
        for j, blob in enumerate(self._blobs):
            if not blob:
                continue
            try:
                offsets = self._pieces(blob)
                for k in range(self.n_chunks):
                    a, b = int(offsets[k]), int(offsets[k + 1])
                    if b == a:
                        continue
                    cs = decode_cells(blob[a:b])
                    for arr in (cs.singles, cs.starts):
                        if arr.size and (arr[0] < 0 or np.any(np.diff(arr) <= 0)):
                            raise GapLogError("cells out of order")
                    top = max(int(cs.singles[-1]) if cs.singles.size else -1,
                              int(cs.ends[-1]) - 1 if cs.ends.size else -1)
                    if top >= self.chunk_cells or k * self.chunk_cells + top >= self.n_cells:
                        raise GapLogError(f"cell {k * self.chunk_cells + top} outside the grid")
            except GapLogError as exc:
                raise GapLogError(f"record of map {j}: {exc}") from None

    # ------------------------------------------------------------------ persistence
    def to_arrays(self) -> dict[str, np.ndarray]:
        sizes = np.array([len(b) for b in self._blobs], dtype=np.int64)
        offsets = np.concatenate(([0], np.cumsum(sizes))).astype(np.int64)
        blob = np.frombuffer(b"".join(self._blobs), dtype=np.uint8)
        return {
            "gap_blob": blob,
            "gap_offsets": offsets,
            "gap_absolute": np.array(self._absolute, dtype=np.uint8),
            "gap_chunk_cells": np.array([self.chunk_cells], dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, n_cells: int, blob: np.ndarray, offsets: np.ndarray,
                    absolute: np.ndarray, chunk_cells: np.ndarray) -> GapLog:
        """Rebuild a log written by :meth:`to_arrays`; raises :class:`GapLogError`."""
        off = np.asarray(offsets, dtype=np.int64)
        flags = np.asarray(absolute)
        chunk = np.asarray(chunk_cells)
        if blob.ndim != 1 or off.ndim != 1 or flags.shape != (max(off.size - 1, 0),):
            raise GapLogError("gap arrays have inconsistent shapes")
        if chunk.shape != (1,) or chunk.dtype.kind not in "iu" or not 1 <= int(chunk[0]) <= 2**31:
            raise GapLogError("gap chunk size must be one positive integer")
        if off.size == 0 or off[0] != 0 or off[-1] != blob.size or np.any(np.diff(off) < 0):
            raise GapLogError("gap offsets do not tile the gap blob")
        if not np.isin(flags, (0, 1)).all() or (flags.size and not flags[0]):
            raise GapLogError("gap flags must be 0 or 1, the first one 1")
        log = cls(n_cells, int(chunk[0]))
        data = np.ascontiguousarray(blob, dtype=np.uint8).tobytes()
        for j in range(off.size - 1):
            log.append_encoded(data[off[j] : off[j + 1]], bool(flags[j]))
        log.validate()
        return log

    @classmethod
    def from_contiguous(cls, n_cells: int, n_maps: int, last: np.ndarray,
                        untracked_seen: np.ndarray) -> GapLog:
        """The log of a grid whose untracked cells were each seen without gaps.

        Such a cell is unknown exactly in the maps after its last observation, so
        G_j △ G_{j−1} holds the cells last seen in map j−1.
        """
        log = cls(n_cells)
        if n_maps == 0:
            return log
        cells = np.flatnonzero(untracked_seen)
        lasts = last[cells]
        order = np.argsort(lasts, kind="stable")
        cells, lasts = cells[order], lasts[order]
        bounds = np.searchsorted(lasts, np.arange(n_maps + 1))
        log.append_encoded(b"", True)
        for j in range(1, n_maps):
            joined = np.sort(cells[bounds[j - 1] : bounds[j]])
            log.append_encoded(log.encode(joined), False)
        return log

    def records(self) -> Sequence[tuple[bytes, bool]]:
        return list(zip(self._blobs, self._absolute, strict=True))
