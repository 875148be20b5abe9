"""A synthetic session at a patrolling robot's message rates, for tests and benches.

A robot drives a circle of 3 m radius; the messages are what the stack would publish,
at the demo's rates per simulated second: ``clock`` and ``ground_truth`` 20 Hz, ``odom``
50 Hz, ``scan`` 10 Hz (1081 beams), ``pose`` and ``cmd_vel`` 10 Hz, ``particles`` 1 Hz
(500 poses: the localiser's minimum, where it stays when tracking), ``battery`` 1 Hz, ``nav/status`` 1 Hz, ``rosout`` 0.5 Hz, ``plan`` 0.2 Hz,
and one ``map`` (200 × 200 cells) at the start. Payloads are valid CDR of each key's type.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from nodes.runtime import keys, messages

#: Messages per simulated second on each key (the map: once).
RATES_HZ: dict[str, float] = {
    keys.CLOCK.suffix: 20.0, keys.GROUND_TRUTH.suffix: 20.0, keys.ODOM.suffix: 50.0,
    keys.SCAN.suffix: 10.0, keys.POSE.suffix: 10.0, keys.CMD_VEL.suffix: 10.0,
    keys.PARTICLES.suffix: 1.0, keys.BATTERY.suffix: 1.0, keys.NAV_STATUS.suffix: 1.0,
    keys.ROSOUT.suffix: 0.5, keys.PLAN.suffix: 0.2,
}


@dataclass(frozen=True)
class Message:
    t_s: float
    topic: keys.Topic
    payload: bytes


def _odom(t: float, pose: np.ndarray, v: float, w: float) -> object:
    m = messages
    vec = m.msg_class("geometry_msgs/msg/Vector3")
    return m.msg_class("nav_msgs/msg/Odometry")(
        header=m.header(t, "odom"), child_frame_id="base_link",
        pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(*map(float, pose)), covariance=np.zeros(36)),
        twist=m.msg_class("geometry_msgs/msg/TwistWithCovariance")(
            twist=m.msg_class("geometry_msgs/msg/Twist")(
                linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w)),
            covariance=np.zeros(36)))


def session(duration_s: float, t0_s: float = 1_457_330_400.0, seed: int = 0,
            particles: int = 500, map_shape: tuple[int, int] = (200, 200)) -> Iterator[Message]:
    """The session's messages in time order (see the module notes)."""
    m = messages
    rng = np.random.default_rng(seed)
    v, w = 0.5, 0.5 / 3.0
    dt = 0.01
    periods = {k: 1.0 / hz for k, hz in RATES_HZ.items()}
    due = {k: 0.0 for k in periods}
    by_suffix = {t.suffix: t for t in keys.TOPICS}
    cells = np.zeros(map_shape, np.int8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 100
    cells[50:60, 80:120] = -1
    yield Message(t0_s, keys.MAP, m.encode(m.occupancy_grid(cells, 0.05, (-5.0, -5.0, 0.0), t0_s),
                                           keys.MAP.msgtype))
    twist = m.msg_class("geometry_msgs/msg/Twist")
    vec = m.msg_class("geometry_msgs/msg/Vector3")
    n = int(round(duration_s / dt))
    for i in range(n + 1):
        rel = i * dt
        t = t0_s + rel
        a = w * rel
        truth = np.array([3.0 * math.sin(a), 3.0 - 3.0 * math.cos(a), a])
        odom = truth + np.array([0.01 * rel, -0.005 * rel, 0.001 * rel])
        for suffix in RATES_HZ:
            if rel + 1e-9 < due[suffix]:
                continue
            due[suffix] += periods[suffix]
            topic = by_suffix[suffix]
            if suffix == keys.CLOCK.suffix:
                msg: object = m.msg_class("rosgraph_msgs/msg/Clock")(clock=m.stamp(t))
            elif suffix == keys.GROUND_TRUTH.suffix:
                msg = m.msg_class("geometry_msgs/msg/PoseStamped")(header=m.header(t, "map"),
                                                                    pose=m.pose(*truth))
            elif suffix == keys.ODOM.suffix:
                msg = _odom(t, odom, v, w)
            elif suffix == keys.SCAN.suffix:
                ranges = (2.0 + rng.random(1081) * 3.0).astype(np.float32)
                ranges[::37] = np.inf
                msg = m.msg_class("sensor_msgs/msg/LaserScan")(
                    header=m.header(t, "laser"), angle_min=-0.75 * math.pi,
                    angle_max=0.75 * math.pi, angle_increment=1.5 * math.pi / 1080,
                    time_increment=0.0, scan_time=0.025, range_min=0.06, range_max=10.0,
                    ranges=ranges, intensities=np.zeros(0, np.float32))
            elif suffix == keys.POSE.suffix:
                est = truth + rng.normal(0.0, 0.02, 3)
                cov = np.zeros(36)
                cov[[0, 7, 35]] = [4e-4, 9e-4, 1e-3]
                cov[1] = cov[6] = 1e-4
                msg = m.msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
                    header=m.header(t, "map"),
                    pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
                        pose=m.pose(*est), covariance=cov))
            elif suffix == keys.CMD_VEL.suffix:
                msg = twist(linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
            elif suffix == keys.PARTICLES.suffix:
                pts = truth + rng.normal(0.0, 0.05, (particles, 3))
                msg = m.msg_class("geometry_msgs/msg/PoseArray")(
                    header=m.header(t, "map"), poses=[m.pose(*p) for p in pts])
            elif suffix == keys.BATTERY.suffix:
                nan = math.nan
                msg = m.msg_class("sensor_msgs/msg/BatteryState")(
                    header=m.header(t, "base_link"), voltage=25.0 - 1e-4 * rel,
                    temperature=nan, current=-2.0, charge=nan, capacity=nan,
                    design_capacity=40.0, percentage=0.9 - 1e-5 * rel,
                    power_supply_status=2, power_supply_health=0, power_supply_technology=0,
                    present=True, cell_voltage=np.zeros(0, np.float32),
                    cell_temperature=np.zeros(0, np.float32), location="", serial_number="")
            elif suffix == keys.NAV_STATUS.suffix:
                msg = m.msg_class(keys.NAV_STATUS.msgtype)(
                    header=m.header(t), goal_id=f"{int(t0_s)}.000000000", state=2, failure="",
                    recoveries=0, message="following")
            elif suffix == keys.ROSOUT.suffix:
                msg = m.msg_class(keys.ROSOUT.msgtype)(
                    stamp=m.stamp(t), level=20, name="localiser", msg=f"tick {i}", file="x.py",
                    function="f", line=1)
            else:  # plan
                s = np.linspace(a, a + 1.0, 100)
                poses = [m.msg_class("geometry_msgs/msg/PoseStamped")(
                    header=m.header(t, "map"), pose=m.pose(3.0 * math.sin(b), 3.0 - 3.0 * math.cos(b), b))
                    for b in s]
                msg = m.msg_class("nav_msgs/msg/Path")(header=m.header(t, "map"), poses=poses)
            yield Message(t, topic, m.encode(msg, topic.msgtype))
