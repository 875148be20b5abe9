"""Time-indexed buffers: pair a scan with the odometry, or the correction, at its stamp.

Stamps are Unix seconds (the robot's clock, or ``{ns}/clock`` in simulation). The buffers
are safe to share between threads: a node adds samples from its subscriber callbacks
while a worker waits, with :meth:`StampedBuffer.wait_for`, for the sample that belongs to
a scan; a single-threaded caller never needs to wait.
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass
from typing import Generic, TypeVar

from fremen.localisation.common import FloatArray
from fremen.localisation.events import Drop

T = TypeVar("T")

__all__ = ["OdomBuffer", "OdomSample", "StampedBuffer"]


@dataclass(frozen=True)
class OdomSample:
    """One odometry reading.

    Attributes:
        t_s: its stamp.
        pose: (3,) base_link in the odom frame (x_m, y_m, yaw_rad).
        v_mps, w_radps: the body twist (forward speed, yaw rate).
    """

    t_s: float
    pose: FloatArray
    v_mps: float
    w_radps: float


class StampedBuffer(Generic[T]):
    """Recent items by stamp, for "the latest at or before t" and "the nearest to t".

    Items older than ``horizon_s`` before the newest are trimmed.
    """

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
        """Wait up to ``timeout_s`` (wall seconds) for an item stamped at or after ``t_s``.

        Samples on different keys are not ordered on arrival, so a scan may overtake
        the odometry sent just before it. Returns whether such an item is there.
        """
        with self._cond:
            return self._cond.wait_for(lambda: bool(self._t) and self._t[-1] >= t_s - 1e-9,
                                       timeout=timeout_s)

    def at_or_before(self, t_s: float) -> tuple[float, T] | None:
        with self._cond:
            i = bisect.bisect_right(self._t, t_s + 1e-9)
            return (self._t[i - 1], self._items[i - 1]) if i > 0 else None

    def bracket(self, t_s: float) -> tuple[tuple[float, T] | None, tuple[float, T] | None]:
        """The items at or before ``t_s`` and strictly after it (None where there is none)."""
        with self._cond:
            i = bisect.bisect_right(self._t, t_s + 1e-9)
            before = (self._t[i - 1], self._items[i - 1]) if i > 0 else None
            after = (self._t[i], self._items[i]) if i < len(self._t) else None
            return before, after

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

    def for_scan(self, t_s: float, max_age_s: float) -> OdomSample | Drop:
        """The odometry at a scan's stamp ``t_s``, or why there is none.

        Between two samples the pose is interpolated (linearly, the heading along the
        shorter arc), as TF interpolates between transforms: at 50 Hz odometry and
        1 rad/s, the sample before a scan can be 0.02 rad behind it, which puts a wall 5 m
        away 10 cm off. With no later sample yet, the latest earlier one is used, if it
        is no older than ``max_age_s``.
        """
        before, after = self._buf.bracket(t_s)
        if before is None:
            return Drop("no_odom", f"no odometry at or before {t_s:.3f}")
        t0, a = before
        if t_s - t0 > max_age_s:
            return Drop("stale_odom", f"odometry {t_s - t0:.2f} s older than the scan")
        if after is None or t_s - t0 <= 1e-9:
            return a
        t1, b = after
        if t1 - t0 > max_age_s:
            return a  # a gap in the odometry: do not interpolate across it
        f = (t_s - t0) / (t1 - t0)
        dyaw = math.remainder(float(b.pose[2] - a.pose[2]), 2.0 * math.pi)
        pose = a.pose + f * (b.pose - a.pose)
        pose[2] = math.remainder(float(a.pose[2]) + f * dyaw, 2.0 * math.pi)
        return OdomSample(t_s, pose, a.v_mps + f * (b.v_mps - a.v_mps),
                          a.w_radps + f * (b.w_radps - a.w_radps))
