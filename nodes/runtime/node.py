"""The node runtime: Zenoh sessions, typed publish/subscribe/query, liveliness, stop.

Every node process is a :class:`Node`. It opens one Zenoh session configured for the
robot's loopback/LAN (multicast scouting off, endpoints from config), declares its
liveliness token ``{ns}/@node/{name}``, and talks only through the typed helpers here,
which refuse a message of the wrong type and count (never raise on) bad input.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import queue
import signal
import socket
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from fremen.localisation.events import Outputs
from nodes.runtime import keys, messages, registry, rosout, security
from nodes.runtime.config import SecurityConfig, StackConfig, ZenohConfig
from nodes.runtime.inputs import Mailbox
from nodes.runtime.robot import RobotDescription, load_robot
from nodes.runtime.timebase import parse_time

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(level: str = "info") -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO), format=LOG_FORMAT)


def zenoh_config(
    zc: ZenohConfig,
    *,
    mode: str | None = None,
    connect: tuple[str, ...] | None = None,
    listen: tuple[str, ...] | None = None,
    identity: str | None = None,
) -> zenoh.Config:
    """A Zenoh config for loopback/LAN use: explicit endpoints, no multicast scouting.

    With ``zc.security``, the session authenticates as ``identity`` (a node's name, or an
    outside user of the users file) and trusts the configured CA on TLS endpoints.
    """
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode or zc.mode))
    cfg.insert_json5("connect/endpoints", json.dumps(list(zc.endpoints() if connect is None else connect)))
    cfg.insert_json5("listen/endpoints", json.dumps(list(zc.listen if listen is None else listen)))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(zc.multicast_scouting)))
    ms = int(zc.connect_timeout_s * 1000)
    cfg.insert_json5("connect/timeout_ms", f"{{router: -1, peer: -1, client: {ms}}}")
    if zc.security is not None:
        for path, value in security.client_settings(zc.security, identity):
            cfg.insert_json5(path, json.dumps(value))
    return cfg


def open_router(endpoints: tuple[str, ...], secure: SecurityConfig | None = None,
                ns: str = "robot", connect: tuple[str, ...] = ()) -> zenoh.Session:
    """A router: a Zenoh session in router mode listening on ``endpoints`` and connected
    to the routers at ``connect`` (retried in the background while they are down, so
    that the machines of a deployment may boot in any order; no multicast scouting:
    routers find each other only by these endpoints); with ``secure``, admitting only
    the users of its users file, under the stack's access rules for namespace ``ns``."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps(list(endpoints)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if secure is not None:
        for path, value in security.router_settings(secure, ns):
            cfg.insert_json5(path, json.dumps(value))
    return zenoh.open(cfg)


def encoding_for(msgtype: str) -> zenoh.Encoding:
    """``application/cdr`` with the ROS type name as the schema, as DESIGN.md fixes."""
    return zenoh.Encoding.APPLICATION_CDR.with_schema(msgtype)


def schema_of(encoding: Any) -> str | None:
    text = str(encoding)
    if ";" in text:
        return text.split(";", 1)[1] or None
    return None


class ServiceError(RuntimeError):
    """A query got an error reply, no reply, or a reply that did not decode."""


class DropCounter:
    """Counts dropped inputs by reason (and by key, when given) and logs the first of
    each reason on each key, and every 100th."""

    def __init__(self, log: logging.Logger) -> None:
        self._log = log
        self._lock = threading.Lock()
        self.counts: collections.Counter[str] = collections.Counter()
        #: (reason, key) -> count, for drops of a subscribed key's samples.
        self.by_key: collections.Counter[tuple[str, str]] = collections.Counter()
        #: The key whose sample the calling thread is handling, if any: a handler's own
        #: drops are counted against it.
        self.handling = threading.local()

    def drop(self, reason: str, detail: str = "", key: str | None = None) -> None:
        key = key or getattr(self.handling, "key", None)
        with self._lock:
            self.counts[reason] += 1
            self.by_key[(reason, key or "")] += 1
            n = self.by_key[(reason, key or "")]
        if n == 1 or n % 100 == 0:
            self._log.warning("dropped input (%s, %d so far%s): %s", reason, n,
                              f" on {key}" if key else "", detail)


class TypedPublisher:
    """Publishes one topic's type; anything else is refused with TypeError."""

    def __init__(self, node: Node, topic: keys.Topic, latched: bool) -> None:
        self.topic = topic
        self.key = topic.key(node.ns)
        self._enc = encoding_for(topic.msgtype)
        self._pub = node.session.declare_publisher(self.key, encoding=self._enc)
        self._last: bytes | None = None
        self._lock = threading.Lock()
        self._queryable = None
        if latched:
            # Late joiners query the key itself and get the last sample.
            self._queryable = node.session.declare_queryable(self.key, self._answer)

    def _answer(self, query: zenoh.Query) -> None:
        with self._lock:
            last = self._last
        if last is not None:
            query.reply(self.key, last, encoding=self._enc)

    def put(self, msg: Any) -> bytes:
        if getattr(msg, "__msgtype__", None) != self.topic.msgtype:
            raise TypeError(
                f"{self.key} carries {self.topic.msgtype}, refusing "
                f"{getattr(msg, '__msgtype__', type(msg).__name__)}"
            )
        payload = messages.encode(msg, self.topic.msgtype)
        with self._lock:
            if self._queryable is not None:
                self._last = payload
        self._pub.put(payload)
        return payload

    def put_encoded(self, payload: bytes) -> None:
        """Publish a payload already CDR-encoded as this key's type, by one of the fast
        writers of :mod:`nodes.runtime.messages` (e.g. :func:`~nodes.runtime.messages.pose_array_cdr`)."""
        with self._lock:
            if self._queryable is not None:
                self._last = payload
        self._pub.put(payload)

    def matching(self) -> bool:
        """Whether any subscriber currently matches this publisher."""
        return _is_matching(self._pub)


class Node:
    """Base of every node process.

    Args:
        name: the node's name, used for its liveliness token and logger.
        stack: the stack config (namespace, Zenoh endpoints, sim time).
    """

    def __init__(self, name: str, stack: StackConfig) -> None:
        self.name = name
        self.stack = stack
        self.ns = stack.namespace
        #: The robot description every node shares (footprint, laser mount, limits, dock).
        self.robot: RobotDescription = load_robot(stack.robot)
        self.log = logging.getLogger(f"fremen_nav.{name}")
        self.drops = DropCounter(self.log)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._declared: list[Any] = []
        self.session = zenoh.open(zenoh_config(stack.zenoh, identity=name))
        self._started = time.monotonic()
        #: The keys this node subscribes to, and its inboxes (for :meth:`stats`).
        self.subscribed: list[str] = []
        self._mailboxes: dict[str, Mailbox[Any]] = {}
        self._sim_time: float | None = None
        self._tick = threading.Condition()
        #: This node's log records on ``{ns}/rosout`` (the recorder keeps them).
        #: What this node declared, key → type, for ``{ns}/@node/{name}/info``.
        self.reads: dict[str, str] = {}
        self.writes: dict[str, str] = {}
        self.serves: dict[str, tuple[str | None, str]] = {}
        self.rosout = rosout.install(self.log, self.publisher(keys.ROSOUT).put, self.now, name)
        if stack.use_sim_time:
            self.subscribe(keys.CLOCK, self._on_clock)
        self._token: Any = None
        self._started_s = time.time()

    # ------------------------------------------------------------------ time
    def _on_clock(self, msg: Any) -> None:
        first = self._sim_time is None
        with self._tick:
            self._sim_time = messages.stamp_to_s(msg.clock)
            self._tick.notify_all()
        if first:
            try:
                self.on_clock_ready()
            except Exception:
                self.log.exception("on_clock_ready failed")

    def on_clock_ready(self) -> None:
        """Called once, when a sim-time node first hears ``{ns}/clock``. Override."""

    @property
    def clock_ready(self) -> bool:
        """False while a sim-time node has not yet heard ``{ns}/clock``."""
        return not self.stack.use_sim_time or self._sim_time is not None

    def now(self) -> float:
        """Unix seconds: the robot's wall clock, or ``{ns}/clock`` with use_sim_time."""
        if self.stack.use_sim_time:
            return self._sim_time if self._sim_time is not None else 0.0
        return time.time()

    def parse_time(self, text: str) -> float:
        """Unix seconds of a time in a query or config: ``now`` (the node's clock), a
        number, or ISO 8601 (naive: the stack's ``utc_offset_s``)."""
        if text.strip().lower() == "now":
            return self.now()
        return parse_time(text, self.stack.utc_offset_s)

    def report(self, out: Outputs) -> None:
        """Count a core's dropped inputs and log its records, as if the node had."""
        for d in out.drops:
            self.drops.drop(d.reason, d.detail)
        for rec in out.logs:
            self.log.log(rec.level, "%s", rec.message)

    # ------------------------------------------------------------------ pub/sub
    def publisher(self, topic: keys.Topic, *, latched: bool = False) -> TypedPublisher:
        pub = TypedPublisher(self, topic, latched)
        self._declared.append(pub)
        self.writes[pub.key] = topic.msgtype
        return pub

    def subscribe(
        self,
        topic: keys.Topic,
        callback: Callable[[Any], None],
        *,
        msgtype: str | None = None,
        latched: bool = False,
    ) -> None:
        """Decode ``topic`` and call ``callback(msg)`` for each valid sample.

        A sample with another type's schema, a malformed payload, or a callback that
        raises is counted in :attr:`drops` and logged; the node goes on. With
        ``latched``, the last sample is also fetched from a latched publisher, so a
        late joiner does not wait for the next one.
        """
        if msgtype is not None and msgtype != topic.msgtype:
            raise TypeError(f"{topic.key(self.ns)} carries {topic.msgtype}, not {msgtype}")
        key = topic.key(self.ns)
        limit = self.stack.max_message_bytes.get(topic.suffix, topic.max_bytes)
        window = self.stack.stamp_window_s if topic.live else None

        received = threading.Event()

        def on_sample(sample: Any) -> None:
            received.set()
            schema = schema_of(sample.encoding)
            if schema is not None and schema != topic.msgtype:
                self.drops.drop("wrong_type", f"got {schema}", key)
                return
            size = len(sample.payload)
            if size > limit:
                self.drops.drop("oversize", f"{size} bytes, the limit is {limit}", key)
                return
            try:
                msg = messages.decode(sample.payload.to_bytes(), topic.msgtype)
            except messages.MessageError as exc:
                self.drops.drop("malformed", str(exc), key)
                return
            if window is not None and self.clock_ready and not self._stamp_ok(msg, window, key):
                return
            self.drops.handling.key = key
            try:
                callback(msg)
            except Exception as exc:
                self.drops.drop("handler_error", repr(exc), key)
                self.log.exception("handler for %s failed", key)
            finally:
                self.drops.handling.key = None

        self._declared.append(self.session.declare_subscriber(key, on_sample))
        self.reads[key] = topic.msgtype
        self.subscribed.append(key)
        if latched:
            def fetch() -> None:
                # Asked again until a sample has come by either path: a query that
                # reaches the publisher before its first put gets no answer, and that
                # put can reach the router before this subscription has, so one query
                # alone may miss the sample for good (a planner that never gets a map).
                wait_s = 0.5
                while not received.is_set() and not self._stop.is_set():
                    for reply in self.session.get(key, timeout=2.0):
                        if reply.ok is not None:
                            on_sample(reply.ok)
                    if self._stop.wait(0.0 if received.is_set() else wait_s):
                        return
                    wait_s = min(2.0 * wait_s, 5.0)

            self.spawn(fetch, name=f"latched-{topic.suffix}")

    def _stamp_ok(self, msg: Any, window: tuple[float, float], key: str) -> bool:
        """Whether a sensor message's stamp is within ``window`` = (past, future) s of
        the node's clock; a stale or future one is counted and dropped, because one
        sample stamped in the future would make every later one look out of order."""
        t = messages.stamp_to_s(msg.header.stamp)
        now = self.now()
        if t < now - window[0]:
            self.drops.drop("stale_stamp", f"stamped {now - t:.1f} s before the clock", key)
            return False
        if t > now + window[1]:
            self.drops.drop("future_stamp", f"stamped {t - now:.1f} s after the clock", key)
            return False
        return True

    # ------------------------------------------------------------------ services
    def serve(
        self,
        service: keys.Service,
        handler: Callable[[Mapping[str, str], Any], Any],
    ) -> None:
        """Answer queries on ``service`` with ``handler(params, request) -> reply msg``.

        Queries are handled one at a time on a worker thread of this node, so a slow
        handler never blocks Zenoh's own threads. A handler that raises ``ValueError``
        (or a subclass) gets an error reply with its message; other exceptions are
        logged and answered with a generic error.
        """
        key = service.key(self.ns)
        inbox: queue.Queue[Any] = queue.Queue(maxsize=64)

        def on_query(query: zenoh.Query) -> None:
            try:
                inbox.put_nowait(query)
            except queue.Full:
                self.drops.drop("overloaded", key)
                query.reply_err(b"busy: too many queries pending")

        def work() -> None:
            while not self._stop.is_set():
                try:
                    query = inbox.get(timeout=0.2)
                except queue.Empty:
                    continue
                try:
                    self._answer(service, key, handler, query)
                except Exception as exc:
                    # The worker must outlive any one query, or the service goes silent.
                    self.drops.drop("handler_error", f"{key}: {exc!r}")
                    self.log.exception("service %s: query not answered", key)
                finally:
                    query.drop()

        self._declared.append(self.session.declare_queryable(key, on_query))
        self.serves[key] = (service.request_type, service.reply_type)
        self.spawn(work, name=f"serve-{service.suffix}")

    def _answer(self, service: keys.Service, key: str, handler: Callable[..., Any], query: Any) -> None:
        params = {k: v for k, v in _parameters(query).items()}
        request = None
        try:
            if service.request_type is not None:
                if query.payload is None:
                    raise ValueError(f"{key} needs a {service.request_type} payload")
                limit = self.stack.max_message_bytes.get(service.suffix, service.max_bytes)
                if len(query.payload) > limit:
                    raise ValueError(f"{key}: the request has {len(query.payload)} bytes, "
                                     f"the limit is {limit}")
                schema = schema_of(query.encoding) if query.encoding is not None else None
                if schema is not None and schema != service.request_type:
                    raise ValueError(f"{key} takes {service.request_type}, got {schema}")
                request = messages.decode(query.payload.to_bytes(), service.request_type)
            reply = handler(params, request)
            # Encoding can fail too (e.g. a stamp beyond CDR's int32 seconds).
            payload = messages.encode(reply, service.reply_type)
        except ValueError as exc:
            self.drops.drop("bad_request", str(exc), key)
            query.reply_err(str(exc).encode(), encoding=zenoh.Encoding.TEXT_PLAIN)
            return
        except Exception as exc:
            self.log.exception("service %s failed", key)
            query.reply_err(f"internal error: {exc!r}".encode(), encoding=zenoh.Encoding.TEXT_PLAIN)
            return
        query.reply(key, payload, encoding=encoding_for(service.reply_type))

    # ------------------------------------------------------------------ threads
    def spawn(self, fn: Callable[[], None], name: str) -> threading.Thread:
        t = threading.Thread(target=fn, name=f"{self.name}-{name}", daemon=True)
        self._threads.append(t)
        t.start()
        return t

    def consume(self, mailbox: Any, handler: Callable[[Any], None], name: str) -> None:
        """Run ``handler(item)`` on a worker thread for each item taken from ``mailbox``.

        A failing handler is counted (``handler_error``) and logged; the loop goes on.
        """

        def loop() -> None:
            while not self._stop.is_set():
                item = mailbox.get(0.2)
                if item is None:
                    continue
                try:
                    handler(item)
                except Exception as exc:
                    self.drops.drop("handler_error", f"{name}: {exc!r}")
                    self.log.exception("%s: item not processed", name)

        self.spawn(loop, name)

    def every(self, period_s: float, fn: Callable[[], None], name: str = "timer") -> None:
        """Call ``fn`` every ``period_s`` of *wall* time until the node stops; errors are
        logged. For housekeeping that must run even when the robot's clock stands still;
        behaviour on the robot's clock uses :meth:`timer`."""

        def loop() -> None:
            while not self._stop.wait(period_s):
                try:
                    fn()
                except Exception:
                    self.log.exception("periodic task %s failed", name)

        self.spawn(loop, name)

    def timer(self, period_s: float, fn: Callable[[float], None], name: str = "timer") -> None:
        """Call ``fn(now_s)`` every ``period_s`` of the node's clock (sim time under
        ``use_sim_time``, else wall time), on a worker thread of its own.

        Under sim time the timer waits for ``{ns}/clock`` to advance, so its rate holds at
        any real-time factor (bounded by how often the clock is published). A clock that
        jumps back (a replay restarting, a sim reset) restarts the schedule; one that jumps
        ahead (a warp) fires once, not once per missed period. A failing ``fn`` is counted
        (``handler_error``) and logged; the timer goes on.
        """
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"timer {name}: period_s must be positive, got {period_s}")

        def loop() -> None:
            next_t: float | None = None
            while not self._stop.is_set():
                if not self.clock_ready:
                    self._wait_tick(0.1)
                    continue
                now = self.now()
                if next_t is None or now < next_t - 10 * period_s or now >= next_t + period_s:
                    next_t = now  # first tick, a jump back, or a jump ahead: fire now
                if now < next_t:
                    self._wait_tick(min(next_t - now, 0.1))
                    continue
                next_t += period_s
                try:
                    fn(now)
                except Exception as exc:
                    self.drops.drop("handler_error", f"timer {name}: {exc!r}")
                    self.log.exception("timer %s failed", name)

        self.spawn(loop, name)

    def _wait_tick(self, timeout_s: float) -> None:
        """Wait for the node's clock to advance: a ``{ns}/clock`` sample, or wall time."""
        if self.stack.use_sim_time:
            with self._tick:
                self._tick.wait(timeout_s)
        else:
            self._stop.wait(timeout_s)

    def inbox(
        self,
        topic: keys.Topic,
        handler: Callable[[Any], None],
        *,
        latest: bool = True,
        maxsize: int = 256,
        latched: bool = False,
        name: str | None = None,
    ) -> Mailbox[Any]:
        """Subscribe ``topic`` and handle its messages on a worker thread of their own.

        With ``latest`` the inbox holds one message and a newer one replaces it (a scan a
        node has fallen behind on is worth less than the next); otherwise messages queue
        in order, up to ``maxsize``, and an overflow is counted (``overflow``) and
        dropped. Decoding, type checks and handler errors are counted as for
        :meth:`subscribe`. Returns the mailbox, whose ``replaced`` counts skipped messages.
        """
        box: Mailbox[Any] = Mailbox(capacity=1 if latest else maxsize)

        def put(msg: Any) -> None:
            if not box.put(msg):
                self.drops.drop("overflow", f"{topic.key(self.ns)}: inbox full")

        key = topic.key(self.ns)

        def handle(msg: Any) -> None:
            self.drops.handling.key = key
            try:
                handler(msg)
            finally:
                self.drops.handling.key = None

        self.subscribe(topic, put, latched=latched)
        self.consume(box, handle, name or f"inbox-{topic.suffix}")
        self._mailboxes[topic.key(self.ns)] = box
        return box

    # ------------------------------------------------------------------ life cycle
    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def stop(self) -> None:
        self._stop.set()

    def spin(self) -> None:
        """Run until SIGINT/SIGTERM or :meth:`stop`, then close cleanly."""
        def handle(signum: int, _frame: Any) -> None:
            self.log.info("received %s, stopping", signal.Signals(signum).name)
            self._stop.set()

        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, handle)
            signal.signal(signal.SIGTERM, handle)
        self.announce()
        while not self._stop.wait(0.2):
            pass
        self.close()

    def announce(self) -> None:
        """Declare the liveliness token: the node is set up and serving.

        Called by :meth:`spin`, i.e. after the subclass has declared everything, so a
        peer that waits for the token never queries a half-built node.
        """
        if self._token is None:
            self._declared.append(self.session.declare_queryable(
                keys.node_info_key(self.ns, self.name), self._answer_info))
            self._declared.append(self.session.declare_queryable(
                keys.stats_key(self.ns, self.name), self._answer_stats))
            key = keys.liveliness_key(self.ns, self.name)
            self._token = self.session.liveliness().declare_token(key)
            self.log.info("running as %s", key)

    def info(self) -> dict[str, Any]:
        """What ``{ns}/@node/{name}/info`` answers: the node's implementation, process,
        declared keys with their types, dropped inputs and its last warning or error."""
        return {
            "name": self.name, "implementation": registry.implementation_of(type(self).__module__),
            "pid": os.getpid(),
            "host": socket.gethostname(), "started_unix_s": self._started_s,
            "clock_s": self.now(), "publishes": dict(self.writes),
            "subscribes": dict(self.reads),
            "serves": {k: list(v) for k, v in self.serves.items()},
            "drops": dict(self.drops.counts), "last_warning": self.rosout.last_warning,
        }

    def _answer_info(self, query: zenoh.Query) -> None:
        try:
            payload = json.dumps(self.info()).encode()
        except Exception as exc:  # an introspection reply is never worth a crash
            query.reply_err(f"info failed: {exc!r}".encode())
            return
        query.reply(keys.node_info_key(self.ns, self.name), payload,
                    encoding=zenoh.Encoding.APPLICATION_JSON)

    def stats(self) -> dict[str, Any]:
        """This node's counters: drops by reason and by (reason, key), the keys it
        subscribes to, messages its inboxes skipped, resident memory and uptime."""
        import psutil

        with self.drops._lock:
            counts = dict(self.drops.counts)
            by_key = [{"reason": r, "key": k, "count": n} for (r, k), n in self.drops.by_key.items()]
        return {
            "node": self.name, "pid": os.getpid(),
            "rss_bytes": int(psutil.Process().memory_info().rss),
            "uptime_s": time.monotonic() - self._started,
            "drops": counts, "drops_by_key": by_key, "subscribed": list(self.subscribed),
            "inbox_replaced": {k: box.replaced for k, box in self._mailboxes.items()},
        }

    def _answer_stats(self, query: zenoh.Query) -> None:
        try:
            body = json.dumps(self.stats()).encode()
        except Exception as exc:  # a reply must always go out; psutil may fail in a jail
            query.reply_err(f"no stats: {exc!r}".encode())
            return
        query.reply(query.key_expr, body, encoding=zenoh.Encoding.APPLICATION_JSON)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
        self.rosout.close()
        self.log.removeHandler(self.rosout)
        self.session.close()
        if self.drops.counts:
            self.log.info("dropped inputs: %s", dict(self.drops.counts))


def _is_matching(entity: Any) -> bool:
    """``entity.matching_status.matching``: a MatchingStatus at run time, whatever the stubs say."""
    return bool(entity.matching_status.matching)


def _parameters(query: Any) -> dict[str, str]:
    text = str(query.parameters)
    out: dict[str, str] = {}
    for part in text.split(";") if text else []:
        if not part:
            continue
        k, _, v = part.partition("=")
        out[k] = v
    return out


def node_stats(session: zenoh.Session, ns: str, node: str,
               timeout_s: float = 5.0) -> dict[str, Any] | None:
    """A node's counters (:meth:`Node.stats`, on ``{ns}/@node/{name}/stats``), or None
    when it does not answer within ``timeout_s``."""
    for reply in session.get(keys.stats_key(ns, node), timeout=timeout_s):
        if reply.ok is not None:
            try:
                return dict(json.loads(reply.ok.payload.to_bytes()))
            except (ValueError, TypeError):
                return None
    return None


def call(
    session: zenoh.Session,
    ns: str,
    service: keys.Service,
    params: Mapping[str, Any] | None = None,
    request: Any = None,
    timeout_s: float = 10.0,
) -> Any:
    """Query ``service`` once and return the decoded reply message.

    Raises :class:`ServiceError` on an error reply, no reply within ``timeout_s``, or a
    reply that does not decode.
    """
    selector = service.key(ns)
    if params:
        selector += "?" + ";".join(f"{k}={v}" for k, v in params.items())
    kwargs: dict[str, Any] = {"timeout": timeout_s}
    if service.request_type is not None:
        if request is None:
            raise TypeError(f"{selector} needs a {service.request_type} request")
        kwargs["payload"] = messages.encode(request, service.request_type)
        kwargs["encoding"] = encoding_for(service.request_type)
    for reply in session.get(selector, **kwargs):
        if reply.ok is not None:
            try:
                return messages.decode(reply.ok.payload.to_bytes(), service.reply_type)
            except messages.MessageError as exc:
                raise ServiceError(f"{selector}: {exc}") from exc
        err = reply.err
        raise ServiceError(f"{selector}: {err.payload.to_string() if err is not None else 'error'}")
    raise ServiceError(f"{selector}: no reply (no node serves it, or none answered within {timeout_s} s)")


def wait_for_service(session: zenoh.Session, ns: str, service: keys.Service,
                     timeout_s: float = 10.0) -> None:
    """Block until some queryable serves ``service`` (a querier's matching status)."""
    querier = session.declare_querier(service.key(ns))
    try:
        deadline = time.monotonic() + timeout_s
        while not _is_matching(querier):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{service.key(ns)} not served after {timeout_s} s")
            time.sleep(0.01)
    finally:
        querier.undeclare()


def wait_until_matched(entity: Any, timeout_s: float = 10.0) -> None:
    """Block until a publisher or querier has a match (its matching status), or raise
    TimeoutError."""
    deadline = time.monotonic() + timeout_s
    while not _is_matching(entity):
        if time.monotonic() > deadline:
            raise TimeoutError(f"no match after {timeout_s} s")
        time.sleep(0.01)


def wait_for_nodes(session: zenoh.Session, ns: str, names: list[str], timeout_s: float = 20.0) -> None:
    """Block until every named node's liveliness token is present (no sleeps)."""
    wanted = {keys.liveliness_key(ns, n) for n in names}
    seen: set[str] = set()
    done = threading.Event()
    lock = threading.Lock()

    def on_token(sample: Any) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                seen.add(str(sample.key_expr))
                if wanted <= seen:
                    done.set()

    sub = session.liveliness().declare_subscriber(keys.liveliness_pattern(ns), on_token, history=True)
    try:
        if not done.wait(timeout_s):
            raise TimeoutError(f"nodes not alive after {timeout_s} s: {sorted(wanted - seen)}")
    finally:
        sub.undeclare()


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now, so that runs can go side by side."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
