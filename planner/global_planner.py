"""Global path planning with OMPL on a :class:`~planner.costmap.Costmap`: the ``ompl``
:class:`~planner.seams.GlobalPlanner` plugin, :class:`OmplPlanner`.

Poses are ``(x_m, y_m, yaw_rad)`` in the ``map`` frame (REP-103). The output is a list
of such waypoints from the start pose to the goal pose, spaced about
``waypoint_spacing_m`` apart, with each intermediate yaw along the direction of travel
(R²) or as interpolated by OMPL (SE(2)).

OMPL 2.0 Python-binding facts this module relies on (checked against ompl 2.0.1):

* ``SimpleSetup.setStateValidityChecker`` takes a Python callable. Ours is a single
  lookup into a precomputed byte string of free cells (per yaw bin for SE(2)), so the
  per-state cost is one index operation. ``SpaceInformation.setMotionValidator`` takes
  a Python ``MotionValidator`` subclass: ours checks every cell a segment crosses
  exactly, instead of sampling at a resolution.
* ``StateCostIntegralObjective`` cannot be specialised from Python: its ``stateCost``
  is not forwarded to Python overrides. A Python subclass of ``OptimizationObjective``
  *is* forwarded (``motionCost``, ``stateCost``, ``motionCostHeuristic``), so the
  costmap-aware objective :class:`CostmapObjective` subclasses that directly and
  integrates ``1 + cost_weight * cost`` along each motion (metres).
* PRM* runs a second thread during ``solve`` that evaluates the objective; the bindings
  do not release the GIL, so a Python objective deadlocks it. PRM* therefore optimises
  path length only (C++ ``PathLengthOptimizationObjective``); the costmap cost still
  enters through the cost-aware post-processing (simplification with the
  :class:`CostmapObjective`, and the cost-checked shortcutting in :func:`_shortcut`).
* ``OptimizationObjective.setCostToGoHeuristic`` does not accept a Python callable, so
  InformedRRT* and BIT* sample by rejection without a cost-to-go when the costmap
  objective is used (``cost_weight > 0``); with ``cost_weight == 0`` they get OMPL's
  C++ path-length objective and its direct informed sampler.
* ``ompl.util.RNG.setSeed`` is process-global and only works before any OMPL random
  generator exists; :func:`seed_ompl` wraps that rule.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from scipy import ndimage

from planner.astar import AStarPlanner, AStarPlannerConfig
from planner.costmap import LETHAL, Costmap
from planner.robot import RobotModel
from planner.seams import Plan, PlanFailed, PlanFailure

__all__ = [
    "CostmapObjective",
    "OmplPlanner",
    "OmplPlannerConfig",
    "PlannerType",
    "Pose2D",
    "StateSpaceType",
    "seed_ompl",
]

Pose2D = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_seeded: list[int] = []


def seed_ompl(seed: int) -> bool:
    """Seed OMPL's process-global RNG. Returns False (and changes nothing) if OMPL has
    already been seeded by this function; OMPL itself ignores later seeds once any of
    its generators exists, so call this before the first planner is built."""
    if _seeded:
        return _seeded[0] == seed
    # OMPL rejects 0 (and substitutes 1 with a warning): map every int to 1..2**31-1.
    ou.RNG.setSeed(int(seed) % 0x7FFFFFFF + 1)
    _seeded.append(seed)
    return True


class PlannerType(enum.Enum):
    RRT_CONNECT = "rrtconnect"
    RRT_STAR = "rrtstar"
    INFORMED_RRT_STAR = "informedrrtstar"
    PRM_STAR = "prmstar"
    BIT_STAR = "bitstar"


class StateSpaceType(enum.Enum):
    R2 = "r2"
    SE2 = "se2"


@dataclass(frozen=True)
class OmplPlannerConfig:
    """The ``ompl`` global planner (``global_planner: {plugin: ompl, ...}``).

    Attributes:
        plugin: the registered name that selects this planner.
        planner: OMPL's own planner: rrtconnect | rrtstar | informedrrtstar | prmstar |
            bitstar.
        state_space: r2 (a point, the costmap inflated by the robot's radius) or se2
            (the robot's rectangle, per yaw bin).
        time_budget_s: bounds the search for the first solution; optimising planners
            then refine for ``refine_time_s`` (still within the budget).
        refine_min_restarts: RRTConnect's refinement makes at least this many fresh
            queries even when ``refine_time_s`` has run out (a loaded CPU then costs
            time, not route quality); each is still bounded by ``time_budget_s``.
        simplify_time_s: bounds simplification and smoothing.
        cost_weight: a metre through cells of cost ``c`` costs ``1 + cost_weight * c``
            metres.
        cost_sample_spacing_m: the objective samples the cost this far apart.
        range_m: the planner's longest edge; 0: OMPL's default.
        smooth, shortcut_iterations: post-processing.
        waypoint_spacing_m: the plan's waypoints are about this far apart.
        yaw_bins: SE(2) only: the footprint is rasterised for this many yaws.
        start_escape_m: a start inside the inflated zone (the robot has been pushed, by
            an avoidance or a person, nearer a wall than the costmap allows, though not
            into it) is planned from the nearest valid point within this distance; the
            plan begins with the short way out (0: fail ``start_occupied``).
        grid_fallback_s: when the search finds nothing within ``time_budget_s`` though
            start and goal share a free region, plan on the costmap's grid instead
            (:mod:`planner.astar`, the same objective) for at most this long (s), and
            keep that plan if it is valid as OMPL's would have to be; 0: fail
            ``timeout``. Random sampling rarely hits a narrow passage: a doorway a cell
            or two wider than the robot's lethal zone.
        ompl_log_level: debug | info | warn | error | none.
    """

    plugin: Literal["ompl"] = "ompl"
    planner: PlannerType = PlannerType.RRT_CONNECT
    state_space: StateSpaceType = StateSpaceType.R2
    time_budget_s: float = 1.0
    refine_time_s: float = 0.3
    refine_min_restarts: int = 0
    simplify_time_s: float = 0.05
    cost_weight: float = 2.0
    cost_sample_spacing_m: float = 0.2
    range_m: float = 0.0
    smooth: bool = True
    shortcut_iterations: int = 200
    waypoint_spacing_m: float = 0.1
    yaw_bins: int = 16
    start_escape_m: float = 0.3
    grid_fallback_s: float = 1.0
    # OMPL warns on every informed-planner query that a Python objective has no
    # cost-to-go function (the bindings cannot accept one), so default to errors only.
    ompl_log_level: str = "error"

    def __post_init__(self) -> None:
        if not (self.time_budget_s > 0 and math.isfinite(self.time_budget_s)):
            raise ValueError("time_budget_s must be positive and finite")
        if self.cost_weight < 0:
            raise ValueError("cost_weight must be >= 0")
        if self.waypoint_spacing_m <= 0 or self.cost_sample_spacing_m <= 0:
            raise ValueError("spacings must be positive")
        if self.yaw_bins < 1:
            raise ValueError("yaw_bins must be >= 1")
        if self.start_escape_m < 0 or self.refine_min_restarts < 0:
            raise ValueError("start_escape_m and refine_min_restarts must be >= 0")
        if not (math.isfinite(self.grid_fallback_s) and self.grid_fallback_s >= 0):
            raise ValueError("grid_fallback_s must be finite and >= 0")


_LOG_LEVELS = {
    "debug": "LOG_DEBUG",
    "info": "LOG_INFO",
    "warn": "LOG_WARN",
    "error": "LOG_ERROR",
    "none": "LOG_NONE",
}


class _Grid:
    """Fast scalar lookups into a costmap for OMPL callbacks (pure Python, no numpy
    scalar overhead per call)."""

    def __init__(self, costmap: Costmap) -> None:
        h, w = costmap.shape
        self.h, self.w = h, w
        self.ox, self.oy, oyaw = costmap.origin
        self.c, self.s = math.cos(oyaw), math.sin(oyaw)
        self.inv_res = 1.0 / costmap.resolution_m
        self.free = costmap.free.tobytes()
        self.cost: list[float] = costmap.cost.ravel().tolist()

    def index(self, x: float, y: float) -> int:
        """Flat cell index of a map-frame point, or -1 off the map."""
        dx, dy = x - self.ox, y - self.oy
        gx = (self.c * dx + self.s * dy) * self.inv_res
        gy = (-self.s * dx + self.c * dy) * self.inv_res
        if 0.0 <= gx < self.w and 0.0 <= gy < self.h:
            return int(gy) * self.w + int(gx)
        return -1

    def cost_at(self, x: float, y: float) -> float:
        i = self.index(x, y)
        return self.cost[i] if i >= 0 else LETHAL

    def to_grid(self, x: float, y: float) -> tuple[float, float]:
        dx, dy = x - self.ox, y - self.oy
        return (
            (self.c * dx + self.s * dy) * self.inv_res,
            (-self.s * dx + self.c * dy) * self.inv_res,
        )

    def segment_free(
        self,
        ax: float,
        ay: float,
        bx: float,
        by: float,
        free: list[bytes],
        yaw0: float = 0.0,
        dyaw: float = 0.0,
    ) -> bool:
        """Exact check of the straight segment a→b (map frame): every cell it passes
        through must be free. ``free`` holds one flat byte grid per yaw bin (one for R²);
        for SE(2) the bins of the yaw at the entry and exit of each cell are checked,
        with the yaw going linearly from ``yaw0`` by ``dyaw`` along the segment.

        A grid traversal (not sampling) so that the result agrees with any dense
        sampling check of the same segment, however fine."""
        x0, y0 = self.to_grid(ax, ay)
        x1, y1 = self.to_grid(bx, by)
        w, h = self.w, self.h
        # The map is a rectangle, so a segment is on it iff both ends are.
        if not (0.0 <= x0 < w and 0.0 <= y0 < h and 0.0 <= x1 < w and 0.0 <= y1 < h):
            return False
        nb = len(free)
        two_pi = 2.0 * math.pi

        def ok(cx: int, cy: int, t: float) -> bool:
            if nb == 1:
                return bool(free[0][cy * w + cx])
            b = int(round(((yaw0 + dyaw * t) % two_pi) / two_pi * nb)) % nb
            return bool(free[b][cy * w + cx])

        cx, cy = int(x0), int(y0)
        ex, ey = int(x1), int(y1)
        dx, dy = x1 - x0, y1 - y0
        sx = 1 if dx > 0 else -1
        sy = 1 if dy > 0 else -1
        inf = math.inf
        tdx = abs(1.0 / dx) if dx != 0.0 else inf
        tdy = abs(1.0 / dy) if dy != 0.0 else inf
        tx = ((cx + 1 - x0) if dx > 0 else (x0 - cx)) * tdx if dx != 0.0 else inf
        ty = ((cy + 1 - y0) if dy > 0 else (y0 - cy)) * tdy if dy != 0.0 else inf
        t = 0.0
        steps = abs(ex - cx) + abs(ey - cy)
        if not ok(cx, cy, 0.0):
            return False
        while steps > 0 and (cx != ex or cy != ey):
            if tx < ty:
                t = tx
                cx += sx
                tx += tdx
                steps -= 1
            elif ty < tx:
                t = ty
                cy += sy
                ty += tdy
                steps -= 1
            else:
                # Through a cell corner: the two side cells count as touched too.
                t = tx
                if not (0 <= cx + sx < w and 0 <= cy + sy < h):
                    return False
                if not (ok(cx + sx, cy, t) and ok(cx, cy + sy, t)):
                    return False
                cx += sx
                cy += sy
                tx += tdx
                ty += tdy
                steps -= 2
            if not (0 <= cx < w and 0 <= cy < h) or not ok(cx, cy, min(t, 1.0)):
                return False
        return ok(ex, ey, 1.0) and (nb == 1 or ok(ex, ey, min(t, 1.0)))


class _MotionValidator(ob.MotionValidator):
    """Exact segment checks on the costmap grid (see :meth:`_Grid.segment_free`)."""

    def __init__(self, si: ob.SpaceInformation, grid: _Grid, free: list[bytes], se2: bool):
        super().__init__(si)
        self._grid = grid
        self._free = free
        self._se2 = se2

    def checkMotion(self, a: ob.State, b: ob.State) -> bool:  # noqa: N802 - OMPL's name
        if self._se2:
            ya, yb = a.getYaw(), b.getYaw()
            dyaw = math.remainder(yb - ya, 2.0 * math.pi)
            return self._grid.segment_free(
                a.getX(), a.getY(), b.getX(), b.getY(), self._free, ya, dyaw
            )
        return self._grid.segment_free(a[0], a[1], b[0], b[1], self._free)


class CostmapObjective(ob.OptimizationObjective):
    """Path length plus the integral of the costmap cost (R² or SE(2) states).

    ``motionCost(a, b) = |ab| * (1 + w * mean cost at samples along ab)``, metres; the
    samples are ``cost_sample_spacing_m`` apart (the cost field is smooth on the scale
    of the inflation radius, so this is close to the integral). The Euclidean length is
    an admissible heuristic.
    """

    def __init__(
        self,
        si: ob.SpaceInformation,
        grid: _Grid,
        cost_weight: float,
        spacing_m: float,
        xy: Callable[[ob.State], tuple[float, float]],
    ) -> None:
        super().__init__(si)
        self._grid = grid
        self._w = cost_weight
        self._spacing = spacing_m
        self._xy = xy

    def stateCost(self, s: ob.State) -> ob.Cost:  # noqa: N802 - OMPL's name
        x, y = self._xy(s)
        return ob.Cost(1.0 + self._w * self._grid.cost_at(x, y))

    def motionCost(self, a: ob.State, b: ob.State) -> ob.Cost:  # noqa: N802
        ax, ay = self._xy(a)
        bx, by = self._xy(b)
        return ob.Cost(segment_cost(self._grid, ax, ay, bx, by, self._w, self._spacing))

    def motionCostHeuristic(self, a: ob.State, b: ob.State) -> ob.Cost:  # noqa: N802
        ax, ay = self._xy(a)
        bx, by = self._xy(b)
        return ob.Cost(math.hypot(bx - ax, by - ay))


def segment_cost(
    grid: _Grid, ax: float, ay: float, bx: float, by: float, weight: float, spacing: float
) -> float:
    """Cost of the straight motion a→b: length * (1 + weight * mean sampled cost)."""
    length = math.hypot(bx - ax, by - ay)
    if length == 0.0 or weight == 0.0:
        return length
    n = int(length / spacing) + 1
    total = 0.0
    for k in range(n + 1):
        t = k / n
        total += grid.cost_at(ax + (bx - ax) * t, ay + (by - ay) * t)
    return length * (1.0 + weight * total / (n + 1))


def _footprint_kernel(
    length_m: float, width_m: float, yaw: float, resolution_m: float
) -> BoolArray:
    """Cells (relative to the robot's cell) covered by a rectangle rotated by ``yaw``."""
    half = 0.5 * math.hypot(length_m, width_m)
    n = int(math.ceil(half / resolution_m)) + 1
    off = np.arange(-n, n + 1) * resolution_m
    gx, gy = np.meshgrid(off, off)  # gy varies along rows: OccupancyGrid order
    c, s = math.cos(yaw), math.sin(yaw)
    # Robot frame coordinates of every cell centre offset.
    u = c * gx + s * gy
    v = -s * gx + c * gy
    # Half a cell of slack so thin footprints still cover the cells they touch.
    slack = 0.5 * resolution_m
    return np.asarray((np.abs(u) <= 0.5 * length_m + slack) & (np.abs(v) <= 0.5 * width_m + slack))


class OmplPlanner:
    """The ``ompl`` global planner: OMPL on the costmap it was last given.

    The OMPL problem built for a costmap (validity grids, free regions, objectives) is
    kept for the current and the previous costmap, so going back to the map's costmap
    after planning on one with the scan marked in costs nothing. Not thread-safe: one
    call at a time per instance.
    """

    def __init__(
        self,
        config: OmplPlannerConfig | None = None,
        robot: RobotModel | None = None,
        costmap: Costmap | None = None,
    ) -> None:
        self.config = config or OmplPlannerConfig()
        self.robot = robot or RobotModel()
        self._current: _OmplProblem | None = None
        self._previous: _OmplProblem | None = None
        if costmap is not None:
            self.set_costmap(costmap)

    @property
    def costmap(self) -> Costmap | None:
        return self._current.costmap if self._current is not None else None

    def set_costmap(self, costmap: Costmap) -> None:
        cur, prev = self._current, self._previous
        if cur is not None and cur.costmap is costmap:
            return
        if prev is not None and prev.costmap is costmap:
            self._current, self._previous = prev, cur
            return
        self._current, self._previous = _OmplProblem(costmap, self.config, self.robot), cur

    def _problem(self) -> _OmplProblem:
        if self._current is None:
            raise RuntimeError("OmplPlanner.set_costmap must be called before planning")
        return self._current

    def plan(self, start: Pose2D, goal: Pose2D, now_s: float = 0.0) -> Plan | PlanFailed:
        """Plan from ``start`` to ``goal`` (map-frame poses); OMPL's costs do not depend
        on ``now_s``."""
        return self._problem().plan(start, goal)

    def is_valid(self, pose: Pose2D) -> bool:
        """Whether the robot may stand at ``pose`` (map frame)."""
        return self._problem().is_valid(pose)

    def path_valid(self, pts: npt.ArrayLike) -> bool:
        """Exact validity of a polyline of ``(x, y[, yaw])`` map-frame points."""
        return self._problem().path_valid(pts)

    def path_cost(self, xy: list[list[float]] | list[tuple[float, float]]) -> float:
        """Objective value of a polyline in the map frame (metres-equivalent)."""
        return self._problem().path_cost(xy)


class _OmplProblem:
    """Everything OMPL needs for one costmap, and the queries on it."""

    def __init__(self, costmap: Costmap, config: OmplPlannerConfig, robot: RobotModel) -> None:
        self.costmap = costmap
        self.config = cfg = config
        self.robot = robot
        ou.setLogLevel(getattr(ou, _LOG_LEVELS.get(cfg.ompl_log_level, "LOG_WARN")))
        self._grid = _Grid(costmap)
        self._grid_planner: AStarPlanner | None = None  # grid_fallback_s's, made when needed
        # 8-connected regions prove NO_PATH: a continuous path between two free cells
        # crosses only shared edges or corners of free cells.
        labels, _ = ndimage.label(costmap.free, structure=np.ones((3, 3), dtype=bool))
        self._labels = np.asarray(labels)
        xmin, ymin, xmax, ymax = costmap.extent_m()
        se2 = cfg.state_space is StateSpaceType.SE2
        space: ob.StateSpace
        if se2:
            space = ob.SE2StateSpace()
        else:
            space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, xmin)
        bounds.setLow(1, ymin)
        bounds.setHigh(0, xmax)
        bounds.setHigh(1, ymax)
        space.setBounds(bounds)
        self._space = space
        self._bounds = bounds
        self._se2 = se2
        grid = self._grid
        if se2:
            self._yaw_free = self._build_yaw_free()
            nb = cfg.yaw_bins
            free_bytes = [g.tobytes() for g in self._yaw_free]
            two_pi = 2.0 * math.pi

            def xy(s: ob.State) -> tuple[float, float]:
                return s.getX(), s.getY()

            def valid(s: ob.State) -> bool:
                i = grid.index(s.getX(), s.getY())
                if i < 0:
                    return False
                b = int(round((s.getYaw() % two_pi) / two_pi * nb)) % nb
                return bool(free_bytes[b][i])

        else:
            free_bytes = [grid.free]
            free = grid.free

            def xy(s: ob.State) -> tuple[float, float]:
                return s[0], s[1]

            def valid(s: ob.State) -> bool:
                i = grid.index(s[0], s[1])
                return i >= 0 and bool(free[i])

        self._free_bytes = free_bytes
        self._xy = xy
        self._valid = valid
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        # Our motion validator walks every cell, so this resolution only matters for
        # OMPL code that interpolates states itself; keep it at half a cell.
        res_m = 0.5 * costmap.resolution_m
        si.setStateValidityCheckingResolution(min(1.0, res_m / space.getMaximumExtent()))
        self._motion_validator = _MotionValidator(si, grid, free_bytes, se2)
        si.setMotionValidator(self._motion_validator)
        self._ss = ss
        self._si = si
        self._objective: ob.OptimizationObjective
        if cfg.planner is PlannerType.PRM_STAR or cfg.cost_weight == 0.0:
            self._objective = ob.PathLengthOptimizationObjective(si)
        else:
            self._objective = self._make_objective(si)
        # The simplifier runs in this thread, so it may always use the costmap objective.
        self._post_objective = self._make_objective(si)
        ss.setOptimizationObjective(self._objective)
        self._planner = self._make_planner(si)
        ss.setPlanner(self._planner)

    # -- construction helpers -------------------------------------------------------

    def _make_objective(self, si: ob.SpaceInformation) -> CostmapObjective:
        cfg = self.config
        obj = CostmapObjective(si, self._grid, cfg.cost_weight, cfg.cost_sample_spacing_m, self._xy)
        return obj

    def _build_yaw_free(self) -> list[BoolArray]:
        cm, cfg = self.costmap, self.config
        out = []
        for k in range(cfg.yaw_bins):
            yaw = 2.0 * math.pi * k / cfg.yaw_bins
            kernel = _footprint_kernel(
                self.robot.length_m, self.robot.width_m, yaw, cm.resolution_m
            )
            hit = ndimage.binary_dilation(cm.obstacle, structure=kernel)
            out.append(np.asarray(cm.free & ~hit))
        return out

    def _make_planner(self, si: ob.SpaceInformation) -> ob.Planner:
        kind = self.config.planner
        planner: ob.Planner
        if kind is PlannerType.RRT_CONNECT:
            planner = og.RRTConnect(si)
        elif kind is PlannerType.RRT_STAR:
            planner = og.RRTstar(si)
        elif kind is PlannerType.INFORMED_RRT_STAR:
            planner = og.InformedRRTstar(si)
        elif kind is PlannerType.PRM_STAR:
            planner = og.PRMstar(si)
        else:
            planner = og.BITstar(si)
        if self.config.range_m > 0 and hasattr(planner, "setRange"):
            planner.setRange(self.config.range_m)
        return planner

    def _state(self, pose: Pose2D) -> ob.State:
        st = self._space.allocState()
        if self._se2:
            st.setX(pose[0])
            st.setY(pose[1])
            st.setYaw(pose[2])
        else:
            st[0] = pose[0]
            st[1] = pose[1]
        return st

    # -- queries ---------------------------------------------------------------------

    def is_valid(self, pose: Pose2D) -> bool:
        """Whether the robot may stand at ``pose`` (map frame)."""
        if not all(math.isfinite(v) for v in pose):
            return False
        return bool(self._valid(self._state(pose)))

    def plan(self, start: Pose2D, goal: Pose2D) -> Plan | PlanFailed:
        """Plan from ``start`` to ``goal`` (map-frame poses)."""
        t0 = time.perf_counter()
        cfg = self.config
        start = (float(start[0]), float(start[1]), float(start[2]))
        goal = (float(goal[0]), float(goal[1]), float(goal[2]))
        if not self.is_valid(start):
            escape = self._escape(start)
            if escape is None:
                return PlanFailed(PlanFailure.START_OCCUPIED, f"start {start}")
            result = self.plan(escape, goal)
            if isinstance(result, PlanFailed):
                return result
            return replace(result, waypoints=[start, *result.waypoints],
                           length_m=result.length_m + math.dist(start[:2], escape[:2]),
                           planning_time_s=time.perf_counter() - t0)
        if not self.is_valid(goal):
            return PlanFailed(PlanFailure.GOAL_OCCUPIED, f"goal {goal}")
        rs, cs, _ = self.costmap.world_to_cell(start[0], start[1])
        rg, cg, _ = self.costmap.world_to_cell(goal[0], goal[1])
        if self._labels[int(rs), int(cs)] != self._labels[int(rg), int(cg)]:
            return PlanFailed(PlanFailure.NO_PATH, "start and goal are in separate regions")
        if math.hypot(goal[0] - start[0], goal[1] - start[1]) < 1e-9 and not self._se2:
            return Plan([start, goal], 0.0, 0.0, 0.0, time.perf_counter() - t0, "trivial")

        ss = self._ss
        ss.clear()
        ss.setStartAndGoalStates(self._state(start), self._state(goal))
        pdef = ss.getProblemDefinition()
        # An infinite threshold makes optimising planners return at their first
        # solution (they only publish solutions when they stop); refinement follows.
        self._objective.setCostThreshold(ob.Cost(math.inf))
        first_ptc = ob.plannerOrTerminationCondition(
            ob.timedPlannerTerminationCondition(cfg.time_budget_s),
            ob.exactSolnPlannerTerminationCondition(pdef),
        )
        ss.solve(first_ptc)
        t_first = time.perf_counter() - t0
        if not ss.haveExactSolutionPath():
            on_grid = self._grid_plan(start, goal, t0) if cfg.grid_fallback_s > 0 else None
            if on_grid is not None:
                return on_grid
            return PlanFailed(PlanFailure.TIMEOUT, f"no solution within {cfg.time_budget_s:.3f} s")
        remaining = min(cfg.refine_time_s, cfg.time_budget_s - t_first)
        if cfg.planner is not PlannerType.RRT_CONNECT:
            if remaining > 1e-3:
                self._objective.setCostThreshold(ob.Cost(0.0))
                ss.solve(ob.timedPlannerTerminationCondition(remaining))
            pts = self._post_process(ss.getSolutionPath())
        else:
            pts = self._best_of_restarts(start, goal, t0 + t_first + max(remaining, 0.0))
        waypoints = self._resample(pts, start, goal)
        xy = np.array([(w[0], w[1]) for w in waypoints])
        length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
        cost = self.path_cost([(w[0], w[1]) for w in waypoints])
        return Plan(
            waypoints=waypoints,
            length_m=length,
            cost=cost,
            time_to_first_solution_s=t_first,
            planning_time_s=time.perf_counter() - t0,
            planner=cfg.planner.value,
        )

    def _grid_plan(self, start: Pose2D, goal: Pose2D, t0: float) -> Plan | None:
        """The grid's plan (``grid_fallback_s``) if it finds one that is valid here."""
        cfg = self.config
        if self._grid_planner is None:
            self._grid_planner = AStarPlanner(
                AStarPlannerConfig(cost_weight=cfg.cost_weight,
                                   cost_sample_spacing_m=cfg.cost_sample_spacing_m,
                                   waypoint_spacing_m=cfg.waypoint_spacing_m,
                                   start_escape_m=0.0, time_budget_s=cfg.grid_fallback_s),
                self.robot, self.costmap)
        result = self._grid_planner.plan(start, goal)
        if isinstance(result, PlanFailed) or not self.path_valid(result.waypoints):
            return None
        took = time.perf_counter() - t0
        return replace(result, time_to_first_solution_s=took, planning_time_s=took,
                       planner=f"astar, {cfg.planner.value} timed out")

    def _escape(self, start: Pose2D) -> Pose2D | None:
        """The centre of the valid cell nearest ``start`` within ``start_escape_m``
        (same yaw), or None."""
        r = self.config.start_escape_m
        cm = self.costmap
        if r <= 0:
            return None
        row, col, inside = cm.world_to_cell(start[0], start[1])
        if not bool(inside):
            return None
        n = int(math.ceil(r / cm.resolution_m))
        r0, c0 = int(row), int(col)
        rows = np.arange(max(0, r0 - n), min(cm.shape[0], r0 + n + 1))
        cols = np.arange(max(0, c0 - n), min(cm.shape[1], c0 + n + 1))
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        free = cm.free[rr, cc]
        x, y = cm.cell_to_world(rr[free], cc[free])
        d = np.hypot(x - start[0], y - start[1])
        for k in np.argsort(d, kind="stable"):
            if d[k] > r:
                break
            cand = (float(x[k]), float(y[k]), start[2])
            if self.is_valid(cand):
                return cand
        return None

    def _best_of_restarts(self, start: Pose2D, goal: Pose2D, deadline: float) -> FloatArray:
        """RRTConnect ignores the objective, so spend the refinement time on fresh
        queries (each finds a random homotopy class), post-process each and keep the one
        with the lowest costmap objective. This is how the costmap cost reaches
        RRTConnect's route choice (e.g. around a door that is likely closed)."""
        ss = self._ss
        best = self._post_process(ss.getSolutionPath())
        best_cost = self.path_cost(best[:, :2].tolist())
        restarts = 0
        while True:
            left = deadline - time.perf_counter()
            if left <= 1e-3:
                if restarts >= self.config.refine_min_restarts:
                    return best
                left = self.config.time_budget_s
            restarts += 1
            ss.clear()
            ss.setStartAndGoalStates(self._state(start), self._state(goal))
            ss.solve(
                ob.plannerOrTerminationCondition(
                    ob.timedPlannerTerminationCondition(left),
                    ob.exactSolnPlannerTerminationCondition(ss.getProblemDefinition()),
                )
            )
            if not ss.haveExactSolutionPath():
                return best
            cand = self._post_process(ss.getSolutionPath())
            cost = self.path_cost(cand[:, :2].tolist())
            if cost < best_cost:
                best, best_cost = cand, cost

    # -- post-processing ---------------------------------------------------------------

    def _states_of(self, path: og.PathGeometric) -> FloatArray:
        if self._se2:
            return np.array([(s.getX(), s.getY(), s.getYaw()) for s in path.getStates()])
        return np.array([(s[0], s[1], 0.0) for s in path.getStates()])

    def _post_process(self, path: og.PathGeometric) -> FloatArray:
        """Simplify (objective-aware), smooth, shortcut; every stage is re-validated
        densely against the validity grid, and a stage that breaks validity is undone."""
        cfg = self.config
        raw = self._states_of(path)
        best = raw
        simplifier = og.PathSimplifier(self._si, self._ss.getGoal(), self._post_objective)
        try:
            simplifier.simplify(path, cfg.simplify_time_s)
            simplified = self._states_of(path)
            if self.path_valid(simplified):
                best = simplified
            if cfg.smooth:
                simplifier.smoothBSpline(path, 3)
                smoothed = self._states_of(path)
                if (
                    self.path_valid(smoothed)
                    and self.path_cost(smoothed[:, :2].tolist())
                    <= self.path_cost(best[:, :2].tolist()) * 1.02
                ):
                    best = smoothed
        except RuntimeError:
            best = raw
        if not self._se2 and cfg.shortcut_iterations > 0:
            best = _shortcut(self, best, cfg.shortcut_iterations)
        return best

    def path_valid(self, pts: npt.ArrayLike) -> bool:
        """Exact validity of a polyline of ``(x, y[, yaw])`` map-frame points: every cell
        every segment passes through is free (for SE(2): for the footprint's yaw)."""
        arr = np.asarray(pts, dtype=float)
        if arr.ndim != 2 or len(arr) == 0 or arr.shape[1] < 2 or not np.isfinite(arr).all():
            return False
        if len(arr) == 1:
            arr = np.vstack([arr, arr])
        seg = self._grid.segment_free
        fb = self._free_bytes
        if self._se2 and arr.shape[1] >= 3:
            for a, b in zip(arr[:-1], arr[1:], strict=True):
                dyaw = math.remainder(float(b[2] - a[2]), 2.0 * math.pi)
                if not seg(a[0], a[1], b[0], b[1], fb, float(a[2]), dyaw):
                    return False
            return True
        return all(
            seg(a[0], a[1], b[0], b[1], fb[:1]) for a, b in zip(arr[:-1], arr[1:], strict=True)
        )

    def path_cost(self, xy: list[list[float]] | list[tuple[float, float]]) -> float:
        """Objective value of a polyline in the map frame (metres-equivalent)."""
        cfg = self.config
        total = 0.0
        for (ax, ay), (bx, by) in zip(xy, xy[1:], strict=False):
            total += segment_cost(
                self._grid, ax, ay, bx, by, cfg.cost_weight, cfg.cost_sample_spacing_m
            )
        return total

    def _resample(self, pts: FloatArray, start: Pose2D, goal: Pose2D) -> list[Pose2D]:
        spacing = self.config.waypoint_spacing_m
        dense = _densify(pts, spacing, self._se2)
        xy = dense[:, :2]
        if self._se2:
            yaw = dense[:, 2]
        else:
            d = np.diff(xy, axis=0)
            heading = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
            yaw = np.concatenate([heading, heading[-1:]]) if len(heading) else np.zeros(1)
        out = [(float(x), float(y), float(a)) for (x, y), a in zip(xy, yaw, strict=True)]
        out[0] = start
        out[-1] = goal
        return out


def _densify(pts: FloatArray, spacing: float, se2: bool) -> FloatArray:
    """Points at most ``spacing`` apart along the polyline (yaw interpolated the short
    way round for SE(2))."""
    if len(pts) < 2:
        return pts.copy()
    seg = np.diff(pts[:, :2], axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    n = np.maximum(1, np.ceil(seg_len / spacing).astype(int))
    idx = np.repeat(np.arange(len(seg)), n)
    # Fraction along each segment for every generated point.
    offsets = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    t = offsets / np.repeat(n, n)
    a = pts[idx]
    b = pts[idx + 1]
    out = a + (b - a) * t[:, None]
    if se2:
        dyaw = np.angle(np.exp(1j * (b[:, 2] - a[:, 2])))
        out[:, 2] = np.angle(np.exp(1j * (a[:, 2] + dyaw * t)))
    return np.vstack([out, pts[-1:]])


def _shortcut(planner: _OmplProblem, pts: FloatArray, iterations: int) -> FloatArray:
    """Deterministic cost-checked shortcutting: try to join vertex i directly to later
    vertices, keeping a shortcut only if it is valid and lowers the objective."""
    xy = [tuple(p[:2]) for p in pts]
    it = 0
    i = 0
    while i < len(xy) - 2 and it < iterations:
        j = len(xy) - 1
        while j > i + 1 and it < iterations:
            it += 1
            seg = np.array([xy[i], xy[j]])
            if planner.path_valid(seg):
                old = planner.path_cost(xy[i : j + 1])
                new = planner.path_cost([xy[i], xy[j]])
                if new <= old:
                    xy = xy[: i + 1] + xy[j:]
                    break
            j -= 1
        i += 1
    arr = np.zeros((len(xy), 3))
    arr[:, :2] = np.array(xy)
    return arr
