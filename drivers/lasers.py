"""The lasers the driver can run, by name: a registry of laser sessions.

A laser is a codec plus one registration here: :func:`register_laser` maps a ``kind``
(the driver config's ``laser.kind``) to a factory from :class:`LaserDriverConfig` to a
:class:`~drivers.laser.LaserSession`, the pure per-connection protocol state that
:class:`~drivers.laser.LaserReader` drives. Registered:

* ``scip``: a Hokuyo over SCIP 2.0 (geometry from ``PP``, then ``MD`` streaming); over
  serial it is a URG-04LX, which gets the ``SCIP2.0`` handshake first.
* ``s300``: a SICK S300's continuous telegrams (541 values over 270 deg, 25 Hz).

:func:`open_link` opens the configured transport (TCP, or a serial port).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from drivers import ports, scip
from drivers.laser import LaserSession, ScipSession, Transport, open_serial_link
from drivers.s300_reader import S300Session
from drivers.timesync import DeviceClock, StampSource

__all__ = [
    "LaserDriverConfig",
    "LaserSessionFactory",
    "laser_kinds",
    "make_clock",
    "make_session",
    "open_link",
    "register_laser",
]


@dataclass(frozen=True)
class LaserDriverConfig:
    """The laser (``nodes.driver.laser`` in a stack config).

    * ``kind``: a registered laser (:func:`laser_kinds`): ``scip`` or ``s300``.
    * ``transport``: ``tcp`` (``host``/``port``: a UST-10LX, or an S300 behind a
      serial-to-Ethernet converter) or ``serial`` (``device`` at ``baudrate`` bit/s: a
      URG-04LX on USB, which gets the ``SCIP2.0`` handshake first; an S300 on RS-422,
      e.g. at 500000 as set in SICK's CDS).
    * ``range_max_m``: beyond it ranges are +inf (default: the SCIP sensor's DMAX, 30 m
      for the S300); e.g. 4.0 for a URG-04LX's rated range.
    * ``cluster``: SCIP ``MD`` cluster count (1: every step); unused for the S300.
    * ``skip``: SCIP ``MD`` scan interval: the sensor sends one scan in ``skip + 1``
      (a 40 Hz UST-10LX at ``skip: 3`` gives 10 Hz, enough for MCL and mapping, and a
      quarter of the decoding); unused for the S300.
    * ``stale_periods``, ``min_stale_s``: no scan for this many scan periods, and for
      at least ``min_stale_s`` seconds, drops and reopens the link.
    * ``read_timeout_s``: how long one read blocks, s.
    * ``s300_inverted``: the S300 is mounted upside down.
    * ``stamp``: how scans are stamped (:class:`drivers.timesync.StampSource`):
      ``estimate`` maps the sensor's free-running clock onto the robot's (a real
      sensor), ``device`` trusts it to be the robot's clock (the simulator's lasers),
      ``receipt`` stamps on decoding.
    """

    enabled: bool = True
    kind: str = "scip"
    transport: Literal["tcp", "serial"] = "tcp"
    host: str = "127.0.0.1"
    port: int = ports.HOKUYO_TCP_PORT
    device: str = "/dev/ttyACM0"
    baudrate: int = 115200
    range_max_m: float | None = None
    cluster: int = 1
    skip: int = 0
    stale_periods: float = 3.0
    min_stale_s: float = 1.0
    read_timeout_s: float = 0.02
    s300_inverted: bool = False
    stamp: Literal["estimate", "device", "receipt"] = "estimate"

    def __post_init__(self) -> None:
        if self.kind not in _SESSIONS:
            raise ValueError(f"laser.kind {self.kind!r} is not a registered laser "
                             f"(registered: {', '.join(laser_kinds())})")
        if self.transport == "serial" and not self.device:
            raise ValueError("laser.device is required with transport 'serial'")
        if self.baudrate <= 0:
            raise ValueError("laser.baudrate must be positive")
        if not 1 <= self.cluster <= 99:
            raise ValueError("laser.cluster must be within 1..99")
        if not 0 <= self.skip <= 9:
            raise ValueError("laser.skip must be within 0..9")
        if not self.stale_periods > 0 or not self.read_timeout_s > 0:
            raise ValueError("laser.stale_periods and laser.read_timeout_s must be positive")
        if not self.min_stale_s >= 0:
            raise ValueError("laser.min_stale_s must be >= 0")
        if self.range_max_m is not None and not self.range_max_m > 0:
            raise ValueError("laser.range_max_m must be positive")


LaserSessionFactory = Callable[[LaserDriverConfig], LaserSession]
_SESSIONS: dict[str, LaserSessionFactory] = {}
_MODULI: dict[str, float | None] = {}


def register_laser(kind: str, factory: LaserSessionFactory,
                   timestamp_modulus_s: float | None = None) -> None:
    """Make ``kind`` a valid ``laser.kind``, run by the session ``factory(config)`` makes;
    its scans' ``timestamp_ms`` count modulo ``timestamp_modulus_s`` (None: no wrap)."""
    if not kind or kind in _SESSIONS:
        raise ValueError(f"laser kind {kind!r} is empty or registered already")
    _SESSIONS[kind] = factory
    _MODULI[kind] = timestamp_modulus_s


def make_clock(cfg: LaserDriverConfig) -> DeviceClock:
    """The mapping of the configured laser's timestamps onto the robot's clock."""
    return DeviceClock(StampSource(cfg.stamp), _MODULI[cfg.kind])


def laser_kinds() -> tuple[str, ...]:
    """The registered laser kinds, sorted."""
    return tuple(sorted(_SESSIONS))


def make_session(cfg: LaserDriverConfig) -> LaserSession:
    """A new session for the configured laser."""
    return _SESSIONS[cfg.kind](cfg)


def open_link(cfg: LaserDriverConfig) -> Transport:
    """Open the configured transport; raises ``OSError`` when it cannot (the reader
    retries with back-off). Reads time out after ``read_timeout_s``."""
    if cfg.transport == "serial":
        return open_serial_link(cfg.device, cfg.baudrate, timeout_s=cfg.read_timeout_s)
    sock = ports.open_tcp(cfg.host, cfg.port, timeout_s=1.0)
    sock.settimeout(cfg.read_timeout_s)
    return sock


# Over serial the SCIP sensor is a URG-04LX, which may still be in SCIP 1.1.
register_laser("scip", lambda c: ScipSession(c.range_max_m, c.cluster,
                                             handshake=c.transport == "serial", skip=c.skip),
               timestamp_modulus_s=scip.TIMESTAMP_MODULUS / 1000.0)
register_laser("s300", lambda c: S300Session(c.range_max_m, inverted=c.s300_inverted))
