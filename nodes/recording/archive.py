"""The raw form of a session in an ``.rrd``: every message's key, encoding and bytes.

The recorder, ``fremen-nav import rosbag`` and ``fremen-nav import carmen`` all write
this form, and ``fremen-nav replay`` reads it, so that a session is put back on Zenoh
byte for byte. Next to it the recorder logs decoded views (:mod:`nodes.recording.views`);
this module only handles the raw part.

Layout in the recording:

* ``/raw`` (static): ``raw:format`` (:data:`FORMAT`), ``raw:namespace``, ``raw:timeline``
  (the session timeline's name) and ``raw:source`` (who wrote it).
* ``/raw/<key>`` for each Zenoh key, e.g. ``/raw/robot/scan``: static ``raw:key``; one row
  per message with ``raw:payload`` (a Blob: the sample's payload bytes) and
  ``raw:encoding`` (the sample's Zenoh encoding, e.g.
  ``application/cdr;sensor_msgs/msg/LaserScan``), on the timelines

  - ``recv`` (sequence): the order the messages were received in, over all keys;
  - the session timeline, ``sim_time`` or ``robot_time`` (timestamp): the session's clock
    when the message arrived (the latest ``{ns}/clock`` in simulation, the recorder's
    wall clock on a robot, a bag's record time for an import). A replay times messages
    by it. A message that arrived before the first clock sample has none.
  - ``recv_time`` (timestamp): the recorder's wall clock at arrival (absent for imports).

Rows are written in columns, one chunk per key and flush, which costs some 10 µs a
message rather than the ~150 µs of one ``log`` call each.
"""

from __future__ import annotations

import os
import warnings
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

FORMAT = "fremen-nav/raw/1"
RAW_ROOT = "raw"
RECV = "recv"
RECV_TIME = "recv_time"
SIM_TIME = "sim_time"
ROBOT_TIME = "robot_time"
APPLICATION_ID = "fremen-nav"

_PAYLOAD = rr.ComponentDescriptor("raw:payload", component_type="rerun.components.Blob")
_ENCODING = rr.ComponentDescriptor("raw:encoding", component_type="rerun.components.Text")


class ArchiveError(ValueError):
    """A file is not a readable fremen-nav session; the message names the file."""


@dataclass(frozen=True)
class RawMessage:
    """One message as it travelled: its key, encoding and payload bytes.

    Attributes:
        seq: the order of arrival over all keys (0, 1, ...).
        t_s: the session clock at arrival (Unix seconds), or None before the first clock.
        recv_wall_s: the recorder's wall clock at arrival, None for imports.
    """

    seq: int
    key: str
    encoding: str
    payload: bytes
    t_s: float | None = None
    recv_wall_s: float | None = None


def raw_entity(key: str) -> str:
    return f"{RAW_ROOT}/{key}"


def _ns(t: float | None) -> int:
    return int(round(float(t) * 1e9)) if t is not None else 0


class ArchiveWriter:
    """Buffers raw messages and writes them to a recording in columns.

    Not thread-safe: one thread adds and flushes (the recorder's worker).
    """

    def __init__(self, rec: rr.RecordingStream, namespace: str, timeline: str, source: str) -> None:
        if timeline not in (SIM_TIME, ROBOT_TIME):
            raise ValueError(f"timeline must be {SIM_TIME} or {ROBOT_TIME}, got {timeline!r}")
        self.rec = rec
        self.timeline = timeline
        self._pending: dict[str, list[RawMessage]] = defaultdict(list)
        self._known: set[str] = set()
        self.written = 0
        meta = rr.AnyValues()
        for k, v in (("format", FORMAT), ("namespace", namespace), ("timeline", timeline),
                     ("source", source)):
            meta.with_component_from_data(f"raw:{k}", v)
        rec.log(RAW_ROOT, meta, static=True)
        # Columns bypass the batcher that holds logged rows; flushing puts the metadata
        # first in the file, so that a truncated file still says what it is.
        rec.flush()

    def add(self, msg: RawMessage) -> None:
        self._pending[msg.key].append(msg)

    def add_all(self, msgs: Iterable[RawMessage]) -> None:
        for m in msgs:
            self.add(m)

    def pending(self) -> int:
        return sum(len(v) for v in self._pending.values())

    def flush(self) -> int:
        """Write what is buffered; returns the number of messages written."""
        n = 0
        new = [k for k, rows in self._pending.items() if rows and k not in self._known]
        for key in new:
            self.rec.log(raw_entity(key), rr.AnyValues().with_component_from_data("raw:key", key),
                         static=True)
            self._known.add(key)
        if new:
            self.rec.flush()
        for key, rows in self._pending.items():
            if not rows:
                continue
            self._send(raw_entity(key), rows)
            n += len(rows)
        self._pending.clear()
        self.written += n
        return n

    def _send(self, entity: str, rows: list[RawMessage]) -> None:
        # Rows before the first clock have no session time; they go in a chunk of their own
        # without that timeline, so that they are not placed at 1970.
        timed = [r for r in rows if r.t_s is not None]
        untimed = [r for r in rows if r.t_s is None]
        for part, with_t in ((timed, True), (untimed, False)):
            if not part:
                continue
            indexes = [rr.TimeColumn(RECV, sequence=np.array([r.seq for r in part], np.int64))]
            if with_t:
                indexes.append(rr.TimeColumn(self.timeline, timestamp=np.array(
                    [_ns(r.t_s) for r in part], np.int64).astype("datetime64[ns]")))
            walls = [r.recv_wall_s for r in part]
            if all(w is not None for w in walls):
                indexes.append(rr.TimeColumn(RECV_TIME, timestamp=np.array(
                    [_ns(w) for w in walls], np.int64).astype("datetime64[ns]")))
            columns = [
                rr.ComponentColumn(_PAYLOAD, rr.components.BlobBatch([r.payload for r in part])),
                rr.ComponentColumn(_ENCODING, rr.components.TextBatch([r.encoding for r in part])),
            ]
            self.rec.send_columns(entity, indexes=indexes, columns=columns)


def new_recording(recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream of the application ``fremen-nav`` (sinks are the caller's)."""
    return rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)


def partial_path(path: str | os.PathLike[str]) -> Path:
    """Where a recording is written until it is complete: ``FILE.rrd.part`` beside it."""
    p = Path(path)
    return p.with_name(p.name + ".part")


def finish(rec: rr.RecordingStream, path: str | os.PathLike[str]) -> None:
    """Flush and close ``rec`` (which was saving to :func:`partial_path`) and move the
    complete file into place, so that ``path`` never names a half-written recording."""
    rec.flush()
    rec.disconnect()
    os.replace(partial_path(path), path)


def write_archive(path: str | os.PathLike[str], msgs: Sequence[RawMessage], *, namespace: str,
                  timeline: str, source: str, blueprint: Any = None) -> int:
    """Write ``msgs`` (raw form only) as a complete ``.rrd`` at ``path``, atomically."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = new_recording()
    rec.save(partial_path(out), default_blueprint=blueprint)
    w = ArchiveWriter(rec, namespace, timeline, source)
    for i in range(0, len(msgs), 512):
        w.add_all(msgs[i:i + 512])
        w.flush()
    finish(rec, out)
    return w.written


# ---------------------------------------------------------------------- reading
@dataclass
class Archive:
    """A session's raw messages, in the order they were received."""

    path: str
    namespace: str
    timeline: str
    source: str
    messages: list[RawMessage] = field(default_factory=list)
    truncated: bool = False

    def keys(self) -> list[str]:
        return sorted({m.key for m in self.messages})


def _column(rb: pa.RecordBatch, name: str) -> pa.Array | None:
    i = rb.schema.get_field_index(name)
    return rb.column(i) if i >= 0 else None


def _first_text(rb: pa.RecordBatch, name: str) -> str | None:
    col = _column(rb, name)
    if col is None or len(col) == 0:
        return None
    vals = col[len(col) - 1].values
    return str(vals[0]) if len(vals) else None


def _times_ns(col: pa.Array | None, n: int) -> list[int | None]:
    if col is None:
        return [None] * n
    out: list[int | None] = []
    for v in col.cast(pa.int64()).to_pylist():
        out.append(int(v) if v is not None else None)
    return out


def read_archive(path: str | os.PathLike[str], keys: Sequence[str] | None = None,
                 allow_truncated: bool = False) -> Archive:
    """Read the raw messages of an ``.rrd`` written in this form.

    Args:
        keys: keep only these Zenoh keys (None: all).
        allow_truncated: read a recording whose writer did not finish (no footer) up to
            its last complete chunk, rather than refusing it.

    Raises:
        ArchiveError: the file is missing, not an ``.rrd``, truncated (unless allowed), or
            an ``.rrd`` that holds no fremen-nav session; the message names the file.
    """
    p = Path(path)
    if not p.exists():
        raise ArchiveError(f"{p}: no such file")
    if p.is_dir():
        raise ArchiveError(f"{p}: is a directory, not an .rrd file")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = rr.chunk.RrdReader(p)
            stores = reader.recordings()
        except (RuntimeError, ValueError, OSError) as exc:
            raise ArchiveError(f"{p}: not a readable rerun recording ({_reason(exc)})") from None
        truncated = any("no footer" in str(w.message) for w in caught)
    if truncated and not allow_truncated:
        raise ArchiveError(f"{p}: truncated (no footer: its writer did not finish); "
                           "pass --allow-truncated to use the messages before the cut")
    if not stores:
        raise ArchiveError(f"{p}: a rerun file without a recording (a blueprint only?)")
    wanted = set(keys) if keys is not None else None
    for store in stores:
        archive = _read_store(p, reader, store, wanted, truncated)
        if archive is not None:
            return archive
    raise ArchiveError(f"{p}: a rerun recording, but not a fremen-nav session (no /raw "
                       "messages); record with the recorder or convert with `fremen-nav import`")


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text.split(": ", 1)[1] if text.startswith("Failed to read RRD file at") else text


def _first_of_rows(col: pa.Array) -> list[Any]:
    """The first value of each row of a list column (None for an empty or null row)."""
    offsets = col.offsets.to_numpy()
    values = col.values.to_pylist()
    valid = col.is_valid().to_pylist()
    return [values[offsets[i]] if valid[i] and offsets[i + 1] > offsets[i] else None
            for i in range(len(col))]


def _blobs(col: pa.Array) -> list[bytes | None]:
    """Each row's first Blob (list<list<u8>>) as bytes, without a Python int per byte."""
    rows = col.offsets.to_numpy()
    inner = col.values
    inner_off = inner.offsets.to_numpy()
    data = inner.values.to_numpy(zero_copy_only=False)
    valid = col.is_valid().to_pylist()
    out: list[bytes | None] = []
    for i in range(len(col)):
        if not valid[i] or rows[i + 1] <= rows[i]:
            out.append(None)
            continue
        j = rows[i]
        out.append(data[inner_off[j]:inner_off[j + 1]].tobytes())
    return out


def _read_store(p: Path, reader: Any, store: Any, wanted: set[str] | None,
                truncated: bool) -> Archive | None:
    meta: dict[str, str] = {}
    entity_key: dict[str, str] = {}
    rows: list[RawMessage] = []
    timeline_names = (SIM_TIME, ROBOT_TIME)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            chunks = list(reader.stream(store=store))
        except (RuntimeError, ValueError, OSError) as exc:
            raise ArchiveError(f"{p}: unreadable chunk ({_reason(exc)})") from None
    for ch in chunks:
        entity = ch.entity_path
        if entity == f"/{RAW_ROOT}":
            rb = ch.to_record_batch()
            for k in ("format", "namespace", "timeline", "source"):
                v = _first_text(rb, f"raw:{k}")
                if v is not None:
                    meta[k] = v
            continue
        if not entity.startswith(f"/{RAW_ROOT}/"):
            continue
        rb = ch.to_record_batch()
        key = _first_text(rb, "raw:key")
        if key is not None:
            entity_key[entity] = key
        payload = _column(rb, "raw:payload")
        if payload is None or ch.is_static:
            continue
        enc = _column(rb, "raw:encoding")
        seq = _column(rb, RECV)
        if seq is None or enc is None:
            raise ArchiveError(f"{p}: {entity} has payloads without a recv order or encoding")
        key = entity_key.get(entity, entity[len(RAW_ROOT) + 2:])
        if wanted is not None and key not in wanted:
            continue
        n = len(payload)
        t_col = next((c for c in (_column(rb, t) for t in timeline_names) if c is not None), None)
        t_ns = _times_ns(t_col, n)
        wall_ns = _times_ns(_column(rb, RECV_TIME), n)
        seqs = seq.to_pylist()
        encs = _first_of_rows(enc)
        blobs = _blobs(payload)
        for i in range(n):
            if blobs[i] is None or encs[i] is None or seqs[i] is None:
                continue
            tn, wn = t_ns[i], wall_ns[i]
            rows.append(RawMessage(int(seqs[i]), key, str(encs[i]), blobs[i] or b"",
                                   tn * 1e-9 if tn is not None else None,
                                   wn * 1e-9 if wn is not None else None))
    if meta.get("format") is None:
        return None
    if meta["format"] != FORMAT:
        raise ArchiveError(f"{p}: raw form {meta['format']!r}, this version reads {FORMAT!r}")
    rows.sort(key=lambda m: m.seq)
    return Archive(str(p), meta.get("namespace", ""), meta.get("timeline", SIM_TIME),
                   meta.get("source", ""), rows, truncated)
