"""``fremen-nav status``: the live nodes of a namespace, their keys, rates and last error.

It connects as a client to the router, then for ``window_s`` seconds of wall time:

* lists the nodes alive now (liveliness tokens ``{ns}/@node/*``, with the tokens that
  appear or disappear during the window);
* asks each for its description (``{ns}/@node/{name}/info``: implementation, pid, host,
  the keys it publishes and subscribes with their types, its drop counts and last
  warning); a node of one's own that does not answer is listed with its token alone;
* counts the samples on ``{ns}/**`` per key, so each published key gets a rate in Hz over
  the window;
* keeps the last record at WARN or above that each node logged on ``{ns}/rosout``.

A node's last error is the later of what its info reported (from before the window)
and what it logged during the window. With ``expected`` names (``--expect``, or the
enabled nodes of ``--config``), the report is not ``ok`` when one of them is missing,
and the command exits 1.
"""

from __future__ import annotations

import datetime
import json
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import zenoh

from nodes.runtime import keys, messages

LEVEL_NAMES = {10: "DEBUG", 20: "INFO", 30: "WARN", 40: "ERROR", 50: "FATAL"}


@dataclass
class NodeStatus:
    """One live node: its info (None when it did not answer) and its last warning."""

    name: str
    info: dict[str, Any] | None = None
    last_warning: dict[str, Any] | None = None

    @property
    def publishes(self) -> dict[str, str]:
        return dict((self.info or {}).get("publishes", {}))

    @property
    def subscribes(self) -> dict[str, str]:
        return dict((self.info or {}).get("subscribes", {}))


@dataclass
class StatusReport:
    """What ``fremen-nav status`` found in ``window_s`` seconds."""

    namespace: str
    window_s: float
    nodes: dict[str, NodeStatus] = field(default_factory=dict)
    rates_hz: dict[str, float] = field(default_factory=dict)
    expected: tuple[str, ...] = ()

    @property
    def missing(self) -> list[str]:
        return [n for n in self.expected if n not in self.nodes]

    @property
    def ok(self) -> bool:
        return not self.missing

    def as_json(self) -> dict[str, Any]:
        return {
            "namespace": self.namespace, "window_s": self.window_s, "ok": self.ok,
            "missing": self.missing, "rates_hz": self.rates_hz,
            "nodes": {n: {"info": s.info, "last_warning": s.last_warning}
                      for n, s in self.nodes.items()},
        }

    def text(self) -> str:
        ns = self.namespace
        lines = [f"namespace {ns}: {len(self.nodes)} node(s) alive "
                 f"(rates over {self.window_s:.1f} s)"]
        for name in sorted(self.nodes):
            st = self.nodes[name]
            info = st.info
            if info is None:
                lines.append(f"  {name}: alive (no info queryable)")
            else:
                where = f"pid {info.get('pid')}" + (f" on {info['host']}" if info.get("host") else "")
                impl = info.get("implementation") or "default"
                lines.append(f"  {name} [{impl}] {where}")
                for key, tp in sorted(st.publishes.items()):
                    rate = self.rates_hz.get(key, 0.0)
                    lines.append(f"    pub {_short(key, ns):<16} {rate:7.1f} Hz  {tp}")
                for key, tp in sorted(st.subscribes.items()):
                    shown = ("      -   " if "*" in key
                             else f"{self.rates_hz.get(key, 0.0):7.1f} Hz")
                    lines.append(f"    sub {_short(key, ns):<16} {shown}  {tp}")
                drops = info.get("drops") or {}
                if drops:
                    lines.append("    drops " + ", ".join(f"{k}={v}" for k, v in sorted(drops.items())))
            w = st.last_warning
            lines.append(f"    last error: {_warning_text(w)}" if w else "    last error: none")
        for name in self.missing:
            lines.append(f"  {name}: MISSING (expected, no liveliness token)")
        lines.append("ok" if self.ok else f"NOT OK: missing {', '.join(self.missing)}")
        return "\n".join(lines)


def _short(key: str, ns: str) -> str:
    return key.removeprefix(f"{ns}/")


def _warning_text(w: dict[str, Any]) -> str:
    level = LEVEL_NAMES.get(int(w.get("level", 0)), str(w.get("level")))
    stamp = datetime.datetime.fromtimestamp(float(w.get("stamp_s", 0.0)), datetime.UTC)
    return f"{level} at {stamp.isoformat(timespec='seconds')} ({w.get('logger')}): {w.get('msg')}"


def _later(a: dict[str, Any] | None, b: dict[str, Any] | None) -> dict[str, Any] | None:
    if a is None or b is None:
        return a or b
    return a if float(a.get("stamp_s", 0.0)) >= float(b.get("stamp_s", 0.0)) else b


def _live_names(session: zenoh.Session, ns: str, timeout_s: float) -> set[str]:
    names = set()
    prefix = f"{ns}/@node/"
    for reply in session.liveliness().get(keys.liveliness_pattern(ns), timeout=timeout_s):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr).removeprefix(prefix))
    return names


def node_info(session: zenoh.Session, ns: str, name: str,
              timeout_s: float = 2.0) -> dict[str, Any] | None:
    """A node's answer on ``{ns}/@node/{name}/info``, or None (no answer, not JSON)."""
    for reply in session.get(keys.node_info_key(ns, name), timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            info = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(info, dict):
            return info
    return None


def collect(session: zenoh.Session, ns: str, window_s: float = 2.0,
            expected: tuple[str, ...] = (), query_timeout_s: float = 2.0) -> StatusReport:
    """Watch namespace ``ns`` for ``window_s`` seconds and report (see the module
    docstring)."""
    counts: Counter[str] = Counter()
    warnings: dict[str, dict[str, Any]] = {}
    alive: set[str] = set()
    lock = threading.Lock()
    prefix = f"{ns}/@node/"
    rosout_key = keys.ROSOUT.key(ns)

    def on_sample(sample: Any) -> None:
        key = str(sample.key_expr)
        with lock:
            counts[key] += 1
        if key != rosout_key:
            return
        try:
            rec = messages.decode(sample.payload.to_bytes(), keys.ROSOUT.msgtype)
        except messages.MessageError:
            return
        if rec.level >= 30:
            node = rec.name.split(".", 1)[0]
            with lock:
                warnings[node] = {"stamp_s": messages.stamp_to_s(rec.stamp), "level": rec.level,
                                  "logger": rec.name, "msg": rec.msg.split("\n", 1)[0]}

    def on_token(sample: Any) -> None:
        name = str(sample.key_expr).removeprefix(prefix)
        with lock:
            if sample.kind == zenoh.SampleKind.PUT:
                alive.add(name)
            else:
                alive.discard(name)

    sub = session.declare_subscriber(f"{ns}/**", on_sample)
    tokens = session.liveliness().declare_subscriber(keys.liveliness_pattern(ns), on_token,
                                                     history=True)
    try:
        t0 = time.monotonic()
        with lock:
            alive |= _live_names(session, ns, query_timeout_s)
        infos = {n: node_info(session, ns, n, query_timeout_s) for n in sorted(alive)}
        time.sleep(max(0.0, window_s - (time.monotonic() - t0)))  # the rate window
        elapsed = time.monotonic() - t0
    finally:
        sub.undeclare()
        tokens.undeclare()
    with lock:
        names, counted, logged = set(alive), dict(counts), dict(warnings)
    report = StatusReport(ns, elapsed, expected=expected)
    report.rates_hz = {k: n / elapsed for k, n in sorted(counted.items())}
    for name in sorted(names):
        info = infos.get(name)
        if info is None and name not in infos:
            info = node_info(session, ns, name, query_timeout_s)
        report.nodes[name] = NodeStatus(
            name, info, _later(logged.get(name), (info or {}).get("last_warning")))
    return report
