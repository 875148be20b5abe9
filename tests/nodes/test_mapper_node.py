"""The mapper node: patrol maps at the localiser's pose, sent to a real map server.

* ACES (recorded CARMEN data): map_server as a ``fremen-nav up`` process seeded with a
  map of ACES; localiser and mapper in this process; the feeder plays odometry and
  scans; the patrol map lines up with the grid and the map server answers with an
  IntegrationResult.
* Bootstrap mode on ACES (in process).
* End to end: sim + driver + map_server + localiser + mapper from one config, driven
  along the corridor with cmd_vel; the localiser follows ``{ns}/ground_truth`` and the
  patrol map agrees with the rasterised office.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from fremen import mapio
from fremen.grid import FremenGrid
from fremen.localisation.common import MapGeometry, relative
from nodes.localiser import LocaliserNode
from nodes.mapper import MapperNode, MapperNodeConfig
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig, ZenohConfig, load_stack
from nodes.runtime.node import free_tcp_port, wait_for_nodes, zenoh_config
from nodes.runtime.timebase import parse_time
from nodes.runtime.worldfile import load_world
from tests.helpers import REPO, launched, write_stack

from .test_localiser_node import (
    Aces,
    Feeder,
    NodeSet,
    aces_localiser_config,
    carmen_robot,
    load_aces,
    needs_aces,
    odom_msg,
    pose_cov_msg,
    scan_msg,
    wait_until,
)


@pytest.fixture(scope="module")
def aces() -> Aces:
    return load_aces()


@pytest.fixture
def nodes_for(stack: StackConfig, router: zenoh.Session) -> Iterator[NodeSet]:
    made = NodeSet(stack)
    yield made
    made.close()


@pytest.fixture
def aces_nodes(stack: StackConfig, router: zenoh.Session, tmp_path: Path) -> Iterator[NodeSet]:
    made = NodeSet(dataclasses.replace(stack, robot=carmen_robot(tmp_path)))
    yield made
    made.close()


def patrol_state(t: float, mapping: bool, patrol_id: int = 1) -> Any:
    cls = messages.msg_class(messages.own_type("PatrolState"))
    return cls(header=messages.header(t, "map"), patrol_id=patrol_id,
               state=cls.PATROLLING if mapping else cls.IDLE, mapping=mapping)


def agreement(patrol: np.ndarray, truth: np.ndarray) -> tuple[float, int]:
    """Share of observed cells (patrol ≥ 0, truth known) whose occupied/free state agrees."""
    obs = (patrol >= 0) & (truth >= 0)
    agree = (patrol[obs] >= 50) == (truth[obs] >= 50)
    return float(agree.mean()) if agree.size else 0.0, int(obs.sum())


def body_speeds(t: np.ndarray, odom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    inc = relative(odom[:-1], odom[1:])
    dt = np.maximum(np.diff(t), 1e-3)
    v = np.concatenate([[0.0], np.hypot(inc[:, 0], inc[:, 1]) / dt])
    w = np.concatenate([[0.0], inc[:, 2] / dt])
    return v, w


# ---------------------------------------------------------------------- ACES + map server
@pytest.mark.system
@needs_aces
def test_patrol_map_lines_up_and_is_integrated(aces: Aces, tmp_path: Path, endpoint: str) -> None:
    g = aces.geometry
    seed_yaml = tmp_path / "aces.yaml"
    mapio.save_map_yaml(
        aces.grid, mapio.MapMeta(resolution_m=g.resolution_m, origin=g.origin, free_thresh=0.196),
        seed_yaml)
    grid_path = tmp_path / "aces.fremen"
    cfg = write_stack(tmp_path / "stack.yaml", endpoint, {
        "map_server": {"grid_path": str(grid_path), "seed_map_yaml": str(seed_yaml),
                       "seed_time": "1.0", "publish_period_s": 0.0,
                       "gate": {"min_observed_cells": 100}},
    })
    nodes = NodeSet(StackConfig(namespace="t", robot=carmen_robot(tmp_path),
                                zenoh=ZenohConfig(router_listen=(endpoint,))))
    with launched(cfg), contextlib.closing(nodes):
        feeder: Feeder = nodes(Feeder, (keys.PATROL_MAP,))
        wait_for_nodes(feeder.session, "t", ["map_server"], timeout_s=60)
        loc: LocaliserNode = nodes(LocaliserNode, aces_localiser_config(aces.reference[0]))
        mapper: MapperNode = nodes(MapperNode, MapperNodeConfig(still_time_s=0.5,
                                                                max_odom_age_s=1.0))
        wait_until(lambda: loc.core.maps_applied == 1 and mapper.core.geometry is not None, 30,
                   "the map server's map")
        feeder.wait_matched(feeder.odom_pub, feeder.scan_pub, feeder.state_pub)
        mg = mapper.core.geometry  # the FreMEn grid's geometry (resolution is float32 on the wire)
        assert mg.shape == g.shape and mg.resolution_m == pytest.approx(g.resolution_m, rel=1e-6)
        np.testing.assert_allclose(mg.origin, g.origin, atol=1e-6)
        n = 120
        t = aces.t[:n]
        v, w = body_speeds(t, aces.odom[:n])
        feeder.state_pub.put(patrol_state(float(t[0]) - 0.1, True))
        wait_until(lambda: mapper.core.mapping, what="mapping to start")
        for i in range(n):
            feeder.odom_pub.put(odom_msg(float(t[i]), aces.odom[i], max(v[i], 0.05), w[i]))
            feeder.scan_pub.put(scan_msg(float(t[i]), aces.scans[i]))
            wait_until(lambda i=i: mapper.core.scans_processed == i + 1, what=f"scan {i}")
        t_end = float(t[-1]) + 0.5
        feeder.state_pub.put(patrol_state(t_end, False))
        wait_until(lambda: not mapper.core.mapping, what="mapping to stop")
        assert mapper.patrol_maps == 0  # the robot has not stood still yet
        for k in range(4):
            feeder.odom_pub.put(odom_msg(t_end + 0.2 * k, aces.odom[n - 1]))
        pm = feeder.queues["patrol_map"].get(timeout=30)
        result = mapper.last_result
        assert result is not None, "no IntegrationResult"
        print(f"ACES patrol map: accepted={result.accepted} score={result.score:.3f} "
              f"reason={result.reason!r} cells_observed={result.cells_observed}")
        assert result.accepted, result.reason
        cells, res, origin, stamp = messages.grid_of(pm)
        assert cells.shape == g.shape and res == pytest.approx(g.resolution_m, rel=1e-6)
        np.testing.assert_allclose(origin, g.origin, atol=1e-6)
        assert stamp == pytest.approx(t_end)
        assert set(np.unique(cells).tolist()) <= {-1, 0, 100}
        share, observed = agreement(cells, aces.grid)
        print(f"ACES patrol map agrees with the reference map on {share:.1%} of {observed} cells")
        assert observed > 20000 and share > 0.95
        assert FremenGrid.load(grid_path).maps_integrated == 2
        assert not {"stale_pose", "no_pose", "no_odom", "stale_odom"} & set(mapper.drops.counts)


@needs_aces
def test_bootstrap_mode_builds_the_first_map(aces: Aces, aces_nodes) -> None:
    nodes_for = aces_nodes
    g = aces.geometry
    pad = 200  # the bootstrap mapper does not know the extent: a bigger grid
    geo = MapGeometry((g.height + 2 * pad, g.width + 2 * pad), g.resolution_m,
                      (g.origin[0] - pad * g.resolution_m, g.origin[1] - pad * g.resolution_m, 0.0))
    feeder: Feeder = nodes_for(Feeder, (keys.PATROL_MAP,))
    p0 = aces.reference[0]
    mapper: MapperNode = nodes_for(MapperNode, MapperNodeConfig(
        mode="bootstrap", autostart=True, shape_hw=geo.shape, resolution_m=geo.resolution_m,
        origin=geo.origin, initial_pose=(float(p0[0]), float(p0[1]), float(p0[2])),
        still_time_s=0.3, integrate=False, max_odom_age_s=1.0, insert_min_d_m=0.0,
        insert_min_a_rad=0.0))
    feeder.wait_matched(feeder.odom_pub, feeder.scan_pub, feeder.state_pub)
    n = 60
    t = aces.t[:n]
    v, w = body_speeds(t, aces.odom[:n])
    for i in range(n):
        feeder.odom_pub.put(odom_msg(float(t[i]), aces.odom[i], max(v[i], 0.05), w[i]))
        feeder.scan_pub.put(scan_msg(float(t[i]), aces.scans[i]))
        wait_until(lambda i=i: mapper.core.scans_processed == i + 1, what=f"scan {i}")
    boot = mapper.core.bootstrap
    assert boot is not None and boot.matched >= n // 2
    est = boot.pose
    ref = aces.reference[n - 1]
    drift = math.hypot(est[0] - ref[0], est[1] - ref[1])
    odo_drift = math.hypot(*(relative(aces.odom[0], aces.odom[n - 1])[:2]
                             - relative(aces.reference[0], ref)[:2]))
    print(f"bootstrap: end drift {drift:.3f} m (odometry alone {odo_drift:.3f} m)")
    t_end = float(t[-1]) + 0.5
    feeder.state_pub.put(patrol_state(t_end, False))
    # The stop and the odometry travel on different keys, so the odometry may be taken
    # before the stop: it goes on, the robot standing still, until the map comes.
    pm = None
    for k in range(100):
        feeder.odom_pub.put(odom_msg(t_end + 0.2 * k, aces.odom[n - 1]))
        with contextlib.suppress(queue.Empty):
            pm = feeder.queues["patrol_map"].get(timeout=0.2)
            break
    assert pm is not None, "no patrol map 20 s after the stop"
    cells, res, origin, stamp = messages.grid_of(pm)
    assert cells.shape == geo.shape and stamp == pytest.approx(t_end)
    inner = cells[pad:-pad, pad:-pad]
    share, observed = agreement(inner, aces.grid)
    print(f"bootstrap map agrees with the reference map on {share:.1%} of {observed} cells")
    assert share > 0.9 and drift < 0.5


def test_patrol_mode_bad_input_and_the_laser_mount(nodes_for) -> None:
    feeder: Feeder = nodes_for(Feeder, (keys.PATROL_MAP,))
    mapper: MapperNode = nodes_for(MapperNode, MapperNodeConfig(
        pose_wait_s=0.0, odom_wait_s=0.0, still_time_s=0.2, integrate_timeout_s=1.0))
    feeder.wait_matched(feeder.odom_pub, feeder.scan_pub, feeder.state_pub, feeder.pose_pub,
                        feeder.map_pub)
    angles = np.linspace(-math.pi / 2, math.pi / 2, 91)
    from fremen.localisation.common import LaserScan

    scan = LaserScan.from_ranges(np.full(91, 2.0), angles[0], angles[1] - angles[0], 0.05, 10.0)
    feeder.state_pub.put(patrol_state(1.0, True))
    wait_until(lambda: mapper.core.mapping, what="mapping")
    feeder.odom_pub.put(odom_msg(1.0, np.zeros(3)))
    # The odometry and the scan travel on different keys: a loaded machine may deliver
    # the scan first (a no_odom drop), so the scan goes again until the odometry is in
    # and the missing map is what drops it.
    for _ in range(20):
        feeder.scan_pub.put(scan_msg(1.0, scan))
        with contextlib.suppress(AssertionError):
            wait_until(lambda: mapper.drops.counts["no_map"] >= 1, timeout_s=0.5)
            break
    assert mapper.drops.counts["no_map"] >= 1
    geo = MapGeometry((60, 100), 0.05, (-2.0, -1.5, 0.0))
    feeder.map_pub.put(messages.occupancy_grid(np.zeros(geo.shape, np.int8), geo.resolution_m,
                                               geo.origin, 1.0))
    wait_until(lambda: mapper.core.geometry is not None, what="geometry")
    feeder.scan_pub.put(scan_msg(1.0, scan))
    wait_until(lambda: mapper.drops.counts["no_pose"] == 1, what="no_pose drop")
    feeder.pose_pub.put(pose_cov_msg(1.0, np.zeros(3), np.zeros(36), frame="odom"))
    wait_until(lambda: mapper.drops.counts["bad_pose"] == 1, what="bad_pose drop")
    feeder.pose_pub.put(pose_cov_msg(1.0, np.zeros(3), np.zeros(36)))
    wait_until(lambda: mapper.core.map_odom.latest() is not None, what="the pose")
    feeder.scan_pub.put(scan_msg(1.0, scan))
    wait_until(lambda: mapper.core.scans_inserted == 1, what="an insert")
    nan_scan = LaserScan.from_ranges(np.full(91, np.nan), angles[0], angles[1] - angles[0],
                                     0.05, 10.0)
    feeder.scan_pub.put(scan_msg(1.0, nan_scan))
    wait_until(lambda: mapper.core.scans_processed == 4, what="the NaN scan")
    # The patrol ends with the robot still: the map (this geometry) is published even
    # without a map server (the integrate query fails and is logged).
    feeder.state_pub.put(patrol_state(2.0, False))
    wait_until(lambda: mapper.core.awaiting_stillness and not mapper.core.mapping, what="the end")
    for k in range(3):
        feeder.odom_pub.put(odom_msg(2.0 + 0.1 * k, np.zeros(3)))
    cells, _, _, stamp = messages.grid_of(feeder.queues["patrol_map"].get(timeout=10))
    assert stamp == pytest.approx(2.0) and mapper.patrol_maps == 1
    # The shipped robot's laser is 0.15 m ahead of base_link: the 2 m beams ahead end
    # 2.15 m ahead of it.
    rows, cols = np.nonzero(cells[27:33] == 100)
    ahead = geo.origin[0] + (cols + 0.5) * geo.resolution_m
    assert rows.size > 0 and np.all(np.abs(ahead - 2.15) < 0.05), ahead


# ---------------------------------------------------------------------- end to end
NS = "e2e"
START_ISO = "2016-03-07T06:00:00"
START_POSE = (5.0, 9.75, 0.0)
RES = 0.05


class EndToEnd:
    """sim + driver + map_server + localiser + mapper behind one ``fremen-nav up``."""

    def __init__(self, tmp: Path, endpoint: str) -> None:
        robot = yaml.safe_load((REPO / "configs" / "robots" / "scitos_g5.yaml").read_text())
        robot["laser"]["scan_period_s"] = 0.05  # 20 Hz: a lighter load on a small CI box
        robot["limits"]["max_speed_mps"] = 0.5
        robot_path = tmp / "robot.yaml"
        robot_path.write_text(yaml.safe_dump(robot))
        self.world_path = REPO / "configs" / "office.yaml"
        self.world = load_world(self.world_path)
        self.t0 = parse_time(START_ISO, self.world.utc_offset_s)
        (ox, oy), self.shape = self.world.grid_geometry(RES, margin_m=1.0)
        # The office's walls lie on whole metres and half metres. On a grid whose cell
        # edges fall on them, a wall is the cell on either side of the edge, 50:50 for
        # the laser and by convention for the rasteriser; shifting the grid by half a
        # cell puts them on cell centres, so that a per-cell comparison is fair.
        ox, oy = ox - 0.5 * RES, oy - 0.5 * RES
        self.origin = (ox, oy, 0.0)
        seed = self.world.rasterise(self.t0, RES, (ox, oy), self.shape)
        seed_yaml = tmp / "office_map.yaml"
        mapio.save_map_yaml(
            seed, mapio.MapMeta(resolution_m=RES, origin=self.origin, free_thresh=0.196), seed_yaml)
        self.grid_path = tmp / "office.fremen"
        can_port, laser_port = free_tcp_port(), free_tcp_port()
        doc = {
            "namespace": NS, "robot": str(robot_path), "use_sim_time": True,
            "log_level": "info", "zenoh": {"router_listen": [endpoint]},
            "nodes": {
                "sim": {"world_path": str(self.world_path), "start_time": START_ISO,
                        "start_pose": list(START_POSE), "real_time_factor": 2.0,
                        "can_port": can_port, "laser_port": laser_port, "cmd_timeout_s": 30.0},
                "driver": {"can": {"interface": "socketcand", "port": can_port},
                           "laser": {"port": laser_port, "range_max_m": 10.0}},
                "map_server": {"grid_path": str(self.grid_path), "seed_map_yaml": str(seed_yaml),
                               "seed_time": f"{self.t0:.3f}", "publish_period_s": 2.0},
                # The sim's odometry is good: nav2's default alphas (0.2) would make the
                # filter lag ~4 % of the distance along a featureless corridor.
                "localiser": {"initial_pose": list(START_POSE), "initial_std": [0.1, 0.1, 0.05],
                              "seed": 0, "particles_period_s": -1.0,
                              "mcl": {"motion": {"alpha1": 0.01, "alpha2": 0.005,
                                                 "alpha3": 0.01, "alpha4": 0.005}}},
                # Far grazing beams and scans taken while turning smear walls by a cell.
                "mapper": {"still_time_s": 1.0, "max_yaw_rate_radps": 0.2,
                           "max_usable_range_m": 5.0, "align": True},
            },
        }
        self.config = tmp / "e2e.yaml"
        self.config.write_text(yaml.safe_dump(doc))
        self.log_path = tmp / "e2e.log"
        self._log = self.log_path.open("wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "up", str(self.config)],
                                     cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        self.session = zenoh.open(zenoh_config(load_stack(self.config).zenoh))
        self.lock = threading.Lock()
        self.poses: list[tuple[float, np.ndarray]] = []
        self.truth: list[tuple[float, np.ndarray]] = []
        self.clock = 0.0
        self.odom_q: queue.Queue[Any] = queue.Queue()
        self.patrol_maps: queue.Queue[Any] = queue.Queue()
        self._subs = [
            self.session.declare_subscriber(keys.POSE.key(NS), self._on_pose),
            self.session.declare_subscriber(keys.GROUND_TRUTH.key(NS), self._on_truth),
            self.session.declare_subscriber(keys.CLOCK.key(NS), self._on_clock),
            self.session.declare_subscriber(keys.ODOM.key(NS), lambda s: self.odom_q.put(s)),
            self.session.declare_subscriber(
                keys.PATROL_MAP.key(NS),
                lambda s: self.patrol_maps.put(messages.decode(s.payload.to_bytes(),
                                                               keys.PATROL_MAP.msgtype))),
        ]
        self.cmd_pub = self.session.declare_publisher(keys.CMD_VEL.key(NS))
        self.state_pub = self.session.declare_publisher(keys.PATROL_STATE.key(NS))

    def _on_pose(self, sample: Any) -> None:
        m = messages.decode(sample.payload.to_bytes(), keys.POSE.msgtype)
        p = m.pose.pose
        with self.lock:
            self.poses.append((messages.stamp_to_s(m.header.stamp), np.array(
                [p.position.x, p.position.y, messages.yaw_of(p.orientation)])))

    def _on_truth(self, sample: Any) -> None:
        m = messages.decode(sample.payload.to_bytes(), keys.GROUND_TRUTH.msgtype)
        p = m.pose
        with self.lock:
            self.truth.append((messages.stamp_to_s(m.header.stamp), np.array(
                [p.position.x, p.position.y, messages.yaw_of(p.orientation)])))

    def _on_clock(self, sample: Any) -> None:
        m = messages.decode(sample.payload.to_bytes(), keys.CLOCK.msgtype)
        self.clock = messages.stamp_to_s(m.clock)

    def cmd(self, v: float, w: float = 0.0) -> None:
        tw = messages.msg_class("geometry_msgs/msg/Twist")
        vec = messages.msg_class("geometry_msgs/msg/Vector3")
        msg = tw(linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
        self.cmd_pub.put(messages.encode(msg, keys.CMD_VEL.msgtype))

    def patrol(self, mapping: bool) -> None:
        self.state_pub.put(messages.encode(patrol_state(self.clock, mapping),
                                           keys.PATROL_STATE.msgtype))

    def gt_x(self) -> float:
        with self.lock:
            return float(self.truth[-1][1][0]) if self.truth else math.nan

    def gt_yaw(self) -> float:
        with self.lock:
            return float(self.truth[-1][1][2]) if self.truth else math.nan

    def drive(self, v: float, w: float, until: Any, max_odom: int = 3000) -> None:
        while not self.odom_q.empty():
            self.odom_q.get_nowait()
        for _ in range(max_odom):
            self.odom_q.get(timeout=5.0)
            if until():
                return
            self.cmd(v, w)
        raise AssertionError("the robot did not get there")

    def errors(self) -> np.ndarray:
        with self.lock:
            tt = np.array([t for t, _ in self.truth])
            gt = np.array([p for _, p in self.truth])
            poses = list(self.poses)
        out = []
        for t, p in poses:
            i = int(np.clip(np.searchsorted(tt, t), 1, tt.size - 1))
            j = i if abs(tt[i] - t) < abs(tt[i - 1] - t) else i - 1
            out.append(math.hypot(*(p[:2] - gt[j][:2])))
        return np.array(out)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


@pytest.fixture
def e2e(tmp_path: Path, endpoint: str) -> Iterator[EndToEnd]:
    s = EndToEnd(tmp_path, endpoint)
    try:
        wait_for_nodes(s.session, NS, ["sim", "driver", "map_server", "localiser", "mapper"],
                       timeout_s=60)
        yield s
    except BaseException:
        print(s.log_path.read_text()[-5000:])
        raise
    finally:
        s.close()


@pytest.mark.system
def test_end_to_end_with_sim_and_driver(e2e: EndToEnd) -> None:
    # Localised at the start pose on the map server's prediction.
    wait_until(lambda: len(e2e.poses) > 0 and len(e2e.truth) > 0, 40, "the first pose")
    e2e.patrol(True)
    x0 = e2e.gt_x()
    e2e.drive(0.4, 0.0, lambda: e2e.gt_x() > x0 + 5.5)
    e2e.drive(0.0, 0.6, lambda: e2e.gt_yaw() > 0.7)  # turn on the spot
    e2e.patrol(False)  # then no more cmd_vel: the driver's watchdog stops the robot
    try:
        pm = e2e.patrol_maps.get(timeout=30)
    except queue.Empty:
        print(e2e.log_path.read_text()[-5000:])
        raise
    err = e2e.errors()
    print(f"end to end: {err.size} poses, position error median {np.median(err):.3f} m, "
          f"max {err.max():.3f} m")
    assert err.size > 20 and err.max() < 0.2
    cells, res, origin, t_end = messages.grid_of(pm)
    assert cells.shape == tuple(e2e.shape) and res == pytest.approx(RES, rel=1e-6)
    np.testing.assert_allclose(origin, e2e.origin, atol=1e-6)
    truth = e2e.world.rasterise(t_end, RES, e2e.origin[:2], e2e.shape)
    share, observed = agreement(cells, truth)
    print(f"end to end: patrol map agrees with the rasterised office on {share:.2%} of "
          f"{observed} observed cells")
    assert observed > 4000 and share >= 0.97
    # Beyond the 5 m used for mapping from anywhere on the path, cells stay unknown.
    xs = origin[0] + (np.arange(cells.shape[1]) + 0.5) * RES
    assert np.all(cells[:, xs > x0 + 5.5 + 5.5] == -1)
    assert np.all(cells[:, xs < x0 - 5.5] == -1)
    log = e2e.log_path.read_text()
    assert "map integration: accepted=True" in log, log[-3000:]
    assert FremenGrid.load(e2e.grid_path).maps_integrated == 2
