"""The robot's pose now, from the localiser's last pose and the odometry since.

The localiser's pose is stamped with the scan it came from and arrives after it has been
computed, so it is always a little old: at a 10× real-time factor a few milliseconds of
processing and transport are tens of milliseconds of robot time, and a controller that
turns at 1 rad/s on a pose 0.1 s old overshoots, corrects, and oscillates. As TF composes
map→odom (from the localiser) with odom→base_link (from the wheels, at 50 Hz), the
controller's pose is the localiser's correction applied to the newest odometry:

    pose_now = (pose ⊕ odom(t_pose)⁻¹) ⊕ odom_latest

with the odometry at the pose's stamp interpolated between its samples. On a loaded machine
faster than real time the pose can be seconds of robot time old when it comes (a 0.3 s
wall-clock stall of the localiser is 3.6 s at 12×), so the odometry is kept for
``history_s`` of it; a pose older than that cannot be carried to now, and the correction
in use stands, as TF keeps the last map→odom. Likewise a scan is
moved by the odometry since its stamp (:meth:`PoseTracker.since`) before the controller
checks it: at 0.5 m/s, 0.15 s of robot time puts every obstacle 7 cm nearer than it
looks. Poses are
``(x_m, y_m, yaw_rad)``; the localiser's in the map frame, the odometry in the odom frame.
"""

from __future__ import annotations

import bisect
import collections
import math

__all__ = ["PoseTracker", "compose_pose"]

Pose2D = tuple[float, float, float]


def _compose(a: Pose2D, b: Pose2D) -> Pose2D:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1],
            math.remainder(a[2] + b[2], 2.0 * math.pi))


def compose_pose(a: Pose2D, b: Pose2D) -> Pose2D:
    """``a ⊕ b``: pose ``b`` given in frame ``a``, expressed in ``a``'s parent frame."""
    return _compose(a, b)


def _inverse(a: Pose2D) -> Pose2D:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


class PoseTracker:
    """Keeps the map→odom correction of the latest localiser pose and the odometry.

    Args:
        history_s: odometry kept to look the pose's stamp up in (s of the stamps' clock).
        max_gap_s: odometry this far from the pose's stamp is not trusted. A pose older
            than the history then leaves the correction in use (if there is one). A pose
            newer than the odometry (the wheels' messages late, or after a warp of the
            simulator's clock the odometry of the new time not yet in) is used as it
            came until odometry at or after its stamp arrives; its correction is taken
            then, so that the odometry carries it from there.
    """

    def __init__(self, history_s: float = 10.0, max_gap_s: float = 0.5) -> None:
        self.history_s = history_s
        self.max_gap_s = max_gap_s
        self._t: collections.deque[float] = collections.deque()
        self._odom: collections.deque[Pose2D] = collections.deque()
        self._correction: Pose2D | None = None
        self._pose: Pose2D | None = None
        self._pose_t: float | None = None
        self._pending: tuple[float, Pose2D] | None = None  # a pose awaiting its odometry

    @property
    def pose_stamp_s(self) -> float | None:
        """The stamp of the localiser pose in use (None before the first)."""
        return self._pose_t

    @property
    def odom_stamp_s(self) -> float | None:
        """The stamp of the newest odometry (None before the first)."""
        return self._t[-1] if self._t else None

    def on_odom(self, t_s: float, pose: Pose2D) -> None:
        """An odometry pose (odom frame) stamped ``t_s``."""
        if self._t and t_s < self._t[-1] - self.history_s:
            self._t.clear()  # the clock jumped back: that history is of another time line
            self._odom.clear()
        if self._t and t_s < self._t[-1]:
            return  # out of order: the history stays sorted
        self._t.append(t_s)
        self._odom.append(pose)
        while self._t and self._t[0] < t_s - self.history_s:
            self._t.popleft()
            self._odom.popleft()
        if self._pending is not None and t_s >= self._pending[0]:
            pt, pp = self._pending
            self._pending = None
            at = self._odom_at(pt)
            if at is not None:
                self._correction = _compose(pp, _inverse(at))

    def _odom_at(self, t_s: float) -> Pose2D | None:
        ts = self._t
        if not ts or t_s < ts[0] - self.max_gap_s or t_s > ts[-1] + self.max_gap_s:
            return None
        i = bisect.bisect_left(ts, t_s)
        if i == 0:
            return self._odom[0]
        if i >= len(ts):
            return self._odom[-1]
        t0, t1 = ts[i - 1], ts[i]
        a, b = self._odom[i - 1], self._odom[i]
        f = (t_s - t0) / (t1 - t0) if t1 > t0 else 0.0
        dyaw = math.remainder(b[2] - a[2], 2.0 * math.pi)
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]),
                math.remainder(a[2] + f * dyaw, 2.0 * math.pi))

    def on_pose(self, t_s: float, pose: Pose2D) -> bool:
        """A localiser pose (map frame) stamped ``t_s``. Returns False for a pose too old
        to carry to now (older than the odometry history), which leaves the correction
        in use; the caller counts those."""
        ts = self._t
        if ts and t_s < ts[0] - self.max_gap_s and self._correction is not None:
            return False
        self._pose, self._pose_t = pose, t_s
        if ts and t_s > ts[-1]:
            self._pending = (t_s, pose)  # its correction when the odometry gets there
            return True
        self._pending = None
        odom = self._odom_at(t_s)
        self._correction = None if odom is None else _compose(pose, _inverse(odom))
        return True

    def since(self, t_s: float) -> Pose2D | None:
        """Where base_link was at ``t_s``, in base_link now (from the odometry): what a
        scan taken then must be moved by before it is checked against the robot now.
        None without odometry near ``t_s``."""
        then = self._odom_at(t_s)
        if then is None or not self._odom:
            return None
        return _compose(_inverse(self._odom[-1]), then)

    def pose(self) -> Pose2D | None:
        """base_link in the map frame now: the correction on the newest odometry, or the
        localiser's pose as it came when there is no odometry to carry it (none yet, or
        none as new as the pose)."""
        if self._correction is None or not self._odom or self._pending is not None:
            return self._pose
        return _compose(self._correction, self._odom[-1])
