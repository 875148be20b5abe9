"""Ray-caster: hand-built geometry, properties, agreement with brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sim.raycast import LaserConfig, Pose2D, cast, laser_pose, scan
from nodes.runtime.worldfile import load_sim_config

HALF = 5.0
SQUARE = np.array(
    [
        [-HALF, -HALF, HALF, -HALF],
        [HALF, -HALF, HALF, HALF],
        [HALF, HALF, -HALF, HALF],
        [-HALF, HALF, -HALF, -HALF],
    ]
)


def brute_force(seg: np.ndarray, pose: tuple[float, float, float], ang: np.ndarray, rmax: float):
    """Reference: every beam against every segment."""
    px, py, yaw = pose
    th = ang + yaw
    dx, dy = np.cos(th)[:, None], np.sin(th)[:, None]
    ax, ay = seg[:, 0] - px, seg[:, 1] - py
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    den = dx * ey - dy * ex
    with np.errstate(all="ignore"):
        t = (ax * ey - ay * ex) / den
        v = (ax * dy - ay * dx) / den
    ok = (den != 0) & (t >= 0) & (v >= 0) & (v <= 1) & (t <= rmax)
    return np.where(ok, t, np.inf).min(axis=1, initial=np.inf)


def test_square_room_known_ranges() -> None:
    ang = np.deg2rad(np.array([0.0, 45.0, 90.0, 135.0, 180.0, -90.0, 30.0]))
    r = cast(SQUARE, (0.0, 0.0, 0.0), ang, 20.0)
    expected = HALF / np.maximum(np.abs(np.cos(ang)), np.abs(np.sin(ang)))
    np.testing.assert_allclose(r, expected, rtol=1e-12)
    np.testing.assert_allclose(r[:2], [5.0, 5.0 * np.sqrt(2.0)])


def test_off_centre_and_yaw() -> None:
    # At (2, 1) facing +y: straight ahead is the north wall 4 m away, to the left (-x) 7 m.
    r = cast(SQUARE, (2.0, 1.0, np.pi / 2), np.array([0.0, np.pi / 2, -np.pi / 2, np.pi]), 20.0)
    np.testing.assert_allclose(r, [4.0, 7.0, 3.0, 6.0])


def test_max_range_and_empty() -> None:
    ang = np.linspace(-np.pi, np.pi, 10, endpoint=False)
    assert np.all(np.isinf(cast(SQUARE, (0.0, 0.0, 0.0), ang, 4.9)))
    assert np.all(np.isinf(cast(np.empty((0, 4)), (0.0, 0.0, 0.0), ang, 10.0)))
    assert cast(SQUARE, (0.0, 0.0, 0.0), np.empty(0), 10.0).shape == (0,)


def test_segment_behind_is_not_hit() -> None:
    wall = np.array([[-1.0, -1.0, -1.0, 1.0]])  # at x = -1
    r = cast(wall, (0.0, 0.0, 0.0), np.array([0.0, np.pi]), 10.0)
    assert np.isinf(r[0]) and r[1] == pytest.approx(1.0)


def test_interval_wrapping_past_pi() -> None:
    # A segment straddling the -x axis: its angular interval crosses +-pi.
    wall = np.array([[-2.0, 1.0, -2.0, -1.0]])
    ang = np.array([np.pi, -np.pi, np.pi - 0.3, -np.pi + 0.3, 0.0])
    r = cast(wall, (0.0, 0.0, 0.0), ang, 10.0)
    np.testing.assert_allclose(r[:4], [2.0, 2.0, 2.0 / np.cos(0.3), 2.0 / np.cos(0.3)])
    assert np.isinf(r[4])


def test_sensor_on_segment_line() -> None:
    # The sensor lies on the segment; beams along it hit it at range 0 behind or ahead.
    wall = np.array([[-1.0, 0.0, 1.0, 0.0], [0.0, 3.0, 0.0, 4.0]])
    r = cast(wall, (0.0, 0.0, 0.0), np.array([np.pi / 2]), 10.0)
    assert r[0] == pytest.approx(0.0)


coord = st.floats(-8.0, 8.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    segs=st.lists(st.tuples(coord, coord, coord, coord), min_size=1, max_size=25),
    px=st.floats(-3.0, 3.0),
    py=st.floats(-3.0, 3.0),
    yaw=st.floats(-np.pi, np.pi),
    rmax=st.floats(0.5, 15.0),
)
def test_matches_brute_force_and_respects_max_range(segs, px, py, yaw, rmax) -> None:
    seg = np.array(segs)
    ang = np.linspace(-2.3, 2.3, 181)
    r = cast(seg, (px, py, yaw), ang, rmax)
    finite = np.isfinite(r)
    assert np.all(r[finite] <= rmax) and np.all(r[finite] >= 0.0)
    ref = brute_force(seg, (px, py, yaw), ang, rmax)
    np.testing.assert_array_equal(np.isinf(r), np.isinf(ref))
    np.testing.assert_allclose(r[finite], ref[finite], rtol=1e-9, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(yaw=st.floats(-np.pi, np.pi), k=st.integers(-4, 4))
def test_rotation_invariance_in_symmetric_room(yaw: float, k: int) -> None:
    ang = np.linspace(-np.pi, np.pi, 97, endpoint=False)
    a = cast(SQUARE, (0.0, 0.0, yaw), ang, 20.0)
    # The square looks the same after a quarter turn.
    b = cast(SQUARE, (0.0, 0.0, yaw + k * np.pi / 2), ang, 20.0)
    np.testing.assert_allclose(a, b, rtol=1e-9)
    # Turning the sensor is the same as turning the beams.
    c = cast(SQUARE, (0.0, 0.0, 0.0), ang + yaw, 20.0)
    np.testing.assert_allclose(a, c, rtol=1e-9)


def test_scan_noise_rep117_and_determinism() -> None:
    cfg = LaserConfig(num_beams=361, fov_rad=2 * np.pi * 360 / 361, noise_sigma_m=0.02)
    a = scan(SQUARE, (0.0, 0.0, 0.0), cfg, np.random.default_rng(7))
    b = scan(SQUARE, (0.0, 0.0, 0.0), cfg, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    clean = scan(SQUARE, (0.0, 0.0, 0.0), cfg, None)
    assert a.dtype == np.float32
    err = a - clean
    assert 0.01 < float(np.std(err)) < 0.03
    short = scan(SQUARE, (0.0, 0.0, 0.0), LaserConfig.urg_04lx(range_max_m=4.0), None)
    assert np.all(np.isposinf(short))  # the walls are 5 m away or more
    near = scan(SQUARE, (4.99, 0.0, 0.0), LaserConfig(range_min_m=0.06), None)
    assert np.isneginf(near[540])  # straight ahead, 1 cm from the wall


def test_laser_mount_offset() -> None:
    cfg = LaserConfig(mount_x_m=0.2, mount_yaw_rad=0.1)
    p = laser_pose(Pose2D(1.0, 2.0, np.pi / 2), cfg)
    np.testing.assert_allclose(p, (1.0, 2.2, np.pi / 2 + 0.1), atol=1e-12)


def test_office_scan_exactness() -> None:
    sim = load_sim_config()
    world, ang = sim.world, sim.laser.angles()
    assert ang.size == 1081
    poses = [(16.0, 9.75, 0.3), (5.0, 9.75, 0.0), (20.0, 15.0, 1.0), (25.0, 4.0, -2.0)]
    seg = world.segments_at(world.start_time_s + 8 * 3600.0)
    for pose in poses:
        r = cast(seg, pose, ang, 10.0)
        ref = brute_force(seg, pose, ang, 10.0)
        np.testing.assert_allclose(r, ref, rtol=1e-12)
