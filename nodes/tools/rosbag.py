"""``fremen-nav import rosbag BAG -o FILE.rrd``: a ROS bag as a session that replays.

Reads rosbag2 (a directory, a ``.db3`` or a ``.mcap``) and ROS 1 (``.bag``) bags with
rosbags' AnyReader and writes the recorder's ``.rrd`` form (raw messages on the stack's
keys, decoded views, blueprint), so ``fremen-nav replay`` plays it into the stack.

Topics map onto keys by ``mapping`` (``--map /scan=scan,/odom=odom``; a key suffix or a
full key, ``{ns}`` prepended to a suffix), else by :data:`DEFAULT_TOPICS`, else by the
stack's own bag form (``/{ns}/scan`` → ``scan``). A mapped topic must carry its key's
type, converted from ROS 1 or another definition field by field and re-serialised as
ROS 2 CDR; ``nav_msgs/Odometry`` on ``ground_truth`` becomes its PoseStamped. Without
any Odometry topic, ``tf2_msgs/TFMessage`` transforms ``odom_frame → base_frame`` become
Odometry (twist from the differences of successive transforms). Other topics are left
out and listed in the summary.

Times: a message's session time is its record time in the bag. The timeline is
``sim_time`` when the bag has a clock topic mapped, else ``robot_time``.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nodes.recording.archive import ROBOT_TIME, SIM_TIME
from nodes.recording.session import write_session
from nodes.runtime import keys, messages
from nodes.runtime.node import encoding_for
from nodes.runtime.robot import load_robot

#: Common ROS topic names and the key suffix each goes to.
DEFAULT_TOPICS: dict[str, str] = {
    "/scan": "scan", "/base_scan": "scan", "/laser/scan": "scan", "/front/scan": "scan",
    "/odom": "odom", "/odometry/filtered": "odom", "/map": "map", "/cmd_vel": "cmd_vel",
    "/amcl_pose": "pose", "/particlecloud": "particles", "/initialpose": "initialpose",
    "/plan": "plan", "/goal_pose": "goal", "/move_base_simple/goal": "goal",
    "/battery_state": "battery", "/battery": "battery", "/clock": "clock", "/rosout": "rosout",
    "/base_pose_ground_truth": "ground_truth", "/ground_truth": "ground_truth",
}
TF_TOPICS = ("/tf",)
TF_TYPE = "tf2_msgs/msg/TFMessage"


class BagError(ValueError):
    """A bag that cannot be read or converted; the message names the file."""


@dataclass
class RosbagSummary:
    out: str
    written: Counter[str] = field(default_factory=Counter)
    topics: dict[str, tuple[str, str]] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    failed: Counter[str] = field(default_factory=Counter)
    duration_s: float = 0.0

    def text(self) -> str:
        total = sum(self.written.values())
        lines = [f"wrote {self.out}: {total} messages over {self.duration_s:.1f} s"]
        for topic, (key, note) in sorted(self.topics.items()):
            lines.append(f"  {topic:<28} -> {key:<20} {self.written[key]:>8}{note}")
        for topic, why in sorted(self.skipped.items()):
            lines.append(f"  {topic:<28} not imported: {why}")
        if self.failed:
            lines.append(f"  messages that did not convert: {dict(self.failed)}")
        return "\n".join(lines)


def parse_mapping(text: str | None) -> dict[str, str]:
    """``/scan=scan,/odom=odom`` → {"/scan": "scan", ...}; ValueError on a malformed pair."""
    out: dict[str, str] = {}
    for part in (text or "").split(","):
        part = part.strip()
        if not part:
            continue
        topic, sep, key = part.partition("=")
        if not sep or not topic.strip() or not key.strip():
            raise ValueError(f"--map: {part!r} is not TOPIC=KEY")
        out["/" + topic.strip().lstrip("/")] = key.strip().strip("/")
    return out


def _target(topic: str, mapping: Mapping[str, str], ns: str) -> str | None:
    """The key suffix a topic goes to, or None."""
    if topic in mapping:
        key = mapping[topic]
        return key[len(ns) + 1:] if key.startswith(ns + "/") else key
    if topic in DEFAULT_TOPICS:
        return DEFAULT_TOPICS[topic]
    parts = topic.strip("/").split("/", 1)
    if len(parts) == 2 and keys.topic_for_suffix(parts[1]) is not None:
        return parts[1]
    return None


def to_ours(msg: Any, typename: str) -> Any:
    """``msg`` (any typestore's instance, ROS 1 or 2) as our typestore's ``typename``,
    field by field; fields ours lacks (ROS 1's ``header.seq``) are left out.

    Raises :class:`messages.MessageError` when a field of ours is missing.
    """
    cls = messages.msg_class(typename)
    fields = messages.typestore().fielddefs[typename][1]
    kwargs: dict[str, Any] = {}
    for name, desc in fields:
        if not hasattr(msg, name):
            raise messages.MessageError(f"{typename}: the bag's message has no field {name!r}")
        kwargs[name] = _convert(getattr(msg, name), desc)
    return cls(**kwargs)


def _convert(value: Any, desc: Any) -> Any:
    kind, sub = desc
    node_kind = getattr(kind, "name", str(kind))
    if node_kind == "NAME":
        return to_ours(value, sub)
    if node_kind in ("ARRAY", "SEQUENCE"):
        (inner_kind, inner), _n = sub
        if getattr(inner_kind, "name", str(inner_kind)) == "NAME":
            return [to_ours(v, inner) for v in value]
        return value
    return value


def _odometry(t_s: float, pose: np.ndarray, v: float, w: float, frame: str, child: str) -> Any:
    m = messages
    vec = m.msg_class("geometry_msgs/msg/Vector3")
    cov = np.zeros(36)
    return m.msg_class("nav_msgs/msg/Odometry")(
        header=m.header(t_s, frame), child_frame_id=child,
        pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(float(pose[0]), float(pose[1]), float(pose[2])), covariance=cov),
        twist=m.msg_class("geometry_msgs/msg/TwistWithCovariance")(
            twist=m.msg_class("geometry_msgs/msg/Twist")(
                linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(w))),
            covariance=cov.copy()))


class _TfOdometry:
    """Odometry from successive ``odom → base`` transforms."""

    def __init__(self, odom_frame: str, base_frame: str) -> None:
        self.odom, self.base = odom_frame.strip("/"), base_frame.strip("/")
        self._last: tuple[float, np.ndarray] | None = None

    def feed(self, tf_msg: Any) -> list[Any]:
        out = []
        for tr in tf_msg.transforms:
            if (tr.header.frame_id.strip("/"), tr.child_frame_id.strip("/")) != (self.odom, self.base):
                continue
            t = messages.stamp_to_s(tr.header.stamp)
            q = tr.transform.rotation
            pose = np.array([tr.transform.translation.x, tr.transform.translation.y,
                             messages.yaw_of(q)])
            v = w = 0.0
            if self._last is not None and t > self._last[0]:
                dt = t - self._last[0]
                d = pose - self._last[1]
                yaw = self._last[1][2]
                v = (math.cos(yaw) * d[0] + math.sin(yaw) * d[1]) / dt
                w = math.remainder(float(d[2]), 2 * math.pi) / dt
            self._last = (t, pose)
            out.append(_odometry(t, pose, v, w, self.odom, self.base))
        return out


def _open(bag: Path) -> Any:
    from rosbags.highlevel import AnyReader, AnyReaderError

    if not bag.exists():
        raise BagError(f"{bag}: no such file or directory")
    try:
        reader = AnyReader([bag], default_typestore=messages.typestore())
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError, IndexError, EOFError) as exc:
        raise BagError(f"{bag}: not a readable ROS bag ({_first_line(exc)})") from None
    except Exception as exc:  # storage back-ends raise their own (sqlite3, mcap, yaml)
        raise BagError(f"{bag}: not a readable ROS bag ({type(exc).__name__}: "
                       f"{_first_line(exc)})") from None
    return reader


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def import_rosbag(bag: str | os.PathLike[str], out: str | os.PathLike[str], *, ns: str = "robot",
                  mapping: Mapping[str, str] | None = None, odom_frame: str = "odom",
                  base_frame: str = "base_link", robot: str | None = None,
                  overwrite: bool = False) -> RosbagSummary:
    """Convert ``bag`` into the ``.rrd`` at ``out`` (see the module notes).

    Raises:
        BagError: the bag is missing, unreadable or holds nothing to import.
        FileExistsError: ``out`` exists and ``overwrite`` is False.
    """
    bag_path, out_path = Path(bag), Path(out)
    if out_path.suffix != ".rrd":
        raise ValueError(f"{out_path}: the output must be an .rrd file")
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out_path} exists (use --force to replace it)")
    mapping = dict(mapping or {})
    summary = RosbagSummary(str(out_path))
    reader = _open(bag_path)
    try:
        conns, tf = _plan(reader, mapping, ns, summary, odom_frame, base_frame)
        if not conns:
            raise BagError(f"{bag_path}: no topic maps onto the stack's keys "
                           f"(topics: {', '.join(sorted({c.topic for c in reader.connections})) or 'none'}; "
                           "use --map TOPIC=KEY)")
        has_clock = any(s == keys.CLOCK.suffix for _c, s in conns.values())
        mount = load_robot(robot).laser.mount
        times: list[float] = []

        def stream() -> Iterator[tuple[str, str, bytes, float]]:
            n = 0
            try:
                for conn, t_ns, raw in reader.messages(connections=[c for c, _s in conns.values()]):
                    n += 1
                    t = t_ns * 1e-9
                    for suffix, msg in _convert_one(reader, conn, raw, conns[id(conn)][1], tf, summary):
                        topic = keys.topic_for_suffix(suffix)
                        assert topic is not None
                        payload = messages.encode(msg, topic.msgtype)
                        summary.written[topic.key(ns)] += 1
                        times.append(t)
                        yield topic.key(ns), str(encoding_for(topic.msgtype)), payload, t
            except BagError:
                raise
            except Exception as exc:
                raise BagError(f"{bag_path}: unreadable after {n} messages "
                               f"({type(exc).__name__}: {_first_line(exc)})") from None

        write_session(out_path, stream(), namespace=ns,
                      timeline=SIM_TIME if has_clock else ROBOT_TIME,
                      source=f"rosbag:{bag_path.name}", laser_mount=mount)
    finally:
        reader.close()
    if times:
        summary.duration_s = max(times) - min(times)
    return summary


def _plan(reader: Any, mapping: dict[str, str], ns: str, summary: RosbagSummary,
          odom_frame: str, base_frame: str) -> tuple[dict[int, tuple[Any, str]], _TfOdometry | None]:
    """The connections to import, by ``id``: (connection, key suffix or "tf")."""
    conns: dict[int, tuple[Any, str]] = {}
    tf_conns = []
    for conn in reader.connections:
        suffix = _target(conn.topic, mapping, ns)
        if suffix is None:
            if conn.topic in TF_TOPICS and conn.msgtype == TF_TYPE:
                tf_conns.append(conn)
            else:
                summary.skipped[conn.topic] = f"no key for it ({conn.msgtype})"
            continue
        topic = keys.topic_for_suffix(suffix)
        if topic is None:
            raise ValueError(f"--map: {suffix!r} is not one of the stack's keys")
        ok = conn.msgtype == topic.msgtype or (
            topic == keys.GROUND_TRUTH and conn.msgtype == keys.ODOM.msgtype)
        if not ok:
            summary.skipped[conn.topic] = f"{conn.msgtype}, but {topic.key(ns)} carries {topic.msgtype}"
            continue
        conns[id(conn)] = (conn, suffix)
        summary.topics[conn.topic] = (topic.key(ns), "")
    tf = None
    if tf_conns:
        if any(s == keys.ODOM.suffix for _c, s in conns.values()):
            for c in tf_conns:
                summary.skipped[c.topic] = "TF not needed: the bag has odometry"
        else:
            tf = _TfOdometry(odom_frame, base_frame)
            for c in tf_conns:
                conns[id(c)] = (c, "tf")
                summary.topics[c.topic] = (keys.ODOM.key(ns), f"  (TF {odom_frame} → {base_frame})")
    return conns, tf


def _convert_one(reader: Any, conn: Any, raw: bytes, suffix: str, tf: _TfOdometry | None,
                 summary: RosbagSummary) -> list[tuple[str, Any]]:
    try:
        msg = reader.deserialize(raw, conn.msgtype)
        if suffix == "tf":
            return [(keys.ODOM.suffix, m) for m in (tf.feed(msg) if tf is not None else [])]
        topic = keys.topic_for_suffix(suffix)
        assert topic is not None
        if topic == keys.GROUND_TRUTH and conn.msgtype == keys.ODOM.msgtype:
            return [(suffix, messages.msg_class(topic.msgtype)(
                header=to_ours(msg.header, "std_msgs/msg/Header"),
                pose=to_ours(msg.pose.pose, "geometry_msgs/msg/Pose")))]
        return [(suffix, to_ours(msg, topic.msgtype))]
    except Exception as exc:
        summary.failed[f"{conn.topic}: {type(exc).__name__}"] += 1
        return []
