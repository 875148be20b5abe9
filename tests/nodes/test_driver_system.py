"""The driver against the emulated devices, in separate processes on loopback Zenoh.

One stack per module: an embedded router here, ``python -m nodes.cli node sim`` and
``... node driver`` as child processes, a config with free ports in tmp_path. The sim's
own base timeout is set long (30 s), so only the driver's watchdog can stop the robot.
"""

from __future__ import annotations

import math
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import yaml
import zenoh

from drivers import ports
from drivers.scitos_can import EmergencyStop, EmergencyStopReset, ScitosCodec
from nodes.runtime import keys, messages
from nodes.runtime.config import load_stack
from nodes.runtime.node import free_tcp_port, open_router, wait_for_nodes, zenoh_config

pytestmark = pytest.mark.system

NS = "robot"
REPO = Path(__file__).resolve().parents[2]
LASER_DROP_PERIOD_S = 3.0


class Stack:
    def __init__(self, tmp: Path) -> None:
        self.can_port, self.laser_port, zport = free_tcp_port(), free_tcp_port(), free_tcp_port()
        robot = yaml.safe_load((REPO / "configs" / "robots" / "scitos_g5.yaml").read_text())
        robot["limits"]["max_speed_mps"] = 0.4
        robot_path = tmp / "robot.yaml"
        robot_path.write_text(yaml.safe_dump(robot))
        cfg = {
            "namespace": NS,
            "robot": str(robot_path),
            "use_sim_time": True,
            "zenoh": {"router_listen": [f"tcp/127.0.0.1:{zport}"]},
            "nodes": {
                "sim": {
                    "world_path": str(REPO / "configs" / "office.yaml"),
                    "start_pose": [5.0, 9.75, 0.0],
                    "can_port": self.can_port,
                    "laser_port": self.laser_port,
                    "cmd_timeout_s": 30.0,
                    "laser_drop_period_s": LASER_DROP_PERIOD_S,
                },
                "driver": {
                    "can": {"interface": "socketcand", "port": self.can_port},
                    "laser": {"port": self.laser_port, "range_max_m": 10.0},
                },
            },
        }
        self.path = tmp / "stack.yaml"
        self.path.write_text(yaml.safe_dump(cfg))
        stack = load_stack(self.path)
        self.router = open_router(stack.zenoh.router_listen)
        self.procs = [
            subprocess.Popen([sys.executable, "-m", "nodes.cli", "node", n, "--config",
                              str(self.path)], cwd=REPO)
            for n in ("sim", "driver")
        ]
        self.session = zenoh.open(zenoh_config(stack.zenoh))
        wait_for_nodes(self.session, NS, ["sim", "driver"], timeout_s=30.0)
        self.cmd_pub = self.session.declare_publisher(keys.CMD_VEL.key(NS))
        self.latest: dict[str, Any] = {}
        self._subs: list[Any] = []
        self._listeners: dict[str, list[Callable[[Any], None]]] = {}
        self._lock = threading.Lock()
        for t in (keys.CLOCK, keys.GROUND_TRUTH, keys.ODOM, keys.BASE_STATE, keys.SCAN):
            self._subs.append(self.session.declare_subscriber(t.key(NS), self._on(t)))

    def _on(self, topic: keys.Topic) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            msg = messages.decode(sample.payload.to_bytes(), topic.msgtype)
            with self._lock:
                self.latest[topic.suffix] = msg
                listeners = list(self._listeners.get(topic.suffix, []))
            for fn in listeners:
                fn(msg)
        return cb

    def stream(self, topic: keys.Topic) -> queue.Queue[Any]:
        q: queue.Queue[Any] = queue.Queue()
        with self._lock:
            self._listeners.setdefault(topic.suffix, []).append(q.put)
        return q

    def unstream(self, topic: keys.Topic) -> None:
        with self._lock:
            self._listeners[topic.suffix] = []

    def now(self) -> float:
        return messages.stamp_to_s(self.latest["clock"].clock)

    def gt_x(self) -> float:
        return float(self.latest["ground_truth"].pose.position.x)

    def cmd(self, v: float, w: float = 0.0) -> None:
        tw = messages.msg_class("geometry_msgs/msg/Twist")
        vec = messages.msg_class("geometry_msgs/msg/Vector3")
        msg = tw(linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
        self.cmd_pub.put(messages.encode(msg, keys.CMD_VEL.msgtype))

    def drive_until(self, v: float, done: Callable[[], bool], max_odom: int = 500) -> int:
        """Send ``v`` once per odometry message (50 Hz sim) until ``done()``."""
        q = self.stream(keys.ODOM)
        try:
            for n in range(max_odom):
                q.get(timeout=5.0)
                if done():
                    return n
                self.cmd(v)
        finally:
            self.unstream(keys.ODOM)
        raise AssertionError(f"condition not reached within {max_odom} odometry messages")

    def wait_for(self, topic: keys.Topic, pred: Callable[[Any], bool], timeout_s: float = 10.0) -> Any:
        q = self.stream(topic)
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                msg = q.get(timeout=max(0.01, deadline - time.monotonic()))
                if pred(msg):
                    return msg
        finally:
            self.unstream(topic)

    def close(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                p.kill()
        self.session.close()
        self.router.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("driver_system"))
    try:
        s.wait_for(keys.ODOM, lambda m: True, timeout_s=20.0)
        s.wait_for(keys.GROUND_TRUTH, lambda m: True)
        yield s
    finally:
        s.close()


def _speed(odom: Any) -> float:
    return abs(float(odom.twist.twist.linear.x))


def test_cmd_vel_moves_robot_and_watchdog_stops_it(stack: Stack) -> None:
    x0 = stack.gt_x()
    odom0 = stack.latest["odom"].pose.pose.position.x
    stack.drive_until(1.0, lambda: stack.gt_x() > x0 + 0.3)  # clamped to the robot's 0.4 m/s
    t_last = stack.now()
    stack.cmd(1.0)
    odom = stack.latest["odom"]
    assert odom.pose.pose.position.x > odom0 + 0.2
    # The driver clamped 1.0 m/s to the robot description's 0.4 (the sim's base limit is
    # the same description's); odometry's speed carries the wheel-noise model
    # (scale error, per-step noise), so allow a margin that 1.0 m/s could never meet.
    assert _speed(odom) == pytest.approx(0.4, abs=0.1)
    # No more cmd_vel: the driver's watchdog commands zero 0.5 s after the last one, then
    # the base brakes at 1 m/s^2 (0.4 s from 0.4 m/s). The sim's own timeout is 30 s.
    stopped = stack.wait_for(keys.ODOM, lambda m: _speed(m) < 1e-3)
    dt = messages.stamp_to_s(stopped.header.stamp) - t_last
    # The upper bound allows for process scheduling on a loaded 2-core CI machine (the
    # exact 0.5 s decision is checked with injected time in tests/drivers/test_base.py).
    assert 0.5 <= dt <= 0.5 + 0.4 + 0.6, dt


def test_estop_latches_until_reset(stack: Stack) -> None:
    codec = ScitosCodec()
    panel = ports.open_can_bus(ports.CanPortConfig("socketcand", "vcan0", port=stack.can_port))
    try:
        def send(frame: tuple[int, bytes]) -> None:
            panel.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))

        send(codec.encode(EmergencyStop(True)))
        stack.wait_for(keys.BASE_STATE, lambda m: m.estop_latched)
        x0 = stack.gt_x()
        q = stack.stream(keys.ODOM)
        try:
            for _ in range(75):  # 1.5 s of sim time with cmd_vel flowing
                q.get(timeout=5.0)
                stack.cmd(0.3)
        finally:
            stack.unstream(keys.ODOM)
        assert abs(stack.gt_x() - x0) < 1e-3
        assert stack.latest["base/state"].estop_latched
        send(codec.encode(EmergencyStopReset(True)))
        state = stack.wait_for(keys.BASE_STATE, lambda m: not m.estop_latched)
        assert not state.estop_button
        stack.drive_until(0.3, lambda: stack.gt_x() > x0 + 0.05)
    finally:
        panel.shutdown()
    stack.wait_for(keys.ODOM, lambda m: _speed(m) < 1e-3)


def test_laser_scans_and_reconnects_after_tcp_drop(stack: Stack) -> None:
    scan = stack.wait_for(keys.SCAN, lambda m: True)
    r = np.asarray(scan.ranges)
    assert r.size == 1081 and scan.header.frame_id == "laser"
    assert math.isclose(scan.angle_min, -3 * math.pi / 4, rel_tol=1e-6)
    assert scan.range_max == pytest.approx(10.0)
    finite = r[np.isfinite(r)]
    assert finite.size > 500 and finite.min() >= scan.range_min and finite.max() <= 10.0
    # The sim drops every laser client each LASER_DROP_PERIOD_S: watch one drop happen
    # to a probe connection of our own, then scans must flow again.
    probe = socket.create_connection(("127.0.0.1", stack.laser_port), timeout=3 * LASER_DROP_PERIOD_S)
    try:
        assert probe.recv(1) == b""
    finally:
        probe.close()
    dropped_at = stack.now()
    again = stack.wait_for(keys.SCAN, lambda m: messages.stamp_to_s(m.header.stamp) > dropped_at + 0.2)
    assert np.asarray(again.ranges).size == 1081


def test_bench_sim_quick(tmp_path: Path) -> None:
    import json

    from nodes.bench import sim as bench_sim

    out = tmp_path / "bench.json"
    assert bench_sim.main(str(out), quick=True) == 0
    rows = {r["name"]: r for r in json.loads(out.read_text())}
    assert set(rows) == {"raycast_1081_beams", "scip_decode_1081_steps",
                         "socketcand_frames_per_s", "sim_real_time_factor_with_driver"}
    assert all(set(r) == {"name", "value", "unit", "target"} for r in rows.values())
    assert rows["sim_real_time_factor_with_driver"]["value"] > 1.0


# ----------------------------------------- in-process driver node: faults and lasers


def _driver_node(endpoint: str, channel: str, laser: Any) -> Any:
    from nodes.driver import CanConfig, DriverConfig, DriverNode
    from nodes.runtime.config import StackConfig, ZenohConfig

    stack = StackConfig(namespace="t", zenoh=ZenohConfig(router_listen=(endpoint,)))
    cfg = DriverConfig(can=CanConfig(interface="virtual", channel=channel), laser=laser,
                       reconnect_initial_s=0.02, reconnect_max_s=0.1)
    return DriverNode(stack, cfg)


def _wait(pred: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


def test_driver_node_counts_unknown_can_ids_and_wrong_dlc_and_carries_on(
    router: Any, endpoint: str
) -> None:
    from drivers.scitos_can import MotorStatus, VelocityCommand
    from nodes.driver import LaserDriverConfig

    codec = ScitosCodec()
    channel = f"drv-{free_tcp_port()}"
    node = _driver_node(endpoint, channel, LaserDriverConfig(enabled=False))
    bus = ports.open_can_bus(ports.CanPortConfig("virtual", channel))
    try:
        _wait(lambda: node.can_connects == 1)

        def send(can_id: int, data: bytes) -> None:
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

        send(0x7FF, b"\x00")  # no such message in the DBC
        vid, vdata = codec.encode(VelocityCommand(0.1, 0.0, 1))
        send(vid, vdata[:-1])  # one byte short
        send(*codec.encode_motor_status(MotorStatus(normal=True, motors_enabled=True)))
        _wait(lambda: node.core.motor is not None)  # the good frame after them got through
        assert node.codec.drops["unknown_id"] == 1 and node.codec.drops["wrong_dlc"] == 1
        assert node.drops.counts["can_frame"] == 2
    finally:
        bus.shutdown()
        node.close()


@pytest.mark.parametrize("kind", ["urg04lx_serial", "s300_tcp", "s300_serial"])
def test_driver_node_publishes_serial_urg_and_s300_scans(router: Any, endpoint: str,
                                                         kind: str) -> None:
    from drivers.sim.lasers import SerialScipLaser, SimulatedS300
    from nodes.driver import LaserDriverConfig
    from nodes.runtime.config import ZenohConfig

    dev: Any
    if kind == "urg04lx_serial":
        dev = SerialScipLaser()
        laser = LaserDriverConfig(kind="scip", transport="serial", device=dev.device,
                                  range_max_m=4.0)
        n, a0 = 682, (44 - 384) * 2 * math.pi / 1024
    elif kind == "s300_tcp":
        dev = SimulatedS300("tcp")
        laser = LaserDriverConfig(kind="s300", transport="tcp", port=dev.port)
        n, a0 = 541, math.radians(-135.0)
    else:
        dev = SimulatedS300("pty")
        laser = LaserDriverConfig(kind="s300", transport="serial", device=dev.device,
                                  baudrate=500000)
        n, a0 = 541, math.radians(-135.0)
    node = _driver_node(endpoint, f"drv-{free_tcp_port()}", laser)
    session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
    scans: queue.Queue[Any] = queue.Queue()
    sub = session.declare_subscriber(
        keys.SCAN.key("t"),
        lambda s: scans.put(messages.decode(s.payload.to_bytes(), keys.SCAN.msgtype)))
    stop = threading.Event()

    def feed() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            if kind == "urg04lx_serial":
                dev.publish(np.full(682, 1234), 100 * k)
            else:
                dev.publish(np.full(541, 321), corrupt_crc=k % 4 == 0)
                dev.inject(b"\x00\x00\x00\x00\x00\x00\x01garbage")
            stop.wait(0.02)  # pacing only

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        msg = scans.get(timeout=10.0)
        r = np.asarray(msg.ranges)
        assert r.size == n and msg.header.frame_id == "laser"
        assert math.isclose(msg.angle_min, a0, rel_tol=1e-6)
        assert np.allclose(r, 1.234 if kind == "urg04lx_serial" else 3.21)
        if kind != "urg04lx_serial":
            assert msg.range_max == pytest.approx(30.0)
            assert math.isclose(msg.angle_increment, math.radians(0.5), rel_tol=1e-6)
            _wait(lambda: node.drops.counts["laser_bad_crc"] >= 1)
        else:
            assert msg.range_max == pytest.approx(4.0)
            assert node.laser is not None and node.laser.session.handshake_status == "0"
    finally:
        stop.set()
        feeder.join(2.0)
        sub.undeclare()
        session.close()
        node.close()
        dev.close()


def test_laser_config_keys_are_typed_and_unknown_ones_rejected(tmp_path: Path) -> None:
    from nodes.driver import DriverConfig
    from nodes.runtime.config import ConfigError

    def load(laser: dict[str, Any]) -> Any:
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump({"nodes": {"driver": {"laser": laser}}}))
        return load_stack(p).node_config("driver", DriverConfig).laser

    c = load({"kind": "s300", "transport": "serial", "device": "/dev/ttyUSB0",
              "baudrate": 500000, "s300_inverted": True})
    assert (c.kind, c.transport, c.device, c.baudrate, c.s300_inverted) == (
        "s300", "serial", "/dev/ttyUSB0", 500000, True)
    assert load({}).kind == "scip" and load({}).transport == "tcp"
    for bad in ({"kind": "lms"}, {"transport": "usb"}, {"model": "x"}, {"baudrate": 0},
                {"transport": "serial", "device": ""}, {"baudrate": "fast"}):
        with pytest.raises(ConfigError):
            load(bad)
    with pytest.raises(ConfigError, match=r"'lms' is not a registered laser \(registered: s300, scip\)"):
        load({"kind": "lms"})
    p = tmp_path / "limits.yaml"
    p.write_text(yaml.safe_dump({"nodes": {"driver": {"limits": {"max_speed_mps": 0.4}}}}))
    with pytest.raises(ConfigError, match="nodes.driver.limits"):  # the robot description's
        load_stack(p).node_config("driver", DriverConfig)
