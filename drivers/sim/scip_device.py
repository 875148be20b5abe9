"""A Hokuyo laser's SCIP 2.0 side as a pure state machine: commands in, replies out.

:class:`ScipSensor` is the sensor itself: its protocol mode, whether the laser is on,
and the newest scan, shared by every host connection. :class:`ScipLink` is one host
connection (a TCP client, or the serial line): it splits the host's bytes into commands
and answers ``VV PP II BM QT RS GD GS MD MS`` and the ``SCIP2.0`` handshake, and it holds
that host's ``MD``/``MS`` stream, from which :meth:`ScipLink.scan_reply` takes each new
scan. No sockets, threads or clocks here: the transports in :mod:`drivers.sim.lasers`
serialise the calls and write the bytes.

A sensor booted in SCIP 1.1 (``scip2_at_boot=False``, a URG-04LX) answers only the
``SCIP2.0`` switching command (status ``0``, SCIP 1.1 style) and ignores every other line,
counting it in ``ignored_scip1``: the SCIP 1.1 command set is not emulated, so a host that
skips the handshake hears nothing. Once switched, ``SCIP2.0`` gets ``0E``.

Time: ``timestamp_ms`` is the sensor's millisecond clock, handed in with each scan.
"""

from __future__ import annotations

import logging
from collections import Counter

import numpy as np
import numpy.typing as npt

from drivers import scip

__all__ = ["ScipLink", "ScipSensor", "cluster_ranges", "sensor_params_for"]

log = logging.getLogger("fremen_nav.sim.scip")


def sensor_params_for(num_beams: int, fov_rad: float) -> scip.SensorParams:
    """The SCIP parameters the emulated laser reports for a ray-cast laser's geometry."""
    p = scip.UST_10LX
    if num_beams == p.n_steps and abs(fov_rad - (p.angle_max - p.angle_min)) < 1e-6:
        return p
    raise ValueError(
        f"the SCIP emulator plays a UST-10LX ({p.n_steps} beams over 270 deg); "
        f"the laser has {num_beams} beams over {np.rad2deg(fov_rad):.1f} deg"
    )


def cluster_ranges(
    params: scip.SensorParams, cmd: scip.ScipCommand, steps_mm: npt.NDArray[np.int64]
) -> npt.NDArray[np.int64]:
    """The values a scan reply to ``cmd`` carries, from one scan's AMIN..AMAX ranges."""
    p = params
    vals = steps_mm[cmd.start - p.amin : cmd.end - p.amin + 1]
    c = max(cmd.cluster, 1)
    if c == 1:
        return vals
    n = cmd.n_values
    padded = np.zeros(n * c, dtype=np.int64)
    padded[: vals.size] = vals
    groups = padded.reshape(n, c)
    # The sensor reports a cluster's smallest valid range, or an error code.
    valid = np.where(groups >= p.dmin_mm, groups, np.iinfo(np.int64).max)
    best = valid.min(axis=1)
    return np.where(best == np.iinfo(np.int64).max, 0, best)


class ScipSensor:
    """The sensor's state, shared by its connections.

    Args:
        params: what ``PP`` reports (the geometry scans are given in).
        scip2_at_boot: the sensor starts in SCIP 2.0 (a UST-10LX); else in SCIP 1.1.
    """

    def __init__(self, params: scip.SensorParams = scip.UST_10LX, *,
                 scip2_at_boot: bool = True) -> None:
        self.params = params
        self.scip2_at_boot = scip2_at_boot
        self.scip2 = scip2_at_boot
        self.laser_on = False
        self.timestamp_ms = 0
        self.scan_mm: npt.NDArray[np.int64] | None = None
        self._clustered: dict[tuple[int, int, int], npt.NDArray[np.int64]] = {}
        #: Bumped by :meth:`power_cycle`, so every link forgets its stream.
        self.boots = 0
        self.handshakes = 0
        self.ignored_scip1 = 0
        self.scans_sent = 0
        self.commands: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()

    def link(self) -> ScipLink:
        """A new host connection."""
        return ScipLink(self)

    def new_scan(self, steps_mm: npt.ArrayLike, timestamp_ms: int) -> None:
        """The newest scan: ``n_steps`` ranges in mm (AMIN..AMAX), the sensor's ms clock."""
        self.scan_mm = np.asarray(steps_mm, dtype=np.int64)
        self.timestamp_ms = int(timestamp_ms)
        self._clustered = {}

    def values_for(self, cmd: scip.ScipCommand) -> npt.NDArray[np.int64]:
        """The newest scan as ``cmd`` asks for it (clustered once per scan and request)."""
        assert self.scan_mm is not None
        key = (cmd.start, cmd.end, cmd.cluster)
        vals = self._clustered.get(key)
        if vals is None:
            vals = self._clustered[key] = cluster_ranges(self.params, cmd, self.scan_mm)
        return vals

    def power_cycle(self) -> None:
        """Off and on: back to the boot mode, laser off, no stream on any link."""
        self.scip2 = self.scip2_at_boot
        self.laser_on = False
        self.boots += 1


class ScipLink:
    """One host connection to a :class:`ScipSensor`: bytes in, replies out."""

    def __init__(self, sensor: ScipSensor) -> None:
        self.sensor = sensor
        self._boot = sensor.boots
        self._parser = scip.ScipCommandStream()
        self.stream: scip.ScipCommand | None = None
        self._remaining = 0  # scans still due for MD/MS with a count; 0 = endless
        self._skip = 0

    def _sync(self) -> None:
        if self._boot != self.sensor.boots:  # the sensor rebooted under this link
            self._boot = self.sensor.boots
            self._parser = scip.ScipCommandStream()
            self.stream = None

    @property
    def streaming(self) -> bool:
        """An ``MD``/``MS`` is running on this link."""
        self._sync()
        return self.stream is not None

    def feed(self, data: bytes) -> bytes:
        """Bytes from the host; returns the replies, in order (may be empty)."""
        self._sync()
        out = []
        for cmd in self._parser.feed(data):
            try:
                out.append(self.handle(cmd))
            except Exception:  # the emulated sensor must outlive a bad command
                self.sensor.rejected["handler_error"] += 1
                log.exception("SCIP command handler failed")
        return b"".join(out)

    def handle(self, cmd: scip.ScipCommand | scip.RejectedCommand) -> bytes:
        """One command's reply (empty when the sensor stays silent)."""
        s = self.sensor
        if isinstance(cmd, scip.RejectedCommand):
            if not s.scip2:
                s.ignored_scip1 += 1
                return b""
            s.rejected[cmd.status] += 1
            return scip.encode_status_reply(cmd.echo, cmd.status)
        name = cmd.name
        if name == "SCIP2.0":
            s.handshakes += 1
            reply = scip.encode_handshake_reply(already_scip2=s.scip2)
            s.scip2 = True
            return reply
        if not s.scip2:
            s.ignored_scip1 += 1
            return b""
        s.commands[name] += 1
        p = s.params
        if name == "VV":
            return scip.encode_vv_reply(product=p.model, tag=cmd.tag)
        if name == "PP":
            return scip.encode_pp_reply(p, tag=cmd.tag)
        if name == "II":
            return scip.encode_ii_reply(p, laser_on=s.laser_on, timestamp_ms=s.timestamp_ms,
                                        tag=cmd.tag)
        if name == "BM":
            reply = scip.encode_status_reply(cmd, "02" if s.laser_on else "00")
            s.laser_on = True
            return reply
        if name in ("QT", "RS"):
            self.stream = None
            s.laser_on = False
            return scip.encode_status_reply(cmd, "00")
        err = scip.validate_command(cmd, p)
        if err is not None:
            return scip.encode_status_reply(cmd, err)
        if name in ("GD", "GS"):
            if not s.laser_on or s.scan_mm is None:
                return scip.encode_status_reply(cmd, "10")
            return scip.encode_scan_reply(cmd, s.values_for(cmd), s.timestamp_ms)
        # MD/MS: the acknowledgement goes out before any scan of the stream.
        s.laser_on = True  # MD switches the laser on by itself
        self.stream = cmd
        self._remaining = cmd.scans
        self._skip = 0
        return scip.encode_status_reply(cmd, "00")

    def scan_reply(self) -> bytes | None:
        """This link's reply to the sensor's newest scan, or None when its stream does not
        want it (no stream, the laser off, or an interval to skip)."""
        self._sync()
        s = self.sensor
        cmd = self.stream
        if cmd is None or not s.laser_on or s.scan_mm is None:
            return None
        if self._skip > 0:
            self._skip -= 1
            return None
        self._skip = cmd.interval
        remaining = 0
        if cmd.scans:
            self._remaining -= 1
            remaining = max(self._remaining, 0)
            if self._remaining <= 0:
                self.stream = None
        return scip.encode_scan_reply(cmd, s.values_for(cmd), s.timestamp_ms,
                                      remaining=remaining)
