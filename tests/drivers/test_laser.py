"""SCIP session, stale detection and the reconnecting reader, with injected time."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import scip
from drivers.laser import LaserReader, ScipSession, SerialLink, StaleMonitor, open_serial_link
from drivers.ports import Backoff

P = scip.UST_10LX
MD = scip.decode_command(scip.encode_md(P.amin, P.amax))


def scan_bytes(mm: np.ndarray, ts: int) -> bytes:
    return scip.encode_scan_reply(MD, mm, ts)


def test_session_handshake_and_conversion() -> None:
    s = ScipSession(range_max_m=10.0)
    assert s.start() == b"QT\nPP\n"
    scans, out = s.feed(scip.encode_status_reply(b"QT", "00") + scip.encode_pp_reply(P))
    assert scans == [] and out == scip.encode_md(0, 1080)
    _, out = s.feed(scip.encode_status_reply(MD, "00"))
    assert s.streaming and out == b""
    mm = np.full(P.n_steps, 5000)
    mm[0], mm[1], mm[2] = 0, 15000, 30001  # error code, beyond rated, beyond DMAX
    scans, _ = s.feed(scan_bytes(mm, 100))
    (d,) = scans
    assert d.ranges_m.shape == (1081,)
    assert np.isnan(d.ranges_m[0]) and np.isinf(d.ranges_m[1]) and np.isinf(d.ranges_m[2])
    assert np.allclose(d.ranges_m[3:], 5.0)
    assert np.isclose(d.angle_min_rad, -3 * np.pi / 4) and np.isclose(d.angle_max_rad, 3 * np.pi / 4)
    assert np.isclose(d.angle_increment_rad, np.deg2rad(0.25))
    assert d.range_max_m == 10.0 and np.isclose(d.scan_time_s, 0.025)


def test_session_counts_corrupt_and_errors() -> None:
    s = ScipSession()
    s.start()
    s.feed(scip.encode_pp_reply(P))
    good = scan_bytes(np.full(P.n_steps, 1000), 5)
    bad = bytearray(good)
    bad[40] ^= 0x01
    scans, _ = s.feed(bytes(bad) + b"garbage\n\n" + good)
    assert len(scans) == 1 and s.dropped == 2
    s.feed(scip.encode_status_reply(MD, "04"))
    assert s.errors == {"MD:04": 1}


def test_scan_before_pp_is_ignored() -> None:
    s = ScipSession()
    s.start()
    scans, _ = s.feed(scan_bytes(np.full(P.n_steps, 1000), 5))
    assert scans == []


def test_timestamps_unwrap() -> None:
    s = ScipSession()
    s.start()
    s.feed(scip.encode_pp_reply(P))
    a, _ = s.feed(scan_bytes(np.full(P.n_steps, 1000), (1 << 24) - 10))
    b, _ = s.feed(scan_bytes(np.full(P.n_steps, 1000), 15))
    assert b[0].timestamp_ms - a[0].timestamp_ms == 25


def test_stale_after_a_second_however_short_the_period() -> None:
    m = StaleMonitor(scan_period_s=0.025, periods=3, first_scan_grace_s=1.0)
    m.reset(0.0)
    m.scan(2.0)
    assert not m.check(2.9)  # a busy host's gap of many periods is not a lost link
    assert m.check(3.01)
    slow = StaleMonitor(scan_period_s=0.5, periods=3)
    slow.scan(0.0)
    assert not slow.check(1.4) and slow.check(1.6)  # three periods, when longer


def test_stale_within_three_periods() -> None:
    m = StaleMonitor(scan_period_s=0.025, periods=3, first_scan_grace_s=1.0, min_stale_s=0.0)
    m.reset(0.0)
    assert not m.check(0.9)  # grace for the first scan
    assert m.check(1.01)
    m.scan(2.0)
    assert not m.check(2.07)
    assert m.check(2.076)
    assert m.stale_events == 2


class FakeLink:
    """A transport replaying scripted chunks; an empty chunk is the peer closing."""

    def __init__(self, chunks: list[bytes | None]) -> None:
        self.chunks = list(chunks)
        self.sent = b""
        self.closed = False

    def sendall(self, data: bytes) -> None:
        self.sent += data

    def recv(self, n: int) -> bytes:
        if not self.chunks:
            return b""
        c = self.chunks.pop(0)
        if c is None:
            raise TimeoutError
        return c

    def close(self) -> None:
        self.closed = True


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 0.01  # each read is 10 ms later
        return self.t


def test_reader_reconnects_with_backoff_after_drop_and_failures() -> None:
    scan = scan_bytes(np.full(P.n_steps, 2000), 1)
    links: list[FakeLink | OSError] = [
        OSError("refused"),
        FakeLink([scip.encode_pp_reply(P), scan, scan, b""]),  # drops after two scans
        OSError("refused"),
        FakeLink([scip.encode_pp_reply(P), scan]),
    ]
    got: list[float] = []
    sleeps: list[float] = []
    reader: LaserReader

    def connect() -> FakeLink:
        if not links:
            reader.stop()
            raise OSError("done")
        item = links.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    reader = LaserReader(connect, lambda d: got.append(float(d.ranges_m[0])),
                         backoff=Backoff(0.1, 1.0), clock=Clock(), sleep=sleeps.append)
    reader.run()
    assert got == [2.0, 2.0, 2.0]
    assert reader.connects == 2 and reader.disconnects == 2
    # refused (0.1), dropped after scans reset the back-off (0.1), refused (0.2), ...
    assert sleeps[:3] == [0.1, 0.1, 0.2]


def test_reader_drops_a_stale_link() -> None:
    scan = scan_bytes(np.full(P.n_steps, 2000), 1)
    link = FakeLink([scip.encode_pp_reply(P), scan] + [None] * 20)
    stale: list[int] = []
    reader: LaserReader
    calls = [link]

    def connect() -> FakeLink:
        if not calls:
            reader.stop()
            raise OSError("done")
        return calls.pop()

    reader = LaserReader(connect, lambda d: None, clock=Clock(), sleep=lambda s: None,
                         on_stale=lambda: stale.append(1), min_stale_s=0.0)
    reader.run()
    assert stale == [1] and link.closed
    assert reader.stale.stale_events == 1
    # 3 periods of 25 ms at 10 ms a read: stale on the 8th read after the scan
    assert len(link.chunks) == 20 - 8


# ------------------------------------------------------------ URG-04LX over serial

U = scip.URG_04LX
MD_U = scip.decode_command(scip.encode_md(U.amin, U.amax))


def test_session_handshake_switches_to_scip2_then_pp_and_md() -> None:
    s = ScipSession(range_max_m=4.0, handshake=True)
    assert s.start() == b"SCIP2.0\n"
    assert s.awaiting_handshake
    # Nothing but the handshake reply moves the set-up on (a QT echo here is stray).
    scans, out = s.feed(scip.encode_status_reply(b"QT", "00"))
    assert out == b"" and s.awaiting_handshake
    scans, out = s.feed(scip.encode_handshake_reply(already_scip2=False))  # status "0"
    assert out == b"QT\nPP\n" and s.handshake_status == "0" and s.errors == {}
    _, out = s.feed(scip.encode_pp_reply(U))
    assert out == scip.encode_md(44, 725)
    _, out = s.feed(scip.encode_status_reply(MD_U, "00"))
    assert s.streaming and out == b""
    mm = np.full(U.n_steps, 3000)
    mm[0], mm[1] = 0, 4500  # error code; beyond the 4 m rated range
    (d,), _ = s.feed(scip.encode_scan_reply(MD_U, mm, 7))
    assert d.ranges_m.shape == (682,)
    assert np.isnan(d.ranges_m[0]) and np.isposinf(d.ranges_m[1])
    assert np.allclose(d.ranges_m[2:], 3.0)
    inc = 2 * np.pi / 1024
    assert np.isclose(d.angle_increment_rad, inc)
    assert np.isclose(d.angle_min_rad, (44 - 384) * inc)
    assert np.isclose(d.angle_max_rad, (725 - 384) * inc)
    assert np.isclose(np.rad2deg(d.angle_max_rad - d.angle_min_rad), 681 * 360 / 1024)  # ~239.4 deg
    assert np.isclose(d.scan_time_s, 0.1) and s.scan_period_s == 0.1 and d.range_max_m == 4.0


def test_handshake_already_scip2_or_refused_still_sets_up() -> None:
    s = ScipSession(handshake=True)
    s.start()
    _, out = s.feed(scip.encode_handshake_reply(already_scip2=True))  # "0E": fine
    assert out == b"QT\nPP\n" and s.errors == {}
    # A second reply (a repeated handshake, a reconnect race) changes nothing.
    _, out = s.feed(scip.encode_handshake_reply(already_scip2=True))
    assert out == b""
    s.start()  # reconnect: the handshake is sent again
    _, out = s.feed(scip.encode_status_reply(b"SCIP2.0", "0I"))  # firmware update mode
    assert out == b"QT\nPP\n" and s.errors == {"SCIP2.0:0I": 1}


class FakeSerial:
    """pyserial's reading behaviour: ``read`` returns what is there, or b"" on timeout."""

    def __init__(self, data: bytes) -> None:
        self.buf = bytearray(data)
        self.written = b""
        self.closed = False

    @property
    def in_waiting(self) -> int:
        return len(self.buf)

    def read(self, size: int = 1) -> bytes:
        out = bytes(self.buf[:size])
        del self.buf[:size]
        return out

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def close(self) -> None:
        self.closed = True


def test_serial_link_reads_what_is_waiting_and_times_out_like_a_socket() -> None:
    port = FakeSerial(b"abcdef")
    link = SerialLink(port)
    assert link.recv(4) == b"abcd"
    assert link.recv(65536) == b"ef"
    with pytest.raises(TimeoutError):
        link.recv(65536)  # never b"": a serial line has no end-of-file
    link.sendall(b"SCIP2.0\n")
    link.sendall(b"")
    link.close()
    assert port.written == b"SCIP2.0\n" and port.closed


def test_open_serial_link_failures_are_oserrors() -> None:
    with pytest.raises(OSError):
        open_serial_link("/nonexistent/ttyACM9")
    with pytest.raises(OSError):
        open_serial_link("/dev/null", baudrate=-5)  # pyserial's ValueError, converted


# ------------------------------------------------- fault handling, at the reader


def test_reader_counts_a_corrupt_line_and_a_bad_checksum_and_streams_on() -> None:
    good = scan_bytes(np.full(P.n_steps, 2000), 1)
    bad_sum = bytearray(good)
    bad_sum[30] ^= 0x01  # one data character: that line's checksum no longer matches
    corrupt = b"MD00001080010\n99b\n#?garbage!\n\n"  # a line that is no SCIP at all
    link = FakeLink([scip.encode_pp_reply(P), good, bytes(bad_sum), corrupt, good, b""])
    drops: list[tuple[str, int]] = []
    got: list[float] = []
    reader: LaserReader

    def connect() -> FakeLink:
        if link.closed:
            reader.stop()
            raise OSError("done")
        return link

    reader = LaserReader(connect, lambda d: got.append(float(d.ranges_m[0])), clock=Clock(),
                         sleep=lambda s: None, on_drop=lambda r, n: drops.append((r, n)))
    reader.run()
    assert got == [2.0, 2.0]
    assert sorted(drops) == [("bad_checksum", 1), ("corrupt", 1)]
    assert reader.session.drops["bad_checksum"] == 1 and reader.session.drops["corrupt"] == 1
