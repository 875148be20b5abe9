"""The recorder's pipeline without Zenoh: raw messages in, a rerun recording out.

:meth:`SessionRecorder.submit` is called from the Zenoh callback and only numbers the
message, stamps it with the session clock and appends it to a queue, so the callback
never waits on rerun. A worker (:meth:`step`, every ``flush_period_s``) writes the queue
in columns to the raw form (:mod:`nodes.recording.archive`) and logs the decoded views
(:mod:`nodes.recording.views`) of all but the maps, which a second worker converts
(:meth:`step_maps`), newest first when it falls behind. Every raw message is recorded:
only when the queue holds more than ``max_pending_bytes`` is a message dropped, counted
per key and logged. The decoded views may skip messages (decimation, maps superseded).

The session clock is ``{ns}/clock`` as it arrives on the same subscription (so it is
ordered with the other messages) on the ``sim_time`` timeline, or the wall clock at
arrival on ``robot_time``.
"""

from __future__ import annotations

import collections
import logging
import os
import struct
import threading
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from nodes.recording.archive import (
    SIM_TIME,
    ArchiveWriter,
    RawMessage,
    finish,
    new_recording,
    partial_path,
)
from nodes.recording.blueprint import blueprint
from nodes.recording.views import HEAVY, View, ViewConfig, Views
from nodes.runtime import keys, messages


def clock_of(payload: bytes) -> float | None:
    """Seconds of a CDR rosgraph_msgs/Clock payload; None if it is not one."""
    if len(payload) == 12 and payload[1] == 1:
        sec, nsec = struct.unpack_from("<iI", payload, 4)
        return sec + nsec * 1e-9 if nsec < 1_000_000_000 else None
    try:
        return messages.stamp_to_s(messages.decode(payload, keys.CLOCK.msgtype).clock)
    except messages.MessageError:
        return None


@dataclass
class KeyCounts:
    received: int = 0
    recorded: int = 0
    dropped: int = 0
    bytes: int = 0
    views: int = 0


class SessionRecorder:
    """Records one session into ``rec`` (whose sinks and blueprint are the caller's).

    Args:
        timeline: ``sim_time`` (clocked by ``{ns}/clock``) or ``robot_time`` (wall clock).
        views: the decoded-view converter; None logs the raw form only.
        max_pending_bytes: payload bytes queued before messages are dropped (counted).
        max_pending_maps: map views waiting for the map worker; older ones are skipped.
    """

    def __init__(self, rec: rr.RecordingStream, namespace: str, timeline: str,
                 views: Views | None, *, source: str = "recorder",
                 max_pending_bytes: int = 512 << 20, max_pending_maps: int = 4,
                 log: logging.Logger | None = None) -> None:
        self.rec = rec
        self.ns = namespace
        self.timeline = timeline
        self.archive = ArchiveWriter(rec, namespace, timeline, source)
        self.views = views
        self.log = log or logging.getLogger("fremen_nav.recorder")
        self._clock_key = keys.CLOCK.key(namespace)
        self._sim = timeline == SIM_TIME
        self._lock = threading.Lock()
        self._queue: collections.deque[RawMessage] = collections.deque()
        self._maps: collections.deque[RawMessage] = collections.deque(maxlen=max_pending_maps)
        self._maps_lock = threading.Lock()
        self._pending_bytes = 0
        self._max_bytes = max_pending_bytes
        self._seq = 0
        self._clock: float | None = None
        self.counts: dict[str, KeyCounts] = collections.defaultdict(KeyCounts)
        self.maps_skipped = 0
        self.view_errors: Counter[str] = Counter()
        self._series: dict[str, tuple[list[float], list[float]]] = {}
        self._series_lock = threading.Lock()
        self.rec.set_log_tick_enabled(False)

    # ------------------------------------------------------------------ intake
    def submit(self, key: str, encoding: str, payload: bytes, recv_wall_s: float | None,
               t_s: float | None = None) -> bool:
        """Queue one message (any thread, never blocks on rerun); False if dropped.

        ``t_s`` overrides the session clock (an import knows each message's time).
        """
        with self._lock:
            c = self.counts[key]
            c.received += 1
            if self._pending_bytes + len(payload) > self._max_bytes:
                c.dropped += 1
                dropped = c.dropped
            else:
                dropped = 0
                if t_s is None:
                    if key == self._clock_key:
                        t = clock_of(payload)
                        if t is not None:
                            self._clock = t
                    t_s = self._clock if self._sim else recv_wall_s
                self._queue.append(RawMessage(self._seq, key, encoding, payload, t_s, recv_wall_s))
                self._seq += 1
                self._pending_bytes += len(payload)
        if dropped and (dropped == 1 or dropped % 1000 == 0):
            self.log.warning("recorder queue full (%d MiB): dropped %d messages on %s so far",
                             self._max_bytes >> 20, dropped, key)
        return not dropped

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._queue)

    # ------------------------------------------------------------------ workers
    def step(self) -> int:
        """Write what is queued (raw form and the light views); returns the messages written."""
        with self._lock:
            batch = list(self._queue)
            self._queue.clear()
            self._pending_bytes = 0
        if not batch:
            return 0
        for m in batch:
            self.archive.add(m)
        self.archive.flush()
        for m in batch:
            self.counts[m.key].recorded += 1
            self.counts[m.key].bytes += len(m.payload)
        if self.views is not None:
            for m in batch:
                suffix = self.views.suffix_of(m.key)
                if suffix in HEAVY:
                    with self._maps_lock:
                        if len(self._maps) == self._maps.maxlen:
                            self.maps_skipped += 1
                        self._maps.append(m)
                    continue
                self._log_views(m, self.views.convert(m.key, m.encoding, m.payload, m.t_s))
        self._flush_series()
        return len(batch)

    def step_maps(self) -> int:
        """Convert and log the waiting maps; returns how many."""
        n = 0
        while True:
            with self._maps_lock:
                if not self._maps:
                    return n
                m = self._maps.popleft()
            if self.views is not None:
                self._log_views(m, self.views.convert(m.key, m.encoding, m.payload, m.t_s))
            self._flush_series()
            n += 1

    def _log_views(self, m: RawMessage, views: Sequence[View]) -> None:
        for v in views:
            if v.value is not None and v.t_s is not None:
                with self._series_lock:
                    times, values = self._series.setdefault(v.entity, ([], []))
                    times.append(v.t_s)
                    values.append(v.value)
                self.counts[m.key].views += 1
                continue
            try:
                if v.t_s is None:
                    self.rec.log(v.entity, *v.archetypes, static=True)
                else:
                    self.rec.set_time(self.timeline, timestamp=v.t_s)
                    self.rec.log(v.entity, *v.archetypes)
            except Exception as exc:  # rerun refusing one view must not stop the recording
                self.view_errors[type(exc).__name__] += 1
                continue
            self.counts[m.key].views += 1

    def _flush_series(self) -> None:
        """Write the buffered scalars, one column chunk per time series."""
        with self._series_lock:
            series, self._series = self._series, {}
        for entity, (times, values) in series.items():
            try:
                self.rec.send_columns(
                    entity,
                    indexes=[rr.TimeColumn(self.timeline, timestamp=np.array(
                        [round(t * 1e9) for t in times], np.int64).astype("datetime64[ns]"))],
                    columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))
            except Exception as exc:  # as for the other views: count, go on
                self.view_errors[type(exc).__name__] += 1

    # ------------------------------------------------------------------ summary
    def stats(self) -> dict[str, dict[str, int]]:
        with self._lock:
            return {k: dict(vars(c)) for k, c in sorted(self.counts.items())}

    def summary(self) -> str:
        """A table of received, recorded, dropped messages and MiB per key."""
        rows = self.stats()
        lines = [f"{'key':<28}{'received':>10}{'recorded':>10}{'dropped':>9}{'MiB':>9}{'views':>8}"]
        tot = KeyCounts()
        for k, c in rows.items():
            lines.append(f"{k:<28}{c['received']:>10}{c['recorded']:>10}{c['dropped']:>9}"
                         f"{c['bytes'] / 2**20:>9.2f}{c['views']:>8}")
            for f in ("received", "recorded", "dropped", "bytes", "views"):
                setattr(tot, f, getattr(tot, f) + c[f])
        lines.append(f"{'total':<28}{tot.received:>10}{tot.recorded:>10}{tot.dropped:>9}"
                     f"{tot.bytes / 2**20:>9.2f}{tot.views:>8}")
        extra = []
        if self.views is not None and self.views.drops:
            extra.append(f"views not drawn: {dict(self.views.drops)}")
        if self.maps_skipped:
            extra.append(f"map views superseded before drawing: {self.maps_skipped}")
        if self.view_errors:
            extra.append(f"views refused by rerun: {dict(self.view_errors)}")
        return "\n".join(lines + extra)

    def log_summary(self) -> None:
        """Put the summary in the recording itself (``recorder/stats``)."""
        self.rec.log("recorder/stats", rr.TextDocument("```\n" + self.summary() + "\n```",
                                                       media_type=rr.MediaType.MARKDOWN), static=True)


def write_session(path: str | os.PathLike[str], msgs: Iterable[tuple[str, str, bytes, float]], *,
                  namespace: str, timeline: str, source: str, laser_mount: tuple[float, float, float],
                  view_config: ViewConfig | None = None,
                  centre_xy: tuple[float, float] = (0.0, 0.0)) -> SessionRecorder:
    """Write ``(key, encoding, payload, t_s)`` messages, in order, as a complete ``.rrd``
    in the recorder's form (raw, views, blueprint), atomically; returns the pipeline (its
    counts). For imports: the times are the dataset's."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = new_recording()
    rec.save(partial_path(out), default_blueprint=blueprint(timeline, centre_xy))
    core = SessionRecorder(rec, namespace, timeline, Views(namespace, laser_mount, view_config),
                           source=source, max_pending_bytes=1 << 62)
    try:
        for i, (key, enc, payload, t) in enumerate(msgs):
            core.submit(key, enc, payload, None, t_s=t)
            if i % 1000 == 999:
                core.step()
                core.step_maps()
        core.step()
        core.step_maps()
        core.log_summary()
        finish(rec, out)
    except BaseException:
        rec.disconnect()
        partial_path(out).unlink(missing_ok=True)
        raise
    return core
