"""The emulated devices' transports: the socketcand server on loopback (threads, no zenoh)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from typing import Any

import can
import pytest

from drivers import ports
from drivers.scitos_can import OdometryPose, ScitosCodec, VelocityCommand
from drivers.sim.transports import SocketcandServer, format_frame, parse_send
from tests.helpers import wait_until

CODEC = ScitosCodec()


def test_frame_text_round_trip() -> None:
    assert format_frame(0x180, b"\x01\xab", 12.5) == b"< frame 180 12.500000 01AB >"
    assert parse_send("send 100 3 1 ab 0") == (0x100, b"\x01\xab\x00")
    for bad in ("send 100 3 1 2", "send 1000 1 1", "send 100 9 1 2 3 4 5 6 7 8 9", "send x 0",
                "frame 100 0"):
        with pytest.raises(ValueError):
            parse_send(bad)


@pytest.fixture
def can_server() -> Iterator[tuple[SocketcandServer, list[tuple[int, bytes]]]]:
    got: list[tuple[int, bytes]] = []
    srv = SocketcandServer(lambda i, d: got.append((i, d)), channel="vcan0")
    yield srv, got
    srv.close()


def test_python_can_socketcand_client_talks_to_server(can_server: Any) -> None:
    srv, got = can_server
    bus = ports.open_can_bus(ports.CanPortConfig("socketcand", "vcan0", port=srv.port))
    try:
        wait_until(lambda: srv.clients == 1)
        frame = CODEC.encode(VelocityCommand(0.25, -0.5, 7))
        bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))
        wait_until(lambda: got == [frame])
        wait_until(lambda: srv.raw_clients == 1)  # past the rawmode settle time
        pose = CODEC.encode_odometry_pose(1.0, -2.0, 0.5)
        srv.broadcast([pose, pose], 1457330400.25)
        msg = bus.recv(timeout=2.0)
        assert msg is not None and msg.arbitration_id == pose[0] and bytes(msg.data) == pose[1]
        assert msg.timestamp == pytest.approx(1457330400.25)
        assert CODEC.decode(msg.arbitration_id, bytes(msg.data)) == OdometryPose(1.0, -2.0, 0.5)
    finally:
        bus.shutdown()


def test_server_counts_garbage_and_relays_between_clients(can_server: Any) -> None:
    srv, got = can_server
    other = ports.open_can_bus(ports.CanPortConfig("socketcand", "vcan0", port=srv.port))
    raw = socket.create_connection(("127.0.0.1", srv.port))
    try:
        wait_until(lambda: srv.raw_clients == 1)
        assert raw.recv(64) == b"< hi >"
        raw.sendall(b"< open wrong >")
        assert raw.recv(64).startswith(b"< error")
        raw.sendall(b"< open vcan0 >")
        assert raw.recv(64) == b"< ok >"
        raw.sendall(b"< rawmode >")
        assert raw.recv(64) == b"< ok >"
        raw.sendall(b"junk < send 100 2 1 >< bogus >< send 010 1 1 >")
        assert raw.recv(64).startswith(b"< error")
        wait_until(lambda: got == [(0x010, b"\x01")])
        assert srv.drops["bad_send"] == 1 and srv.drops["garbage"] == 1
        assert srv.drops["unknown_command"] == 1
        msg = other.recv(timeout=2.0)  # the other host sees the e-stop frame on the bus
        assert msg is not None and msg.arbitration_id == 0x010
    finally:
        raw.close()
        other.shutdown()
