"""Shared types of the localiser and the mapper: grid geometry, laser scans, 2-D poses.

Frames follow REP-103/REP-105: ``map`` (the FreMEn grid), ``odom``, ``base_link`` and
``laser``; x forward, y left, yaw counter-clockwise in radians. A pose is
``(x_m, y_m, yaw_rad)``.

Grids follow ROS ``nav_msgs/OccupancyGrid``: arrays of shape (height, width), row 0 at
the origin, flat index = row · width + col; the origin ``(x_m, y_m, yaw_rad)`` is the
pose of cell (0, 0)'s outer corner in the map frame; cell values are −1 (unknown) or
0..100 (occupancy in percent).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

Pose2 = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]


@functools.lru_cache(maxsize=256)
def evenly_thinned(n: int, m: int) -> npt.NDArray[np.intp]:
    """Indices (read-only) of m of n items spread evenly from the first to the last, fewer
    where rounding makes two equal. A laser's usable beam counts repeat from scan to
    scan, so the answers are kept."""
    out = np.unique(np.round(np.linspace(0, n - 1, m)).astype(np.intp))
    out.setflags(write=False)
    return out


def wrap_angle(a: npt.ArrayLike) -> FloatArray:
    """Wrap angles in radians to [−π, π)."""
    arr = np.asarray(a, dtype=np.float64)
    return np.asarray((arr + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def compose(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Pose composition a ⊕ b for (..., 3) arrays: b expressed in a's frame, into a's parent."""
    pa = np.asarray(a, dtype=np.float64)
    pb = np.asarray(b, dtype=np.float64)
    c, s = np.cos(pa[..., 2]), np.sin(pa[..., 2])
    x = pa[..., 0] + c * pb[..., 0] - s * pb[..., 1]
    y = pa[..., 1] + s * pb[..., 0] + c * pb[..., 1]
    return np.stack([x, y, wrap_angle(pa[..., 2] + pb[..., 2])], axis=-1)


def relative(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """The pose of b in a's frame, a⁻¹ ⊕ b, for (..., 3) arrays."""
    pa = np.asarray(a, dtype=np.float64)
    pb = np.asarray(b, dtype=np.float64)
    c, s = np.cos(pa[..., 2]), np.sin(pa[..., 2])
    dx = pb[..., 0] - pa[..., 0]
    dy = pb[..., 1] - pa[..., 1]
    return np.stack(
        [c * dx + s * dy, -s * dx + c * dy, wrap_angle(pb[..., 2] - pa[..., 2])], axis=-1
    )


@dataclass(frozen=True)
class MapGeometry:
    """Where a grid lies in the map frame.

    Attributes:
        shape: (height, width) in cells.
        resolution_m: cell edge length in metres.
        origin: (x_m, y_m, yaw_rad) of cell (0, 0)'s outer corner in the map frame.
    """

    shape: tuple[int, int]
    resolution_m: float
    origin: Pose2 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        h, w = self.shape
        if int(h) <= 0 or int(w) <= 0:
            raise ValueError(f"shape must be positive (height, width), got {self.shape}")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m must be finite and > 0, got {self.resolution_m}")
        if len(self.origin) != 3 or not all(math.isfinite(float(v)) for v in self.origin):
            raise ValueError(f"origin must be (x_m, y_m, yaw_rad), got {self.origin}")

    @property
    def height(self) -> int:
        return int(self.shape[0])

    @property
    def width(self) -> int:
        return int(self.shape[1])

    def to_grid_frame(self, poses: npt.ArrayLike) -> FloatArray:
        """Map-frame poses (..., 3) → poses in the grid frame, in cell units.

        In the grid frame cell (row, col) covers [col, col + 1) × [row, row + 1), so
        ``floor`` of a position gives its cell. Yaw becomes relative to the grid's x axis.
        """
        local = relative(np.asarray(self.origin, dtype=np.float64), poses)
        local[..., 0] /= self.resolution_m
        local[..., 1] /= self.resolution_m
        return local

    def cell_centres(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> FloatArray:
        """Map-frame (x_m, y_m) of the centres of the given cells, shape (..., 2)."""
        r = np.asarray(rows, dtype=np.float64)
        c = np.asarray(cols, dtype=np.float64)
        ox, oy, oyaw = self.origin
        lx = (c + 0.5) * self.resolution_m
        ly = (r + 0.5) * self.resolution_m
        co, so = math.cos(oyaw), math.sin(oyaw)
        return np.stack([ox + co * lx - so * ly, oy + so * lx + co * ly], axis=-1)


@dataclass(frozen=True, eq=False)
class LaserScan:
    """One planar laser scan, as in ``sensor_msgs/LaserScan`` (REP-117 for specials).

    Attributes:
        ranges_m: (B,) ranges in metres. ``+inf`` (or any finite value ≥ range_max_m)
            means no return within range; NaN, ``−inf`` and values below range_min_m
            are invalid and ignored.
        angle_min_rad: bearing of beam 0 in the laser frame.
        angle_increment_rad: bearing step between beams.
        range_min_m, range_max_m: the sensor's valid range.
        laser_pose: (x_m, y_m, yaw_rad) of the laser frame in base_link.
    """

    ranges_m: FloatArray
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    laser_pose: Pose2 = field(default=(0.0, 0.0, 0.0))

    @staticmethod
    def from_ranges(
        ranges_m: Sequence[float] | npt.ArrayLike,
        angle_min_rad: float,
        angle_increment_rad: float,
        range_min_m: float,
        range_max_m: float,
        laser_pose: Pose2 = (0.0, 0.0, 0.0),
    ) -> LaserScan:
        return LaserScan(
            np.asarray(ranges_m, dtype=np.float64).reshape(-1),
            float(angle_min_rad),
            float(angle_increment_rad),
            float(range_min_m),
            float(range_max_m),
            (float(laser_pose[0]), float(laser_pose[1]), float(laser_pose[2])),
        )

    @property
    def size(self) -> int:
        return int(self.ranges_m.shape[0])

    def angles_rad(self) -> FloatArray:
        """Bearing of every beam in the laser frame, (B,)."""
        return self.angle_min_rad + self.angle_increment_rad * np.arange(
            self.size, dtype=np.float64
        )

    def hit_mask(self) -> npt.NDArray[np.bool_]:
        """Beams that returned from an obstacle: finite, in [range_min_m, range_max_m)."""
        r = self.ranges_m
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min_m) & (r < self.range_max_m)

    def no_return_mask(self) -> npt.NDArray[np.bool_]:
        """Beams with no return within range: +inf or a finite value ≥ range_max_m."""
        r = self.ranges_m
        with np.errstate(invalid="ignore"):
            return (r == np.inf) | (np.isfinite(r) & (r >= self.range_max_m))

    def limited(self, max_usable_m: float) -> LaserScan:
        """This scan used only up to ``max_usable_m`` (gmapping's maxUrange).

        Longer readings become no-returns within that range: they still clear free
        space, but mark no obstacle. Far, grazing beams otherwise smear walls by
        range × heading error, and run through walls into rooms never seen.
        """
        if not max_usable_m < self.range_max_m:
            return self
        with np.errstate(invalid="ignore"):
            far = self.ranges_m >= max_usable_m
        return LaserScan(np.where(far, np.inf, self.ranges_m), self.angle_min_rad,
                         self.angle_increment_rad, self.range_min_m, float(max_usable_m),
                         self.laser_pose)

    def usable(self) -> bool:
        """Whether the scan's metadata can be used at all (finite, positive range)."""
        vals = (self.angle_min_rad, self.angle_increment_rad, self.range_min_m, self.range_max_m)
        return (
            all(math.isfinite(v) for v in vals)
            and self.range_max_m > max(self.range_min_m, 0.0)
            and all(math.isfinite(float(v)) for v in self.laser_pose)
        )
