"""Decoded views (nodes/recording/views.py): geometry and bookkeeping, without Zenoh."""

from __future__ import annotations

import math

import numpy as np
import rerun as rr
from hypothesis import example, given, settings
from hypothesis import strategies as st

from nodes.recording.views import (
    ViewConfig,
    Views,
    covariance_ellipse,
    grid_map,
    pose_array_xyyaw,
)
from nodes.runtime import keys, messages
from nodes.runtime.node import encoding_for

NS = "r"
finite = st.floats(-50, 50, allow_nan=False)
angles = st.floats(-math.pi, math.pi, allow_nan=False)


def enc(topic: keys.Topic) -> str:
    return str(encoding_for(topic.msgtype))


def encoded(topic: keys.Topic, msg: object) -> bytes:
    return messages.encode(msg, topic.msgtype)


def components(arch) -> dict:
    """An archetype's components by name, as Python values."""
    return {b.component_descriptor().component: b.as_arrow_array().to_pylist()
            for b in arch.as_component_batches()}


def positions(view) -> np.ndarray:
    return np.asarray(components(view.archetypes[0])["Points3D:positions"])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(finite, finite, angles), max_size=20), st.text(max_size=7),
       st.floats(0, 2e9, allow_nan=False))
@example([], "\x00", 0.0)  # a frame id that is a NUL: only the terminator is stripped
def test_the_fast_pose_array_reader_agrees_with_rosbags(poses, frame, t) -> None:
    m = messages
    msg = m.msg_class("geometry_msgs/msg/PoseArray")(header=m.header(t, frame),
                                                     poses=[m.pose(*p) for p in poses])
    stamp, fid, xyy = pose_array_xyyaw(encoded(keys.PARTICLES, msg))
    ref = m.decode(encoded(keys.PARTICLES, msg), keys.PARTICLES.msgtype)
    assert fid == frame and stamp == m.stamp_to_s(ref.header.stamp)
    want = np.array([[p.position.x, p.position.y, m.yaw_of(p.orientation)] for p in ref.poses]).reshape(-1, 3)
    np.testing.assert_allclose(xyy, want, atol=1e-12)


@given(st.binary(max_size=80))
def test_the_fast_pose_array_reader_refuses_garbage(data) -> None:
    try:
        pose_array_xyyaw(data)
    except messages.MessageError:
        pass


@given(st.floats(1e-4, 4.0), st.floats(1e-4, 4.0), angles, finite, finite)
def test_the_covariance_ellipse_is_the_two_sigma_contour(sx, sy, rot, x, y) -> None:
    c, s = math.cos(rot), math.sin(rot)
    r = np.array([[c, -s], [s, c]])
    cov = r @ np.diag([sx ** 2, sy ** 2]) @ r.T
    ring = covariance_ellipse((x, y), cov)
    d = ring - [x, y]
    mahal = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    np.testing.assert_allclose(mahal, 4.0, rtol=1e-6)
    np.testing.assert_allclose(ring[0], ring[-1], atol=1e-9)


def test_a_grid_map_sits_at_the_origin_with_one_cell_per_resolution() -> None:
    cells = np.array([[0, 100, -1], [50, 0, 0]], np.int8)
    g = grid_map(messages.occupancy_grid(cells, 0.25, (-2.0, 3.0, 0.5), 10.0), patrol=False)
    c = components(g)
    assert math.isclose(c["GridMap:cell_size"][0], 0.25)
    assert c["GridMap:translation"][0][:2] == [-2.0, 3.0]
    data = bytes(c["GridMap:data"][0])
    assert data == bytes([0, 100, 255, 50, 0, 0])  # row 0 first: the row at the origin


def scan_msg(t: float, ranges: np.ndarray, angle_min: float, inc: float) -> object:
    return messages.msg_class("sensor_msgs/msg/LaserScan")(
        header=messages.header(t, "laser"), angle_min=angle_min,
        angle_max=angle_min + inc * (len(ranges) - 1), angle_increment=inc, time_increment=0.0,
        scan_time=0.0, range_min=0.05, range_max=10.0, ranges=ranges.astype(np.float32),
        intensities=np.zeros(0, np.float32))


def odom_msg(t: float, x: float, y: float, yaw: float) -> object:
    from nodes.recording.synthetic import _odom

    return _odom(t, np.array([x, y, yaw]), 0.0, 0.0)


def pose_msg(t: float, x: float, y: float, yaw: float, var: float = 0.01) -> object:
    m = messages
    cov = np.zeros(36)
    cov[[0, 7, 35]] = var
    return m.msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
        header=m.header(t, "map"), pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(x, y, yaw), covariance=cov))


@settings(max_examples=40, deadline=None)
@given(st.tuples(finite, finite, angles), st.tuples(finite, finite, angles),
       st.tuples(st.floats(-1, 1), st.floats(-1, 1), angles), st.floats(0.5, 9.0))
def test_a_scan_lands_in_the_map_frame_through_map_to_odom_and_odometry(map_pose, odom0, move, rng):
    """The pose at t=100 fixes map → odom; a scan at t=101 uses the odometry at 101."""
    from fremen.localisation.common import compose, relative

    mount = (0.15, 0.05, 0.1)
    v = Views(NS, mount, ViewConfig(scan_period_s=0.0, scan_beam_step=1))
    odom1 = compose(odom0, move)
    for t, o in ((100.0, odom0), (101.0, odom1)):
        v.convert(keys.ODOM.key(NS), enc(keys.ODOM), encoded(keys.ODOM, odom_msg(t, *o)), t)
    v.convert(keys.POSE.key(NS), enc(keys.POSE), encoded(keys.POSE, pose_msg(100.0, *map_pose)), 100.0)
    ranges = np.array([rng, np.inf, rng])
    out = v.convert(keys.SCAN.key(NS), enc(keys.SCAN), encoded(keys.SCAN, scan_msg(101.0, ranges, -0.5, 0.5)), 101.0)
    assert len(out) == 1 and out[0].entity == "world/robot/scan" and out[0].t_s == 101.0
    pts = positions(out[0])
    base = compose(map_pose, relative(odom0, odom1))
    laser = compose(base, mount)
    want = [compose(laser, [0.0, 0.0, a])[:2] + rng * np.array([math.cos(laser[2] + a), math.sin(laser[2] + a)])
            for a in (-0.5, 0.5)]
    np.testing.assert_allclose(pts[:, :2], np.array(want), atol=2e-4 * max(1.0, rng))


def test_the_localisation_error_is_against_the_ground_truth_at_the_pose_stamp() -> None:
    v = Views(NS, (0.0, 0.0, 0.0))
    m = messages
    for t, x in ((10.0, 1.0), (10.1, 2.0)):
        gt = m.msg_class("geometry_msgs/msg/PoseStamped")(header=m.header(t, "map"), pose=m.pose(x, 0.0, 0.0))
        v.convert(keys.GROUND_TRUTH.key(NS), enc(keys.GROUND_TRUTH), encoded(keys.GROUND_TRUTH, gt), t)
    out = v.convert(keys.POSE.key(NS), enc(keys.POSE), encoded(keys.POSE, pose_msg(10.05, 1.5, 0.3, 0.0, 0.04)), 10.1)
    scalars = {w.entity: w.value for w in out if w.value is not None}
    assert math.isclose(scalars["localisation/error_m"], 0.3, rel_tol=1e-9)
    assert math.isclose(scalars["localisation/covariance_trace_m2"], 0.08, rel_tol=1e-9)
    (pose,) = [w for w in out if w.entity == "world/robot/pose"]
    assert [type(a) for a in pose.archetypes] == [rr.Points3D, rr.Arrows3D, rr.LineStrips3D]


def test_bad_payloads_wrong_types_and_foreign_keys_are_counted_not_raised() -> None:
    v = Views(NS, (0.0, 0.0, 0.0))
    assert v.convert(keys.SCAN.key(NS), enc(keys.SCAN), b"\x00\x01\x00\x00junk", 1.0) == []
    assert v.convert(keys.SCAN.key(NS), enc(keys.ODOM), b"", 1.0) == []
    assert v.convert("elsewhere/scan", enc(keys.SCAN), b"", 1.0) == []
    assert v.convert(keys.PARTICLES.key(NS), enc(keys.PARTICLES), b"\x00\x01", 1.0) == []
    assert v.drops == {"malformed:scan": 1, "wrong_type": 1, "unknown_key": 1, "malformed:particles": 1}


def test_scans_are_decimated_in_the_view_only() -> None:
    v = Views(NS, (0.0, 0.0, 0.0), ViewConfig(scan_period_s=0.5))
    v.convert(keys.POSE.key(NS), enc(keys.POSE), encoded(keys.POSE, pose_msg(0.0, 0, 0, 0)), 0.0)
    shown = 0
    for i in range(20):
        t = 0.1 * i
        shown += len(v.convert(keys.SCAN.key(NS), enc(keys.SCAN),
                               encoded(keys.SCAN, scan_msg(t, np.ones(3), 0.0, 0.1)), t))
        v.convert(keys.POSE.key(NS), enc(keys.POSE), encoded(keys.POSE, pose_msg(t, 0, 0, 0)), t)
    assert shown == 4  # t = 0, 0.5, 1.0, 1.5


def test_rosout_lines_go_to_a_text_log_per_node_with_their_level() -> None:
    v = Views(NS, (0.0, 0.0, 0.0))
    log = messages.msg_class(keys.ROSOUT.msgtype)(stamp=messages.stamp(5.0), level=40,
                                                  name="driver.laser", msg="no scan for 0.3 s",
                                                  file="", function="", line=0)
    (out,) = v.convert(keys.ROSOUT.key(NS), enc(keys.ROSOUT), encoded(keys.ROSOUT, log), 6.0)
    assert out.entity == "log/rosout/driver" and out.t_s == 5.0
    c = components(out.archetypes[0])
    assert c["TextLog:level"] == ["ERROR"] and "no scan" in c["TextLog:text"][0]
