"""The localiser's logic around the particle filter (§III-A): start-up, map swaps, and
the estimate carried forward by odometry between corrections.

Events in, outputs out, in the style of Beluga's ``update(odom, scan) -> optional
estimate``: a node shell decodes its messages, calls these methods and publishes what
they return. Time is the caller's: the stamps of the scans and odometry (Unix seconds).
All randomness comes from the generator given to the constructor.

* Start-up: the filter is made from the first map, then initialised at the configured
  ``initial_pose``, at an initial pose that arrived before the map, or over the map's
  free space (``global_localisation``); otherwise it waits for an initial pose.
* Motion: each scan is paired with the odometry at its stamp, interpolated between the
  samples either side of it (:meth:`OdomBuffer.for_scan`), or the latest earlier sample
  while no later one has arrived; the filter's update_min_d / update_min_a gating
  decides whether the scan corrects it.
* Pose: after every correction the filter's estimate, stamped with the scan's time;
  between corrections the last estimate composed with the odometry since, at most every
  ``pose_period_s``, so that consumers get a pose at scan rate as TF would give them in
  ROS. Particles: after a correction, at most every ``particles_period_s``.
* Maps: :meth:`Localiser.prepare_map` builds the likelihood field (seconds on a large
  map, and it touches no filter state, so a shell may run it on a worker thread);
  :meth:`Localiser.on_map` swaps it in and keeps the particles. A map whose cells and
  geometry equal those in use is not rebuilt (the map server republishes its prediction).
  With ``recent_obstacles_s``, the field of a new map also counts as obstacles the cells
  that the maps applied within that span before it had occupied.

Frames: poses are base_link (x_m, y_m, yaw_rad) in the ``map`` frame; odometry is
base_link in ``odom``. :meth:`Localiser.on_odom` only touches a thread-safe buffer and
may be called from any thread; callers serialise the other methods.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fremen.localisation.common import FloatArray, LaserScan, MapGeometry, compose, relative
from fremen.localisation.events import Drop, Outputs
from fremen.localisation.likelihood import (
    LikelihoodField,
    LikelihoodFieldConfig,
    build_likelihood_field,
    classify_cells,
)
from fremen.localisation.mcl import MclConfig, MonteCarloLocaliser, covariance_from_ros
from fremen.localisation.motion import OdometryMotionConfig
from fremen.localisation.sensor import SensorModelConfig
from fremen.localisation.stamped import OdomBuffer, OdomSample

__all__ = ["Localiser", "LocaliserConfig", "default_mcl", "PreparedMap", "ScanOutputs", "StampedPose"]


RECOVERY_THRESHOLD = 0.5


def default_mcl() -> MclConfig:
    """The filter settings the stack ships with, validated on the SCITOS-G5's odometry in
    the simulated office (``fremen-nav experiment sim-localisation``).

    They depart from nav2_amcl's defaults where those fail this robot: nav2's motion noise
    (alpha = 0.2) spreads the particles' headings so much that, along a corridor whose side
    walls constrain heading and not position, the survivors of each correction have moved
    less than the robot, and the estimate falls behind by about 4 % of the distance
    driven; nav2's beam combination (1 + Σ p³) is so flat that the few beams which do see
    a doorway cannot pull it back. The product of beam likelihoods, softened by an exponent
    of 0.1 against correlated beams, keeps it within centimetres, with motion noise of a
    prior for good wheel odometry: α3 = 0.01, a translation error of 10 % (1σ) of each
    increment, since along 8 m of featureless corridor every bit of translation noise
    walks the estimate away unchecked (α3 = 0.05 let it wander 0.3 m there).
    Beams that fit the map for hardly any particle (fewer than one in ten) are skipped
    while the filter tracks (nav2's beam skipping): a door or cupboard the prediction has
    open but the laser finds shut would otherwise line up with the frame beside it at a
    pose 0.3 m off. Not one in three, nav2's default: along a featureless corridor the few
    beams that see a doorway fit only the particles that are right, and are the ones that
    hold the estimate.
    Random particles are injected only when the likelihood drops by more than
    ``recovery_threshold``: injecting at every dip kept KLD sampling at its 10 000-particle
    maximum, too slow to use every scan at a 10× real-time factor (and skipped scans cost
    accuracy), where tracking needs the minimum, 500.
    """
    return MclConfig(
        min_particles=500,
        max_particles=10000,
        update_min_d_m=0.1,
        update_min_a_rad=0.1,
        recovery_alpha_slow=0.001,
        recovery_alpha_fast=0.1,
        recovery_threshold=RECOVERY_THRESHOLD,
        global_particles=100000,
        motion=OdometryMotionConfig(0.05, 0.05, 0.01, 0.05),
        sensor=SensorModelConfig(sigma_hit_m=0.2, max_beams=30, combine="product",
                                 product_exponent=0.1, beam_skip_distance_m=0.3,
                                 beam_skip_threshold=0.1),
    )


@dataclass(frozen=True)
class LocaliserConfig:
    """The localiser's settings.

    Attributes:
        initial_pose: base_link's start pose (x_m, y_m, yaw_rad) in the map frame,
            applied when the first map arrives; None: wait for an initial pose (or
            localise globally, below).
        initial_std: standard deviations (m, m, rad) of the initial particle spread.
        global_localisation: with no initial_pose, spread particles over the free
            space of the first map.
        pose_period_s: between filter corrections, give the odometry-propagated pose at
            most this often (0: for every scan; < 0: only after corrections).
        particles_period_s: give the particles at most this often (< 0: never).
        max_odom_age_s: a scan whose latest earlier odometry is older is dropped.
        odom_buffer_s: odometry history kept.
        field_workers: threads for the likelihood-field build.
        mcl: the filter (nav2_amcl parameter names, see MclConfig); by default
            :func:`default_mcl`.
        likelihood: how a map becomes a likelihood field.
        recent_obstacles_s: cells that any map applied within this many seconds
            before a new map's stamp had occupied also count as obstacles in the new
            map's likelihood field (0: only the new map's own). A prediction (§III-B)
            gives a door its most likely state, and the scan may see the other one;
            across the day's predictions each such cell is occupied in some, so a beam
            ending on a door that the prediction has open is not scored as a miss.
            Beams that pass through an open door are not affected: the likelihood
            field only looks at endpoints.
    """

    initial_pose: tuple[float, float, float] | None = None
    initial_std: tuple[float, float, float] = (0.25, 0.25, math.radians(15.0))
    global_localisation: bool = False
    pose_period_s: float = 0.1
    particles_period_s: float = 1.0
    max_odom_age_s: float = 0.5
    odom_buffer_s: float = 5.0
    field_workers: int = 1
    mcl: MclConfig = field(default_factory=default_mcl)
    likelihood: LikelihoodFieldConfig = field(default_factory=LikelihoodFieldConfig)
    recent_obstacles_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.recent_obstacles_s) and self.recent_obstacles_s >= 0):
            raise ValueError("recent_obstacles_s must be finite and >= 0")
        if any(not (math.isfinite(s) and s >= 0) for s in self.initial_std):
            raise ValueError("initial_std must be finite and >= 0")
        if self.max_odom_age_s <= 0 or self.odom_buffer_s <= 0:
            raise ValueError("max_odom_age_s and odom_buffer_s must be > 0")
        if self.field_workers < 1:
            raise ValueError("field_workers must be >= 1")


@dataclass(frozen=True, eq=False)
class StampedPose:
    """base_link in the map frame at ``t_s``: (3,) pose and (3, 3) covariance over
    (x_m, y_m, yaw_rad); ``corrected`` when the scan at ``t_s`` corrected the filter,
    otherwise the last correction carried forward by odometry."""

    t_s: float
    pose: FloatArray
    covariance: FloatArray
    corrected: bool


@dataclass
class ScanOutputs(Outputs):
    """What one scan produced: a pose and the particles (N, 3) to publish, if any."""

    pose: StampedPose | None = None
    particles: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class PreparedMap:
    """A map ready to be swapped in; ``field`` is None when it equals the map in use.
    ``occupied`` is the map's own (H, W) obstacle mask and ``t_s`` its stamp, which
    :meth:`Localiser.on_map` remembers for ``recent_obstacles_s``."""

    digest: bytes
    geometry: MapGeometry
    field: LikelihoodField | None
    t_s: float = math.nan
    occupied: npt.NDArray[np.bool_] | None = None


@dataclass(frozen=True, eq=False)
class _Estimate:
    pose: FloatArray
    covariance: FloatArray
    odom: FloatArray  # the odometry pose the estimate belongs to


def map_digest(cells: npt.NDArray[np.int8], geometry: MapGeometry) -> bytes:
    """A digest of a map's cells and geometry, to recognise a republished map."""
    meta = np.asarray([*cells.shape, geometry.resolution_m, *geometry.origin], float)
    return hashlib.blake2b(cells.tobytes() + meta.tobytes(), digest_size=16).digest()


class Localiser:
    """Monte Carlo localisation driven by events; see the module docstring."""

    def __init__(self, config: LocaliserConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        #: Odometry by stamp; a shell may wait on it for the sample of a scan.
        self.odom = OdomBuffer(config.odom_buffer_s)
        self._mcl: MonteCarloLocaliser | None = None
        self._est: _Estimate | None = None
        self._pending_init: tuple[FloatArray, FloatArray] | None = None
        self._pending_global = False
        if config.initial_pose is not None:
            self._pending_init = (np.asarray(config.initial_pose, float), self._default_cov())
        elif config.global_localisation:
            self._pending_global = True
        self._digest: bytes | None = None
        # (stamp, geometry, obstacle mask) of the maps applied, newest last.
        self._recent: list[tuple[float, MapGeometry, npt.NDArray[np.bool_]]] = []
        self._last_pose_t: float | None = None
        self._last_particles_t: float | None = None
        self.maps_applied = 0
        self.maps_unchanged = 0
        self.scans_processed = 0
        self.corrections = 0

    @property
    def mcl(self) -> MonteCarloLocaliser | None:
        """The filter, once the first map has arrived."""
        return self._mcl

    @property
    def initialised(self) -> bool:
        return self._mcl is not None and self._mcl.n_particles > 0

    def _default_cov(self) -> FloatArray:
        return np.diag(np.square(np.asarray(self.config.initial_std, dtype=float)))

    # ------------------------------------------------------------------ events
    def on_odom(self, sample: OdomSample) -> None:
        self.odom.add(sample)

    def prepare_map(self, cells: npt.NDArray[np.int8], geometry: MapGeometry,
                    t_s: float = math.nan) -> PreparedMap:
        """Build a map's likelihood field, unless it is the map in use. Changes nothing.

        Args:
            cells: OccupancyGrid values (−1, 0..100) of ``geometry``'s shape.
            t_s: the map's stamp (Unix s), for ``recent_obstacles_s``; NaN: no stamp,
                and the maps remembered are not used.

        Raises:
            ValueError: if ``cells`` does not match ``geometry``.
        """
        digest = map_digest(cells, geometry)
        if digest == self._digest:
            return PreparedMap(digest, geometry, None, t_s)
        occupied = None
        if self.config.recent_obstacles_s > 0:
            occupied = classify_cells(np.asarray(cells).reshape(geometry.shape),
                                      self.config.likelihood) == 1
        fld = build_likelihood_field(cells, geometry, self.config.likelihood,
                                     self.config.field_workers, self._recent_obstacles(geometry, t_s))
        return PreparedMap(digest, geometry, fld, t_s, occupied)

    def _recent_obstacles(self, geometry: MapGeometry, t_s: float) -> npt.NDArray[np.bool_] | None:
        """The union of the remembered maps' obstacles within the span before ``t_s``."""
        span = self.config.recent_obstacles_s
        if span <= 0 or not math.isfinite(t_s):
            return None
        masks = [m for t, g, m in self._recent if g == geometry and t_s - span <= t <= t_s]
        if not masks:
            return None
        return np.logical_or.reduce(masks)

    def _remember(self, prepared: PreparedMap) -> None:
        span = self.config.recent_obstacles_s
        if span <= 0 or prepared.occupied is None or not math.isfinite(prepared.t_s):
            return
        t = prepared.t_s
        # A map of another geometry, or stamps that jumped back (a replayed clock),
        # start the memory afresh.
        self._recent = [r for r in self._recent
                        if r[1] == prepared.geometry and t - span <= r[0] <= t]
        self._recent.append((t, prepared.geometry, prepared.occupied))

    def on_map(self, prepared: PreparedMap) -> Outputs:
        """Swap in a prepared map; the particles stay where they are."""
        out = Outputs()
        if prepared.field is None or prepared.digest == self._digest:
            self.maps_unchanged += 1
            return out
        if self._mcl is None:
            self._mcl = MonteCarloLocaliser(prepared.field, self.config.mcl, self._rng)
        else:
            self._mcl.set_map(prepared.field)
        self._digest = prepared.digest
        self._remember(prepared)
        self.maps_applied += 1
        mcl = self._mcl
        if self._pending_init is not None:
            if not mcl.initialise(*self._pending_init):
                out.drop("bad_initial_pose", "initialise refused the pose")
            self._pending_init = None
        elif self._pending_global:
            if mcl.global_localisation():
                out.info(f"global localisation: {mcl.n_particles} particles over free space")
            else:
                out.warning("global localisation impossible: the map has no free cell")
            self._pending_global = False
        return out

    def on_initial_pose(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> Outputs:
        """(Re)initialise at ``pose`` (map frame) with ``covariance``: (3, 3) over
        (x, y, yaw), or ROS's 6 × 6 (flat 36). An all-zero covariance means "not given"
        and the configured ``initial_std`` is used."""
        out = Outputs()
        p = np.asarray(pose, dtype=float).reshape(-1)
        c = np.asarray(covariance, dtype=float).reshape(-1)
        if p.size != 3 or c.size not in (9, 36) or not (np.all(np.isfinite(p))
                                                        and np.all(np.isfinite(c))):
            out.drop("bad_initial_pose", "non-finite pose or covariance")
            return out
        cov = covariance_from_ros(c) if c.size == 36 else c.reshape(3, 3)
        if not np.any(cov):
            cov = self._default_cov()
        self._est = None
        if self._mcl is None:
            self._pending_init, self._pending_global = (p, cov), False
        else:
            self._mcl.initialise(p, cov)
        out.info(f"initial pose ({p[0]:.2f}, {p[1]:.2f}, {math.degrees(p[2]):.1f} deg)")
        return out

    def on_scan(self, scan: LaserScan, t_s: float) -> ScanOutputs:
        """One scan stamped ``t_s``: move the filter by the odometry since the last one
        and correct it when the gating says so."""
        out = ScanOutputs()
        if not scan.usable() or scan.size == 0:
            out.drop("bad_scan", "unusable scan metadata or no beams")
            return out
        mcl = self._mcl
        if mcl is None:
            out.drop("no_map", "scan before any map")
            return out
        odom = self.odom.for_scan(t_s, self.config.max_odom_age_s)
        if isinstance(odom, Drop):
            out.add_drop(odom)
            return out
        if not scan.hit_mask().any():
            # Its measurement is dropped; the odometry still moves the particles.
            out.drop("no_returns", "scan without a usable beam")
        if mcl.n_particles == 0:
            out.drop("not_initialised", "no initial pose yet")
            return out
        corrected = mcl.update(odom.pose, scan)
        self.scans_processed += 1
        if corrected:
            self.corrections += 1
            e = mcl.estimate()
            if e is not None:
                self._est = _Estimate(e.pose.copy(), e.covariance.copy(), odom.pose.copy())
        est = self._est
        if est is None:
            return out
        if corrected and self._due(self._last_particles_t, self.config.particles_period_s, t_s):
            out.particles = mcl.particles
            self._last_particles_t = t_s
        if corrected or self._due(self._last_pose_t, self.config.pose_period_s, t_s):
            pose = est.pose if corrected else compose(est.pose, relative(est.odom, odom.pose))
            out.pose = StampedPose(t_s, pose, est.covariance, corrected)
            self._last_pose_t = t_s
        return out

    @staticmethod
    def _due(last_t: float | None, period_s: float, t_s: float) -> bool:
        """Whether an output rate-limited to ``period_s`` (< 0: never) is due at ``t_s``;
        a stamp before the last one (a clock jump back) is due at once."""
        if period_s < 0:
            return False
        return last_t is None or t_s - last_t >= period_s or t_s < last_t
