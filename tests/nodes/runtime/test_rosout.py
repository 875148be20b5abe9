"""Node log records on ``{ns}/rosout`` (nodes/runtime/rosout.py)."""

from __future__ import annotations

import logging
import queue
import threading

from hypothesis import given
from hypothesis import strategies as st

from nodes.runtime import keys, messages
from nodes.runtime.node import Node
from nodes.runtime.rosout import RosoutHandler, ros_level
from tests.helpers import wait_until


@given(st.integers(0, 100))
def test_ros_levels_round_down_to_a_ros_level(levelno: int) -> None:
    lv = ros_level(levelno)
    assert lv in (10, 20, 30, 40, 50)
    assert lv <= max(levelno, 10)


def test_records_are_published_with_level_name_and_text() -> None:
    got: queue.Queue = queue.Queue()
    h = RosoutHandler(got.put, lambda: 12.5, "n1")
    log = logging.getLogger("fremen_nav.n1.part")
    log.addHandler(h)
    log.setLevel(logging.DEBUG)
    try:
        log.warning("wheel %d slipping", 2)
        msg = got.get(timeout=5)
    finally:
        log.removeHandler(h)
        h.close()
    assert msg.level == 30 and msg.msg == "wheel 2 slipping"
    assert msg.name == "n1.part" and messages.stamp_to_s(msg.stamp) == 12.5
    assert msg.function == "test_records_are_published_with_level_name_and_text"


def test_a_stalled_publisher_never_blocks_the_logger_and_drops_are_counted() -> None:
    release = threading.Event()
    published: list = []

    def slow_put(m: object) -> None:
        release.wait(10)
        published.append(m)

    h = RosoutHandler(slow_put, lambda: 0.0, "n2", max_queue=5)
    log = logging.getLogger("fremen_nav.n2")
    log.addHandler(h)
    log.setLevel(logging.INFO)
    try:
        for i in range(50):  # returns at once although nothing can be published
            log.info("line %d", i)
        assert h.dropped >= 50 - 5 - 1
    finally:
        release.set()
        log.removeHandler(h)
        h.close()
    assert 1 <= len(published) <= 6


def test_logging_from_inside_the_publisher_does_not_recurse() -> None:
    log = logging.getLogger("fremen_nav.n3")
    calls: list = []

    def chatty_put(m: object) -> None:
        calls.append(m)
        log.error("publishing %s", m)  # would loop forever if it were queued again

    h = RosoutHandler(chatty_put, lambda: 0.0, "n3")
    log.addHandler(h)
    try:
        log.error("once")
        wait_until(lambda: h.published == 1, what="the record published")
    finally:
        log.removeHandler(h)
        h.close()
    assert len(calls) == 1


def test_the_rate_limit_drops_a_flood() -> None:
    got: list = []
    h = RosoutHandler(got.append, lambda: 0.0, "n4", max_queue=10, max_rate_hz=1.0)
    log = logging.getLogger("fremen_nav.n4")
    log.addHandler(h)
    log.setLevel(logging.INFO)
    try:
        for i in range(10):
            log.info("a %d", i)
        wait_until(lambda: h.published + h.dropped == 10, what="the queue drained")
        for i in range(30):
            log.info("b %d", i)
        wait_until(lambda: h.published + h.dropped == 40, what="the flood handled")
    finally:
        log.removeHandler(h)
        h.close()
    assert h.dropped >= 20


def test_a_node_publishes_its_log_on_rosout(router, stack, client) -> None:
    got: queue.Queue = queue.Queue()
    sub = client.declare_subscriber(keys.ROSOUT.key("t"), lambda s: got.put(
        messages.decode(s.payload.to_bytes(), keys.ROSOUT.msgtype)))
    node = Node("speaker", stack)
    heard: list = []

    def say_and_listen() -> bool:
        # Until the subscription reaches the node, a record has no one to go to.
        node.log.warning("battery low")
        try:
            heard.append(got.get(timeout=0.05))
        except queue.Empty:
            return False
        return True

    try:
        wait_until(say_and_listen, what="a record on rosout")
    finally:
        node.close()
        sub.undeclare()
    assert heard[0].msg == "battery low" and heard[0].name == "speaker" and heard[0].level == 30
    assert node.rosout not in node.log.handlers
