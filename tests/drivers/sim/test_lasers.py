"""The emulated lasers on their transports: SCIP over TCP and on a pty (threads, no zenoh)."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from drivers import ports, scip
from drivers.laser import LaserReader, LaserScanData, ScipSession, open_serial_link
from drivers.sim.lasers import ScipLaserServer, SerialScipLaser
from tests.helpers import wait_until


class SensorClient:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        self.dec = scip.ScipStreamDecoder()
        self.pending: list[scip.ScipMessage] = []

    def ask(self, cmd: bytes) -> scip.ScipMessage:
        self.sock.sendall(cmd)
        return self.next()

    def next(self) -> scip.ScipMessage:
        while not self.pending:
            self.pending.extend(self.dec.feed(self.sock.recv(65536)))
        return self.pending.pop(0)


def test_scip_server_commands_and_streaming() -> None:
    srv = ScipLaserServer()
    c = SensorClient(srv.port)
    try:
        pp = c.ask(b"PP\n")
        assert isinstance(pp, scip.InfoReply) and pp.fields["AMAX"] == "1080"
        vv = c.ask(b"VV\n")
        assert isinstance(vv, scip.InfoReply) and vv.fields["PROD"] == "UST-10LX"
        hs = c.ask(b"SCIP2.0\n")
        assert isinstance(hs, scip.StatusReply) and hs.status == "0E"
        gd = c.ask(b"GD0000108001\n")
        assert isinstance(gd, scip.StatusReply) and gd.status == "10"  # laser off
        bad = c.ask(b"MD0000200001000\n")
        assert isinstance(bad, scip.StatusReply) and bad.status == "04"  # beyond AMAX
        junk = c.ask(b"XX\n")
        assert isinstance(junk, scip.StatusReply) and junk.status == "0E"
        ack = c.ask(b"MD0000108002002\n")  # cluster 2, two scans
        assert isinstance(ack, scip.StatusReply) and ack.status == "00"
        mm = np.arange(1081, dtype=np.int64) + 100
        for k in range(3):
            srv.publish(mm, 1000 + k)
        s1, s2 = c.next(), c.next()
        assert isinstance(s1, scip.ScanReply) and isinstance(s2, scip.ScanReply)
        assert s1.ranges_mm.size == 541 and s1.ranges_mm[0] == 100 and s1.ranges_mm[1] == 102
        assert (s1.remaining_scans, s2.remaining_scans) == (1, 0)
        gd = c.ask(b"GD0000108001\n")
        assert isinstance(gd, scip.ScanReply) and gd.timestamp_ms == 1002
        assert c.ask(b"QT\n").status == "00"
    finally:
        c.sock.close()
        srv.close()


def test_reader_reconnects_after_the_server_drops_it() -> None:
    srv = ScipLaserServer()
    got: list[LaserScanData] = []
    reader = LaserReader(lambda: _connect(srv.port), got.append, backoff=ports.Backoff(0.02, 0.1))
    t = threading.Thread(target=reader.run, daemon=True)
    t.start()
    stop = threading.Event()

    def feed() -> None:
        k = 0
        while not stop.is_set():
            srv.publish(np.full(1081, 3000), k)
            k += 25
            time.sleep(0.025)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        wait_until(lambda: len(got) >= 3)
        assert reader.connects == 1
        srv.drop_clients()
        n = len(got)
        wait_until(lambda: len(got) >= n + 3)
        assert reader.connects == 2 and reader.disconnects == 1
        assert np.allclose(got[-1].ranges_m, 3.0)
    finally:
        stop.set()
        reader.stop()
        t.join(2.0)
        srv.close()


def _connect(port: int) -> socket.socket:
    s = ports.open_tcp("127.0.0.1", port, timeout_s=1.0)
    s.settimeout(0.02)
    return s


# ------------------------------------------------------------ URG-04LX on a pty


class SerialClient:
    """The host end of the emulated URG-04LX's pseudo-terminal, through pyserial."""

    def __init__(self, device: str) -> None:
        import serial

        self.port = serial.Serial(device, 115200, timeout=2.0)
        self.dec = scip.ScipStreamDecoder()
        self.pending: list[scip.ScipMessage] = []

    def ask(self, cmd: bytes) -> scip.ScipMessage:
        self.port.write(cmd)
        return self.next()

    def next(self) -> scip.ScipMessage:
        while not self.pending:
            chunk = self.port.read(max(1, self.port.in_waiting))
            if not chunk:
                raise AssertionError("no reply from the emulated URG-04LX")
            self.pending.extend(self.dec.feed(chunk))
        return self.pending.pop(0)


def test_urg_on_a_pty_boots_in_scip11_and_needs_the_handshake() -> None:
    emu = SerialScipLaser()
    c = SerialClient(emu.device)
    try:
        c.port.write(b"PP\n")  # SCIP 2.0 before the switch: ignored
        wait_until(lambda: emu.ignored_scip1 == 1)
        hs = c.ask(scip.encode_handshake())
        assert isinstance(hs, scip.StatusReply) and hs.status == "0" and hs.ok
        pp = c.ask(b"PP\n")
        assert isinstance(pp, scip.InfoReply)
        assert scip.SensorParams.from_pp(pp.fields, 4.0) == scip.URG_04LX
        assert (pp.fields["AMIN"], pp.fields["AMAX"], pp.fields["ARES"]) == ("44", "725", "1024")
        again = c.ask(scip.encode_handshake())  # already in SCIP 2.0
        assert isinstance(again, scip.StatusReply) and again.status == "0E"
        ack = c.ask(scip.encode_md(44, 725))
        assert isinstance(ack, scip.StatusReply) and ack.status == "00" and emu.streaming
        assert emu.publish(np.arange(682) + 100, 5)
        s = c.next()
        assert isinstance(s, scip.ScanReply) and s.ranges_mm.size == 682
        assert s.ranges_mm[0] == 100 and s.ranges_mm[-1] == 781
        emu.power_cycle()  # back to SCIP 1.1, no stream
        assert not emu.streaming and not emu.publish(np.full(682, 1000), 6)
        c.port.write(b"PP\n")
        wait_until(lambda: emu.ignored_scip1 == 2)
    finally:
        c.port.close()
        emu.close()


def _feed_urg(emu: SerialScipLaser, stop: threading.Event, mm: int = 1500) -> None:
    k = 0
    while not stop.is_set():
        emu.publish(np.full(682, mm), k)
        k += 100
        stop.wait(0.02)  # pacing only; faster than the real 10 Hz


def test_reader_streams_urg_over_serial_counts_faults_and_recovers_from_a_power_cycle() -> None:
    emu = SerialScipLaser()
    got: list[LaserScanData] = []
    drops: list[str] = []
    reader = LaserReader(lambda: open_serial_link(emu.device, 115200, timeout_s=0.02),
                         got.append, session=ScipSession(4.0, handshake=True),
                         backoff=ports.Backoff(0.02, 0.1), on_drop=lambda r, n: drops.append(r))
    t = threading.Thread(target=reader.run, daemon=True)
    stop = threading.Event()
    feeder = threading.Thread(target=_feed_urg, args=(emu, stop), daemon=True)
    t.start()
    feeder.start()
    try:
        wait_until(lambda: len(got) >= 3)
        d = got[-1]
        assert d.ranges_m.shape == (682,) and np.allclose(d.ranges_m, 1.5)
        assert np.isclose(d.angle_min_rad, (44 - 384) * 2 * np.pi / 1024)
        assert emu.handshakes >= 1 and reader.connects >= 1
        # Noise on the line and a scan with a bad checksum: counted, dropped, no crash.
        emu.inject(b"#noise#\n\n")
        bad = bytearray(scip.encode_scan_reply(scip.decode_command(scip.encode_md(44, 725)),
                                               np.full(682, 1500), 1))
        bad[40] ^= 0x01
        emu.inject(bytes(bad))
        n = len(got)
        wait_until(lambda: "corrupt" in drops and "bad_checksum" in drops and len(got) > n + 2)
        # The sensor reboots into SCIP 1.1: the scans stop, the reader goes stale,
        # reopens the port and does the handshake again.
        stale0, connects0, handshakes0 = reader.stale.stale_events, reader.connects, emu.handshakes
        emu.power_cycle()
        wait_until(lambda: reader.stale.stale_events > stale0 and emu.handshakes > handshakes0)
        n = len(got)
        wait_until(lambda: len(got) >= n + 3)
        assert reader.connects > connects0 and reader.disconnects >= 1
        assert reader.session.errors == {}  # the fresh sensor answered "0": switched
    finally:
        stop.set()
        reader.stop()
        t.join(2.0)
        feeder.join(2.0)
        emu.close()
