"""Playing a recorded session back on Zenoh, like ``rosbag play`` (``fremen-nav replay``).

:func:`schedule` turns the raw form of a recording (:mod:`nodes.recording.archive`) into
the events of a replay; :class:`Player` publishes each message on its key with its
recorded encoding and exactly its recorded bytes, in the order they were received.

Timing. Each message carries the session clock at its arrival (sim time, or the robot's
wall clock). At ``--rate R`` message *i* goes out at ``start + (t_i − t_0) / R`` of wall
time; with ``--fast`` as fast as the transport takes them (publishers block rather than
drop). ``{ns}/clock`` is published in step: the recorded clock messages when the
recording has them (even if ``--keys`` leaves the clock out), else a clock synthesised
every ``1 / clock_hz`` of session time, so nodes on ``use_sim_time`` follow the replay.

Lockstep (``--sync KEY,...``). A node re-run on a replay at ``--fast`` would fall behind
and skip inputs that it processed live. With ``--sync robot/pose`` the replay, at every
point where the recording has a message on that (not replayed) key, waits until the live
node has caught up with it, up to ``sync_timeout_s`` (timeouts are counted): until it has
published as many on it, or one stamped at or after the recorded one's header stamp (a
node whose outputs are rate-limited may publish on another input than it did live). A
node that skips inputs between two of its outputs (one that keeps only the newest scan)
can still do so; ``--rate R --sync KEY`` paces those too.

Latched keys (the map, plan, statuses, battery) are also answered to late joiners' queries
with the last sample replayed, as their live publishers do.

Before the first message the replay waits up to ``--start-delay`` seconds for every key
it publishes to have a subscriber.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from nodes.recording.archive import Archive
from nodes.runtime import keys, messages
from nodes.runtime.node import encoding_for

#: Keys whose live publishers answer late joiners with the last sample.
LATCHED_SUFFIXES = frozenset({
    keys.MAP.suffix, keys.BATTERY.suffix, keys.BASE_STATE.suffix, keys.PATROL_STATE.suffix,
    keys.PATROL_REPORT.suffix, keys.PLAN.suffix, keys.NAV_STATUS.suffix,
})


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how fast.

    Attributes:
        keys: replay only these keys (None: all); the clock is published regardless.
        exclude: leave these keys out.
        rate: session seconds per wall second (ignored with ``fast``).
        fast: as fast as the subscribers take the messages.
        start_delay_s: wait at most this long for subscribers before the first message.
        clock: ``auto`` (the recorded clock, else a synthetic one) or ``none``.
        clock_hz: the synthetic clock's rate, per session second.
        sync: lockstep keys (see the module notes).
        sync_timeout_s: the longest wait for one lockstep message (wall s).
    """

    keys: tuple[str, ...] | None = None
    exclude: tuple[str, ...] = ()
    rate: float = 1.0
    fast: bool = False
    start_delay_s: float = 1.0
    clock: str = "auto"
    clock_hz: float = 100.0
    sync: tuple[str, ...] = ()
    sync_timeout_s: float = 0.1

    def __post_init__(self) -> None:
        if not self.fast and not (self.rate > 0 and self.rate < float("inf")):
            raise ValueError(f"--rate must be positive, got {self.rate}")
        if self.clock not in ("auto", "none"):
            raise ValueError(f"clock must be auto or none, got {self.clock!r}")
        if not self.clock_hz > 0 or self.start_delay_s < 0 or not self.sync_timeout_s > 0:
            raise ValueError("clock_hz and sync_timeout_s must be positive, start_delay_s >= 0")


@dataclass(frozen=True)
class Event:
    """One step of a replay: publish ``payload`` on ``key``; or, with ``sync``, wait for
    the live node's message on ``key`` (stamped at or after ``sync_stamp_s``, if known)."""

    t_s: float
    key: str
    encoding: str
    payload: bytes
    sync: bool = False
    sync_stamp_s: float | None = None


def header_stamp(encoding: str, payload: bytes) -> float | None:
    """The header stamp of a little-endian CDR message whose type (the encoding's schema)
    starts with a std_msgs/Header; None otherwise."""
    schema = encoding.split(";", 1)[1] if ";" in encoding else None
    try:
        fields = messages.typestore().fielddefs[schema][1] if schema else []
    except KeyError:
        return None
    if not fields or fields[0][1][1] != "std_msgs/msg/Header":
        return None
    if len(payload) < 12 or payload[1] != 1:
        return None
    sec = int.from_bytes(payload[4:8], "little", signed=True)
    nsec = int.from_bytes(payload[8:12], "little")
    return sec + nsec * 1e-9


def resolve_keys(names: Sequence[str], namespace: str, available: Sequence[str]) -> tuple[str, ...]:
    """Full keys for ``names``, each a full key or a suffix of the recording's namespace.

    Raises ValueError naming the names that are in neither form.
    """
    have = set(available)
    out, missing = [], []
    for n in names:
        n = n.strip().strip("/")
        if not n:
            continue
        if n in have:
            out.append(n)
        elif f"{namespace}/{n}" in have:
            out.append(f"{namespace}/{n}")
        else:
            missing.append(n)
    if missing:
        raise ValueError(f"not in the recording: {', '.join(missing)} "
                         f"(it has {', '.join(sorted(have)) or 'no keys'})")
    return tuple(out)


def schedule(archive: Archive, opts: ReplayOptions) -> list[Event]:
    """The replay's events in order, with each message's session time (pure).

    Messages that arrived before the session had a clock keep their lead on its first
    tick in wall time (the recorder's arrival times), or are placed at its start.
    """
    ns = archive.namespace
    clock_key = keys.CLOCK.key(ns)
    available = archive.keys()
    chosen = set(resolve_keys(opts.keys, ns, available)) if opts.keys is not None else set(available)
    chosen -= set(resolve_keys(opts.exclude, ns, available))
    syncs = set(resolve_keys(opts.sync, ns, available))
    if syncs & chosen:
        raise ValueError(f"--sync keys must not be replayed: {', '.join(sorted(syncs & chosen))}")
    recorded_clock = opts.clock == "auto" and clock_key in available
    if opts.clock == "none":
        chosen.discard(clock_key)
    elif recorded_clock:
        chosen.add(clock_key)
    times = [m.t_s for m in archive.messages if m.t_s is not None]
    t0 = min(times) if times else 0.0
    lead = _lead_in(archive)
    events: list[Event] = []
    last_t: float | None = None
    for m in archive.messages:
        t = m.t_s if m.t_s is not None else t0 - lead.get(m.seq, 0.0)
        if last_t is not None:
            t = max(t, last_t)  # the order of arrival is kept even if a clock stepped back
        last_t = t
        if m.key in chosen:
            events.append(Event(t, m.key, m.encoding, m.payload))
        elif m.key in syncs:
            events.append(Event(t, m.key, m.encoding, b"", sync=True,
                                sync_stamp_s=header_stamp(m.encoding, m.payload)))
    if opts.clock == "auto" and not recorded_clock and events:
        events = _with_synthetic_clock(events, clock_key, 1.0 / opts.clock_hz)
    return events


def _lead_in(archive: Archive, max_lead_s: float = 30.0) -> dict[int, float]:
    """How long before the first clocked message each unclocked one arrived (wall s, by
    ``seq``): a live session's latched map may come seconds before the clock starts, and
    a node needs that time to take it in."""
    first = next((m for m in archive.messages if m.t_s is not None), None)
    if first is None or first.recv_wall_s is None:
        return {}
    return {m.seq: min(max(first.recv_wall_s - m.recv_wall_s, 0.0), max_lead_s)
            for m in archive.messages
            if m.t_s is None and m.recv_wall_s is not None and m.seq < first.seq}


def _with_synthetic_clock(events: list[Event], clock_key: str, step_s: float) -> list[Event]:
    """``events`` with a clock tick every ``step_s`` of session time, each before the
    messages at or after its time."""
    cls = messages.msg_class(keys.CLOCK.msgtype)
    enc = str(encoding_for(keys.CLOCK.msgtype))
    t0 = events[0].t_s
    out: list[Event] = []
    k = 0
    for e in events:
        while t0 + k * step_s <= e.t_s:
            t = t0 + k * step_s
            out.append(Event(t, clock_key, enc,
                             messages.encode(cls(clock=messages.stamp(t)), keys.CLOCK.msgtype)))
            k += 1
        out.append(e)
    return out


@dataclass
class ReplayResult:
    published: Counter[str] = field(default_factory=Counter)
    wall_s: float = 0.0
    session_s: float = 0.0
    sync_waits: int = 0
    sync_timeouts: int = 0
    max_late_s: float = 0.0
    unmatched: tuple[str, ...] = ()

    @property
    def messages(self) -> int:
        return sum(self.published.values())

    def text(self) -> str:
        rate = self.messages / self.wall_s if self.wall_s > 0 else float("nan")
        lines = [f"replayed {self.messages} messages on {len(self.published)} keys: "
                 f"{self.session_s:.1f} s of session in {self.wall_s:.2f} s ({rate:.0f} msgs/s)"]
        if self.sync_waits:
            lines.append(f"lockstep: {self.sync_waits} waits, {self.sync_timeouts} timed out")
        if self.max_late_s > 0.05:
            lines.append(f"fell behind the schedule by up to {self.max_late_s:.2f} s")
        if self.unmatched:
            lines.append(f"no subscriber at start for: {', '.join(self.unmatched)}")
        return "\n".join(lines)


class Player:
    """Publishes a schedule on a Zenoh session (``play``); ``stop`` interrupts it."""

    def __init__(self, session: zenoh.Session, events: Sequence[Event], opts: ReplayOptions) -> None:
        self.session = session
        self.events = events
        self.opts = opts
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._live: Counter[str] = Counter()
        self._live_stamp: dict[str, float] = {}
        self._last: dict[str, tuple[bytes, str]] = {}
        self._last_lock = threading.Lock()
        self._declared: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._latched: set[str] = set()
        self._encodings: dict[str, zenoh.Encoding] = {}
        for key in dict.fromkeys(e.key for e in events if not e.sync):
            self._pubs[key] = session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
            if _suffix_latched(key):
                self._latched.add(key)
                self._declared.append(session.declare_queryable(key, self._answer(key)))
        for key in dict.fromkeys(e.key for e in events if e.sync):
            self._declared.append(session.declare_subscriber(key, self._on_live(key)))

    def _answer(self, key: str) -> Callable[[zenoh.Query], None]:
        def answer(query: zenoh.Query) -> None:
            with self._last_lock:
                last = self._last.get(key)
            if last is not None:
                query.reply(key, last[0], encoding=self._encoding(last[1]))
        return answer

    def _on_live(self, key: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            stamp = header_stamp(str(sample.encoding), sample.payload.to_bytes())
            with self._cond:
                self._live[key] += 1
                if stamp is not None:
                    self._live_stamp[key] = max(stamp, self._live_stamp.get(key, stamp))
                self._cond.notify_all()
        return on_sample

    def _encoding(self, text: str) -> zenoh.Encoding:
        enc = self._encodings.get(text)
        if enc is None:
            enc = self._encodings[text] = zenoh.Encoding(text)
        return enc

    def stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def wait_for_subscribers(self, timeout_s: float) -> tuple[str, ...]:
        """Wait until every publisher matches a subscriber, or ``timeout_s``; the unmatched."""
        deadline = time.monotonic() + timeout_s
        while True:
            unmatched = tuple(k for k, p in self._pubs.items() if not p.matching_status.matching)
            if not unmatched or time.monotonic() >= deadline or self._stop.is_set():
                return unmatched
            self._stop.wait(0.01)

    def play(self) -> ReplayResult:
        res = ReplayResult()
        res.unmatched = self.wait_for_subscribers(self.opts.start_delay_s)
        if not self.events:
            return res
        t0 = self.events[0].t_s
        wall0 = time.monotonic()
        wanted: Counter[str] = Counter()
        for e in self.events:
            if self._stop.is_set():
                break
            if e.sync:
                wanted[e.key] += 1
                res.sync_waits += 1
                if not self._wait_live(e.key, wanted[e.key], e.sync_stamp_s):
                    res.sync_timeouts += 1
                continue
            if not self.opts.fast:
                target = wall0 + (e.t_s - t0) / self.opts.rate
                ahead = target - time.monotonic()
                if ahead > 0:
                    if self._stop.wait(ahead):
                        break
                else:
                    res.max_late_s = max(res.max_late_s, -ahead)
            self._pubs[e.key].put(e.payload, encoding=self._encoding(e.encoding))
            if e.key in self._latched:
                with self._last_lock:
                    self._last[e.key] = (e.payload, e.encoding)
            res.published[e.key] += 1
            res.session_s = e.t_s - t0
        res.wall_s = time.monotonic() - wall0
        return res

    def _wait_live(self, key: str, n: int, stamp: float | None) -> bool:
        deadline = time.monotonic() + self.opts.sync_timeout_s

        def caught_up() -> bool:
            # As many outputs as the recording, or one for the same input (a node whose
            # outputs are rate-limited may publish on another input than it did live).
            return self._live[key] >= n or (
                stamp is not None and self._live_stamp.get(key, -math.inf) >= stamp - 1e-6)

        with self._cond:
            while not caught_up() and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    # Count it as seen, so a node that skipped one output costs one wait.
                    self._live[key] = max(self._live[key], n)
                    return False
                self._cond.wait(left)
        return True

    def close(self) -> None:
        for d in [*self._declared, *self._pubs.values()]:
            try:
                d.undeclare()
            except Exception:
                pass


def _suffix_latched(key: str) -> bool:
    return any(key.endswith("/" + s) for s in LATCHED_SUFFIXES)
