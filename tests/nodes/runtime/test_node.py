"""The node runtime on loopback Zenoh (nodes/runtime.py)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import zenoh

from nodes.runtime import keys, messages
from nodes.runtime.node import Node, encoding_for, wait_for_nodes, wait_for_service


def twist():
    v = messages.msg_class("geometry_msgs/msg/Vector3")
    return messages.msg_class("geometry_msgs/msg/Twist")(linear=v(x=0.1, y=0.0, z=0.0),
                                                         angular=v(x=0.0, y=0.0, z=0.2))


def grid_msg(value: int = 0, t: float = 100.0):
    return messages.occupancy_grid(np.full((2, 3), value, np.int8), 0.1, (0.0, 0.0, 0.0), t)


@pytest.fixture
def node(router, stack):
    n = Node("tester", stack)
    n.announce()
    yield n
    n.close()


def test_liveliness_token_is_declared(node, client):
    wait_for_nodes(client, "t", ["tester"], timeout_s=10)


def test_publishing_or_subscribing_the_wrong_type_is_refused(node):
    pub = node.publisher(keys.MAP)
    with pytest.raises(TypeError, match="refusing"):
        pub.put(twist())
    with pytest.raises(TypeError, match="carries nav_msgs/msg/OccupancyGrid"):
        node.subscribe(keys.MAP, lambda m: None, msgtype="geometry_msgs/msg/Twist")


def test_bad_samples_are_counted_and_dropped_good_ones_delivered(node, client):
    got: list = []
    done = threading.Event()

    def on_map(msg):
        got.append(msg)
        done.set()

    node.subscribe(keys.MAP, on_map)
    key = keys.MAP.key("t")
    pub = client.declare_publisher(key)
    # Wait until the subscriber is matched, rather than sleeping.
    deadline = threading.Event()
    for _ in range(100):
        if pub.matching_status.matching:
            break
        deadline.wait(0.05)
    client.put(key, b"\x00\x01\x00\x00garbage", encoding=encoding_for(keys.MAP.msgtype))
    client.put(key, messages.encode(twist(), "geometry_msgs/msg/Twist"),
               encoding=encoding_for("geometry_msgs/msg/Twist"))
    client.put(key, messages.encode(grid_msg(100), keys.MAP.msgtype),
               encoding=encoding_for(keys.MAP.msgtype))
    assert done.wait(10)
    assert messages.grid_of(got[0])[0].max() == 100
    assert node.drops.counts["malformed"] == 1
    assert node.drops.counts["wrong_type"] == 1
    pub.undeclare()


def test_a_failing_handler_is_counted_not_fatal(node, client):
    calls = threading.Event()

    def broken(_msg):
        calls.set()
        raise RuntimeError("boom")

    node.subscribe(keys.MAP, broken)
    pub = node.publisher(keys.MAP)
    for _ in range(100):
        if pub.matching():
            break
        threading.Event().wait(0.05)
    pub.put(grid_msg())
    assert calls.wait(10)
    for _ in range(100):
        if node.drops.counts["handler_error"]:
            break
        threading.Event().wait(0.02)
    assert node.drops.counts["handler_error"] == 1


def test_late_joiner_gets_the_last_latched_map(router, stack, node):
    pub = node.publisher(keys.MAP, latched=True)
    pub.put(grid_msg(7, t=1.0))
    pub.put(grid_msg(42, t=2.0))
    late = Node("late", stack)
    try:
        got: list = []
        done = threading.Event()

        def on_map(msg):
            got.append(msg)
            done.set()

        late.subscribe(keys.MAP, on_map, latched=True)
        assert done.wait(10)
        assert messages.grid_of(got[0])[0][0, 0] == 42
    finally:
        late.close()


def test_a_latched_sample_missed_on_both_paths_is_fetched_again(router, stack, node):
    """The joiner's first query reaches the publisher before it has a sample, and the
    sample's put is missed (here: never sent, only kept for queries): asking again
    later still gets it."""
    pub = node.publisher(keys.MAP, latched=True)
    late = Node("late", stack)
    try:
        done = threading.Event()
        got: list = []

        def on_map(msg):
            got.append(msg)
            done.set()

        late.subscribe(keys.MAP, on_map, latched=True)
        assert not done.wait(1.0)  # the first query found nothing
        with pub._lock:
            pub._last = messages.encode(grid_msg(9, t=3.0), keys.MAP.msgtype)
        assert done.wait(15)
        assert messages.grid_of(got[0])[0][0, 0] == 9
    finally:
        late.close()


def test_plain_zenoh_client_can_get_the_latched_map(node, client):
    pub = node.publisher(keys.MAP, latched=True)
    pub.put(grid_msg(9))
    # Synchronise on the queryable reaching the client through the router.
    querier = client.declare_querier(keys.MAP.key("t"))
    for _ in range(200):
        if querier.matching_status.matching:
            break
        threading.Event().wait(0.02)
    querier.undeclare()
    replies = list(client.get(keys.MAP.key("t"), timeout=5))
    assert replies and replies[0].ok is not None
    sample = replies[0].ok
    assert str(sample.encoding) == "application/cdr;nav_msgs/msg/OccupancyGrid"
    assert messages.decode(sample.payload.to_bytes(), keys.MAP.msgtype).data[0] == 9


def test_service_errors_are_replied_not_raised(node, client):
    from nodes.runtime.node import ServiceError, call

    def handler(params, _req):
        if "boom" in params:
            raise ValueError("bad parameter boom")
        return grid_msg(int(params.get("v", "0")))

    node.serve(keys.MAP_PREDICT, handler)
    wait_for_service(client, "t", keys.MAP_PREDICT)
    msg = call(client, "t", keys.MAP_PREDICT, {"v": 5})
    assert msg.data[0] == 5
    with pytest.raises(ServiceError, match="bad parameter boom"):
        call(client, "t", keys.MAP_PREDICT, {"boom": 1})
    assert isinstance(client, zenoh.Session)


def test_a_reply_that_cannot_be_encoded_is_an_error_not_a_dead_service(node, client):
    from nodes.runtime.node import ServiceError, call

    def handler(params, _req):
        return grid_msg(t=float(params["t"]))  # a stamp beyond int32 seconds won't encode

    node.serve(keys.MAP_PREDICT, handler)
    wait_for_service(client, "t", keys.MAP_PREDICT)
    with pytest.raises(ServiceError):
        call(client, "t", keys.MAP_PREDICT, {"t": "1e10"})
    assert call(client, "t", keys.MAP_PREDICT, {"t": "5"}).header.stamp.sec == 5


def _clock(t: float):
    return messages.msg_class("rosgraph_msgs/msg/Clock")(clock=messages.stamp(t))


def test_timer_runs_on_sim_time_once_per_period_and_survives_jumps(router, stack):
    import dataclasses

    from tests.helpers import wait_until

    sim = Node("simtimer", dataclasses.replace(stack, use_sim_time=True))
    fired: list[float] = []

    def tick(now: float) -> None:
        fired.append(now)
        if len(fired) == 2:
            raise RuntimeError("a failing tick must not stop the timer")

    sim.timer(1.0, tick, "tick")
    pub = Node("clock", stack)
    clock = pub.publisher(keys.CLOCK)
    try:
        wait_until(clock.matching, what="the clock subscriber")
        # 0.25 s steps of sim time: the timer fires at 100, 101, 102 and 103.
        for i in range(13):
            clock.put(_clock(100.0 + 0.25 * i))
            wait_until(lambda i=i: sim.now() == 100.0 + 0.25 * i, what="clock sample")
        wait_until(lambda: len(fired) >= 4, what="four ticks")
        assert fired[:4] == [100.0, 101.0, 102.0, 103.0]
        assert sim.drops.counts["handler_error"] == 1
        # A warp fires once; a jump back restarts the schedule.
        clock.put(_clock(500.0))
        wait_until(lambda: fired[-1] == 500.0, what="tick after the warp")
        clock.put(_clock(50.0))
        wait_until(lambda: fired[-1] == 50.0, what="tick after the jump back")
        assert fired.count(500.0) == 1
    finally:
        sim.close()
        pub.close()


def test_inbox_keeps_the_newest_or_queues_in_order(node):
    from nodes.runtime.inputs import Mailbox

    latest: Mailbox[int] = Mailbox()
    assert latest.put(1) and latest.put(2)
    assert latest.replaced == 1 and latest.get(0.0) == 2 and latest.get(0.0) is None
    queue: Mailbox[int] = Mailbox(capacity=2)
    assert queue.put(1) and queue.put(2) and not queue.put(3)
    assert [queue.get(0.0), queue.get(0.0)] == [1, 2]


def test_inbox_handles_messages_on_a_worker(node, client):
    from tests.helpers import wait_until

    got: list = []
    node.inbox(keys.MAP, got.append, latest=False)
    pub = client.declare_publisher(keys.MAP.key("t"))
    wait_until(lambda: pub.matching_status.matching, what="the inbox subscriber")
    for v in range(5):
        pub.put(messages.encode(grid_msg(v), keys.MAP.msgtype),
                encoding=encoding_for(keys.MAP.msgtype))
    wait_until(lambda: len(got) == 5, what="five maps")
    assert [int(m.data[0]) for m in got] == [0, 1, 2, 3, 4]
