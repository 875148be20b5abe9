"""Input plumbing shared by the nodes that consume sensor streams.

A bounded :class:`Mailbox` per input (by default one slot, the newest wins: a node that
falls behind processes the latest data, not a growing backlog), and the conversions from
ROS messages to the cores' types. The time-indexed buffers that pair a scan with the
odometry at its stamp are the cores' (:mod:`fremen.localisation.stamped`).
"""

from __future__ import annotations

import collections
import math
import threading
from typing import Any, Generic, TypeVar

import numpy as np

from fremen.localisation.common import LaserScan, MapGeometry
from fremen.localisation.stamped import OdomSample
from nodes.runtime import messages

T = TypeVar("T")

MAP_FRAMES = ("", "map")


class Mailbox(Generic[T]):
    """A bounded queue for one input. With ``capacity`` 1 (the default) ``put`` replaces
    an item not yet taken (newest wins); otherwise items queue in order and ``put``
    refuses one beyond ``capacity``."""

    def __init__(self, capacity: int = 1) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._cond = threading.Condition()
        self._items: collections.deque[T] = collections.deque()
        self.replaced = 0

    def put(self, item: T) -> bool:
        """Add ``item``; False when a queue of capacity > 1 is full (the item is dropped)."""
        with self._cond:
            if len(self._items) >= self.capacity:
                if self.capacity > 1:
                    return False
                self._items.popleft()
                self.replaced += 1
            self._items.append(item)
            self._cond.notify()
            return True

    def get(self, timeout_s: float) -> T | None:
        with self._cond:
            if not self._items:
                self._cond.wait(timeout_s)
            return self._items.popleft() if self._items else None

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


def odom_sample(msg: Any) -> OdomSample | None:
    """An Odometry message as an :class:`OdomSample`; None if anything is not finite."""
    p = msg.pose.pose
    pose = np.array([p.position.x, p.position.y, messages.yaw_of(p.orientation)], dtype=float)
    v = float(msg.twist.twist.linear.x)
    w = float(msg.twist.twist.angular.z)
    t = messages.stamp_to_s(msg.header.stamp)
    if not (np.all(np.isfinite(pose)) and math.isfinite(v) and math.isfinite(w)):
        return None
    return OdomSample(t, pose, v, w)


def scan_of(msg: Any, laser_pose: tuple[float, float, float]) -> LaserScan:
    """A LaserScan message as the cores' :class:`LaserScan` (laser mounted at laser_pose)."""
    return LaserScan.from_ranges(
        np.asarray(msg.ranges, dtype=np.float64),
        float(msg.angle_min),
        float(msg.angle_increment),
        float(msg.range_min),
        float(msg.range_max),
        laser_pose,
    )


def pose_of(msg_pose: Any) -> np.ndarray:
    """(x, y, yaw) of a geometry_msgs/Pose."""
    return np.array(
        [msg_pose.position.x, msg_pose.position.y, messages.yaw_of(msg_pose.orientation)],
        dtype=float,
    )


def geometry_of_grid(cells: np.ndarray, res: float, origin: tuple[float, float, float]) -> MapGeometry:
    return MapGeometry((int(cells.shape[0]), int(cells.shape[1])), float(res), origin)

