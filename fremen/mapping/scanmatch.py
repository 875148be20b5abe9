"""Correlative scan-to-map matching and the bootstrap mapper (odometry + scan matching).

The matcher is the correlative scan matcher of Olson (ICRA 2009) in its brute-force
form (the same idea as Probabilistic Robotics §6.4's map matching with a smoothed map):
the map's obstacles are turned into a score field exp(−d²/2σ²) (d: distance to the
nearest occupied cell, via the capped exact EDT of :mod:`fremen.localisation.likelihood`),
and every candidate pose in a window around the prediction is scored by the sum of the
field at the scan's endpoints. All candidates × endpoints are evaluated as one array
operation per stage: a coarse stage on a one-cell / ``yaw_step_rad`` lattice, then a fine
stage at a quarter of those steps around the best coarse pose, with bilinear
interpolation of the field so that the result is not tied to the cell lattice.

The bootstrap mapper chains predictions from odometry, corrects each with the matcher
and inserts the scan at the corrected pose. It matches against a *local submap*, the
endpoints of the keyframe scans of the last ``submap_travel_m`` of travel at their
corrected poses, not against the whole map: without loop closure the whole map holds
the drift of earlier visits, and a scan matched against a place seen long ago jumps to
the old, drifted pose, which is exactly the error the relative metric of Kümmerle et al.
(2009) measures over short pose pairs. The drift itself still grows with the distance
travelled; that metric is insensitive to it.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from fremen.localisation.common import (
    FloatArray,
    LaserScan,
    MapGeometry,
    compose,
    evenly_thinned,
    relative,
    wrap_angle,
)
from fremen.localisation.likelihood import capped_squared_distance
from fremen.mapping.occupancy import OccupancyMapper, OccupancyMapperConfig


@dataclass(frozen=True)
class ScanMatchConfig:
    """The search window and the score field.

    Attributes:
        search_xy_m: half-width of the translation window around the prediction.
        search_yaw_rad: half-width of the rotation window.
        yaw_step_rad: rotation step of the coarse stage.
        sigma_m: width of the score field around obstacles.
        max_points: endpoints used (evenly thinned).
        min_points: fewer usable endpoints than this → no correction.
        min_map_cells: fewer occupied map cells near the scan than this → no correction.
        occupied_log_odds: map cells above this log-odds count as obstacles.
        fine_steps: the fine stage tries ±this many sub-steps of a quarter of the coarse
            steps on each axis (4: a full coarse step either way).
        prior_weight: every candidate's score is lowered by this × its squared offset
            from the prediction in units of the window (xy and yaw): 0 picks the best
            match anywhere in the window. Along a direction the map does not constrain
            (a straight corridor's axis) the scores are flat up to the raster's ripple,
            and without a prior the ripple would choose; a small weight keeps the
            prediction there and moves it only where the map says so.
        ambiguity_ratio: 0 turns the test off. Otherwise a match is refused (no
            correction) when a second peak of the translation scores, at least
            ``ambiguity_min_sep_m`` from the best and across a valley below
            ``ambiguity_valley`` × its own score, reaches this share of the best. New
            furniture along a wall the field does not hold (a cabinet row in front of a
            corridor wall) makes such a second peak: its front matches the wall behind it
            as well as the opposite wall matches itself, and picking either one puts half
            the scan a cabinet's depth off. A straight corridor's axis is a ridge, not
            two peaks, and keeps its correction.
        ambiguity_valley: see ``ambiguity_ratio``.
        ambiguity_min_sep_m: see ``ambiguity_ratio``.
    """

    search_xy_m: float = 0.25
    search_yaw_rad: float = math.radians(6.0)
    yaw_step_rad: float = math.radians(1.0)
    sigma_m: float = 0.1
    max_points: int = 360
    min_points: int = 20
    min_map_cells: int = 50
    occupied_log_odds: float = 0.5
    fine_steps: int = 4
    prior_weight: float = 0.0
    ambiguity_ratio: float = 0.0
    ambiguity_valley: float = 0.5
    ambiguity_min_sep_m: float = 0.1

    def __post_init__(self) -> None:
        if not (self.search_xy_m >= 0 and self.search_yaw_rad >= 0):
            raise ValueError("search windows must be >= 0")
        if self.fine_steps < 0 or not (self.prior_weight >= 0 and math.isfinite(self.prior_weight)):
            raise ValueError("fine_steps and prior_weight must be >= 0")
        if not (self.yaw_step_rad > 0 and self.sigma_m > 0):
            raise ValueError("yaw_step_rad and sigma_m must be > 0")
        if self.max_points < 1 or self.min_points < 1:
            raise ValueError("max_points and min_points must be >= 1")
        if not (0.0 <= self.ambiguity_ratio <= 1.0 and 0.0 <= self.ambiguity_valley <= 1.0
                and self.ambiguity_min_sep_m >= 0.0):
            raise ValueError("ambiguity_ratio and ambiguity_valley must be in [0, 1], "
                             "ambiguity_min_sep_m >= 0")


@dataclass(frozen=True, eq=False)
class MatchResult:
    """Outcome of one match.

    Attributes:
        pose: (3,) corrected base_link pose in the map frame (the prediction if not matched).
        score: mean field value at the endpoints, in [0, 1].
        matched: whether a correction was made.
        reason: why not, if not.
    """

    pose: FloatArray
    score: float
    matched: bool
    reason: str = ""


@functools.lru_cache(maxsize=64)
def _offset_grid(n: int, divisor: float) -> FloatArray:
    """(D, 2) offsets (k_x, k_y) / divisor for k in -n..n on both axes, x-major, read-only."""
    lin = np.arange(-n, n + 1, dtype=np.float64) / divisor
    out = np.stack(np.meshgrid(lin, lin, indexing="ij"), axis=-1).reshape(-1, 2)
    out.setflags(write=False)
    return out


def _within(lo: float, hi: float, a_min: float, a_max: float) -> bool:
    return lo <= a_min and a_max <= hi


def scan_points(scan: LaserScan, max_points: int) -> FloatArray:
    """(P, 2) endpoints of the returning beams in base_link, metres, evenly thinned."""
    if scan.size == 0 or not scan.usable():
        return np.zeros((0, 2))
    idx = np.flatnonzero(scan.hit_mask())
    if idx.size > max_points:
        idx = idx[evenly_thinned(idx.size, max_points)]
    r = scan.ranges_m[idx]
    a = scan.angles_rad()[idx] + scan.laser_pose[2]
    pts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    return pts + np.asarray(scan.laser_pose[:2], dtype=np.float64)


def _bilinear(fieldv: npt.NDArray[np.float32], x: FloatArray, y: FloatArray) -> FloatArray:
    h, w = fieldv.shape
    xs = x - 0.5
    ys = y - 0.5
    # The clip is a no-op when every point is inside (a crop holds its scan); x - 0.5 is
    # monotone in x, so the extremes of xs bound it.
    x_hi = w - 1.000001
    y_hi = h - 1.000001
    xc = xs if _within(0.0, x_hi, float(xs.min()), float(xs.max())) else np.clip(xs, 0.0, x_hi)
    yc = ys if _within(0.0, y_hi, float(ys.min()), float(ys.max())) else np.clip(ys, 0.0, y_hi)
    x0 = xc.astype(np.intp)
    y0 = yc.astype(np.intp)
    fx = xc - x0
    fy = yc - y0
    # xc < w - 1 and yc < h - 1, so the next column and row are always on the grid.
    flat = fieldv.reshape(-1)
    i00 = y0 * w
    i00 += x0
    i10 = i00 + w
    gx = 1 - fx
    top = flat[i00] * gx + flat[i00 + 1] * fx
    bot = flat[i10] * gx + flat[i10 + 1] * fx
    return np.asarray(top * (1 - fy) + bot * fy, dtype=np.float64)


#: A coordinate's fraction of a cell below this cannot round up to the next cell when
#: an integer offset is added (half a float64 ulp of a coordinate below 2^20 is 2^-33).
_FRACTION_BELOW_ONE = 1.0 - 2.0**-30


def _cell_indices(shape: tuple[int, int], px: FloatArray, py: FloatArray,
                  dxy: FloatArray) -> npt.NDArray[np.intp]:
    """Flat cell indices (T, D, P) of the points (px, py) (T, P) shifted by dxy (D, 2),
    grid cells, each coordinate truncated after clipping it to the grid."""
    h, w = shape
    dx, dy = dxy[:, 0], dxy[:, 1]
    # px + dx is monotone in both, so its extremes are those of px and dx: the clip is a
    # no-op when they lie inside, as they do when the crop holds the scan.
    inside = _within(0.0, w - 1, float(px.min()) + float(dx.min()),
                     float(px.max()) + float(dx.max())) and \
        _within(0.0, h - 1, float(py.min()) + float(dy.min()),
                float(py.max()) + float(dy.max()))
    if inside and bool(np.all(dxy == np.floor(dxy))):
        # For p >= 0 and an integer d, p + d rounds to floor(p) + d + 1 only when p's
        # fraction is within half an ulp of 1; below that, the cell of p + d is
        # floor(p)'s moved by d, and the (T, D, P) sums need not be formed.
        cx, cy = np.floor(px), np.floor(py)
        if float((px - cx).max()) < _FRACTION_BELOW_ONE and \
                float((py - cy).max()) < _FRACTION_BELOW_ONE:
            cell = cy.astype(np.intp) * w + cx.astype(np.intp)
            shift = dy.astype(np.intp) * w + dx.astype(np.intp)
            return cell[:, None, :] + shift[None, :, None]
    x = px[:, None, :] + dx[None, :, None]
    y = py[:, None, :] + dy[None, :, None]
    xi = (x if inside else np.clip(x, 0, w - 1)).astype(np.intp)
    yi = (y if inside else np.clip(y, 0, h - 1)).astype(np.intp)
    yi *= w
    yi += xi
    return yi


def _score(
    fieldv: npt.NDArray[np.float32],
    pts_cells: FloatArray,
    base: FloatArray,
    dxy: FloatArray,
    dyaw: FloatArray,
    bilinear: bool,
) -> FloatArray:
    """Scores (T, D) for yaw offsets dyaw (T,) × translations dxy (D, 2), grid cells."""
    yaw = base[2] + dyaw
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    px = c * pts_cells[None, :, 0] - s * pts_cells[None, :, 1] + base[0]
    py = s * pts_cells[None, :, 0] + c * pts_cells[None, :, 1] + base[1]
    if bilinear:
        x = px[:, None, :] + dxy[None, :, 0, None]
        y = py[:, None, :] + dxy[None, :, 1, None]
        v = _bilinear(fieldv, x, y)
    else:
        v = fieldv.reshape(-1)[_cell_indices(fieldv.shape, px, py, dxy)].astype(np.float64)
    return np.asarray(v.mean(axis=2), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class AnchorField:
    """A fixed map prepared once for matching many scans against it: the capped squared
    distance (cells²) from every cell to its nearest obstacle, for
    :func:`match_scan_to_field`. Build it with :func:`anchor_field`."""

    geometry: MapGeometry
    d2_cells: npt.NDArray[np.unsignedinteger]
    sigma_m: float
    occupied_cells: npt.NDArray[np.int64]  # (H + 1, W + 1) summed-area table of obstacles


def anchor_field(occupied: npt.ArrayLike, geometry: MapGeometry, sigma_m: float) -> AnchorField:
    """Prepare a fixed obstacle mask (H, W) for :func:`match_scan_to_field` with a score
    field of width ``sigma_m`` (the distances are kept to 3σ).

    Raises:
        ValueError: if the mask does not match the geometry.
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ.shape != geometry.shape:
        raise ValueError(f"anchor mask {occ.shape} does not match the geometry {geometry.shape}")
    reach = max(1, math.ceil(3 * sigma_m / geometry.resolution_m))
    sat = np.zeros((occ.shape[0] + 1, occ.shape[1] + 1), dtype=np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(occ, axis=0, dtype=np.int64), axis=1)
    return AnchorField(geometry, capped_squared_distance(occ, reach), sigma_m, sat)


def match_scan(
    occupied: npt.NDArray[np.bool_],
    geometry: MapGeometry,
    scan: LaserScan,
    predicted_pose: npt.ArrayLike,
    config: ScanMatchConfig | None = None,
) -> MatchResult:
    """Correct a predicted pose by matching the scan against a map's occupied cells.

    Args:
        occupied: (H, W) bool obstacle mask of the map.
        geometry: the map's geometry.
        scan: the scan (laser pose in base_link).
        predicted_pose: (x_m, y_m, yaw_rad) of base_link in the map frame.
        config: window and field parameters.

    Only a crop of the map around the scan is transformed, so the cost does not grow
    with the map.
    """
    cfg = config or ScanMatchConfig()
    return _match(cfg, geometry, scan, predicted_pose,
                  lambda r0, r1, c0, c1: _crop_d2(occupied, r0, r1, c0, c1, cfg, geometry))


def match_scan_to_field(
    anchor: AnchorField,
    scan: LaserScan,
    predicted_pose: npt.ArrayLike,
    config: ScanMatchConfig | None = None,
) -> MatchResult:
    """:func:`match_scan` against a map prepared once by :func:`anchor_field` (its
    ``sigma_m`` must be the config's): no distance transform per scan.

    Raises:
        ValueError: if the field was prepared for another ``sigma_m``.
    """
    cfg = config or ScanMatchConfig()
    if not math.isclose(anchor.sigma_m, cfg.sigma_m):
        raise ValueError(f"the anchor field has sigma_m {anchor.sigma_m}, the match {cfg.sigma_m}")

    def crop(r0: int, r1: int, c0: int, c1: int) -> npt.NDArray[np.unsignedinteger] | None:
        sat = anchor.occupied_cells
        n = int(sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0])
        return anchor.d2_cells[r0:r1, c0:c1] if n >= cfg.min_map_cells else None

    return _match(cfg, anchor.geometry, scan, predicted_pose, crop)


def _crop_d2(occupied: npt.NDArray[np.bool_], r0: int, r1: int, c0: int, c1: int,
             cfg: ScanMatchConfig, geometry: MapGeometry) -> npt.NDArray[np.unsignedinteger] | None:
    crop = occupied[r0:r1, c0:c1]
    if int(np.count_nonzero(crop)) < cfg.min_map_cells:
        return None
    return capped_squared_distance(crop, math.ceil(3 * cfg.sigma_m / geometry.resolution_m))


def _match(
    cfg: ScanMatchConfig,
    geometry: MapGeometry,
    scan: LaserScan,
    predicted_pose: npt.ArrayLike,
    crop_d2: Callable[[int, int, int, int], npt.NDArray[np.unsignedinteger] | None],
) -> MatchResult:
    """The search of :func:`match_scan`, on the squared distances ``crop_d2`` gives for a
    crop (rows r0:r1, columns c0:c1), or None when the crop holds too little map."""
    pred = np.asarray(predicted_pose, dtype=np.float64).reshape(-1)
    if pred.size != 3 or not np.all(np.isfinite(pred)):
        return MatchResult(np.full(3, np.nan), 0.0, False, "prediction not finite")
    pts = scan_points(scan, cfg.max_points)
    if pts.shape[0] < cfg.min_points:
        return MatchResult(pred, 0.0, False, "too few endpoints")
    res = geometry.resolution_m
    h, w = geometry.shape
    base = geometry.to_grid_frame(pred)
    pts_cells = pts / res
    # Crop: endpoints at the prediction, grown by the search window and the field's reach.
    c, s = math.cos(base[2]), math.sin(base[2])
    ex = c * pts_cells[:, 0] - s * pts_cells[:, 1] + base[0]
    ey = s * pts_cells[:, 0] + c * pts_cells[:, 1] + base[1]
    reach = math.ceil(3 * cfg.sigma_m / res)
    rmax = float(np.max(np.hypot(pts_cells[:, 0], pts_cells[:, 1])))
    margin = reach + math.ceil(cfg.search_xy_m / res) + math.ceil(rmax * cfg.search_yaw_rad) + 2
    c0 = max(0, int(math.floor(ex.min())) - margin)
    c1 = min(w, int(math.ceil(ex.max())) + margin)
    r0 = max(0, int(math.floor(ey.min())) - margin)
    r1 = min(h, int(math.ceil(ey.max())) + margin)
    if c1 - c0 < 2 or r1 - r0 < 2:
        return MatchResult(pred, 0.0, False, "scan outside the map")
    d2 = crop_d2(r0, r1, c0, c1)
    if d2 is None:
        return MatchResult(pred, 0.0, False, "too little map near the scan")
    fieldv = np.exp(-d2.astype(np.float32) * np.float32(res * res / (2 * cfg.sigma_m**2))).astype(
        np.float32
    )
    local = base - np.array([c0, r0, 0.0])
    n_xy = math.ceil(cfg.search_xy_m / res)
    lin = np.arange(-n_xy, n_xy + 1, dtype=np.float64)
    dxy = _offset_grid(n_xy, 1.0)
    n_yaw = math.ceil(cfg.search_yaw_rad / cfg.yaw_step_rad)
    dyaw = np.arange(-n_yaw, n_yaw + 1, dtype=np.float64) * cfg.yaw_step_rad
    sc = _score(fieldv, pts_cells, local, dxy, dyaw, bilinear=False)
    if cfg.ambiguity_ratio > 0.0 and _ambiguous(
        sc.max(axis=0).reshape(lin.size, lin.size), cfg, res
    ):
        return MatchResult(pred, float(sc.max()), False, "ambiguous: two separate peaks")
    sc -= _prior(cfg, res, dxy, dyaw)
    ti, di = np.unravel_index(int(np.argmax(sc)), sc.shape)
    off = np.array([dxy[di, 0], dxy[di, 1], dyaw[ti]])
    fine = np.arange(-cfg.fine_steps, cfg.fine_steps + 1, dtype=np.float64) / 4.0
    fxy = _offset_grid(cfg.fine_steps, 4.0)
    fyaw = fine * cfg.yaw_step_rad
    sc2 = _score(fieldv, pts_cells, local + off, fxy, fyaw, bilinear=True)
    score = sc2.copy()
    sc2 -= _prior(cfg, res, fxy + off[:2], fyaw + off[2])
    ti, di = np.unravel_index(int(np.argmax(sc2)), sc2.shape)
    best = local + off + np.array([fxy[di, 0], fxy[di, 1], fyaw[ti]])
    # Back from crop cells to the map frame.
    g = best + np.array([c0, r0, 0.0])
    ox, oy, oyaw = geometry.origin
    gx, gy = g[0] * res, g[1] * res
    co, so = math.cos(oyaw), math.sin(oyaw)
    pose = np.array(
        [ox + co * gx - so * gy, oy + so * gx + co * gy, float(wrap_angle(g[2] + oyaw))]
    )
    return MatchResult(pose, float(score[ti, di]), True)


def _ambiguous(surface: FloatArray, cfg: ScanMatchConfig, res: float) -> bool:
    """Whether the (N, N) translation scores (best over yaw) have a second peak: a local
    maximum ``ambiguity_min_sep_m`` or more from the best, scoring at least
    ``ambiguity_ratio`` × the best, with the scores along the straight line between
    the two dipping below ``ambiguity_valley`` × its own."""
    best_i, best_j = np.unravel_index(int(np.argmax(surface)), surface.shape)
    top = float(surface[best_i, best_j])
    if top <= 0.0:
        return False
    peaks = surface == ndimage.maximum_filter(surface, size=3, mode="constant", cval=-np.inf)
    ii, jj = np.nonzero(peaks & (surface >= cfg.ambiguity_ratio * top))
    far = np.hypot(ii - best_i, jj - best_j) * res >= cfg.ambiguity_min_sep_m - 1e-9
    for i, j in zip(ii[far], jj[far], strict=True):
        n = int(max(abs(i - best_i), abs(j - best_j))) + 1
        li = np.rint(np.linspace(best_i, i, n)).astype(np.intp)
        lj = np.rint(np.linspace(best_j, j, n)).astype(np.intp)
        if float(surface[li, lj].min()) < cfg.ambiguity_valley * float(surface[i, j]):
            return True
    return False


def _prior(cfg: ScanMatchConfig, res: float, dxy: FloatArray, dyaw: FloatArray) -> FloatArray:
    """(T, D) penalty of offsets dyaw (T,) × dxy (D, 2, cells) from the prediction."""
    if cfg.prior_weight == 0.0:
        return np.zeros((dyaw.size, dxy.shape[0]))
    sxy = max(cfg.search_xy_m / res, 1.0)
    syaw = max(cfg.search_yaw_rad, cfg.yaw_step_rad)
    r2 = (dxy[:, 0] ** 2 + dxy[:, 1] ** 2) / sxy**2
    return cfg.prior_weight * (r2[None, :] + (dyaw**2 / syaw**2)[:, None])


@dataclass(frozen=True)
class BootstrapConfig:
    """The bootstrap mapper.

    Attributes:
        mapper: the occupancy model.
        match: the scan matcher.
        min_score: a match scoring below this is not trusted (the odometry prediction
            is kept).
        submap_travel_m: match against the keyframes of this much travel (odometry
            path length) before the scan; None: against the whole map built so far.
        keyframe_d_m, keyframe_a_rad: a scan joins the submap when the robot has moved
            this far or turned this much since the last keyframe (so that the submap's
            size does not grow with the scan rate).
    """

    mapper: OccupancyMapperConfig = field(default_factory=OccupancyMapperConfig)
    match: ScanMatchConfig = field(default_factory=ScanMatchConfig)
    min_score: float = 0.2
    submap_travel_m: float | None = 20.0
    keyframe_d_m: float = 0.2
    keyframe_a_rad: float = math.radians(10.0)

    def __post_init__(self) -> None:
        if self.submap_travel_m is not None and not self.submap_travel_m > 0:
            raise ValueError("submap_travel_m must be > 0 (or None)")
        if self.keyframe_d_m < 0 or self.keyframe_a_rad < 0:
            raise ValueError("keyframe_d_m and keyframe_a_rad must be >= 0")


class BootstrapMapper:
    """First-map SLAM: odometry prediction + scan-to-map correction, then insertion.

    Args:
        geometry: the grid to build (choose it large enough for the run).
        config: mapper and matcher parameters.
        initial_pose: base_link pose of the first scan in the map frame.
    """

    def __init__(
        self,
        geometry: MapGeometry,
        config: BootstrapConfig | None = None,
        initial_pose: npt.ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        self.config = config or BootstrapConfig()
        self.mapper = OccupancyMapper(geometry, self.config.mapper)
        self._pose = np.asarray(initial_pose, dtype=np.float64).reshape(3).copy()
        self._odom: FloatArray | None = None
        self.matched = 0
        self.unmatched = 0
        self._travel_m = 0.0
        # Keyframes: (travel at the keyframe, its endpoints in the map frame (P, 2)).
        self._keys: deque[tuple[float, FloatArray]] = deque()
        self._key_odom: FloatArray | None = None

    @property
    def pose(self) -> FloatArray:
        """Current base_link pose estimate in the map frame."""
        return self._pose.copy()

    def add(self, odom_pose: npt.ArrayLike, scan: LaserScan) -> FloatArray:
        """Process one (odometry, scan) pair; returns the corrected pose (map frame)."""
        odom = np.asarray(odom_pose, dtype=np.float64).reshape(-1)
        if odom.size != 3 or not np.all(np.isfinite(odom)):
            return self.pose
        if self._odom is None:
            self._odom = odom.copy()
            self.mapper.insert(scan, self._pose)
            self._keyframe(odom, scan)
            return self.pose
        step = relative(self._odom, odom)
        self._travel_m += math.hypot(step[0], step[1])
        predicted = compose(self._pose, step)
        self._odom = odom.copy()
        if self.config.submap_travel_m is None:
            occ = self.mapper.occupied_mask(self.config.match.occupied_log_odds)
            geometry = self.mapper.geometry
        else:
            occ, geometry = self._submap(scan, predicted)
        result = match_scan(occ, geometry, scan, predicted, self.config.match)
        if result.matched and result.score >= self.config.min_score:
            self._pose = result.pose
            self.matched += 1
        else:
            self._pose = predicted
            self.unmatched += 1
        self.mapper.insert(scan, self._pose)
        self._keyframe(odom, scan)
        return self.pose

    def _keyframe(self, odom: FloatArray, scan: LaserScan) -> None:
        cfg = self.config
        if cfg.submap_travel_m is None:
            return
        if self._key_odom is not None:
            d = relative(self._key_odom, odom)
            if math.hypot(d[0], d[1]) < cfg.keyframe_d_m and abs(d[2]) < cfg.keyframe_a_rad:
                return
        self._key_odom = odom.copy()
        pts = scan_points(scan, cfg.match.max_points)
        c, s = math.cos(self._pose[2]), math.sin(self._pose[2])
        world = np.stack([self._pose[0] + c * pts[:, 0] - s * pts[:, 1],
                          self._pose[1] + s * pts[:, 0] + c * pts[:, 1]], axis=1)
        self._keys.append((self._travel_m, world))
        while self._keys and self._travel_m - self._keys[0][0] > cfg.submap_travel_m:
            self._keys.popleft()

    def _submap(self, scan: LaserScan,
                predicted: FloatArray) -> tuple[npt.NDArray[np.bool_], MapGeometry]:
        """The keyframes' endpoints as an obstacle mask around them and the prediction."""
        res = self.mapper.geometry.resolution_m
        pts = np.concatenate([w for _, w in self._keys]) if self._keys else np.zeros((0, 2))
        reach = float(np.max(np.hypot(*scan_points(scan, self.config.match.max_points).T),
                             initial=0.0))
        margin = self.config.match.search_xy_m + 3 * self.config.match.sigma_m + 1.0
        lo = np.minimum(pts.min(axis=0, initial=np.inf), predicted[:2] - reach) - margin
        hi = np.maximum(pts.max(axis=0, initial=-np.inf), predicted[:2] + reach) + margin
        # On the global grid's lattice, so that the submap's cells are the map's.
        ox, oy = self.mapper.geometry.origin[:2]
        x0 = ox + math.floor((lo[0] - ox) / res) * res
        y0 = oy + math.floor((lo[1] - oy) / res) * res
        w = max(2, math.ceil((hi[0] - x0) / res))
        h = max(2, math.ceil((hi[1] - y0) / res))
        geometry = MapGeometry((h, w), res, (x0, y0, 0.0))
        occ = np.zeros((h, w), dtype=bool)
        col = np.floor((pts[:, 0] - x0) / res).astype(np.intp)
        row = np.floor((pts[:, 1] - y0) / res).astype(np.intp)
        occ[row, col] = True
        return occ, geometry


def align_to_map(
    mapper: OccupancyMapper,
    scan: LaserScan,
    pose: npt.ArrayLike,
    config: ScanMatchConfig | None = None,
) -> MatchResult:
    """Patrol mode's optional local alignment: correct small pose noise against the map so far.

    Use a small window (the localiser's pose is already good), e.g.
    ``ScanMatchConfig(search_xy_m=0.1, search_yaw_rad=math.radians(2))``; insert the scan
    at ``result.pose`` if ``result.matched``.
    """
    cfg = config or ScanMatchConfig(search_xy_m=0.1, search_yaw_rad=math.radians(2.0))
    occ = mapper.occupied_mask(cfg.occupied_log_odds)
    return match_scan(occ, mapper.geometry, scan, pose, cfg)
