"""The mapper node: one patrol map per patrol (§III-A, §III-B), or the bootstrap map.

Patrol mode (the paper's method). Mapping starts and stops on ``{ns}/patrol/state``
(its ``mapping`` flag). Scans are inserted at the localiser's pose, used as odometry
the way the paper feeds AMCL's pose into gmapping: each ``{ns}/pose`` gives the
map→odom correction ``T = pose ⊕ odom(stamp)⁻¹``, and a scan at time t is inserted at
``T ⊕ odom(t)`` (odometry at or before t, T of the pose stamped nearest t, waiting
``pose_wait_s`` for the localiser to answer the scan), as TF would compose it in ROS. An optional
local scan-to-map alignment (``align``) corrects small residual noise. The patrol map's
geometry (shape, resolution, origin) is taken from the latched ``{ns}/map`` when the
patrol starts, so every patrol-map cell is exactly one FreMEn cell.

When the patrol ends the node waits until the robot has been still (odometry twist
below ``still_linear_mps`` / ``still_angular_radps``) for ``still_time_s``, then sends
the thresholded map (0 / 100 / −1, stamped with the patrol's end time) to
``{ns}/map/integrate``, logs the IntegrationResult, and publishes it on
``{ns}/patrol_map``. The query goes first: the map server dedups the published copy by
its stamp, so the map is integrated once.

Bootstrap mode (``mode: bootstrap``). For the very first map, when there is no grid
yet: odometry plus correlative scan matching (:class:`fremen.mapping.BootstrapMapper`)
on a configured geometry (``shape_hw``, ``resolution_m``, ``origin``), starting at
``initial_pose``; mapping starts on ``{ns}/patrol/state`` or at once with ``autostart``,
and the map is published the same way when mapping stops.

Scans are inserted only after the pose moved ``insert_min_d_m`` or turned
``insert_min_a_rad`` (gmapping's linearUpdate / angularUpdate). Bad input is counted in
``drops`` and dropped.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from fremen.localisation.common import MapGeometry, compose, relative, wrap_angle
from fremen.localisation.stamped import OdomBuffer, OdomSample, StampedBuffer
from fremen.mapping import (
    BootstrapConfig,
    BootstrapMapper,
    OccupancyMapper,
    OccupancyMapperConfig,
    ScanMatchConfig,
    align_to_map,
)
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
from nodes.runtime.node import Node, ServiceError, call


def _align_default() -> ScanMatchConfig:
    return ScanMatchConfig(search_xy_m=0.1, search_yaw_rad=math.radians(2.0))


@dataclass(frozen=True)
class MapperConfig:
    """Settings of the mapper node (``nodes.mapper`` in a stack config).

    Attributes:
        mode: ``patrol`` (scans at the localiser's pose, the FreMEn grid's geometry) or
            ``bootstrap`` (odometry + scan matching on the configured geometry).
        laser_pose: the laser in base_link (x_m, y_m, yaw_rad).
        insert_min_d_m, insert_min_a_rad: insert a scan only after this much motion.
        max_usable_range_m: beams are used for mapping up to this range only (gmapping's
            maxUrange): longer readings count as no return within it, so they clear
            free space but mark no obstacle. Far, grazing beams smear walls by
            range × heading error. None: the scan's range_max.
        max_yaw_rate_radps: skip scans taken while the odometry reports a faster turn
            (a few ms of scan/odometry skew while turning put far endpoints in the
            wrong cells). None: no limit.
        max_pose_age_s: patrol mode: a scan further than this from the latest
            localiser pose's stamp is dropped.
        pose_wait_s: patrol mode: wait this long for a localiser pose stamped at or
            after a scan (the localiser answers a scan after seeing it); then the pose
            nearest the scan's stamp is used.
        max_odom_age_s: a scan whose latest earlier odometry is older is dropped.
        odom_wait_s: wait this long for odometry stamped at or after a scan.
        odom_buffer_s: odometry history kept.
        still_time_s: after the patrol, the robot must be still this long (§III-B).
        still_linear_mps, still_angular_radps: "still" is a twist below both.
        align: patrol mode: align each scan to the map so far before inserting it.
        align_match: the alignment's (small) search window.
        occupancy: the inverse sensor model and the output thresholds.
        integrate: send the finished map to ``{ns}/map/integrate``.
        integrate_timeout_s: how long to wait for the map server's reply.
        autostart: bootstrap mode: start mapping at start-up, not on patrol/state.
        shape_hw, resolution_m, origin: bootstrap mode: the grid to build (the map
            server's new grid must have the same geometry to integrate it).
        initial_pose: bootstrap mode: base_link's first pose in the map frame.
        bootstrap_match: bootstrap mode: the scan matcher.
        bootstrap_min_score: bootstrap mode: matches below this keep the odometry.
    """

    mode: Literal["patrol", "bootstrap"] = "patrol"
    laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    insert_min_d_m: float = 0.1
    insert_min_a_rad: float = 0.1
    max_usable_range_m: float | None = None
    max_yaw_rate_radps: float | None = None
    max_pose_age_s: float = 1.0
    pose_wait_s: float = 0.2
    max_odom_age_s: float = 0.5
    odom_wait_s: float = 0.1
    odom_buffer_s: float = 10.0
    still_time_s: float = 2.0
    still_linear_mps: float = 0.01
    still_angular_radps: float = 0.01
    align: bool = False
    align_match: ScanMatchConfig = field(default_factory=_align_default)
    occupancy: OccupancyMapperConfig = field(default_factory=OccupancyMapperConfig)
    integrate: bool = True
    integrate_timeout_s: float = 30.0
    autostart: bool = False
    shape_hw: tuple[int, int] | None = None
    resolution_m: float = 0.05
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bootstrap_match: ScanMatchConfig = field(default_factory=ScanMatchConfig)
    bootstrap_min_score: float = 0.2

    def __post_init__(self) -> None:
        if self.mode == "bootstrap" and self.shape_hw is None:
            raise ValueError("mode bootstrap needs shape_hw (and resolution_m, origin)")
        if self.autostart and self.mode != "bootstrap":
            raise ValueError("autostart is for mode bootstrap only")
        if self.still_time_s < 0 or self.insert_min_d_m < 0 or self.insert_min_a_rad < 0:
            raise ValueError("still_time_s and the insertion thresholds must be >= 0")
        if self.max_usable_range_m is not None and not self.max_usable_range_m > 0:
            raise ValueError("max_usable_range_m must be > 0")
        if self.max_pose_age_s <= 0 or self.max_odom_age_s <= 0 or self.odom_buffer_s <= 0:
            raise ValueError("max_pose_age_s, max_odom_age_s and odom_buffer_s must be > 0")


@dataclass
class PatrolRun:
    """One patrol's mapping state."""

    patrol_id: int
    started_s: float
    mapper: OccupancyMapper | None = None
    boot: BootstrapMapper | None = None
    last_insert: np.ndarray | None = None  # pose (patrol) or odometry (bootstrap)
    ended_s: float | None = None

    @property
    def scans(self) -> int:
        m = self.boot.mapper if self.boot is not None else self.mapper
        return 0 if m is None else m.scans_inserted

    @property
    def occupancy(self) -> OccupancyMapper | None:
        return self.boot.mapper if self.boot is not None else self.mapper


class MapperNode(Node):
    def __init__(self, stack: StackConfig, cfg: MapperConfig, name: str = "mapper") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        self._lock = threading.Lock()
        self.odom = OdomBuffer(cfg.odom_buffer_s)
        self._scans: Mailbox[Any] = Mailbox()
        self._geometry: MapGeometry | None = None
        # T_map_odom from each localiser pose, by the pose's stamp.
        self._map_odom: StampedBuffer[np.ndarray] = StampedBuffer(cfg.odom_buffer_s)
        self._run: PatrolRun | None = None
        self._ending: PatrolRun | None = None
        self._still_since: float | None = None
        self._last_odom_t: float | None = None
        self._mapping = False
        self.last_result: Any = None
        self.last_patrol_map: Any = None
        self.patrol_maps = 0
        self.scans_processed = 0
        self.scans_turning = 0
        self.patrol_map_pub = self.publisher(keys.PATROL_MAP)
        self.subscribe(keys.ODOM, self.on_odom)
        self.subscribe(keys.SCAN, self.on_scan)
        self.subscribe(keys.PATROL_STATE, self.on_patrol_state, latched=False)
        if cfg.mode == "patrol":
            self.subscribe(keys.POSE, self.on_pose)
            self.subscribe(keys.MAP, self.on_map, latched=True)
        else:
            h, w = cfg.shape_hw or (0, 0)
            self._geometry = MapGeometry((h, w), cfg.resolution_m, cfg.origin)
            if cfg.autostart:
                self._start(0, self.now())
        self.consume(self._scans, self.process_scan, "insert")
        self.every(0.05, self._check_finish, "finish")

    # ------------------------------------------------------------------ inputs
    def on_odom(self, msg: Any) -> None:
        s = odom_sample(msg)
        if s is None:
            self.drops.drop("bad_odom", "non-finite odometry")
            return
        self.odom.add(s)
        still = abs(s.v_mps) < self.cfg.still_linear_mps and abs(s.w_radps) < self.cfg.still_angular_radps
        with self._lock:
            if not still:
                self._still_since = None
            elif self._still_since is None or s.t_s < self._still_since:
                self._still_since = s.t_s
            self._last_odom_t = s.t_s if self._last_odom_t is None else max(self._last_odom_t, s.t_s)

    def on_scan(self, msg: Any) -> None:
        if self._mapping:
            self._scans.put(msg)

    def on_map(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_map", f"map in frame {msg.header.frame_id!r}")
            return
        try:
            cells, res, origin, _ = messages.grid_of(msg)
        except messages.MessageError as exc:
            self.drops.drop("bad_map", str(exc))
            return
        geo = geometry_of_grid(cells, res, origin)
        with self._lock:
            if geo != self._geometry:
                self.log.info("map geometry %dx%d @ %.3f m, origin %s", geo.width, geo.height,
                              res, tuple(round(v, 3) for v in origin))
            self._geometry = geo

    def on_pose(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_pose", f"pose in frame {msg.header.frame_id!r}")
            return
        pose = pose_of(msg.pose.pose)
        if not np.all(np.isfinite(pose)):
            self.drops.drop("bad_pose", "non-finite pose")
            return
        t = messages.stamp_to_s(msg.header.stamp)
        odom = self.odom.at_or_before(t)
        if odom is None:
            self.drops.drop("pose_without_odom", f"no odometry at or before {t:.3f}")
            return
        # T_map_odom = pose ⊕ odom⁻¹: the localiser's correction of the odometry.
        t_map_odom = compose(pose, relative(odom.pose, np.zeros(3)))
        self._map_odom.add(t, t_map_odom)

    def on_patrol_state(self, msg: Any) -> None:
        t = messages.stamp_to_s(msg.header.stamp)
        if not (math.isfinite(t) and t > 0):
            t = self.now()
        mapping = bool(msg.mapping)
        if mapping and not self._mapping:
            self._start(int(msg.patrol_id), t)
        elif not mapping and self._mapping:
            self._end(t)

    # ------------------------------------------------------------------ patrol life cycle
    def _start(self, patrol_id: int, t: float) -> None:
        with self._lock:
            if self._ending is not None:
                self.log.warning("patrol %d started before patrol %d's map was sent "
                                 "(the robot never stood still): that map is discarded",
                                 patrol_id, self._ending.patrol_id)
                self.drops.drop("patrol_interrupted", f"patrol {self._ending.patrol_id}")
                self._ending = None
            run = PatrolRun(patrol_id, t)
            if self.cfg.mode == "bootstrap" and self._geometry is not None:
                run.boot = BootstrapMapper(
                    self._geometry,
                    BootstrapConfig(self.cfg.occupancy, self.cfg.bootstrap_match,
                                    self.cfg.bootstrap_min_score),
                    initial_pose=self.cfg.initial_pose,
                )
            self._run = run
            self._mapping = True
        self.log.info("patrol %d: mapping started (%s mode)", patrol_id, self.cfg.mode)

    def _end(self, t: float) -> None:
        with self._lock:
            run, self._run = self._run, None
            self._mapping = False
            if run is None:
                return
            run.ended_s = t
            self._ending = run
        self.log.info("patrol %d: mapping stopped after %d scans; waiting for the robot "
                      "to stand still for %.1f s", run.patrol_id, run.scans, self.cfg.still_time_s)

    def _check_finish(self) -> None:
        with self._lock:
            run = self._ending
            if run is None or self._still_since is None or self._last_odom_t is None:
                return
            if self._last_odom_t - self._still_since < self.cfg.still_time_s:
                return
            self._ending = None
        self.finish(run)

    def finish(self, run: PatrolRun) -> None:
        """Send the finished patrol map to the map server, then publish it."""
        occ = run.occupancy
        if occ is None or occ.scans_inserted == 0:
            self.log.warning("patrol %d: no scan was inserted, no patrol map", run.patrol_id)
            return
        g = occ.geometry
        t_end = run.ended_s if run.ended_s is not None else self.now()
        msg = messages.occupancy_grid(occ.occupancy_grid(thresholded=True), g.resolution_m,
                                      g.origin, t_end, "map")
        if self.cfg.integrate:
            try:
                r = call(self.session, self.ns, keys.MAP_INTEGRATE, request=msg,
                         timeout_s=self.cfg.integrate_timeout_s)
                self.last_result = r
                self.log.info("patrol %d map integration: accepted=%s score=%.3f reason=%s "
                              "cells_observed=%d", run.patrol_id, r.accepted, r.score, r.reason,
                              r.cells_observed)
            except ServiceError as exc:
                self.log.warning("patrol %d map not integrated: %s", run.patrol_id, exc)
        self.patrol_map_pub.put(msg)
        self.last_patrol_map = msg
        self.patrol_maps += 1
        self.log.info("patrol %d: published the patrol map (%d scans, %d cells observed)",
                      run.patrol_id, occ.scans_inserted, int(np.count_nonzero(occ.observed)))

    # ------------------------------------------------------------------ insertion
    def _moved(self, last: np.ndarray | None, now: np.ndarray) -> bool:
        if last is None:
            return True
        d = relative(last, now)
        return (math.hypot(d[0], d[1]) >= self.cfg.insert_min_d_m
                or abs(float(wrap_angle(d[2]))) >= self.cfg.insert_min_a_rad)

    def process_scan(self, msg: Any) -> None:
        try:
            self._process_scan(msg)
        finally:
            self.scans_processed += 1

    def _process_scan(self, msg: Any) -> None:
        t = messages.stamp_to_s(msg.header.stamp)
        scan = scan_of(msg, self.cfg.laser_pose)
        if not scan.usable() or scan.size == 0:
            self.drops.drop("bad_scan", "unusable scan metadata or no beams")
            return
        if self.cfg.max_usable_range_m is not None:
            scan = scan.limited(self.cfg.max_usable_range_m)
        self.odom.wait_for(t, self.cfg.odom_wait_s)
        if self.cfg.mode == "patrol":
            # The localiser publishes the pose of a scan after it has seen the scan.
            self._map_odom.wait_for(t, self.cfg.pose_wait_s)
        odom = self.odom.for_scan(t, self.cfg.max_odom_age_s)
        if not isinstance(odom, OdomSample):
            self.drops.drop(odom.reason, odom.detail)
            return
        wmax = self.cfg.max_yaw_rate_radps
        if wmax is not None and abs(odom.w_radps) > wmax:
            self.scans_turning += 1
            return
        with self._lock:
            run = self._run
            if run is None:
                return
            if run.boot is not None:
                if self._moved(run.last_insert, odom.pose):
                    run.boot.add(odom.pose, scan)
                    run.last_insert = odom.pose
                return
            if run.mapper is None:
                if self._geometry is None:
                    self.drops.drop("no_map", "scan before any map: no geometry to map in")
                    return
                run.mapper = OccupancyMapper(self._geometry, self.cfg.occupancy)
            near = self._map_odom.nearest(t)
            if near is None:
                self.drops.drop("no_pose", "scan before any localiser pose")
                return
            t_pose, t_map_odom = near
            if abs(t - t_pose) > self.cfg.max_pose_age_s:
                self.drops.drop("stale_pose", f"localiser pose {t - t_pose:.2f} s from the scan")
                return
            pose = compose(t_map_odom, odom.pose)
            if not self._moved(run.last_insert, pose):
                return
            if self.cfg.align:
                res = align_to_map(run.mapper, scan, pose, self.cfg.align_match)
                if res.matched:
                    pose = res.pose
            run.mapper.insert(scan, pose)
            run.last_insert = pose


def run(stack: StackConfig, name: str = "mapper") -> None:
    cfg = stack.node_config(name, MapperConfig)
    MapperNode(stack, cfg, name).spin()
