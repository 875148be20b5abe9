"""CDR messages and the key registry (nodes/messages.py, nodes/keys.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nodes.runtime import keys, messages


def test_every_registered_key_has_a_known_type():
    for t in keys.TOPICS:
        messages.msg_class(t.msgtype)
    for s in keys.SERVICES:
        messages.msg_class(s.reply_type)
        if s.request_type:
            messages.msg_class(s.request_type)
    suffixes = [t.suffix for t in keys.TOPICS] + [s.suffix for s in keys.SERVICES]
    assert len(suffixes) == len(set(suffixes))
    assert keys.MAP.key("robot") == "robot/map"
    assert keys.liveliness_key("robot", "map_server") == "robot/@node/map_server"


def test_occupancy_grid_round_trip_from_probabilities():
    p = np.array([[0.0, 0.504, np.nan], [1.0, 0.25, 0.996]])
    msg = messages.occupancy_grid(p, 0.05, (1.0, -2.0, math.pi / 2), 1458518400.25)
    data = messages.encode(msg, keys.MAP.msgtype)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header
    cells, res, origin, t = messages.grid_of(messages.decode(data, keys.MAP.msgtype))
    np.testing.assert_array_equal(cells, [[0, 50, -1], [100, 25, 100]])
    assert res == pytest.approx(0.05)
    np.testing.assert_allclose(origin, (1.0, -2.0, math.pi / 2), atol=1e-9)
    assert t == pytest.approx(1458518400.25)


def test_own_types_round_trip():
    cls = messages.msg_class(messages.own_type("IntegrationResult"))
    msg = cls(header=messages.header(1.5, "map"), map_stamp=messages.stamp(1.0), accepted=False,
              score=0.7, unexplained=0.7, missing=0.1, reason="anomalous", promoted=0,
              hypothesis_maps=1, cells_observed=42, maps_integrated=3)
    back = messages.decode(messages.encode(msg, msg.__msgtype__), msg.__msgtype__)
    assert (back.accepted, back.score, back.reason, back.cells_observed) == (False, 0.7, "anomalous", 42)


def test_encoding_a_message_as_another_type_is_refused():
    msg = messages.occupancy_grid(np.zeros((1, 1), np.int8), 0.1, (0, 0, 0), 0.0)
    with pytest.raises(TypeError, match="refusing"):
        messages.encode(msg, "sensor_msgs/msg/LaserScan")


def test_grid_with_inconsistent_size_is_rejected():
    msg = messages.occupancy_grid(np.zeros((2, 2), np.int8), 0.1, (0, 0, 0), 0.0)
    msg.info.width = 3
    with pytest.raises(messages.MessageError, match="cells for 3x2"):
        messages.grid_of(msg)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.sampled_from([keys.MAP.msgtype, keys.SCAN.msgtype,
                                                  messages.own_type("NavStatus")]))
def test_garbage_payloads_raise_only_message_error(data, typename):
    try:
        messages.decode(data, typename)
    except messages.MessageError:
        pass


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(-10.0, 10.0)),
                max_size=40),
       st.text(max_size=12).filter(lambda s: "\0" not in s),
       st.floats(0.0, 2.0**31 - 2))
def test_the_fast_pose_array_writer_is_what_rosbags_reads(
        poses: list[tuple[float, float, float]], frame: str, t: float) -> None:
    a = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    fast = messages.pose_array_cdr(t, frame, a)
    ref = messages.encode(messages.msg_class("geometry_msgs/msg/PoseArray")(
        header=messages.header(t, frame), poses=[messages.pose(*p) for p in poses]),
        keys.PARTICLES.msgtype)
    assert len(fast) == len(ref)
    msg = messages.decode(fast, keys.PARTICLES.msgtype)
    assert msg.header.frame_id == frame
    assert messages.stamp_to_s(msg.header.stamp) == messages.stamp_to_s(messages.stamp(t))
    assert len(msg.poses) == len(poses)
    for got, (x, y, yaw) in zip(msg.poses, poses, strict=True):
        assert (got.position.x, got.position.y, got.position.z) == (x, y, 0.0)
        assert abs(math.remainder(messages.yaw_of(got.orientation) - yaw, 2 * math.pi)) < 1e-9
