"""The patrol mapper's logic: one patrol map per patrol (§III-A, §III-B), or the first map.

Events in, outputs out, in the style of Beluga's ``update(odom, scan) -> optional
estimate``: a node shell decodes its messages, calls these methods, and sends and
publishes what they return. Time is the caller's: the stamps of the inputs (Unix s).

Patrol mode (the paper's method). Scans are inserted at the localiser's pose, used as
odometry the way the paper feeds AMCL's pose into gmapping: each localiser pose gives the
map→odom correction ``T = pose ⊕ odom(stamp)⁻¹`` (:func:`map_to_odom`), and a scan at
time t is inserted at ``T ⊕ odom(t)``, with the odometry at or before t and the T of the
pose stamped nearest t, as TF would compose it in ROS. An optional local scan-to-map
alignment (``align``) corrects small residual noise. The map's geometry is the FreMEn
grid's (:meth:`PatrolMapper.on_map_geometry`), so every patrol-map cell is one grid cell.

Anchoring. Given the structure that never changes (:meth:`PatrolMapper.set_anchor`: the
walls and fixed furniture of the building's plan, with every door leaf and cupboard front
left out), each scan is first matched against it in a small window around the localiser's
pose and inserted at the match. The localiser localises on the prediction, whose doors and
cupboards may be in the wrong state for this patrol: where the laser finds shut what the
prediction has open, the filter is pulled off by centimetres, across the corridor as well
as along it. A map built at those poses has its walls off by as much, the gate cannot see
so small a shift, and once integrated it shifts the model, the next predictions and the
next patrol's poses with it (§III-C's loop, run without an anchor, drifts over a week).
The fixed walls pin the map down across a corridor and in heading, and along it wherever
a door frame, a cupboard side or a corridor's end is in view; along a featureless stretch
the scores are flat and the match keeps the localiser's pose (``prior_weight``). A window
of ±0.15 m and ±2° corrects the localiser's normal error but not a localisation failure
(such a map is still misregistered, and the gate rejects it). Furniture put for good
along a wall is not in the fixed structure: its front matches the wall behind it as well
as the opposite wall matches itself, and anchoring to the front would draw the corridor
twice, a cabinet's depth apart. Such a match has two separate peaks and is refused
(``ambiguity_ratio``): the scan keeps the localiser's pose.

Bootstrap mode. For the very first map, when there is no grid yet: odometry plus
correlative scan matching (:class:`fremen.mapping.BootstrapMapper`) on a configured
geometry, starting at ``initial_pose``.

Either way mapping starts and stops with the patrol (:meth:`PatrolMapper.on_patrol_state`,
or at once with ``autostart`` in bootstrap mode). A scan is inserted only after the pose
moved ``insert_min_d_m`` or turned ``insert_min_a_rad`` (gmapping's linearUpdate /
angularUpdate). When the patrol ends, :meth:`PatrolMapper.tick` hands over the
thresholded map (0 / 100 / −1, stamped with the patrol's end) once the odometry shows the
robot still for ``still_time_s``: the paper integrates a patrol map when the robot stands
still (§III-B). Bad input comes back as drops.

Frames: poses are base_link (x_m, y_m, yaw_rad) in ``map``; odometry is base_link in
``odom``. The buffers :attr:`PatrolMapper.odom` and :attr:`PatrolMapper.map_odom` are
thread-safe, so a shell may wait on them for a scan's inputs; callers serialise the
event methods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from fremen.localisation.common import (
    FloatArray,
    LaserScan,
    MapGeometry,
    compose,
    relative,
    wrap_angle,
)
from fremen.localisation.events import Drop, Outputs
from fremen.localisation.stamped import OdomBuffer, OdomSample, StampedBuffer
from fremen.mapping.occupancy import OccupancyMapper, OccupancyMapperConfig
from fremen.mapping.scanmatch import (
    AnchorField,
    BootstrapConfig,
    BootstrapMapper,
    ScanMatchConfig,
    align_to_map,
    anchor_field,
    match_scan_to_field,
)

__all__ = [
    "MapperOutputs",
    "PatrolMap",
    "PatrolMapper",
    "PatrolMapperConfig",
    "Stillness",
    "map_to_odom",
]


def _align_default() -> ScanMatchConfig:
    return ScanMatchConfig(search_xy_m=0.1, search_yaw_rad=math.radians(2.0))


def _anchor_default() -> ScanMatchConfig:
    return ScanMatchConfig(search_xy_m=0.15, search_yaw_rad=math.radians(2.0),
                           yaw_step_rad=math.radians(0.5), sigma_m=0.05, max_points=120,
                           min_points=20, min_map_cells=50, fine_steps=2, prior_weight=0.02,
                           ambiguity_ratio=0.7)


@dataclass(frozen=True)
class PatrolMapperConfig:
    """The patrol mapper's settings.

    Attributes:
        mode: ``patrol`` (scans at the localiser's pose, the FreMEn grid's geometry) or
            ``bootstrap`` (odometry + scan matching on the configured geometry).
        insert_min_d_m, insert_min_a_rad: insert a scan only after this much motion.
        max_usable_range_m: beams are used for mapping up to this range only (gmapping's
            maxUrange): longer readings count as no return within it, so they clear
            free space but mark no obstacle, because far grazing beams smear walls by
            range × heading error. None: the scan's range_max.
        max_yaw_rate_radps: skip scans taken while the odometry reports a faster turn,
            because a few ms of scan/odometry skew while turning put far endpoints in
            the wrong cells. None: no limit.
        max_pose_age_s: patrol mode: a scan further than this from the nearest localiser
            pose's stamp is dropped.
        max_odom_age_s: a scan whose latest earlier odometry is older is dropped.
        odom_buffer_s: odometry (and correction) history kept.
        still_time_s: after the patrol, the robot must be still this long (§III-B).
        still_linear_mps, still_angular_radps: "still" is a twist below both.
        align: patrol mode: align each scan to the map so far before inserting it.
        align_match: the alignment's (small) search window.
        anchor_match: patrol mode, once :meth:`PatrolMapper.set_anchor` has given the
            fixed structure: the window and score field of the match against it.
        anchor_min_score: an anchor match scoring below this (the mean field value at the
            endpoints: few of them on fixed walls) keeps the localiser's pose.
        occupancy: the inverse sensor model and the output thresholds.
        autostart: bootstrap mode: start mapping at once, not with the patrol.
        shape_hw, resolution_m, origin: bootstrap mode: the grid to build (the map
            server's new grid must have the same geometry to integrate it).
        initial_pose: bootstrap mode: base_link's first pose in the map frame.
        bootstrap_match: bootstrap mode: the scan matcher.
        bootstrap_min_score: bootstrap mode: matches below this keep the odometry.
        pose_faults: fault injection, for testing the gate (§III-C) on the live stack: for
            each listed patrol id, the localiser's poses as this mapper sees them are
            knocked by ``(dx_m, dy_m, dyaw_rad)`` in the robot's frame at the first pose
            of that patrol, as if the localiser had jumped there and tracked on from the
            wrong pose: the patrol map is built misregistered, while the robot itself
            navigates on the true estimate.
    """

    mode: Literal["patrol", "bootstrap"] = "patrol"
    insert_min_d_m: float = 0.1
    insert_min_a_rad: float = 0.1
    max_usable_range_m: float | None = None
    max_yaw_rate_radps: float | None = None
    max_pose_age_s: float = 1.0
    max_odom_age_s: float = 0.5
    odom_buffer_s: float = 10.0
    still_time_s: float = 2.0
    still_linear_mps: float = 0.01
    still_angular_radps: float = 0.01
    align: bool = False
    align_match: ScanMatchConfig = field(default_factory=_align_default)
    anchor_match: ScanMatchConfig = field(default_factory=_anchor_default)
    anchor_min_score: float = 0.2
    occupancy: OccupancyMapperConfig = field(default_factory=OccupancyMapperConfig)
    autostart: bool = False
    shape_hw: tuple[int, int] | None = None
    resolution_m: float = 0.05
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bootstrap_match: ScanMatchConfig = field(default_factory=ScanMatchConfig)
    bootstrap_min_score: float = 0.2
    pose_faults: dict[int, tuple[float, float, float]] = field(default_factory=dict)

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
        if not 0.0 <= self.anchor_min_score <= 1.0:
            # A match's score is a mean field value, in [0, 1]: above 1 no scan would
            # ever be anchored, below 0 every match would be, however poor.
            raise ValueError(f"anchor_min_score must be in [0, 1], not {self.anchor_min_score}")


def map_to_odom(pose: npt.ArrayLike, odom: npt.ArrayLike) -> FloatArray:
    """The map→odom correction ``T = pose ⊕ odom⁻¹`` of a localiser pose (base_link in
    map) and the odometry at its stamp (base_link in odom), so that ``T ⊕ odom = pose``."""
    return compose(pose, relative(odom, np.zeros(3)))


class Stillness:
    """How long the odometry has shown the robot still (twist below both thresholds),
    judged on the samples' stamps."""

    def __init__(self, linear_mps: float, angular_radps: float) -> None:
        self.linear_mps = linear_mps
        self.angular_radps = angular_radps
        self._since: float | None = None
        self._last_t: float | None = None

    def add(self, s: OdomSample) -> None:
        still = abs(s.v_mps) < self.linear_mps and abs(s.w_radps) < self.angular_radps
        if not still:
            self._since = None
        elif self._since is None or s.t_s < self._since:
            self._since = s.t_s
        self._last_t = s.t_s if self._last_t is None else max(self._last_t, s.t_s)

    @property
    def still_for_s(self) -> float | None:
        """Seconds from the first still sample since the last moving one to the newest
        sample; None while the robot moves (or before any odometry)."""
        if self._since is None or self._last_t is None:
            return None
        return self._last_t - self._since


@dataclass(frozen=True, eq=False)
class PatrolMap:
    """A finished patrol map.

    Attributes:
        patrol_id: the patrol it belongs to.
        t_s: its stamp, the patrol's end.
        cells: (H, W) int8 thresholded occupancy: 0 free, 100 occupied, −1 unobserved.
        geometry: the grid's shape, resolution and origin (map frame).
        scans_inserted: scans that went into it.
        cells_observed: cells some beam reached (a cell reached but neither clearly
            free nor occupied is −1 in ``cells``).
        scans_anchored: scans inserted at their match against the fixed structure (the
            others at the localiser's pose).
    """

    patrol_id: int
    t_s: float
    cells: npt.NDArray[np.int8]
    geometry: MapGeometry
    scans_inserted: int
    cells_observed: int
    scans_anchored: int = 0


@dataclass
class MapperOutputs(Outputs):
    """What a tick produced: a finished patrol map to send, if one is due."""

    patrol_map: PatrolMap | None = None


@dataclass
class _Run:
    """One patrol's mapping state."""

    patrol_id: int
    started_s: float
    mapper: OccupancyMapper | None = None
    boot: BootstrapMapper | None = None
    last_insert: FloatArray | None = None  # pose (patrol) or odometry (bootstrap)
    ended_s: float | None = None
    fault: FloatArray | None = None  # the injected pose error; applied about ``fault_at``
    fault_at: FloatArray | None = None
    anchored: int = 0

    @property
    def occupancy(self) -> OccupancyMapper | None:
        return self.boot.mapper if self.boot is not None else self.mapper

    @property
    def scans(self) -> int:
        occ = self.occupancy
        return 0 if occ is None else occ.scans_inserted


class PatrolMapper:
    """Patrol maps from scans, driven by events; see the module docstring.

    Call :meth:`on_start` once the inputs are wired up.
    """

    def __init__(self, config: PatrolMapperConfig) -> None:
        self.config = config
        #: Odometry by stamp; a shell may wait on it for the sample of a scan.
        self.odom = OdomBuffer(config.odom_buffer_s)
        #: The map→odom correction of each localiser pose, by the pose's stamp.
        self.map_odom: StampedBuffer[FloatArray] = StampedBuffer(config.odom_buffer_s)
        self._still = Stillness(config.still_linear_mps, config.still_angular_radps)
        self._geometry: MapGeometry | None = None
        if config.mode == "bootstrap":
            h, w = config.shape_hw or (0, 0)
            self._geometry = MapGeometry((h, w), config.resolution_m, config.origin)
        self._run: _Run | None = None
        self._ending: _Run | None = None
        self.scans_processed = 0
        self.scans_turning = 0
        self._anchor: AnchorField | None = None
        #: Scans inserted at their anchor match, and those that kept the localiser's pose.
        self.scans_anchored = 0
        self.scans_unanchored = 0

    # ------------------------------------------------------------------ state
    @property
    def mapping(self) -> bool:
        """Whether a patrol is being mapped now."""
        return self._run is not None

    @property
    def awaiting_stillness(self) -> bool:
        """Whether a patrol has ended and its map waits for the robot to stand still."""
        return self._ending is not None

    @property
    def geometry(self) -> MapGeometry | None:
        """The grid being mapped in: the latest map's (patrol) or the configured one."""
        return self._geometry

    @property
    def scans_inserted(self) -> int:
        """Scans inserted in the current patrol's map (0 when not mapping)."""
        return 0 if self._run is None else self._run.scans

    @property
    def bootstrap(self) -> BootstrapMapper | None:
        """Bootstrap mode: the current patrol's SLAM front end."""
        return None if self._run is None else self._run.boot

    # ------------------------------------------------------------------ events
    def on_start(self, now_s: float) -> Outputs:
        """The node is up at ``now_s``: with ``autostart``, mapping begins (patrol 0)."""
        out = Outputs()
        if self.config.autostart and self._run is None:
            self._start(0, now_s, out)
        return out

    def on_odom(self, sample: OdomSample) -> None:
        self.odom.add(sample)
        self._still.add(sample)

    def on_pose(self, t_s: float, pose: npt.ArrayLike) -> Outputs:
        """A localiser pose (base_link in map) stamped ``t_s``."""
        out = Outputs()
        p = np.asarray(pose, dtype=float).reshape(-1)
        if p.size != 3 or not np.all(np.isfinite(p)):
            out.drop("bad_pose", "non-finite pose")
            return out
        # The odometry at the pose's stamp, interpolated as the localiser took it; any
        # earlier sample will do across a gap (the localiser carried its pose over it).
        odom = self.odom.for_scan(t_s, self.config.odom_buffer_s)
        if isinstance(odom, Drop):
            out.drop("pose_without_odom", odom.detail)
            return out
        run = self._run
        if run is not None and run.fault is not None:
            if run.fault_at is None:
                run.fault_at = p.copy()
            # P0 ⊕ E ⊕ P0⁻¹ ⊕ p: the pose error E, made at P0, carried rigidly.
            p = compose(compose(run.fault_at, run.fault), relative(run.fault_at, p))
        self.map_odom.add(t_s, map_to_odom(p, odom.pose))
        return out

    def set_anchor(self, occupied: npt.ArrayLike, geometry: MapGeometry) -> Outputs:
        """The structure that never changes, (H, W) True at fixed obstacles in
        ``geometry`` (map frame; it need not be the grid's): patrol mode then inserts each
        scan at its match against it (see the module docstring).

        Raises:
            ValueError: if the mask does not match the geometry.
        """
        out = Outputs()
        self._anchor = anchor_field(occupied, geometry, self.config.anchor_match.sigma_m)
        out.info(f"anchored to {int(np.count_nonzero(occupied))} fixed cells")
        return out

    def on_map_geometry(self, geometry: MapGeometry) -> Outputs:
        """Patrol mode: the FreMEn grid's geometry, from the map in use."""
        out = Outputs()
        if self.config.mode != "patrol":
            return out
        if geometry != self._geometry:
            out.info(f"map geometry {geometry.width}x{geometry.height} @ "
                     f"{geometry.resolution_m:.3f} m, origin "
                     f"{tuple(round(v, 3) for v in geometry.origin)}")
        self._geometry = geometry
        return out

    def on_patrol_state(self, patrol_id: int, mapping: bool, t_s: float) -> Outputs:
        """The patrol's mapping flag at ``t_s``: mapping starts and stops on its edges."""
        out = Outputs()
        if mapping and self._run is None:
            self._start(patrol_id, t_s, out)
        elif not mapping and self._run is not None:
            self._end(t_s, out)
        return out

    def on_scan(self, scan: LaserScan, t_s: float) -> Outputs:
        """A scan stamped ``t_s``: inserted into the patrol's map if the robot moved
        enough since the last insertion. Ignored when not mapping."""
        out = Outputs()
        run = self._run
        if run is None:
            return out
        try:
            self._insert(run, scan, t_s, out)
        finally:
            self.scans_processed += 1
        return out

    def tick(self) -> MapperOutputs:
        """Call periodically: the ended patrol's map once the robot has stood still for
        ``still_time_s`` (judged on the odometry's stamps, so no clock is needed)."""
        out = MapperOutputs()
        run = self._ending
        still = self._still.still_for_s
        if run is None or still is None or still < self.config.still_time_s:
            return out
        self._ending = None
        occ = run.occupancy
        if occ is None or occ.scans_inserted == 0:
            out.warning(f"patrol {run.patrol_id}: no scan was inserted, no patrol map")
            return out
        t_end = run.ended_s if run.ended_s is not None else run.started_s
        out.patrol_map = PatrolMap(run.patrol_id, t_end, occ.occupancy_grid(thresholded=True),
                                   occ.geometry, occ.scans_inserted,
                                   int(np.count_nonzero(occ.observed)), run.anchored)
        return out

    # ------------------------------------------------------------------ internals
    def _start(self, patrol_id: int, t_s: float, out: Outputs) -> None:
        if self._ending is not None:
            out.warning(f"patrol {patrol_id} started before patrol {self._ending.patrol_id}'s "
                        "map was sent (the robot never stood still): that map is discarded")
            out.drop("patrol_interrupted", f"patrol {self._ending.patrol_id}")
            self._ending = None
        run = _Run(patrol_id, t_s)
        if patrol_id in self.config.pose_faults:
            run.fault = np.asarray(self.config.pose_faults[patrol_id], dtype=float)
            out.warning(f"patrol {patrol_id}: fault injection, poses knocked by "
                        f"{tuple(round(float(v), 3) for v in run.fault)}")
        if self.config.mode == "bootstrap" and self._geometry is not None:
            cfg = self.config
            run.boot = BootstrapMapper(
                self._geometry,
                BootstrapConfig(cfg.occupancy, cfg.bootstrap_match, cfg.bootstrap_min_score),
                initial_pose=cfg.initial_pose,
            )
        self._run = run
        out.info(f"patrol {patrol_id}: mapping started ({self.config.mode} mode)")

    def _end(self, t_s: float, out: Outputs) -> None:
        run, self._run = self._run, None
        if run is None:
            return
        run.ended_s = t_s
        self._ending = run
        out.info(f"patrol {run.patrol_id}: mapping stopped after {run.scans} scans; waiting "
                 f"for the robot to stand still for {self.config.still_time_s:.1f} s")

    def _insert(self, run: _Run, scan: LaserScan, t_s: float, out: Outputs) -> None:
        if not scan.usable() or scan.size == 0:
            out.drop("bad_scan", "unusable scan metadata or no beams")
            return
        cfg = self.config
        if cfg.max_usable_range_m is not None:
            scan = scan.limited(cfg.max_usable_range_m)
        odom = self.odom.for_scan(t_s, cfg.max_odom_age_s)
        if isinstance(odom, Drop):
            out.add_drop(odom)
            return
        if cfg.max_yaw_rate_radps is not None and abs(odom.w_radps) > cfg.max_yaw_rate_radps:
            self.scans_turning += 1
            return
        if run.boot is not None:
            if self._moved(run.last_insert, odom.pose):
                run.boot.add(odom.pose, scan)
                run.last_insert = odom.pose
            return
        if run.mapper is None:
            if self._geometry is None:
                out.drop("no_map", "scan before any map: no geometry to map in")
                return
            run.mapper = OccupancyMapper(self._geometry, cfg.occupancy)
        near = self.map_odom.nearest(t_s)
        if near is None:
            out.drop("no_pose", "scan before any localiser pose")
            return
        t_pose, t_map_odom = near
        if abs(t_s - t_pose) > cfg.max_pose_age_s:
            out.drop("stale_pose", f"localiser pose {t_s - t_pose:.2f} s from the scan")
            return
        pose = compose(t_map_odom, odom.pose)
        if not self._moved(run.last_insert, pose):
            return
        run.last_insert = pose  # the localiser's: insertions follow its motion
        if self._anchor is not None:
            res = match_scan_to_field(self._anchor, scan, pose, cfg.anchor_match)
            if res.matched and res.score >= cfg.anchor_min_score:
                pose = res.pose
                self.scans_anchored += 1
                run.anchored += 1
            else:
                self.scans_unanchored += 1
        if cfg.align:
            res = align_to_map(run.mapper, scan, pose, cfg.align_match)
            if res.matched:
                pose = res.pose
        run.mapper.insert(scan, pose)

    def _moved(self, last: FloatArray | None, now: FloatArray) -> bool:
        if last is None:
            return True
        d = relative(last, now)
        return (math.hypot(d[0], d[1]) >= self.config.insert_min_d_m
                or abs(float(wrap_angle(d[2]))) >= self.config.insert_min_a_rad)
