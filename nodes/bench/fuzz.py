"""``fremen-nav bench fuzz``: every decoder of outside input, fed malformed inputs.

A decoder passes an input if it returns a value or raises its documented error type
(a stream decoder, which never raises, must also count no internal error); anything
else is a crash. Inputs are mutations of valid encodings (bit flips, truncations,
insertions, deletions, repeats, splices, interesting bytes) and random bytes; the config
loader gets random mappings shaped like its dataclasses and mutated YAML text; the file
readers also get files re-sealed with valid checksums around damaged contents, as a
buggy writer would leave them. Everything is drawn from one seeded generator, so a run
is repeatable. The unit tests (``tests/**/test_fuzz_*.py``) run the same targets under
hypothesis with a few hundred inputs each.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import tempfile
import time
import traceback
import types
import typing
import warnings
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers import s300, scip
from drivers.laser import ScipSession
from drivers.s300_reader import S300Session
from drivers.scitos_can import _MESSAGE_TYPES, CanDecodeError, ScitosCodec
from fremen import mapio, storage
from fremen.gate import GateConfig, MapGate
from fremen.grid import FremenGrid
from nodes.harness import Figure, report
from nodes.runtime import config, keys, messages, registry

Rng = np.random.Generator


class Crash(Exception):
    """A decoder raised something other than its documented error, or miscounted."""


@dataclass(frozen=True)
class Target:
    """One decoder under fuzzing.

    Attributes:
        name: what is fuzzed, e.g. ``scip.decode_reply``.
        allowed: the documented outcome besides a value, for the report.
        seeds: valid inputs to mutate.
        mutate: a malformed input from a seed and the generator.
        check: feeds one input; raises :class:`Crash` on an undocumented outcome.
        weight: relative number of inputs (file-based targets are slower).
    """

    name: str
    allowed: str
    seeds: Callable[[], list[Any]]
    mutate: Callable[[Any, Rng], Any]
    check: Callable[[Any], None]
    weight: float = 1.0


def _only(allowed: tuple[type[BaseException], ...], fn: Callable[..., Any], *args: Any) -> Any:
    try:
        return fn(*args)
    except allowed:
        return None
    except Exception as exc:
        raise Crash(f"{type(exc).__name__}: {exc}") from exc


# ------------------------------------------------------------------ byte mutations
_INTERESTING = (0x00, 0xFF, 0x7F, 0x80, 0x0A, 0x0D, 0x30, 0x3B, 0x3A, 0x6F, 0x01, 0xBB, 0x11)
_TOKENS = (b"\n", b"\n\n", b";", b":", b"99", b"00", b"MD", b"PP", b"\x00" * 6, b"\xff" * 4,
           b"\xbb\xbb", b"\x11\x11", b"{", b"[", b"*a", b"&a ", b"- ", b": ", b"\t", b"nan")


def mutate_bytes(data: bytes, rng: Rng, splice: bytes = b"") -> bytes:
    """One to four random edits of ``data``; sometimes random bytes instead."""
    if rng.random() < 0.03:
        return rng.bytes(int(rng.integers(0, 2 * len(data) + 16)))
    buf = bytearray(data)
    for _ in range(int(rng.integers(1, 5))):
        op = int(rng.integers(0, 9))
        n = len(buf)
        pos = int(rng.integers(0, n + 1))
        if op == 0 and n:  # flip a bit
            i = min(pos, n - 1)
            buf[i] ^= 1 << int(rng.integers(0, 8))
        elif op == 1 and n:  # an interesting byte
            buf[min(pos, n - 1)] = _INTERESTING[int(rng.integers(len(_INTERESTING)))]
        elif op == 2:  # truncate
            del buf[pos:]
        elif op == 3 and n:  # delete a slice
            del buf[pos : pos + int(rng.integers(1, 1 + max(1, n // 4)))]
        elif op == 4:  # insert random bytes
            buf[pos:pos] = rng.bytes(int(rng.integers(1, 9)))
        elif op == 5 and n:  # repeat a slice
            a = int(rng.integers(0, n))
            b = min(n, a + int(rng.integers(1, 65)))
            buf[pos:pos] = buf[a:b] * int(rng.integers(1, 4))
        elif op == 6:  # a token
            buf[pos:pos] = _TOKENS[int(rng.integers(len(_TOKENS)))]
        elif op == 7 and splice:  # splice in part of another input
            a = int(rng.integers(0, len(splice)))
            buf[pos:pos] = splice[a : a + int(rng.integers(1, 1 + len(splice) - a))]
        elif op == 8 and n >= 2:  # swap two bytes
            i, j = (int(v) for v in rng.integers(0, n, size=2))
            buf[i], buf[j] = buf[j], buf[i]
    return bytes(buf)


def _chunks(data: bytes, rng: Rng) -> list[bytes]:
    """Split a stream where a serial port or a socket might."""
    if not data:
        return [b""]
    cuts = np.sort(rng.integers(0, len(data) + 1, size=int(rng.integers(0, 6))))
    edges = [0, *cuts.tolist(), len(data)]
    return [data[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _seeded_bytes(seeds: Callable[[], list[bytes]]) -> Callable[[bytes, Rng], bytes]:
    def mutate(seed: bytes, rng: Rng) -> bytes:
        pool = seeds()
        return mutate_bytes(seed, rng, pool[int(rng.integers(len(pool)))])

    return mutate


def _stream(seeds: Callable[[], list[bytes]]) -> Callable[[bytes, Rng], list[bytes]]:
    """A stream of a few valid and mutated messages, cut into chunks."""
    def mutate(seed: bytes, rng: Rng) -> list[bytes]:
        pool = seeds()
        parts = [seed]
        for _ in range(int(rng.integers(0, 4))):
            p = pool[int(rng.integers(len(pool)))]
            parts.append(mutate_bytes(p, rng, seed) if rng.random() < 0.5 else p)
        data = b"".join(parts)
        if rng.random() < 0.5:
            data = mutate_bytes(data, rng)
        return _chunks(data, rng)

    return mutate


# ------------------------------------------------------------------ SCIP
@cache
def scip_replies() -> list[bytes]:
    p = scip.UST_10LX
    rng = np.random.default_rng(0)
    md = scip.decode_command(scip.encode_md(p.amin, p.amax, 1, 0, 0).rstrip(b"\n"))
    md3 = scip.decode_command(scip.encode_md(100, 140, 3, 0, 0).rstrip(b"\n"))
    gd = scip.decode_command(scip.encode_gd(0, 20, 1).rstrip(b"\n"))
    n = md.n_values
    return [
        scip.encode_scan_reply(md, rng.integers(0, 30000, size=n), 1234),
        scip.encode_scan_reply(md3, rng.integers(0, 30000, size=md3.n_values), 99, remaining=0),
        scip.encode_scan_reply(gd, rng.integers(0, 4000, size=gd.n_values), 2**24 - 1),
        scip.encode_pp_reply(p),
        scip.encode_pp_reply(scip.URG_04LX),
        scip.encode_vv_reply(),
        scip.encode_ii_reply(p, laser_on=True, timestamp_ms=77),
        scip.encode_status_reply(scip.encode_simple("QT"), "00"),
        scip.encode_status_reply(md.echo(), "00"),
        scip.encode_handshake_reply(),
        scip.encode_handshake_reply(already_scip2=True),
    ]


@cache
def scip_commands() -> list[bytes]:
    p = scip.UST_10LX
    return [
        scip.encode_md(p.amin, p.amax, 1, 0, 0, tag="a1"),
        scip.encode_gd(0, 1080, 2),
        scip.encode_simple("PP"),
        scip.encode_simple("BM", tag="x"),
        scip.encode_handshake(),
    ]


_NUMBERS = ("0", "1", "-5", "", "abc", "99999999999999999999", "1081", "1440", " 7", "2.5")


def _sealed_line(body: bytes) -> bytes:
    return body + bytes((scip.checksum(body),)) + b"\n"


def sealed_scip_reply(rng: Rng) -> bytes:
    """A reply with valid checksums around implausible contents: PP fields that make no
    sensor, or a scan echo that disagrees with its data."""
    if rng.random() < 0.5:
        fields = scip.UST_10LX.pp_fields()
        for key in rng.choice(list(fields), size=int(rng.integers(1, 4)), replace=False):
            fields[str(key)] = str(rng.choice(_NUMBERS))
        return scip.encode_info_reply(b"PP", fields)
    name = str(rng.choice(["MD", "MS", "GD", "GS"]))
    start, end = (int(v) for v in rng.integers(0, 1200, size=2))
    cluster = int(rng.integers(0, 100))
    echo = f"{name}{start:04d}{end:04d}{cluster:02d}".encode()
    if name in ("MD", "MS"):
        echo += f"{int(rng.integers(0, 10))}{int(rng.integers(0, 100)):02d}".encode()
    width = 2 if name in ("MS", "GS") else 3
    n = max(0, (end - start) // max(cluster, 1) + 1) if end >= start else 0
    n = max(0, n + int(rng.choice([0, 0, 0, -1, 1])))
    values = rng.integers(0, 1 << (6 * width), size=n)
    payload = scip.encode_chars(values, width)
    status = b"99" if name in ("MD", "MS") else b"00"
    return (echo + b"\n" + _sealed_line(status)
            + _sealed_line(scip.encode_value(int(rng.integers(0, 2**24)), 4))
            + scip.encode_data_lines(payload) + b"\n")


def _scip_stream_sealed(chunks_of: Callable[[bytes, Rng], list[bytes]],
                        ) -> Callable[[bytes, Rng], list[bytes]]:
    def mutate(seed: bytes, rng: Rng) -> list[bytes]:
        if rng.random() < 0.4:
            parts = [sealed_scip_reply(rng) for _ in range(int(rng.integers(1, 4)))]
            pool = scip_replies()
            parts.insert(int(rng.integers(0, len(parts) + 1)), pool[int(rng.integers(len(pool)))])
            return _chunks(b"".join(parts), rng)
        return chunks_of(seed, rng)

    return mutate


def _mutate_reply(seed: bytes, rng: Rng) -> bytes:
    if rng.random() < 0.3:
        return sealed_scip_reply(rng)
    pool = scip_replies()
    return mutate_bytes(seed, rng, pool[int(rng.integers(len(pool)))])


def _check_decode_reply(data: bytes) -> None:
    _only((scip.ScipError,), scip.decode_reply, data)


def _check_scip_stream(chunks: list[bytes]) -> None:
    dec = scip.ScipStreamDecoder()
    _only((), lambda: [dec.feed(c) for c in chunks])
    if dec.drops["internal_error"]:
        raise Crash("ScipStreamDecoder counted an internal error")


def _check_command_stream(chunks: list[bytes]) -> None:
    s = scip.ScipCommandStream()
    _only((), lambda: [s.feed(c) for c in chunks])


def _check_scip_session(chunks: list[bytes]) -> None:
    s = ScipSession()
    s.start()
    _only((), lambda: [s.feed(c) for c in chunks])
    if s.decoder.drops["internal_error"]:
        raise Crash("ScipSession's decoder counted an internal error")


# ------------------------------------------------------------------ S300
@cache
def s300_telegrams() -> list[bytes]:
    rng = np.random.default_rng(1)
    n = s300.N_POINTS
    return [
        s300.encode_telegram(rng.integers(0, 3000, size=n), scan_number=7),
        s300.encode_telegram(rng.integers(0, 8191, size=n), protocol_version=s300.VERSION_1_02,
                             protective=rng.random(n) < 0.1, scan_number=2**32 - 1),
        s300.encode_telegram(np.zeros(n), status=1, telegram_number=65535),
        s300.encode_telegram(rng.integers(0, 100, size=12)),
        s300.encode_telegram(rng.integers(0, 100, size=n), block_id=s300.BLOCK_IO),
    ]


def sealed_telegram(seed: bytes, rng: Rng) -> bytes:
    """A telegram with damaged contents and a CRC made to match them."""
    body = bytearray(mutate_bytes(seed[:-2], rng))
    if len(body) >= s300.HEADER_SIZE and rng.random() < 0.7:
        body[:6] = s300.SYNC
        body[8] = 0xFF
    return bytes(body) + s300.crc16_ccitt(bytes(body[4:])).to_bytes(2, "little")


def _mutate_telegram(seed: bytes, rng: Rng) -> bytes:
    if rng.random() < 0.4:
        return sealed_telegram(seed, rng)
    pool = s300_telegrams()
    return mutate_bytes(seed, rng, pool[int(rng.integers(len(pool)))])


def _s300_stream(seed: bytes, rng: Rng) -> list[bytes]:
    pool = s300_telegrams()
    parts = [seed if rng.random() < 0.5 else sealed_telegram(seed, rng)]
    for _ in range(int(rng.integers(0, 4))):
        p = pool[int(rng.integers(len(pool)))]
        r = rng.random()
        parts.append(p if r < 0.4 else sealed_telegram(p, rng) if r < 0.7 else
                     mutate_bytes(p, rng, seed))
    return _chunks(b"".join(parts), rng)


def _check_decode_telegram(data: bytes) -> None:
    _only((s300.S300Error,), s300.decode_telegram, data)


def _check_s300_session(chunks: list[bytes]) -> None:
    s = S300Session()
    s.start()
    _only((), lambda: [s.feed(c) for c in chunks])
    if s.drops["internal_error"]:
        raise Crash("S300StreamParser counted an internal error")


# ------------------------------------------------------------------ CAN
@cache
def can_codec() -> ScitosCodec:
    return ScitosCodec()


@cache
def can_frames() -> list[tuple[int, bytes]]:
    codec = can_codec()
    out = []
    for cls in _MESSAGE_TYPES:
        hints = typing.get_type_hints(cls)
        for fill in (0, 1):
            kwargs = {f.name: hints[f.name](fill) for f in dataclasses.fields(cls)}
            out.append(codec.encode(cls(**kwargs)))
    return out


def _mutate_frame(seed: tuple[int, bytes], rng: Rng) -> tuple[int, bytes]:
    fid, data = seed
    r = rng.random()
    if r < 0.15:
        fid = int(rng.integers(0, 1 << 29))
    elif r < 0.3:
        fid = can_frames()[int(rng.integers(len(can_frames())))][0]
    data = mutate_bytes(data, rng) if rng.random() < 0.8 else rng.bytes(len(data))
    return fid, data[:64]


def _check_can(frame: tuple[int, bytes]) -> None:
    codec = can_codec()
    out = _only((CanDecodeError,), codec.decode, *frame)
    if out is not None:
        for f in dataclasses.fields(out):
            v = getattr(out, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise Crash(f"decoded a non-finite {type(out).__name__}.{f.name}")
    before = codec.dropped + codec.decoded
    _only((), codec.decode_or_drop, *frame)
    if codec.dropped + codec.decoded != before + 1:
        raise Crash("decode_or_drop neither decoded nor counted a drop")


# ------------------------------------------------------------------ CDR messages
_DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}


def random_message(typename: str, rng: Rng, depth: int = 0) -> Any:
    """A message of ``typename`` with random field values (NaN and huge ones included)."""
    store = messages.typestore()
    _, fields = store.fielddefs[typename]
    kwargs = {name: _random_field(desc, rng, depth) for name, desc in fields}
    return store.types[typename](**kwargs)


def _random_scalar(name: str, rng: Rng) -> Any:
    if name == "string":
        return "".join(chr(int(c)) for c in rng.integers(32, 127, size=int(rng.integers(0, 12))))
    if name == "bool":
        return bool(rng.integers(2))
    dt = np.dtype(_DTYPES[name])
    if dt.kind == "f":
        big = 1e300 if dt.itemsize == 8 else 1e38
        pool = (0.0, 1.5, -2.0, np.nan, np.inf, -np.inf, big, float(rng.normal()))
        return float(pool[int(rng.integers(len(pool)))])
    info = np.iinfo(dt.type)  # type: ignore[type-var]
    return int(rng.integers(int(info.min), int(info.max), endpoint=True))


def _random_field(desc: Any, rng: Rng, depth: int) -> Any:
    kind, rest = desc
    kind = int(kind)
    if kind == 1:  # a base type
        return _random_scalar(rest[0], rng)
    if kind == 2:  # a nested message
        return random_message(rest, rng, depth + 1)
    sub, size = rest
    if kind == 4:  # a sequence
        size = int(rng.integers(0, 5 if depth else 40))
    if int(sub[0]) == 1 and sub[1][0] in _DTYPES and sub[1][0] != "string":
        dt = np.dtype(_DTYPES[sub[1][0]])
        return np.array([_random_scalar(sub[1][0], rng) for _ in range(size)], dtype=dt)
    return [_random_field(sub, rng, depth + 1) for _ in range(size)]


def message_types() -> list[str]:
    types = {t.msgtype for t in keys.TOPICS}
    for s in keys.SERVICES:
        types.update(t for t in (s.request_type, s.reply_type) if t)
    return sorted(types)


@cache
def cdr_seeds(typename: str) -> list[bytes]:
    rng = np.random.default_rng(zlib.crc32(typename.encode()))
    return [messages.encode(random_message(typename, rng), typename) for _ in range(4)]


def _check_cdr(typename: str) -> Callable[[bytes], None]:
    def check(data: bytes) -> None:
        msg = _only((messages.MessageError,), messages.decode, data, typename)
        if msg is not None and typename == "nav_msgs/msg/OccupancyGrid":
            _only((messages.MessageError,), messages.grid_of, msg)

    return check


# ------------------------------------------------------------------ config
_JUNK: tuple[Any, ...] = (
    None, True, False, 0, -1, 1, 2**63, 10**400, -(10**400), 0.5, -0.0, 1e308, math.nan,
    math.inf, -math.inf, 5e-324, "", "x", "∞", "a" * 300, [], [1], [1, 2, 3], [[1, 2], [3]],
    {}, {"x": 1}, {"enabled": "yes"}, ["tcp/127.0.0.1:1"], "tcp/[::1]:7447", "/", "a/b",
)


def _value_for(tp: Any, rng: Rng, depth: int) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if depth > 6:
        return None
    if origin in (typing.Union, types.UnionType):
        return _value_for(args[int(rng.integers(len(args)))], rng, depth + 1)
    if origin is typing.Literal:
        return args[int(rng.integers(len(args)))]
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return list(tp)[int(rng.integers(len(tp)))].value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return random_mapping(tp, rng, depth + 1)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return [_value_for(args[0], rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
        return [_value_for(a, rng, depth + 1) for a in args]
    if tp is bool:
        return bool(rng.integers(2))
    if tp is int:
        return int(rng.integers(-3, 100))
    if tp is float:
        return float(rng.choice([0.0, 0.05, 1.0, 2.5, 30.0, -1.0]))
    if tp in (str, Path):
        return str(rng.choice(["map", "robot", "a.yaml", "tcp/127.0.0.1:7447", ""]))
    return {}


def random_mapping(cls: type, rng: Rng, depth: int = 0) -> dict[str, Any]:
    """A mapping with some of ``cls``'s fields, with values of the declared types."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if f.init and f.name != "source" and rng.random() < 0.5:
            out[f.name] = _value_for(hints[f.name], rng, depth)
    return out


def _mutate_tree(tree: Any, rng: Rng) -> Any:
    """Replace, drop or add one node somewhere in a nest of dicts and lists."""
    junk = _JUNK[int(rng.integers(len(_JUNK)))]
    if isinstance(tree, dict) and tree and rng.random() < 0.7:
        key = list(tree)[int(rng.integers(len(tree)))]
        out = dict(tree)
        r = rng.random()
        if r < 0.2:
            del out[key]
        elif r < 0.5:
            out[key] = junk
        else:
            out[key] = _mutate_tree(out[key], rng)
        return out
    if isinstance(tree, list) and tree and rng.random() < 0.7:
        out_l = list(tree)
        i = int(rng.integers(len(out_l)))
        out_l[i] = _mutate_tree(out_l[i], rng) if rng.random() < 0.5 else junk
        return out_l
    if isinstance(tree, dict):
        names: tuple[Any, ...] = ("extra", "nodes", "enabled", "zenoh", "command", "mode", 7)
        return {**tree, names[int(rng.integers(len(names)))]: junk}
    return junk


def config_classes() -> list[type]:
    out: list[type] = [config.StackConfig]
    for spec in registry.NODES.values():
        if spec.config_class:
            module = __import__(spec.module, fromlist=[spec.config_class])
            out.append(getattr(module, spec.config_class))
    return out


def _config_seeds(cls: type) -> Callable[[], list[Any]]:
    @cache
    def seeds() -> list[Any]:
        rng = np.random.default_rng(3)
        return [random_mapping(cls, rng) for _ in range(8)]

    return seeds


def _mutate_mapping(seed: Any, rng: Rng) -> Any:
    out = seed
    for _ in range(int(rng.integers(1, 4))):
        out = _mutate_tree(out, rng)
    return out


def _check_from_mapping(cls: type) -> Callable[[Any], None]:
    def check(data: Any) -> None:
        if not isinstance(data, dict):
            data = {"x": data}
        _only((config.ConfigError,), config.from_mapping, cls, data, "fuzz.yaml")

    return check


@cache
def stack_texts() -> list[bytes]:
    rng = np.random.default_rng(4)
    docs = []
    for cls, name in zip(config_classes()[1:], registry.NODES, strict=False):
        doc = {"namespace": "r", "zenoh": {"router_listen": ["tcp/127.0.0.1:7447"]},
               "nodes": {name: {"enabled": True, **random_mapping(cls, rng)}}}
        docs.append(yaml.safe_dump(doc).encode())
    docs.append(b"a: &x [*x, *x]\nnodes: {map_server: &y {grid_path: *y}}\n")
    return docs


def _check_load_stack(text: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "stack.yaml"
        path.write_bytes(text)

        def load() -> None:
            stack = config.load_stack(path)
            for name in stack.nodes:
                if name in registry.NODES:
                    registry.validate_node_config(stack, name)

        _only((config.ConfigError,), load)


# ------------------------------------------------------------------ map files
@cache
def grid_files() -> list[bytes]:
    rng = np.random.default_rng(5)
    g = FremenGrid((5, 6), 0.05, origin=(1.0, -2.0, 0.5))
    base = rng.choice([0, 100], size=30).astype(np.int8)
    out = []
    for i in range(6):
        m = base.copy()
        m[rng.random(30) < 0.25] = -1
        m[:4] = rng.choice([0, 100, -1], size=4)
        g.integrate(m, 1.7e9 + 3600.0 * i)
        if i in (0, 5):
            out.append(g.to_bytes())
    return out


def _mutate_sealed(kind: str) -> Callable[[bytes, Rng], bytes]:
    """Byte damage (caught by the checksums), or damaged contents sealed with valid
    checksums, as a buggy writer would leave them."""
    def mutate(seed: bytes, rng: Rng) -> bytes:
        if rng.random() < 0.4:
            return mutate_bytes(seed, rng)
        version, meta, arrays = storage.unpack(seed, kind, (1, 2, 3))
        for _ in range(int(rng.integers(1, 4))):
            if rng.random() < 0.3 or not arrays:
                # Through JSON as a writer would: its keys are strings.
                meta = json.loads(json.dumps(_mutate_tree(meta, rng)))
                continue
            name = list(arrays)[int(rng.integers(len(arrays)))]
            a = arrays[name]
            r = rng.random()
            if r < 0.4 and a.size:
                raw = bytearray(a.tobytes())
                raw = bytearray(mutate_bytes(bytes(raw), rng)[: len(raw)].ljust(len(raw), b"\0"))
                a = np.frombuffer(bytes(raw), dtype=a.dtype).reshape(a.shape)
            elif r < 0.6:
                a = a[: int(rng.integers(0, a.shape[0] + 1))] if a.ndim else a
            elif r < 0.75:
                with np.errstate(all="ignore"):
                    a = np.real(a).astype(rng.choice(["int8", "float32", "int64", "uint16"]))
            elif r < 0.85:
                del arrays[name]
                continue
            else:
                a = np.concatenate([a.reshape(-1), a.reshape(-1)]) if a.size else np.zeros(3)
            arrays[name] = a
        return storage.pack(kind, version, meta if isinstance(meta, dict) else {}, arrays)

    return mutate


def _check_grid_file(data: bytes) -> None:
    g = _only((storage.StorageError,), FremenGrid.from_bytes, data, "fuzz.fremen")
    if g is not None:
        # What loads must work: predict probabilities with every model (NaN exactly for
        # the cells never observed), and take another map.
        for model in ("fremen", "averaged", "static"):
            with np.errstate(over="raise", invalid="raise", divide="raise"):
                p = _only((), g.predict, 1.8e9, None, model)
            known = ~np.isnan(p)
            if np.any((p[known] < 0) | (p[known] > 1)):
                raise Crash(f"a loaded grid predicts values outside [0, 1] ({model})")
            if model != "static" and np.count_nonzero(known) != g.info().cells_observed:
                raise Crash(f"a loaded grid predicts NaN for observed cells ({model})")
        _only((), g.spectrum, np.arange(g.shape[0] * g.shape[1]))
        _only((ValueError,), g.integrate, np.zeros(g.shape, np.int8), 1.9e9)


@cache
def hypothesis_files() -> list[bytes]:
    with tempfile.TemporaryDirectory() as tmp:
        g = FremenGrid((10, 12), 0.05)
        gate = MapGate(g, GateConfig(min_observed_cells=10), hypothesis_dir=tmp)
        walls = np.zeros((10, 12), np.int8)
        walls[:, ::4] = 100
        gate.submit(walls, 1.7e9)
        gate.submit(np.roll(walls, 3, axis=1), 1.7e9 + 60)
        return [p.read_bytes() for p in sorted((Path(tmp) / "pending").iterdir())]


def _check_hypothesis_file(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.map"
        path.write_bytes(data)
        _only((storage.StorageError,), MapGate(FremenGrid((10, 12), 0.05))._read, path)


@cache
def map_files() -> list[tuple[bytes, bytes]]:
    rng = np.random.default_rng(6)
    out = []
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", mapio.MapLossWarning)
        for mode in mapio.MODES:
            values = [-1, 0, 100, 37] if mode == "scale" else [-1, 0, 100]
            cells = rng.choice(values, size=(7, 9)).astype(np.int8)
            meta = mapio.MapMeta(0.05, (1.0, -2.0, 0.3), mode=mode)
            yaml_path = Path(tmp) / f"{mode}.yaml"
            mapio.save_map_yaml(cells, meta, yaml_path, mode=mode,
                                image_format="png" if mode == "scale" else "pgm")
            doc = yaml.safe_load(yaml_path.read_text())
            image = (Path(tmp) / doc["image"]).read_bytes()
            doc["image"] = "map.img"
            out.append((yaml.safe_dump(doc).encode(), image))
    return out


_YAML_OODITIES = (b"\n? [a, b]\n: 1\n", b"\nx: " + b"[" * 3000 + b"\n", b"\nx: &a [*a]\n",
                  b"\n" + b"- " * 500 + b"1\n", b"\n!!python/object:os.system x: 1\n")


def mutate_yaml(text: bytes, rng: Rng) -> bytes:
    """Edits of the parsed document (values of any type, huge numbers, extra keys), of
    the text, or oddities appended: complex keys, deep nesting, self-reference, tags."""
    r = rng.random()
    if r < 0.4:
        try:
            doc = yaml.safe_load(text)
            return yaml.safe_dump(_mutate_mapping(doc, rng), allow_unicode=True).encode()
        except (yaml.YAMLError, RecursionError, ValueError):
            pass
    if r < 0.55:
        return text + _YAML_OODITIES[int(rng.integers(len(_YAML_OODITIES)))]
    return mutate_bytes(text, rng)


def _mutate_map_files(seed: tuple[bytes, bytes], rng: Rng) -> tuple[bytes, bytes]:
    text, image = seed
    r = rng.random()
    if r < 0.45:
        return mutate_yaml(text, rng), image
    if r < 0.9:
        return text, mutate_bytes(image, rng)
    return mutate_yaml(text, rng), mutate_bytes(image, rng)


def _check_map_files(files: tuple[bytes, bytes]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "map.yaml").write_bytes(files[0])
        (Path(tmp) / "map.img").write_bytes(files[1])
        _only((mapio.MapFormatError,), mapio.load_map_yaml, Path(tmp) / "map.yaml")


# ------------------------------------------------------------------ the targets
def targets() -> list[Target]:
    out = [
        Target("scip.decode_reply", "ScipError", scip_replies, _mutate_reply,
               _check_decode_reply),
        Target("scip.ScipStreamDecoder", "never raises", scip_replies,
               _scip_stream_sealed(_stream(scip_replies)), _check_scip_stream),
        Target("scip.ScipCommandStream", "never raises", scip_commands,
               _stream(scip_commands), _check_command_stream),
        Target("laser.ScipSession", "never raises", scip_replies,
               _scip_stream_sealed(_stream(scip_replies)), _check_scip_session),
        Target("s300.decode_telegram", "S300Error", s300_telegrams, _mutate_telegram,
               _check_decode_telegram),
        Target("s300_reader.S300Session", "never raises", s300_telegrams, _s300_stream,
               _check_s300_session),
        Target("scitos_can.ScitosCodec.decode", "CanDecodeError", can_frames, _mutate_frame,
               _check_can),
    ]
    for t in message_types():
        seeds = _cdr_seed_fn(t)
        out.append(Target(f"messages.decode {t}", "MessageError", seeds, _seeded_bytes(seeds),
                          _check_cdr(t), weight=0.3))
    for cls in config_classes():
        out.append(Target(f"config.from_mapping {cls.__name__}", "ConfigError",
                          _config_seeds(cls), _mutate_mapping, _check_from_mapping(cls),
                          weight=0.3))
    out += [
        Target("config.load_stack", "ConfigError", stack_texts, mutate_yaml,
               _check_load_stack, weight=0.1),
        Target("FremenGrid.from_bytes", "StorageError", grid_files,
               _mutate_sealed(FremenGrid.FORMAT_KIND), _check_grid_file, weight=0.3),
        Target("MapGate hypothesis file", "StorageError", hypothesis_files,
               _mutate_sealed(MapGate.KIND), _check_hypothesis_file, weight=0.3),
        Target("mapio.load_map_yaml", "MapFormatError", map_files, _mutate_map_files,
               _check_map_files, weight=0.1),
    ]
    return out


def _cdr_seed_fn(typename: str) -> Callable[[], list[bytes]]:
    return lambda: cdr_seeds(typename)


@dataclass
class Outcome:
    tried: int = 0
    crashes: int = 0
    kinds: dict[str, str] = dataclasses.field(default_factory=dict)
    seconds: float = 0.0


def signature(crash: Crash) -> str:
    """Where a crash came from: the exception type and the innermost project frame."""
    cause = crash.__cause__
    frames = traceback.extract_tb(cause.__traceback__) if cause is not None else []
    ours = [f for f in frames if "/fremen/" in f.filename or "/drivers/" in f.filename
            or "/nodes/" in f.filename and "bench/fuzz" not in f.filename]
    where = f"{Path(ours[-1].filename).name}:{ours[-1].lineno}" if ours else "?"
    return f"{str(crash).split(':')[0]} at {where}"


def inputs(target: Target, n: int, rng: Rng) -> Iterator[Any]:
    seeds = target.seeds()
    for _ in range(n):
        yield target.mutate(seeds[int(rng.integers(len(seeds)))], rng)


def fuzz(target: Target, n: int, seed: int = 0) -> Outcome:
    rng = np.random.default_rng([seed, zlib.crc32(target.name.encode())])
    out = Outcome()
    start = time.perf_counter()
    for x in inputs(target, n, rng):
        out.tried += 1
        try:
            target.check(x)
        except Crash as crash:
            out.crashes += 1
            out.kinds.setdefault(signature(crash), f"{crash} <- {x!r:.160}")
    out.seconds = time.perf_counter() - start
    return out


def bench_fuzz(quick: bool = False, per_target: int | None = None) -> tuple[list[Figure], str]:
    n = per_target or (150 if quick else 20000)
    figures, notes = [], []
    total_tried = total_crashes = 0
    for t in targets():
        o = fuzz(t, max(1, int(n * t.weight)))
        total_tried += o.tried
        total_crashes += o.crashes
        figures.append(Figure(f"{t.name}: inputs", o.tried, "inputs", "-"))
        figures.append(Figure(f"{t.name}: crashes (allowed: {t.allowed})", o.crashes, "crashes",
                              "<= 0"))
        notes += [f"  {t.name}: {k}\n      {v}" for k, v in o.kinds.items()]
    figures.append(Figure("all targets: inputs", total_tried, "inputs", "-"))
    figures.append(Figure("all targets: crashes", total_crashes, "crashes", "<= 0"))
    return figures, "\n".join(notes)


def main(json_path: str | None, quick: bool = False) -> int:
    figures, notes = bench_fuzz(quick)
    code = report(f"fremen-nav bench fuzz{' (quick)' if quick else ''}", "fuzz", figures, json_path)
    if notes:
        print("crashes, by where they came from:\n" + notes)
    return code
