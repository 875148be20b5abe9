"""Vectorised 2-D laser ray-casting against line segments.

Frames: segments and the sensor pose are in the map frame (x right, y up, metres, yaw CCW
radians). Beam angles are in the laser frame (REP-103: x forward, y left, angles CCW from
x). Ranges are metres along each beam; a beam that hits nothing within the maximum range
returns ``+inf`` (REP-117).

Speed: a brute-force beams x segments intersection for a 1081-beam scan of the office is a
few hundred thousand ray/segment pairs per scan. Instead each segment is tested only
against the beams inside the angular interval it subtends from the sensor, found with a
binary search on the sorted beam angles. The number of pairs is then about the number of
beams times the depth complexity of the scene (a handful), all built and reduced in numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["LaserConfig", "Pose2D", "cast", "laser_pose", "scan"]

_TWO_PI = 2.0 * np.pi
# Widen each segment's angular interval a little so that beams grazing an endpoint are
# still tested exactly; the exact test decides.
_ANGLE_MARGIN_RAD = 1e-9


class Pose2D(NamedTuple):
    """A planar pose: position in metres and heading in radians (CCW from +x)."""

    x_m: float
    y_m: float
    yaw_rad: float


def _segments_array(segments: ArrayLike) -> NDArray[np.float64]:
    seg = np.asarray(segments, dtype=np.float64)
    if seg.size == 0:
        return np.empty((0, 4))
    if seg.ndim != 2 or seg.shape[1] != 4:
        raise ValueError(f"segments must have shape (N, 4), got {seg.shape}")
    return seg


#: The last beam fan sorted by :func:`_beam_order`: (its bytes, order, sorted angles).
_sorted_fan: tuple[bytes, NDArray[np.intp], NDArray[np.float64]] | None = None


def _beam_order(ang: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """The beams in increasing angle wrapped to [0, 2 pi), and those angles, for (B,) beam
    angles in radians. A laser's fan is the same every scan: the last one is kept."""
    global _sorted_fan
    key = ang.tobytes()
    last = _sorted_fan
    if last is not None and last[0] == key:
        return last[1], last[2]
    beam_wrapped = ang % _TWO_PI
    order = np.argsort(beam_wrapped, kind="stable")
    sorted_ang = beam_wrapped[order]
    _sorted_fan = (key, order, sorted_ang)
    return order, sorted_ang


def cast(
    segments: ArrayLike,
    pose: tuple[float, float, float],
    angles: ArrayLike,
    max_range_m: float,
) -> NDArray[np.float64]:
    """Exact ranges from a sensor at ``pose`` along beams at ``angles``.

    Args:
        segments: (N, 4) rows ``x0, y0, x1, y1`` in the map frame, metres.
        pose: sensor pose ``(x_m, y_m, yaw_rad)`` in the map frame.
        angles: (B,) beam angles in the sensor frame, radians, any order.
        max_range_m: beams with no hit at or below this range return ``+inf``.

    Returns:
        (B,) range to the nearest segment along each beam, metres, or ``+inf``.
    """
    seg = _segments_array(segments)
    ang = np.asarray(angles, dtype=np.float64).reshape(-1)
    n_beams = ang.shape[0]
    out = np.full(n_beams, np.inf)
    if n_beams == 0 or seg.shape[0] == 0:
        return out
    px, py, yaw = float(pose[0]), float(pose[1]), float(pose[2])

    # Segment endpoints relative to the sensor.
    ax = seg[:, 0] - px
    ay = seg[:, 1] - py
    ex = seg[:, 2] - seg[:, 0]
    ey = seg[:, 3] - seg[:, 1]

    # Drop segments wholly beyond max range: nearest point of each segment to the sensor.
    len2 = ex * ex + ey * ey
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.clip(np.where(len2 > 0.0, -(ax * ex + ay * ey) / len2, 0.0), 0.0, 1.0)
    near = np.hypot(ax + u * ex, ay + u * ey) <= max_range_m
    ax, ay, ex, ey = ax[near], ay[near], ex[near], ey[near]
    if ax.size == 0:
        return out

    # Angular interval of each segment in the sensor frame. A segment subtends less than
    # pi unless the sensor lies on it, so the short way round from endpoint 0 to 1 is it.
    a0 = np.arctan2(ay, ax) - yaw
    sweep = np.arctan2(ay + ey, ax + ex) - yaw - a0
    sweep = (sweep + np.pi) % _TWO_PI - np.pi
    lo = np.where(sweep >= 0.0, a0, a0 + sweep) - _ANGLE_MARGIN_RAD
    width = np.abs(sweep) + 2.0 * _ANGLE_MARGIN_RAD
    lo = lo % _TWO_PI
    # The sensor on (or next to) a segment's line through it: test it against every beam.
    touching = (np.hypot(ax, ay) < 1e-9) | (np.hypot(ax + ex, ay + ey) < 1e-9)
    through = (np.abs(np.abs(sweep) - np.pi) < 1e-6) | touching
    lo = np.where(through, 0.0, lo)
    width = np.where(through, _TWO_PI, width)

    order, sorted_ang = _beam_order(ang)

    # Each interval [lo, lo + width] may run past 2 pi: split it into [lo, 2 pi) and
    # [0, lo + width - 2 pi]. Both parts are searched at once.
    hi = lo + width
    first_end = np.minimum(hi, _TWO_PI)
    s0 = np.searchsorted(sorted_ang, lo, side="left")
    e0 = np.searchsorted(sorted_ang, first_end, side="right")
    s1 = np.zeros_like(s0)
    e1 = np.where(hi > _TWO_PI, np.searchsorted(sorted_ang, hi - _TWO_PI, side="right"), 0)
    starts = np.concatenate([s0, s1])
    counts = np.maximum(np.concatenate([e0, e1]) - starts, 0)
    n_seg = ax.size
    seg_of_part = np.concatenate([np.arange(n_seg), np.arange(n_seg)])
    total = int(counts.sum())
    if total == 0:
        return out

    # Expand (start, count) runs into flat pair lists without a Python loop.
    part = np.repeat(np.arange(counts.size), counts)
    offset = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    beam = order[starts[part] + offset]
    s = seg_of_part[part]

    # One cosine and sine per beam rather than per (beam, segment) pair.
    theta = ang + yaw
    dx = np.cos(theta)[beam]
    dy = np.sin(theta)[beam]
    sax, say, sex, sey = ax[s], ay[s], ex[s], ey[s]
    denom = dx * sey - dy * sex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (sax * sey - say * sex) / denom
        v = (sax * dy - say * dx) / denom
    hit = (denom != 0.0) & (t >= 0.0) & (v >= 0.0) & (v <= 1.0) & (t <= max_range_m)
    np.minimum.at(out, beam[hit], t[hit])
    return out


@dataclass(frozen=True)
class LaserConfig:
    """A planar laser scanner, mounted on the robot.

    Angles follow ``sensor_msgs/LaserScan``: beam i is at ``angle_min_rad + i *
    angle_increment_rad`` in the laser frame. Measured ranges below ``range_min_m`` are
    reported as ``-inf`` and those beyond ``range_max_m`` (or with no return) as ``+inf``
    (REP-117). ``noise_sigma_m`` is the standard deviation of additive Gaussian range noise.
    The laser frame is offset from ``base_link`` by ``mount_x_m``, ``mount_y_m`` and
    ``mount_yaw_rad``.
    """

    num_beams: int = 1081
    fov_rad: float = float(np.deg2rad(270.0))
    range_min_m: float = 0.06
    range_max_m: float = 10.0
    noise_sigma_m: float = 0.01
    scan_period_s: float = 0.025
    mount_x_m: float = 0.0
    mount_y_m: float = 0.0
    mount_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.num_beams < 1:
            raise ValueError("num_beams must be at least 1")
        if not 0.0 < self.fov_rad <= 2.0 * np.pi:
            raise ValueError("fov_rad must lie in (0, 2 pi]")
        if not 0.0 <= self.range_min_m < self.range_max_m:
            raise ValueError("need 0 <= range_min_m < range_max_m")
        if self.noise_sigma_m < 0.0:
            raise ValueError("noise_sigma_m must be non-negative")

    @classmethod
    def ust_10lx(cls) -> LaserConfig:
        """Hokuyo UST-10LX: 1081 steps over 270 degrees, 40 Hz, 10 m."""
        return cls()

    @classmethod
    def urg_04lx(cls, range_max_m: float = 5.6) -> LaserConfig:
        """Hokuyo URG-04LX: 683 steps over 240 degrees, 10 Hz, 4 m guaranteed / 5.6 m max.

        The paper's short-range experiments (§V-A) use a 4 m range; pass ``range_max_m=4.0``.
        """
        return cls(
            num_beams=683,
            fov_rad=float(np.deg2rad(240.0)),
            range_min_m=0.02,
            range_max_m=range_max_m,
            noise_sigma_m=0.01,
            scan_period_s=0.1,
        )

    @property
    def angle_min_rad(self) -> float:
        """Angle of the first beam in the laser frame (the scan is centred on +x)."""
        return -0.5 * self.fov_rad

    @property
    def angle_increment_rad(self) -> float:
        """Angle between neighbouring beams."""
        return self.fov_rad / (self.num_beams - 1) if self.num_beams > 1 else 0.0

    def angles(self) -> NDArray[np.float64]:
        """(B,) beam angles in the laser frame, radians."""
        return self.angle_min_rad + self.angle_increment_rad * np.arange(
            self.num_beams, dtype=np.float64
        )


def laser_pose(robot_pose: tuple[float, float, float], cfg: LaserConfig) -> Pose2D:
    """Pose of the laser frame in the map frame, given the pose of ``base_link``."""
    x, y, yaw = float(robot_pose[0]), float(robot_pose[1]), float(robot_pose[2])
    c, s = np.cos(yaw), np.sin(yaw)
    return Pose2D(
        x + c * cfg.mount_x_m - s * cfg.mount_y_m,
        y + s * cfg.mount_x_m + c * cfg.mount_y_m,
        yaw + cfg.mount_yaw_rad,
    )


def scan(
    segments: ArrayLike,
    robot_pose: tuple[float, float, float],
    cfg: LaserConfig,
    rng: np.random.Generator | None,
) -> NDArray[np.float32]:
    """A simulated ``LaserScan.ranges`` array for the robot at ``robot_pose`` (map frame).

    Gaussian noise of ``cfg.noise_sigma_m`` is drawn from ``rng`` (no noise when ``rng``
    is None). Noisy ranges beyond ``range_max_m`` become ``+inf`` and those below
    ``range_min_m`` ``-inf`` (REP-117), as a real driver reports them.
    """
    ranges = cast(segments, laser_pose(robot_pose, cfg), cfg.angles(), cfg.range_max_m)
    if rng is not None and cfg.noise_sigma_m > 0.0:
        # Draw for every beam, hit or not, so the generator's stream does not depend on
        # the scene and two runs with the same seed stay in lockstep.
        ranges = ranges + rng.normal(0.0, cfg.noise_sigma_m, ranges.shape)
    ranges = np.where(ranges > cfg.range_max_m, np.inf, ranges)
    ranges = np.where(ranges < cfg.range_min_m, -np.inf, ranges)
    return ranges.astype(np.float32)
