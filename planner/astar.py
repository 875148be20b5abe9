"""Grid A* on the costmap: the ``astar`` :class:`~planner.seams.GlobalPlanner` plugin.

Selected with ``global_planner: {plugin: astar, ...}``. It searches the 8-connected
lattice of the costmap's free cells (a diagonal step only where both cells beside it are
free, so no step cuts a corner) for the path of least ``∫ (1 + cost_weight · cost) ds``,
the objective the OMPL planner also minimises: a step of length ``L`` between cells of
cost ``c_u`` and ``c_v`` costs ``L (1 + cost_weight (c_u + c_v) / 2)`` metres. The
heuristic is the octile distance, which never overestimates (every step costs at least
its length), so the lattice path found is the lattice optimum.

The lattice path then has its corners pulled (``smooth``), towards the any-angle path
Theta* would find: from each kept vertex the path goes straight on past the lattice
path's turning points for as long as the segment to the next one touches only free
cells (corners included) and does not raise the objective (sampled every
``cost_sample_spacing_m``). Planning is deterministic.

Poses are ``(x_m, y_m, yaw_rad)`` in the map frame; waypoints are spaced about
``waypoint_spacing_m`` apart with the yaw along the direction of travel, the start and
goal poses first and last. Typed failures as the OMPL planner's: ``start_occupied``
(and off the map), ``goal_occupied``, ``no_path`` (start and goal in different
4-connected free regions, which for this lattice is exactly "unreachable"), ``timeout``.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from planner.costmap import Costmap
from planner.robot import RobotModel
from planner.seams import Plan, PlanFailed, PlanFailure, Pose2D

__all__ = ["AStarPlanner", "AStarPlannerConfig"]

FloatArray = npt.NDArray[np.float64]
_SQRT2 = math.sqrt(2.0)
_CHECK_EVERY = 4096  # pops between looks at the clock


@dataclass(frozen=True)
class AStarPlannerConfig:
    """The ``astar`` global planner (``global_planner: {plugin: astar, ...}``).

    Attributes:
        plugin: the registered name that selects this planner.
        cost_weight: a metre through cells of cost ``c`` costs ``1 + cost_weight * c``
            metres (as the OMPL planner's).
        smooth: pull the lattice path's corners (any-angle shortcuts that keep to free
            cells and do not raise the objective).
        cost_sample_spacing_m: the objective of a shortcut is sampled this far apart.
        waypoint_spacing_m: the plan's waypoints are about this far apart.
        start_escape_m: a start inside the inflated zone is planned from the nearest
            free cell within this distance; the plan begins with the short way out
            (0: fail ``start_occupied``).
        time_budget_s: the search gives up (``timeout``) after this long.
    """

    plugin: Literal["astar"] = "astar"
    cost_weight: float = 2.0
    smooth: bool = True
    cost_sample_spacing_m: float = 0.2
    waypoint_spacing_m: float = 0.1
    start_escape_m: float = 0.3
    time_budget_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cost_weight) and self.cost_weight >= 0):
            raise ValueError("cost_weight must be finite and >= 0")
        if not (self.waypoint_spacing_m > 0 and self.cost_sample_spacing_m > 0):
            raise ValueError("spacings must be positive")
        if not (self.start_escape_m >= 0 and math.isfinite(self.start_escape_m)):
            raise ValueError("start_escape_m must be finite and >= 0")
        if not (self.time_budget_s > 0 and math.isfinite(self.time_budget_s)):
            raise ValueError("time_budget_s must be positive and finite")


class AStarPlanner:
    """The ``astar`` global planner on the costmap it was last given. The search's tables
    are kept for the current and the previous costmap, as the OMPL planner keeps its
    problems. Not thread-safe: one call at a time per instance."""

    def __init__(self, config: AStarPlannerConfig | None = None,
                 robot: RobotModel | None = None, costmap: Costmap | None = None) -> None:
        self.config = config or AStarPlannerConfig()
        self.robot = robot or RobotModel()
        self._current: _Lattice | None = None
        self._previous: _Lattice | None = None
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
        self._current, self._previous = _Lattice(costmap, self.config), cur

    def plan(self, start: Pose2D, goal: Pose2D, now_s: float = 0.0) -> Plan | PlanFailed:
        """Plan from ``start`` to ``goal`` (map-frame poses); the costs do not depend on
        ``now_s``."""
        if self._current is None:
            raise RuntimeError("AStarPlanner.set_costmap must be called before planning")
        return self._current.plan(start, goal)

    def is_valid(self, pose: Pose2D) -> bool:
        """Whether the robot's centre may stand at ``pose`` (map frame)."""
        if self._current is None:
            raise RuntimeError("AStarPlanner.set_costmap must be called first")
        return self._current.cell_of(pose) is not None


class _Lattice:
    """One costmap's search tables (padded by a ring of blocked cells, so that no
    neighbour index leaves the grid) and the queries on it."""

    def __init__(self, costmap: Costmap, config: AStarPlannerConfig) -> None:
        self.costmap = costmap
        self.config = config
        h, w = costmap.shape
        self.h, self.w = h, w
        self.pw = w + 2  # padded row length
        free = np.zeros((h + 2, w + 2), dtype=bool)
        free[1:-1, 1:-1] = costmap.free
        self._free_grid = free
        self.free = free.ravel().tobytes()
        half = np.zeros((h + 2, w + 2))
        half[1:-1, 1:-1] = 0.5 * config.cost_weight * costmap.cost
        self.half_cost: list[float] = half.ravel().tolist()
        # With no corner cutting, the lattice connects exactly the 4-connected regions.
        labels, _ = ndimage.label(costmap.free)
        self.labels = np.asarray(labels)
        pw, res = self.pw, costmap.resolution_m
        # (index offset, step length m, the two side cells a diagonal needs free)
        self.moves: tuple[tuple[int, float, int, int], ...] = (
            (1, res, 0, 0), (-1, res, 0, 0), (pw, res, 0, 0), (-pw, res, 0, 0),
            (pw + 1, res * _SQRT2, pw, 1), (pw - 1, res * _SQRT2, pw, -1),
            (-pw + 1, res * _SQRT2, -pw, 1), (-pw - 1, res * _SQRT2, -pw, -1),
        )

    # -- cells -------------------------------------------------------------------------

    def cell_of(self, pose: Pose2D) -> tuple[int, int] | None:
        """The free (row, col) under a map-frame pose, or None (blocked, off the map,
        not finite)."""
        if not all(math.isfinite(v) for v in pose[:2]):
            return None
        row, col, inside = self.costmap.world_to_cell(pose[0], pose[1])
        if not bool(inside):
            return None
        r, c = int(row), int(col)
        return (r, c) if self.costmap.free[r, c] else None

    def _escape(self, start: Pose2D) -> Pose2D | None:
        """The centre of the free cell nearest ``start`` within ``start_escape_m``."""
        cm, radius = self.costmap, self.config.start_escape_m
        if radius <= 0 or not all(math.isfinite(v) for v in start):
            return None
        row, col, inside = cm.world_to_cell(start[0], start[1])
        if not bool(inside):
            return None
        n = int(math.ceil(radius / cm.resolution_m))
        r0, c0 = int(row), int(col)
        rr, cc = np.meshgrid(np.arange(max(0, r0 - n), min(self.h, r0 + n + 1)),
                             np.arange(max(0, c0 - n), min(self.w, c0 + n + 1)), indexing="ij")
        ok = cm.free[rr, cc]
        if not ok.any():
            return None
        x, y = cm.cell_to_world(rr[ok], cc[ok])
        d = np.hypot(x - start[0], y - start[1])
        k = int(np.argmin(d))
        if d[k] > radius:
            return None
        return (float(x[k]), float(y[k]), start[2])

    # -- the query -----------------------------------------------------------------------

    def plan(self, start: Pose2D, goal: Pose2D) -> Plan | PlanFailed:
        t0 = time.perf_counter()
        start = (float(start[0]), float(start[1]), float(start[2]))
        goal = (float(goal[0]), float(goal[1]), float(goal[2]))
        prefix: list[Pose2D] = []
        s_cell = self.cell_of(start)
        if s_cell is None:
            escape = self._escape(start)
            if escape is None:
                return PlanFailed(PlanFailure.START_OCCUPIED, f"start {start}")
            prefix, start = [start], escape
            s_cell = self.cell_of(start)
            assert s_cell is not None
        g_cell = self.cell_of(goal)
        if g_cell is None:
            return PlanFailed(PlanFailure.GOAL_OCCUPIED, f"goal {goal}")
        if self.labels[s_cell] != self.labels[g_cell]:
            return PlanFailed(PlanFailure.NO_PATH, "start and goal are in separate regions")
        pw = self.pw
        cells = self._search((s_cell[0] + 1) * pw + s_cell[1] + 1,
                             (g_cell[0] + 1) * pw + g_cell[1] + 1, t0)
        t_search = time.perf_counter() - t0
        if cells is None:
            return PlanFailed(PlanFailure.TIMEOUT,
                              f"no path within {self.config.time_budget_s:.3f} s")
        rows, cols = np.divmod(np.asarray(cells, dtype=np.int64), pw)
        cx, cy = self.costmap.cell_to_world(rows - 1, cols - 1)
        pts = np.column_stack([cx, cy])
        pts[0], pts[-1] = start[:2], goal[:2]  # both lie in their end cells
        if self.config.smooth and len(pts) > 2:
            pts = self._pull(pts)
        if prefix:
            pts = np.vstack([np.asarray(prefix[0][:2]), pts])
            start = prefix[0]
        waypoints = _waypoints(pts, start, goal, self.config.waypoint_spacing_m)
        return Plan(waypoints=waypoints, length_m=_length(pts), cost=self.polyline_cost(pts),
                    time_to_first_solution_s=t_search,
                    planning_time_s=time.perf_counter() - t0, planner="astar")

    def _search(self, s: int, g: int, t0: float) -> list[int] | None:
        """A* from padded cell ``s`` to ``g``: the lattice path's padded cells, or None
        when the time budget ran out."""
        free, half, moves, pw = self.free, self.half_cost, self.moves, self.pw
        res = self.costmap.resolution_m
        diag = (_SQRT2 - 1.0) * res
        gr, gc = divmod(g, pw)
        n = len(free)
        inf = math.inf
        dist = [inf] * n
        parent = [-1] * n
        closed = bytearray(n)
        dist[s] = 0.0
        heap: list[tuple[float, int]] = [(0.0, s)]
        push, pop = heapq.heappush, heapq.heappop
        deadline = t0 + self.config.time_budget_s
        pops = 0
        while heap:
            _, u = pop(heap)
            if closed[u]:
                continue
            if u == g:
                path = [u]
                while path[-1] != s:
                    path.append(parent[path[-1]])
                path.reverse()
                return path
            closed[u] = 1
            pops += 1
            if pops % _CHECK_EVERY == 0 and time.perf_counter() > deadline:
                return None
            du, hu = dist[u], half[u]
            for off, length, side_r, side_c in moves:
                v = u + off
                if not free[v] or closed[v]:
                    continue
                if side_r and not (free[u + side_r] and free[u + side_c]):
                    continue
                dv = du + length * (1.0 + hu + half[v])
                if dv < dist[v]:
                    dist[v] = dv
                    parent[v] = u
                    vr, vc = divmod(v, pw)
                    ar, ac = abs(vr - gr), abs(vc - gc)
                    push(heap, (dv + res * (ar if ar > ac else ac) + diag * (ac if ar > ac else ar), v))
        return None

    # -- corner pulling ---------------------------------------------------------------

    def _pull(self, pts: FloatArray) -> FloatArray:
        """Shortcut the lattice path between its turning points (see the module
        docstring); the ends stay where they are."""
        d = np.diff(pts, axis=0)
        turn = np.flatnonzero(np.any(np.abs(np.diff(d, axis=0)) > 1e-9, axis=1)) + 1
        keep = np.concatenate([[0], turn, [len(pts) - 1]])
        pts = pts[keep]
        piece = np.array([self.segment_cost(a, b) for a, b in zip(pts[:-1], pts[1:], strict=True)])
        along = np.concatenate([[0.0], np.cumsum(piece)])  # objective of pts[0..k]
        out = [pts[0]]
        i, last = 0, len(pts) - 1
        while i < last:
            j = i + 1
            while j < last and self.line_free(pts[i], pts[j + 1]) and \
                    self.segment_cost(pts[i], pts[j + 1]) <= along[j + 1] - along[i] + 1e-9:
                j += 1
            out.append(pts[j])
            i = j
        return np.asarray(out)

    def line_free(self, a: FloatArray, b: FloatArray) -> bool:
        """Whether every cell the segment a→b (map frame) touches is free, the cells at
        a corner it passes through included."""
        gx, gy = self.costmap.world_to_grid_f(np.array([a[0], b[0]]), np.array([a[1], b[1]]))
        x0, y0, x1, y1 = float(gx[0]), float(gy[0]), float(gx[1]), float(gy[1])
        dx, dy = x1 - x0, y1 - y0
        ts = [np.array([0.0, 1.0])]
        corners_x: FloatArray = np.zeros(0)
        corners_y: FloatArray = np.zeros(0)
        if dx != 0.0:
            kx = np.arange(math.floor(min(x0, x1)) + 1, math.ceil(max(x0, x1)), dtype=np.float64)
            tx = (kx - x0) / dx
            ts.append(tx)
            yc = y0 + tx * dy
            at_corner = np.abs(yc - np.round(yc)) < 1e-9
            corners_x, corners_y = kx[at_corner], np.round(yc[at_corner])
        if dy != 0.0:
            ky = np.arange(math.floor(min(y0, y1)) + 1, math.ceil(max(y0, y1)))
            ts.append((ky - y0) / dy)
        t = np.unique(np.concatenate(ts))
        mid = 0.5 * (t[:-1] + t[1:]) if len(t) > 1 else t
        col = np.floor(x0 + mid * dx).astype(np.int64)
        row = np.floor(y0 + mid * dy).astype(np.int64)
        if corners_x.size:
            cxs = corners_x.astype(np.int64)
            cys = corners_y.astype(np.int64)
            col = np.concatenate([col, cxs - 1, cxs, cxs - 1, cxs])
            row = np.concatenate([row, cys - 1, cys - 1, cys, cys])
        # Padded indices: the ring around the map is blocked, beyond it is off the map.
        col, row = col + 1, row + 1
        if col.min() < 0 or row.min() < 0 or col.max() >= self.pw or row.max() >= self.h + 2:
            return False
        return bool(self._free_grid[row, col].all())

    def segment_cost(self, a: FloatArray, b: FloatArray) -> float:
        """The objective of the straight move a→b: its length times (1 + cost_weight ×
        the mean cost sampled every ``cost_sample_spacing_m``), metres."""
        length = math.hypot(float(b[0] - a[0]), float(b[1] - a[1]))
        w = self.config.cost_weight
        if length == 0.0 or w == 0.0:
            return length
        n = int(length / self.config.cost_sample_spacing_m) + 1
        t = np.linspace(0.0, 1.0, n + 1)
        c = self.costmap.cost_at(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
        return length * (1.0 + w * float(c.mean()))

    def polyline_cost(self, pts: FloatArray) -> float:
        return float(sum(self.segment_cost(a, b) for a, b in zip(pts[:-1], pts[1:], strict=True)))


def _length(pts: FloatArray) -> float:
    return float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0


def _waypoints(pts: FloatArray, start: Pose2D, goal: Pose2D, spacing_m: float) -> list[Pose2D]:
    """The polyline resampled at most ``spacing_m`` apart, yaw along the travel, with the
    start and goal poses at its ends."""
    if len(pts) < 2:
        return [start, goal]
    seg = np.diff(pts, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing_m).astype(np.int64))
    idx = np.repeat(np.arange(len(seg)), n)
    t = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    xy = np.vstack([pts[idx] + seg[idx] * t[:, None], pts[-1:]])
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    yaw = np.concatenate([heading[idx], heading[-1:]])
    out = [(float(x), float(y), float(a)) for (x, y), a in zip(xy, yaw, strict=True)]
    out[0], out[-1] = start, goal
    return out
