"""The map server as a real process behind ``fremen-nav up`` (two processes, loopback)."""

from __future__ import annotations

import signal
import threading

import numpy as np
import pytest
import zenoh

from fremen.gate import GateConfig
from fremen.grid import FremenGrid
from nodes.runtime import keys, messages
from nodes.runtime.config import ZenohConfig
from nodes.runtime.node import ServiceError, call, wait_for_nodes, zenoh_config
from tests.helpers import launched, write_stack

pytestmark = pytest.mark.system

T0 = 1457337600.0  # Mon 2016-03-07 08:00 UTC
SHAPE = (20, 30)
ORIGIN = (-1.0, -1.5, 0.0)


def office(t: float, shift: int = 0) -> np.ndarray:
    m = np.zeros(SHAPE, np.int8)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = 100
    m[:, 15] = 100
    hour = (t % 86400) / 3600
    m[8:12, 15] = 0 if 8 <= hour < 18 else 100  # a door open in working hours
    return np.roll(m, shift, axis=1)


def grid_msg(cells, t, origin=ORIGIN, resolution=0.05):
    return messages.occupancy_grid(cells, resolution, origin, t)


@pytest.fixture
def server(tmp_path, endpoint):
    cfg = write_stack(tmp_path / "stack.yaml", endpoint, {
        "map_server": {
            "grid_path": str(tmp_path / "grid.fremen"),
            "shape_hw": list(SHAPE),
            "resolution_m": 0.05,
            "origin": list(ORIGIN),
            "publish_period_s": 0.0,
            "gate": {"min_observed_cells": 10, "promote_after": 2},
        }
    })
    with launched(cfg) as proc:
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        try:
            wait_for_nodes(session, "t", ["map_server"], timeout_s=60)
            yield session, proc, tmp_path
        finally:
            session.close()


def test_integrate_and_predict_through_the_keys(server):
    session, _, tmp_path = server
    times = T0 + np.arange(0, 4 * 86400, 3 * 3600.0)
    for t in times:
        r = call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(t), t))
        assert r.accepted, r.reason
    # The file on disk holds every accepted map.
    assert FremenGrid.load(tmp_path / "grid.fremen").maps_integrated == times.size
    day = T0 + 7 * 86400 + 4 * 3600  # a later Monday, 12:00
    night = day + 12 * 3600
    p_day = messages.grid_of(call(session, "t", keys.MAP_PREDICT, {"t": f"{day:.0f}"}))
    p_night = messages.grid_of(call(session, "t", keys.MAP_PREDICT,
                                    {"t": "2016-03-15T00:00:00+00:00", "order": 2}))
    cells, res, origin, stamp = p_day
    assert cells.shape == SHAPE and res == pytest.approx(0.05)
    np.testing.assert_allclose(origin, ORIGIN, atol=1e-9)
    assert stamp == pytest.approx(day)
    assert cells[10, 15] < 50 < p_night[0][10, 15]
    static = messages.grid_of(call(session, "t", keys.MAP_PREDICT, {"t": f"{night:.0f}",
                                                                    "model": "static"}))[0]
    assert static[10, 15] == 0  # the first map was taken with the door open
    avg = messages.grid_of(call(session, "t", keys.MAP_PREDICT, {"t": "0", "model": "averaged"}))[0]
    assert 0 < avg[10, 15] < 100


def test_anomalous_and_mismatched_maps_are_rejected_with_reasons(server):
    session, _, _ = server
    assert call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(T0), T0)).accepted
    r = call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(T0 + 60, shift=4), T0 + 60))
    assert not r.accepted and r.score > GateConfig().max_score and "anomalous" in r.reason
    r = call(session, "t", keys.MAP_INTEGRATE,
             request=grid_msg(office(T0 + 120), T0 + 120, resolution=0.1))
    assert not r.accepted and "resolution" in r.reason
    r = call(session, "t", keys.MAP_INTEGRATE,
             request=grid_msg(np.zeros((5, 5), np.int8), T0 + 180))
    assert not r.accepted and "shape" in r.reason
    for params, text in [({"t": "yesterday"}, "bad time"), ({"model": "magic"}, "model must be"),
                         ({"order": "-1"}, "order must be"), ({"x": "1"}, "unknown parameter")]:
        with pytest.raises(ServiceError, match=text):
            call(session, "t", keys.MAP_PREDICT, params)


def test_map_is_published_after_integration_and_latched(server, endpoint):
    session, _, _ = server
    got = []
    done = threading.Event()

    def on_map(sample):
        got.append(messages.decode(sample.payload.to_bytes(), keys.MAP.msgtype))
        done.set()

    sub = session.declare_subscriber(keys.MAP.key("t"), on_map)
    try:
        assert call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(T0), T0)).accepted
        assert done.wait(10)
    finally:
        sub.undeclare()
    # A late joiner gets the last map by querying the key itself.
    late = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
    try:
        replies = [r.ok for r in late.get(keys.MAP.key("t"), timeout=5) if r.ok is not None]
        assert replies
        assert messages.grid_of(messages.decode(replies[0].payload.to_bytes(),
                                                keys.MAP.msgtype))[0].shape == SHAPE
    finally:
        late.close()


def test_ctrl_c_stops_every_node(server):
    session, proc, _ = server
    gone = threading.Event()

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.DELETE:
            gone.set()

    sub = session.liveliness().declare_subscriber(keys.liveliness_key("t", "map_server"), on_token)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0
    assert gone.wait(10)
    sub.undeclare()


def test_garbage_integrate_payload_gets_an_error_and_the_node_lives_on(server):
    session, proc, _ = server
    replies = list(session.get(keys.MAP_INTEGRATE.key("t"), payload=b"\x00\x01\x00\x00junk",
                               timeout=10))
    assert replies and replies[0].err is not None
    assert "malformed" in replies[0].err.payload.to_string()
    assert call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(T0), T0)).accepted
    assert proc.poll() is None


def test_state_survives_a_restart(tmp_path, endpoint):
    nodes = {"map_server": {"grid_path": str(tmp_path / "grid.fremen"), "shape_hw": list(SHAPE),
                            "resolution_m": 0.05, "origin": list(ORIGIN),
                            "publish_period_s": 0.0, "gate": {"min_observed_cells": 10}}}
    cfg = write_stack(tmp_path / "stack.yaml", endpoint, nodes)
    times = T0 + np.arange(0, 2 * 86400, 4 * 3600.0)
    before = None
    for run in range(2):
        with launched(cfg):
            session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
            try:
                wait_for_nodes(session, "t", ["map_server"], timeout_s=60)
                if run == 0:
                    for t in times:
                        assert call(session, "t", keys.MAP_INTEGRATE,
                                    request=grid_msg(office(t), t)).accepted
                pred = messages.grid_of(call(session, "t", keys.MAP_PREDICT,
                                             {"t": f"{times[-1] + 7200:.0f}"}))[0]
                # A map older than what was integrated before the restart is refused.
                late = call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(T0), T0))
            finally:
                session.close()
        assert not late.accepted and "not after" in late.reason
        if before is None:
            before = pred
        else:
            np.testing.assert_array_equal(pred, before)


def test_bad_predict_parameters_get_an_error_naming_them_and_the_service_lives_on(server):
    session, proc, _ = server
    assert call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(T0), T0)).accepted
    for params, reason in (({"t": "1e10"}, "int32"), ({"t": "soon"}, "t:"),
                           ({"t": "inf"}, "finite"), ({"order": "two"}, "order must be"),
                           ({"order": "-3"}, "order must be within"),
                           ({"model": "magic"}, "model must be"),
                           ({"when": "1"}, "unknown parameter")):
        with pytest.raises(ServiceError, match=reason):
            call(session, "t", keys.MAP_PREDICT, {"t": f"{T0:.0f}"} | params)
    assert proc.poll() is None
    assert messages.grid_of(call(session, "t", keys.MAP_PREDICT, {"t": f"{T0:.0f}"}))[0].shape == SHAPE


def test_every_integration_is_an_event_and_a_patrol_start_gets_its_map(server):
    session, _, _ = server
    events: list = []
    maps: list = []
    got = threading.Condition()

    def on(sample, into, typ):
        with got:
            into.append(messages.decode(sample.payload.to_bytes(), typ))
            got.notify_all()

    session.declare_subscriber(keys.MAP_EVENTS.key("t"),
                               lambda s: on(s, events, keys.MAP_EVENTS.msgtype))
    session.declare_subscriber(keys.MAP.key("t"), lambda s: on(s, maps, keys.MAP.msgtype))
    state_pub = session.declare_publisher(keys.PATROL_STATE.key("t"))
    for t, shift in ((T0, 0), (T0 + 600, 0), (T0 + 1200, 6)):
        call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(t, shift), t))
    with got:
        assert got.wait_for(lambda: len(events) == 3, timeout=10)
    assert [e.accepted for e in events] == [True, True, False]
    assert messages.stamp_to_s(events[2].map_stamp) == T0 + 1200
    assert events[2].score > GateConfig().max_score and events[1].maps_integrated == 2
    # A patrol starting at 09:00 is given the map predicted for 09:00, once.
    start = T0 + 3600
    cls = messages.msg_class(keys.PATROL_STATE.msgtype)
    wait = threading.Event()
    for _ in range(200):
        if state_pub.matching_status.matching:
            break
        wait.wait(0.05)
    for _ in range(2):
        state_pub.put(messages.encode(cls(header=messages.header(start, "map"), patrol_id=7,
                                          state=1, mapping=True), keys.PATROL_STATE.msgtype))
    with got:
        assert got.wait_for(
            lambda: any(messages.stamp_to_s(m.header.stamp) == start for m in maps), timeout=10)
    assert sum(messages.stamp_to_s(m.header.stamp) == start for m in maps) == 1


def test_a_read_only_store_refuses_integrations_and_keeps_the_model(tmp_path, endpoint):
    """A map counts as accepted only once it is saved; the saved model never changes."""
    store = tmp_path / "store"
    store.mkdir()
    grid = FremenGrid(SHAPE, 0.05, ORIGIN)
    grid.integrate(office(T0), T0)
    grid.save(store / "grid.fremen")
    saved = (store / "grid.fremen").read_bytes()
    cfg = write_stack(tmp_path / "stack.yaml", endpoint, {
        "map_server": {
            "grid_path": str(store / "grid.fremen"),
            "publish_period_s": 0.0,
            "gate": {"min_observed_cells": 10},
        }
    })
    store.chmod(0o555)
    try:
        with launched(cfg, unprivileged_files=True):
            session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
            try:
                wait_for_nodes(session, "t", ["map_server"], timeout_s=60)
                t1 = T0 + 3 * 3600.0
                r = call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(t1), t1))
                assert not r.accepted
                assert "grid.fremen: cannot write" in r.reason and "unchanged" in r.reason
                assert r.maps_integrated == 1
                # An anomalous map cannot be kept as a hypothesis either.
                t2 = t1 + 60
                r = call(session, "t", keys.MAP_INTEGRATE,
                         request=grid_msg(office(t2, shift=4), t2))
                assert not r.accepted and "cannot write" in r.reason
                # The model served is the saved one: predictions still work.
                p = messages.grid_of(call(session, "t", keys.MAP_PREDICT, {"t": f"{t2:.0f}"}))
                assert p[0].shape == SHAPE
                assert (store / "grid.fremen").read_bytes() == saved
                # Once the store is writable again, the same map goes in.
                store.chmod(0o755)
                r = call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(office(t1), t1))
                assert r.accepted, r.reason
                assert r.maps_integrated == 2
            finally:
                session.close()
    finally:
        store.chmod(0o755)
    assert FremenGrid.load(store / "grid.fremen").maps_integrated == 2
