"""The mapper node: one patrol map per patrol (§III-A, §III-B), or the bootstrap map.

Subscribes ``{ns}/scan``, ``{ns}/odom``, ``{ns}/patrol/state`` and, in patrol mode,
``{ns}/pose`` and ``{ns}/map`` (latched, for the FreMEn grid's geometry). The logic is
:class:`fremen.mapping.patrol.PatrolMapper`; this shell decodes, calls it and sends what
it returns. Scans project through the robot description's laser mount.

With ``anchor_map_yaml`` (a map_server map of the structure that never changes: occupied
cells are fixed walls and furniture; doors, cupboard fronts and whatever moves are free or
unknown), every scan is inserted at its match against those walls (see
:mod:`fremen.mapping.patrol`).

A finished patrol map (stamped with the patrol's end) goes to ``{ns}/map/integrate``
first and is then published on ``{ns}/patrol_map``: the map server dedups the published
copy by its stamp, so the map is integrated once.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

from fremen import mapio
from fremen.localisation.common import MapGeometry
from fremen.mapping.patrol import PatrolMap, PatrolMapper, PatrolMapperConfig
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.inputs import MAP_FRAMES, geometry_of_grid, odom_sample, pose_of, scan_of
from nodes.runtime.node import Node, ServiceError, call


@dataclass(frozen=True)
class MapperNodeConfig(PatrolMapperConfig):
    """Settings of the mapper node (``nodes.mapper`` in a stack config): the core's
    (:class:`~fremen.mapping.patrol.PatrolMapperConfig`) and

    Attributes:
        pose_wait_s: patrol mode: wait this long for a localiser pose stamped at or
            after a scan (the localiser answers a scan after seeing it); then the pose
            nearest the scan's stamp is used.
        odom_wait_s: wait this long for odometry stamped at or after a scan.
        integrate: send the finished map to ``{ns}/map/integrate``.
        integrate_timeout_s: how long to wait for the map server's reply.
        anchor_map_yaml: patrol mode: the fixed structure to anchor the patrol maps to
            (the building's plan; the demo's is its seed, ``floor_plan.yaml``). None:
            the maps are built at the localiser's poses as they come.
    """

    pose_wait_s: float = 0.2
    odom_wait_s: float = 0.1
    integrate: bool = True
    integrate_timeout_s: float = 30.0
    anchor_map_yaml: str | None = None


class MapperNode(Node):
    def __init__(self, stack: StackConfig, cfg: MapperNodeConfig, name: str = "mapper") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        self.core = PatrolMapper(cfg)
        self._lock = threading.Lock()  # the core
        self.last_result: Any = None
        self.last_patrol_map: Any = None
        self.patrol_maps = 0
        self.patrol_map_pub = self.publisher(keys.PATROL_MAP)
        # Stillness is judged on the odometry's stamps, so the check runs on new odometry
        # and when a patrol ends, not on the clock: a replay's clock stops with its last
        # message, and its last odometry may come before the patrol's end.
        self._odom_seen = threading.Event()
        self.subscribe(keys.ODOM, self.on_odom)
        self.subscribe(keys.PATROL_STATE, self.on_patrol_state, latched=False)
        if cfg.mode == "patrol":
            self.subscribe(keys.POSE, self.on_pose)
            self.subscribe(keys.MAP, self.on_map, latched=True)
        if cfg.mode == "patrol" and cfg.anchor_map_yaml is not None:
            self._anchor(cfg.anchor_map_yaml)
        self.inbox(keys.SCAN, self.on_scan, name="insert")
        self.spawn(self._finish_loop, "finish")
        self._call(self.core.on_start, self.now())

    def _anchor(self, path: str) -> None:
        """Load the fixed structure; a missing or unreadable file stops the start-up
        with an error naming it (the maps would otherwise drift unseen)."""
        try:
            cells, meta = mapio.load_map_yaml(path)
        except (OSError, mapio.MapFormatError) as exc:
            raise ValueError(f"mapper: anchor_map_yaml {path}: {exc}") from None
        geo = MapGeometry(cells.shape, meta.resolution_m, meta.origin)
        self._call(self.core.set_anchor, cells >= round(100 * meta.occupied_thresh), geo)

    def _call(self, event: Any, *args: Any) -> Any:
        with self._lock:
            out = event(*args)
        self.report(out)
        return out

    def on_odom(self, msg: Any) -> None:
        s = odom_sample(msg)
        if s is None:
            self.drops.drop("bad_odom", "non-finite odometry")
            return
        with self._lock:
            self.core.on_odom(s)
        self._odom_seen.set()

    def on_map(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_map", f"map in frame {msg.header.frame_id!r}")
            return
        try:
            cells, res, origin, _ = messages.grid_of(msg)
        except messages.MessageError as exc:
            self.drops.drop("bad_map", str(exc))
            return
        self._call(self.core.on_map_geometry, geometry_of_grid(cells, res, origin))

    def on_pose(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_pose", f"pose in frame {msg.header.frame_id!r}")
            return
        self._call(self.core.on_pose, messages.stamp_to_s(msg.header.stamp), pose_of(msg.pose.pose))

    def on_patrol_state(self, msg: Any) -> None:
        t = messages.stamp_to_s(msg.header.stamp)
        if not (math.isfinite(t) and t > 0):
            t = self.now()
        self._call(self.core.on_patrol_state, int(msg.patrol_id), bool(msg.mapping), t)
        self._odom_seen.set()  # the robot may have stood still long enough already

    def on_scan(self, msg: Any) -> None:
        if not self.core.mapping:
            return
        t = messages.stamp_to_s(msg.header.stamp)
        scan = scan_of(msg, self.robot.laser.mount)
        self.core.odom.wait_for(t, self.cfg.odom_wait_s)
        if self.cfg.mode == "patrol":
            # The localiser publishes the pose of a scan after it has seen the scan.
            self.core.map_odom.wait_for(t, self.cfg.pose_wait_s)
        self._call(self.core.on_scan, scan, t)

    def _finish_loop(self) -> None:
        while not self._stop.is_set():
            if self._odom_seen.wait(0.5):
                self._odom_seen.clear()
                try:
                    self._finish()
                except Exception as exc:
                    self.drops.drop("handler_error", f"finish: {exc!r}")
                    self.log.exception("finishing the patrol map failed")

    def _finish(self) -> None:
        out = self._call(self.core.tick)
        if out.patrol_map is not None:
            self.send(out.patrol_map)

    def send(self, pm: PatrolMap) -> None:
        """Send a finished patrol map to the map server, then publish it."""
        g = pm.geometry
        msg = messages.occupancy_grid(pm.cells, g.resolution_m, g.origin, pm.t_s, "map")
        if self.cfg.integrate:
            try:
                r = call(self.session, self.ns, keys.MAP_INTEGRATE, request=msg,
                         timeout_s=self.cfg.integrate_timeout_s)
                self.last_result = r
                self.log.info("patrol %d map integration: accepted=%s score=%.3f reason=%s "
                              "cells_observed=%d", pm.patrol_id, r.accepted, r.score, r.reason,
                              r.cells_observed)
            except ServiceError as exc:
                self.log.warning("patrol %d map not integrated: %s", pm.patrol_id, exc)
        self.patrol_map_pub.put(msg)
        self.last_patrol_map = msg
        self.patrol_maps += 1
        self.log.info("patrol %d: published the patrol map (%d scans, %d of them anchored; "
                      "%d cells observed)", pm.patrol_id, pm.scans_inserted, pm.scans_anchored,
                      pm.cells_observed)


def run(stack: StackConfig, name: str = "mapper") -> None:
    cfg = stack.node_config(name, MapperNodeConfig)
    MapperNode(stack, cfg, name).spin()
