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


def test_a_pose_seconds_old_is_carried_to_now() -> None:
    """At 12x on a loaded machine the localiser's pose came 3-6 s of robot time late
    while the robot turned on the spot; carried by the odometry, the controller's pose is
    where the robot is now, not where it was."""
    trk = PoseTracker()
    for k in range(301):  # 6 s turning on the spot at 0.5 rad/s, odometry at 50 Hz
        trk.on_odom(0.02 * k, (0.0, 0.0, math.remainder(0.01 * k, 2 * math.pi)))
    trk.on_pose(1.0, (7.4, 6.9, 0.5 - math.pi / 2))  # the map frame: odom turned -90°
    now = trk.pose()
    assert now is not None and close(now, (7.4, 6.9, math.remainder(3.0 - math.pi / 2, 2 * math.pi)))


def test_a_pose_older_than_the_history_leaves_the_correction_in_use() -> None:
    trk = PoseTracker(history_s=2.0)
    for k in range(11):
        trk.on_odom(0.1 * k, (0.1 * k, 0.0, 0.0))
    assert trk.on_pose(1.0, (5.0, 3.0, 0.0))  # correction: odom shifted by (4, 3)
    for k in range(11, 51):
        trk.on_odom(0.1 * k, (0.1 * k, 0.0, 0.0))
    assert not trk.on_pose(1.0, (9.0, 9.0, 0.0))  # 4 s old, beyond the 2 s kept
    assert close(trk.pose(), (9.0, 3.0, 0.0))  # type: ignore[arg-type]
    assert trk.on_pose(5.0, (9.1, 3.0, 0.0))  # a fresh one is used
    assert close(trk.pose(), (9.1, 3.0, 0.0))  # type: ignore[arg-type]


def test_a_pose_newer_than_the_odometry_is_carried_once_the_odometry_gets_there() -> None:
    """After the simulator's warp the localiser's first pose of the new time reached the
    planner before the odometry of that time did. Taken as it came and never carried,
    it froze while the robot turned on the charger: the undock's alignment turned it
    to 51 degrees off the corridor, into the wall's way."""
    trk = PoseTracker()
    for k in range(20):  # before the warp, standing on the charger
        trk.on_odom(100.0 + 0.02 * k, (3.0, 4.0, 0.0))
    trk.on_pose(10_000.0, (0.55, 9.75, -0.05))  # the new time, no odometry of it yet
    assert close(trk.pose(), (0.55, 9.75, -0.05))  # type: ignore[arg-type]
    for k in range(50):  # now the odometry of the new time: turning left at 0.5 rad/s
        trk.on_odom(10_000.0 + 0.02 * k, (3.0, 4.0, 0.01 * k))
    now = trk.pose()
    assert now is not None and close(now, (0.55, 9.75, -0.05 + 0.49), 1e-9)


def test_without_odometry_as_new_as_the_pose_it_is_used_as_it_came() -> None:
    trk = PoseTracker()
    for k in range(11):
        trk.on_odom(0.1 * k, (0.1 * k, 0.0, 0.0))
    trk.on_pose(0.5, (5.0, 3.0, 0.0))  # correction: odom shifted by (4.5, 3)
    assert close(trk.pose(), (5.5, 3.0, 0.0))  # type: ignore[arg-type]
    trk.on_pose(3.0, (7.0, 3.0, 0.0))  # the wheels' messages are late
    assert close(trk.pose(), (7.0, 3.0, 0.0))  # type: ignore[arg-type]
    trk.on_odom(3.0, (2.5, 0.0, 0.0))  # they come
    trk.on_odom(3.1, (2.6, 0.0, 0.0))  # and carry the pose 0.1 m on
    assert close(trk.pose(), (7.1, 3.0, 0.0))  # type: ignore[arg-type]
