"""The SICK S300 session and reader: pure conversion, and against an emulated S300 on a
pseudo-terminal and over TCP (garbage, bad CRCs, staleness, reconnects)."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from drivers import ports, s300
from drivers.laser import LaserScanData, open_serial_link
from drivers.s300_reader import S300Reader, S300Session
from drivers.sim.lasers import SimulatedS300
from tests.helpers import wait_until


def telegram(cm: int | np.ndarray = 250, n: int = 1, **kw: object) -> bytes:
    d = np.full(s300.N_POINTS, cm) if np.isscalar(cm) else cm
    return s300.encode_telegram(d, scan_number=n, telegram_number=n, **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- pure


def test_session_geometry_and_rep117() -> None:
    s = S300Session()
    assert s.start() == b"" and s.scan_period_s == 0.04
    d_cm = np.full(s300.N_POINTS, 500)
    d_cm[0], d_cm[1], d_cm[2] = 0, 8191, 2999  # no echo, beyond 30 m, just inside
    (d,), out = s.feed(telegram(d_cm))
    assert out == b""
    assert d.ranges_m.shape == (541,) and d.ranges_m.dtype == np.float32
    assert np.isnan(d.ranges_m[0]) and np.isposinf(d.ranges_m[1])
    assert np.isclose(d.ranges_m[2], 29.99) and np.allclose(d.ranges_m[3:], 5.0)
    assert np.isclose(d.angle_min_rad, np.deg2rad(-135.0))
    assert np.isclose(d.angle_max_rad, np.deg2rad(135.0))
    assert np.isclose(d.angle_increment_rad, np.deg2rad(0.5))
    assert d.range_max_m == 30.0 and d.scan_time_s == 0.04
    assert np.isclose(d.time_increment_s, 0.04 / 720)


def test_session_range_max_and_inverted_mount() -> None:
    d_cm = np.arange(s300.N_POINTS) + 100  # 1.00 m at -135 deg .. 6.40 m at +135 deg
    (up,), _ = S300Session(range_max_m=5.0).feed(telegram(d_cm))
    assert up.range_max_m == 5.0 and np.isposinf(up.ranges_m[-1]) and up.ranges_m[0] == 1.0
    (inv,), _ = S300Session(inverted=True).feed(telegram(d_cm))
    # Upside down, the first value is at +135 deg: reversed so the angles still increase.
    assert np.isclose(inv.ranges_m[0], 6.40) and np.isclose(inv.ranges_m[-1], 1.0)
    assert inv.angle_min_rad < inv.angle_max_rad


def test_session_resyncs_on_garbage_and_counts_bad_crc_and_missed_scans() -> None:
    s = S300Session()
    bad = bytearray(telegram(300, 2))
    bad[100] ^= 0x10  # a distance bit: the CRC no longer matches
    stream = (b"\x17garbage\x00\x00\x00" + telegram(300, 1) + bytes(bad)
              + b"\x00" * 9 + telegram(300, 3) + telegram(300, 7, protective=True, status=1))
    scans: list[LaserScanData] = []
    for i in range(0, len(stream), 97):  # chunked as a serial port would deliver it
        got, _ = s.feed(stream[i : i + 97])
        scans.extend(got)
    assert len(scans) == 3 and all(np.allclose(x.ranges_m, 3.0) for x in scans)
    assert s.drops["bad_crc"] >= 1 and s.drops["internal_error"] == 0
    assert s.skipped_bytes > 0
    assert s.missed_scans == 1 + 3  # scan 2 (bad CRC) and scans 4..6 never arrived
    assert s.lockout_scans == 1 and s.protective_field_scans == 1
    assert [x.timestamp_ms for x in scans] == [40, 120, 280]


def test_session_drops_other_blocks_addresses_and_sizes() -> None:
    s = S300Session(device_address=0x07)
    data = (telegram(200, 1, block_id=s300.BLOCK_IO) + telegram(200, 2, device_address=0x08)
            + s300.encode_telegram(np.full(100, 200), scan_number=3) + telegram(200, 4))
    scans, _ = s.feed(data)
    assert len(scans) == 1
    assert (s.drops["not_measurement"], s.drops["wrong_address"],
            s.drops["wrong_point_count"]) == (1, 1, 1)


# ----------------------------------------------------- against the emulator


class Feeder:
    """Publishes a telegram every few ms, with garbage between and every 5th CRC bad."""

    def __init__(self, dev: SimulatedS300, cm: int = 250, faults: bool = True) -> None:
        self.dev = dev
        self.cm = cm
        self.faults = faults
        self.paused = threading.Event()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        k = 0
        d = np.full(s300.N_POINTS, self.cm)
        while not self._stop.is_set():
            if not self.paused.is_set():
                k += 1
                self.dev.publish(d, corrupt_crc=self.faults and k % 5 == 0)
                if self.faults:
                    self.dev.inject(b"\x00\x00\x00\x00\x00\x00\xffjunk" if k % 2 else b"noise")
            self._stop.wait(0.01)  # pacing only

    def stop(self) -> None:
        self._stop.set()
        self._t.join(2.0)


@pytest.fixture
def pty_s300() -> Iterator[SimulatedS300]:
    dev = SimulatedS300("pty")
    yield dev
    dev.close()


def start_reader(connect: Callable[[], object]) -> tuple[S300Reader, list[LaserScanData],
                                                         Counter[str], threading.Thread]:
    got: list[LaserScanData] = []
    drops: Counter[str] = Counter()

    def on_drop(reason: str, n: int) -> None:
        drops[reason] += n

    reader = S300Reader(connect, got.append, backoff=ports.Backoff(0.02, 0.1),  # type: ignore[arg-type]
                        on_drop=on_drop)
    t = threading.Thread(target=reader.run, daemon=True)
    t.start()
    return reader, got, drops, t


def test_reader_over_serial_survives_garbage_and_bad_crc_and_reconnects_when_stale(
    pty_s300: SimulatedS300,
) -> None:
    reader, got, drops, t = start_reader(
        lambda: open_serial_link(pty_s300.device, 500000, timeout_s=0.02))
    feeder = Feeder(pty_s300)
    try:
        wait_until(lambda: len(got) >= 10 and drops["bad_crc"] >= 1)
        d = got[-1]
        assert d.ranges_m.shape == (541,) and np.allclose(d.ranges_m, 2.5)
        assert reader.s300.skipped_bytes > 0 and drops["internal_error"] == 0
        # The scanner falls silent: stale within 3 periods (120 ms), the port is reopened.
        stale0, connects0 = reader.stale.stale_events, reader.connects
        feeder.paused.set()
        wait_until(lambda: reader.stale.stale_events > stale0 and reader.connects > connects0)
        feeder.paused.clear()
        n = len(got)
        wait_until(lambda: len(got) >= n + 5)
        assert reader.disconnects >= 1
    finally:
        feeder.stop()
        reader.stop()
        t.join(2.0)


def test_reader_over_tcp_reconnects_with_backoff_after_a_drop() -> None:
    dev = SimulatedS300("tcp")

    def connect() -> object:
        sock = ports.open_tcp("127.0.0.1", dev.port, timeout_s=1.0)
        sock.settimeout(0.02)
        return sock

    reader, got, drops, t = start_reader(connect)
    wait_until(lambda: dev.clients == 1)
    feeder = Feeder(dev, cm=420)
    try:
        wait_until(lambda: len(got) >= 5)
        assert np.allclose(got[-1].ranges_m, 4.2)
        connects0 = reader.connects
        dev.drop_clients()
        wait_until(lambda: reader.connects > connects0 and dev.clients == 1)
        n = len(got)
        wait_until(lambda: len(got) >= n + 5)
        assert reader.disconnects >= 1 and drops["bad_crc"] >= 1
    finally:
        feeder.stop()
        reader.stop()
        t.join(2.0)
        dev.close()
