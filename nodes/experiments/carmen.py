"""``fremen-nav experiment carmen``: localisation and bootstrap mapping on a real log.

Input: any CARMEN log whose laser messages carry corrected poses (e.g. the ACES
building's ``aces-corrected.log.gz``). The corrected poses are the reference; wheel
odometry is synthesised from their increments (:func:`synthesise_odometry`) at each of
the :data:`NOISE_LEVELS`. The localiser runs in-process through the node's own core,
:class:`fremen.localisation.localiser.Localiser`, with the filter settings the stack
ships (:func:`fremen.localisation.localiser.default_mcl`): its motion noise is that prior,
not fitted to the synthetic odometry.

1. **Localisation on a map built elsewhere**, two ways:

   * *even / odd*: the map is built from the even-indexed scans at their corrected poses
     and the localiser runs on the odd-indexed ones;
   * *first traversal / revisits*: the map is built from the scans of the first visit
     to each place; the localiser runs over the whole log and is scored on the
     revisits only (a scan within ``revisit_radius_m`` of an earlier one that lies more
     than ``revisit_travel_m`` of travel back), where the map was made earlier.

   A scored pose is *within coverage* when at least ``coverage_share`` of its scan's
   endpoints (at the corrected pose) lie within ``coverage_dist_m`` of a map obstacle;
   the RMSE is reported within coverage, with the share outside it.
2. **Global localisation**: on the even map, ``global_starts`` starts spread along the
   odd scans, each from particles over all free space; the share whose estimate is
   within ``global_tolerance_m`` of the reference after ``global_updates`` corrections.
3. **Bootstrap mapper** (:class:`fremen.mapping.scanmatch.BootstrapMapper`: odometry and
   scan matching, no loop closure) on the same synthetic odometry: the mean relative
   translational and rotational error of pose pairs about 1 m apart (Kümmerle et al.
   2009, "On measuring the accuracy of SLAM algorithms") beside the odometry's own.
   Their reference is a hand-verified relations file; ours is the corrected log, so
   their published figures (gmapping on ACES: 0.060 ± 0.049 m) are context, not a
   like-for-like comparison.

Odometry noise model. For the increment (δx, δy, δθ) between consecutive corrected
poses in the robot's frame, with d = √(δx² + δy²): the translation is scaled by
(1 + ε_t), ε_t ~ N(0, σ_t²); the rotation gets ε_r ~ N(0, (σ_rd · d)² + (σ_rr · δθ)²).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from fremen.carmen import LaserRecord, read_log
from fremen.localisation.common import (
    FloatArray,
    LaserScan,
    MapGeometry,
    compose,
    relative,
    wrap_angle,
)
from fremen.localisation.localiser import Localiser, LocaliserConfig, default_mcl
from fremen.localisation.stamped import OdomSample
from fremen.mapping.occupancy import OccupancyMapper, OccupancyMapperConfig
from fremen.mapping.scanmatch import BootstrapConfig, BootstrapMapper, ScanMatchConfig
from nodes.harness import Figure, Panel, Progress, Series, format_table, write_json, write_plot

#: Kümmerle et al. 2009, Table I: gmapping on ACES, mean relative translational error
#: against their relations file (context only, see the module notes).
GMAPPING_ACES_REL_TRANS_M = 0.060
#: The README's localisation target (position RMSE).
LOCALISATION_TARGET_M = 0.08
REVISITS = "first traversal / revisits"
EVEN_ODD = "even / odd"


@dataclass(frozen=True)
class OdometryNoise:
    """1σ noise of synthetic odometry: share of translation, rad per metre, share of rotation."""

    name: str
    trans: float
    rot_per_m_rad: float
    rot: float


NOISE_LEVELS: tuple[OdometryNoise, ...] = (
    OdometryNoise("5 %", 0.05, math.radians(2.0), 0.02),
    OdometryNoise("10 %", 0.10, math.radians(4.0), 0.04),
)


@dataclass(frozen=True)
class CarmenProtocol:
    """The experiment's settings (see the module notes for their roles).

    Attributes:
        quick: for CI: the revisit split only, four global-localisation starts and
            the bootstrap mapper at the first noise level only.
        seed: seeds the odometry noise and the filters.
        resolution_m: map cell size.
        max_range_m: range_max of scans whose message carries none (CARMEN FLASER);
            readings ≥ it are no-returns.
        map_range_m: endpoints beyond this do not build maps (far 1° beams smear walls).
        initial_offset, initial_std: the tracking runs start this far off the reference
            (dx_m, dy_m, dyaw_rad) with this particle spread.
        burn_in_scans: scans left out of a tracking run's score while it converges.
    """

    quick: bool = False
    seed: int = 0
    resolution_m: float = 0.05
    max_range_m: float = 50.0
    map_range_m: float = 30.0
    initial_offset: tuple[float, float, float] = (0.3, -0.2, math.radians(5.0))
    initial_std: tuple[float, float, float] = (0.3, 0.3, math.radians(10.0))
    burn_in_scans: int = 5
    coverage_share: float = 0.5
    coverage_dist_m: float = 0.2
    revisit_radius_m: float = 1.5
    revisit_travel_m: float = 10.0
    global_starts: int = 10
    global_updates: int = 30
    global_tolerance_m: float = 0.5
    noise_levels: tuple[OdometryNoise, ...] = NOISE_LEVELS
    bootstrap_match: ScanMatchConfig = field(default_factory=lambda: ScanMatchConfig(
        search_xy_m=0.3, search_yaw_rad=math.radians(8.0), sigma_m=0.08))

    def starts(self) -> int:
        return min(self.global_starts, 4) if self.quick else self.global_starts


# ---------------------------------------------------------------------- pure parts
def synthesise_odometry(
    poses: FloatArray,
    rng: np.random.Generator,
    trans_noise: float = 0.05,
    rot_per_m_rad: float = math.radians(2.0),
    rot_noise: float = 0.02,
) -> FloatArray:
    """Noisy odom-frame poses (N, 3) from reference poses (N, 3); see the module notes."""
    n = poses.shape[0]
    out = np.zeros((n, 3))
    if n == 0:
        return out
    inc = relative(poses[:-1], poses[1:])
    d = np.hypot(inc[:, 0], inc[:, 1])
    scale = 1.0 + trans_noise * rng.standard_normal(n - 1)
    sd_rot = np.sqrt((rot_per_m_rad * d) ** 2 + (rot_noise * inc[:, 2]) ** 2)
    noisy = np.stack(
        [inc[:, 0] * scale, inc[:, 1] * scale, inc[:, 2] + sd_rot * rng.standard_normal(n - 1)],
        axis=1,
    )
    for i in range(1, n):
        # Chaining is inherently sequential (each increment is in the previous frame).
        out[i] = compose(out[i - 1], noisy[i - 1])
    return out


def relative_errors(
    estimate: FloatArray, reference: FloatArray, spacing_m: float = 1.0
) -> tuple[FloatArray, FloatArray]:
    """Translational (m) and rotational (rad) errors of relations ~``spacing_m`` apart.

    For each pose i, j is the first later pose at least ``spacing_m`` further along the
    reference path; the error compares δ = p_i⁻¹ ⊕ p_j of the estimate and the reference.
    """
    steps = np.hypot(*np.diff(reference[:, :2], axis=0).T)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    j = np.searchsorted(along, along + spacing_m, side="left")
    ok = j < reference.shape[0]
    i = np.flatnonzero(ok)
    j = j[ok]
    de = relative(estimate[i], estimate[j])
    dr = relative(reference[i], reference[j])
    err = relative(dr, de)
    return np.hypot(err[:, 0], err[:, 1]), np.abs(wrap_angle(err[:, 2]))


def first_traversal(poses: FloatArray, radius_m: float, travel_m: float) -> np.ndarray:
    """Bool (N,): True for scans of a place's first visit, False for revisits.

    Scan i revisits a place when some earlier scan lies within ``radius_m`` of it and
    more than ``travel_m`` of path back (so consecutive scans are not revisits).
    """
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    tree = cKDTree(poses[:, :2])
    first = np.ones(poses.shape[0], dtype=bool)
    for i, near in enumerate(tree.query_ball_point(poses[:, :2], radius_m)):
        earlier = np.asarray(near, dtype=np.intp)
        earlier = earlier[earlier < i]
        if earlier.size and np.any(along[i] - along[earlier] > travel_m):
            first[i] = False
    return first


# ---------------------------------------------------------------------- the log
@dataclass(frozen=True, eq=False)
class LogData:
    """The log's scans with corrected poses: stamps (N,), reference (N, 3), scans."""

    path: str
    times_s: FloatArray
    reference: FloatArray
    scans: list[LaserScan]
    map_scans: list[LaserScan]
    geometry: MapGeometry
    skipped_lines: int


def _scan_of(rec: LaserRecord, max_range_m: float) -> LaserScan:
    rmax = rec.max_range_m if rec.max_range_m is not None else max_range_m
    return LaserScan(np.asarray(rec.ranges_m, dtype=np.float64), rec.angle_min_rad,
                     rec.angle_increment_rad, 0.0, rmax)


def _geometry_around(poses: FloatArray, scans: list[LaserScan], resolution_m: float,
                     margin_m: float) -> MapGeometry:
    xs, ys = [poses[:, 0]], [poses[:, 1]]
    for p, s in zip(poses, scans, strict=True):
        m = s.hit_mask()
        a = p[2] + s.angles_rad()[m]
        xs.append(p[0] + s.ranges_m[m] * np.cos(a))
        ys.append(p[1] + s.ranges_m[m] * np.sin(a))
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    x0, y0 = float(x.min()) - margin_m, float(y.min()) - margin_m
    w = math.ceil((float(x.max()) + margin_m - x0) / resolution_m)
    h = math.ceil((float(y.max()) + margin_m - y0) / resolution_m)
    return MapGeometry((h, w), resolution_m, (x0, y0, 0.0))


def load_log(path: str | os.PathLike[str], protocol: CarmenProtocol) -> LogData:
    log = read_log(path)
    lasers = [r for r in log.lasers if r.laser_pose is not None]
    if len(lasers) < 3:
        raise ValueError(f"{path}: need at least 3 laser messages with poses, found {len(lasers)}")
    lasers.sort(key=lambda r: r.timestamp_s)
    reference = np.array([r.laser_pose for r in lasers], dtype=np.float64)
    scans = [_scan_of(r, protocol.max_range_m) for r in lasers]
    mr = protocol.map_range_m
    map_scans = [LaserScan(np.where(s.ranges_m > mr, np.inf, s.ranges_m), s.angle_min_rad,
                           s.angle_increment_rad, s.range_min_m, min(s.range_max_m, mr + 1e-6))
                 for s in scans]
    return LogData(str(path), np.array([r.timestamp_s for r in lasers]), reference, scans,
                   map_scans, _geometry_around(reference, map_scans, protocol.resolution_m, 2.0),
                   log.stats.n_skipped)


def _mapper_config(protocol: CarmenProtocol) -> OccupancyMapperConfig:
    return OccupancyMapperConfig(no_return_clear_m=min(20.0, protocol.map_range_m))


def build_map(data: LogData, indices: np.ndarray, protocol: CarmenProtocol) -> np.ndarray:
    """The thresholded occupancy grid (0/100/−1) of the given scans at their corrected poses."""
    mapper = OccupancyMapper(data.geometry, _mapper_config(protocol))
    for i in indices:
        mapper.insert(data.map_scans[i], data.reference[i])
    return mapper.occupancy_grid(thresholded=True)


# ---------------------------------------------------------------------- localisation
def _localiser(cells: np.ndarray, geometry: MapGeometry, rng: np.random.Generator,
               initial: FloatArray | None, protocol: CarmenProtocol
               ) -> tuple[Localiser, np.ndarray]:
    cfg = LocaliserConfig(
        initial_pose=None if initial is None else (float(initial[0]), float(initial[1]),
                                                   float(initial[2])),
        initial_std=protocol.initial_std, global_localisation=initial is None,
        pose_period_s=-1.0, particles_period_s=-1.0, mcl=default_mcl())
    loc = Localiser(cfg, rng)
    prepared = loc.prepare_map(cells, geometry)
    loc.on_map(prepared)
    assert prepared.field is not None
    return loc, prepared.field.distance_m()


def run_localiser(data: LogData, loc: Localiser, odom: FloatArray, indices: np.ndarray,
                  withheld: np.ndarray | None = None) -> FloatArray:
    """Feed the scans ``indices`` in order with their odometry; the estimate after each.

    A scan marked ``withheld`` reaches the localiser without returns: the filter moves
    by its odometry but is not corrected (as with a laser that saw nothing).
    """
    est = np.full((indices.size, 3), np.nan)
    for k, i in enumerate(indices):
        t = float(data.times_s[i])
        scan = data.scans[i]
        if withheld is not None and withheld[k]:
            scan = LaserScan(np.full(scan.size, np.inf), scan.angle_min_rad,
                             scan.angle_increment_rad, scan.range_min_m, scan.range_max_m)
        loc.on_odom(OdomSample(t, odom[i], 0.0, 0.0))
        out = loc.on_scan(scan, t)
        if out.pose is not None:
            est[k] = out.pose.pose
    return est


def covered(data: LogData, distance_m: np.ndarray, indices: np.ndarray,
            protocol: CarmenProtocol) -> np.ndarray:
    """Bool per index: enough of the scan's endpoints (at the reference) near map obstacles."""
    geo = data.geometry
    h, w = geo.shape
    out = np.zeros(indices.size, dtype=bool)
    for k, i in enumerate(indices):
        s = data.map_scans[i]
        m = s.hit_mask()
        if not m.any():
            continue
        p = data.reference[i]
        a = p[2] + s.angles_rad()[m]
        x = p[0] + s.ranges_m[m] * np.cos(a)
        y = p[1] + s.ranges_m[m] * np.sin(a)
        g = geo.to_grid_frame(np.stack([x, y, np.zeros_like(x)], axis=1))
        col = np.floor(g[:, 0]).astype(np.intp)
        row = np.floor(g[:, 1]).astype(np.intp)
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        near = np.zeros(col.size, dtype=bool)
        near[inside] = distance_m[row[inside], col[inside]] <= protocol.coverage_dist_m
        out[k] = near.mean() >= protocol.coverage_share
    return out


@dataclass(frozen=True)
class TrackingResult:
    split: str
    noise: str
    scored: int
    outside_share: float
    rmse_in_m: float
    rmse_in_yaw_deg: float
    rmse_all_m: float
    errors_m: FloatArray  # per scored scan, NaN where no estimate
    covered: np.ndarray


def _track(data: LogData, cells: np.ndarray, odom: FloatArray, score_mask: np.ndarray,
           split: str, noise: str, rng: np.random.Generator, protocol: CarmenProtocol,
           withheld: np.ndarray | None = None) -> TrackingResult:
    """Track over every scan from a perturbed start; score the scans of ``score_mask``."""
    run_idx = np.arange(data.reference.shape[0])
    start = compose(data.reference[0], np.asarray(protocol.initial_offset))
    loc, dist = _localiser(cells, data.geometry, rng, start, protocol)
    est = run_localiser(data, loc, odom, run_idx, withheld)
    score_mask = score_mask.copy()
    score_mask[: protocol.burn_in_scans] = False
    idx = run_idx[score_mask]
    e = est[score_mask]
    ref = data.reference[idx]
    dpos = np.hypot(*(e[:, :2] - ref[:, :2]).T)
    dyaw = np.abs(wrap_angle(e[:, 2] - ref[:, 2]))
    cov = covered(data, dist, idx, protocol)

    def rmse(v: np.ndarray) -> float:
        return float(np.sqrt(np.nanmean(v**2))) if v.size and np.isfinite(v).any() else math.nan

    return TrackingResult(split, noise, int(idx.size),
                          float(1.0 - cov.mean()) if cov.size else math.nan,
                          rmse(dpos[cov]), math.degrees(rmse(dyaw[cov])), rmse(dpos), dpos, cov)


def _global(data: LogData, cells: np.ndarray, odom: FloatArray, protocol: CarmenProtocol,
            bar: Progress) -> list[float]:
    """Final position error of each global-localisation start (inf if no estimate).

    The map is the even scans'; the runs correct on the odd scans only (the even ones
    withheld), ``global_updates`` of them per start.
    """
    n_scans = data.reference.shape[0]
    n = protocol.starts()
    length = 2 * protocol.global_updates
    span = max(1, n_scans - length)
    errors = []
    for k in range(n):
        first = 2 * ((k * span) // (2 * n)) + 1  # an odd scan: the first correction
        run = np.arange(first, min(first + length, n_scans))
        loc, _ = _localiser(cells, data.geometry, np.random.default_rng([protocol.seed, 7, k]),
                            None, protocol)
        est = run_localiser(data, loc, odom, run, withheld=run % 2 == 0)
        done = np.flatnonzero(np.all(np.isfinite(est), axis=1))
        errors.append(float(np.hypot(*(est[done[-1], :2] - data.reference[run[done[-1]], :2])))
                      if done.size else math.inf)
        bar.step(note=f"global start {k + 1}")
    return errors


def _bootstrap(data: LogData, odom: FloatArray, protocol: CarmenProtocol) -> tuple[FloatArray, int]:
    geo = data.geometry
    res = geo.resolution_m
    span = geo.shape[0] * res, geo.shape[1] * res
    pad = 0.5 * max(span)
    # The bootstrap mapper must not know the extent; give it a generous box.
    bgeo = MapGeometry((math.ceil((span[0] + 2 * pad) / res), math.ceil((span[1] + 2 * pad) / res)),
                       res, (geo.origin[0] - pad, geo.origin[1] - pad, 0.0))
    boot = BootstrapMapper(bgeo, BootstrapConfig(mapper=_mapper_config(protocol),
                                                 match=protocol.bootstrap_match),
                           initial_pose=data.reference[0])
    poses = np.array([boot.add(o, s) for o, s in zip(odom, data.map_scans, strict=True)])
    return poses, boot.matched


# ---------------------------------------------------------------------- the experiment
@dataclass
class CarmenReport:
    log: str
    scans: int
    seed: int
    quick: bool
    figures: list[Figure]
    tracking: list[TrackingResult]
    global_errors_m: list[float]
    trajectories: dict[str, FloatArray]
    timings_s: dict[str, float]
    notes: list[str]
    runtime_s: float = 0.0


def run_carmen_experiment(log_path: str | os.PathLike[str],
                          protocol: CarmenProtocol | None = None) -> CarmenReport:
    """Run the experiment (see the module notes) on a CARMEN log with corrected poses."""
    proto = protocol or CarmenProtocol()
    t0 = time.perf_counter()
    data = load_log(log_path, proto)
    n = data.reference.shape[0]
    timings: dict[str, float] = {"read": time.perf_counter() - t0}
    levels = proto.noise_levels
    idx = np.arange(n)
    even = idx[0::2]
    first = first_traversal(data.reference, proto.revisit_radius_m, proto.revisit_travel_m)
    t = time.perf_counter()
    even_map = build_map(data, even, proto)
    first_map = build_map(data, idx[first], proto)
    timings["maps"] = time.perf_counter() - t

    figures: list[Figure] = []
    tracking: list[TrackingResult] = []
    trajectories: dict[str, FloatArray] = {"reference": data.reference}
    boot_levels = levels[:1] if proto.quick else levels
    steps = len(levels) * (1 if proto.quick else 2) + len(boot_levels) + proto.starts()
    with Progress(steps, f"carmen: {os.path.basename(str(log_path))}") as bar:
        odoms = [synthesise_odometry(data.reference, np.random.default_rng([proto.seed, li]),
                                     lv.trans, lv.rot_per_m_rad, lv.rot)
                 for li, lv in enumerate(levels)]
        t = time.perf_counter()
        is_odd = idx % 2 == 1
        for li, (lv, odom) in enumerate(zip(levels, odoms, strict=True)):
            tracking.append(_track(data, first_map, odom, ~first, REVISITS, lv.name,
                                   np.random.default_rng([proto.seed, li, 2]), proto))
            bar.step(note=f"revisits, noise {lv.name}")
            if proto.quick:
                continue
            tracking.append(_track(data, even_map, odom, is_odd, EVEN_ODD, lv.name,
                                   np.random.default_rng([proto.seed, li, 1]), proto,
                                   withheld=~is_odd))
            bar.step(note=f"even/odd, noise {lv.name}")
        timings["localise"] = time.perf_counter() - t
        for tr in tracking:
            head = f"localisation, {tr.split}, odometry noise {tr.noise}"
            # Even / odd corrects only every other scan (about 2 m apart on ACES), which
            # the live localiser, correcting every 0.1 m, never does: no target there.
            target = f"<= {LOCALISATION_TARGET_M}" if tr.split == REVISITS else "-"
            figures += [
                Figure(f"{head}: position RMSE within coverage", tr.rmse_in_m, "m", target),
                Figure(f"{head}: heading RMSE within coverage", tr.rmse_in_yaw_deg, "deg", "-"),
                Figure(f"{head}: share of scored scans outside coverage", tr.outside_share,
                       "share", "-"),
                Figure(f"{head}: position RMSE, all scored scans", tr.rmse_all_m, "m", "-"),
                Figure(f"{head}: scored scans", float(tr.scored), "scans", "-"),
            ]

        t = time.perf_counter()
        gerr = _global(data, even_map, odoms[0], proto, bar)
        timings["global"] = time.perf_counter() - t
        ok = float(np.mean(np.asarray(gerr) <= proto.global_tolerance_m))
        figures.append(Figure(
            f"global localisation (noise {levels[0].name}): starts within "
            f"{proto.global_tolerance_m} m after {proto.global_updates} updates",
            ok, "share", ">= 0.8"))
        figures.append(Figure("global localisation: starts", float(len(gerr)), "starts", "-"))

        t = time.perf_counter()
        for lv, odom in zip(boot_levels, odoms[: len(boot_levels)], strict=True):
            bpos, matched = _bootstrap(data, odom, proto)
            trajectories[f"bootstrap, noise {lv.name}"] = bpos
            trajectories[f"odometry, noise {lv.name}"] = compose(data.reference[0], odom)
            bt, br = relative_errors(bpos, data.reference)
            ot, orr = relative_errors(compose(data.reference[0], odom), data.reference)
            head = f"noise {lv.name}"
            figures += [
                Figure(f"bootstrap mapper, {head}: relative translational error (1 m)",
                       float(bt.mean()), "m", f"<= {float(ot.mean()):.4f}"),
                Figure(f"odometry, {head}: relative translational error (1 m)",
                       float(ot.mean()), "m", "-"),
                Figure(f"bootstrap / odometry translational error, {head}",
                       float(bt.mean() / ot.mean()), "ratio", "<= 1.0"),
                Figure(f"bootstrap mapper, {head}: relative rotational error (1 m)",
                       float(np.degrees(br.mean())), "deg", "-"),
                Figure(f"odometry, {head}: relative rotational error (1 m)",
                       float(np.degrees(orr.mean())), "deg", "-"),
                Figure(f"bootstrap mapper, {head}: scans matched", float(matched), "scans",
                       f">= {0.9 * (n - 1):.0f}"),
            ]
            bar.step(note=f"bootstrap, noise {lv.name}")
        timings["bootstrap"] = time.perf_counter() - t

    notes = [
        "Reference: the log's corrected poses, not Kümmerle et al.'s relations file; "
        f"their gmapping figure on ACES, {GMAPPING_ACES_REL_TRANS_M} m, is context only.",
        "The localiser's filter is default_mcl() (its shipped motion-noise prior); "
        "it is not fitted to the synthetic odometry.",
        f"First traversal: {int(first.sum())} of {n} scans build the map; "
        f"{int((~first).sum())} revisits are scored.",
        f"Tracking runs start {proto.initial_offset[0]:.2f} m / {proto.initial_offset[1]:.2f} m / "
        f"{math.degrees(proto.initial_offset[2]):.0f} deg off; the first {proto.burn_in_scans} "
        "scans of each are not scored.",
    ] + [f"Odometry noise {lv.name}: {lv.trans:.0%} of translation, "
         f"{math.degrees(lv.rot_per_m_rad):.1f} deg/m and {lv.rot:.0%} of rotation (1 sigma)."
         for lv in levels]
    rep = CarmenReport(str(log_path), n, proto.seed, proto.quick, figures, tracking, gerr,
                       trajectories, timings, notes)
    rep.runtime_s = time.perf_counter() - t0
    return rep


def figure_value(report: CarmenReport, name: str) -> float:
    """The value of a named figure of a :class:`CarmenReport`."""
    for f in report.figures:
        if f.name == name:
            return float(f.value)
    raise KeyError(name)


def format_report(rep: CarmenReport) -> str:
    lines = [format_table(f"fremen-nav experiment carmen: {rep.log} ({rep.scans} scans, "
                          f"seed {rep.seed}{', quick' if rep.quick else ''})", rep.figures)]
    lines.append(f"published context: localisation target <= {LOCALISATION_TARGET_M} m (README); "
                 f"gmapping on ACES {GMAPPING_ACES_REL_TRANS_M} ± 0.049 m relative translational "
                 "error (Kümmerle et al. 2009, against their relations file)")
    lines.append("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in rep.timings_s.items()))
    lines += [f"note: {n}" for n in rep.notes]
    return "\n".join(lines)


def plot_report(rep: CarmenReport, path: str | os.PathLike[str]) -> None:
    """Trajectories, the revisit split's position errors, and the relative errors."""
    trj = [Series(name, p[:, 0].tolist(), p[:, 1].tolist())
           for name, p in rep.trajectories.items() if "10 %" not in name]
    err = [Series(f"{tr.split}, noise {tr.noise}", list(range(tr.errors_m.size)),
                  tr.errors_m.tolist()) for tr in rep.tracking]
    bars = tuple((f.name.split(":")[0].replace("relative translational error", "")
                  .replace("bootstrap mapper", "bootstrap"), f.value)
                 for f in rep.figures if "relative translational error (1 m)" in f.name)
    write_plot(path, [
        Panel("trajectories (map frame, m)", "x (m)", "y (m)", tuple(trj)),
        Panel("localisation position error per scored scan", "scored scan", "m", tuple(err),
              ylim=(0.0, 0.3)),
        Panel("mean relative translational error of pairs 1 m apart", "", "m", bars=bars),
    ], title=f"fremen-nav experiment carmen: {rep.log}")


def main(log: str, json_path: str | None = None, plot_path: str | None = None,
         quick: bool = False, seed: int = 0) -> int:
    rep = run_carmen_experiment(log, CarmenProtocol(quick=quick, seed=seed))
    print(format_report(rep))
    print(f"ran in {rep.runtime_s:.1f} s")
    if json_path:
        meta: dict[str, Any] = {
            "log": rep.log, "scans": rep.scans, "seed": seed, "quick": quick,
            "runtime_s": round(rep.runtime_s, 1), "timings_s": rep.timings_s,
            "global_errors_m": [e if math.isfinite(e) else None for e in rep.global_errors_m],
            "notes": rep.notes,
        }
        write_json(json_path, "carmen", rep.figures, meta)
        print(f"wrote {json_path}")
    if plot_path:
        plot_report(rep, plot_path)
        print(f"wrote {plot_path}")
    return 0


__all__ = [
    "GMAPPING_ACES_REL_TRANS_M",
    "NOISE_LEVELS",
    "CarmenProtocol",
    "CarmenReport",
    "OdometryNoise",
    "figure_value",
    "first_traversal",
    "relative_errors",
    "run_carmen_experiment",
    "synthesise_odometry",
]
