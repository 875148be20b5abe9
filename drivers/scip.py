"""Hokuyo SCIP 2.0: pure encoders and decoders, both directions.

The driver encodes commands and decodes the sensor's replies; the simulator decodes
commands and encodes replies, so it can play a UST-10LX over TCP. Nothing here does I/O.

Wire format (SCIP 2.0, Hokuyo document C-42-03320B):

* Every command is ASCII ending in LF (``b"\\n"``); an optional *string* of at most 16
  characters may follow the parameters after a ``;`` and is echoed back.
* Every reply is: the echo of the command line, a status line, any payload lines, and
  an empty line, so a reply always ends in ``b"\\n\\n"``.
* A status line is two characters and a checksum character; a payload line is at most
  64 data characters and a checksum character. The checksum of ``data`` is
  ``(sum(data) & 0x3F) + 0x30``. Parameter lines (``VV``/``PP``/``II``) are
  ``LABEL:value;S`` with the checksum ``S`` over ``LABEL:value``.
* Numbers are sent as 2, 3 or 4 characters of 6 bits each, most significant first,
  each offset by 0x30. ``MD``/``GD`` use 3 characters per range (18 bits),
  ``MS``/``GS`` 2 characters (12 bits), the timestamp 4 characters (24 bits, ms).
* A range value spans lines freely: the 64-character blocks are cut without regard to
  value boundaries, so data lines must be joined before decoding.

Units: ranges in millimetres on the wire (``ranges_mm``), metres after
:func:`ranges_to_m`; angles in radians in the ``laser`` frame, REP-103 (x ahead, z up,
counter-clockwise positive, 0 at the sensor's front step ``AFRT``). Hokuyo step numbers
increase counter-clockwise seen from above, so angle = (step - AFRT) * 2*pi / ARES.

REP-117: a value below DMIN is one of the sensor's error codes (no valid measurement),
returned as NaN; a value above DMAX is "no return within range", returned as +inf.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = [
    "CHAR_OFFSET",
    "MAX_LINE_DATA",
    "RejectedCommand",
    "ScanReply",
    "ScipChecksumError",
    "ScipCommand",
    "ScipCommandError",
    "ScipCommandStream",
    "ScipError",
    "ScipFormatError",
    "ScipMessage",
    "ScipStreamDecoder",
    "SensorParams",
    "StatusReply",
    "InfoReply",
    "TimestampUnwrapper",
    "URG_04LX",
    "UST_10LX",
    "checksum",
    "decode_chars",
    "decode_command",
    "decode_data_lines",
    "decode_reply",
    "decode_value",
    "encode_chars",
    "encode_command",
    "encode_data_lines",
    "encode_gd",
    "encode_handshake",
    "encode_handshake_reply",
    "encode_ii_reply",
    "encode_info_reply",
    "encode_md",
    "encode_pp_reply",
    "encode_scan_reply",
    "encode_simple",
    "encode_status_reply",
    "encode_value",
    "encode_vv_reply",
    "meters_to_ranges_mm",
    "ranges_to_m",
    "step_angles",
    "validate_command",
]

CHAR_OFFSET: Final = 0x30
"""Added to every 6-bit group to make it a printable character ('0' .. 'o')."""
MAX_LINE_DATA: Final = 64
"""Data characters per payload line before its checksum character."""
TIMESTAMP_BITS: Final = 24
TIMESTAMP_MODULUS: Final = 1 << TIMESTAMP_BITS
HANDSHAKE: Final = b"SCIP2.0"
SCAN_COMMANDS: Final = frozenset({"MD", "MS", "GD", "GS"})
INFO_COMMANDS: Final = frozenset({"VV", "PP", "II"})
SIMPLE_COMMANDS: Final = frozenset({"BM", "QT", "RS", "VV", "PP", "II"})
MAX_TAG_LEN: Final = 16

_LF = 0x0A
_EOL = re.compile(rb"[\r\n]")


class ScipError(ValueError):
    """Any malformed SCIP input. Decoders raise only this class (or a subclass)."""


class ScipChecksumError(ScipError):
    """A line's checksum character does not match its contents."""


class ScipFormatError(ScipError):
    """Structure is wrong: missing lines, bad characters, wrong lengths or counts."""


class ScipCommandError(ScipError):
    """A host command the sensor would reject; ``status`` is the SCIP error status."""

    def __init__(self, message: str, status: str) -> None:
        super().__init__(message)
        self.status = status


# --------------------------------------------------------------------------- sensors


@dataclass(frozen=True)
class SensorParams:
    """One model's ``PP`` parameters, as the sensor reports them.

    ``dmin_mm``/``dmax_mm`` (DMIN/DMAX) bound valid ranges in mm; ``ares`` (ARES) is the
    number of steps in 360 degrees; ``amin``..``amax`` (AMIN/AMAX) the first and last
    valid step; ``afrt`` (AFRT) the step straight ahead; ``scan_rpm`` (SCAN) the motor
    speed. ``rated_max_m`` is the datasheet's guaranteed range, shorter than DMAX.
    """

    model: str
    dmin_mm: int
    dmax_mm: int
    ares: int
    amin: int
    amax: int
    afrt: int
    scan_rpm: int
    rated_max_m: float

    @property
    def n_steps(self) -> int:
        """Number of valid steps, AMIN..AMAX inclusive."""
        return self.amax - self.amin + 1

    @property
    def angle_increment(self) -> float:
        """Angle between adjacent steps, rad."""
        return 2.0 * math.pi / self.ares

    @property
    def angle_min(self) -> float:
        """Angle of step AMIN in the laser frame, rad (negative: to the right)."""
        return (self.amin - self.afrt) * self.angle_increment

    @property
    def angle_max(self) -> float:
        """Angle of step AMAX in the laser frame, rad."""
        return (self.amax - self.afrt) * self.angle_increment

    @property
    def scan_period_s(self) -> float:
        """Time for one revolution, s."""
        return 60.0 / self.scan_rpm

    @property
    def scan_hz(self) -> float:
        """Scans per second, Hz."""
        return self.scan_rpm / 60.0

    @property
    def time_increment_s(self) -> float:
        """Time between adjacent steps, s (a full revolution is ARES steps)."""
        return self.scan_period_s / self.ares

    @property
    def range_min_m(self) -> float:
        return self.dmin_mm / 1000.0

    @property
    def range_max_m(self) -> float:
        return self.dmax_mm / 1000.0

    def pp_fields(self) -> dict[str, str]:
        """The ``PP`` reply's fields, in the order the sensor sends them."""
        return {
            "MODL": self.model,
            "DMIN": str(self.dmin_mm),
            "DMAX": str(self.dmax_mm),
            "ARES": str(self.ares),
            "AMIN": str(self.amin),
            "AMAX": str(self.amax),
            "AFRT": str(self.afrt),
            "SCAN": str(self.scan_rpm),
        }

    @classmethod
    def from_pp(cls, fields: Mapping[str, str], rated_max_m: float | None = None) -> SensorParams:
        """Build from a decoded ``PP`` reply.

        Raises :class:`ScipFormatError` for missing fields and for values no sensor has
        (no steps, no rotation, steps outside a revolution or SCIP's four digits), which
        would otherwise turn into divisions by zero or commands the sensor refuses.
        """
        try:
            dmax = int(fields["DMAX"])
            p = cls(
                model=fields.get("MODL", "unknown"),
                dmin_mm=int(fields["DMIN"]),
                dmax_mm=dmax,
                ares=int(fields["ARES"]),
                amin=int(fields["AMIN"]),
                amax=int(fields["AMAX"]),
                afrt=int(fields["AFRT"]),
                scan_rpm=int(fields["SCAN"]),
                rated_max_m=dmax / 1000.0 if rated_max_m is None else rated_max_m,
            )
        except (KeyError, ValueError) as exc:
            raise ScipFormatError(f"incomplete PP fields: {exc}") from None
        if not (
            0 <= p.dmin_mm < p.dmax_mm
            and 0 < p.ares <= 9999
            and 0 <= p.amin <= p.amax < min(p.ares, 10000)
            and 0 <= p.afrt < p.ares
            and p.scan_rpm > 0
        ):
            raise ScipFormatError(
                f"implausible PP values: DMIN {p.dmin_mm}, DMAX {p.dmax_mm}, ARES {p.ares}, "
                f"AMIN {p.amin}, AMAX {p.amax}, AFRT {p.afrt}, SCAN {p.scan_rpm}"
            )
        return p


UST_10LX: Final = SensorParams(
    model="UST-10LX",
    dmin_mm=20,
    dmax_mm=30000,
    ares=1440,
    amin=0,
    amax=1080,
    afrt=540,
    scan_rpm=2400,
    rated_max_m=10.0,
)
"""UST-10LX ``PP``: 1081 steps of 0.25 deg over 270 deg, 40 Hz, 0.02-30 m (10 m rated)."""

URG_04LX: Final = SensorParams(
    model="URG-04LX(Hokuyo Automatic Co.,Ltd.)",
    dmin_mm=20,
    dmax_mm=5600,
    ares=1024,
    amin=44,
    amax=725,
    afrt=384,
    scan_rpm=600,
    rated_max_m=4.0,
)
"""URG-04LX ``PP`` (serial, needs the ``SCIP2.0`` handshake): steps 44..725 (682 values)
of 360/1024 deg, about 239.4 deg, 10 Hz. DMAX reports 5.6 m; 4 m is the rated range."""


# ------------------------------------------------------------------------- characters


def checksum(data: bytes) -> int:
    """The checksum character (as a byte value) of one line's data, without the LF."""
    return (sum(data) & 0x3F) + CHAR_OFFSET


def encode_value(value: int, width: int) -> bytes:
    """Encode one non-negative integer in ``width`` characters (6 bits each)."""
    if width < 1:
        raise ValueError("width must be >= 1")
    if not 0 <= value < (1 << (6 * width)):
        raise ValueError(f"{value} does not fit in {width} SCIP characters")
    return bytes(((value >> (6 * (width - 1 - i))) & 0x3F) + CHAR_OFFSET for i in range(width))


def decode_value(chars: bytes) -> int:
    """Decode one integer from its characters. Raises :class:`ScipFormatError`."""
    if not chars:
        raise ScipFormatError("no characters to decode")
    value = 0
    for c in chars:
        if not CHAR_OFFSET <= c <= CHAR_OFFSET + 0x3F:
            raise ScipFormatError(f"invalid SCIP character {c:#04x}")
        value = (value << 6) | (c - CHAR_OFFSET)
    return value


def encode_chars(values: npt.ArrayLike, width: int) -> bytes:
    """Encode an array of non-negative integers, ``width`` characters each (vectorised)."""
    v = np.asarray(values, dtype=np.int64).ravel()
    if v.size and (v.min() < 0 or v.max() >= (1 << (6 * width))):
        raise ValueError(f"values out of range for {width}-character encoding")
    shifts = 6 * np.arange(width - 1, -1, -1, dtype=np.int64)
    chars = ((v[:, None] >> shifts[None, :]) & 0x3F) + CHAR_OFFSET
    return chars.astype(np.uint8).tobytes()


def decode_chars(data: bytes | npt.NDArray[np.uint8], width: int) -> npt.NDArray[np.uint32]:
    """Decode concatenated ``width``-character values (no checksums, no LFs), vectorised.

    Raises :class:`ScipFormatError` on a character outside '0'..'o' or a length that is
    not a multiple of ``width``.
    """
    if width not in (2, 3, 4):
        raise ScipFormatError(f"unsupported encoding width {width}")
    buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray) else data
    if buf.size % width:
        raise ScipFormatError(f"{buf.size} characters is not a multiple of {width}")
    six = buf.astype(np.uint32) - CHAR_OFFSET  # wraps below '0' to huge values
    if six.size and int(six.max()) > 0x3F:
        raise ScipFormatError("invalid SCIP character in data")
    groups = six.reshape(-1, width)
    out = groups[:, 0].copy()
    for k in range(1, width):
        out <<= 6
        out |= groups[:, k]
    return out


# ----------------------------------------------------------------------------- blocks


def encode_data_lines(payload: bytes) -> bytes:
    """Cut encoded data into 64-character lines, each with checksum and LF (vectorised).

    An empty payload gives no lines.
    """
    n = len(payload)
    if n == 0:
        return b""
    buf = np.frombuffer(payload, dtype=np.uint8)
    full, rest = divmod(n, MAX_LINE_DATA)
    parts: list[npt.NDArray[np.uint8]] = []
    if full:
        rows = buf[: full * MAX_LINE_DATA].reshape(full, MAX_LINE_DATA)
        sums = ((rows.sum(axis=1, dtype=np.int64) & 0x3F) + CHAR_OFFSET).astype(np.uint8)
        lines = np.empty((full, MAX_LINE_DATA + 2), dtype=np.uint8)
        lines[:, :MAX_LINE_DATA] = rows
        lines[:, MAX_LINE_DATA] = sums
        lines[:, MAX_LINE_DATA + 1] = _LF
        parts.append(lines.ravel())
    if rest:
        tail = payload[full * MAX_LINE_DATA :]
        parts.append(np.frombuffer(tail + bytes((checksum(tail), _LF)), dtype=np.uint8))
    return np.concatenate(parts).tobytes()


def decode_data_lines(lines: bytes, width: int, *, verify: bool = True) -> npt.NDArray[np.uint32]:
    """Decode the payload lines of a scan reply into integers, vectorised.

    ``lines`` is the run of ``<data><sum>LF`` lines (the closing empty line excluded).
    Checksums are verified for all lines at once with a cumulative sum; the data are
    then joined and decoded with :func:`decode_chars`.

    Raises :class:`ScipChecksumError` or :class:`ScipFormatError`.
    """
    if not lines:
        return np.zeros(0, dtype=np.uint32)
    buf = np.frombuffer(lines, dtype=np.uint8)
    if buf[-1] != _LF:
        raise ScipFormatError("data lines do not end in LF")
    lf = np.flatnonzero(buf == _LF)
    starts = np.empty_like(lf)
    starts[0] = 0
    starts[1:] = lf[:-1] + 1
    lengths = lf - starts  # data characters + the checksum character
    if int(lengths.min()) < 2 or int(lengths.max()) > MAX_LINE_DATA + 1:
        raise ScipFormatError("data line of invalid length")
    if verify:
        csum = np.zeros(buf.size + 1, dtype=np.int64)
        np.cumsum(buf, out=csum[1:])
        sums = csum[lf - 1] - csum[starts]
        expected = (sums & 0x3F) + CHAR_OFFSET
        bad = np.flatnonzero(expected != buf[lf - 1])
        if bad.size:
            raise ScipChecksumError(f"bad checksum on data line {int(bad[0])}")
    keep = np.ones(buf.size, dtype=bool)
    keep[lf] = False
    keep[lf - 1] = False
    return decode_chars(buf[keep], width)


# --------------------------------------------------------------------------- commands


@dataclass(frozen=True)
class ScipCommand:
    """One host -> sensor command.

    ``name`` is the two-letter command (``"MD"``, ``"GD"``, ``"BM"``, ...) or
    ``"SCIP2.0"``. For ``MD``/``MS``: ``start``/``end`` steps, ``cluster`` (0 or 1: no
    grouping), ``interval`` (scans skipped between transmitted scans) and ``scans``
    (0: until ``QT``). ``GD``/``GS`` use ``start``/``end``/``cluster`` only.
    ``tag`` is the optional string the sensor echoes back.
    """

    name: str
    start: int = 0
    end: int = 0
    cluster: int = 1
    interval: int = 0
    scans: int = 0
    tag: str = ""

    @property
    def encoding(self) -> int:
        """Characters per range value: 3 for MD/GD, 2 for MS/GS."""
        return 2 if self.name in ("MS", "GS") else 3

    @property
    def n_values(self) -> int:
        """Ranges a scan reply to this command carries."""
        if self.name not in SCAN_COMMANDS or self.end < self.start:
            return 0
        c = max(self.cluster, 1)
        return (self.end - self.start) // c + 1

    def echo(self, remaining: int | None = None) -> bytes:
        """The echo line (no LF); for MD/MS, ``remaining`` replaces the scan count."""
        name = self.name
        if name in ("MD", "MS"):
            scans = self.scans if remaining is None else remaining
            body = f"{name}{self.start:04d}{self.end:04d}{self.cluster:02d}{self.interval:1d}{scans:02d}"
        elif name in ("GD", "GS"):
            body = f"{name}{self.start:04d}{self.end:04d}{self.cluster:02d}"
        else:
            body = name
        if self.tag:
            body += ";" + self.tag
        return body.encode("ascii")


def _check_tag(tag: str) -> None:
    if len(tag) > MAX_TAG_LEN:
        raise ValueError(f"SCIP string longer than {MAX_TAG_LEN} characters")
    if not all(c.isascii() and (c.isalnum() or c == " ") for c in tag):
        raise ValueError("SCIP string may hold only ASCII letters, digits and blanks")


def encode_command(cmd: ScipCommand) -> bytes:
    """The bytes to send for ``cmd``, LF included. Raises ``ValueError`` on bad fields."""
    _check_tag(cmd.tag)
    if cmd.name == HANDSHAKE.decode():
        return HANDSHAKE + b"\n"
    if cmd.name in SCAN_COMMANDS:
        if not (0 <= cmd.start <= 9999 and 0 <= cmd.end <= 9999 and 0 <= cmd.cluster <= 99):
            raise ValueError("start/end/cluster out of range")
        if cmd.name in ("MD", "MS") and not (0 <= cmd.interval <= 9 and 0 <= cmd.scans <= 99):
            raise ValueError("interval/scans out of range")
    elif len(cmd.name) != 2 or not cmd.name.isalpha() or not cmd.name.isupper():
        raise ValueError(f"not a SCIP command name: {cmd.name!r}")
    return cmd.echo() + b"\n"


def encode_md(
    start: int,
    end: int,
    cluster: int = 1,
    interval: int = 0,
    scans: int = 0,
    *,
    encoding: int = 3,
    tag: str = "",
) -> bytes:
    """``MD`` (3-char) or ``MS`` (2-char) continuous scanning; ``scans=0``: until ``QT``."""
    name = {3: "MD", 2: "MS"}[encoding]
    return encode_command(ScipCommand(name, start, end, cluster, interval, scans, tag))


def encode_gd(start: int, end: int, cluster: int = 1, *, encoding: int = 3, tag: str = "") -> bytes:
    """``GD`` (3-char) or ``GS`` (2-char) single scan of the latest measurement."""
    name = {3: "GD", 2: "GS"}[encoding]
    return encode_command(ScipCommand(name, start, end, cluster, tag=tag))


def encode_simple(name: str, *, tag: str = "") -> bytes:
    """``BM`` laser on, ``QT`` stop, ``RS`` reset, ``VV`` version, ``PP`` parameters, ``II`` status."""
    if name not in SIMPLE_COMMANDS:
        raise ValueError(f"{name!r} is not one of {sorted(SIMPLE_COMMANDS)}")
    return encode_command(ScipCommand(name, tag=tag))


def encode_handshake() -> bytes:
    """``SCIP2.0``: switch a SCIP 1.1 sensor (URG-04LX over serial) to SCIP 2.0."""
    return HANDSHAKE + b"\n"


def _digits(s: bytes, what: str, status: str) -> int:
    if not s.isdigit():
        raise ScipCommandError(f"{what} is not numeric", status)
    return int(s)


def decode_command(line: bytes) -> ScipCommand:
    """Parse one command line as the sensor would (LF/CR optional).

    Raises :class:`ScipCommandError` whose ``status`` is the code the sensor replies with
    (``0C`` missing parameters, ``0E`` unknown command, ``01``..``07`` bad numbers,
    ``0G``/``0H`` bad string).
    """
    line = line.rstrip(b"\r\n")
    if line == HANDSHAKE:
        return ScipCommand("SCIP2.0")
    body, sep, tag_b = line.partition(b";")
    if sep:
        if len(tag_b) > MAX_TAG_LEN:
            raise ScipCommandError("string longer than 16 characters", "0G")
        if not all(c == 0x20 or chr(c).isalnum() for c in tag_b) or not tag_b.isascii():
            raise ScipCommandError("string has invalid characters", "0H")
    tag = tag_b.decode("ascii") if sep else ""
    if len(body) < 2 or not body[:2].isalpha():
        raise ScipCommandError("undefined command", "0E")
    try:
        name = body[:2].decode("ascii")
    except UnicodeDecodeError:
        raise ScipCommandError("undefined command", "0E") from None
    args = body[2:]
    if name in ("MD", "MS"):
        if len(args) != 13:
            raise ScipCommandError("wrong number of parameters", "0C")
        return ScipCommand(
            name,
            start=_digits(args[0:4], "start step", "01"),
            end=_digits(args[4:8], "end step", "02"),
            cluster=_digits(args[8:10], "cluster count", "03"),
            interval=_digits(args[10:11], "scan interval", "06"),
            scans=_digits(args[11:13], "number of scans", "07"),
            tag=tag,
        )
    if name in ("GD", "GS"):
        if len(args) != 10:
            raise ScipCommandError("wrong number of parameters", "0C")
        return ScipCommand(
            name,
            start=_digits(args[0:4], "start step", "01"),
            end=_digits(args[4:8], "end step", "02"),
            cluster=_digits(args[8:10], "cluster count", "03"),
            tag=tag,
        )
    if name in SIMPLE_COMMANDS:
        if args:
            raise ScipCommandError("unexpected parameters", "0C")
        return ScipCommand(name, tag=tag)
    raise ScipCommandError(f"undefined command {name!r}", "0E")


def validate_command(cmd: ScipCommand, params: SensorParams) -> str | None:
    """The error status a sensor with ``params`` would give ``cmd``, or None if it is fine."""
    if cmd.name in SCAN_COMMANDS:
        if cmd.end > params.amax or cmd.start < params.amin:
            return "04"
        if cmd.end < cmd.start:
            return "05"
    return None


@dataclass(frozen=True)
class RejectedCommand:
    """A command line the sensor refuses; reply with ``encode_status_reply(echo, status)``."""

    echo: bytes
    status: str


class ScipCommandStream:
    """Sensor side: split the host's byte stream into commands. Never raises.

    A line ends at LF or CR. ``feed`` returns :class:`ScipCommand` objects and, for bad
    lines, :class:`RejectedCommand` objects the emulator should answer with an error
    status. ``rejected`` counts them by status; ``overflow`` counts bytes discarded when
    a line grows past ``max_line`` without a terminator.
    """

    def __init__(self, max_line: int = 256) -> None:
        self._buf = bytearray()
        self._max_line = max_line
        self.commands = 0
        self.rejected: dict[str, int] = {}
        self.overflow = 0

    def feed(self, chunk: bytes) -> list[ScipCommand | RejectedCommand]:
        out: list[ScipCommand | RejectedCommand] = []
        self._buf += chunk
        while True:
            m = _EOL.search(self._buf)
            if m is None:
                if len(self._buf) > self._max_line:
                    self.overflow += len(self._buf)
                    self._buf.clear()
                return out
            cut = m.start()
            line = bytes(self._buf[:cut])
            del self._buf[: cut + 1]
            if not line:
                continue  # the LF of a CR LF pair, or an empty line the sensor ignores
            try:
                out.append(decode_command(line))
                self.commands += 1
            except ScipCommandError as exc:
                self.rejected[exc.status] = self.rejected.get(exc.status, 0) + 1
                out.append(RejectedCommand(line, exc.status))


# ---------------------------------------------------------------------------- replies


@dataclass(frozen=True)
class StatusReply:
    """A reply with no payload: ``BM``/``QT``/``RS``, the ``MD`` acknowledgement,
    the ``SCIP2.0`` handshake, or any error. ``ok`` is the status meaning success."""

    command: str
    echo: bytes
    status: str
    tag: str = ""

    @property
    def ok(self) -> bool:
        if self.command == "SCIP2.0":
            return self.status == "0"
        # BM answers 02 when the laser is already on; that is not a failure.
        return self.status == "00" or (self.command == "BM" and self.status == "02")


@dataclass(frozen=True)
class InfoReply:
    """``VV``/``PP``/``II``: ``fields`` maps labels (``"DMAX"``) to values (``"30000"``)."""

    command: str
    echo: bytes
    status: str
    fields: dict[str, str]
    tag: str = ""


@dataclass(frozen=True)
class ScanReply:
    """One scan from ``MD``/``MS`` (status ``99``) or ``GD``/``GS`` (status ``00``).

    ``ranges_mm[i]`` belongs to steps ``start + i*cluster`` .. ``+cluster-1`` (the sensor
    reports the smallest valid range in a cluster); values below DMIN are error codes.
    ``timestamp_ms`` is the sensor's raw 24-bit millisecond counter, which wraps every
    2**24 ms (about 4.66 h): unwrap with :class:`TimestampUnwrapper`.
    ``remaining_scans`` is None for GD/GS.
    """

    command: str
    echo: bytes
    status: str
    start: int
    end: int
    cluster: int
    timestamp_ms: int
    ranges_mm: npt.NDArray[np.uint32] = field(repr=False)
    interval: int | None = None
    remaining_scans: int | None = None
    tag: str = ""


ScipMessage = StatusReply | InfoReply | ScanReply
"""Anything :func:`decode_reply` returns."""


def _status_line(line: bytes) -> str:
    if len(line) != 3:
        raise ScipFormatError(f"status line of length {len(line)}")
    if line[2] != checksum(line[:2]):
        raise ScipChecksumError("bad status checksum")
    try:
        return line[:2].decode("ascii")
    except UnicodeDecodeError:
        raise ScipFormatError("non-ASCII status") from None


def _info_line(line: bytes) -> tuple[str, str]:
    # Checksum covers "LABEL:value"; some firmware includes the ';' too, so accept both.
    if len(line) < 3 or line[-2] != 0x3B:  # ';'
        raise ScipFormatError("parameter line without ';' before its checksum")
    body = line[:-2]
    if line[-1] != checksum(body) and line[-1] != checksum(line[:-1]):
        raise ScipChecksumError("bad parameter-line checksum")
    label, sep, value = body.partition(b":")
    if not sep or not label:
        raise ScipFormatError("parameter line without 'LABEL:'")
    try:
        return label.decode("ascii"), value.decode("ascii")
    except UnicodeDecodeError:
        raise ScipFormatError("non-ASCII parameter line") from None


def _split_echo(echo: bytes) -> tuple[str, bytes, str]:
    body, sep, tag_b = echo.partition(b";")
    try:
        tag = tag_b.decode("ascii") if sep else ""
        if body == HANDSHAKE:
            return "SCIP2.0", b"", tag
        name = body[:2].decode("ascii")
    except UnicodeDecodeError:
        raise ScipFormatError("non-ASCII echo") from None
    if len(name) != 2 or not name.isalpha():
        raise ScipFormatError(f"echo does not start with a command: {echo[:8]!r}")
    return name, body[2:], tag


def decode_reply(block: bytes, *, verify: bool = True) -> ScipMessage:
    """Decode one complete reply (echo, status, payload; trailing LFs optional).

    ``verify=False`` skips the data-line checksums (never the status checksum).
    Raises :class:`ScipChecksumError` or :class:`ScipFormatError`; nothing else.
    """
    # Cut off the closing empty line: the block normally ends "...\n\n".
    end = len(block)
    while end and block[end - 1] == _LF:
        end -= 1
    if end == 0:
        raise ScipFormatError("empty reply")
    body = block[:end] + b"\n"

    i1 = body.find(b"\n")
    echo = body[:i1]
    name, args, tag = _split_echo(echo)
    i2 = body.find(b"\n", i1 + 1)
    if i2 < 0:
        raise ScipFormatError("reply without a status line")
    status_raw = body[i1 + 1 : i2]
    rest = body[i2 + 1 :]

    if name == "SCIP2.0":
        # The handshake is answered in SCIP 1.1 style: one status char, no checksum.
        # A sensor already in SCIP 2.0 answers with a normal "0E" + checksum.
        if len(status_raw) == 1:
            status = status_raw.decode("ascii", "replace")
        else:
            status = _status_line(status_raw)
        if rest:
            raise ScipFormatError("unexpected payload after handshake status")
        return StatusReply(name, echo, status, tag)

    status = _status_line(status_raw)
    scan_status = "99" if name in ("MD", "MS") else "00"
    if name in SCAN_COMMANDS and status == scan_status:
        return _decode_scan(name, echo, args, tag, status, rest, verify)
    if name in INFO_COMMANDS and status == "00":
        fields: dict[str, str] = {}
        for line in rest[:-1].split(b"\n") if rest else []:
            k, v = _info_line(line)
            fields[k] = v
        if not fields:
            raise ScipFormatError(f"{name} reply without parameter lines")
        return InfoReply(name, echo, status, fields, tag)
    if rest:
        raise ScipFormatError(f"unexpected payload after status {status!r}")
    return StatusReply(name, echo, status, tag)


def _decode_scan(
    name: str, echo: bytes, args: bytes, tag: str, status: str, rest: bytes, verify: bool
) -> ScanReply:
    width = 2 if name in ("MS", "GS") else 3
    want = 13 if name in ("MD", "MS") else 10
    if len(args) != want or not args.isdigit():
        raise ScipFormatError(f"malformed {name} echo parameters")
    start, end, cluster = int(args[0:4]), int(args[4:8]), int(args[8:10])
    interval = int(args[10:11]) if want == 13 else None
    remaining = int(args[11:13]) if want == 13 else None
    i3 = rest.find(b"\n")
    if i3 != 5:
        raise ScipFormatError("missing or malformed timestamp line")
    ts_line = rest[:5]
    if ts_line[4] != checksum(ts_line[:4]):
        raise ScipChecksumError("bad timestamp checksum")
    timestamp = decode_value(ts_line[:4])
    ranges = decode_data_lines(rest[6:], width, verify=verify)
    expected = (end - start) // max(cluster, 1) + 1 if end >= start else 0
    if ranges.size != expected:
        raise ScipFormatError(f"{name}: expected {expected} values, got {ranges.size}")
    return ScanReply(
        command=name,
        echo=echo,
        status=status,
        start=start,
        end=end,
        cluster=cluster,
        timestamp_ms=timestamp,
        ranges_mm=ranges,
        interval=interval,
        remaining_scans=remaining,
        tag=tag,
    )


# ------------------------------------------------------------------- reply encoders


def _status_bytes(status: str) -> bytes:
    s = status.encode("ascii")
    if len(s) != 2:
        raise ValueError("status must be two characters")
    return s + bytes((checksum(s),))


def encode_status_reply(echo: bytes | ScipCommand, status: str) -> bytes:
    """A payload-free reply: echo, status + checksum, empty line."""
    e = echo.echo() if isinstance(echo, ScipCommand) else echo.rstrip(b"\r\n")
    return e + b"\n" + _status_bytes(status) + b"\n\n"


def encode_handshake_reply(already_scip2: bool = False) -> bytes:
    """Reply to ``SCIP2.0``: ``0`` (switched) or, if already in SCIP 2.0, ``0E``."""
    if already_scip2:
        return encode_status_reply(HANDSHAKE, "0E")
    return HANDSHAKE + b"\n0\n\n"


def encode_info_reply(echo: bytes | ScipCommand, fields: Mapping[str, str]) -> bytes:
    """``VV``/``PP``/``II`` reply: status ``00`` and one ``LABEL:value;S`` line per field."""
    e = echo.echo() if isinstance(echo, ScipCommand) else echo.rstrip(b"\r\n")
    out = bytearray(e + b"\n" + _status_bytes("00") + b"\n")
    for label, value in fields.items():
        body = f"{label}:{value}".encode("ascii")
        out += body + b";" + bytes((checksum(body),)) + b"\n"
    out += b"\n"
    return bytes(out)


def encode_pp_reply(params: SensorParams, *, tag: str = "") -> bytes:
    """The ``PP`` reply of a sensor with ``params``."""
    return encode_info_reply(ScipCommand("PP", tag=tag), params.pp_fields())


def encode_vv_reply(
    *,
    vendor: str = "Hokuyo Automatic Co.,Ltd.",
    product: str = "UST-10LX",
    firmware: str = "sim",
    protocol: str = "SCIP 2.0",
    serial: str = "00000000",
    tag: str = "",
) -> bytes:
    """The ``VV`` reply (VEND/PROD/FIRM/PROT/SERI)."""
    fields = {"VEND": vendor, "PROD": product, "FIRM": firmware, "PROT": protocol, "SERI": serial}
    return encode_info_reply(ScipCommand("VV", tag=tag), fields)


def encode_ii_reply(
    params: SensorParams,
    *,
    laser_on: bool,
    timestamp_ms: int,
    status: str = "Sensor is working normally",
    bitrate: int = 115200,
    tag: str = "",
) -> bytes:
    """The ``II`` reply: model, laser state, motor speed, mode, bit rate, time, state."""
    fields = {
        "MODL": params.model,
        "LASR": "ON" if laser_on else "OFF",
        "SCSP": str(params.scan_rpm),
        "MESM": "Measuring by Sensitive Mode",
        "SBPS": str(bitrate),
        "TIME": encode_value(timestamp_ms % TIMESTAMP_MODULUS, 4).decode("ascii"),
        "STAT": status,
    }
    return encode_info_reply(ScipCommand("II", tag=tag), fields)


def encode_scan_reply(
    cmd: ScipCommand,
    ranges_mm: npt.ArrayLike,
    timestamp_ms: int,
    *,
    remaining: int | None = None,
) -> bytes:
    """One scan reply for ``cmd`` (MD/MS: status 99; GD/GS: status 00).

    ``ranges_mm`` are the already clustered integers, ``cmd.n_values`` of them;
    ``timestamp_ms`` is taken modulo 2**24 as the sensor does. For MD/MS,
    ``remaining`` is the number of scans still to come (0 for endless scanning).
    """
    if cmd.name not in SCAN_COMMANDS:
        raise ValueError(f"{cmd.name} does not carry scan data")
    values = np.asarray(ranges_mm, dtype=np.int64).ravel()
    if values.size != cmd.n_values:
        raise ValueError(f"{cmd.name} needs {cmd.n_values} values, got {values.size}")
    width = cmd.encoding
    values = np.clip(values, 0, (1 << (6 * width)) - 1)  # 2-char replies saturate at 4095
    if cmd.name in ("MD", "MS"):
        echo = cmd.echo(remaining=cmd.scans if remaining is None else remaining)
        status = "99"
    else:
        echo = cmd.echo()
        status = "00"
    ts = encode_value(timestamp_ms % TIMESTAMP_MODULUS, 4)
    return (
        echo
        + b"\n"
        + _status_bytes(status)
        + b"\n"
        + ts
        + bytes((checksum(ts),))
        + b"\n"
        + encode_data_lines(encode_chars(values, width))
        + b"\n"
    )


# ------------------------------------------------------------------ stream decoding


class ScipStreamDecoder:
    """Host side: turn received byte chunks into decoded replies. Never raises.

    Replies are split at the empty line that ends each of them (``b"\\n\\n"``).
    Dropped replies are counted in ``drops`` by reason: ``bad_checksum``, ``corrupt``
    (any structural error), ``overflow`` (no reply end within ``max_reply`` bytes) and
    ``internal_error`` (a decoder bug; should stay 0).
    """

    def __init__(self, *, verify: bool = True, max_reply: int = 16384) -> None:
        self._buf = bytearray()
        self._verify = verify
        self._max = max_reply
        self.decoded = 0
        self.drops: dict[str, int] = {
            "bad_checksum": 0,
            "corrupt": 0,
            "overflow": 0,
            "internal_error": 0,
        }

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())

    def reset(self) -> None:
        """Forget partial input, e.g. after a reconnect."""
        self._buf.clear()

    def feed(self, chunk: bytes) -> list[ScipMessage]:
        out: list[ScipMessage] = []
        self._buf += chunk
        while True:
            cut = self._buf.find(b"\n\n")
            if cut < 0:
                if len(self._buf) > self._max:
                    self.drops["overflow"] += 1
                    self._buf.clear()
                return out
            # Stray blank lines between replies (or chunked so that they lead a block)
            # carry nothing: skip them rather than count a corrupt reply.
            block = bytes(self._buf[: cut + 2]).lstrip(b"\n")
            del self._buf[: cut + 2]
            if not block:
                continue
            try:
                out.append(decode_reply(block, verify=self._verify))
                self.decoded += 1
            except ScipChecksumError:
                self.drops["bad_checksum"] += 1
            except ScipError:
                self.drops["corrupt"] += 1
            except Exception:  # a driver must outlive its own bugs: counted
                self.drops["internal_error"] += 1

    def feed_iter(self, chunks: Iterable[bytes]) -> list[ScipMessage]:
        out: list[ScipMessage] = []
        for c in chunks:
            out.extend(self.feed(c))
        return out


class TimestampUnwrapper:
    """Unwrap the sensor's 24-bit millisecond timestamp into a monotonic ms counter.

    A forward step is taken modulo 2**24, so a wrap is handled as long as successive
    stamps are less than 2**23 ms (about 2.3 h) apart. A backward step (clock jitter, a
    reordered reply) cannot be told from a huge forward one; it is ignored: the last
    value is returned again and ``backward_steps`` counts it. Call :meth:`reset` after an
    ``RS`` command, which restarts the sensor clock.
    """

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._value = 0
        self.wraps = 0
        self.backward_steps = 0

    def reset(self) -> None:
        self._last_raw = None
        self._value = 0
        self.wraps = 0
        self.backward_steps = 0

    def update(self, raw_ms: int) -> int:
        """Feed one raw stamp (0 .. 2**24-1); return the unwrapped stamp in ms."""
        raw = raw_ms % TIMESTAMP_MODULUS
        if self._last_raw is None:
            self._last_raw = raw
            self._value = raw
            return self._value
        delta = (raw - self._last_raw) % TIMESTAMP_MODULUS
        if delta >= TIMESTAMP_MODULUS // 2:
            self.backward_steps += 1
            return self._value
        if raw < self._last_raw:
            self.wraps += 1
        self._last_raw = raw
        self._value += delta
        return self._value


# -------------------------------------------------------------------- conversions


def step_angles(
    params: SensorParams, start: int, end: int, cluster: int = 1
) -> npt.NDArray[np.float64]:
    """Angle of each value of a scan reply, rad, laser frame (REP-103).

    A clustered value is placed at the centre of its cluster. The last cluster may be
    cut short by ``end``; it is still placed as a full cluster, as the sensor reports it.
    """
    c = max(cluster, 1)
    n = (end - start) // c + 1 if end >= start else 0
    steps = start + c * np.arange(n, dtype=np.float64) + (c - 1) / 2.0
    return (steps - params.afrt) * params.angle_increment


def ranges_to_m(
    ranges_mm: npt.ArrayLike,
    params: SensorParams,
    *,
    range_max_m: float | None = None,
) -> npt.NDArray[np.float32]:
    """Convert ranges to metres with REP-117 semantics (vectorised).

    * below DMIN (the value is an error code: no valid measurement) -> NaN
    * above ``range_max_m`` (default DMAX; e.g. the 4 m rated range) -> +inf
    * otherwise ``mm / 1000``.
    """
    r = np.asarray(ranges_mm)
    rmax_mm = params.dmax_mm if range_max_m is None else range_max_m * 1000.0
    out = r.astype(np.float32) * np.float32(0.001)
    out[r < params.dmin_mm] = np.nan
    out[r > rmax_mm] = np.inf
    return out


def meters_to_ranges_mm(ranges_m: npt.ArrayLike, params: SensorParams) -> npt.NDArray[np.int64]:
    """Simulator side: metres to the integers a sensor would send (vectorised).

    NaN becomes error code 0; +inf and anything above DMAX becomes DMAX + 1, which
    :func:`ranges_to_m` maps back to +inf; values below DMIN become error code 0.
    This is our emulation convention, not a documented Hokuyo code.
    """
    r = np.asarray(ranges_m, dtype=np.float64)
    mm = np.zeros(r.shape, dtype=np.int64)
    finite = np.isfinite(r)
    # Clip before the cast so absurd inputs cannot overflow int64.
    clipped = np.clip(r[finite], -1.0, params.dmax_mm / 1000.0 + 1.0)
    mm[finite] = np.rint(clipped * 1000.0).astype(np.int64)
    mm[np.isposinf(r) | (mm > params.dmax_mm)] = params.dmax_mm + 1
    mm[np.isnan(r) | np.isneginf(r) | (finite & (mm < params.dmin_mm))] = 0
    return mm
