"""Bad input on every subscribed key of the whole stack (``fremen-nav up``, every node its
own process): malformed CDR, a message of another type, a payload over the key's size
limit, sensor stamps far in the past and the future, NaN, infinities, empty arrays and
random field values. Each is counted against its key by every node that subscribes to
it (the node's stats), no node dies or restarts, and the saved grid does not change.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from nodes.apps.demo import seed_floor_plan
from nodes.bench.fuzz import random_message
from nodes.runtime import keys, messages
from nodes.runtime.config import load_stack
from nodes.runtime.node import encoding_for, free_tcp_port, wait_for_nodes, zenoh_config
from tests.helpers import REPO, wait_until
from tests.nodes.faults import Probe, up

pytestmark = pytest.mark.system

NS = "b"
START = (5.0, 9.75, 0.0)
NAMES = ["sim", "driver", "map_server", "localiser", "mapper", "planner", "patrol"]
LIMITS = {"map": 2 << 20, "patrol_map": 2 << 20, "map/integrate": 2 << 20}
N_RANDOM = 10
RESULTS: dict[str, dict[str, dict[str, int]]] = {}


class Stack:
    def __init__(self, tmp: Path, probe: Probe) -> None:
        self.tmp, self.probe = tmp, probe
        self.grid = tmp / "office.fremen"
        self.pids = {n: probe.pid(n) for n in NAMES}
        self.subscribers: dict[str, list[str]] = collections.defaultdict(list)
        for n in NAMES:
            stats = probe.stats(n)
            assert stats is not None
            for key in stats["subscribed"]:
                self.subscribers[key].append(n)

    def drops(self, node: str, key: str) -> collections.Counter[str]:
        stats = self.probe.stats(node)
        assert stats is not None, f"{node} no longer answers"
        return collections.Counter({d["reason"]: d["count"] for d in stats["drops_by_key"]
                                    if d["key"] == key})


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = tmp_path_factory.mktemp("bad")
    can_port, laser_port = free_tcp_port(), free_tcp_port()
    doc: dict[str, Any] = {
        "namespace": NS, "use_sim_time": True, "log_level": "info",
        "zenoh": {"router_listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]},
        "max_message_bytes": LIMITS, "stamp_window_s": [60.0, 5.0],
        "nodes": {
            "sim": {"world_path": str(REPO / "configs" / "office.yaml"),
                    "start_time": "2016-03-09T10:00:00", "start_pose": list(START),
                    "can_port": can_port, "laser_port": laser_port},
            "driver": {"can": {"interface": "socketcand", "port": can_port},
                       "laser": {"port": laser_port, "range_max_m": 10.0, "skip": 3}},
            "map_server": {"grid_path": str(tmp / "office.fremen"),
                           "seed_map_yaml": str(seed_floor_plan(tmp)[0]),
                           "seed_time": "2016-03-09T09:00:00", "publish_period_s": 0.0},
            "localiser": {"initial_pose": list(START), "particles_period_s": -1.0},
            "mapper": {"mode": "patrol"},
            "planner": {},
            # No patrol is due while the test runs.
            "patrol": {"waypoints": [[7.0, 9.75, 0.0]], "schedule": {"times_h": [23.0]}},
        },
    }
    config = tmp / "stack.yaml"
    config.write_text(yaml.safe_dump(doc))
    with up(config, tmp / "stack.log"):
        session = zenoh.open(zenoh_config(load_stack(config).zenoh))
        probe = Probe(session, NS)
        try:
            wait_for_nodes(session, NS, NAMES, timeout_s=90)
            wait_until(lambda: probe.get("clock") is not None and probe.get("pose") is not None,
                       60, "the clock and a pose")
            yield Stack(tmp, probe)
        finally:
            probe.close()
            session.close()
    if RESULTS:
        print("\nbad input: drops counted per (key, node)")
        for key, per_node in sorted(RESULTS.items()):
            for node, counts in sorted(per_node.items()):
                print(f"  {key:<22} {node:<11} {dict(sorted(counts.items()))}")


def poison(typename: str, value: float, t_s: float) -> Any:
    """A message of ``typename`` with every float ``value``, every sequence empty and
    every header stamped ``t_s``."""
    store = messages.typestore()
    _, fields = store.fielddefs[typename]
    kwargs: dict[str, Any] = {}
    for name, (kind, rest) in fields:
        kind = int(kind)
        if kind == 1:
            base = rest[0]
            kwargs[name] = ("" if base == "string" else False if base == "bool" else
                            value if base.startswith("float") else 0)
        elif kind == 2:
            kwargs[name] = (messages.header(t_s, "map") if rest == "std_msgs/msg/Header"
                            else poison(rest, value, t_s))
        elif kind == 4:
            sub = rest[0]
            if int(sub[0]) == 1 and sub[1][0] != "string":
                dt = {"float32": np.float32, "float64": np.float64}.get(sub[1][0], np.int8)
                kwargs[name] = np.zeros(0, dt) if sub[1][0] not in ("uint8", "int8") else \
                    np.zeros(0, np.uint8 if sub[1][0] == "uint8" else np.int8)
            else:
                kwargs[name] = []
        else:  # a fixed-size array: the right size, every element the value
            sub, size = rest
            if int(sub[0]) == 1 and sub[1][0].startswith("float"):
                kwargs[name] = np.full(size, value)
            else:
                kwargs[name] = [poison(sub[1], value, t_s) for _ in range(size)]
    return store.types[typename](**kwargs)


def other_type(topic: keys.Topic) -> str:
    return next(t.msgtype for t in keys.TOPICS if t.msgtype != topic.msgtype)


def with_stamp(topic: keys.Topic, t_s: float) -> bytes:
    msg = poison(topic.msgtype, 0.0, t_s)
    return messages.encode(msg, topic.msgtype)


@pytest.mark.parametrize("topic", keys.TOPICS, ids=lambda t: t.suffix)
def test_bad_input_is_counted_and_no_node_dies(stack: Stack, topic: keys.Topic) -> None:
    probe = stack.probe
    key = topic.key(NS)
    nodes = stack.subscribers.get(key, [])
    if not nodes:
        pytest.skip(f"no node subscribes to {key}")
    saved = stack.grid.read_bytes()
    before = {n: stack.drops(n, key) for n in nodes}
    enc = encoding_for(topic.msgtype)
    limit = LIMITS.get(topic.suffix, topic.max_bytes)
    t = probe.sim_time()
    sends: list[tuple[bytes, Any]] = [
        (b"\x00\x01\x00\x00\xde\xad", enc),
        (messages.encode(poison(other_type(topic), 0.0, t), other_type(topic)),
         encoding_for(other_type(topic))),
        (b"\x00\x01\x00\x00" + bytes(limit), enc),
    ]
    expected = {"malformed": 1, "wrong_type": 1, "oversize": 1}
    if topic.live:
        sends += [(with_stamp(topic, t - 3600.0), enc), (with_stamp(topic, t + 3600.0), enc)]
        expected |= {"stale_stamp": 1, "future_stamp": 1}
    for value in (np.nan, np.inf, -np.inf):
        sends.append((messages.encode(poison(topic.msgtype, value, t), topic.msgtype), enc))
    rng = np.random.default_rng(len(key))
    for _ in range(N_RANDOM):
        msg = random_message(topic.msgtype, rng)
        if hasattr(msg, "header"):
            msg.header.stamp = messages.stamp(t)
        try:
            sends.append((messages.encode(msg, topic.msgtype), enc))
        except messages.MessageError:
            continue
    for payload, encoding in sends:
        # Blocking, not Zenoh's default of dropping under congestion: a burst of 1 MB
        # payloads on a key the driver also streams could otherwise be dropped in
        # transit on a loaded machine, before any node could count it.
        probe.session.put(key, payload, encoding=encoding,
                          congestion_control=zenoh.CongestionControl.BLOCK)

    def counted() -> bool:
        return all(stack.drops(n, key)[r] - before[n][r] >= k
                   for n in nodes for r, k in expected.items())

    wait_until(counted, 30, f"every subscriber of {key} counting {sorted(expected)}")
    RESULTS[key] = {n: dict(stack.drops(n, key) - before[n]) for n in nodes}
    assert not any("handler_error" in c for c in RESULTS[key].values()), RESULTS[key]
    assert {n: probe.pid(n) for n in NAMES} == stack.pids, "a node died and was restarted"
    assert stack.grid.read_bytes() == saved


def test_every_subscribed_key_is_a_registered_topic(stack: Stack) -> None:
    assert set(stack.subscribers) <= {t.key(NS) for t in keys.TOPICS}
    # The stack listens to most of its keys: a drop in this set means a node lost one.
    assert len(stack.subscribers) >= 12, sorted(stack.subscribers)


def _latest_map(probe: Probe) -> Any:
    for reply in probe.session.get(keys.MAP.key(NS), timeout=10.0):
        if reply.ok is not None:
            return messages.decode(reply.ok.payload.to_bytes(), keys.MAP.msgtype)
    raise AssertionError("no map is published")


def test_a_patrol_map_of_another_geometry_is_refused_with_the_reason(stack: Stack) -> None:
    probe = stack.probe
    saved = stack.grid.read_bytes()
    events: list[Any] = []
    sub = probe.session.declare_subscriber(keys.MAP_EVENTS.key(NS), lambda s: events.append(
        messages.decode(s.payload.to_bytes(), keys.MAP_EVENTS.msgtype)))
    try:
        t = probe.sim_time()
        g = messages.grid_of(probe.get("map") or _latest_map(probe))
        shape, res0, origin0 = g[0].shape, g[1], g[2]
        wrong = ((shape, 2 * res0, origin0), (shape, res0, (origin0[0] + 1.0, origin0[1], 0.0)),
                 ((shape[0] - 4, shape[1]), res0, origin0))
        for i, (shape, res, origin) in enumerate(wrong):
            grid = messages.occupancy_grid(np.zeros(shape, np.int8), res, origin, t + i)
            probe.session.put(keys.PATROL_MAP.key(NS),
                              messages.encode(grid, keys.PATROL_MAP.msgtype),
                              encoding=encoding_for(keys.PATROL_MAP.msgtype))
        wait_until(lambda: len(events) >= 3, 30, "the verdicts")
    finally:
        sub.undeclare()
    assert not any(e.accepted for e in events)
    assert all("refused" in e.reason for e in events), [e.reason for e in events]
    print("refused:", [e.reason for e in events])
    assert stack.grid.read_bytes() == saved
    assert {n: probe.pid(n) for n in NAMES} == stack.pids


def test_bad_requests_to_the_map_services_get_an_error_naming_what_is_wrong(stack: Stack) -> None:
    probe = stack.probe
    saved = stack.grid.read_bytes()
    key = keys.MAP_INTEGRATE.key(NS)
    grid_type = keys.MAP_INTEGRATE.request_type
    assert grid_type is not None
    pose = messages.encode(poison(keys.POSE.msgtype, 0.0, probe.sim_time()), keys.POSE.msgtype)
    for payload, encoding, reason in (
            (b"\x00\x01\x00\x00junk", encoding_for(grid_type), "malformed"),
            (pose, encoding_for(keys.POSE.msgtype), "takes nav_msgs/msg/OccupancyGrid"),
            (b"\x00\x01\x00\x00" + bytes(LIMITS["map/integrate"]), encoding_for(grid_type),
             "the limit is"),
            (messages.encode(poison(grid_type, np.nan, probe.sim_time()), grid_type),
             encoding_for(grid_type), "")):
        replies = list(probe.session.get(key, payload=payload, encoding=encoding, timeout=20))
        assert replies, f"no reply for {reason!r}"
        r = replies[0]
        if r.err is not None:
            assert reason in r.err.payload.to_string(), r.err.payload.to_string()
        else:  # a well-formed but empty map: judged and refused, with its reason
            res = messages.decode(r.ok.payload.to_bytes(), keys.MAP_INTEGRATE.reply_type)
            assert not res.accepted and res.reason, res
    assert stack.grid.read_bytes() == saved
    assert {n: probe.pid(n) for n in NAMES} == stack.pids
