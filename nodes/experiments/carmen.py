"""The real-data accuracy experiment of issue 4, as a pure function.

``run_carmen_experiment`` takes a CARMEN log whose laser messages carry corrected
(ground-truth-quality) poses, such as ``aces-corrected.log.gz``, and:

1. builds an occupancy map from the corrected poses (patrol-mode mapper);
2. synthesises wheel odometry from the corrected pose increments with a noise model
   (below);
3. runs the MCL localiser on that odometry and the scans from a perturbed initial pose
   and reports its position and heading RMSE against the corrected poses;
4. runs the bootstrap mapper (odometry + scan matching) on the same noisy odometry and
   reports the mean relative translational error between poses about 1 m apart, the
   metric of Kümmerle et al. (2009), "On measuring the accuracy of SLAM algorithms".
   Their published figure for gmapping on ACES is 0.060 ± 0.049 m. **Our reference is
   the corrected log itself, not their hand-verified relations file**, so the numbers
   are comparable in kind but not identical in definition.

Odometry noise model. For the increment (δx, δy, δθ) between consecutive corrected
poses in the robot's frame, with d = √(δx² + δy²):

* the translation is scaled by (1 + ε_t), ε_t ~ N(0, σ_t²), σ_t = ``odom_trans_noise``
  (default 5 % of the distance travelled);
* the rotation gets ε_r ~ N(0, (σ_rd · d)² + (σ_rr · δθ)²), σ_rd =
  ``odom_rot_per_m_rad`` (default 2° per metre) and σ_rr = ``odom_rot_noise`` (default
  2 % of the rotation, so that turning on the spot is not noise-free).

Caveat: the map is built from the same scans that the localiser then uses, so the
localisation RMSE is optimistic compared with localising in a map made on another day.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from fremen.carmen import LaserRecord, read_log
from fremen.localisation.common import (
    FloatArray,
    LaserScan,
    MapGeometry,
    compose,
    relative,
    wrap_angle,
)
from fremen.localisation.likelihood import LikelihoodFieldConfig, build_likelihood_field
from fremen.localisation.mcl import MclConfig, MonteCarloLocaliser, SensorModelConfig
from fremen.localisation.motion import OdometryMotionConfig
from fremen.mapping.occupancy import OccupancyMapper, OccupancyMapperConfig
from fremen.mapping.scanmatch import BootstrapConfig, BootstrapMapper, ScanMatchConfig

#: Kümmerle et al. 2009, Table I: gmapping on ACES, mean relative translational error.
GMAPPING_ACES_REL_TRANS_M = 0.060


@dataclass(frozen=True)
class Figure:
    """One reported figure: name, value, unit and the target it is judged against."""

    name: str
    value: float
    unit: str
    target: str

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": self.value, "unit": self.unit, "target": self.target}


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


def _scan_of(rec: LaserRecord, max_range_m: float) -> LaserScan:
    rmax = rec.max_range_m if rec.max_range_m is not None else max_range_m
    return LaserScan(
        np.asarray(rec.ranges_m, dtype=np.float64),
        rec.angle_min_rad,
        rec.angle_increment_rad,
        0.0,
        rmax,
    )


def _geometry_around(
    poses: FloatArray, scans: list[LaserScan], resolution_m: float, margin_m: float
) -> MapGeometry:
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


def run_carmen_experiment(
    log_path: str | os.PathLike[str],
    rng_seed: int = 0,
    *,
    subsample: int = 1,
    max_scans: int | None = None,
    resolution_m: float = 0.05,
    max_range_m: float = 50.0,
    map_range_m: float = 30.0,
    odom_trans_noise: float = 0.05,
    odom_rot_per_m_rad: float = math.radians(2.0),
    odom_rot_noise: float = 0.02,
    initial_offset: tuple[float, float, float] = (0.3, -0.2, math.radians(5.0)),
    initial_std: tuple[float, float, float] = (0.3, 0.3, math.radians(10.0)),
    burn_in_scans: int = 5,
    mcl_config: MclConfig | None = None,
    run_bootstrap: bool = True,
) -> dict[str, Any]:
    """Run the real-data accuracy experiment on a CARMEN log with corrected poses.

    Args:
        log_path: the log (plain or gzip). Laser messages must carry poses.
        rng_seed: seed of the only random generator used (odometry noise, filter).
        subsample: use every k-th scan (tests use > 1 to run quickly).
        max_scans: use at most this many scans (after subsampling).
        resolution_m: map cell size.
        max_range_m: range_max of scans whose message carries none (CARMEN FLASER);
            readings ≥ it are no-returns.
        map_range_m: endpoints beyond this are not used to build the maps (far 1° beams
            smear walls).
        odom_trans_noise, odom_rot_per_m_rad, odom_rot_noise: the odometry noise model.
        initial_offset: perturbation (dx_m, dy_m, dyaw_rad) of the localiser's initial pose.
        initial_std: standard deviations of the initial particle spread.
        burn_in_scans: scans excluded from the RMSE while the filter converges.
        mcl_config: localiser parameters (default: tuned to the noise model, see code).
        run_bootstrap: whether to run the bootstrap mapper too.

    Returns:
        ``{"log", "scans", "seed", "figures": [ {name, value, unit, target}, ... ],
        "timings_s": {...}, "notes": [...]}``.
    """
    rng = np.random.default_rng(rng_seed)
    t0 = time.perf_counter()
    log = read_log(log_path)
    lasers = [r for r in log.lasers if r.laser_pose is not None]
    lasers = lasers[:: max(1, int(subsample))]
    if max_scans is not None:
        lasers = lasers[: max(0, int(max_scans))]
    if len(lasers) < 3:
        raise ValueError(
            f"{log_path}: need at least 3 laser messages with poses, found {len(lasers)}"
        )
    reference = np.array([r.laser_pose for r in lasers], dtype=np.float64)
    scans = [_scan_of(r, max_range_m) for r in lasers]
    map_scans = [
        LaserScan(
            np.where(s.ranges_m > map_range_m, np.inf, s.ranges_m),
            s.angle_min_rad,
            s.angle_increment_rad,
            s.range_min_m,
            min(s.range_max_m, map_range_m + 1e-6),
        )
        for s in scans
    ]
    t_read = time.perf_counter()

    # 1. Map from the corrected poses.
    geometry = _geometry_around(reference, map_scans, resolution_m, margin_m=2.0)
    mcfg = OccupancyMapperConfig(no_return_clear_m=min(20.0, map_range_m))
    mapper = OccupancyMapper(geometry, mcfg)
    for p, s in zip(reference, map_scans, strict=True):
        mapper.insert(s, p)
    grid = mapper.occupancy_grid(thresholded=True)
    field_ = build_likelihood_field(grid, geometry, LikelihoodFieldConfig(max_dist_m=2.0))
    t_map = time.perf_counter()

    # 2. Noisy odometry.
    odom = synthesise_odometry(reference, rng, odom_trans_noise, odom_rot_per_m_rad, odom_rot_noise)

    # 3. Localisation from a perturbed initial pose.
    cfg = mcl_config or MclConfig(
        min_particles=500,
        max_particles=3000,
        update_min_d_m=0.0,
        update_min_a_rad=0.0,
        # About twice the synthetic noise in standard deviation (α are variances).
        motion=OdometryMotionConfig(
            alpha1=(2 * odom_rot_noise) ** 2 + 0.002,
            alpha2=(2 * odom_rot_per_m_rad) ** 2,
            alpha3=(2 * odom_trans_noise) ** 2,
            alpha4=0.001,
        ),
        sensor=SensorModelConfig(
            max_beams=90, sigma_hit_m=0.1, combine="product", product_exponent=0.1
        ),
    )
    mcl = MonteCarloLocaliser(field_, cfg, rng)
    start = compose(reference[0], np.asarray(initial_offset, dtype=np.float64))
    mcl.initialise(start, np.diag(np.square(np.asarray(initial_std, dtype=np.float64))))
    est = np.full_like(reference, np.nan)
    for i, (o, s) in enumerate(zip(odom, scans, strict=True)):
        mcl.update(o, s)
        e = mcl.estimate()
        if e is not None:
            est[i] = e.pose
    t_loc = time.perf_counter()
    sl = slice(min(burn_in_scans, len(scans) - 1), None)
    dpos = np.hypot(*(est[sl, :2] - reference[sl, :2]).T)
    dyaw = wrap_angle(est[sl, 2] - reference[sl, 2])
    rmse_pos = float(np.sqrt(np.nanmean(dpos**2)))
    rmse_yaw = float(np.degrees(np.sqrt(np.nanmean(dyaw**2))))

    figures = [
        Figure("localiser position RMSE", rmse_pos, "m", "<= 0.08"),
        Figure("localiser heading RMSE", rmse_yaw, "deg", "(report)"),
        Figure("localiser max position error", float(np.nanmax(dpos)), "m", "(report)"),
    ]
    odo_map = compose(reference[0], odom)
    ot, orr = relative_errors(odo_map, reference)
    figures.append(
        Figure("odometry mean relative translational error (1 m)", float(ot.mean()), "m", "(input)")
    )

    timings = {"read": t_read - t0, "map": t_map - t_read, "localise": t_loc - t_map}
    notes = [
        "Reference poses: the corrected poses of the log itself, not Kümmerle et al.'s relations file.",
        "The localisation map is built from the same scans the localiser uses (optimistic).",
        f"Odometry noise: {odom_trans_noise:.0%} of translation, "
        f"{math.degrees(odom_rot_per_m_rad):.1f} deg/m and {odom_rot_noise:.0%} of rotation (1 sigma).",
        f"RMSE excludes the first {sl.start} scans (convergence from the perturbed start).",
    ]

    # 4. Bootstrap mapping on the noisy odometry.
    if run_bootstrap:
        span = geometry.shape[0] * resolution_m, geometry.shape[1] * resolution_m
        pad = 0.5 * max(span)
        # The bootstrap mapper must not know the extent; give it a generous box.
        bgeo = MapGeometry(
            (
                math.ceil((span[0] + 2 * pad) / resolution_m),
                math.ceil((span[1] + 2 * pad) / resolution_m),
            ),
            resolution_m,
            (geometry.origin[0] - pad, geometry.origin[1] - pad, 0.0),
        )
        boot = BootstrapMapper(
            bgeo,
            BootstrapConfig(
                mapper=mcfg,
                match=ScanMatchConfig(
                    search_xy_m=0.3, search_yaw_rad=math.radians(8.0), sigma_m=0.08
                ),
            ),
            initial_pose=reference[0],
        )
        bpos = np.array([boot.add(o, s) for o, s in zip(odom, map_scans, strict=True)])
        t_boot = time.perf_counter()
        bt, br = relative_errors(bpos, reference)
        figures += [
            Figure(
                "bootstrap mean relative translational error (1 m)",
                float(bt.mean()),
                "m",
                f"compare gmapping {GMAPPING_ACES_REL_TRANS_M} (Kümmerle 2009, ACES)",
            ),
            Figure("bootstrap relative translational error std", float(bt.std()), "m", "(report)"),
            Figure(
                "bootstrap mean relative rotational error (1 m)",
                float(np.degrees(br.mean())),
                "deg",
                "(report)",
            ),
            Figure("bootstrap scans matched", float(boot.matched), "scans", f"of {len(scans) - 1}"),
        ]
        timings["bootstrap"] = t_boot - t_loc
    return {
        "log": str(log_path),
        "scans": len(scans),
        "seed": int(rng_seed),
        "figures": [f.as_dict() for f in figures],
        "timings_s": timings,
        "skipped_lines": log.stats.n_skipped,
        "notes": notes,
    }


def figure_value(result: dict[str, Any], name: str) -> float:
    """The value of a named figure in a result of :func:`run_carmen_experiment`."""
    for f in result["figures"]:
        if f["name"] == name:
            return float(f["value"])
    raise KeyError(name)


__all__ = [
    "GMAPPING_ACES_REL_TRANS_M",
    "Figure",
    "figure_value",
    "relative_errors",
    "run_carmen_experiment",
    "synthesise_odometry",
]
