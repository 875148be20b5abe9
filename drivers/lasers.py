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

from drivers import ports
from drivers.laser import LaserSession, ScipSession, Transport, open_serial_link
from drivers.s300_reader import S300Session

__all__ = [
    "LaserDriverConfig",
    "LaserSessionFactory",
    "laser_kinds",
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
    * ``stale_periods``: no scan for this many scan periods drops and reopens the link.
    * ``read_timeout_s``: how long one read blocks, s.
    * ``s300_inverted``: the S300 is mounted upside down.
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
    stale_periods: float = 3.0
    read_timeout_s: float = 0.02
    s300_inverted: bool = False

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
        if not self.stale_periods > 0 or not self.read_timeout_s > 0:
            raise ValueError("laser.stale_periods and laser.read_timeout_s must be positive")
        if self.range_max_m is not None and not self.range_max_m > 0:
            raise ValueError("laser.range_max_m must be positive")


LaserSessionFactory = Callable[[LaserDriverConfig], LaserSession]
_SESSIONS: dict[str, LaserSessionFactory] = {}


def register_laser(kind: str, factory: LaserSessionFactory) -> None:
    """Make ``kind`` a valid ``laser.kind``, run by the session ``factory(config)`` makes."""
    if not kind or kind in _SESSIONS:
        raise ValueError(f"laser kind {kind!r} is empty or registered already")
    _SESSIONS[kind] = factory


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
                                             handshake=c.transport == "serial"))
register_laser("s300", lambda c: S300Session(c.range_max_m, inverted=c.s300_inverted))
