"""Every node's log records on ``{ns}/rosout`` as ``rcl_interfaces/msg/Log``.

:class:`RosoutHandler` is a :class:`logging.Handler` on the node's logger
(``fremen_nav.{name}``, so the loggers below it, e.g. ``fremen_nav.driver.laser``, are
included). ``emit`` only appends a small tuple to a bounded queue and never blocks; one
worker thread turns the records into messages and publishes them. A record is dropped
and counted (``dropped``) when the queue is full or the rate limit is spent, so a node
that logs in a tight loop cannot flood the bus or stall. Records emitted on the worker
thread itself (Zenoh or the encoder logging while it publishes) are ignored, so
publishing never recurses into the handler.

Python's levels and ROS 2's coincide (DEBUG 10, INFO 20, WARN 30, ERROR 40, FATAL 50);
others are rounded down to one of these.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from nodes.runtime import messages

ROS_LEVELS = (10, 20, 30, 40, 50)


def ros_level(levelno: int) -> int:
    """The ROS 2 log level (uint8) of a Python level: the highest ROS level not above it."""
    below = [lv for lv in ROS_LEVELS if lv <= levelno]
    return below[-1] if below else ROS_LEVELS[0]


class RosoutHandler(logging.Handler):
    """Queues log records and publishes them from a worker thread.

    Args:
        put: publishes one ``rcl_interfaces/msg/Log`` message (may be slow; never called
            from ``emit``).
        now: the node's clock, Unix seconds, for the records' stamps.
        node_name: the ``name`` field, as ROS 2 sets it to the node's name.
        max_queue: records waiting to be published; beyond it they are dropped.
        max_rate_hz: records published per second of wall time, on average; a burst of
            up to ``max_queue`` records passes.
    """

    def __init__(self, put: Callable[[Any], object], now: Callable[[], float], node_name: str,
                 max_queue: int = 1000, max_rate_hz: float = 200.0) -> None:
        super().__init__(logging.DEBUG)
        self._put = put
        self._now = now
        self._name = node_name
        self._max_queue = max_queue
        self._rate = max_rate_hz
        self._queue: collections.deque[tuple[float, int, str, str, str, str, int]] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False
        self.dropped = 0
        self.published = 0
        #: The last record at WARN or above: stamp_s, level (ROS), logger, first line.
        self.last_warning: dict[str, Any] | None = None
        self._tokens = float(max_queue)
        self._worker = threading.Thread(target=self._run, name=f"{node_name}-rosout", daemon=True)
        self._worker.start()

    def emit(self, record: logging.LogRecord) -> None:
        if threading.current_thread() is self._worker:
            return
        try:
            text = record.getMessage()
            if record.exc_info and record.exc_info[0] is not None:
                text = f"{text}\n{logging.Formatter().formatException(record.exc_info)}"
            item = (self._now(), ros_level(record.levelno), record.name, text,
                    record.pathname, record.funcName, record.lineno)
        except Exception:
            self.dropped += 1
            return
        if item[1] >= logging.WARNING:
            self.last_warning = {"stamp_s": item[0], "level": item[1],
                                 "logger": item[2].removeprefix("fremen_nav."),
                                 "msg": text.split("\n", 1)[0]}
        with self._cond:
            if self._closed or len(self._queue) >= self._max_queue:
                self.dropped += 1
                return
            self._queue.append(item)
            self._cond.notify()

    def _run(self) -> None:
        log_cls = messages.msg_class("rcl_interfaces/msg/Log")
        last = time.monotonic()
        while True:
            with self._cond:
                while not self._queue and not self._closed:
                    self._cond.wait(0.5)
                if not self._queue and self._closed:
                    return
                item = self._queue.popleft()
            now = time.monotonic()
            self._tokens = min(float(self._max_queue), self._tokens + (now - last) * self._rate)
            last = now
            if self._tokens < 1.0:
                self.dropped += 1
                continue
            self._tokens -= 1.0
            t, level, name, text, path, func, line = item
            try:
                self._put(log_cls(stamp=messages.stamp(max(t, 0.0)), level=level,
                                  name=name.removeprefix("fremen_nav."),
                                  msg=text, file=path or "", function=func or "",
                                  line=max(0, int(line or 0))))
                self.published += 1
            except Exception:
                # The session may be closing; a log line is not worth a crash.
                self.dropped += 1

    def close(self, timeout_s: float = 1.0) -> None:
        """Publish what is queued (for up to ``timeout_s``), then stop the worker."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        if threading.current_thread() is not self._worker:
            self._worker.join(timeout_s)
        super().close()


def install(logger: logging.Logger, put: Callable[[Any], object], now: Callable[[], float],
            node_name: str) -> RosoutHandler:
    """Attach a :class:`RosoutHandler` to ``logger``; :meth:`RosoutHandler.close` and
    ``logger.removeHandler`` undo it."""
    handler = RosoutHandler(put, now, node_name)
    logger.addHandler(handler)
    return handler
