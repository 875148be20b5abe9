"""The localiser node on loopback Zenoh, fed with recorded CARMEN data (ACES).

The node runs in this process against an embedded router; a feeder node publishes the
map (latched), odometry and scans with their recorded stamps, and each step waits for
the pose stamped like its scan (data, not sleeps). The map comes from the log's
corrected poses and the odometry is synthesised from them with noise, as in
:func:`nodes.experiments.carmen.run_carmen_experiment`.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from fremen.carmen import read_log
from fremen.localisation.common import LaserScan, MapGeometry, compose, wrap_angle
from fremen.localisation.likelihood import LikelihoodFieldConfig
from fremen.localisation.mcl import MclConfig, SensorModelConfig
from fremen.localisation.motion import OdometryMotionConfig
from fremen.mapping.occupancy import OccupancyMapper, OccupancyMapperConfig
from nodes.experiments.carmen import synthesise_odometry
from nodes.localiser import LocaliserNode, LocaliserNodeConfig
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.node import Node
from tests.helpers import ACES, needs_aces, wait_until

# ---------------------------------------------------------------------- helpers


def scan_msg(t: float, scan: LaserScan) -> Any:
    n = scan.size
    return messages.msg_class("sensor_msgs/msg/LaserScan")(
        header=messages.header(t, "laser"), angle_min=scan.angle_min_rad,
        angle_max=scan.angle_min_rad + scan.angle_increment_rad * (n - 1),
        angle_increment=scan.angle_increment_rad, time_increment=0.0, scan_time=0.0,
        range_min=scan.range_min_m, range_max=scan.range_max_m,
        ranges=scan.ranges_m.astype(np.float32), intensities=np.zeros(0, np.float32))


def odom_msg(t: float, pose: np.ndarray, v: float = 0.0, w: float = 0.0) -> Any:
    m = messages
    vec = m.msg_class("geometry_msgs/msg/Vector3")
    return m.msg_class("nav_msgs/msg/Odometry")(
        header=m.header(t, "odom"), child_frame_id="base_link",
        pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(*map(float, pose)), covariance=np.zeros(36)),
        twist=m.msg_class("geometry_msgs/msg/TwistWithCovariance")(
            twist=m.msg_class("geometry_msgs/msg/Twist")(
                linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(w))),
            covariance=np.zeros(36)))


def pose_cov_msg(t: float, pose: np.ndarray, cov36: np.ndarray, frame: str = "map") -> Any:
    m = messages
    return m.msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
        header=m.header(t, frame),
        pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(*map(float, pose)), covariance=np.asarray(cov36, float)))


class Feeder(Node):
    """The test's side of the bus: publishes inputs, collects outputs into queues."""

    def __init__(self, stack: StackConfig, listen: tuple[keys.Topic, ...] = ()) -> None:
        super().__init__("feeder", stack)
        self.map_pub = self.publisher(keys.MAP, latched=True)
        self.odom_pub = self.publisher(keys.ODOM)
        self.scan_pub = self.publisher(keys.SCAN)
        self.init_pub = self.publisher(keys.INITIAL_POSE)
        self.pose_pub = self.publisher(keys.POSE)
        self.state_pub = self.publisher(keys.PATROL_STATE)
        self.queues: dict[str, queue.Queue[Any]] = {}
        for topic in listen:
            q: queue.Queue[Any] = queue.Queue()
            self.queues[topic.suffix] = q
            self.subscribe(topic, q.put)

    def wait_matched(self, *pubs: Any) -> None:
        """Synchronise on the subscribers' declarations having reached us."""
        wait_until(lambda: all(p.matching() for p in pubs), what="matching subscribers")

    def raw(self, topic: keys.Topic, payload: bytes) -> None:
        self.session.put(topic.key(self.ns), payload)


@dataclass
class Aces:
    t: np.ndarray           # (N,) scan stamps
    reference: np.ndarray   # (N, 3) corrected poses
    odom: np.ndarray        # (N, 3) synthetic noisy odometry
    scans: list[LaserScan]
    geometry: MapGeometry
    grid: np.ndarray        # thresholded map from the corrected poses


def build_map(reference: np.ndarray, scans: list[LaserScan], geo: MapGeometry,
              step: int = 1) -> np.ndarray:
    mapper = OccupancyMapper(geo, OccupancyMapperConfig(no_return_clear_m=20.0))
    for p, s in zip(reference[::step], scans[::step], strict=True):
        mapper.insert(LaserScan(np.where(s.ranges_m > 30.0, np.inf, s.ranges_m),
                                s.angle_min_rad, s.angle_increment_rad, 0.0, 30.0 + 1e-6), p)
    return mapper.occupancy_grid(thresholded=True)


@pytest.fixture(scope="module")
def aces() -> Aces:
    return load_aces()


def load_aces() -> Aces:
    log = read_log(ACES)
    lasers = [r for r in log.lasers if r.laser_pose is not None]
    reference = np.array([r.laser_pose for r in lasers], dtype=float)
    scans = [LaserScan.from_ranges(r.ranges_m, r.angle_min_rad, r.angle_increment_rad, 0.0, 50.0)
             for r in lasers]
    xy = [reference[:, :2]]
    for p, s in zip(reference, scans, strict=True):
        m = s.hit_mask() & (s.ranges_m < 30.0)
        a = p[2] + s.angles_rad()[m]
        xy.append(np.stack([p[0] + s.ranges_m[m] * np.cos(a), p[1] + s.ranges_m[m] * np.sin(a)], 1))
    pts = np.concatenate(xy)
    lo, hi = pts.min(0) - 2.0, pts.max(0) + 2.0
    res = 0.05
    geo = MapGeometry((math.ceil((hi[1] - lo[1]) / res), math.ceil((hi[0] - lo[0]) / res)), res,
                      (float(lo[0]), float(lo[1]), 0.0))
    odom = synthesise_odometry(reference, np.random.default_rng(7))
    return Aces(np.array([r.timestamp_s for r in lasers]), reference, odom, scans, geo,
                build_map(reference, scans, geo))


def aces_localiser_config(initial: np.ndarray) -> LocaliserNodeConfig:
    # About twice the synthetic odometry noise (alphas are variances), as the experiment.
    return LocaliserNodeConfig(
        initial_pose=(float(initial[0]), float(initial[1]), float(initial[2])),
        initial_std=(0.3, 0.3, math.radians(10.0)),
        pose_period_s=0.0,
        particles_period_s=0.0,
        max_odom_age_s=1.0,
        seed=3,
        mcl=MclConfig(
            min_particles=500, max_particles=2000, update_min_d_m=0.0, update_min_a_rad=0.0,
            motion=OdometryMotionConfig(alpha1=0.0036, alpha2=0.0049, alpha3=0.01, alpha4=0.001),
            sensor=SensorModelConfig(max_beams=90, sigma_hit_m=0.1, combine="product",
                                     product_exponent=0.1),
        ),
        likelihood=LikelihoodFieldConfig(max_dist_m=2.0),
    )


class NodeSet:
    """Nodes run in this process on ``stack``; announced at once, closed in reverse."""

    def __init__(self, stack: StackConfig) -> None:
        self.stack = stack
        self.made: list[Node] = []

    def __call__(self, cls: type, *args: Any, **kw: Any) -> Any:
        n = cls(self.stack, *args, **kw)
        self.made.append(n)
        n.announce()
        return n

    def close(self) -> None:
        for n in reversed(self.made):
            n.close()


@pytest.fixture
def nodes_for(stack: StackConfig, router: zenoh.Session) -> Iterator[NodeSet]:
    """In-process nodes against the embedded router of the conftest."""
    made = NodeSet(stack)
    yield made
    made.close()


def carmen_robot(tmp: Path) -> str:
    """A robot description with the laser on base_link: CARMEN's corrected log gives
    the laser's poses, which the tests use as base_link's."""
    path = tmp / "carmen_robot.yaml"
    path.write_text("name: carmen\nlaser: {mount: [0.0, 0.0, 0.0]}\n")
    return str(path)


@pytest.fixture
def aces_nodes(stack: StackConfig, router: zenoh.Session, tmp_path: Path) -> Iterator[NodeSet]:
    """In-process nodes of a robot whose laser sits on base_link (the ACES log's)."""
    made = NodeSet(dataclasses.replace(stack, robot=carmen_robot(tmp_path)))
    yield made
    made.close()


def _pose_xyyaw(msg: Any) -> np.ndarray:
    p = msg.pose.pose
    return np.array([p.position.x, p.position.y, messages.yaw_of(p.orientation)])


def next_with_stamp(q: queue.Queue[Any], t: float, timeout_s: float = 5.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        msg = q.get(timeout=max(0.01, deadline - time.monotonic()))
        if abs(messages.stamp_to_s(msg.header.stamp) - t) < 1e-6:
            return msg


def send_odom(feeder: Feeder, loc: LocaliserNode, t: float, pose: np.ndarray) -> None:
    """Odometry at ``t``, waited for until the node has it.

    A scan sent next travels on another key and may overtake it on a loaded machine by
    more than the node's ``odom_wait_s``, and then be dropped as ``stale_odom``.
    """
    feeder.odom_pub.put(odom_msg(t, pose))

    def arrived() -> bool:
        last = loc.core.odom.latest()
        return last is not None and last.t_s >= t - 1e-9

    wait_until(arrived, what=f"odometry at {t} s")


# ---------------------------------------------------------------------- tests
@needs_aces
def test_tracks_corrected_poses_and_survives_a_map_swap(aces: Aces, aces_nodes) -> None:
    nodes_for = aces_nodes
    feeder = nodes_for(Feeder, (keys.POSE, keys.PARTICLES))
    g = aces.geometry
    feeder.map_pub.put(messages.occupancy_grid(aces.grid, g.resolution_m, g.origin, 1.0))
    start = compose(aces.reference[0], np.array([0.2, -0.15, math.radians(4.0)]))
    loc: LocaliserNode = nodes_for(LocaliserNode, aces_localiser_config(start))
    wait_until(lambda: loc.core.maps_applied == 1, what="the first map")
    feeder.wait_matched(feeder.odom_pub, feeder.scan_pub)
    n, swap_at = 160, 80
    est = np.full((n, 3), np.nan)
    for i in range(n):
        if i == swap_at:
            # A new prediction: another map of the same place, with another stamp.
            grid2 = build_map(aces.reference, aces.scans, g, step=2)
            feeder.map_pub.put(messages.occupancy_grid(grid2, g.resolution_m, g.origin, 2.0))
            wait_until(lambda: loc.core.maps_applied == 2, what="the swapped map")
        t = float(aces.t[i])
        send_odom(feeder, loc, t, aces.odom[i])
        feeder.scan_pub.put(scan_msg(t, aces.scans[i]))
        est[i] = _pose_xyyaw(next_with_stamp(feeder.queues["pose"], t))
    err = np.hypot(*(est[:, :2] - aces.reference[:n, :2]).T)
    yaw_err = np.abs(wrap_angle(est[:, 2] - aces.reference[:n, 2]))
    before = float(np.sqrt(np.mean(err[5:swap_at] ** 2)))
    after = float(np.sqrt(np.mean(err[swap_at:] ** 2)))
    print(f"ACES localiser node RMSE: {before:.3f} m before, {after:.3f} m after the swap; "
          f"max {err[5:].max():.3f} m, heading RMSE {math.degrees(np.sqrt(np.mean(yaw_err[5:]**2))):.2f} deg")
    assert before < 0.15 and after < 0.15
    assert err[swap_at:].max() < 0.5  # the swap did not reset or throw the filter
    assert loc.core.corrections == n and not loc.drops.counts
    parts = feeder.queues["particles"].get(timeout=5.0)
    assert parts.header.frame_id == "map" and 500 <= len(parts.poses) <= 2000


def test_bad_input_is_counted_and_dropped(nodes_for) -> None:
    feeder = nodes_for(Feeder, (keys.POSE,))
    loc: LocaliserNode = nodes_for(LocaliserNode, LocaliserNodeConfig(pose_period_s=0.0, seed=0))
    feeder.wait_matched(feeder.odom_pub, feeder.scan_pub, feeder.init_pub, feeder.map_pub)
    # A 10 m x 6 m room at 5 cm.
    geo = MapGeometry((120, 200), 0.05, (-1.0, -1.0, 0.0))
    grid = np.zeros(geo.shape, np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)
    scan = LaserScan.from_ranges(np.full(181, 2.0), angles[0], angles[1] - angles[0], 0.05, 10.0)
    # A scan before any map, garbage on the scan key, non-finite odometry.
    send_odom(feeder, loc, 1.0, np.zeros(3))
    feeder.scan_pub.put(scan_msg(1.0, scan))
    wait_until(lambda: loc.drops.counts["no_map"] == 1, what="no_map drop")
    feeder.raw(keys.SCAN, b"\x00\x01\x00\x00garbage")
    wait_until(lambda: loc.drops.counts["malformed"] == 1, what="malformed drop")
    feeder.odom_pub.put(odom_msg(1.5, np.array([np.nan, 0.0, 0.0])))
    wait_until(lambda: loc.drops.counts["bad_odom"] == 1, what="bad_odom drop")
    # The map arrives, but there is neither an initial pose nor global localisation.
    feeder.map_pub.put(messages.occupancy_grid(grid, geo.resolution_m, geo.origin, 1.0))
    wait_until(lambda: loc.core.maps_applied == 1, what="map")
    send_odom(feeder, loc, 2.0, np.zeros(3))
    feeder.scan_pub.put(scan_msg(2.0, scan))
    wait_until(lambda: loc.drops.counts["not_initialised"] == 1, what="not_initialised drop")
    # An initial pose in the wrong frame is refused; one in the map frame is used, with
    # its covariance.
    cov = np.zeros(36)
    cov[0], cov[7], cov[35] = 0.01, 0.04, 0.0025
    feeder.init_pub.put(pose_cov_msg(2.0, np.array([4.0, 2.0, 0.5]), cov, frame="odom"))
    wait_until(lambda: loc.drops.counts["bad_initial_pose"] == 1, what="bad_initial_pose drop")
    feeder.init_pub.put(pose_cov_msg(2.0, np.array([4.0, 2.0, 0.5]), cov))
    wait_until(lambda: loc.core.mcl is not None and loc.core.mcl.particles.shape[0] > 0, what="init")
    p = loc.core.mcl.particles
    np.testing.assert_allclose(p.mean(0), [4.0, 2.0, 0.5], atol=0.03)
    np.testing.assert_allclose(p.std(0), [0.1, 0.2, 0.05], rtol=0.15)
    # A scan of NaNs only: its measurement is dropped, the node carries on.
    nan_scan = LaserScan.from_ranges(np.full(181, np.nan), angles[0], angles[1] - angles[0],
                                     0.05, 10.0)
    send_odom(feeder, loc, 3.0, np.zeros(3))
    feeder.scan_pub.put(scan_msg(3.0, nan_scan))
    wait_until(lambda: loc.drops.counts["no_returns"] == 1, what="no_returns drop")
    feeder.scan_pub.put(scan_msg(3.0, scan))
    msg = next_with_stamp(feeder.queues["pose"], 3.0)
    cov6 = np.asarray(msg.pose.covariance).reshape(6, 6)
    assert msg.header.frame_id == "map" and cov6[0, 0] > 0 and cov6[5, 5] > 0
    assert cov6[2, 2] == 0 and np.allclose(cov6, cov6.T)
    # The same map again (the map server republishes): no rebuild.
    feeder.map_pub.put(messages.occupancy_grid(grid, geo.resolution_m, geo.origin, 5.0))
    wait_until(lambda: loc.core.maps_unchanged == 1, what="unchanged map")
    assert loc.core.maps_applied == 1


def test_scans_project_through_the_robot_descriptions_laser_mount(nodes_for) -> None:
    """The default robot's laser sits 0.15 m ahead of base_link: the pose is base_link's."""
    from tests.fremen.localisation.conftest import room_geometry, room_grid, room_scan

    assert nodes_for.stack.robot is None  # the shipped SCITOS-G5, laser at (0.15, 0, 0)
    feeder = nodes_for(Feeder, (keys.POSE,))
    geo = room_geometry()
    feeder.map_pub.put(messages.occupancy_grid(room_grid(), geo.resolution_m, geo.origin, 1.0))
    base = np.array([3.1, 3.2, 0.4])
    cfg = LocaliserNodeConfig(
        initial_pose=(3.1, 3.2, 0.4), initial_std=(0.2, 0.2, 0.02), pose_period_s=0.0,
        seed=1, mcl=MclConfig(update_min_d_m=0.0, update_min_a_rad=0.0, sensor=SensorModelConfig(
            combine="product", product_exponent=0.5, sigma_hit_m=0.05, max_beams=90)))
    loc: LocaliserNode = nodes_for(LocaliserNode, cfg)
    assert loc.robot.laser.mount == (0.15, 0.0, 0.0)
    wait_until(lambda: loc.core.maps_applied == 1, what="the map")
    feeder.wait_matched(feeder.odom_pub, feeder.scan_pub)
    scan = room_scan(compose(base, np.array(loc.robot.laser.mount)))
    for i in range(10):
        t = 1.0 + 0.1 * i
        send_odom(feeder, loc, t, np.zeros(3))
        feeder.scan_pub.put(scan_msg(t, scan))
        est = _pose_xyyaw(next_with_stamp(feeder.queues["pose"], t))
    assert math.hypot(*(est[:2] - base[:2])) < 0.04
