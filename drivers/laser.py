"""The SCIP 2.0 laser driver's logic: session set-up, scan conversion, stale detection,
and a reading loop with reconnect and back-off.

* :class:`ScipSession` is pure: bytes in, scans (in metres, REP-117) and the bytes to
  send out. On connect it asks for ``PP`` (the sensor's geometry), then starts ``MD``
  streaming of every step; a sensor error status is counted, not raised. With
  ``handshake=True`` (a URG-04LX over serial, which may boot in SCIP 1.1) it first sends
  ``SCIP2.0`` and waits for that reply before ``QT``/``PP``.
* :class:`StaleMonitor` reports the laser stale when no scan arrived within
  ``periods`` scan periods (3 by default).
* :class:`LaserReader` runs a session over a connection from an injected ``connect``
  callable (``drivers.ports.open_tcp`` in the node, a fake in tests), reconnecting with
  :class:`drivers.ports.Backoff` when the connection drops or goes stale. Its clock and
  sleep are injected too, so the loop is unit-testable without waiting. It runs any
  :class:`LaserSession`: the SCIP one here, the SICK S300 one in
  :mod:`drivers.s300_reader`.
* :class:`SerialLink` adapts a pyserial port to the reader's socket-like
  :class:`Transport` (a read timeout raises ``TimeoutError``, as a socket's does).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from drivers import ports, scip
from drivers.ports import Backoff

__all__ = [
    "HANDSHAKE_OK",
    "LaserReader",
    "LaserScanData",
    "LaserSession",
    "ScipSession",
    "SerialLink",
    "StaleMonitor",
    "Transport",
    "open_serial_link",
]

log = logging.getLogger("fremen_nav.driver.laser")


@dataclass(frozen=True)
class LaserScanData:
    """One scan, ready for ``sensor_msgs/LaserScan``: ranges in m (NaN: no valid
    measurement, +inf: nothing within range_max), angles in rad, laser frame."""

    ranges_m: npt.NDArray[np.float32]
    angle_min_rad: float
    angle_max_rad: float
    angle_increment_rad: float
    time_increment_s: float
    scan_time_s: float
    range_min_m: float
    range_max_m: float
    timestamp_ms: int  # the sensor's clock, unwrapped
    #: The sensor's clock as it reads, before unwrapping (a SCIP counter modulo 2**24):
    #: what to map onto the robot's clock, since an unwrapper cannot follow a jump of
    #: more than half the counter's period (the simulator's warps are hours).
    raw_timestamp_ms: int | None = None

    @property
    def device_timestamp_ms(self) -> int:
        return self.timestamp_ms if self.raw_timestamp_ms is None else self.raw_timestamp_ms


HANDSHAKE_OK = frozenset({"0", "00", "0E"})
"""Replies to ``SCIP2.0`` that mean the sensor now speaks SCIP 2.0: ``0`` (switched, SCIP
1.1 style, per C-42-03320B section 2), ``00`` (some firmware), ``0E`` (already in SCIP
2.0, so the command is unknown to it)."""


class ScipSession:
    """One connection's protocol state (pure).

    Args:
        range_max_m: report ranges beyond this as +inf (default: the sensor's DMAX).
        cluster: MD cluster count (1: every step).
        handshake: send ``SCIP2.0`` first and wait for its reply (URG-04LX over serial).
            A reply outside :data:`HANDSHAKE_OK` is counted in ``errors`` and the set-up
            goes on anyway; if the sensor really stayed in SCIP 1.1 no scan arrives and
            the reader's stale detection reconnects and tries again.
    """

    def __init__(
        self, range_max_m: float | None = None, cluster: int = 1, *, handshake: bool = False,
        skip: int = 0,
    ) -> None:
        if not 0 <= skip <= 9:
            raise ValueError("skip must be within 0..9 (SCIP's scan interval)")
        self.range_max_m = range_max_m
        self.cluster = cluster
        self.skip = skip
        self.handshake = handshake
        self.decoder = scip.ScipStreamDecoder()
        self.unwrap = scip.TimestampUnwrapper()
        self.params: scip.SensorParams | None = None
        self.streaming = False
        self.awaiting_handshake = False
        self.handshake_status: str | None = None
        self.errors: dict[str, int] = {}
        self._angles: tuple[float, float, float] | None = None

    def start(self) -> bytes:
        """What to send right after connecting: the ``SCIP2.0`` handshake if enabled,
        else stop any old stream and ask for PP."""
        self.decoder.reset()
        self.unwrap.reset()
        self.params = None
        self.streaming = False
        self.handshake_status = None
        if self.handshake:
            self.awaiting_handshake = True
            return scip.encode_handshake()
        return self._setup()

    @staticmethod
    def _setup() -> bytes:
        return scip.encode_simple("QT") + scip.encode_simple("PP")

    @property
    def scan_period_s(self) -> float | None:
        """From ``PP``; None until it arrived."""
        return None if self.params is None else self.params.scan_period_s * (self.skip + 1)

    @property
    def drops(self) -> Mapping[str, int]:
        """Replies dropped by the stream decoder, by reason (cumulative)."""
        return self.decoder.drops

    def _md(self) -> bytes:
        p = self.params
        assert p is not None
        return scip.encode_md(p.amin, p.amax, self.cluster, self.skip, 0)

    def feed(self, chunk: bytes) -> tuple[list[LaserScanData], bytes]:
        """Bytes received; returns the scans they completed and any bytes to send."""
        scans: list[LaserScanData] = []
        reply = b""
        for msg in self.decoder.feed(chunk):
            if isinstance(msg, scip.StatusReply) and msg.command == "SCIP2.0":
                if not self.awaiting_handshake:
                    continue  # a stray or repeated reply: nothing to do
                self.awaiting_handshake = False
                self.handshake_status = msg.status
                if msg.status not in HANDSHAKE_OK:
                    key = f"SCIP2.0:{msg.status}"
                    self.errors[key] = self.errors.get(key, 0) + 1
                reply += self._setup()
            elif isinstance(msg, scip.InfoReply) and msg.command == "PP":
                try:
                    self.params = scip.SensorParams.from_pp(msg.fields)
                except scip.ScipFormatError:
                    self.errors["bad_pp"] = self.errors.get("bad_pp", 0) + 1
                    continue
                reply += self._md()
            elif isinstance(msg, scip.StatusReply):
                if msg.command in ("MD", "MS") and msg.status == "00":
                    self.streaming = True
                elif not msg.ok:
                    key = f"{msg.command}:{msg.status}"
                    self.errors[key] = self.errors.get(key, 0) + 1
            elif isinstance(msg, scip.ScanReply) and self.params is not None:
                scans.append(self.convert(msg))
        return scans, reply

    def convert(self, msg: scip.ScanReply) -> LaserScanData:
        p = self.params
        assert p is not None
        angles = scip.step_angles(p, msg.start, msg.end, msg.cluster)
        inc = p.angle_increment * max(msg.cluster, 1)
        rmax = p.range_max_m if self.range_max_m is None else self.range_max_m
        return LaserScanData(
            ranges_m=scip.ranges_to_m(msg.ranges_mm, p, range_max_m=rmax),
            angle_min_rad=float(angles[0]) if angles.size else 0.0,
            angle_max_rad=float(angles[-1]) if angles.size else 0.0,
            angle_increment_rad=inc,
            time_increment_s=p.time_increment_s,
            scan_time_s=p.scan_period_s,
            range_min_m=p.range_min_m,
            range_max_m=rmax,
            timestamp_ms=self.unwrap.update(msg.timestamp_ms),
            raw_timestamp_ms=int(msg.timestamp_ms) % scip.TIMESTAMP_MODULUS,
        )

    @property
    def dropped(self) -> int:
        return self.decoder.dropped


class StaleMonitor:
    """Stale when no scan arrived within ``periods`` scan periods of the last one, and
    not before ``min_stale_s``; before the first scan of a connection, within
    ``first_scan_grace_s`` of connecting (the set-up round trips) if that is longer.

    Going stale reconnects, which costs the set-up round trips and the scans meanwhile,
    so it is for a connection that is gone, not for a host too busy to read for a few
    periods: three 25 ms periods is a gap that a loaded 2-core PC makes often, and
    reconnecting on it starves the localiser of the scans that do come.
    """

    def __init__(
        self, scan_period_s: float = 0.025, periods: float = 3.0, first_scan_grace_s: float = 1.0,
        min_stale_s: float = 1.0,
    ) -> None:
        self.scan_period_s = scan_period_s
        self.periods = periods
        self.first_scan_grace_s = first_scan_grace_s
        self.min_stale_s = min_stale_s
        self._last: float | None = None
        self._seen_scan = False
        self.stale_events = 0
        self._stale = False

    @property
    def limit_s(self) -> float:
        return max(self.scan_period_s * self.periods, self.min_stale_s)

    def reset(self, now_s: float) -> None:
        """A new connection at ``now_s``: the first scan gets ``first_scan_grace_s``."""
        self._last = now_s
        self._stale = False
        self._seen_scan = False

    def scan(self, now_s: float) -> None:
        self._last = now_s
        self._stale = False
        self._seen_scan = True

    def check(self, now_s: float) -> bool:
        """Whether the laser is stale at ``now_s``; counts each transition to stale."""
        limit = self.limit_s if self._seen_scan else max(self.limit_s, self.first_scan_grace_s)
        stale = self._last is None or now_s - self._last > limit
        if stale and not self._stale:
            self.stale_events += 1
        self._stale = stale
        return stale


class Transport(Protocol):
    def sendall(self, data: bytes, /) -> None: ...
    def recv(self, n: int, /) -> bytes: ...
    def close(self) -> None: ...


class LaserSession(Protocol):
    """What :class:`LaserReader` drives: one protocol's per-connection state (pure)."""

    def start(self) -> bytes:
        """Reset for a new connection; the bytes to send first (may be empty)."""
        ...

    def feed(self, chunk: bytes) -> tuple[list[LaserScanData], bytes]:
        """Bytes received; the scans they completed and any bytes to send."""
        ...

    @property
    def scan_period_s(self) -> float | None:
        """The sensor's scan period once known, s (sets the stale limit)."""
        ...

    @property
    def drops(self) -> Mapping[str, int]:
        """Cumulative counts of dropped input by reason."""
        ...


class SerialPort(Protocol):
    """The part of ``serial.Serial`` that :class:`SerialLink` uses."""

    @property
    def in_waiting(self) -> int: ...
    def read(self, size: int = 1, /) -> bytes: ...
    def write(self, data: bytes, /) -> int | None: ...
    def close(self) -> None: ...


class SerialLink:
    """A pyserial port as a :class:`Transport`.

    pyserial returns ``b""`` when a read times out; a socket raises. Here a timeout raises
    ``TimeoutError`` (so the reader checks staleness) and ``b""`` is never returned: a
    serial line has no end-of-file, only silence. ``serial.SerialException`` is an
    ``OSError``, so an unplugged adapter ends the connection like a dropped socket.
    """

    def __init__(self, port: SerialPort) -> None:
        self.port = port

    def sendall(self, data: bytes, /) -> None:
        if data:
            self.port.write(data)

    def recv(self, n: int, /) -> bytes:
        first = self.port.read(1)  # blocks up to the port's timeout
        if not first:
            raise TimeoutError("serial read timed out")
        waiting = self.port.in_waiting
        if waiting and n > 1:
            return first + self.port.read(min(waiting, n - 1))
        return first

    def close(self) -> None:
        self.port.close()


def open_serial_link(device: str, baudrate: int = 115200, timeout_s: float = 0.02) -> SerialLink:
    """Open ``device`` (e.g. ``/dev/ttyACM0``) with pyserial, reads timing out after
    ``timeout_s``. Every failure is an ``OSError`` (pyserial's ``ValueError`` for bad
    settings too), so the reader retries with back-off instead of dying."""
    try:
        port: Any = ports.open_serial(device, baudrate=baudrate, timeout_s=timeout_s)
    except ValueError as exc:
        raise OSError(f"cannot open {device}: {exc}") from exc
    return SerialLink(port)


class LaserReader:
    """Connect, stream, convert, reconnect. Runs :meth:`run` on a thread of the caller.

    Args:
        connect: opens a transport (raises ``OSError`` on failure); its reads must time
            out (``socket.timeout``/``TimeoutError``) so staleness can be noticed.
        on_scan: called with each scan.
        session: the protocol (default: a :class:`ScipSession`).
        on_stale: called once each time the laser goes stale (and the link is dropped).
        on_drop: called with ``(reason, count)`` whenever the session dropped input
            (a corrupt reply, a bad checksum or CRC, ...), so the node can count and log it.
        clock: monotonic seconds; sleep: waits (stops early when :meth:`stop` is called).
    """

    def __init__(
        self,
        connect: Callable[[], Transport],
        on_scan: Callable[[LaserScanData], None],
        *,
        session: LaserSession | None = None,
        backoff: Backoff | None = None,
        stale_periods: float = 3.0,
        min_stale_s: float = 1.0,
        on_stale: Callable[[], None] | None = None,
        on_drop: Callable[[str, int], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], object] | None = None,
    ) -> None:
        self._connect = connect
        self._on_scan = on_scan
        self._on_stale = on_stale
        self._on_drop = on_drop
        self.session: LaserSession = session if session is not None else ScipSession()
        self._drops_seen: dict[str, int] = dict(self.session.drops)
        self.backoff = backoff or Backoff(0.1, 2.0)
        self.stale = StaleMonitor(periods=stale_periods, min_stale_s=min_stale_s)
        self._clock = clock
        self._stop = threading.Event()
        self._sleep: Callable[[float], object] = sleep or self._stop.wait
        self.connects = 0
        self.failures = 0
        self.disconnects = 0
        self.scans = 0
        self.connected = False

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> None:
        while not self._stop.is_set():
            try:
                t = self._connect()
            except OSError as exc:
                self.failures += 1
                delay = self.backoff.next_delay()
                log.debug("laser connect failed (%s); retrying in %.2f s", exc, delay)
                self._sleep(delay)
                continue
            self.connects += 1
            self.connected = True
            try:
                self._stream(t)
            finally:
                self.connected = False
                try:
                    t.close()
                except OSError:
                    pass
            if not self._stop.is_set():
                self.disconnects += 1
                self._sleep(self.backoff.next_delay())

    def _stream(self, t: Transport) -> None:
        s = self.session
        try:
            first = s.start()
            if first:
                t.sendall(first)
        except OSError:
            return
        self.stale.reset(self._clock())
        while not self._stop.is_set():
            try:
                chunk = t.recv(65536)
            except TimeoutError:
                chunk = None
            except OSError:
                return
            if chunk == b"":
                log.warning("laser closed the connection")
                return
            now = self._clock()
            if chunk:
                scans, reply = s.feed(chunk)
                self._report_drops()
                if reply:
                    try:
                        t.sendall(reply)
                    except OSError:
                        return
                for sc in scans:
                    self.stale.scan(now)
                    self.scans += 1
                    self.backoff.reset()
                    self._on_scan(sc)
            period = s.scan_period_s
            if period is not None:
                self.stale.scan_period_s = period
            if self.stale.check(now):
                log.warning("laser stale: no scan for %.3f s; reconnecting", self.stale.limit_s)
                if self._on_stale is not None:
                    self._on_stale()
                return

    def _report_drops(self) -> None:
        for reason, n in self.session.drops.items():
            new = n - self._drops_seen.get(reason, 0)
            if new > 0:
                self._drops_seen[reason] = n
                log.debug("laser input dropped (%s, %d)", reason, new)
                if self._on_drop is not None:
                    self._on_drop(reason, new)
