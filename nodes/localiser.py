"""The localiser node: Monte Carlo localisation on the predicted map (§III-A).

Subscribes ``{ns}/scan``, ``{ns}/odom``, ``{ns}/map`` (latched) and ``{ns}/initialpose``;
publishes ``{ns}/pose`` (PoseWithCovarianceStamped, base_link in the map frame, 6×6
covariance) and ``{ns}/particles`` (PoseArray, rate-limited). The filter itself is
:class:`fremen.localisation.mcl.MonteCarloLocaliser`; this node decodes, calls it,
encodes and publishes.

* Motion: each scan is paired with the latest odometry at or before its stamp (no
  interpolation); the filter's update_min_d / update_min_a gating decides whether the
  scan corrects the filter.
* Pose output: after every correction the filter's estimate, stamped with the scan's
  time; between corrections the last estimate carried forward by the odometry since,
  at most every ``pose_period_s`` (0: for every scan), so that consumers get a pose at
  scan rate as TF would give them in ROS.
* Map replacement: every new ``{ns}/map`` (a new prediction) is turned into a
  likelihood field on a background thread and swapped in with ``set_map``; the
  particles are kept. A map whose cells and geometry equal the current one's is not
  rebuilt (the map server republishes its prediction periodically).
* Bad input (a malformed message, a scan before any map or before initialisation, a
  scan without odometry, non-finite poses) is counted in ``drops`` and dropped.

Scans are processed on one worker thread; when it falls behind, only the newest scan
waiting is kept (``scans_skipped`` counts the others), because odometry carries the
motion across a skipped scan anyway.
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fremen.localisation.common import compose, relative
from fremen.localisation.likelihood import (
    LikelihoodField,
    LikelihoodFieldConfig,
    build_likelihood_field,
)
from fremen.localisation.mcl import (
    MclConfig,
    MonteCarloLocaliser,
    covariance_from_ros,
    ros_pose_covariance,
)
from fremen.localisation.stamped import OdomBuffer, OdomSample
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.inputs import (
    MAP_FRAMES,
    Mailbox,
    geometry_of_grid,
    odom_sample,
    pose_of,
    scan_of,
)
from nodes.runtime.node import Node


# ---------------------------------------------------------------------- config
@dataclass(frozen=True)
class LocaliserConfig:
    """Settings of the localiser node (``nodes.localiser`` in a stack config).

    Attributes:
        initial_pose: base_link's start pose (x_m, y_m, yaw_rad) in the map frame,
            applied when the first map arrives; None: wait for ``{ns}/initialpose``
            (or localise globally, below).
        initial_std: standard deviations (m, m, rad) of the initial particle spread.
        global_localisation: with no initial_pose, spread particles over the free
            space of the first map.
        laser_pose: the laser in base_link (x_m, y_m, yaw_rad).
        pose_period_s: between filter corrections, publish the odometry-propagated
            pose at most this often (0: for every scan; < 0: only after corrections).
        particles_period_s: publish ``{ns}/particles`` at most this often (< 0: never).
        max_odom_age_s: a scan whose latest earlier odometry is older is dropped.
        odom_wait_s: wait this long for odometry stamped at or after a scan (it may
            arrive after the scan), then use the latest at or before the scan.
        odom_buffer_s: odometry history kept.
        field_workers: threads for the likelihood-field build.
        seed: the filter's random seed (None: from the OS).
        mcl: the filter (nav2_amcl parameter names, see MclConfig).
        likelihood: how a map becomes a likelihood field.
    """

    initial_pose: tuple[float, float, float] | None = None
    initial_std: tuple[float, float, float] = (0.25, 0.25, math.radians(15.0))
    global_localisation: bool = False
    laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pose_period_s: float = 0.1
    particles_period_s: float = 1.0
    max_odom_age_s: float = 0.5
    odom_wait_s: float = 0.1
    odom_buffer_s: float = 5.0
    field_workers: int = 1
    seed: int | None = None
    mcl: MclConfig = field(default_factory=MclConfig)
    likelihood: LikelihoodFieldConfig = field(default_factory=LikelihoodFieldConfig)

    def __post_init__(self) -> None:
        if any(not (math.isfinite(s) and s >= 0) for s in self.initial_std):
            raise ValueError("initial_std must be finite and >= 0")
        if self.max_odom_age_s <= 0 or self.odom_buffer_s <= 0 or self.odom_wait_s < 0:
            raise ValueError("max_odom_age_s and odom_buffer_s must be > 0, odom_wait_s >= 0")
        if self.field_workers < 1:
            raise ValueError("field_workers must be >= 1")


@dataclass(frozen=True)
class _Estimate:
    pose: np.ndarray
    covariance: np.ndarray
    odom: np.ndarray  # the odometry pose the estimate belongs to


# ---------------------------------------------------------------------- node
class LocaliserNode(Node):
    def __init__(self, stack: StackConfig, cfg: LocaliserConfig, name: str = "localiser") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        self._rng = np.random.default_rng(cfg.seed)
        self._lock = threading.Lock()  # the filter and the estimate
        self.mcl: MonteCarloLocaliser | None = None
        self._est: _Estimate | None = None
        self._pending_init: tuple[np.ndarray, np.ndarray] | None = None
        self._pending_global = False
        if cfg.initial_pose is not None:
            self._pending_init = (np.asarray(cfg.initial_pose, float), self._default_cov())
        elif cfg.global_localisation:
            self._pending_global = True
        self._map_digest: bytes | None = None
        self._last_pose_pub: float | None = None
        self._last_particles_pub: float | None = None
        # Counters, for logs and tests.
        self.maps_applied = 0
        self.maps_unchanged = 0
        self.scans_processed = 0
        self.corrections = 0
        self.last_field_build_s = math.nan
        self.odom = OdomBuffer(cfg.odom_buffer_s)
        self._scans: Mailbox[Any] = Mailbox()
        self._maps: Mailbox[Any] = Mailbox()
        self.pose_pub = self.publisher(keys.POSE)
        self.particles_pub = self.publisher(keys.PARTICLES)
        self.subscribe(keys.ODOM, self.on_odom)
        self.subscribe(keys.SCAN, self.on_scan)
        self.subscribe(keys.INITIAL_POSE, self.on_initial_pose)
        self.subscribe(keys.MAP, self.on_map, latched=True)
        self.consume(self._scans, self.process_scan, "filter")
        self.spawn(self._map_loop, "field")

    @property
    def scans_skipped(self) -> int:
        return self._scans.replaced

    def _default_cov(self) -> np.ndarray:
        return np.diag(np.square(np.asarray(self.cfg.initial_std, dtype=float)))

    # ------------------------------------------------------------------ inputs
    def on_odom(self, msg: Any) -> None:
        s = odom_sample(msg)
        if s is None:
            self.drops.drop("bad_odom", "non-finite odometry")
            return
        self.odom.add(s)

    def on_scan(self, msg: Any) -> None:
        self._scans.put(msg)

    def on_map(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_map", f"map in frame {msg.header.frame_id!r}")
            return
        try:
            messages.grid_of(msg)
        except messages.MessageError as exc:
            self.drops.drop("bad_map", str(exc))
            return
        self._maps.put(msg)

    def on_initial_pose(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_initial_pose", f"frame {msg.header.frame_id!r}, expected map")
            return
        pose = pose_of(msg.pose.pose)
        cov36 = np.asarray(msg.pose.covariance, dtype=float)
        if cov36.size != 36 or not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov36))):
            self.drops.drop("bad_initial_pose", "non-finite pose or covariance")
            return
        cov = covariance_from_ros(cov36)
        if not np.any(cov):
            cov = self._default_cov()  # an all-zero covariance means "not given"
        with self._lock:
            self._est = None
            if self.mcl is None:
                self._pending_init, self._pending_global = (pose, cov), False
            else:
                self.mcl.initialise(pose, cov)
        self.log.info("initial pose (%.2f, %.2f, %.1f deg)", pose[0], pose[1],
                      math.degrees(pose[2]))

    # ------------------------------------------------------------------ map
    def _map_loop(self) -> None:
        while not self.stopping:
            msg = self._maps.get(0.2)
            if msg is None:
                continue
            try:
                self.apply_map(msg)
            except Exception as exc:  # a bad map must not stop the thread
                self.drops.drop("bad_map", repr(exc))
                self.log.exception("map not applied")

    def apply_map(self, msg: Any) -> None:
        cells, res, origin, stamp = messages.grid_of(msg)
        digest = hashlib.blake2b(
            cells.tobytes() + np.asarray([*cells.shape, res, *origin], float).tobytes(),
            digest_size=16,
        ).digest()
        if digest == self._map_digest:
            self.maps_unchanged += 1
            return
        geo = geometry_of_grid(cells, res, origin)
        t0 = time.perf_counter()
        fld = build_likelihood_field(cells, geo, self.cfg.likelihood, self.cfg.field_workers)
        self.last_field_build_s = time.perf_counter() - t0
        self._swap_in(fld)
        self._map_digest = digest
        self.maps_applied += 1
        self.log.info("map %dx%d @ %.3f m (stamp %.1f) in use; field built in %.0f ms",
                      geo.width, geo.height, res, stamp, 1e3 * self.last_field_build_s)

    def _swap_in(self, fld: LikelihoodField) -> None:
        with self._lock:
            if self.mcl is None:
                self.mcl = MonteCarloLocaliser(fld, self.cfg.mcl, self._rng)
            else:
                self.mcl.set_map(fld)  # the particles stay where they are
            if self._pending_init is not None:
                if not self.mcl.initialise(*self._pending_init):
                    self.drops.drop("bad_initial_pose", "initialise refused the pose")
                self._pending_init = None
            elif self._pending_global:
                if self.mcl.global_localisation():
                    self.log.info("global localisation: %d particles over free space",
                                  self.mcl.particles.shape[0])
                else:
                    self.log.warning("global localisation impossible: the map has no free cell")
                self._pending_global = False

    # ------------------------------------------------------------------ filter
    def process_scan(self, msg: Any) -> None:
        t = messages.stamp_to_s(msg.header.stamp)
        scan = scan_of(msg, self.cfg.laser_pose)
        if not scan.usable() or scan.size == 0:
            self.drops.drop("bad_scan", "unusable scan metadata or no beams")
            return
        if self.mcl is None:
            self.drops.drop("no_map", "scan before any map")
            return
        self.odom.wait_for(t, self.cfg.odom_wait_s)
        odom = self.odom.for_scan(t, self.cfg.max_odom_age_s)
        if not isinstance(odom, OdomSample):
            self.drops.drop(odom.reason, odom.detail)
            return
        if not scan.hit_mask().any():
            # Its measurement is dropped; the odometry still moves the particles.
            self.drops.drop("no_returns", "scan without a usable beam")
        with self._lock:
            mcl = self.mcl
            if mcl.particles.shape[0] == 0:
                self.drops.drop("not_initialised", "no initial pose yet")
                return
            corrected = mcl.update(odom.pose, scan)
            self.scans_processed += 1
            if corrected:
                self.corrections += 1
                e = mcl.estimate()
                if e is not None:
                    self._est = _Estimate(e.pose.copy(), e.covariance.copy(), odom.pose.copy())
            est = self._est
            particles = (
                mcl.particles if corrected and self._particles_due(t) else None
            )
        if est is None:
            return
        if corrected or self._pose_due(t):
            pose = est.pose if corrected else compose(est.pose, relative(est.odom, odom.pose))
            self.publish_pose(t, pose, est.covariance)
        if particles is not None:
            self.publish_particles(t, particles)

    def _pose_due(self, t: float) -> bool:
        p = self.cfg.pose_period_s
        if p < 0:
            return False
        return self._last_pose_pub is None or t - self._last_pose_pub >= p or t < self._last_pose_pub

    def _particles_due(self, t: float) -> bool:
        p = self.cfg.particles_period_s
        if p < 0:
            return False
        last = self._last_particles_pub
        if last is None or t - last >= p or t < last:
            self._last_particles_pub = t
            return True
        return False

    # ------------------------------------------------------------------ outputs
    def publish_pose(self, t: float, pose: np.ndarray, cov3: np.ndarray) -> None:
        m = messages
        pwc = m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(float(pose[0]), float(pose[1]), float(pose[2])),
            covariance=ros_pose_covariance(cov3).ravel(),
        )
        self.pose_pub.put(m.msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
            header=m.header(t, "map"), pose=pwc))
        self._last_pose_pub = t

    def publish_particles(self, t: float, particles: np.ndarray) -> None:
        m = messages
        poses = [m.pose(float(p[0]), float(p[1]), float(p[2])) for p in particles]
        self.particles_pub.put(m.msg_class("geometry_msgs/msg/PoseArray")(
            header=m.header(t, "map"), poses=poses))


def run(stack: StackConfig, name: str = "localiser") -> None:
    cfg = stack.node_config(name, LocaliserConfig)
    LocaliserNode(stack, cfg, name).spin()
