"""The pose now: the localiser's correction carried by the newest odometry."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from planner.tracking import PoseTracker, _compose, _inverse

finite = st.floats(-50.0, 50.0)
angle = st.floats(-math.pi, math.pi)


def close(a: tuple[float, float, float], b: tuple[float, float, float], tol: float = 1e-9) -> bool:
    return (abs(a[0] - b[0]) < tol and abs(a[1] - b[1]) < tol
            and abs(math.remainder(a[2] - b[2], 2 * math.pi)) < tol)


@given(finite, finite, angle, finite, finite, angle)
def test_compose_and_inverse(x: float, y: float, a: float, u: float, v: float, b: float) -> None:
    p, q = (x, y, a), (u, v, b)
    assert close(_compose(p, _inverse(p)), (0.0, 0.0, 0.0), 1e-6)
    assert close(_compose(_compose(p, q), _inverse(q)), p, 1e-6)


def test_an_old_pose_is_carried_to_now_by_the_odometry() -> None:
    trk = PoseTracker()
    # The robot drives along odom x at 1 m/s; the map frame is the odom frame turned 90°.
    for k in range(11):
        trk.on_odom(0.1 * k, (0.1 * k, 0.0, 0.0))
    # The localiser's pose for t = 0.55 (odom x 0.55) arrives at t = 1.0.
    trk.on_pose(0.55, (5.0, 2.0 + 0.55, math.pi / 2))
    assert close(trk.pose(), (5.0, 3.0, math.pi / 2))  # type: ignore[arg-type]
    trk.on_odom(1.1, (1.1, 0.0, 0.1))
    now = trk.pose()
    assert now is not None and abs(now[1] - 3.1) < 1e-9 and abs(now[2] - (math.pi / 2 + 0.1)) < 1e-9


def test_without_odometry_near_the_pose_it_is_used_as_it_came() -> None:
    trk = PoseTracker(max_gap_s=0.5)
    assert trk.pose() is None
    trk.on_pose(10.0, (1.0, 2.0, 0.3))
    assert trk.pose() == (1.0, 2.0, 0.3)
    trk.on_odom(20.0, (0.0, 0.0, 0.0))
    trk.on_pose(10.0, (1.0, 2.0, 0.3))
    assert trk.pose() == (1.0, 2.0, 0.3)


def test_a_clock_jump_back_forgets_the_old_time_line() -> None:
    trk = PoseTracker(history_s=2.0)
    for k in range(10):
        trk.on_odom(100.0 + 0.1 * k, (float(k), 0.0, 0.0))
    trk.on_odom(5.0, (0.0, 0.0, 0.0))
    trk.on_pose(5.0, (1.0, 1.0, 0.0))
    assert trk.pose() == (1.0, 1.0, 0.0)


def test_a_scan_is_moved_by_the_motion_since_it_was_taken() -> None:
    from planner.tracking import compose_pose

    trk = PoseTracker()
    trk.on_odom(0.0, (0.0, 0.0, 0.0))
    trk.on_odom(0.2, (0.1, 0.0, 0.0))  # 10 cm forward since the scan at t = 0
    moved = trk.since(0.0)
    assert moved is not None and close(moved, (-0.1, 0.0, 0.0))
    # A wall 1 m ahead of the laser when scanned is 0.9 m ahead of it now.
    laser_now = compose_pose(moved, (0.15, 0.0, 0.0))
    assert close(laser_now, (0.05, 0.0, 0.0))
    trk.on_odom(0.4, (0.1, 0.0, math.pi / 2))  # then turned left on the spot
    assert close(trk.since(0.2), (0.0, 0.0, -math.pi / 2))  # type: ignore[arg-type]
    assert trk.since(5.0) is None
