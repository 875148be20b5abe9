"""Patrol-mode occupancy mapping: log-odds updates with vectorised ray tracing (§III-A).

The mapper works in a *given* grid geometry (shape, resolution, origin), normally the
FreMEn grid's, so that every patrol-map cell is exactly one FreMEn cell.

Inverse sensor model (Probabilistic Robotics, Table 9.1 ``occupancy_grid_mapping`` with
the simple ``inverse_range_sensor_model`` of Table 9.2), per scan:

* the cells a beam crosses before its endpoint get ``log_odds_miss``;
* the endpoint cell gets ``log_odds_hit``;
* beyond the endpoint nothing changes;
* a beam with no return (``+inf`` or a finite value ≥ range_max) clears cells up to
  ``no_return_clear_m`` (default: range_max) and marks no hit, as gmapping does with
  its ``maxUrange`` and as nav2's costmap does with ``inf_is_valid``; set
  ``clear_no_return=False`` to ignore such beams entirely;
* NaN, −inf and ranges below range_min are ignored.

Each cell is updated at most once per scan, and a cell that is some beam's endpoint
gets the hit update only (occupied wins over free within a scan, as in OctoMap's
``computeUpdate``): the result then does not depend on how densely the beams overlap
near the sensor. Rays are sampled once per cell length from the laser's position,
which visits the cells a DDA would (it may skip a cell the ray only clips at a corner).
Log-odds are clamped so that the map can follow changes (OctoMap's clamping policy).

Never-observed cells stay −1 in every output.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fremen.localisation.common import FloatArray, LaserScan, MapGeometry, Pose2, compose


@dataclass(frozen=True)
class OccupancyMapperConfig:
    """Inverse sensor model and output thresholds.

    Attributes:
        log_odds_hit: added at an endpoint (0.85 ≈ p 0.7).
        log_odds_miss: added along a beam (−0.4 ≈ p 0.4).
        log_odds_min, log_odds_max: clamping bounds.
        clear_no_return: whether no-return beams clear free space.
        no_return_clear_m: how far a no-return beam clears (None: the scan's range_max).
        occupied_threshold: probability ≥ this → 100 in the thresholded output.
        free_threshold: probability ≤ this → 0 in the thresholded output.
    """

    log_odds_hit: float = 0.85
    log_odds_miss: float = -0.4
    log_odds_min: float = -2.0
    log_odds_max: float = 3.5
    clear_no_return: bool = True
    no_return_clear_m: float | None = None
    occupied_threshold: float = 0.65
    free_threshold: float = 0.25

    def __post_init__(self) -> None:
        if not (self.log_odds_hit > 0 > self.log_odds_miss):
            raise ValueError("need log_odds_hit > 0 > log_odds_miss")
        if not (self.log_odds_min < 0 < self.log_odds_max):
            raise ValueError("need log_odds_min < 0 < log_odds_max")
        if not (0.0 <= self.free_threshold < 0.5 < self.occupied_threshold <= 1.0):
            raise ValueError("need 0 <= free_threshold < 0.5 < occupied_threshold <= 1")
        if self.no_return_clear_m is not None and not (self.no_return_clear_m > 0):
            raise ValueError("no_return_clear_m must be > 0")


@dataclass(frozen=True, eq=False)
class RayCells:
    """The cells one scan touches (flat indices into the grid).

    Attributes:
        free: cells crossed by beams (may repeat; may include hit cells).
        hit: endpoint cells (may repeat).
    """

    free: npt.NDArray[np.intp]
    hit: npt.NDArray[np.intp]


def trace_scan(
    scan: LaserScan, pose: Pose2 | FloatArray, geometry: MapGeometry, config: OccupancyMapperConfig
) -> RayCells:
    """The free and hit cells of a scan taken with base_link at ``pose`` (map frame).

    Vectorised over beams: all sample points of all beams are generated in one flat
    array (no loop over beams). Cells outside the grid are dropped.
    """
    empty = RayCells(np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp))
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if scan.size == 0 or not scan.usable() or p.size != 3 or not np.all(np.isfinite(p)):
        return empty
    hit = scan.hit_mask()
    nr = scan.no_return_mask() if config.clear_no_return else np.zeros(scan.size, dtype=bool)
    use = hit | nr
    if not use.any():
        return empty
    res = geometry.resolution_m
    h, w = geometry.shape
    laser = geometry.to_grid_frame(compose(p, np.asarray(scan.laser_pose, dtype=np.float64)))
    clear_m = scan.range_max_m if config.no_return_clear_m is None else config.no_return_clear_m
    r = np.where(hit, scan.ranges_m, min(clear_m, scan.range_max_m))[use] / res
    ang = laser[2] + scan.angles_rad()[use]
    ca, sa = np.cos(ang), np.sin(ang)
    is_hit = hit[use]
    # Clip every ray to the grid first (slab test), so that the samples need no bounds
    # test: that is most of the cost for a 1081-beam scan.
    with np.errstate(divide="ignore", invalid="ignore"):
        tx0, tx1 = (0.0 - laser[0]) / ca, (w - laser[0]) / ca
        ty0, ty1 = (0.0 - laser[1]) / sa, (h - laser[1]) / sa
    t_in = np.nanmax(
        np.stack([np.minimum(tx0, tx1), np.minimum(ty0, ty1), np.zeros_like(r)]), axis=0
    )
    t_out = np.nanmin(np.stack([np.maximum(tx0, tx1), np.maximum(ty0, ty1)]), axis=0)
    # Samples at k = 0, 1, ..., ⌈r⌉ − 1 cells from the laser: up to, not into, the
    # endpoint; and only those with t_in ≤ k < t_out, which lie inside the grid.
    first = np.ceil(np.maximum(t_in, _free_start(scan, use, r)))
    stop = np.minimum(np.ceil(r), np.ceil(t_out))
    counts = np.maximum(stop - first, 0).astype(np.intp)
    total = int(counts.sum())
    beam = np.repeat(np.arange(r.size), counts)
    offset = np.cumsum(counts) - counts
    t = (np.arange(total) - np.repeat(offset - first.astype(np.intp), counts)).astype(np.float32)
    ix = (laser[0] + t * ca.astype(np.float32)[beam]).astype(np.intp)
    iy = (laser[1] + t * sa.astype(np.float32)[beam]).astype(np.intp)
    # Rounding at the far edge can land one past it.
    np.clip(ix, 0, w - 1, out=ix)
    np.clip(iy, 0, h - 1, out=iy)
    iy *= w
    iy += ix
    ex = laser[0] + r[is_hit] * ca[is_hit]
    ey = laser[1] + r[is_hit] * sa[is_hit]
    return RayCells(free=iy, hit=_cells(ex, ey, h, w))


def _free_start(scan: LaserScan, use: npt.NDArray[np.bool_], r_cells: FloatArray) -> FloatArray:
    """Where each used beam starts marking free cells, in cells from the laser.

    Near the sensor, neighbouring beams cross the same cells: 1081 beams 0.25° apart
    are still less than a cell apart 11 m out at 5 cm. So beam b, at level ℓ (b is an
    odd multiple of 2^ℓ), starts where the beams of the levels above it are more than
    half a cell apart, t = 0.5 / (2^(ℓ+1)·Δθ) cells; beams of the top level start at
    the laser. A beam starts no later than the shortest range among its neighbours
    within 2^(ℓ+1) beams, so that no free cell is lost behind a short neighbour.
    This halves the work of a typical scan without changing which cells are observed
    beyond a fraction of a cell.
    """
    dtheta = abs(scan.angle_increment_rad)
    if not (dtheta > 0) or scan.size < 4:
        return np.zeros(r_cells.shape)
    idx, level, groups = _beam_levels(use.tobytes())
    full = np.zeros(scan.size)
    full[idx] = r_cells
    start = np.where(level >= _TOP_LEVEL, 0.0, 0.5 / (np.exp2(level + 1) * dtheta))
    near, half = full, 0
    for lv, sel, at in groups:
        near, half = _neighbourhood_min(near, half, 1 << (lv + 1))
        start[sel] = np.minimum(start[sel], near[at])
    return start


_TOP_LEVEL = 10


@functools.lru_cache(maxsize=8)
def _beam_levels(use: bytes) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp],
                                      tuple[tuple[int, npt.NDArray[np.intp],
                                                  npt.NDArray[np.intp]], ...]]:
    """For the used beams (a bool mask's bytes) of :func:`_free_start`: their indices,
    their levels, and per level below the top, in increasing order, the level, the
    positions among the used beams and the beams at them. Scans mostly use the same
    beams, so the answers are kept."""
    mask = np.frombuffer(use, dtype=bool)
    idx = np.flatnonzero(mask)
    low = idx & -idx
    level = np.where(idx == 0, _TOP_LEVEL, np.log2(np.maximum(low, 1)).astype(np.intp))
    level = np.minimum(level, _TOP_LEVEL)
    groups = []
    for lv in np.unique(level[level < _TOP_LEVEL]):
        sel = np.flatnonzero(level == lv)
        groups.append((int(lv), sel, idx[sel]))
    for a in (idx, level, *(g[1] for g in groups), *(g[2] for g in groups)):
        a.setflags(write=False)
    return idx, level, tuple(groups)


def _neighbourhood_min(m: FloatArray, half: int, target: int) -> tuple[FloatArray, int]:
    """From ``m``, the minimum of some values over each one's neighbours within ``half``
    (0: the values themselves), the minimum within ``target`` (a power of two, at least
    ``half``), windows cut at the ends (``minimum_filter1d``'s ``mode="nearest"``). The
    window doubles at each step: within 2s of i is within s of i - s or of i + s."""
    n = m.size
    if half == 0:
        left = np.empty_like(m)
        right = np.empty_like(m)
        left[1:] = m[:-1]
        left[:1] = m[:1]
        right[:-1] = m[1:]
        right[-1:] = m[-1:]
        m = np.minimum(np.minimum(left, m), right)
        half = 1
    while half < target:
        left = np.empty_like(m)
        right = np.empty_like(m)
        if half < n:
            left[half:] = m[:-half]
            left[:half] = m[0]
            right[:-half] = m[half:]
            right[-half:] = m[-1]
        else:
            left[:] = m[0]
            right[:] = m[-1]
        m = np.minimum(left, right)
        half *= 2
    return m, half


def _cells(
    x: npt.NDArray[np.floating], y: npt.NDArray[np.floating], h: int, w: int
) -> npt.NDArray[np.intp]:
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    return (y[inside].astype(np.intp) * w + x[inside].astype(np.intp)).astype(np.intp)


class OccupancyMapper:
    """A log-odds occupancy grid in a fixed geometry (the patrol map).

    Args:
        geometry: shape, resolution and origin (map frame), normally the FreMEn grid's.
        config: inverse sensor model and thresholds.
    """

    def __init__(self, geometry: MapGeometry, config: OccupancyMapperConfig | None = None) -> None:
        self.geometry = geometry
        self.config = config or OccupancyMapperConfig()
        self._log_odds = np.zeros(geometry.height * geometry.width, dtype=np.float32)
        self._observed = np.zeros(geometry.height * geometry.width, dtype=bool)
        self.scans_inserted = 0

    def reset(self) -> None:
        """Forget everything (start of a new patrol)."""
        self._log_odds.fill(0.0)
        self._observed.fill(False)
        self.scans_inserted = 0

    @property
    def log_odds(self) -> npt.NDArray[np.float32]:
        """(H, W) log-odds of occupancy (a view; 0 where never observed)."""
        return self._log_odds.reshape(self.geometry.shape)

    @property
    def observed(self) -> npt.NDArray[np.bool_]:
        """(H, W) whether a cell has been observed at least once (a view)."""
        return self._observed.reshape(self.geometry.shape)

    def insert(self, scan: LaserScan, pose: Pose2 | FloatArray) -> int:
        """Integrate one scan taken with base_link at ``pose`` (map frame).

        Returns the number of distinct cells updated (0 for an unusable scan).
        """
        cells = trace_scan(scan, pose, self.geometry, self.config)
        if cells.free.size == 0 and cells.hit.size == 0:
            return 0
        cfg = self.config
        lo = self._log_odds
        # Read the endpoints first: a hit cell also crossed by another beam must get
        # only the hit update. Fancy assignment with repeated indices writes the same
        # value, so each cell is updated once per scan.
        hit_before = lo[cells.hit]
        lo[cells.free] = np.clip(
            lo[cells.free] + cfg.log_odds_miss, cfg.log_odds_min, cfg.log_odds_max
        )
        lo[cells.hit] = np.clip(hit_before + cfg.log_odds_hit, cfg.log_odds_min, cfg.log_odds_max)
        self._observed[cells.free] = True
        self._observed[cells.hit] = True
        self.scans_inserted += 1
        return int(cells.free.size + cells.hit.size)

    def probabilities(self) -> npt.NDArray[np.float32]:
        """(H, W) occupancy probability; NaN where never observed."""
        p = (1.0 / (1.0 + np.exp(-self._log_odds))).astype(np.float32)
        p[~self._observed] = np.nan
        return p.reshape(self.geometry.shape)

    def occupancy_grid(self, thresholded: bool = False) -> npt.NDArray[np.int8]:
        """The map as OccupancyGrid data, (H, W) int8.

        Args:
            thresholded: False → round(100 · p) for observed cells; True → 100 where
                p ≥ occupied_threshold, 0 where p ≤ free_threshold, −1 in between (the
                trinary form keeps the FreMEn grid sparse, because a cell that did not
                change reports the identical value every patrol).

        Never-observed cells are −1 in both forms.
        """
        lo = self._log_odds
        p = 1.0 / (1.0 + np.exp(-lo))
        if thresholded:
            out = np.full(lo.shape, -1, dtype=np.int8)
            out[p <= self.config.free_threshold] = 0
            out[p >= self.config.occupied_threshold] = 100
        else:
            out = np.rint(100.0 * p).astype(np.int8)
        out[~self._observed] = -1
        return out.reshape(self.geometry.shape)

    def occupied_mask(self, min_log_odds: float | None = None) -> npt.NDArray[np.bool_]:
        """(H, W) cells whose log-odds exceed ``min_log_odds`` (default: 0, p > 0.5)."""
        thr = 0.0 if min_log_odds is None else float(min_log_odds)
        return (self._log_odds > thr).reshape(self.geometry.shape) & self.observed


def probability_to_log_odds(p: float) -> float:
    """log(p / (1 − p)) for 0 < p < 1."""
    return math.log(p / (1.0 - p))
