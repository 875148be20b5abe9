#!/usr/bin/env python3
"""A localiser from the contract alone: dead reckoning, written with ``zenoh`` and
``rosbags`` only (none of fremen-nav's code), to show what a node of one's own must do.

It fills the localiser role of DESIGN.md:

* reads ``{ns}/odom`` (nav_msgs/msg/Odometry, the odom frame) and
  ``{ns}/initialpose`` (geometry_msgs/msg/PoseWithCovarianceStamped, the map frame);
* publishes ``{ns}/pose`` (geometry_msgs/msg/PoseWithCovarianceStamped, frame ``map``,
  the odometry's stamp) and ``{ns}/particles`` (geometry_msgs/msg/PoseArray, the one
  pose), CDR-encoded, little-endian;
* declares the liveliness token ``{ns}/@node/{name}`` once it is set up, and answers
  ``{ns}/@node/{name}/info`` with a JSON description (what ``fremen-nav status`` shows).

The pose is the initial pose composed with the odometry's motion since the first
odometry sample (or since the last initial pose): with no scan matching it drifts as
the wheels do, so it suits a short run, a test of the planner, or a start for your own.

Run it in place of the built-in localiser (``configs/examples/sim_odom_localiser.yaml``)::

    nodes:
      localiser:
        command: [python3, examples/odom_localiser.py, --connect, "tcp/127.0.0.1:7447",
                  --ns, robot, --initial-pose, "0.55,9.75,0.0"]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
ODOM = "nav_msgs/msg/Odometry"
POSE = "geometry_msgs/msg/PoseWithCovarianceStamped"
PARTICLES = "geometry_msgs/msg/PoseArray"
MAP_FRAMES = ("map", "/map")


def yaw_of(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def compose(a: tuple[float, float, float], b: tuple[float, float, float]
            ) -> tuple[float, float, float]:
    """Pose ``b`` (in ``a``'s frame) in ``a``'s parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    yaw = math.atan2(math.sin(a[2] + b[2]), math.cos(a[2] + b[2]))
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], yaw)


def relative(a: tuple[float, float, float], b: tuple[float, float, float]
             ) -> tuple[float, float, float]:
    """Pose ``b`` in the frame of pose ``a`` (both in the same parent frame)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    d = b[2] - a[2]
    return (c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(d), math.cos(d)))


def ros_pose(p: tuple[float, float, float]):
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(p[2] / 2.0), w=math.cos(p[2] / 2.0)))


class OdomLocaliser:
    def __init__(self, session: zenoh.Session, ns: str, name: str,
                 initial: tuple[float, float, float], std_xy_m: float) -> None:
        self.session, self.ns, self.name = session, ns, name
        self.initial = initial
        self.anchor: tuple[float, float, float] | None = None  # odom pose at `initial`
        self.last_odom: tuple[float, float, float] | None = None
        self.cov = np.zeros(36)
        self.cov[0] = self.cov[7] = std_xy_m ** 2
        self.cov[35] = (std_xy_m / 0.35) ** 2
        self.lock = threading.Lock()
        self.dropped = 0
        self.started = time.time()
        self.pose_pub = session.declare_publisher(f"{ns}/pose")
        self.particles_pub = session.declare_publisher(f"{ns}/particles")
        self.subs = [session.declare_subscriber(f"{ns}/odom", self.on_odom),
                     session.declare_subscriber(f"{ns}/initialpose", self.on_initial_pose)]
        self.info_q = session.declare_queryable(f"{ns}/@node/{name}/info", self.on_info)
        # Last: a peer that sees the token may rely on everything above.
        self.token = session.liveliness().declare_token(f"{ns}/@node/{name}")

    def on_odom(self, sample: zenoh.Sample) -> None:
        try:
            msg = STORE.deserialize_cdr(sample.payload.to_bytes(), ODOM)
            p = msg.pose.pose
            odom = (p.position.x, p.position.y, yaw_of(p.orientation))
        except Exception:  # a malformed sample is dropped and counted, never fatal
            self.dropped += 1
            return
        if not all(math.isfinite(v) for v in odom):
            self.dropped += 1
            return
        with self.lock:
            self.last_odom = odom
            if self.anchor is None:
                self.anchor = odom
            pose = compose(self.initial, relative(self.anchor, odom))
        self.publish(msg.header.stamp, pose)

    def on_initial_pose(self, sample: zenoh.Sample) -> None:
        try:
            msg = STORE.deserialize_cdr(sample.payload.to_bytes(), POSE)
        except Exception:
            self.dropped += 1
            return
        if msg.header.frame_id not in MAP_FRAMES:
            self.dropped += 1
            return
        p = msg.pose.pose
        with self.lock:
            self.initial = (p.position.x, p.position.y, yaw_of(p.orientation))
            self.anchor = self.last_odom

    def publish(self, stamp, pose: tuple[float, float, float]) -> None:
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="map")
        pwc = T["geometry_msgs/msg/PoseWithCovariance"](pose=ros_pose(pose), covariance=self.cov)
        self.pose_pub.put(bytes(STORE.serialize_cdr(T[POSE](header=header, pose=pwc), POSE)))
        arr = T[PARTICLES](header=header, poses=[ros_pose(pose)])
        self.particles_pub.put(bytes(STORE.serialize_cdr(arr, PARTICLES)))

    def on_info(self, query: zenoh.Query) -> None:
        info = {
            "name": self.name, "implementation": "examples/odom_localiser.py",
            "pid": os.getpid(), "started_unix_s": self.started,
            "publishes": {f"{self.ns}/pose": POSE, f"{self.ns}/particles": PARTICLES},
            "subscribes": {f"{self.ns}/odom": ODOM, f"{self.ns}/initialpose": POSE},
            "serves": {}, "drops": {"bad_input": self.dropped} if self.dropped else {},
            "last_warning": None,
        }
        query.reply(f"{self.ns}/@node/{self.name}/info", json.dumps(info).encode())

    def close(self) -> None:
        self.token.undeclare()
        for sub in self.subs:
            sub.undeclare()
        self.info_q.undeclare()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    ap.add_argument("--ns", default="robot", help="the stack's namespace")
    ap.add_argument("--name", default="localiser", help="the node's name (its role)")
    ap.add_argument("--initial-pose", default="0,0,0", help="x_m,y_m,yaw_rad in the map frame")
    ap.add_argument("--std-xy-m", type=float, default=0.05, help="the covariance it states")
    args = ap.parse_args()
    try:
        x, y, yaw = (float(v) for v in args.initial_pose.split(","))
    except ValueError:
        ap.error(f"--initial-pose wants x,y,yaw, got {args.initial_pose!r}")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([args.connect]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(cfg)
    node = OdomLocaliser(session, args.ns, args.name, (x, y, yaw), args.std_xy_m)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"odom_localiser: running as {args.ns}/@node/{args.name}", flush=True)
    stop.wait()
    node.close()
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
