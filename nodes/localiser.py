"""The localiser node: Monte Carlo localisation on the predicted map (§III-A).

Subscribes ``{ns}/scan``, ``{ns}/odom``, ``{ns}/map`` (latched) and ``{ns}/initialpose``;
publishes ``{ns}/pose`` (PoseWithCovarianceStamped, base_link in the map frame, 6×6
covariance) and ``{ns}/particles`` (PoseArray). The logic is
:class:`fremen.localisation.localiser.Localiser`; this shell decodes, calls it, encodes
and publishes. Scans project through the robot description's laser mount.

Scans are handled on one worker; when it falls behind only the newest waiting scan is
kept (``scans_skipped`` counts the others), because odometry carries the motion across a
skipped scan anyway. Maps are turned into likelihood fields on another worker, so that a
large map does not hold up the scans.

With ``pose_path``, the last published pose is kept on disk, so that a localiser that
dies and is restarted by the launcher starts from where the robot was, not from the
configured ``initial_pose``, without anyone sending an initial pose again.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fremen.localisation.localiser import Localiser, LocaliserConfig, StampedPose
from fremen.localisation.mcl import ros_pose_covariance
from fremen.storage import StorageError, atomic_write_bytes
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.inputs import MAP_FRAMES, geometry_of_grid, odom_sample, pose_of, scan_of
from nodes.runtime.node import Node
from nodes.runtime.robot import RobotDescription


@dataclass(frozen=True)
class LocaliserNodeConfig(LocaliserConfig):
    """Settings of the localiser node (``nodes.localiser`` in a stack config): the core's
    (:class:`~fremen.localisation.localiser.LocaliserConfig`) and

    Attributes:
        odom_wait_s: wait this long for odometry stamped at or after a scan (it may
            arrive after the scan), then use the latest at or before the scan.
        seed: the filter's random seed (None: from the OS).
        pose_path: where the last published pose is kept (JSON: x_m, y_m, yaw_rad, the
            3 x 3 covariance, the stamp), written atomically at most every
            ``pose_save_period_s`` of wall time; at start an existing file replaces
            ``initial_pose`` (delete it to start from ``initial_pose``). None: not kept.
        pose_save_period_s: wall seconds between saves of the pose.
    """

    odom_wait_s: float = 0.1
    seed: int | None = None
    pose_path: str | None = None
    pose_save_period_s: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.odom_wait_s < 0:
            raise ValueError("odom_wait_s must be >= 0")
        if not self.pose_save_period_s > 0:
            raise ValueError("pose_save_period_s must be > 0")


def read_saved_pose(path: str | Path) -> tuple[np.ndarray, np.ndarray, float]:
    """(pose (x_m, y_m, yaw_rad), 3 x 3 covariance, stamp_s) from a ``pose_path`` file.

    Raises:
        ValueError: naming the file and what is wrong with it.
    """
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        pose = np.asarray(doc["pose"], dtype=float).reshape(3)
        cov = np.asarray(doc["covariance"], dtype=float).reshape(3, 3)
        t = float(doc["t_s"])
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a saved pose ({exc})") from None
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov)) and math.isfinite(t)):
        raise ValueError(f"{path}: the saved pose is not finite")
    return pose, cov, t


def with_robot_odometry(cfg: LocaliserNodeConfig, robot: RobotDescription) -> LocaliserNodeConfig:
    """The filter's motion model from the robot description's odometry error, where it
    gives one: the base's own, not the filter's generic prior."""
    if robot.odometry is None:
        return cfg
    return replace(cfg, mcl=replace(cfg.mcl, motion=robot.odometry))


class LocaliserNode(Node):
    def __init__(self, stack: StackConfig, cfg: LocaliserNodeConfig,
                 name: str = "localiser") -> None:
        super().__init__(name, stack)
        cfg = with_robot_odometry(cfg, self.robot)
        self.cfg = cfg
        self.core = Localiser(cfg, np.random.default_rng(cfg.seed))
        self._lock = threading.Lock()  # the core's filter and estimate
        self.pose_pub = self.publisher(keys.POSE)
        self.particles_pub = self.publisher(keys.PARTICLES)
        self.subscribe(keys.ODOM, self.on_odom)
        self.subscribe(keys.INITIAL_POSE, self.on_initial_pose)
        self._saved_at = -math.inf
        self._resume()
        self._scans = self.inbox(keys.SCAN, self.on_scan, name="filter")
        self.inbox(keys.MAP, self.on_map, latched=True, name="field")

    def _resume(self) -> None:
        """Start from the pose kept in ``pose_path``, if there is one. Its covariance
        grows by the configured initial spread: the robot may have moved a little while
        no localiser ran."""
        path = self.cfg.pose_path
        if path is None or not Path(path).exists():
            return
        try:
            pose, cov, t = read_saved_pose(path)
        except ValueError as exc:
            self.log.warning("%s; starting from the configured initial pose", exc)
            return
        spread = np.diag(np.square(np.asarray(self.cfg.initial_std, dtype=float)))
        with self._lock:
            out = self.core.on_initial_pose(pose, cov + spread)
        self.report(out)
        self.log.info("resumed from the pose saved at %.1f in %s", t, path)

    @property
    def scans_skipped(self) -> int:
        return self._scans.replaced

    def on_odom(self, msg: Any) -> None:
        s = odom_sample(msg)
        if s is None:
            self.drops.drop("bad_odom", "non-finite odometry")
            return
        self.core.on_odom(s)  # thread-safe: the odometry buffer only

    def on_initial_pose(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_initial_pose", f"frame {msg.header.frame_id!r}, expected map")
            return
        with self._lock:
            out = self.core.on_initial_pose(pose_of(msg.pose.pose), np.asarray(msg.pose.covariance))
        self.report(out)

    def on_map(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("bad_map", f"map in frame {msg.header.frame_id!r}")
            return
        try:
            cells, res, origin, stamp = messages.grid_of(msg)
            geo = geometry_of_grid(cells, res, origin)
            t0 = time.perf_counter()
            prepared = self.core.prepare_map(cells, geo, stamp)  # seconds on a large map: unlocked
            build_s = time.perf_counter() - t0
        except (messages.MessageError, ValueError) as exc:
            self.drops.drop("bad_map", str(exc))
            return
        with self._lock:
            out = self.core.on_map(prepared)
        self.report(out)
        if prepared.field is not None:
            self.log.info("map %dx%d @ %.3f m (stamp %.1f) in use; field built in %.0f ms",
                          geo.width, geo.height, res, stamp, 1e3 * build_s)

    def on_scan(self, msg: Any) -> None:
        t = messages.stamp_to_s(msg.header.stamp)
        scan = scan_of(msg, self.robot.laser.mount)
        self.core.odom.wait_for(t, self.cfg.odom_wait_s)
        with self._lock:
            out = self.core.on_scan(scan, t)
        self.report(out)
        if out.pose is not None:
            self.publish_pose(out.pose)
        if out.particles is not None:
            self.publish_particles(t, out.particles)

    def publish_pose(self, p: StampedPose) -> None:
        m = messages
        pwc = m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(float(p.pose[0]), float(p.pose[1]), float(p.pose[2])),
            covariance=ros_pose_covariance(p.covariance).ravel(),
        )
        self.pose_pub.put(m.msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
            header=m.header(p.t_s, "map"), pose=pwc))
        self.save_pose(p)

    def save_pose(self, p: StampedPose) -> None:
        if self.cfg.pose_path is None:
            return
        now = time.monotonic()
        if now - self._saved_at < self.cfg.pose_save_period_s:
            return
        self._saved_at = now
        doc = {"pose": [float(v) for v in p.pose],
               "covariance": np.asarray(p.covariance, float)[:3, :3].tolist(), "t_s": p.t_s}
        try:
            atomic_write_bytes(self.cfg.pose_path, json.dumps(doc).encode())
        except StorageError as exc:
            self.drops.drop("pose_not_saved", str(exc))

    def publish_particles(self, t: float, particles: np.ndarray) -> None:
        self.particles_pub.put_encoded(messages.pose_array_cdr(t, "map", particles[:, :3]))


def run(stack: StackConfig, name: str = "localiser") -> None:
    cfg = stack.node_config(name, LocaliserNodeConfig)
    LocaliserNode(stack, cfg, name).spin()
