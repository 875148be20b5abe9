"""Local control: a dynamic-window (DWA) controller that follows the global plan and
avoids what the live laser scan shows, plus a goal checker and a progress monitor.

:class:`DwaController` is the ``dwa`` :class:`~planner.seams.Controller` plugin. Frames:
the robot pose and the plan are in the ``map`` frame (REP-103, metres, yaw CCW radians);
velocities are in ``base_link`` (``v`` forward m/s, ``w`` yaw rate rad/s). Scan beams are
``ranges_m``/``angles_rad`` in the ``laser`` frame, whose pose in ``base_link`` is
``laser_pose``. The footprint radius and the velocity and acceleration limits are the
robot's (:class:`~planner.robot.RobotModel`); :class:`DwaConfig` holds the tuning,
including the yaw acceleration the dynamic window assumes.

How a step works (all vectorised; no Python loop over beams, samples or steps):

1. The scan's hit points are put in ``base_link`` and rasterised into a robot-centred
   grid; one Euclidean distance transform gives the distance to the nearest hit point
   for every cell (one pass over all beams).
2. ``v_samples x w_samples`` constant-velocity arcs inside the dynamic window (velocity
   limits and acceleration limits over one control period) are rolled out in closed form
   over ``horizon_s`` (samples x steps array of poses in ``base_link``).
3. The clearance of every rollout pose is read from the distance grid. A sample is
   admissible only if the robot can brake to a stop, at ``max_decel_mps2``, before the
   first pose closer than ``radius_m + safety_margin_m`` to a hit point.
4. Admissible samples are scored on distance to the path, progress towards a carrot
   point ``lookahead_m`` along the plan, heading, clearance, speed and the map cost;
   if none is admissible the controller brakes as hard as allowed (``blocked``), or,
   standing still and facing away from the path, turns towards it on the spot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial import cKDTree

from planner.costmap import Costmap
from planner.robot import RobotModel
from planner.seams import ControlOutput, Scan, step_time

__all__ = [
    "DwaConfig",
    "DwaController",
    "GoalChecker",
    "ProgressMonitor",
]

Pose2D = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DwaConfig:
    """Tuning of the ``dwa`` controller (``controller: {plugin: dwa, ...}``).

    Attributes:
        plugin: the registered name that selects this controller.
        min_speed_mps: the slowest forward command; 0: no reversing, the scan does not
            see behind.
        control_period_s: one step of the node's clock; also the dynamic window's dt.
        horizon_s, rollout_dt_s: how far and how finely each sample is rolled out.
        v_samples, w_samples: samples per axis of the dynamic window.
        safety_margin_m: a rollout closer than radius + this to a hit point collides.
        slow_clearance_m, slow_speed_mps: a rollout whose centre passes nearer than this
            to a hit point (a 1 m doorway, a corner; not the middle of a 1.5 m corridor)
            goes no faster than the slow speed, which leaves time to react to what the
            last scan did not show.
        reaction_s: the delay between a scan and the command it leads to taking effect
            (processing, transport, the base's own loop), allowed for in the stopping
            distance; faster than real time it is more robot time, not less.
        creep_speed_mps, creep_clearance_m: inside the safety margin (a 1 m doorway
            leaves a 0.7 m robot 15 cm a side), rollouts no faster than the creep speed
            that stay more than radius + creep clearance from every hit point, and get
            no more than a grid cell closer, are admissible: the robot creeps along the
            edge of a doorway rather than freezing in it, but not at a wall. Nearer than
            that already, rollouts that get no closer and stay outside the radius are.
        escape_gain_m: inside the safety margin, or with a noisy hit already inside
            the radius (a door shut in front of the robot leaves it a centimetre from
            the leaf), a rollout no faster than the creep speed whose exact distance to
            the nearest hit point never falls below where it starts, and ends at least
            this much farther, is admissible: it leaves the contact. The grid's cells
            are too coarse to see so short a move, and turning on the spot alone never
            frees a robot whose plan runs along the wall. About the laser's range noise.
        lookahead_m, min_lookahead_m: the carrot's distance along the plan; the shorter
            one when an obstacle is nearer than ``slow_clearance_m`` (a doorway), where a
            far carrot pulls the robot across the corner it is turning round.
        local_grid_size_m, local_grid_resolution_m: the robot-centred scan grid.
        path_weight, progress_weight, heading_weight, clearance_weight, speed_weight,
            map_cost_weight: the scoring terms.
        goal_xy_tolerance_m, goal_yaw_tolerance_rad: goal reached within these.
        goal_xy_hysteresis_m: once within ``goal_xy_tolerance_m`` of a goal, its position
            stays reached up to this much farther (:class:`GoalChecker`).
        rotate_gain: rad/s per rad of yaw error when turning on the spot.
        turn_in_place_rad: blocked, still, and the carrot this far off the heading:
            turn towards it on the spot.
        yaw_accel_radps2: the yaw acceleration the controller assumes; None: the
            robot's limit. 2.0 is above the SCITOS-G5's 1.5 on purpose: a dynamic window
            that reaches a little past what the base turns in one period (the base ramps
            to the command at its own limit) keeps DWA from freezing in 1 m doorways.
    """

    plugin: Literal["dwa"] = "dwa"
    min_speed_mps: float = 0.0
    control_period_s: float = 0.1
    horizon_s: float = 1.5
    rollout_dt_s: float = 0.1
    v_samples: int = 11
    w_samples: int = 21
    safety_margin_m: float = 0.05
    slow_clearance_m: float = 0.6
    slow_speed_mps: float = 0.25
    reaction_s: float = 0.15
    creep_speed_mps: float = 0.1
    creep_clearance_m: float = 0.02
    escape_gain_m: float = 0.01
    lookahead_m: float = 1.0
    min_lookahead_m: float = 0.4
    local_grid_size_m: float = 6.0
    local_grid_resolution_m: float = 0.05
    path_weight: float = 1.0
    progress_weight: float = 2.0
    heading_weight: float = 0.3
    clearance_weight: float = 0.2
    speed_weight: float = 0.5
    map_cost_weight: float = 0.5
    goal_xy_tolerance_m: float = 0.2
    goal_yaw_tolerance_rad: float = 0.2
    goal_xy_hysteresis_m: float = 0.1
    rotate_gain: float = 1.5
    turn_in_place_rad: float = 0.5
    yaw_accel_radps2: float | None = 2.0

    def __post_init__(self) -> None:
        if self.yaw_accel_radps2 is not None and not (
            math.isfinite(self.yaw_accel_radps2) and self.yaw_accel_radps2 > 0
        ):
            raise ValueError("yaw_accel_radps2 must be positive and finite (or null)")
        if not (self.control_period_s > 0 and math.isfinite(self.control_period_s)):
            raise ValueError("control_period_s must be positive and finite")
        if not (math.isfinite(self.goal_xy_hysteresis_m) and self.goal_xy_hysteresis_m >= 0):
            raise ValueError("goal_xy_hysteresis_m must be finite and >= 0")
        if self.v_samples < 2 or self.w_samples < 2:
            raise ValueError("need at least two samples per axis")
        if self.rollout_dt_s <= 0 or self.horizon_s < self.rollout_dt_s:
            raise ValueError("need 0 < rollout_dt_s <= horizon_s")


class GoalChecker:
    """Goal reached when within ``xy_tolerance_m`` and ``yaw_tolerance_rad``.

    Stateful in position, like Nav2's ``SimpleGoalChecker`` with ``stateful: true``: once
    the robot has come within ``xy_tolerance_m`` of a goal, the position counts as
    reached for that goal while it stays within ``xy_tolerance_m + xy_hysteresis_m``.
    A robot that stops at the edge of the tolerance and turns on the spot to the goal's
    heading moves its estimate by a centimetre or two (the laser is not on the axis it
    turns about, the filter jitters); without the latch each such step out of the
    tolerance sends it back to following the plan, whose end now lies behind it, and it
    swings to and fro until the progress monitor calls it stuck. Another goal clears
    the latch.
    """

    def __init__(self, xy_tolerance_m: float = 0.2, yaw_tolerance_rad: float = 0.2,
                 xy_hysteresis_m: float = 0.1) -> None:
        self.xy_tolerance_m = xy_tolerance_m
        self.yaw_tolerance_rad = yaw_tolerance_rad
        self.xy_hysteresis_m = xy_hysteresis_m
        self._latched: tuple[float, float] | None = None

    def xy_reached(self, pose: Pose2D, goal: Pose2D) -> bool:
        key = (float(goal[0]), float(goal[1]))
        d = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
        if d <= self.xy_tolerance_m:
            self._latched = key
            return True
        if self._latched != key:
            self._latched = None
            return False
        return d <= self.xy_tolerance_m + self.xy_hysteresis_m

    def reached(self, pose: Pose2D, goal: Pose2D) -> bool:
        dyaw = abs(math.remainder(goal[2] - pose[2], 2.0 * math.pi))
        return self.xy_reached(pose, goal) and dyaw <= self.yaw_tolerance_rad


class ProgressMonitor:
    """Stuck when the robot has not moved ``required_movement_m`` from a reference pose
    for ``time_allowance_s`` seconds. Time is given by the caller (seconds, any epoch).

    Each update counts at most ``max_step_s`` of the time since the previous one: a longer
    gap is the control loop stalled (a slow plan, which at a simulator's real-time factor
    of 12 takes a second of wall and 12 s of sim time; a clock jump), not the robot
    failing to move."""

    def __init__(self, required_movement_m: float = 0.3, time_allowance_s: float = 10.0,
                 max_step_s: float = 1.0) -> None:
        self.required_movement_m = required_movement_m
        self.time_allowance_s = time_allowance_s
        self.max_step_s = max_step_s
        self._ref: Pose2D | None = None
        self._last_t = 0.0
        self._still_s = 0.0

    def reset(self, pose: Pose2D, now_s: float) -> None:
        self._ref = pose
        self._last_t = now_s
        self._still_s = 0.0

    def update(self, pose: Pose2D, now_s: float) -> bool:
        """Feed the current pose; returns True when stuck. Non-finite poses are ignored."""
        if not all(math.isfinite(v) for v in pose) or not math.isfinite(now_s):
            return False
        if self._ref is None:
            self.reset(pose, now_s)
            return False
        if math.hypot(pose[0] - self._ref[0], pose[1] - self._ref[1]) >= self.required_movement_m:
            self.reset(pose, now_s)
            return False
        self._still_s += step_time(now_s, self._last_t, self.max_step_s)
        self._last_t = now_s
        return self._still_s > self.time_allowance_s


def _linspace(start: float, stop: float, num: int) -> FloatArray:
    """``np.linspace(start, stop, num)`` for num >= 2, element for element, without its
    per-call overhead (the controller calls it twice a step)."""
    div = num - 1
    delta = stop - start
    step = delta / div
    y = np.arange(num, dtype=np.float64)
    if step == 0:
        y /= div
        y *= delta
    else:
        y *= step
    y += start
    y[-1] = stop
    return y


class DwaController:
    """Dynamic-window controller (see the module docstring). Stateless between steps
    apart from precomputed tables and its goal checker's latch on the last goal reached
    in position (:class:`GoalChecker`), so one instance may follow many plans."""

    def __init__(self, config: DwaConfig | None = None, robot: RobotModel | None = None) -> None:
        self.config = cfg = config or DwaConfig()
        self.robot = robot or RobotModel()
        self._yaw_accel = (
            cfg.yaw_accel_radps2 if cfg.yaw_accel_radps2 is not None
            else self.robot.max_yaw_accel_radps2
        )
        n = int(round(cfg.local_grid_size_m / cfg.local_grid_resolution_m))
        self._n = n + (n % 2)  # even, so base_link sits on a cell corner
        self._half_m = 0.5 * self._n * cfg.local_grid_resolution_m
        self._rows, self._cols = np.indices((self._n, self._n), dtype=np.int32)
        steps = int(round(cfg.horizon_s / cfg.rollout_dt_s))
        self._t = cfg.rollout_dt_s * np.arange(1, steps + 1)  # (T,)
        self.goal_checker = GoalChecker(cfg.goal_xy_tolerance_m, cfg.goal_yaw_tolerance_rad,
                                        cfg.goal_xy_hysteresis_m)

    @property
    def control_period_s(self) -> float:
        return self.config.control_period_s

    def goal_reached(self, pose: Pose2D, goal: Pose2D) -> bool:
        return self.goal_checker.reached(pose, goal)

    # -- scan -------------------------------------------------------------------------

    def _distance_grid(self, scan: Scan) -> tuple[FloatArray, int, float, FloatArray]:
        """Distance (m) from every local-grid cell to the nearest hit point, the number
        of dropped beams, the nearest hit's range from base_link, and the hit points
        (N, 2) in base_link."""
        cfg = self.config
        r = np.asarray(scan.ranges_m, dtype=float).ravel()
        a = np.asarray(scan.angles_rad, dtype=float).ravel()
        if r.shape != a.shape:
            raise ValueError("ranges_m and angles_rad must have the same length")
        lx, ly, lyaw = scan.laser_pose
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & np.isfinite(a) & (r >= scan.range_min_m) & (r < scan.range_max_m)
        px = lx + r[ok] * np.cos(lyaw + a[ok])
        py = ly + r[ok] * np.sin(lyaw + a[ok])
        res = cfg.local_grid_resolution_m
        col = np.floor((px + self._half_m) / res).astype(np.intp)
        row = np.floor((py + self._half_m) / res).astype(np.intp)
        inside = (col >= 0) & (col < self._n) & (row >= 0) & (row < self._n)
        dropped = int(r.size - inside.sum())
        nearest = float(np.hypot(px, py).min()) if px.size else math.inf
        points = np.stack([px, py], axis=1)
        if not inside.any():
            return np.full((self._n, self._n), math.inf), dropped, nearest, points
        occ = np.zeros((self._n, self._n), dtype=bool)
        occ[row[inside], col[inside]] = True
        # The nearest hit cell of every cell; its distance from integer offsets, which
        # is distance_transform_edt's own (sqrt of an exact sum of squares), made cheaper.
        ft = ndimage.distance_transform_edt(~occ, return_distances=False, return_indices=True)
        dr = ft[0] - self._rows
        dc = ft[1] - self._cols
        dr *= dr
        dc *= dc
        dr += dc
        dist = np.sqrt(dr.astype(np.float64)) * res
        # Cell centres are up to half a diagonal from the true hit point.
        return np.maximum(dist - 0.5 * math.sqrt(2.0) * res, 0.0), dropped, nearest, points

    # -- rollouts ---------------------------------------------------------------------

    def _window(self, v0: float, w0: float) -> tuple[FloatArray, FloatArray]:
        """The dynamic window's axes: forward speeds (V,) m/s and yaw rates (W,) rad/s."""
        cfg, lim = self.config, self.robot
        dt = cfg.control_period_s
        v_lo = max(cfg.min_speed_mps, v0 - lim.max_decel_mps2 * dt)
        v_hi = min(lim.max_speed_mps, v0 + lim.max_accel_mps2 * dt)
        if v_lo > v_hi:  # measured speed outside the limits: head back inside
            v_lo = v_hi = float(np.clip(v0, cfg.min_speed_mps, lim.max_speed_mps))
        w_lo = max(-lim.max_yaw_rate_radps, w0 - self._yaw_accel * dt)
        w_hi = min(lim.max_yaw_rate_radps, w0 + self._yaw_accel * dt)
        if w_lo > w_hi:
            w_lo = w_hi = float(np.clip(w0, -lim.max_yaw_rate_radps, lim.max_yaw_rate_radps))
        vs = _linspace(v_lo, v_hi, cfg.v_samples)
        ws = np.concatenate([_linspace(w_lo, w_hi, cfg.w_samples), [0.0]])
        # Sorted and without repeats, as np.unique gives them: no NaN and no -0.0 can be
        # among them (finite bounds, each a sum with a non-zero step or a limit).
        ws.sort()
        keep = np.empty(ws.size, dtype=bool)
        keep[0] = True
        np.not_equal(ws[1:], ws[:-1], out=keep[1:])
        ws = ws[keep]
        return vs, ws[(ws >= w_lo) & (ws <= w_hi)]

    def _rollout(
        self, vs: FloatArray, ws: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The samples of the window ``vs`` x ``ws``, speed-major: v and w (S,) with
        S = V·W, the poses x, y (S, T) in base_link of their constant-(v, w) arcs from the
        origin, and the arcs' final headings (S,)."""
        n_v, n_w = vs.size, ws.size
        n_t = self._t.size
        v = np.repeat(vs, n_w)
        w = np.repeat(ws[None, :], n_v, axis=0).ravel()
        t = self._t[None, :]
        # Every speed shares the yaw rates' headings: their trigonometry is W x T, not S x T.
        th_w = ws[:, None] * t
        small = np.abs(w) < 1e-6
        w_safe = np.where(small, 1.0, w)[:, None]
        v_over_w = (v[:, None] / w_safe).reshape(n_v, n_w, 1)
        x_arc = (v_over_w * np.sin(th_w)).reshape(-1, n_t)
        y_arc = (v_over_w * (1.0 - np.cos(th_w))).reshape(-1, n_t)
        x = np.where(small[:, None], v[:, None] * t, x_arc)
        y = np.where(small[:, None], 0.0, y_arc)
        return v, w, x, y, np.repeat(th_w[None, :, -1], n_v, axis=0).ravel()

    # -- the step ---------------------------------------------------------------------

    def compute(
        self,
        pose: Pose2D,
        velocity: tuple[float, float],
        plan: npt.ArrayLike,
        scan: Scan | None,
        costmap: Costmap | None = None,
    ) -> ControlOutput:
        """One control step.

        ``pose`` is the robot's map-frame pose, ``velocity`` its measured ``(v_mps,
        w_radps)``, ``plan`` an (N, 3) or (N, 2) array of map-frame waypoints ending at
        the goal. ``costmap`` (optional) adds the map's cost along each rollout as a
        soft term. Never raises on bad scan data; an unusable pose or plan stops the
        robot (``blocked``).
        """
        cfg, lim = self.config, self.robot
        path = np.asarray(plan, dtype=float)
        v0, w0 = (float(velocity[0]), float(velocity[1]))
        if not (math.isfinite(v0) and math.isfinite(w0)):
            v0 = w0 = 0.0
        if (
            path.ndim != 2
            or path.shape[0] == 0
            or path.shape[1] < 2
            or not np.isfinite(path[:, :2]).all()
            or not all(math.isfinite(p) for p in pose)
        ):
            return self._brake(v0, w0, math.inf, 0, 0)
        if scan is not None:
            dist_grid, dropped, nearest, points = self._distance_grid(scan)
        else:
            dist_grid, dropped, nearest = np.full((self._n, self._n), math.inf), 0, math.inf
            points = np.empty((0, 2))
        goal = path[-1]
        goal_yaw = float(goal[2]) if path.shape[1] >= 3 and math.isfinite(goal[2]) else pose[2]
        goal_pose = (float(goal[0]), float(goal[1]), goal_yaw)
        if self.goal_checker.reached(pose, goal_pose):
            return self._brake(v0, w0, nearest, dropped, 0, goal_reached=True)

        # The plan in base_link.
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = path[:, 0] - pose[0], path[:, 1] - pose[1]
        px, py = c * dx + s * dy, -s * dx + c * dy
        if self.goal_checker.xy_reached(pose, goal_pose):
            return self._rotate_to(goal_yaw - pose[2], v0, w0, nearest, dropped)

        # Carrot: lookahead_m along the plan from its point nearest to the robot.
        seg = np.hypot(np.diff(px), np.diff(py))
        along = np.concatenate([[0.0], np.cumsum(seg)])
        i_near = int(np.argmin(np.hypot(px, py)))
        # In a tight spot (a doorway) a far carrot pulls the robot across the corner it is
        # turning round; in the open it smooths the drive.
        lookahead = cfg.min_lookahead_m if nearest < cfg.slow_clearance_m else cfg.lookahead_m
        i_carrot = int(np.searchsorted(along, along[i_near] + lookahead))
        i_carrot = min(i_carrot, len(px) - 1)
        cx, cy = px[i_carrot], py[i_carrot]
        window = slice(i_near, i_carrot + 1)
        wx, wy = px[window], py[window]

        v, w, x, y, eth = self._rollout(*self._window(v0, w0))

        res = cfg.local_grid_resolution_m
        gc = np.floor((x + self._half_m) / res).astype(np.intp)
        gr = np.floor((y + self._half_m) / res).astype(np.intp)
        on_grid = (gc >= 0) & (gc < self._n) & (gr >= 0) & (gr < self._n)
        top = self._n - 1
        clear = np.where(
            on_grid, dist_grid[np.minimum(np.maximum(gr, 0), top), np.minimum(np.maximum(gc, 0), top)],
            np.inf,
        )
        clear_min = clear.min(axis=1)
        limit = lim.radius_m + cfg.safety_margin_m
        hit = clear < limit  # (S, T)
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), len(self._t))
        # Distance travelled before the first colliding pose (the previous step).
        t_free = np.where(first > 0, self._t[np.maximum(first - 1, 0)], 0.0)
        free_dist = np.abs(v) * t_free
        stop_dist = v**2 / (2.0 * lim.max_decel_mps2)
        collides = first < len(self._t)
        react = cfg.control_period_s + cfg.reaction_s
        admissible = ~collides | ((stop_dist + np.abs(v) * react) < free_dist)
        admissible &= (np.abs(v) <= cfg.slow_speed_mps + 1e-9) | (
            clear_min >= cfg.slow_clearance_m)
        # Inside the safety margin every rollout "collides" at its first step, and a
        # controller that admits nothing freezes in a doorway until a recovery shoves it.
        # Turning on the spot cannot bring a circular footprint closer to anything, and
        # a rollout that never gets closer and ends a cell farther away only moves away.
        here = float(dist_grid[self._n // 2, self._n // 2])
        if here < limit:
            away = (clear_min >= here) & (clear[:, -1] > here + res)
            # Creeping along an edge, not towards it: a cell of slack for the grid. Once
            # nearer than the creep clearance (a shut door met late, at a real-time
            # factor's reaction distance) it may still creep, getting no closer and
            # never into contact: otherwise only turning on the spot is left, and a
            # robot that faces along the edge to leave turns there for ever.
            floor = lim.radius_m + cfg.creep_clearance_m
            floor = max(floor, here - res) if here >= floor else max(lim.radius_m, here - 1e-6)
            creep = (np.abs(v) <= cfg.creep_speed_mps) & (clear_min >= floor)
            admissible |= (v == 0.0) | away | creep
        escape = self._escape(v, x, y, points, limit) if nearest < limit else None
        if escape is not None:
            admissible |= escape
        # Already inside the robot's radius: only turning on the spot, braking, or
        # leaving the contact is safe.
        if nearest < lim.radius_m:
            admissible &= (v <= 0.0) if escape is None else ((v <= 0.0) | escape)
        if not admissible.any():
            return self._turn_or_brake(pose, path, v0, w0, nearest, dropped, 0)

        ex, ey = x[:, -1], y[:, -1]
        d_path = np.min(np.hypot(ex[:, None] - wx[None, :], ey[:, None] - wy[None, :]), axis=1)
        d_carrot = np.hypot(cx - ex, cy - ey)
        carrot_heading = np.arctan2(cy - ey, cx - ex)
        heading_err = np.abs(np.angle(np.exp(1j * (carrot_heading - eth))))
        min_clear = np.minimum(clear_min, 2.0)
        score = (
            cfg.path_weight * d_path
            + cfg.progress_weight * d_carrot
            + cfg.heading_weight * heading_err
            + cfg.clearance_weight / np.maximum(min_clear, 1e-3)
            + cfg.speed_weight * (lim.max_speed_mps - v) / lim.max_speed_mps
        )
        if costmap is not None and cfg.map_cost_weight > 0:
            mx = pose[0] + c * x - s * y
            my = pose[1] + s * x + c * y
            score = score + cfg.map_cost_weight * costmap.cost_at(mx, my).mean(axis=1)
        score = np.where(admissible, score, np.inf)
        best = int(np.argmin(score))
        out = ControlOutput(
            v_mps=float(v[best]),
            w_radps=float(w[best]),
            # Blocked means no admissible way forward, even when turning on the spot is.
            blocked=not bool((admissible & (v > 0.0)).any()),
            goal_reached=False,
            clearance_m=nearest,
            dropped_beams=dropped,
            admissible=int(admissible.sum()),
        )
        if out.blocked:
            turn = self._turn_to_path(pose, path, v0, w0, nearest)
            if turn is not None:
                return replace(out, v_mps=0.0, w_radps=turn, blocked=False, turning_in_place=True)
        return out

    def _escape(self, v: FloatArray, x: FloatArray, y: FloatArray, points: FloatArray,
                limit_m: float) -> npt.NDArray[np.bool_]:
        """The creep-speed rollouts (S,) that leave a contact: their exact distance to
        the nearest hit point (base_link, m) never falls below its start and ends at
        least ``escape_gain_m`` farther."""
        cfg = self.config
        gain = cfg.escape_gain_m
        slow = np.flatnonzero((v > 0.0) & (v <= cfg.creep_speed_mps))
        out = np.zeros(v.shape, dtype=bool)
        reach = limit_m + float(np.abs(v[slow]).max(initial=0.0)) * float(self._t[-1]) + gain
        near = points[np.hypot(points[:, 0], points[:, 1]) < reach]
        if slow.size == 0 or near.shape[0] == 0:
            return out
        d0 = float(np.hypot(near[:, 0], near[:, 1]).min())
        poses = np.stack([x[slow].ravel(), y[slow].ravel()], axis=1)
        d = cKDTree(near).query(poses)[0].reshape(slow.size, -1)  # (S', T)
        out[slow] = (d.min(axis=1) >= d0) & (d[:, -1] >= d0 + gain)
        return out

    def _turn_or_brake(
        self,
        pose: Pose2D,
        path: FloatArray,
        v0: float,
        w0: float,
        nearest: float,
        dropped: int,
        admissible: int,
    ) -> ControlOutput:
        turn = self._turn_to_path(pose, path, v0, w0, nearest)
        if turn is None:
            return self._brake(v0, w0, nearest, dropped, admissible)
        return ControlOutput(0.0, turn, False, False, nearest, dropped, admissible,
                             turning_in_place=True)

    def _turn_to_path(
        self, pose: Pose2D, path: FloatArray, v0: float, w0: float, clearance_m: float
    ) -> float | None:
        """The yaw rate that turns a blocked robot towards its path's carrot, or None when
        it already faces it (then it is blocked for real), is moving, or something
        touches it."""
        cfg, lim = self.config, self.robot
        if clearance_m < lim.radius_m or abs(v0) > 1e-3:
            return None
        d = np.hypot(path[:, 0] - pose[0], path[:, 1] - pose[1])
        i = int(np.argmin(d))
        ahead = np.flatnonzero(d[i:] >= cfg.lookahead_m)
        j = i + int(ahead[0]) if ahead.size else len(path) - 1
        err = math.remainder(
            math.atan2(path[j, 1] - pose[1], path[j, 0] - pose[0]) - pose[2], 2.0 * math.pi
        )
        if abs(err) < cfg.turn_in_place_rad:
            return None
        w_goal = float(np.clip(cfg.rotate_gain * err, -lim.max_yaw_rate_radps,
                               lim.max_yaw_rate_radps))
        dw = self._yaw_accel * cfg.control_period_s
        return float(np.clip(w_goal, w0 - dw, w0 + dw))

    def _brake(
        self,
        v0: float,
        w0: float,
        nearest: float,
        dropped: int,
        admissible: int,
        goal_reached: bool = False,
    ) -> ControlOutput:
        lim = self.robot
        dt = self.config.control_period_s
        v = math.copysign(max(abs(v0) - lim.max_decel_mps2 * dt, 0.0), v0)
        w = math.copysign(max(abs(w0) - self._yaw_accel * dt, 0.0), w0)
        return ControlOutput(v, w, not goal_reached, goal_reached, nearest, dropped, admissible)

    def _rotate_to(
        self, yaw_err: float, v0: float, w0: float, nearest: float, dropped: int
    ) -> ControlOutput:
        """Turn on the spot towards the goal yaw (a circular footprint sweeps nothing)."""
        cfg, lim = self.config, self.robot
        dt = cfg.control_period_s
        err = math.remainder(yaw_err, 2.0 * math.pi)
        w_goal = float(
            np.clip(cfg.rotate_gain * err, -lim.max_yaw_rate_radps, lim.max_yaw_rate_radps)
        )
        dw = self._yaw_accel * dt
        w = float(np.clip(w_goal, w0 - dw, w0 + dw))
        v = math.copysign(max(abs(v0) - lim.max_decel_mps2 * dt, 0.0), v0)
        return ControlOutput(v, w, False, False, nearest, dropped, 1)
