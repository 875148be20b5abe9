"""The simulated robot: world, physics and laser behind the emulated devices."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from drivers import scip
from drivers.scitos_can import ScitosCodec, VelocityCommand
from drivers.sim.raycast import Pose2D
from drivers.sim.robot import DevicePorts, SimulatedRobot
from tests.drivers.sim.fixtures import box_sim

CODEC = ScitosCodec()


def test_simulated_robot_advances_and_serves() -> None:
    robot = SimulatedRobot(box_sim(), seed=1, ports=DevicePorts())
    sock = None
    try:
        assert robot.laser is not None
        sock = socket.create_connection(("127.0.0.1", robot.laser.port), timeout=2.0)
        dec = scip.ScipStreamDecoder()
        pending: list[scip.ScipMessage] = []

        def next_msg() -> scip.ScipMessage:
            while not pending:
                pending.extend(dec.feed(sock.recv(65536)))
            return pending.pop(0)

        sock.sendall(b"MD0000108001000\n")
        assert next_msg().status == "00"
        t0 = robot.t_s
        assert robot.advance_to(t0 + 0.1) == 5
        s = next_msg()
        assert isinstance(s, scip.ScanReply) and s.ranges_mm.size == 1081
        # The sensor's clock is the simulation's: sim ms since the epoch, modulo 2**24.
        assert s.timestamp_ms == round(robot.t_s * 1000.0) % scip.TIMESTAMP_MODULUS
        assert robot.docked_idle()
        assert robot.warp(600.0) and robot.t_s == pytest.approx(t0 + 600.1)
        robot.drop_laser_clients()
        while sock.recv(65536):  # what was still in flight, then the end of the stream
            pass
    finally:
        if sock is not None:
            sock.close()
        robot.close()


def test_simulated_robot_is_deterministic() -> None:
    cfg = box_sim()

    def run() -> tuple[float, float]:
        r = SimulatedRobot(cfg, seed=3, serve=False, start_pose=Pose2D(3.0, 2.0, 0.0))
        r.base.handle_frame(*CODEC.encode(VelocityCommand(0.4, 0.2, 1)))
        r.advance_to(r.t_s + 0.4)
        ranges = r.render_scan()
        return r.base.state.odom.x_m, float(np.sum(ranges[np.isfinite(ranges)]))

    a = run()
    assert a == run() and a[0] > 0.0


def test_at_most_one_scan_per_advance() -> None:
    r = SimulatedRobot(box_sim(), serve=False)
    r.advance_to(r.t_s + 1.0)  # 40 scan periods
    assert r.scans == 1 and r.next_scan_t > r.t_s


def test_the_scan_interval_sends_one_scan_in_skip_plus_one() -> None:
    from drivers.laser import ScipSession

    robot = SimulatedRobot(box_sim(), seed=1, ports=DevicePorts())
    session = ScipSession(10.0, skip=3)
    sock = None
    try:
        assert robot.laser is not None
        sock = socket.create_connection(("127.0.0.1", robot.laser.port), timeout=2.0)
        sock.sendall(session.start())
        got: list[int] = []
        t = robot.t_s
        while not session.streaming:
            scans, reply = session.feed(sock.recv(65536))
            if reply:
                sock.sendall(reply)
        period = robot.cfg.laser.scan_period_s
        sock.settimeout(0.2)
        for i in range(16):
            robot.advance_to(t + (i + 1) * period)
            try:
                scans, _ = session.feed(sock.recv(65536))
            except TimeoutError:
                scans = []
            got.extend(s.timestamp_ms for s in scans)
        assert len(got) == 4
        assert all(b - a == round(4 * period * 1000) for a, b in zip(got, got[1:], strict=False))
    finally:
        if sock is not None:
            sock.close()
        robot.close()


def test_each_bus_cycle_is_stamped_with_its_own_time() -> None:
    # Faster than real time one advance covers many 20 ms cycles; stamped all at its
    # end, the first cycles' odometry would be paired with the last cycle's instant.
    r = SimulatedRobot(box_sim(), serve=False, start_pose=Pose2D(3.0, 2.0, 0.0))
    sent: list[tuple[float, list[tuple[int, bytes]]]] = []

    class Bus:
        def broadcast_cycles(self, cycles: list[tuple[float, list[tuple[int, bytes]]]]) -> None:
            sent.extend(cycles)

    r.can = Bus()  # type: ignore[assignment]
    r.base.handle_frame(*CODEC.encode(VelocityCommand(0.4, 0.0, 1)))
    t0 = r.t_s
    r.advance_to(t0 + 0.1)
    stamps = [t for t, _ in sent]
    assert stamps == pytest.approx([t0 + 0.02 * (k + 1) for k in range(5)])
    odom_id = CODEC.encode_odometry_pose(0.0, 0.0, 0.0)[0]
    xs = [CODEC.decode(i, d).x for _, frames in sent for i, d in frames if i == odom_id]
    assert len(xs) == 5 and list(xs) == sorted(xs) and xs[-1] > xs[0]
