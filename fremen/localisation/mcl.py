"""Monte Carlo localisation (MCL) with the features of nav2_amcl, vectorised in numpy.

The filter follows Probabilistic Robotics (PR):

* prediction: ``sample_motion_model_odometry`` (Table 5.6), see
  :mod:`fremen.localisation.motion`;
* correction: the configured :class:`~fremen.localisation.sensor.SensorModel`, by default
  ``likelihood_field_range_finder_model`` (Table 6.3), all particles × beams in one array
  operation;
* resampling: the low-variance sampler (Table 4.4), only when N_eff < N/2 if selective
  resampling is on; KLD-sampling (Table 8.4) picks the new particle count between
  ``min_particles`` and ``max_particles``; Augmented MCL (Table 8.3) injects uniform
  free-space particles with probability max(0, 1 − w_fast / w_slow).

Where nav2_amcl and PR differ, the choice is stated next to the code. All randomness
comes from the ``numpy.random.Generator`` given to the constructor; there is no clock.

Frames: particles are poses (x_m, y_m, yaw_rad) of base_link in the ``map`` frame;
odometry poses are base_link in the ``odom`` frame; the laser pose in a
:class:`~fremen.localisation.common.LaserScan` is the laser in base_link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from fremen.localisation.common import FloatArray, LaserScan, wrap_angle
from fremen.localisation.likelihood import LikelihoodField
from fremen.localisation.motion import OdometryMotionConfig, sample_motion_model_odometry
from fremen.localisation.sensor import SensorModelConfig, make_sensor_model

__all__ = [
    "MclConfig",
    "MonteCarloLocaliser",
    "PoseEstimate",
    "SensorModelConfig",
    "covariance_from_ros",
    "kld_sample_bound",
    "low_variance_indices",
    "ros_pose_covariance",
    "sample_free_poses",
    "weighted_mean_cov",
]

@dataclass(frozen=True)
class MclConfig:
    """Filter parameters (nav2_amcl names and defaults unless stated).

    Attributes:
        min_particles, max_particles: bounds of the KLD-adapted particle count.
        kld_err: KLD bound ε between the sample and the true posterior (``pf_err``).
        kld_z: the quantile term of the KLD bound (``pf_z``; nav2 uses the value
            itself, 0.99, in the Wilson-Hilferty formula, and so do we).
        kld_bin_xy_m, kld_bin_yaw_rad: histogram bins of KLD-sampling and clustering.
        update_min_d_m, update_min_a_rad: odometry change needed for a filter update.
        resample_interval: resample every this many filter updates.
        selective_resampling: resample only when N_eff < N / 2.
        recovery_alpha_slow, recovery_alpha_fast: Augmented MCL averaging rates; both
            > 0 enable random-particle injection (nav2 suggests 0.001 and 0.1).
        recovery_threshold: inject only when 1 − w_fast / w_slow exceeds this (beyond the
            paper's Table 8.3, which injects at any dip): a scan full of people lowers
            the likelihood for a moment, and the few particles that dip injects over the
            whole map hold KLD sampling at its maximum; a kidnapping lowers it for good.
        global_particles: particle count of :meth:`MonteCarloLocaliser.global_localisation`
            (None: ``max_particles``).
        motion: the odometry model.
        sensor: the laser model.
    """

    min_particles: int = 500
    max_particles: int = 2000
    kld_err: float = 0.01
    kld_z: float = 0.99
    kld_bin_xy_m: float = 0.5
    kld_bin_yaw_rad: float = math.radians(10.0)
    update_min_d_m: float = 0.25
    update_min_a_rad: float = 0.2
    resample_interval: int = 1
    selective_resampling: bool = True
    recovery_alpha_slow: float = 0.0
    recovery_alpha_fast: float = 0.0
    recovery_threshold: float = 0.0
    global_particles: int | None = None
    motion: OdometryMotionConfig = field(default_factory=OdometryMotionConfig)
    sensor: SensorModelConfig = field(default_factory=SensorModelConfig)

    def __post_init__(self) -> None:
        if not (1 <= self.min_particles <= self.max_particles):
            raise ValueError("need 1 <= min_particles <= max_particles")
        if not (self.kld_err > 0 and self.kld_bin_xy_m > 0 and self.kld_bin_yaw_rad > 0):
            raise ValueError("kld_err and the KLD bins must be > 0")
        if self.update_min_d_m < 0 or self.update_min_a_rad < 0:
            raise ValueError("update_min_d_m and update_min_a_rad must be >= 0")
        if self.resample_interval < 1:
            raise ValueError("resample_interval must be >= 1")
        if not (0 <= self.recovery_alpha_slow <= 1 and 0 <= self.recovery_alpha_fast <= 1):
            raise ValueError("recovery alphas must lie in [0, 1]")
        if self.global_particles is not None and self.global_particles < 1:
            raise ValueError("global_particles must be >= 1")


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """The filter's estimate (map frame).

    Attributes:
        pose: (3,) mean (x_m, y_m, yaw_rad) of the heaviest particle cluster.
        covariance: (3, 3) covariance of that cluster over (x_m, y_m, yaw_rad).
        cluster_weight: the cluster's share of the total weight, in (0, 1].
        n_particles: current particle count.
        n_clusters: number of particle clusters (1 when the filter has converged).
    """

    pose: FloatArray
    covariance: FloatArray
    cluster_weight: float
    n_particles: int
    n_clusters: int


def ros_pose_covariance(covariance: npt.ArrayLike) -> FloatArray:
    """A 3×3 (x, y, yaw) covariance → the 6×6 ROS one over (x, y, z, roll, pitch, yaw).

    Flatten it row-major (``.ravel()``) for ``PoseWithCovariance.covariance``.
    Unobserved z, roll and pitch get zero variance, as nav2_amcl publishes.
    """
    c = np.asarray(covariance, dtype=np.float64).reshape(3, 3)
    out = np.zeros((6, 6))
    idx = np.array([0, 1, 5])
    out[np.ix_(idx, idx)] = c
    return out


def covariance_from_ros(covariance36: npt.ArrayLike) -> FloatArray:
    """The (x, y, yaw) block of a ROS 6×6 (or flat 36) pose covariance, (3, 3)."""
    c = np.asarray(covariance36, dtype=np.float64).reshape(6, 6)
    idx = np.array([0, 1, 5])
    return np.asarray(c[np.ix_(idx, idx)], dtype=np.float64)


def kld_sample_bound(k: npt.ArrayLike, err: float, z: float) -> FloatArray:
    """PR Table 8.4: particles needed for k occupied bins (Wilson-Hilferty form)."""
    kk = np.asarray(k, dtype=np.float64)
    km1 = np.maximum(kk - 1.0, 1.0)
    a = 2.0 / (9.0 * km1)
    bound = km1 / (2.0 * err) * (1.0 - a + np.sqrt(a) * z) ** 3
    return np.where(kk <= 1, 1.0, np.ceil(bound))


def low_variance_indices(
    weights: npt.ArrayLike, n: int, rng: np.random.Generator
) -> npt.NDArray[np.intp]:
    """PR Table 4.4: n indices drawn with one random offset and n equal strides."""
    w = np.asarray(weights, dtype=np.float64)
    c = np.cumsum(w)
    total = c[-1]
    u = (rng.random() + np.arange(n, dtype=np.float64)) * (total / n)
    return np.minimum(np.searchsorted(c, u, side="right"), w.size - 1).astype(np.intp)


def sample_free_poses(field_: LikelihoodField, n: int, rng: np.random.Generator) -> FloatArray:
    """n poses uniform over the free cells (position in the cell and yaw uniform).

    Rejection sampling in the free cells' bounding box keeps memory flat on huge maps;
    it falls back to an explicit list of free cells when free space is sparse.
    Returns (0, 3) if the map has no free cell.
    """
    if n <= 0 or field_.free_count == 0:
        return np.zeros((0, 3))
    state = field_.state
    r0, r1, c0, c1 = _free_bbox(state)
    area = (r1 - r0) * (c1 - c0)
    frac = field_.free_count / max(area, 1)
    rows = np.empty(0, dtype=np.intp)
    cols = np.empty(0, dtype=np.intp)
    if frac > 0.02:
        for _ in range(20):
            m = int(1.3 * (n - rows.size) / frac) + 16
            rr = rng.integers(r0, r1, m)
            cc = rng.integers(c0, c1, m)
            ok = state[rr, cc] == 0
            rows = np.concatenate([rows, rr[ok]])
            cols = np.concatenate([cols, cc[ok]])
            if rows.size >= n:
                break
    if rows.size < n:
        free = np.flatnonzero(state.reshape(-1) == 0)
        pick = free[rng.integers(0, free.size, n)]
        rows, cols = pick // state.shape[1], pick % state.shape[1]
    rows, cols = rows[:n], cols[:n]
    geo = field_.geometry
    gx = (cols + rng.random(n)) * geo.resolution_m
    gy = (rows + rng.random(n)) * geo.resolution_m
    ox, oy, oyaw = geo.origin
    co, so = math.cos(oyaw), math.sin(oyaw)
    out = np.empty((n, 3))
    out[:, 0] = ox + co * gx - so * gy
    out[:, 1] = oy + so * gx + co * gy
    out[:, 2] = rng.uniform(-math.pi, math.pi, n)
    return out


def _free_bbox(state: npt.NDArray[np.int8]) -> tuple[int, int, int, int]:
    free = state == 0
    rows = np.flatnonzero(free.any(axis=1))
    cols = np.flatnonzero(free.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def weighted_mean_cov(poses: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Weighted mean (circular in yaw) and covariance of (N, 3) poses."""
    w = weights / weights.sum()
    mean = np.empty(3)
    mean[0] = w @ poses[:, 0]
    mean[1] = w @ poses[:, 1]
    mean[2] = math.atan2(float(w @ np.sin(poses[:, 2])), float(w @ np.cos(poses[:, 2])))
    dev = poses - mean
    dev[:, 2] = wrap_angle(dev[:, 2])
    cov = (dev * w[:, None]).T @ dev
    return mean, 0.5 * (cov + cov.T)


#: Up to this many occupied bins, :meth:`MonteCarloLocaliser.estimate` finds the clusters
#: on a dense bins x bins adjacency matrix; beyond it, on a sparse graph.
_DENSE_CLUSTER_BINS = 128
#: Bin indices within this of zero pack into one int64 key, ordered as the rows are.
_KEY_RANGE = 1 << 20


def _unique_bins(bins: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.intp]]:
    """``np.unique(bins, axis=0, return_inverse=True)`` for (N, 3) KLD bin indices, the
    rows packed into one int64 key where they fit (the key orders as the rows do, and a
    1-D sort is many times cheaper than a sort of rows)."""
    lo, hi = int(bins.min(initial=0)), int(bins.max(initial=0))
    if lo <= -_KEY_RANGE or hi >= _KEY_RANGE:
        uniq, inverse = np.unique(bins, axis=0, return_inverse=True)
        return uniq, inverse.reshape(-1)
    keys = _bin_keys(bins[:, 0], bins[:, 1], bins[:, 2])
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return bins[first], inverse.reshape(-1)


def _bin_keys(ix: npt.NDArray[np.int64], iy: npt.NDArray[np.int64],
              iyaw: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """One int64 per bin, ordered as the (x, y, yaw) rows are, for x and y within
    ``_KEY_RANGE`` of zero and yaw in [0, 2**21)."""
    return ((ix + _KEY_RANGE) << 42) | ((iy + _KEY_RANGE) << 21) | iyaw


def _dense_components(uniq: npt.NDArray[np.int64], n_yaw: int) -> tuple[int, npt.NDArray[np.intp]]:
    """Connected components of the occupied bins (U, 3) under the 26-neighbourhood with
    yaw wrapping, labelled as ``scipy.sparse.csgraph.connected_components`` labels them:
    in the order of each component's first bin."""
    u = uniq.shape[0]
    near_xy = (np.abs(uniq[:, None, 0] - uniq[None, :, 0]) <= 1) & (
        np.abs(uniq[:, None, 1] - uniq[None, :, 1]) <= 1)
    dyaw = (uniq[:, None, 2] - uniq[None, :, 2]) % n_yaw
    adj = near_xy & ((dyaw == 0) | (dyaw == 1 % n_yaw) | (dyaw == (-1) % n_yaw))
    idx = np.arange(u)
    lab = idx
    while True:
        # Each bin takes the smallest label among its neighbours, then the label of that
        # label (pointer jumping): a fixed point has every component on its first bin.
        new = np.where(adj, lab[None, :], u).min(axis=1)
        new = new[new]
        if np.array_equal(new, lab):
            break
        lab = new
    roots, labels = np.unique(lab, return_inverse=True)
    return int(roots.size), labels.reshape(-1)


def _sparse_components(uniq: npt.NDArray[np.int64], n_yaw: int) -> tuple[int, npt.NDArray[np.intp]]:
    """:func:`_dense_components` on a sparse graph of the occupied bins (U, 3), each
    bin's 26 neighbours found by key in the sorted keys."""
    u = uniq.shape[0]
    keys = _bin_keys(uniq[:, 0], uniq[:, 1], uniq[:, 2])
    order = np.argsort(keys)
    sorted_keys = keys[order]
    src_l, dst_l = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dt in (-1, 0, 1):
                if dx == dy == dt == 0:
                    continue
                nk = _bin_keys(uniq[:, 0] + dx, uniq[:, 1] + dy, (uniq[:, 2] + dt) % n_yaw)
                pos = np.minimum(np.searchsorted(sorted_keys, nk), u - 1)
                found = sorted_keys[pos] == nk
                src_l.append(np.flatnonzero(found))
                dst_l.append(order[pos[found]])
    src = np.concatenate(src_l)
    dst = np.concatenate(dst_l)
    graph = coo_matrix((np.ones(src.size), (src, dst)), shape=(u, u))
    n_clusters, labels = connected_components(graph, directed=False)
    return int(n_clusters), np.asarray(labels)


class MonteCarloLocaliser:
    """A particle filter over base_link poses in the map frame.

    Typical use, once per laser scan::

        mcl = MonteCarloLocaliser(field, MclConfig(), np.random.default_rng(seed))
        mcl.initialise(pose, covariance)        # or mcl.global_localisation()
        if mcl.update(odom_pose, scan):         # gated by update_min_d / update_min_a
            est = mcl.estimate()

    and :meth:`set_map` whenever a new map's field has been built.
    """

    def __init__(
        self, field_: LikelihoodField, config: MclConfig, rng: np.random.Generator
    ) -> None:
        self.config = config
        self._rng = rng
        self._field = field_
        self._particles = np.zeros((0, 3))
        self._weights = np.zeros(0)
        self._odom_ref: FloatArray | None = None
        self._force_update = True
        self._updates = 0
        self._w_slow = 0.0
        self._w_fast = 0.0
        self._sensor = make_sensor_model(config.sensor)

    # ------------------------------------------------------------------ state
    @property
    def field(self) -> LikelihoodField:
        return self._field

    @property
    def n_particles(self) -> int:
        """The current particle count (0 before initialisation)."""
        return int(self._particles.shape[0])

    @property
    def particles(self) -> FloatArray:
        """(N, 3) particle poses (x_m, y_m, yaw_rad) in the map frame (a copy)."""
        return self._particles.copy()

    @property
    def weights(self) -> FloatArray:
        """(N,) normalised particle weights (a copy)."""
        return self._weights.copy()

    @property
    def n_effective(self) -> float:
        """1 / Σ w², the effective sample size."""
        if self._weights.size == 0:
            return 0.0
        return float(1.0 / np.sum(self._weights * self._weights))

    @property
    def recovering(self) -> bool:
        """Whether Augmented MCL is injecting random particles (the likelihood has
        dropped by more than ``recovery_threshold``): the filter may be lost."""
        cfg = self.config
        if not (cfg.recovery_alpha_slow > 0 and cfg.recovery_alpha_fast > 0 and self._w_slow > 0):
            return False
        return 1.0 - self._w_fast / self._w_slow > cfg.recovery_threshold

    @property
    def recovery_rates(self) -> tuple[float, float]:
        """(w_slow, w_fast), Augmented MCL's long- and short-term likelihood averages."""
        return self._w_slow, self._w_fast

    def set_particles(self, poses: npt.ArrayLike, weights: npt.ArrayLike | None = None) -> None:
        """Replace the particle set (for tests and for restoring a saved state)."""
        p = np.array(poses, dtype=np.float64).reshape(-1, 3)
        ok = np.all(np.isfinite(p), axis=1)
        p = p[ok]
        p[:, 2] = wrap_angle(p[:, 2])
        if weights is None:
            w = np.ones(p.shape[0])
        else:
            w = np.asarray(weights, dtype=np.float64).reshape(-1)[ok]
            w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
        self._particles = p
        self._weights = (
            w / w.sum() if w.sum() > 0 else np.full(p.shape[0], 1.0 / max(p.shape[0], 1))
        )

    def set_map(self, field_: LikelihoodField) -> None:
        """Swap in a new map's likelihood field; the particles are kept, not reset.

        A filter reset on every new map would throw the pose away at each new prediction;
        instead the next correction simply uses the new field.
        """
        self._field = field_
        # The likelihood scale changes with the map; restart the recovery averages so
        # that the change is not mistaken for a kidnapping.
        self._w_slow = self._w_fast = 0.0
        self._force_update = True

    def initialise(
        self, pose: npt.ArrayLike, covariance: npt.ArrayLike, n: int | None = None
    ) -> bool:
        """Spread particles around a pose (e.g. from ``{ns}/initialpose``).

        Args:
            pose: (x_m, y_m, yaw_rad) in the map frame.
            covariance: (3, 3) over (x, y, yaw), or the ROS 6×6 / 36-vector.
            n: particle count (default ``max_particles``, as nav2's ``pf_init``).

        Returns:
            False (and the filter is unchanged) if the pose or covariance is not finite.
        """
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        c = np.asarray(covariance, dtype=np.float64)
        if c.size == 36:
            c = covariance_from_ros(c)
        if p.size != 3 or c.size != 9 or not (np.all(np.isfinite(p)) and np.all(np.isfinite(c))):
            return False
        c = c.reshape(3, 3)
        c = 0.5 * (c + c.T)
        # A hand-typed covariance may be indefinite; its PSD part is what was meant.
        vals, vecs = np.linalg.eigh(c)
        root = vecs * np.sqrt(np.clip(vals, 0.0, None))
        count = int(n or self.config.max_particles)
        samples = p + self._rng.standard_normal((count, 3)) @ root.T
        samples[:, 2] = wrap_angle(samples[:, 2])
        self._particles = samples
        self._weights = np.full(count, 1.0 / count)
        self._force_update = True
        self._w_slow = self._w_fast = 0.0
        return True

    def global_localisation(self, n: int | None = None) -> bool:
        """Spread particles uniformly over the map's free space (nav2's service).

        Returns False (filter unchanged) if the map has no free cell.
        """
        count = int(n or self.config.global_particles or self.config.max_particles)
        poses = sample_free_poses(self._field, count, self._rng)
        if poses.shape[0] == 0:
            return False
        self._particles = poses
        self._weights = np.full(count, 1.0 / count)
        self._force_update = True
        self._w_slow = self._w_fast = 0.0
        return True

    # ------------------------------------------------------------------ filter
    def update(self, odom_pose: npt.ArrayLike, scan: LaserScan | None) -> bool:
        """One filter step for a scan taken at ``odom_pose`` (base_link in odom).

        The step runs only if the odometry moved by more than update_min_d_m in x or y
        or update_min_a_rad in yaw since the last step (nav2's test), or after
        initialisation / a map change. Returns whether a correction ran.
        """
        if self._particles.shape[0] == 0:
            return False
        odom = np.asarray(odom_pose, dtype=np.float64).reshape(-1)
        if odom.size != 3 or not np.all(np.isfinite(odom)):
            return False
        if self._odom_ref is None:
            self._odom_ref = odom.copy()
            self._force_update = True
        delta = odom - self._odom_ref
        moved = (
            abs(delta[0]) > self.config.update_min_d_m
            or abs(delta[1]) > self.config.update_min_d_m
            or abs(float(wrap_angle(delta[2]))) > self.config.update_min_a_rad
        )
        if not (moved or self._force_update):
            return False
        if np.any(delta != 0.0):
            # Also on a forced step below the gate (after set_map / initialise): moving
            # the reference without predicting would silently drop that motion.
            self.predict(self._odom_ref, odom)
        self._odom_ref = odom.copy()
        corrected = scan is not None and self.correct(scan)
        if corrected:
            self._force_update = False
            self._updates += 1
            if self._updates % self.config.resample_interval == 0:
                self.resample()
        return corrected

    def predict(self, odom_prev: npt.ArrayLike, odom_now: npt.ArrayLike) -> None:
        """Apply the odometry increment between two odom poses to every particle."""
        self._particles = sample_motion_model_odometry(
            self._particles, odom_prev, odom_now, self.config.motion, self._rng
        )

    def correct(self, scan: LaserScan) -> bool:
        """Weight the particles by the scan. Returns False if the scan has no usable beam."""
        scored = self._sensor.log_likelihood(self._field, self._particles, scan,
                                             skip_beams=not self.recovering)
        if scored is None:
            return False
        logp, quality = scored
        prior = self._weights
        # Particles whose likelihood is not finite (e.g. NaN poses) get no weight.
        logp = np.where(np.isfinite(logp), logp, -np.inf)
        top = float(np.max(logp))
        if not math.isfinite(top):
            return False
        w = prior * np.exp(logp - top)
        total = float(w.sum())
        if not (total > 0 and math.isfinite(total)):
            return False
        self._weights = w / total
        # PR Table 8.3 averages the measurement likelihood over the (prior-weighted)
        # particles; nav2 averages prior × likelihood, which shrinks with N.
        w_avg = float(prior @ quality)
        cfg = self.config
        if self._w_slow == 0.0:
            self._w_slow = w_avg
        else:
            self._w_slow += cfg.recovery_alpha_slow * (w_avg - self._w_slow)
        if self._w_fast == 0.0:
            self._w_fast = w_avg
        else:
            self._w_fast += cfg.recovery_alpha_fast * (w_avg - self._w_fast)
        return True

    def resample(self) -> bool:
        """Low-variance + KLD resampling with Augmented MCL injection. Returns whether it ran."""
        cfg = self.config
        n = self._weights.size
        if n == 0:
            return False
        if cfg.selective_resampling and self.n_effective >= 0.5 * n:
            return False
        m = cfg.max_particles
        idx = low_variance_indices(self._weights, m, self._rng)
        # The systematic sample is ordered by particle; shuffling makes each prefix a
        # fair subsample, so the KLD stopping rule below can look at prefixes.
        idx = idx[self._rng.permutation(m)]
        cand = self._particles[idx]
        w_diff = 0.0
        if cfg.recovery_alpha_slow > 0 and cfg.recovery_alpha_fast > 0 and self._w_slow > 0:
            w_diff = max(0.0, 1.0 - self._w_fast / self._w_slow)
            if w_diff <= cfg.recovery_threshold:
                w_diff = 0.0
        if w_diff > 0:
            inject = self._rng.random(m) < w_diff
            k = int(inject.sum())
            fresh = sample_free_poses(self._field, k, self._rng)
            if fresh.shape[0] == k and k > 0:
                cand[inject] = fresh
        count = self._kld_count(cand)
        self._particles = cand[:count].copy()
        self._weights = np.full(count, 1.0 / count)
        return True

    def _kld_count(self, cand: FloatArray) -> int:
        cfg = self.config
        m = cand.shape[0]
        keys = self._bin_keys(cand)
        _, first = np.unique(keys, return_index=True)
        new_bin = np.zeros(m, dtype=np.int64)
        new_bin[first] = 1
        k = np.cumsum(new_bin)
        need = kld_sample_bound(k, cfg.kld_err, cfg.kld_z)
        n_idx = np.arange(1, m + 1)
        ok = (n_idx >= need) & (n_idx >= cfg.min_particles)
        hits = np.flatnonzero(ok)
        count = int(hits[0]) + 1 if hits.size else m
        return int(min(max(count, cfg.min_particles), cfg.max_particles))

    def _bin_indices(self, poses: FloatArray) -> npt.NDArray[np.int64]:
        cfg = self.config
        bx = np.floor(poses[:, 0] / cfg.kld_bin_xy_m).astype(np.int64)
        by = np.floor(poses[:, 1] / cfg.kld_bin_xy_m).astype(np.int64)
        n_yaw = max(1, round(2 * math.pi / cfg.kld_bin_yaw_rad))
        byaw = (np.floor((poses[:, 2] + math.pi) / (2 * math.pi) * n_yaw).astype(np.int64)) % n_yaw
        return np.stack([bx, by, byaw], axis=1)

    def _bin_keys(self, poses: FloatArray) -> npt.NDArray[np.int64]:
        b = self._bin_indices(poses)
        off = 1 << 20
        return ((b[:, 0] + off) << 42) | ((b[:, 1] + off) << 21) | b[:, 2]

    # ------------------------------------------------------------------ estimate
    def estimate(self) -> PoseEstimate | None:
        """Mean and covariance of the heaviest cluster of particles (as nav2 publishes).

        Clusters are the connected groups of occupied KLD histogram bins (26-neighbourhood,
        yaw wrapping), like nav2's kd-tree clustering. None if there are no particles.
        """
        n = self._particles.shape[0]
        if n == 0:
            return None
        bins = self._bin_indices(self._particles)
        uniq, inverse = _unique_bins(bins)
        u = uniq.shape[0]
        n_yaw = max(1, round(2 * math.pi / self.config.kld_bin_yaw_rad))
        if u == 1:
            labels = np.zeros(1, dtype=np.int64)
            n_clusters = 1
        elif u <= _DENSE_CLUSTER_BINS:
            n_clusters, labels = _dense_components(uniq, n_yaw)
        else:
            n_clusters, labels = _sparse_components(uniq, n_yaw)
        particle_label = labels[inverse]
        cluster_w = np.bincount(particle_label, weights=self._weights, minlength=n_clusters)
        best = int(np.argmax(cluster_w))
        mask = particle_label == best
        mean, cov = weighted_mean_cov(self._particles[mask], self._weights[mask])
        return PoseEstimate(
            pose=mean,
            covariance=cov,
            cluster_weight=float(cluster_w[best] / cluster_w.sum()),
            n_particles=n,
            n_clusters=int(n_clusters),
        )
