"""Costmaps built from a predicted (FreMEn) occupancy map.

Frames and conventions
----------------------
* World coordinates are in the ``map`` frame (REP-103: x forward/east, y left/north,
  metres, yaw counter-clockwise in radians).
* Grids follow ``nav_msgs/OccupancyGrid``: arrays of shape ``(height, width)``, row 0 is
  the row at the map origin, ``origin = (x_m, y_m, yaw_rad)`` is the pose of the outer
  corner of cell (row 0, col 0). Cell ``(r, c)`` covers ``[c, c+1) x [r, r+1)`` cells in
  the grid frame.

Cost model
----------
Costs are dimensionless in ``[0, 1]``:

* ``1.0`` (:data:`LETHAL`): the robot's centre here puts its inscribed circle (the
  footprint's radius plus ``inscribed_margin_m``) on an obstacle (a cell with
  ``p >= lethal_probability``), or the cell is off the map.
* ``(0, 1)``: the largest, over all nearby cells ``y``, of ``weight(p_y) * decay(d)``
  with ``d`` the distance to ``y``. ``weight`` is ``INSCRIBED_COST`` for obstacles and
  ``p_y`` for cells that are only *possibly* occupied (a door closed on 60 % of
  afternoons), so a likely-closed door costs more than an always-open one.
  ``decay`` is 1 inside the inscribed radius and ``exp(-k (d - r_in))`` beyond it, cut
  to 0 past ``inflation_radius_m``.

The maximum over cells is computed with one Euclidean distance transform per
probability level (probabilities are quantised to ``probability_levels`` steps), which
keeps the cost monotone in every cell's probability and never below a cell's own cost.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from planner.robot import RobotModel

__all__ = [
    "INSCRIBED_COST",
    "LETHAL",
    "Costmap",
    "CostmapConfig",
    "CostmapError",
    "MarkResult",
    "ScanCells",
    "UnknownPolicy",
    "build_costmap",
    "clear_cells",
    "inscribed_radius",
    "mark_scan",
    "probabilities_from_grid",
    "scan_cells",
]

LETHAL = 1.0
#: Cost just outside the lethal zone: high, but finite, so a planner can still leave it.
INSCRIBED_COST = 0.99

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class CostmapError(ValueError):
    """The input cannot be turned into a costmap (wrong shape, dtype or config)."""


class UnknownPolicy(enum.Enum):
    """How unknown cells (NaN / -1) enter the costmap."""

    LETHAL = "lethal"
    FREE = "free"
    COST = "cost"  # treated as occupied with probability ``unknown_probability``


@dataclass(frozen=True)
class CostmapConfig:
    """Costmap parameters; the robot's radius is given to :func:`build_costmap`.

    Attributes:
        lethal_probability: a cell this likely occupied is an obstacle.
        inscribed_margin_m: added to the robot's radius for the lethal zone, so that
            plans keep clear of what the controller treats as contact.
        inflation_radius_m: no cost beyond this distance from an obstacle.
        cost_decay_per_m: the exponential decay of the cost beyond the inscribed radius.
        unknown_policy, unknown_probability: how unknown cells count.
        free_probability: probabilities below it are free.
        probability_levels: probabilities are quantised to this many steps.
    """

    lethal_probability: float = 0.65
    inscribed_margin_m: float = 0.0
    inflation_radius_m: float = 1.0
    cost_decay_per_m: float = 3.0
    unknown_policy: UnknownPolicy = UnknownPolicy.LETHAL
    unknown_probability: float = 0.5
    # Probabilities below this are treated as free: FreMEn predictions of static free
    # space hover a few percent above 0 and must not make the whole map expensive.
    free_probability: float = 0.1
    probability_levels: int = 20

    def __post_init__(self) -> None:
        if not 0.0 < self.lethal_probability <= 1.0:
            raise CostmapError("lethal_probability must be in (0, 1]")
        if not (math.isfinite(self.inscribed_margin_m) and self.inflation_radius_m >= 0):
            raise CostmapError("need a finite inscribed_margin_m and inflation_radius_m >= 0")
        if self.probability_levels < 1:
            raise CostmapError("probability_levels must be >= 1")
        if not 0.0 <= self.unknown_probability <= 1.0:
            raise CostmapError("unknown_probability must be in [0, 1]")


@dataclass(frozen=True)
class Costmap:
    """An inflated costmap on a grid (see the module docstring for frames and costs).

    ``cost`` is float64 ``(H, W)`` in ``[0, 1]``; ``lethal`` is ``cost >= LETHAL``;
    ``obstacle`` marks the raw obstacle cells before inflation; ``inscribed_radius_m``
    is the radius of the lethal zone around them; ``unknown`` the cells the map did not
    know (before the unknown policy gave them a probability). The arrays are made
    read-only so that a costmap can be shared between threads and planners safely.
    """

    cost: FloatArray
    obstacle: BoolArray
    resolution_m: float
    origin: tuple[float, float, float]
    config: CostmapConfig = field(default_factory=CostmapConfig)
    probability: FloatArray | None = None
    inscribed_radius_m: float = RobotModel.radius_m
    unknown: BoolArray | None = None

    def __post_init__(self) -> None:
        for arr in (self.cost, self.obstacle, self.probability, self.unknown):
            if arr is not None:
                arr.setflags(write=False)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.cost.shape[0]), int(self.cost.shape[1]))

    @property
    def lethal(self) -> BoolArray:
        return self.cost >= LETHAL

    @property
    def free(self) -> BoolArray:
        """Cells where the robot's centre may be (its inscribed circle touches nothing)."""
        return self.cost < LETHAL

    def extent_m(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds ``(xmin, ymin, xmax, ymax)`` of the map in the map frame."""
        h, w = self.shape
        corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=float) * self.resolution_m
        xy = self._grid_to_world_xy(corners[:, 0], corners[:, 1])
        return (float(xy[0].min()), float(xy[1].min()), float(xy[0].max()), float(xy[1].max()))

    def _grid_to_world_xy(self, gx: FloatArray, gy: FloatArray) -> tuple[FloatArray, FloatArray]:
        ox, oy, oyaw = self.origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        return ox + c * gx - s * gy, oy + s * gx + c * gy

    def world_to_grid_f(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Continuous grid coordinates ``(col, row)`` in cells of map-frame points."""
        ox, oy, oyaw = self.origin
        dx = np.asarray(x, dtype=float) - ox
        dy = np.asarray(y, dtype=float) - oy
        c, s = math.cos(oyaw), math.sin(oyaw)
        return (c * dx + s * dy) / self.resolution_m, (-s * dx + c * dy) / self.resolution_m

    def world_to_cell(
        self, x: npt.ArrayLike, y: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], BoolArray]:
        """Cell indices ``(row, col)`` of map-frame points and a mask of those on the map.

        Off-map and non-finite points get index 0 and ``inside = False``.
        """
        gc, gr = self.world_to_grid_f(x, y)
        h, w = self.shape
        with np.errstate(invalid="ignore"):
            inside = (gc >= 0) & (gc < w) & (gr >= 0) & (gr < h)
        # Points inside are finite; the others' floor (NaN or inf too) is replaced by 0.
        col = np.where(inside, np.floor(gc), 0).astype(np.intp)
        row = np.where(inside, np.floor(gr), 0).astype(np.intp)
        return row, col, inside

    def cell_to_world(
        self, row: npt.ArrayLike, col: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Map-frame centres of cells ``(row, col)``."""
        gc = (np.asarray(col, dtype=float) + 0.5) * self.resolution_m
        gr = (np.asarray(row, dtype=float) + 0.5) * self.resolution_m
        return self._grid_to_world_xy(gc, gr)

    def cost_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        """Cost at map-frame points; off-map points cost :data:`LETHAL`."""
        row, col, inside = self.world_to_cell(x, y)
        return np.where(inside, self.cost[row, col], LETHAL)

    def is_free(self, x: npt.ArrayLike, y: npt.ArrayLike) -> BoolArray:
        """Whether the robot's centre may stand at map-frame points."""
        return self.cost_at(x, y) < LETHAL


def probabilities_from_grid(grid: npt.ArrayLike) -> FloatArray:
    """Occupancy probabilities in ``[0, 1]`` (NaN unknown) from a grid.

    Accepts a float grid of probabilities (NaN = unknown) or an int8/integer
    OccupancyGrid with 0..100 and -1 (any value outside 0..100 is unknown).
    """
    arr = np.asarray(grid)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise CostmapError(f"grid must be a non-empty 2-D array, got shape {arr.shape}")
    if np.issubdtype(arr.dtype, np.integer):
        vals = arr.astype(np.float64)
        known = (vals >= 0) & (vals <= 100)
        return np.where(known, vals / 100.0, np.nan)
    if np.issubdtype(arr.dtype, np.floating):
        vals = arr.astype(np.float64)
        with np.errstate(invalid="ignore"):
            known = np.isfinite(vals) & (vals >= 0.0) & (vals <= 1.0)
        return np.where(known, vals, np.nan)
    raise CostmapError(f"unsupported grid dtype {arr.dtype}")


def _decay(dist_m: FloatArray, config: CostmapConfig, inscribed_m: float) -> FloatArray:
    """Inflation profile: 1 inside the inscribed radius, exponential beyond, 0 past cutoff."""
    beyond = np.maximum(dist_m - inscribed_m, 0.0)
    out = np.exp(-config.cost_decay_per_m * beyond)
    out[dist_m > config.inflation_radius_m] = 0.0
    return out


def _inflate(
    obstacle: BoolArray,
    soft: FloatArray,
    resolution_m: float,
    config: CostmapConfig,
    inscribed_m: float,
) -> FloatArray:
    """Cost from hard obstacles and quantised soft probabilities (see module docstring)."""
    cost = np.zeros(obstacle.shape, dtype=np.float64)
    if obstacle.any():
        d = ndimage.distance_transform_edt(~obstacle) * resolution_m
        hard = INSCRIBED_COST * _decay(d, config, inscribed_m)
        hard[d <= inscribed_m] = LETHAL
        cost = hard
    levels = np.unique(soft[soft > 0.0])
    for level in levels:
        # One distance transform per level: the union of cells at least this likely.
        src = soft >= level
        d = ndimage.distance_transform_edt(~src) * resolution_m
        np.maximum(cost, float(level) * INSCRIBED_COST * _decay(d, config, inscribed_m), out=cost)
    return cost


def inscribed_radius(config: CostmapConfig, robot_radius_m: float) -> float:
    """The lethal zone's radius (m): the robot's radius plus ``inscribed_margin_m``.
    Raises :class:`CostmapError` unless it lies in ``[0, inflation_radius_m]``."""
    r = robot_radius_m + config.inscribed_margin_m
    if not (math.isfinite(r) and 0.0 <= r <= config.inflation_radius_m):
        raise CostmapError(
            f"need 0 <= inscribed radius ({r} m: robot radius + inscribed_margin_m)"
            f" <= inflation_radius_m ({config.inflation_radius_m} m)"
        )
    return r


def build_costmap(
    grid: npt.ArrayLike,
    resolution_m: float,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    config: CostmapConfig | None = None,
    robot_radius_m: float = RobotModel.radius_m,
) -> Costmap:
    """Build an inflated costmap from a predicted occupancy map.

    ``grid`` is either float probabilities in ``[0, 1]`` with NaN for unknown (the FreMEn
    map server's prediction) or an int8 OccupancyGrid (0..100, -1 unknown), shape
    ``(H, W)``. ``resolution_m`` is the cell size, ``origin`` the map-frame pose of cell
    (0, 0)'s corner, ``robot_radius_m`` the footprint's radius. Raises
    :class:`CostmapError` on malformed input.
    """
    cfg = config or CostmapConfig()
    inscribed = inscribed_radius(cfg, robot_radius_m)
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise CostmapError("resolution_m must be a positive finite number")
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise CostmapError("origin must be three finite numbers (x_m, y_m, yaw_rad)")
    p = probabilities_from_grid(grid)
    unknown = np.isnan(p)
    if cfg.unknown_policy is UnknownPolicy.LETHAL:
        p = np.where(unknown, 1.0, p)
    elif cfg.unknown_policy is UnknownPolicy.FREE:
        p = np.where(unknown, 0.0, p)
    else:
        p = np.where(unknown, cfg.unknown_probability, p)
    obstacle = p >= cfg.lethal_probability
    k = cfg.probability_levels
    # Quantise down so that cost is monotone (non-strictly) in probability.
    soft = np.floor(p * k) / k
    soft[obstacle | (p < cfg.free_probability)] = 0.0
    cost = _inflate(obstacle, soft, resolution_m, cfg, inscribed)
    return Costmap(
        cost=cost,
        obstacle=obstacle,
        resolution_m=float(resolution_m),
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        config=cfg,
        probability=p,
        inscribed_radius_m=float(inscribed),
        unknown=unknown,
    )


@dataclass(frozen=True)
class MarkResult:
    """Outcome of :func:`mark_scan`: the new costmap and how many beams were used/dropped."""

    costmap: Costmap
    marked: int
    dropped: int


def mark_scan(
    costmap: Costmap,
    ranges_m: npt.ArrayLike,
    angles_rad: npt.ArrayLike,
    laser_pose: tuple[float, float, float],
    range_min_m: float = 0.05,
    range_max_m: float = 30.0,
) -> MarkResult:
    """A copy of ``costmap`` with the laser scan's hit points marked as obstacles.

    ``ranges_m``/``angles_rad`` are the beams in the laser frame; ``laser_pose`` is the
    laser's pose ``(x_m, y_m, yaw_rad)`` in the map frame. Beams that are non-finite, out
    of ``[range_min_m, range_max_m)`` or land off the map are dropped and counted. Only
    the neighbourhood of the new points is re-inflated, so the cost is the maximum of the
    old cost and the new obstacles' inflation (marking never clears).
    """
    r = np.asarray(ranges_m, dtype=float).ravel()
    a = np.asarray(angles_rad, dtype=float).ravel()
    if r.shape != a.shape:
        raise CostmapError("ranges_m and angles_rad must have the same length")
    lx, ly, lyaw = (float(v) for v in laser_pose)
    if not all(math.isfinite(v) for v in (lx, ly, lyaw)):
        return MarkResult(costmap, 0, int(r.size))
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & np.isfinite(a) & (r >= range_min_m) & (r < range_max_m)
    r_ok, a_ok = r[ok], a[ok]
    px = lx + r_ok * np.cos(lyaw + a_ok)
    py = ly + r_ok * np.sin(lyaw + a_ok)
    row, col, inside = costmap.world_to_cell(px, py)
    row, col = row[inside], col[inside]
    marked = int(row.size)
    dropped = int(r.size) - marked
    if marked == 0:
        return MarkResult(costmap, 0, dropped)
    cfg = costmap.config
    pad = int(math.ceil(cfg.inflation_radius_m / costmap.resolution_m)) + 1
    h, w = costmap.shape
    r0, r1 = max(int(row.min()) - pad, 0), min(int(row.max()) + pad + 1, h)
    c0, c1 = max(int(col.min()) - pad, 0), min(int(col.max()) + pad + 1, w)
    new_obst = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    new_obst[row - r0, col - c0] = True
    d = ndimage.distance_transform_edt(~new_obst) * costmap.resolution_m
    add = INSCRIBED_COST * _decay(d, cfg, costmap.inscribed_radius_m)
    add[d <= costmap.inscribed_radius_m] = LETHAL
    cost = costmap.cost.copy()
    obstacle = costmap.obstacle.copy()
    np.maximum(cost[r0:r1, c0:c1], add, out=cost[r0:r1, c0:c1])
    obstacle[r0:r1, c0:c1] |= new_obst
    new = Costmap(
        cost=cost,
        obstacle=obstacle,
        resolution_m=costmap.resolution_m,
        origin=costmap.origin,
        config=cfg,
        probability=costmap.probability,
        inscribed_radius_m=costmap.inscribed_radius_m,
        unknown=costmap.unknown,
    )
    return MarkResult(new, marked, dropped)


@dataclass(frozen=True)
class ScanCells:
    """The cells a scan saw (:func:`scan_cells`): ``free`` those its beams crossed short
    of their hits, ``hit`` those its returns landed in, both ``(H, W)`` like the
    costmap; ``used``/``dropped`` count the beams."""

    free: BoolArray
    hit: BoolArray
    used: int
    dropped: int


def scan_cells(
    costmap: Costmap,
    ranges_m: npt.ArrayLike,
    angles_rad: npt.ArrayLike,
    laser_pose: tuple[float, float, float],
    range_min_m: float = 0.05,
    range_max_m: float = 30.0,
    margin_m: float = 0.1,
) -> ScanCells:
    """The cells of ``costmap``'s grid that a laser scan saw free and saw occupied.

    A cell is free when a beam crossed it, from the laser to ``margin_m`` short of the
    beam's hit: the laser saw through it, whatever the map predicted there (a door that
    the prediction shut but that stands open). A cell that the map holds as a known
    obstacle is freed only by a beam that comes out of it into cells the map does not
    hold as obstacles before the beam ends: one that saw through the obstacle. A map
    draws a wall a few cells thick, and a beam that grazes a door's jamb at a shallow
    angle runs along inside the wall's cells to its hit further along the wall; freeing
    those would carve the wall beside the doorway away. A beam
    with no return within ``range_max_m`` (``inf`` or ``>= range_max_m``) saw nothing up
    to ``range_max_m``.
    The margin keeps cells next to a hit, where a grazing beam passes the edge of a
    wall, from being freed by the laser's noise and the pose's error. A cell with a
    return in it is a hit and never free. ``laser_pose`` is the laser's pose in the map
    frame, ``ranges_m``/``angles_rad`` the beams in its frame; NaN beams, beams shorter
    than ``range_min_m`` and a non-finite pose are dropped and counted. Vectorised over
    beams x samples (half-cell sampling).
    """
    r = np.asarray(ranges_m, dtype=float).ravel()
    a = np.asarray(angles_rad, dtype=float).ravel()
    if r.shape != a.shape:
        raise CostmapError("ranges_m and angles_rad must have the same length")
    free = np.zeros(costmap.shape, dtype=bool)
    hit = np.zeros(costmap.shape, dtype=bool)
    lx, ly, lyaw = (float(v) for v in laser_pose)
    if not all(math.isfinite(v) for v in (lx, ly, lyaw)):
        return ScanCells(free, hit, 0, int(r.size))
    with np.errstate(invalid="ignore"):
        ok = ~np.isnan(r) & np.isfinite(a) & (r >= range_min_m)
        returned = ok & (r < range_max_m)
        reach = np.where(r >= range_max_m, range_max_m, r - margin_m)
    # Past the map's diagonal every sample is off the map (and a range_max of inf in a
    # malformed scan must not size the arrays).
    h, w = costmap.shape
    reach = np.minimum(reach, math.hypot(h, w) * costmap.resolution_m)
    ang = lyaw + a
    used = int(ok.sum())
    step = 0.5 * costmap.resolution_m
    n = int(max(float(reach[ok].max(initial=0.0)), 0.0) / step) + 1
    d = np.arange(n) * step
    # The samples (beam, j) within each beam's reach; only those are placed, so that a
    # scan of long beams does not allocate beams x the longest beam's samples.
    beam, j = np.nonzero(d[None, :] <= reach[ok][:, None])
    row, col, inside = costmap.world_to_cell(lx + np.cos(ang[ok])[beam] * d[j],
                                             ly + np.sin(ang[ok])[beam] * d[j])
    beam, j, row, col = beam[inside], j[inside], row[inside], col[inside]
    solid = costmap.obstacle if costmap.unknown is None else costmap.obstacle & ~costmap.unknown
    in_solid = solid[row, col]
    # The last sample of each beam in a cell that is not a known obstacle: the beam's
    # obstacle cells before it were seen through.
    last_open = np.full(used, -1, dtype=np.int64)
    np.maximum.at(last_open, beam[~in_solid], j[~in_solid])
    frees = ~in_solid | (j < last_open[beam])
    free[row[frees], col[frees]] = True
    row, col, inside = costmap.world_to_cell(
        lx + r[returned] * np.cos(ang[returned]), ly + r[returned] * np.sin(ang[returned]))
    hit[row[inside], col[inside]] = True
    free &= ~hit
    return ScanCells(free, hit, used, int(r.size) - used)


def clear_cells(costmap: Costmap, free: BoolArray) -> Costmap:
    """A copy of ``costmap`` rebuilt with the cells of ``free`` (``(H, W)``) at
    probability 0, so a cleared obstacle's inflation goes too. Needs the costmap's
    ``probability`` (as :func:`build_costmap` makes); without it, or with nothing to
    clear, the costmap itself. Obstacles marked by :func:`mark_scan` are not kept."""
    if costmap.probability is None or not free.any():
        return costmap
    if free.shape != costmap.shape:
        raise CostmapError(f"free has shape {free.shape}, the costmap {costmap.shape}")
    p = np.where(free, 0.0, costmap.probability)
    if costmap.unknown is not None:
        p = np.where(costmap.unknown & ~free, np.nan, p)  # the policy gives them theirs again
    cfg = costmap.config
    return build_costmap(
        p, costmap.resolution_m, costmap.origin, cfg,
        robot_radius_m=costmap.inscribed_radius_m - cfg.inscribed_margin_m,
    )


def raycast(
    costmap: Costmap,
    pose: tuple[float, float, float],
    angles_rad: npt.NDArray[np.float64],
    range_max_m: float = 30.0,
) -> npt.NDArray[np.float64]:
    """Ranges (m) from ``pose`` (map frame) along ``angles_rad`` (relative to its yaw) to
    the first obstacle cell, ``inf`` if none within ``range_max_m``. Vectorised over
    beams x samples (half-cell sampling)."""
    step = 0.5 * costmap.resolution_m
    d = np.arange(1, int(range_max_m / step) + 1) * step
    a = pose[2] + np.asarray(angles_rad, dtype=float)
    x = pose[0] + np.cos(a)[:, None] * d[None, :]
    y = pose[1] + np.sin(a)[:, None] * d[None, :]
    row, col, inside = costmap.world_to_cell(x, y)
    hit = np.where(inside, costmap.obstacle[row, col], False)
    any_hit = hit.any(axis=1)
    first = hit.argmax(axis=1)
    return np.where(any_hit, d[first], np.inf)
