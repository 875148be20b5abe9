"""Input plumbing shared by the nodes that consume sensor streams.

A one-slot :class:`Mailbox` (the newest scan wins: a node that falls behind processes
the latest data, not a growing backlog), time-indexed buffers for pairing a scan with
the odometry at its stamp, and the conversions from ROS messages to the cores' types.
"""

from __future__ import annotations

import bisect
import collections
import math
import threading
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from fremen.localisation.common import LaserScan, MapGeometry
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


@dataclass(frozen=True)
class OdomSample:
    t_s: float
    pose: np.ndarray  # (3,) base_link in odom
    v_mps: float
    w_radps: float


class StampedBuffer(Generic[T]):
    """Recent items by stamp, for "the latest at or before t" and "the nearest to t"."""

    def __init__(self, horizon_s: float) -> None:
        self.horizon_s = horizon_s
        self._cond = threading.Condition()
        self._t: list[float] = []
        self._items: list[T] = []
        self.jumps = 0

    def add(self, t_s: float, item: T) -> None:
        with self._cond:
            if self._t and not (self._t[-1] - self.horizon_s <= t_s <= self._t[-1] + self.horizon_s):
                # A clock jump (sim restart, replay loop) or one bogus stamp: history on
                # the old time line is useless, and trimming against a stamp from the
                # future would discard every normal sample from then on.
                self._t.clear()
                self._items.clear()
                self.jumps += 1
            if self._t and t_s < self._t[-1]:
                i = bisect.bisect_right(self._t, t_s)
                self._t.insert(i, t_s)
                self._items.insert(i, item)
            else:
                self._t.append(t_s)
                self._items.append(item)
            cut = bisect.bisect_left(self._t, self._t[-1] - self.horizon_s)
            if cut > 0:
                del self._t[:cut]
                del self._items[:cut]
            self._cond.notify_all()

    def wait_for(self, t_s: float, timeout_s: float) -> bool:
        """Wait up to timeout_s until an item stamped at or after t_s has arrived.

        Samples on different keys are not ordered on arrival, so a scan may overtake
        the odometry sent just before it.
        """
        with self._cond:
            return self._cond.wait_for(lambda: bool(self._t) and self._t[-1] >= t_s - 1e-9,
                                       timeout=timeout_s)

    def at_or_before(self, t_s: float) -> tuple[float, T] | None:
        with self._cond:
            i = bisect.bisect_right(self._t, t_s + 1e-9)
            return (self._t[i - 1], self._items[i - 1]) if i > 0 else None

    def nearest(self, t_s: float) -> tuple[float, T] | None:
        with self._cond:
            if not self._t:
                return None
            i = bisect.bisect_left(self._t, t_s)
            cands = [j for j in (i - 1, i) if 0 <= j < len(self._t)]
            j = min(cands, key=lambda k: abs(self._t[k] - t_s))
            return self._t[j], self._items[j]

    def latest(self) -> tuple[float, T] | None:
        with self._cond:
            return (self._t[-1], self._items[-1]) if self._t else None


class OdomBuffer:
    """Recent odometry by stamp."""

    def __init__(self, horizon_s: float) -> None:
        self._buf: StampedBuffer[OdomSample] = StampedBuffer(horizon_s)

    def add(self, s: OdomSample) -> None:
        self._buf.add(s.t_s, s)

    def wait_for(self, t_s: float, timeout_s: float) -> bool:
        return self._buf.wait_for(t_s, timeout_s)

    def at_or_before(self, t_s: float) -> OdomSample | None:
        r = self._buf.at_or_before(t_s)
        return None if r is None else r[1]

    def latest(self) -> OdomSample | None:
        r = self._buf.latest()
        return None if r is None else r[1]

    def for_scan(self, t_s: float, max_age_s: float) -> tuple[OdomSample | None, tuple[str, str]]:
        """The odometry a scan stamped ``t_s`` was taken at, or None and a drop reason.

        Returns (sample, ("", "")) or (None, (reason, detail)) for
        :meth:`nodes.runtime.DropCounter.drop`.
        """
        odom = self.at_or_before(t_s)
        if odom is None:
            return None, ("no_odom", f"no odometry at or before {t_s:.3f}")
        if t_s - odom.t_s > max_age_s:
            return None, ("stale_odom", f"odometry {t_s - odom.t_s:.2f} s older than the scan")
        return odom, ("", "")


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

