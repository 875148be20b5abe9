"""CARMEN logs → ROS 2 bags or ``.rrd`` sessions on the stack's keys
(``fremen-nav import carmen LOG -o OUT``; an ``OUT`` ending in ``.rrd`` is a session).

A bag written here holds CDR messages of exactly the types of our key space, so the
replay node can put them back on Zenoh unchanged:

=======================  ==============================  ===========================
bag topic                type                            from
=======================  ==============================  ===========================
``/{ns}/scan``           sensor_msgs/msg/LaserScan       FLASER, ROBOTLASER1, RAWLASER1
``/{ns}/odom``           nav_msgs/msg/Odometry           see "odometry" below
``/{ns}/ground_truth``   geometry_msgs/msg/PoseStamped   the laser messages' poses
=======================  ==============================  ===========================

A bag topic is ``"/" + key``: strip the slash to get the Zenoh key. Record times are
the CARMEN timestamps (plus ``time_offset_s``), in nanoseconds, and equal the header
stamps. Frames: scans in ``laser``, odometry ``odom`` → ``base_link``, ground truth in
``map``.

Scans: CARMEN readings at or beyond the maximum range mean "no return" and become
``+inf`` (REP-117); ``range_max`` is the message's own maximum range, or
``max_range_m`` for the old FLASER format, which carries none (50 m suits the classic
SICK logs). Rear lasers (RLASER, ROBOTLASER2, ...) are not imported (there is no key
for them) and are counted in the summary.

Ground truth: in a ``-corrected`` log the laser messages carry the corrected laser pose;
base_link's pose is that pose moved back by ``robot_frontlaser_offset`` (a PARAM, 0 if
absent) along the laser's x axis.

Odometry (``odometry``): ``log`` uses the ODOM messages (twist from tv, rv) or, without
any, the odometry pose inside each laser message; ``synthetic`` synthesises noisy wheel
odometry from the ground-truth increments with :func:`nodes.experiments.carmen.synthesise_odometry`
(5 % of translation, 2° per metre and 2 % of rotation, 1 σ, seeded), one message per
scan; ``auto`` (default) takes the log's odometry if it moves and is not the corrected
trajectory itself (median distance to the laser poses ≥ 0.25 m), else synthesises it.
In ``aces-corrected.log.gz`` both the ODOM lines and the lasers' odometry follow the
corrected poses (and the ODOM lines carry zero velocities), so its bag gets synthetic
odometry. ODOM lines stamped 0 are left out.
"""

from __future__ import annotations

import math
import os
import shutil
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fremen.carmen import LaserRecord, OdomRecord, read_log
from fremen.localisation.common import compose
from nodes.experiments.carmen import synthesise_odometry
from nodes.recording.archive import ROBOT_TIME
from nodes.recording.session import write_session
from nodes.runtime import keys, messages
from nodes.runtime.node import encoding_for
from nodes.runtime.robot import load_robot

FRONT_LASERS = frozenset({"FLASER", "ROBOTLASER1", "RAWLASER1"})
OdometrySource = Literal["auto", "log", "synthetic"]
Storage = Literal["sqlite3", "mcap"]

_DIAG = np.zeros(36)
_DIAG[[0, 7, 35]] = 1e-3
_DIAG[[14, 21, 28]] = 1e6


@dataclass
class ImportSummary:
    """What an import wrote."""

    out: str
    scans: int = 0
    odometry: int = 0
    ground_truth: int = 0
    odometry_source: str = ""
    skipped_lasers: Counter[str] = field(default_factory=Counter)
    skipped_lines: int = 0
    duration_s: float = 0.0

    def text(self) -> str:
        parts = [
            f"wrote {self.out}: {self.scans} scans, {self.odometry} odometry "
            f"({self.odometry_source}), {self.ground_truth} ground-truth poses over "
            f"{self.duration_s:.1f} s"
        ]
        if self.skipped_lasers:
            parts.append(f"not imported: {dict(self.skipped_lasers)}")
        if self.skipped_lines:
            parts.append(f"{self.skipped_lines} corrupt lines skipped")
        return "; ".join(parts)


def bag_topic(topic: keys.Topic, ns: str) -> str:
    return "/" + topic.key(ns)


def scan_msg(rec: LaserRecord, t_s: float, max_range_m: float, frame_id: str = "laser") -> Any:
    rmax = float(rec.max_range_m) if rec.max_range_m is not None else float(max_range_m)
    r = np.asarray(rec.ranges_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        r = np.where(r >= rmax, np.inf, r)
    n = r.size
    return messages.msg_class("sensor_msgs/msg/LaserScan")(
        header=messages.header(t_s, frame_id),
        angle_min=float(rec.angle_min_rad),
        angle_max=float(rec.angle_min_rad + rec.angle_increment_rad * max(n - 1, 0)),
        angle_increment=float(rec.angle_increment_rad),
        time_increment=0.0,
        scan_time=0.0,
        range_min=0.0,
        range_max=rmax,
        ranges=r.astype(np.float32),
        intensities=np.asarray(rec.remissions, dtype=np.float32),
    )


def odom_msg(t_s: float, pose: tuple[float, float, float] | np.ndarray, v: float, w: float) -> Any:
    m = messages
    vec = m.msg_class("geometry_msgs/msg/Vector3")
    return m.msg_class("nav_msgs/msg/Odometry")(
        header=m.header(t_s, "odom"),
        child_frame_id="base_link",
        pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(float(pose[0]), float(pose[1]), float(pose[2])), covariance=_DIAG.copy()),
        twist=m.msg_class("geometry_msgs/msg/TwistWithCovariance")(
            twist=m.msg_class("geometry_msgs/msg/Twist")(
                linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(w))),
            covariance=_DIAG.copy()),
    )


def pose_stamped_msg(t_s: float, pose: np.ndarray | tuple[float, float, float]) -> Any:
    return messages.msg_class("geometry_msgs/msg/PoseStamped")(
        header=messages.header(t_s, "map"),
        pose=messages.pose(float(pose[0]), float(pose[1]), float(pose[2])))


def _velocities(t: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward-difference body velocities (v, w) of a pose track; the last repeats."""
    n = poses.shape[0]
    v, w = np.zeros(n), np.zeros(n)
    if n < 2:
        return v, w
    dt = np.diff(t)
    d = poses[1:] - poses[:-1]
    yaw = poses[:-1, 2]
    fwd = np.cos(yaw) * d[:, 0] + np.sin(yaw) * d[:, 1]
    dyaw = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
    ok = dt > 1e-6
    v[:-1] = np.where(ok, fwd / np.where(ok, dt, 1.0), 0.0)
    w[:-1] = np.where(ok, dyaw / np.where(ok, dt, 1.0), 0.0)
    v[-1], w[-1] = v[-2], w[-2]
    return v, w


def _is_ground_truth(t: np.ndarray, poses: np.ndarray, gt_t: np.ndarray, gt: np.ndarray) -> bool:
    """Whether an odometry track is the corrected trajectory itself (a corrected log's).

    Raw wheel odometry drifts metres from the corrected poses over a log; a track whose
    pose at or before each scan stays within 0.25 m (median) of it is the correction.
    """
    if t.size == 0 or gt_t.size == 0:
        return False
    i = np.searchsorted(t, gt_t, side="right") - 1
    ok = i >= 0
    if np.count_nonzero(ok) < 2:
        return False
    d = np.hypot(*(poses[i[ok], :2] - gt[ok, :2]).T)
    return bool(np.median(d) < 0.25)


def _moves(poses: np.ndarray) -> bool:
    return poses.shape[0] > 1 and bool(np.ptp(poses[:, :2], axis=0).max() > 1e-3)


def import_carmen(
    log_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    ns: str = "robot",
    odometry: OdometrySource = "auto",
    seed: int = 0,
    max_range_m: float = 50.0,
    time_offset_s: float = 0.0,
    storage: Storage = "sqlite3",
    overwrite: bool = False,
) -> ImportSummary:
    """Convert a CARMEN log into a ROS 2 bag directory at ``out`` (see the module notes),
    or, when ``out`` ends in ``.rrd``, into the recorder's ``.rrd`` form (raw messages on
    the same keys, on the ``robot_time`` timeline at the log's times, with decoded views),
    which ``fremen-nav replay`` plays.

    Raises:
        FileExistsError: ``out`` exists and ``overwrite`` is False.
        ValueError: the log holds no front laser message.
    """
    log = read_log(log_path)
    lasers = [r for r in log.lasers if r.kind in FRONT_LASERS]
    summary = ImportSummary(str(out), skipped_lines=log.stats.n_skipped)
    summary.skipped_lasers.update(r.kind for r in log.lasers if r.kind not in FRONT_LASERS)
    if not lasers:
        raise ValueError(f"{log_path}: no front laser messages ({', '.join(sorted(FRONT_LASERS))})")
    try:
        offset = float(log.stats.params.get("robot_frontlaser_offset", "0") or 0.0)
    except ValueError:
        offset = 0.0
    if not math.isfinite(offset):
        offset = 0.0

    t_scan = np.array([r.timestamp_s for r in lasers]) + time_offset_s
    with_gt = [i for i, r in enumerate(lasers) if r.laser_pose is not None]
    gt = np.zeros((len(lasers), 3))
    if with_gt:
        lp = np.array([lasers[i].laser_pose for i in with_gt], dtype=np.float64)
        gt[with_gt] = compose(lp, np.array([-offset, 0.0, 0.0]))

    # The odometry track: (times, poses, v, w). ODOM lines stamped 0 cannot be placed
    # in time (corrected logs insert one per scan) and are left out.
    odo_log = [r for r in log.odometry if isinstance(r, OdomRecord) and r.timestamp_s > 0]
    odo_log.sort(key=lambda r: r.timestamp_s)
    log_t = np.array([r.timestamp_s for r in odo_log], dtype=np.float64) + time_offset_s
    log_poses = np.array([r.pose for r in odo_log], dtype=np.float64).reshape(-1, 3)
    las_odo_idx = [i for i, r in enumerate(lasers) if r.odom_pose is not None]
    las_t = t_scan[las_odo_idx]
    las_odo = np.array([lasers[i].odom_pose for i in las_odo_idx], dtype=np.float64).reshape(-1, 3)
    gt_t, gt_p = t_scan[with_gt], gt[with_gt]
    source: str = odometry
    if odometry == "auto":
        if _moves(log_poses) and not _is_ground_truth(log_t, log_poses, gt_t, gt_p):
            source = "log"
        elif _moves(las_odo) and not _is_ground_truth(las_t, las_odo, gt_t, gt_p):
            source = "log"
        else:
            source = "synthetic"
    if source == "log":
        if log_poses.shape[0] == 0 and las_odo.shape[0] == 0:
            raise ValueError(f"{log_path}: the log holds no odometry (use synthetic)")
        if _moves(log_poses) or las_odo.shape[0] == 0:
            odo_t, odo_p = log_t, log_poses
            odo_v = np.array([r.tv_mps for r in odo_log])
            odo_w = np.array([r.rv_radps for r in odo_log])
            if not (np.any(odo_v) or np.any(odo_w)):
                odo_v, odo_w = _velocities(odo_t, odo_p)
            summary.odometry_source = "log ODOM"
        else:
            odo_t, odo_p = las_t, las_odo
            odo_v, odo_w = _velocities(odo_t, odo_p)
            summary.odometry_source = "log laser odometry"
    else:
        if len(with_gt) < 2:
            raise ValueError(f"{log_path}: synthetic odometry needs laser messages with poses")
        odo_t = gt_t
        odo_p = synthesise_odometry(gt_p, np.random.default_rng(seed))
        odo_v, odo_w = _velocities(odo_t, odo_p)
        summary.odometry_source = f"synthetic, seed {seed}"

    out_path = Path(out)
    if out_path.exists():
        if not overwrite:
            raise FileExistsError(f"{out_path} exists (use --force to replace it)")
        shutil.rmtree(out_path) if out_path.is_dir() else out_path.unlink()
    # Everything goes in time order; at equal stamps odometry precedes the scan, so a
    # replay gives a consumer the scan's odometry first.
    events: list[tuple[float, int, int]] = []  # (t, order, index)
    events += [(float(t), 0, i) for i, t in enumerate(odo_t)]
    events += [(float(t_scan[i]), 1, i) for i in with_gt]
    events += [(float(t), 2, i) for i, t in enumerate(t_scan)]
    events.sort()
    topics = {0: keys.ODOM, 1: keys.GROUND_TRUTH, 2: keys.SCAN}

    def stream() -> Iterator[tuple[keys.Topic, float, bytes]]:
        for t, kind, i in events:
            if kind == 0:
                msg = odom_msg(t, odo_p[i], odo_v[i], odo_w[i])
                summary.odometry += 1
            elif kind == 1:
                msg = pose_stamped_msg(t, gt[i])
                summary.ground_truth += 1
            else:
                msg = scan_msg(lasers[i], t, max_range_m)
                summary.scans += 1
            yield topics[kind], t, messages.encode(msg, topics[kind].msgtype)

    if out_path.suffix == ".rrd":
        write_session(out_path, ((tp.key(ns), str(encoding_for(tp.msgtype)), payload, t)
                                 for tp, t, payload in stream()),
                      namespace=ns, timeline=ROBOT_TIME, source=f"carmen:{Path(log_path).name}",
                      laser_mount=load_robot().laser.mount,
                      centre_xy=(float(np.mean(gt[:, 0])), float(np.mean(gt[:, 1]))))
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        store = messages.typestore()
        with Writer(out_path, version=8, storage_plugin=plugin) as w:
            conns = {tp.suffix: w.add_connection(bag_topic(tp, ns), tp.msgtype, typestore=store)
                     for tp in topics.values()}
            for tp, t, payload in stream():
                w.write(conns[tp.suffix], int(round(t * 1e9)), payload)
    summary.duration_s = float(t_scan[-1] - t_scan[0]) if t_scan.size else 0.0
    return summary


def read_bag(path: str | os.PathLike[str]) -> Iterator[tuple[str, float, Any]]:
    """Yield ``(key, t_s, message)`` from a bag written by :func:`import_carmen`, in time order.

    ``key`` is the Zenoh key (the bag topic without its leading slash); topics whose
    type is not our key's type are skipped.
    """
    from rosbags.rosbag2 import Reader

    with Reader(Path(path)) as r:
        for conn, t_ns, raw in r.messages():
            key = conn.topic.lstrip("/")
            suffix = key.split("/", 1)[1] if "/" in key else key
            topic = keys.topic_for_suffix(suffix)
            if topic is None or topic.msgtype != conn.msgtype:
                continue
            yield key, t_ns * 1e-9, messages.decode(raw, conn.msgtype)
