"""The FreMEn spatio-temporal occupancy grid (Krajník et al., IROS 2016, §IV).

Each cell models its occupancy s(t) ∈ [0, 1] as a mean plus a sparse spectrum over a
fixed set of candidate periods Ω, together with a persistence rate. The model is kept
exactly and incrementally; the batch formula over all observations gives the same
numbers (see ``tests/fremen/test_grid.py``).

Storage layout, chosen so that memory grows with the cells that change:

* Every cell keeps five dense bytes: the map index of its first and last observation
  (int16 each, int32 from the 32767th map on) and its last state (uint8: 0..100, plus 128 once the cell is in the
  sparse table, 127 = never observed). The first integrated map, which only the
  "static" model reads, is kept deflated.
* A cell that has only ever been seen with one value ("untracked") has an all-zero
  spectrum and no transitions, so those dense bytes describe it completely, whatever
  maps left it unknown. Its sum Σ e^{−jω t} over its observation times is a difference
  of two global prefix sums, kept once per integrated map, minus the phasors of the maps
  that left it unknown in between. Those maps are kept once per map too, as a compressed
  set of the cells each left unknown (:class:`fremen.gaps.GapLog`), and read only when a
  cell is promoted.
* The first time an untracked cell changes value it is promoted to the sparse table,
  whose rows hold n, Σs, Σ s·e^{−jωt}, Σ e^{−jωt} and the persistence sums. Its row is
  materialised from the prefix sums and its gaps, so promotion is exact.

Conventions. Grids follow ROS ``nav_msgs/OccupancyGrid``: shape (height, width), row 0
at the origin, flat index = row · width + col; cell values −1 (unknown, not an
observation) or 0..100 (s = value / 100). Times are Unix seconds.
"""

from __future__ import annotations

import copy
import math
import os
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from fremen import storage
from fremen.anomaly import AnomalyScore, AnomalyScoreConfig, score_patrol_map
from fremen.gaps import GapLog, GapLogError

HOUR_S = 3600.0
DAY_S = 24 * HOUR_S
WEEK_S = 7 * DAY_S

#: Default Ω: the week and its first 28 harmonics, i.e. periods of 7 d, 3.5 d, ...,
#: 1 d (k = 7), 12 h (k = 14), 8 h (k = 21), 6 h (k = 28). It holds the daily rhythm and
#: its harmonics (sharp "open 8-18" profiles need several), and the weekly one that
#: separates weekdays from weekends. On the greg_door benchmark
#: (``fremen-nav experiment door``) it does as well as the 168 hourly harmonics of the
#: reference implementation at a sixth of the memory; see docs in the README.
DEFAULT_PERIODS_S: tuple[float, ...] = tuple(WEEK_S / k for k in range(1, 29))

#: A period longer than this multiple of the span a cell has been observed for cannot be
#: estimated from the data, so it is left out of that cell's prediction, as the
#: reference ``CFrelement`` does.
MAX_PERIOD_SPAN_RATIO = 1.5

#: The per-cell state byte: the last value 0..100, plus _TRACKED for a cell in the
#: sparse table; _NEVER for a cell never observed.
_NEVER = np.uint8(127)
_TRACKED = np.uint8(0x80)
_VALUE = np.uint8(0x7F)
#: State byte to probability (NaN for never observed; 255 is int8 −1 seen as a byte).
_STATE_LUT = np.full(256, np.nan)
_STATE_LUT[:101] = np.arange(101) / 100.0
_STATE_LUT[128:229] = np.arange(101) / 100.0
Model = Literal["fremen", "averaged", "static"]
Origin = tuple[float, float, float]


class GridMismatchError(ValueError):
    """A map's shape, resolution or origin differs from the grid's. Never resampled."""


class ObservationError(ValueError):
    """A map holds values outside −1..100, or arrives out of time order."""


@dataclass(frozen=True)
class GridInfo:
    """Summary figures of a :class:`FremenGrid`, for ``fremen-nav map info``."""

    shape: tuple[int, int]
    resolution_m: float
    origin: Origin
    periods_s: tuple[float, ...]
    order: int
    maps_integrated: int
    first_time_s: float | None
    last_time_s: float | None
    cells_observed: int
    cells_tracked: int
    model_bytes: int


def _as_state(grid: npt.ArrayLike, shape: tuple[int, int]) -> np.ndarray:
    """Validate an OccupancyGrid-like array and return it flat as int16."""
    arr = np.asarray(grid)
    n = shape[0] * shape[1]
    if arr.shape not in (shape, (n,)):
        raise GridMismatchError(f"map has shape {arr.shape}, the grid is {shape} (height, width)")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ObservationError(f"map cells must be integers (OccupancyGrid int8), got {arr.dtype}")
    flat = arr.reshape(-1).astype(np.int16, copy=False)
    bad = (flat < -1) | (flat > 100)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ObservationError(
            f"map has {int(bad.sum())} cells outside -1..100 (first: index {i} = {int(flat[i])})"
        )
    return flat


def _bad(source: str, what: str) -> storage.StorageError:
    return storage.StorageError(f"{source}: inconsistent grid file ({what})")


def _from_version_1(a: dict[str, np.ndarray], r: int, source: str) -> dict[str, np.ndarray]:
    """Version-1 arrays in version-2 form: the sparse-table flag moves from ``slot``
    into the state byte, and the first map is deflated."""
    for name in ("slot", "state", "static"):
        if a[name].dtype.kind not in "iu":
            raise _bad(source, f"array {name} has dtype {a[name].dtype}")
    slot, state = a["slot"].astype(np.int64), a["state"].astype(np.int64)
    cells = a["cells"].astype(np.int64)
    tracked = np.flatnonzero(slot >= 0)
    if (
        np.any(slot < -1) or np.any(slot >= r) or tracked.size != r
        or np.any((cells < 0) | (cells >= slot.size))
        or (r and not np.array_equal(cells[slot[tracked]], tracked))
    ):
        raise _bad(source, "sparse-table slots and cells disagree")
    if np.any((state > 100) & (state != 255)) or np.any(state[tracked] == 255):
        raise _bad(source, "per-cell state out of range")
    static = a["static"].astype(np.int64)
    if np.any((static < -1) | (static > 100)):
        raise _bad(source, "first map out of range")
    new_state = np.where(state == 255, int(_NEVER), state)
    new_state[tracked] += int(_TRACKED)
    out = dict(a)
    out["state"] = new_state.astype(np.uint8)
    out["static_z"] = np.frombuffer(zlib.compress(static.astype(np.int8).tobytes(), 6), np.uint8)
    return out


def _check_tables(a: dict[str, np.ndarray], n: int, m: int, source: str) -> bytes:
    """Refuse a grid file whose tables contradict each other; the deflated first map.

    The checksum catches damage; this catches a file that a buggy writer made
    consistent-looking, which would otherwise index out of bounds or predict nonsense.
    """
    for name in ("first", "last", "state", "cells", "n", "sum_s", "lam_sum", "times",
                 "static_z"):
        if a[name].dtype.kind not in "iuf":
            raise _bad(source, f"array {name} has dtype {a[name].dtype}")
    for name in ("spec_s", "spec_1", "prefix"):
        if a[name].dtype.kind not in "iufc":
            raise _bad(source, f"array {name} has dtype {a[name].dtype}")
    times = a["times"].astype(np.float64)
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise _bad(source, "map times are not finite and increasing")
    first, last = a["first"].astype(np.int64), a["last"].astype(np.int64)
    state = a["state"].astype(np.int64)
    seen = first >= 0
    if (
        np.any(first < -1) or np.any(last >= m) or np.any(seen != (last >= 0))
        or np.any(first > last) or np.any(seen == (state == int(_NEVER)))
        or np.any(state[seen] & int(_VALUE) > 100) or np.any(state > 255)
    ):
        raise _bad(source, "per-cell first/last/state out of range")
    cells = a["cells"].astype(np.int64)
    if not np.array_equal(np.sort(cells), np.flatnonzero(state >= int(_TRACKED))):
        raise _bad(source, "the sparse table's cells disagree with the per-cell states")
    for name in ("n", "sum_s", "lam_sum", "spec_s", "spec_1", "prefix"):
        if not np.all(np.isfinite(a[name])):
            raise _bad(source, f"array {name} holds non-finite values")
    # Sums over a cell's observations: n of them, each s in [0, 1] and |e^{−jωt}| = 1.
    n_obs = a["n"].astype(np.float64)
    slack = 1e-6 * (1.0 + n_obs)
    if cells.size and (
        np.any(n_obs < 1) or np.any(n_obs > m) or np.any(a["lam_sum"] < 0)
        or np.any(a["sum_s"] < -slack) or np.any(a["sum_s"] > n_obs + slack)
        or np.any(np.abs(a["spec_s"]) > (n_obs + slack)[:, None])
        or np.any(np.abs(a["spec_1"]) > (n_obs + slack)[:, None])
    ):
        raise _bad(source, "a tracked cell's sums are impossible for its observations")
    prefix = a["prefix"]
    if prefix.shape[0] and (
        np.any(prefix[0] != 0)
        or np.any(np.abs(prefix) > np.arange(prefix.shape[0])[:, None] + 1e-6 * (1 + m))
    ):
        raise _bad(source, "the per-map prefix sums are impossible")
    static = np.ascontiguousarray(a["static_z"], dtype=np.uint8).tobytes()
    if m:
        try:
            first_map = np.frombuffer(zlib.decompress(static), dtype=np.int8)
        except zlib.error as exc:
            raise _bad(source, f"first map does not inflate ({exc})") from None
        if first_map.size != n or np.any((first_map < -1) | (first_map > 100)):
            raise _bad(source, "first map has the wrong size or values")
    elif static:
        raise _bad(source, "a first map in a grid without maps")
    return static


class FremenGrid:
    """A spatio-temporal occupancy grid with per-cell FreMEn models (§IV).

    Args:
        shape: (height, width) in cells; row 0 lies at the origin.
        resolution_m: cell edge length in metres.
        origin: (x_m, y_m, yaw_rad) of cell (0, 0)'s outer corner in the map frame, as in
            a map_server YAML.
        periods_s: the candidate periods Ω in seconds.
        order: default number m of strongest spectral components used by eq. (3).
        persistence: whether :meth:`predict` blends in the last state with eq. (2) by
            default.
    """

    def __init__(
        self,
        shape: tuple[int, int],
        resolution_m: float,
        origin: Sequence[float] = (0.0, 0.0, 0.0),
        periods_s: Sequence[float] = DEFAULT_PERIODS_S,
        order: int = 2,
        persistence: bool = True,
    ) -> None:
        h, w = (int(shape[0]), int(shape[1]))
        if h <= 0 or w <= 0:
            raise ValueError(f"shape must be positive, got {shape}")
        if not (resolution_m > 0 and math.isfinite(resolution_m)):
            raise ValueError(f"resolution_m must be a positive number, got {resolution_m}")
        if len(origin) != 3 or not all(math.isfinite(float(v)) for v in origin):
            raise ValueError(f"origin must be (x_m, y_m, yaw_rad), got {origin}")
        periods = np.asarray(periods_s, dtype=np.float64)
        if (
            periods.ndim != 1 or periods.size == 0 or not np.all(periods >= 1e-3)
            or not np.all(np.isfinite(periods))
        ):
            raise ValueError("periods_s must be a non-empty list of finite periods >= 1 ms")
        if order < 0:
            raise ValueError(f"order must be >= 0, got {order}")
        self.shape: tuple[int, int] = (h, w)
        self.resolution_m = float(resolution_m)
        self.origin: Origin = (float(origin[0]), float(origin[1]), float(origin[2]))
        self.periods_s: tuple[float, ...] = tuple(float(p) for p in periods)
        self.order = int(order)
        self.persistence = bool(persistence)
        self._omega = 2.0 * np.pi / periods
        n = h * w
        k = periods.size
        # Dense per-cell state: a few bytes each.
        self._first = np.full(n, -1, dtype=np.int16)
        self._last = np.full(n, -1, dtype=np.int16)
        self._state = np.full(n, _NEVER, dtype=np.uint8)
        # The first integrated map (int8 cells), deflated: only the "static" model reads it.
        self._static_z = b""
        # Per integrated map: its time and the prefix sums P[m] = Σ_{i<m} e^{−jω t_i}.
        # Grown geometrically: months of patrols must not cost a copy per map.
        self._m = 0
        self._times_buf = np.empty(64, dtype=np.float64)
        self._prefix_buf = np.zeros((65, k), dtype=np.complex128)
        # Per integrated map: the cells it left unknown among those seen before.
        self._gaps = GapLog(n)
        # The sparse table of cells that ever changed. Rows [0, _rows) used.
        self._rows = 0
        self._cells = np.empty(0, dtype=np.int64)
        self._n = np.empty(0, dtype=np.float64)
        self._sum_s = np.empty(0, dtype=np.float64)
        self._lam_sum = np.empty(0, dtype=np.float64)
        self._spec_s = np.empty((0, k), dtype=np.complex128)
        self._spec_1 = np.empty((0, k), dtype=np.complex128)
        # Sorted tracked cells and their rows, for lookups of arbitrary cells; rebuilt
        # after a promotion.
        self._lookup: tuple[np.ndarray, np.ndarray] | None = None
        self._comp_cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ properties
    @property
    def _times(self) -> np.ndarray:
        return self._times_buf[: self._m]

    @property
    def _prefix(self) -> np.ndarray:
        return self._prefix_buf[: self._m + 1]

    def _append_map(self, t: float, e: np.ndarray) -> None:
        m = self._m
        if m == self._times_buf.size:
            cap = 2 * m
            times = np.empty(cap, dtype=np.float64)
            times[:m] = self._times_buf
            prefix = np.zeros((cap + 1, self._omega.size), dtype=np.complex128)
            prefix[: m + 1] = self._prefix_buf
            self._times_buf, self._prefix_buf = times, prefix
        self._times_buf[m] = t
        self._prefix_buf[m + 1] = self._prefix_buf[m] + e
        self._m = m + 1

    @property
    def maps_integrated(self) -> int:
        return int(self._times.size)

    @property
    def times_s(self) -> np.ndarray:
        """Times (Unix s) of the integrated maps, oldest first (a copy)."""
        return self._times.copy()

    @property
    def tracked_cells(self) -> int:
        """Number of cells in the sparse table (cells whose value ever changed)."""
        return self._rows

    def check_geometry(
        self, shape: tuple[int, int], resolution_m: float, origin: Sequence[float]
    ) -> None:
        """Raise :class:`GridMismatchError` unless a map lines up cell for cell.

        Tolerances are a thousandth of a cell: enough for float round trips through
        YAML or CDR, far too little to hide a real offset.
        """
        if tuple(int(v) for v in shape) != self.shape:
            raise GridMismatchError(
                f"map shape {tuple(shape)} differs from the grid's {self.shape} (height, width)"
            )
        if not math.isclose(resolution_m, self.resolution_m, rel_tol=1e-6):
            raise GridMismatchError(
                f"map resolution {resolution_m} m differs from the grid's {self.resolution_m} m"
            )
        tol = 1e-3 * self.resolution_m
        ox, oy, oyaw = (float(v) for v in origin)
        if (
            abs(ox - self.origin[0]) > tol
            or abs(oy - self.origin[1]) > tol
            or abs(math.remainder(oyaw - self.origin[2], 2 * math.pi)) > 1e-6
        ):
            raise GridMismatchError(
                f"map origin {(ox, oy, oyaw)} differs from the grid's {self.origin}"
            )

    # ------------------------------------------------------------------ update
    def _phasor(self, t_s: float) -> np.ndarray:
        # One e^{−jω t} per period for the whole map: all its cells share t.
        return np.exp(-1j * (self._omega * t_s))

    def _grow(self, extra: int) -> None:
        need = self._rows + extra
        cap = self._cells.size
        if need <= cap:
            return
        # Slim over-allocation: the table is most of the model's memory, and once the
        # changing cells of a place are known it grows by a few rows a patrol.
        new_cap = max(need, cap + cap // 32, 1024)
        k = self._omega.size

        def grown(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
            out = np.zeros(shape, dtype=a.dtype)
            out[: self._rows] = a[: self._rows]
            return out

        self._cells = grown(self._cells, (new_cap,))
        self._n = grown(self._n, (new_cap,))
        self._sum_s = grown(self._sum_s, (new_cap,))
        self._lam_sum = grown(self._lam_sum, (new_cap,))
        self._spec_s = grown(self._spec_s, (new_cap, k))
        self._spec_1 = grown(self._spec_1, (new_cap, k))

    def integrate(self, grid: npt.ArrayLike, t_s: float) -> int:
        """Fold one patrol map observed at time ``t_s`` into the model (eq. 1 and §IV).

        Args:
            grid: int array of shape (height, width) or (height·width,), values −1..100.
                Unknown cells (−1) are not observations and leave their cell untouched.
            t_s: the map's time, Unix seconds; must be later than the previous map's.

        Returns:
            The number of cells observed in this map.
        """
        flat = _as_state(grid, self.shape)
        t = float(t_s)
        if not math.isfinite(t):
            raise ObservationError(f"map time must be finite, got {t_s}")
        if self._times.size and t <= self._times[-1]:
            raise ObservationError(
                f"map time {t} is not after the last integrated map's {self._times[-1]}; "
                "maps must arrive in time order"
            )
        m = self._times.size
        if m >= np.iinfo(self._first.dtype).max:
            # Years of patrols: map indices outgrow int16, once.
            self._first = self._first.astype(np.int32)
            self._last = self._last.astype(np.int32)
        e = self._phasor(t)
        # Full-length boolean masks rather than index lists: a patrol map observes most
        # of the grid, and masked copies beat gathers and scatters over ~10^6 cells.
        observed = flat >= 0
        v = flat.astype(np.uint8)  # garbage where unknown; always used under a mask
        if m == 0:
            self._static_z = zlib.compress(flat.astype(np.int8).tobytes(), 1)

        # Tracked cells first: they need the previous state and time.
        r = self._rows
        if r:
            cells = self._cells[:r]
            vc = flat[cells]
            seen = vc >= 0
            rows = np.flatnonzero(seen)
            self._observe(rows, cells[rows], vc[rows], t, e)

        seen_before = self._first >= 0
        # Seen cells this map leaves unknown: the gaps of the cells that stay untracked.
        # The previous map observed exactly the cells whose last observation it was.
        self._gaps.append(
            seen_before & ~observed,
            lambda: seen_before & (observed ^ (self._last == m - 1)),
        )
        # Previously seen, still untracked cells that change now lose the "constant"
        # shortcut: promote them, exactly, with their sums up to the previous map, then
        # add this observation.
        promote = observed & (self._state <= 100)  # seen and untracked
        promote &= self._state != v
        idx = np.flatnonzero(promote)
        if idx.size:
            self._observe(self._promote(idx), idx, v[idx], t, e)

        np.copyto(self._first, self._first.dtype.type(m), where=observed & ~seen_before)
        np.copyto(self._state, v | (self._state & _TRACKED), where=observed)
        np.copyto(self._last, self._last.dtype.type(m), where=observed)
        obs_count = int(np.count_nonzero(observed))
        self._append_map(t, e)
        self._comp_cache = {}
        return obs_count

    def _observe(self, rows: np.ndarray, cells: np.ndarray, values: np.ndarray, t: float,
                 e: np.ndarray) -> None:
        """Add one observation (values 0..100 at time t, phasors e) to tracked rows.

        Must run before the cells' last state and time are overwritten: eq. (1) needs them.
        """
        s = values.astype(np.float64) / 100.0
        s_prev = (self._state[cells] & _VALUE).astype(np.float64) / 100.0
        dt = t - self._times[self._last[cells]]
        self._n[rows] += 1.0
        self._sum_s[rows] += s
        # eq. (1): the persistence statistic averages |s(t) − s(t_l)| / (t − t_l).
        self._lam_sum[rows] += np.abs(s - s_prev) / dt
        self._spec_s[rows] += s[:, None] * e[None, :]
        self._spec_1[rows] += e[None, :]

    def _promote(self, cells: np.ndarray) -> np.ndarray:
        """Move untracked cells into the sparse table with their exact sums so far.

        Returns the new rows, in the order of ``cells``.
        """
        count = cells.size
        first = self._first[cells].astype(np.int64)
        last = self._last[cells].astype(np.int64)
        phasors = np.exp(-1j * np.outer(self._times, self._omega))
        gaps, gap_e = self._gaps.gap_sums(cells, first, last, phasors)
        self._grow(count)
        rows = np.arange(self._rows, self._rows + count, dtype=np.int32)
        n = (last - first + 1 - gaps).astype(np.float64)
        s0 = self._state[cells].astype(np.float64) / 100.0
        ones = self._prefix[last + 1] - self._prefix[first] - gap_e
        self._cells[rows] = cells
        self._n[rows] = n
        self._sum_s[rows] = n * s0
        self._lam_sum[rows] = 0.0
        self._spec_1[rows] = ones
        self._spec_s[rows] = s0[:, None] * ones
        self._state[cells] |= _TRACKED
        self._lookup = None
        self._rows += count
        return rows

    def _rows_of(self, idx: np.ndarray) -> np.ndarray:
        """Sparse-table rows of flat cells, −1 for untracked ones."""
        if self._lookup is None:
            cells = self._cells[: self._rows]
            order = np.argsort(cells, kind="stable").astype(np.int32)
            self._lookup = (cells[order], order)
        keys, order = self._lookup
        if keys.size == 0:
            return np.full(idx.size, -1, dtype=np.int64)
        pos = np.minimum(np.searchsorted(keys, idx), keys.size - 1)
        return np.where(keys[pos] == idx, order[pos], -1).astype(np.int64)

    def _static_map(self) -> np.ndarray:
        """The first integrated map as flat int8 cells (all −1 before any map)."""
        if not self._static_z:
            return np.full(self.shape[0] * self.shape[1], -1, dtype=np.int8)
        return np.frombuffer(zlib.decompress(self._static_z), dtype=np.int8)

    # ------------------------------------------------------------------ spectrum
    def spectrum(self, cells: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mean μ and complex spectrum α_k of the given flat cell indices (§IV).

        α_k = (Σ s·e^{−jω_k t} − μ Σ e^{−jω_k t}) / n, the spectrum of the mean-subtracted
        signal. Never-observed cells get μ = NaN and α = 0.

        Returns:
            (mu (C,), alpha (C, K)).
        """
        idx = np.asarray(cells, dtype=np.int64).reshape(-1)
        mu = np.full(idx.size, np.nan)
        alpha = np.zeros((idx.size, self._omega.size), dtype=np.complex128)
        state = self._state[idx]
        seen = state != _NEVER
        mu[seen] = (state[seen] & _VALUE) / 100.0
        slot = self._rows_of(idx)
        tr = slot >= 0
        if tr.any():
            rows = slot[tr]
            n = self._n[rows]
            m = self._sum_s[rows] / n
            mu[tr] = m
            alpha[tr] = (self._spec_s[rows] - m[:, None] * self._spec_1[rows]) / n[:, None]
        return mu, alpha

    # ------------------------------------------------------------------ prediction
    def _base(self, cells: np.ndarray | None = None) -> np.ndarray:
        """Each cell's last state as a probability (NaN if never observed).

        That is the whole prediction of an untracked cell, at any time. Built fresh
        rather than cached: the gather costs about as much as copying a cache would, and
        a cache would be another 8 bytes per cell of resident memory.
        """
        state = self._state if cells is None else self._state[cells]
        return _STATE_LUT[state]

    def predict(
        self,
        t_s: float,
        order: int | None = None,
        model: Model = "fremen",
        persistence: bool | None = None,
    ) -> np.ndarray:
        """Predict occupancy probabilities for time ``t_s`` (eq. 2 and 3).

        Args:
            t_s: Unix seconds.
            order: m, the number of strongest spectral components to use; default the
                grid's ``order``. 0 gives the mean.
            model: "fremen" (eq. 3, optionally blended with eq. 2), "averaged" (μ alone)
                or "static" (the first integrated map).
            persistence: blend in the last observed state with weight
                w = exp(−λ |t − t_l|) (eq. 2, λ the rate of eq. 1); default the grid's.

        Returns:
            float64 array of shape (height, width), values in [0, 1], NaN for cells
            never observed.
        """
        if model == "static":
            # int8 −1 reads as byte 255, which the table maps to NaN.
            return _STATE_LUT[self._static_map().view(np.uint8)].reshape(self.shape)
        if model not in ("fremen", "averaged"):
            raise ValueError(f"unknown model {model!r}: use fremen, averaged or static")
        m_order = self.order if order is None else int(order)
        if m_order < 0:
            raise ValueError(f"order must be >= 0, got {order}")
        out = self._base()
        if self._rows:
            persist = (self.persistence if persistence is None else persistence) and (
                model == "fremen"
            )
            out[self._cells[: self._rows]] = self._predict_rows(
                float(t_s), m_order if model == "fremen" else 0, persist
            )
        return out.reshape(self.shape)

    def _components(self, m_order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """μ and the m strongest valid components of every tracked row, cached.

        None of this depends on the prediction time, only on the data, so it is computed
        once per integration and order, and a prediction costs m cosines per row.

        Returns:
            (mu (R,), amplitude 2|α| (R, m), ω (R, m), arg α (R, m)).
        """
        hit = self._comp_cache.get(m_order)
        if hit is not None:
            return hit
        r = self._rows
        n = self._n[:r]
        mu = self._sum_s[:r] / n
        k = self._omega.size
        m_eff = min(m_order, k)
        if m_eff == 0:
            z = np.zeros((r, 0))
            comp = (mu, z, z, z)
        else:
            alpha = (self._spec_s[:r] - mu[:, None] * self._spec_1[:r]) / n[:, None]
            amp = np.abs(alpha)
            cells = self._cells[:r]
            span = self._times[self._last[cells]] - self._times[self._first[cells]]
            periods = np.asarray(self.periods_s)
            valid = periods[None, :] <= MAX_PERIOD_SPAN_RATIO * span[:, None]
            amp = np.where(valid, amp, 0.0)
            if m_eff < k:
                top = np.argpartition(amp, k - m_eff, axis=1)[:, k - m_eff :]
            else:
                top = np.broadcast_to(np.arange(k), amp.shape)
            a = np.take_along_axis(alpha, top, axis=1)
            # Invalid periods got amplitude 0, so they drop out of the sum if picked.
            # eq. (3) with the one-sided spectrum's factor 2: a planted cosine of
            # amplitude A comes back as A.
            amp2 = 2.0 * np.take_along_axis(amp, top, axis=1)
            comp = (mu, amp2, self._omega[top], np.angle(a))
        self._comp_cache[m_order] = comp
        return comp

    def _predict_rows(self, t: float, m_order: int, persist: bool) -> np.ndarray:
        mu, amp2, omega, phase = self._components(m_order)
        p = mu + (amp2 * np.cos(omega * t + phase)).sum(axis=1)
        p = np.clip(p, 0.0, 1.0)
        if persist:
            r = self._rows
            cells = self._cells[:r]
            n = self._n[:r]
            lam = np.zeros_like(n)
            more = n > 1
            lam[more] = self._lam_sum[:r][more] / (n[more] - 1.0)
            # eq. (2): trust the last observation the more, the rarer the cell changes,
            # and the nearer in time to it; eq. (2) looks forward from it, and a query
            # for an earlier time (an evaluation at held-out times already past) is as
            # far from that observation as the same span after it would be. Clamping
            # to 0 instead would answer every past time with the last state alone.
            dt = np.abs(t - self._times[self._last[cells]])
            w_last = np.exp(-lam * dt)
            s_last = (self._state[cells] & _VALUE) / 100.0
            p = w_last * s_last + (1.0 - w_last) * p
        return p

    def predict_series(
        self,
        cells: npt.ArrayLike,
        times_s: npt.ArrayLike,
        order: int | None = None,
        model: Model = "fremen",
        persistence: bool | None = None,
    ) -> np.ndarray:
        """Predictions for a few cells at many times: the same numbers as :meth:`predict`.

        For experiments and plots (e.g. a door's predicted state over a test week),
        vectorised over time rather than over the grid.

        Args:
            cells: flat cell indices (C,).
            times_s: Unix seconds (T,).

        Returns:
            float64 array (C, T); NaN rows for cells never observed.
        """
        idx = np.asarray(cells, dtype=np.int64).reshape(-1)
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        if model == "static":
            v = self._static_map()[idx].astype(np.float64)
            v[v < 0] = np.nan
            return np.repeat((v / 100.0)[:, None], t.size, axis=1)
        if model not in ("fremen", "averaged"):
            raise ValueError(f"unknown model {model!r}: use fremen, averaged or static")
        m_order = (self.order if order is None else int(order)) if model == "fremen" else 0
        persist = (self.persistence if persistence is None else persistence) and model == "fremen"
        out = np.repeat(self._base(idx)[:, None], t.size, axis=1)
        slot = self._rows_of(idx)
        sel = np.flatnonzero(slot >= 0)
        if sel.size:
            rows = slot[sel]
            mu, amp2, omega, phase = self._components(m_order)
            # (C, 1, m) against (1, T, 1): every cell, time and component at once.
            p = mu[rows][:, None] + (
                amp2[rows][:, None, :]
                * np.cos(omega[rows][:, None, :] * t[None, :, None] + phase[rows][:, None, :])
            ).sum(axis=2)
            p = np.clip(p, 0.0, 1.0)
            if persist:
                n = self._n[rows]
                lam = np.where(n > 1, self._lam_sum[rows] / np.maximum(n - 1.0, 1.0), 0.0)
                c = self._cells[rows]
                dt = np.abs(t[None, :] - self._times[self._last[c]][:, None])  # see _predict_rows
                w_last = np.exp(-lam[:, None] * dt)
                p = w_last * ((self._state[c] & _VALUE) / 100.0)[:, None] + (1.0 - w_last) * p
            out[sel] = p
        return out

    def persistence_rate(self, cells: npt.ArrayLike) -> np.ndarray:
        """λ of eq. (1) for the given flat cells, in state transitions per second."""
        idx = np.asarray(cells, dtype=np.int64).reshape(-1)
        lam = np.zeros(idx.size)
        slot = self._rows_of(idx)
        tr = slot >= 0
        rows = slot[tr]
        n = self._n[rows]
        vals = np.zeros(rows.size)
        more = n > 1
        vals[more] = self._lam_sum[rows][more] / (n[more] - 1.0)
        lam[tr] = vals
        return lam

    # ------------------------------------------------------------------ anomaly
    def score(
        self,
        grid: npt.ArrayLike,
        t_s: float,
        order: int | None = None,
        config: AnomalyScoreConfig | None = None,
    ) -> AnomalyScore:
        """How far a new map departs from the prediction for its time (§III-C); see
        :func:`fremen.anomaly.score_patrol_map`. 0 is full agreement."""
        flat = _as_state(grid, self.shape)
        pred = self.predict(t_s, order=order).reshape(self.shape)
        return score_patrol_map(flat.reshape(self.shape), pred, config)

    # ------------------------------------------------------------------ persistence
    def copy(self) -> FremenGrid:
        """An independent copy, e.g. to integrate into and keep only once saved."""
        g = copy.copy(self)
        for name in ("_first", "_last", "_state", "_times_buf", "_prefix_buf", "_cells", "_n",
                     "_sum_s", "_lam_sum", "_spec_s", "_spec_1"):
            setattr(g, name, getattr(self, name).copy())
        g._gaps = self._gaps.copy()
        g._lookup = None
        g._comp_cache = {}
        return g

    def model_bytes(self) -> int:
        """Bytes held by the model: dense part, sparse table, per-map sums and gaps."""
        arrays: list[np.ndarray] = [
            self._first, self._last, self._state, self._times_buf, self._prefix_buf,
            self._cells, self._n, self._sum_s, self._lam_sum, self._spec_s, self._spec_1,
            *(self._lookup or ()),
        ]
        return int(sum(a.nbytes for a in arrays)) + len(self._static_z) + self._gaps.nbytes

    def gap_bytes(self) -> int:
        """Bytes of the per-map records of observation gaps (part of :meth:`model_bytes`)."""
        return self._gaps.nbytes

    def info(self) -> GridInfo:
        return GridInfo(
            shape=self.shape,
            resolution_m=self.resolution_m,
            origin=self.origin,
            periods_s=self.periods_s,
            order=self.order,
            maps_integrated=self.maps_integrated,
            first_time_s=float(self._times[0]) if self._times.size else None,
            last_time_s=float(self._times[-1]) if self._times.size else None,
            cells_observed=int(np.count_nonzero(self._state != _NEVER)),
            cells_tracked=self._rows,
            model_bytes=self.model_bytes(),
        )

    FORMAT_KIND = "fremen-grid"
    #: Version 2 adds the gap records; version 1 files (whose untracked cells were
    #: never seen across a gap) are still read.
    FORMAT_VERSION = 2

    def to_bytes(self) -> bytes:
        r = self._rows
        meta = {
            "shape": list(self.shape),
            "resolution_m": self.resolution_m,
            "origin": list(self.origin),
            "periods_s": list(self.periods_s),
            "order": self.order,
            "persistence": self.persistence,
        }
        arrays: dict[str, np.ndarray] = {
            "first": self._first, "last": self._last, "state": self._state,
            "static_z": np.frombuffer(self._static_z, dtype=np.uint8), "times": self._times,
            "prefix": self._prefix, "cells": self._cells[:r], "n": self._n[:r],
            "sum_s": self._sum_s[:r], "lam_sum": self._lam_sum[:r],
            "spec_s": self._spec_s[:r], "spec_1": self._spec_1[:r],
            **self._gaps.to_arrays(),
        }
        return storage.pack(self.FORMAT_KIND, self.FORMAT_VERSION, meta, arrays)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the grid atomically (temp file, fsync, rename) with a checksum.

        Raises:
            storage.StorageError: the file cannot be written (read-only store, full
                disk); the previously saved file is left as it was.
        """
        storage.atomic_write_bytes(path, self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, source: str = "<bytes>") -> FremenGrid:
        """Decode a grid file; anything damaged or inconsistent raises StorageError."""
        version, meta, a = storage.unpack(data, cls.FORMAT_KIND, (1, cls.FORMAT_VERSION), source)
        try:
            h, w = (int(v) for v in meta["shape"])
            if "first" not in a or h * w != a["first"].size:
                raise storage.StorageError(
                    f"{source}: inconsistent grid file (shape {meta['shape']} does not match "
                    "the per-cell arrays)"
                )
            g = cls(
                (h, w),
                meta["resolution_m"],
                meta["origin"],
                meta["periods_s"],
                meta["order"],
                meta.get("persistence", True),
            )
            n = h * w
            k = len(g.periods_s)
            m = int(a["times"].size)
            r = int(a["cells"].size)
            checks = {
                "first": (n,), "last": (n,), "state": (n,),
                "cells": (r,), "n": (r,), "sum_s": (r,), "lam_sum": (r,),
                "spec_s": (r, k), "spec_1": (r, k), "prefix": (m + 1, k), "times": (m,),
            }
            checks |= (
                {"gap_offsets": (m + 1,), "gap_absolute": (m,), "gap_chunk_cells": (1,)}
                if version >= 2
                else {"slot": (n,), "static": (n,)}
            )
            for name, shape in checks.items():
                if a[name].shape != shape:
                    raise storage.StorageError(
                        f"{source}: array {name} has shape {a[name].shape}, expected {shape}"
                    )
            if version == 1:
                a = _from_version_1(a, r, source)
            static = _check_tables(a, n, m, source)
            if version >= 2:
                gaps = GapLog.from_arrays(n, a["gap_blob"], a["gap_offsets"], a["gap_absolute"],
                                          a["gap_chunk_cells"])
            else:
                gaps = GapLog.from_contiguous(n, m, a["last"], a["state"] <= 100)
        except GapLogError as exc:
            raise storage.StorageError(f"{source}: corrupt gap records ({exc})") from exc
        except (KeyError, TypeError, ValueError, IndexError, OverflowError) as exc:
            raise storage.StorageError(f"{source}: inconsistent grid file ({exc})") from exc
        index = np.int16 if m < np.iinfo(np.int16).max else np.int32
        g._first = a["first"].astype(index)
        g._last = a["last"].astype(index)
        g._state = a["state"].astype(np.uint8)
        g._static_z = static
        times = a["times"].astype(np.float64)
        g._m = m
        g._times_buf = np.empty(max(64, 2 * g._m), dtype=np.float64)
        g._times_buf[: g._m] = times
        g._prefix_buf = np.zeros((g._times_buf.size + 1, len(g.periods_s)), dtype=np.complex128)
        g._prefix_buf[: g._m + 1] = a["prefix"].astype(np.complex128)
        g._rows = r
        g._cells = a["cells"].astype(np.int64)
        g._n = a["n"].astype(np.float64)
        g._sum_s = a["sum_s"].astype(np.float64)
        g._lam_sum = a["lam_sum"].astype(np.float64)
        g._spec_s = a["spec_s"].astype(np.complex128)
        g._spec_1 = a["spec_1"].astype(np.complex128)
        g._gaps = gaps
        return g

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FremenGrid:
        """Load a grid saved by :meth:`save`; a corrupt file raises StorageError."""
        return cls.from_bytes(storage.read_file(path), source=str(path))
