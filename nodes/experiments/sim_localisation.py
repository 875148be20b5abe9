"""Simulation accuracy of the MCL localiser and the patrol mapper.

Four experiments in the simulated office (``configs/office.yaml``), all seeded and
deterministic, with no middleware and no clock:

1. **Tracking.** The SCITOS-G5 base drives a scripted patrol from the dock: east along the
   corridor, into every room whose door is open when it gets there, to the corridor's far
   end and back to the dock. A pure-pursuit follower steers on the *true* pose, so the
   route does not depend on the localiser. Odometry has the configured noise; the laser
   is the office's 1081-beam, 270° scanner with its range raised to 20 m. The localiser
   starts at the true pose with a small covariance; its map is the office rasterised at
   the patrol's start, and the world changes as the patrol goes on (doors, chairs,
   people). The figures are the position and heading RMSE against ground truth, sampled
   at every scan.
2. **Global localisation.** Each trial starts at a random pose in the free space that is
   reachable from the corridor at that time (a different time of the working day per
   trial), spreads the particles uniformly over the map's free space and wanders with a
   reactive obstacle-avoiding controller. A trial converges when the estimate comes
   within 0.5 m and 15° of the truth and stays there for :data:`STAY_M` (5 m) of travel;
   it counts if that began within 10 m of travel (a run ends 5 m past the 10 m mark).
3. **Kidnapping.** The filter tracks from the true pose; after 3 m of travel the robot is
   teleported (ground truth only; the odometry does not jump) 3 to 10 m away to a random
   heading. Recovery relies on Augmented MCL's random-particle injection
   (``recovery_alpha_slow`` / ``recovery_alpha_fast``); a trial counts if the estimate is
   back within 0.5 m / 15° and stays there for 5 m, beginning within
   :data:`KIDNAP_RECOVERY_M` (20 m) of travel after the kidnapping.
4. **Patrol map.** During run 1 the patrol mapper inserts every other scan at the
   localiser's pose, on the FreMEn grid geometry (0.05 m, ``World.grid_geometry``). The
   thresholded map is compared with the office rasterised at the end of the patrol (when
   the map would be integrated): the share of observed cells (0 or 100) that agree. Cells
   outside the sensor's reach must stay unknown (−1): cells farther than ``range_max`` from
   every laser position of the patrol (with a 20 m laser a full patrol leaves none in the
   office, the quick one many); cells more than two cells (the allowance for the
   localisation error) outside the building; and cells inside *sealed* rooms, which the
   robot never entered and whose every door stayed shut throughout the patrol.

Where the estimate is sampled. The filter only corrects when the odometry has moved by
``update_min_d_m`` / ``update_min_a_rad``; between corrections a user gets the pose as
nav2 publishes it through TF, the last estimate composed with the odometry increment since
that correction. The RMSE is of that pose, at every scan (10 Hz).

Filter settings (:func:`mcl_config`; nav2_amcl's defaults otherwise), one set for all
three experiments, each for one reason:

* ``combine="product"`` with ``product_exponent=0.1`` over ``max_beams=30`` and
  ``sigma_hit_m=0.2``: with a 20 m laser a 1° heading error moves a far endpoint by a
  quarter metre, so a sharper model collapses a global spread onto a wrong pose before
  any particle lies in the true basin.
* ``global_particles=100000`` and ``max_particles=10000``: the first updates of a global
  localisation need a dense spread over the office; resampling then draws at most
  ``max_particles``.
* alpha1..4 = 0.05 (nav2: 0.2): the simulated odometry is far better than nav2 assumes;
  with the flat likelihood above, nav2's values let the tracking cloud spread until the
  estimate jumps, and much smaller ones cost global-localisation trials.
* ``update_min_d_m=0.1``, ``update_min_a_rad=0.1`` (nav2: 0.25, 0.2), to correct often.
* ``recovery_alpha_slow=0.001``, ``recovery_alpha_fast=0.1`` (nav2's suggested values).
* The known initial pose of the patrol and the kidnapping trials is spread over 2000
  particles with 5 cm / 2° standard deviations.

``--quick`` shortens the patrol to the west end of the corridor (two rooms) and runs three
trials of each kind; the tests assert every target on it.

A half-cell bias. The office's walls lie exactly on 5 cm cell boundaries, and the
rasteriser marks the cell above / right of such a wall; the likelihood field therefore
puts every wall half a cell up / right, and the localiser, which fits the scan to that
map, sits about 2.5 cm north-east of the truth (3.5 cm in position) wherever it is. The
tracking RMSE includes this bias; :func:`patrol_figures` reports it separately. The patrol
map, built at the localiser's pose, lines up with the raster for the same reason.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial import cKDTree

from drivers.sim.physics import BaseConfig, BaseState, reset_stop, step
from drivers.sim.raycast import LaserConfig, Pose2D, laser_pose, scan
from drivers.sim.world import OCCUPIED, UNKNOWN, SimConfig, World
from fremen.localisation import (
    LaserScan,
    MapGeometry,
    MclConfig,
    MonteCarloLocaliser,
    build_likelihood_field,
    compose,
    relative,
    wrap_angle,
)
from fremen.localisation.likelihood import LikelihoodField
from fremen.localisation.localiser import LocaliserConfig
from fremen.mapping import OccupancyMapper
from nodes.harness import Figure, format_table, write_json
from nodes.runtime.worldfile import load_sim_config

__all__ = [
    "CONVERGED_M",
    "CONVERGED_RAD",
    "GLOBAL_TRAVEL_M",
    "KIDNAP_RECOVERY_M",
    "Figure",
    "PatrolResult",
    "TrialResult",
    "format_table",
    "global_localisation_trials",
    "kidnap_trials",
    "laser_20m",
    "main",
    "mcl_config",
    "patrol_legs",
    "run",
    "run_patrol",
    "write_json",
]

#: Control, laser and filter period (the 40 Hz scanner is used at 10 Hz).
SCAN_PERIOD_S = 0.1
#: The patrol starts at 10:00 on the world's first day (the world file starts at 06:00).
PATROL_START_S = 4 * 3600.0
#: The corridor's centre line, where the robot drives between rooms.
CORRIDOR_Y = 9.75
#: "Converged": within this distance and heading of the truth.
CONVERGED_M = 0.5
CONVERGED_RAD = math.radians(15.0)
#: Global localisation must converge within this travel.
GLOBAL_TRAVEL_M = 10.0
#: "Staying so": a trial ends once the estimate has stayed converged for this much travel
#: (or at its travel limit plus this much, unconverged).
STAY_M = 5.0
#: Travel before the kidnapping, and the travel allowed for recovering from it.
KIDNAP_AFTER_M = 3.0
KIDNAP_RECOVERY_M = 20.0
#: Particles spread around a known initial pose (nav2's default max_particles).
INITIAL_PARTICLES = 2000
#: Cruise speeds (the base allows 0.6 m/s).
PATROL_SPEED_MPS = 0.5
WANDER_SPEED_MPS = 0.45

XY = tuple[float, float]
#: The "small covariance" of a known initial pose: 5 cm and 2° standard deviations.
_INITIAL_COV = np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2])

#: The rooms of the patrol in corridor order: the door's name, the doorway's point on the
#: corridor's centre line, and the route inside (which ends back on the corridor). The
#: routes keep at least the robot's radius plus 0.1 m from walls, furniture and every
#: chair position (``tests/nodes/experiments/test_sim_localisation.py`` checks it).
ROOMS: tuple[tuple[str, XY, tuple[XY, ...]], ...] = (
    ("door_office_a", (7.5, CORRIDOR_Y), ((7.5, 7.0), (4.5, 6.5), (7.5, 7.0))),
    ("door_meeting", (9.5, CORRIDOR_Y), ((9.5, 12.0), (6.5, 12.3), (9.5, 12.0))),
    ("door_office_b", (17.5, CORRIDOR_Y), ((17.5, 7.6), (12.8, 7.6), (17.5, 7.6))),
    (
        "door_open_office",
        (22.5, CORRIDOR_Y),
        ((22.5, 12.0), (26.5, 12.2), (26.5, 15.0), (26.5, 12.2), (22.5, 12.0)),
    ),
    ("door_lab", (24.5, CORRIDOR_Y), ((24.5, 7.0), (27.5, 6.5), (24.5, 7.0))),
    ("door_seminar", (31.5, CORRIDOR_Y), ((31.5, 12.0), (35.5, 12.0), (31.5, 12.0))),
    ("door_kitchen", (33.5, CORRIDOR_Y), ((33.5, 7.0), (32.0, 5.0), (33.5, 7.0))),
)
#: The corridor's far end (full patrol) and the quick patrol's turning point.
CORRIDOR_END_X = 38.5
QUICK_END_X = 11.5
#: A room is entered only if its door stays open this long (the visit takes well under).
DOOR_WINDOW_S = 240.0
#: The patrol mapper uses beams up to this range (gmapping's maxUrange), because beyond it
#: a heading error of a few tenths of a degree puts grazing beams through walls into rooms
#: the robot never saw. The localiser still uses the full 20 m; configs/sim_nav.yaml
#: gives the mapper node the same 5 m.
MAPPING_USABLE_RANGE_M = 5.0


# --------------------------------------------------------------------------- settings


def laser_20m(base: LaserConfig) -> LaserConfig:
    """The office's laser (1081 beams over 270°, its mount and noise) with a 20 m range."""
    return replace(base, num_beams=1081, fov_rad=math.radians(270.0), range_max_m=20.0)


def mcl_config() -> MclConfig:
    """The filter settings of every experiment: the localiser node's own defaults."""
    return LocaliserConfig().mcl


# --------------------------------------------------------------------------- the simulation


class _Sim:
    """The base, the laser and the changing world, stepped at the control period."""

    def __init__(self, cfg: SimConfig, laser: LaserConfig, seed: np.random.SeedSequence) -> None:
        self.world: World = cfg.world
        self.base: BaseConfig = cfg.base
        self.laser = laser
        odom_seed, laser_seed = seed.spawn(2)
        self._odom_rng = np.random.default_rng(odom_seed)
        self._laser_rng = np.random.default_rng(laser_seed)
        self.steps_per_period = max(1, round(SCAN_PERIOD_S / self.base.drive.step_s))
        self.angles = laser.angles()
        self.travel_m = 0.0
        self.bumps = 0

    def advance(self, state: BaseState, cmd: tuple[float, float]) -> BaseState:
        """Hold ``cmd`` for one control period (the segments are refreshed once per period)."""
        seg = self.world.segments_at(state.t_s)
        for _ in range(self.steps_per_period):
            prev = state.pose
            state = step(state, cmd, seg, self.base, self._odom_rng, self.world.dock)
            self.travel_m += math.hypot(state.pose.x_m - prev.x_m, state.pose.y_m - prev.y_m)
        if state.bumper:
            self.bumps += 1
            state = reset_stop(state)
        return state

    def scan(self, state: BaseState) -> tuple[npt.NDArray[np.float32], LaserScan]:
        seg = self.world.segments_at(state.t_s)
        ranges = scan(seg, state.pose, self.laser, self._laser_rng)
        ls = LaserScan.from_ranges(
            ranges,
            self.laser.angle_min_rad,
            self.laser.angle_increment_rad,
            self.laser.range_min_m,
            self.laser.range_max_m,
            (self.laser.mount_x_m, self.laser.mount_y_m, self.laser.mount_yaw_rad),
        )
        return ranges, ls


class _Tracker:
    """The localiser plus the pose a user would read between corrections (as via TF)."""

    def __init__(self, mcl: MonteCarloLocaliser) -> None:
        self.mcl = mcl
        self._est: npt.NDArray[np.float64] | None = None
        self._odom_at_est: npt.NDArray[np.float64] | None = None

    def update(self, odom: Pose2D, ls: LaserScan) -> npt.NDArray[np.float64] | None:
        o = np.array(odom, dtype=np.float64)
        if self.mcl.update(o, ls):
            est = self.mcl.estimate()
            if est is not None:
                self._est, self._odom_at_est = est.pose.copy(), o
        if self._est is None or self._odom_at_est is None:
            return None
        return compose(self._est, relative(self._odom_at_est, o))


def _error(est: npt.NDArray[np.float64] | None, truth: Pose2D) -> tuple[float, float]:
    if est is None:
        return math.inf, math.pi
    d = math.hypot(float(est[0]) - truth.x_m, float(est[1]) - truth.y_m)
    return d, abs(float(wrap_angle(float(est[2]) - truth.yaw_rad)))


def _geometry(world: World, resolution_m: float = 0.05) -> MapGeometry:
    origin, shape = world.grid_geometry(resolution_m)
    return MapGeometry(shape, resolution_m, (origin[0], origin[1], 0.0))


def _field_at(world: World, geo: MapGeometry, t_s: float) -> LikelihoodField:
    grid = world.rasterise(t_s, geo.resolution_m, geo.origin[:2], geo.shape)
    return build_likelihood_field(grid, geo)


# --------------------------------------------------------------------------- controllers


def patrol_legs(world: World, quick: bool = False) -> list[tuple[str | None, list[XY]]]:
    """The patrol as legs ``(door or None, waypoints)``; a room leg runs only if its door is open.

    The robot starts at the dock; corridor legs run along :data:`CORRIDOR_Y`.
    """
    dock = world.dock
    end_x = QUICK_END_X if quick else CORRIDOR_END_X
    legs: list[tuple[str | None, list[XY]]] = [(None, [(dock.x_m + 0.45, CORRIDOR_Y)])]
    for door, front, inside in ROOMS:
        if front[0] >= end_x:
            break
        legs.append((None, [front]))
        legs.append((door, [*inside, front]))
    legs.append((None, [(end_x, CORRIDOR_Y)]))
    legs.append((None, [(dock.x_m + 0.45, CORRIDOR_Y)]))
    return legs


class _Follower:
    """Pure pursuit along polyline segments, turning on the spot at each corner."""

    def __init__(self, lookahead_m: float = 0.4, speed_mps: float = PATROL_SPEED_MPS) -> None:
        self.lookahead_m = lookahead_m
        self.speed_mps = speed_mps
        self._pts: list[XY] = []
        self._i = 0
        self._turning = True

    def set_path(self, pts: list[XY]) -> None:
        self._pts, self._i, self._turning = pts, 0, True

    def done(self) -> bool:
        return self._i >= len(self._pts) - 1

    def command(self, pose: Pose2D) -> tuple[float, float]:
        while not self.done():
            ax, ay = self._pts[self._i]
            bx, by = self._pts[self._i + 1]
            length = math.hypot(bx - ax, by - ay)
            ux, uy = (bx - ax) / length, (by - ay) / length
            s = (pose.x_m - ax) * ux + (pose.y_m - ay) * uy
            if s < length - 0.03 and math.hypot(bx - pose.x_m, by - pose.y_m) > 0.05:
                break
            self._i += 1
            self._turning = True
        if self.done():
            return 0.0, 0.0
        psi = math.atan2(uy, ux)
        if self._turning:
            err = float(wrap_angle(psi - pose.yaw_rad))
            if abs(err) > 0.03:
                return 0.0, float(np.clip(2.0 * err, -0.8, 0.8))
            self._turning = False
        st = min(s + self.lookahead_m, length)
        tx, ty = ax + ux * st, ay + uy * st
        dist = max(math.hypot(tx - pose.x_m, ty - pose.y_m), 1e-6)
        alpha = float(wrap_angle(math.atan2(ty - pose.y_m, tx - pose.x_m) - pose.yaw_rad))
        if abs(alpha) > 0.6:
            return 0.0, float(np.clip(2.0 * alpha, -0.8, 0.8))
        v = min(self.speed_mps, 0.1 + 0.8 * max(length - s, 0.0))
        return v, float(np.clip(2.0 * v * math.sin(alpha) / dist, -1.0, 1.0))


class _Wander:
    """A reactive random walk on the true scan: drive on, steer to open space, turn away.

    Used by the global-localisation and kidnapping trials, which start anywhere in the
    office rather than on the patrol route.
    """

    def __init__(self, laser: LaserConfig, rng: np.random.Generator) -> None:
        self.laser = laser
        self.rng = rng
        ang = laser.angles()
        self._cos, self._sin = np.cos(ang), np.sin(ang)
        self._left = (ang > math.radians(15)) & (ang < math.radians(100))
        self._right = (ang < -math.radians(15)) & (ang > -math.radians(100))
        self._turn = 0.0
        self._turn_left_s = 0.0
        self._bias = 0.0

    def command(self, ranges: npt.NDArray[np.float32], bumped: bool) -> tuple[float, float]:
        r = np.where(np.isfinite(ranges), ranges, np.where(ranges > 0, self.laser.range_max_m, 0.0))
        r = np.nan_to_num(r.astype(np.float64), nan=0.0)
        valid = r > self.laser.range_min_m
        x = self.laser.mount_x_m + r * self._cos
        y = r * self._sin
        ahead = valid & (x > 0.0) & (np.abs(y) < 0.47)
        front = float(np.min(x[ahead])) if ahead.any() else self.laser.range_max_m
        left = float(np.mean(np.minimum(r[self._left], 3.0)))
        right = float(np.mean(np.minimum(r[self._right], 3.0)))
        if bumped or front < 0.85:
            if self._turn_left_s <= 0.0:
                side = 1.0 if left >= right else -1.0
                self._turn = side * 0.8
                self._turn_left_s = float(self.rng.uniform(0.6, 2.0))
        if self._turn_left_s > 0.0:
            self._turn_left_s -= SCAN_PERIOD_S
            if front >= 1.2 or self._turn_left_s > 0.0:
                return 0.0, self._turn
        self._bias = 0.9 * self._bias + 0.1 * float(self.rng.normal(0.0, 0.6))
        v = WANDER_SPEED_MPS * float(np.clip((front - 0.6) / 1.0, 0.25, 1.0))
        w = float(np.clip(0.6 * (left - right) + self._bias, -0.8, 0.8))
        return v, w


def _start_cells(world: World, geo: MapGeometry, t_s: float) -> npt.NDArray[np.float64]:
    """(K, 2) cell centres where the robot can stand at ``t_s``, reachable from the corridor.

    Reachable: connected to the corridor through cells with at least 0.42 m clearance (a
    0.35 m robot passes a 1 m doorway). Standing: at least 0.6 m clearance.
    """
    grid = world.rasterise(t_s, geo.resolution_m, geo.origin[:2], geo.shape)
    blocked = (grid == OCCUPIED) | (grid == UNKNOWN)
    clearance = ndimage.distance_transform_edt(~blocked) * geo.resolution_m
    labels, _ = ndimage.label(clearance >= 0.42)
    cx, cy = 2.0, CORRIDOR_Y
    row = int((cy - geo.origin[1]) / geo.resolution_m)
    col = int((cx - geo.origin[0]) / geo.resolution_m)
    ok = (labels == labels[row, col]) & (clearance >= 0.6)
    rows, cols = np.nonzero(ok)
    return geo.cell_centres(rows, cols)


def _random_pose(
    cells: npt.NDArray[np.float64], res: float, rng: np.random.Generator
) -> Pose2D:
    x, y = cells[int(rng.integers(cells.shape[0]))]
    dx, dy = rng.uniform(-0.5 * res, 0.5 * res, 2)
    return Pose2D(float(x + dx), float(y + dy), float(rng.uniform(-math.pi, math.pi)))


# --------------------------------------------------------------------------- experiment 1 + 4


@dataclass(frozen=True, eq=False)
class PatrolResult:
    """Run 1: the patrol's errors and its patrol map."""

    position_errors_m: npt.NDArray[np.float64]
    heading_errors_rad: npt.NDArray[np.float64]
    mean_error_xy_m: tuple[float, float]
    travel_m: float
    duration_s: float
    rooms_visited: tuple[str, ...]
    bumps: int
    patrol_map: npt.NDArray[np.int8]
    truth_map: npt.NDArray[np.int8]
    laser_xy: npt.NDArray[np.float64]
    sealed_rooms: tuple[str, ...]
    room_rects: dict[str, tuple[float, float, float, float]]
    geometry: MapGeometry
    range_max_m: float
    bounds_m: tuple[float, float, float, float]


def run_patrol(
    cfg: SimConfig, seed: int, quick: bool = False, mcl_cfg: MclConfig | None = None
) -> PatrolResult:
    """Experiment 1 (tracking) and the data of experiment 4 (the patrol map)."""
    world = cfg.world
    laser = laser_20m(cfg.laser)
    ss = np.random.SeedSequence([seed, 1])
    sim_seed, mcl_seed = ss.spawn(2)
    sim = _Sim(cfg, laser, sim_seed)
    geo = _geometry(world)
    t0 = world.start_time_s + PATROL_START_S
    mcl = MonteCarloLocaliser(
        _field_at(world, geo, t0), mcl_cfg or mcl_config(), np.random.default_rng(mcl_seed)
    )
    dock = world.dock
    state = BaseState(t_s=t0, pose=Pose2D(dock.x_m, dock.y_m, dock.yaw_rad))
    mcl.initialise(np.array(state.pose), _INITIAL_COV, n=INITIAL_PARTICLES)
    tracker = _Tracker(mcl)
    mapper = OccupancyMapper(geo)
    legs = patrol_legs(world, quick)
    follower = _Follower()
    pos_err: list[float] = []
    yaw_err: list[float] = []
    laser_xy: list[tuple[float, float]] = []
    base_xy: list[tuple[float, float]] = []
    err_xy: list[tuple[float, float]] = []
    visited: list[str] = []
    door_index = {d.name: i for i, d in enumerate(world.doors)}
    leg = 0
    k = 0
    max_steps = int((1800.0 if not quick else 600.0) / SCAN_PERIOD_S)
    while k < max_steps:
        if follower.done():
            if leg >= len(legs):
                break
            door, pts = legs[leg]
            start = legs[leg - 1][1][-1] if leg > 0 else (state.pose.x_m, state.pose.y_m)
            leg += 1
            if door is not None:
                times = np.arange(state.t_s, state.t_s + DOOR_WINDOW_S, 30.0)
                if not bool(np.all(world.door_states(times)[:, door_index[door]])):
                    continue
                visited.append(door)
            follower.set_path([start, *pts])
            continue
        ranges, ls = sim.scan(state)
        est = tracker.update(state.odom, ls)
        d, a = _error(est, state.pose)
        pos_err.append(d)
        yaw_err.append(a)
        if est is not None:
            err_xy.append((float(est[0]) - state.pose.x_m, float(est[1]) - state.pose.y_m))
        if k % 2 == 0 and est is not None:
            mapper.insert(ls.limited(MAPPING_USABLE_RANGE_M), est)
            lp = laser_pose(state.pose, laser)
            laser_xy.append((lp.x_m, lp.y_m))
        base_xy.append((state.pose.x_m, state.pose.y_m))
        state = sim.advance(state, follower.command(state.pose))
        k += 1
    t_end = state.t_s
    mean_xy = np.mean(np.array(err_xy).reshape(-1, 2), axis=0)
    truth = world.rasterise(t_end, geo.resolution_m, geo.origin[:2], geo.shape)
    return PatrolResult(
        position_errors_m=np.array(pos_err),
        heading_errors_rad=np.array(yaw_err),
        mean_error_xy_m=(float(mean_xy[0]), float(mean_xy[1])),
        travel_m=sim.travel_m,
        duration_s=t_end - t0,
        rooms_visited=tuple(visited),
        bumps=sim.bumps,
        patrol_map=mapper.occupancy_grid(thresholded=True),
        truth_map=truth,
        laser_xy=np.array(laser_xy).reshape(-1, 2),
        sealed_rooms=tuple(sealed_rooms(world, t0, t_end, np.array(base_xy).reshape(-1, 2))),
        room_rects={room.name: room.rect_m for room in world.rooms},
        geometry=geo,
        range_max_m=laser.range_max_m,
        bounds_m=world.bounds_m,
    )


def patrol_figures(r: PatrolResult) -> list[Figure]:
    rmse_pos = float(np.sqrt(np.mean(r.position_errors_m**2)))
    rmse_yaw = float(np.degrees(np.sqrt(np.mean(r.heading_errors_rad**2))))
    return [
        Figure("patrol: distance driven", r.travel_m, "m", "-"),
        Figure("patrol: duration", r.duration_s, "s", "-"),
        Figure("patrol: rooms entered (door open)", len(r.rooms_visited), "rooms", "-"),
        Figure("patrol: pose samples (10 Hz)", r.position_errors_m.size, "samples", "-"),
        Figure("tracking: position RMSE", rmse_pos, "m", "<= 0.05"),
        Figure("tracking: heading RMSE", rmse_yaw, "deg", "<= 2"),
        Figure("tracking: mean error in x (bias)", r.mean_error_xy_m[0], "m", "-"),
        Figure("tracking: mean error in y (bias)", r.mean_error_xy_m[1], "m", "-"),
        Figure("tracking: max position error", float(np.max(r.position_errors_m)), "m", "-"),
        Figure("tracking: 95th pct position error",
               float(np.percentile(r.position_errors_m, 95)), "m", "-"),
    ]


def sealed_rooms(
    world: World, t0: float, t1: float, positions_xy: npt.NDArray[np.float64]
) -> list[str]:
    """Rooms the robot never entered whose every door stayed shut from ``t0`` to ``t1``.

    Walls and closed doors seal such a room, so no beam can have reached inside it. A
    door belongs to a room when its closed leaf lies on the room's outline.
    """
    times = np.arange(t0, t1 + 10.0, 10.0)
    ever_open = np.any(world.door_states(times), axis=0)
    out = []
    for room in world.rooms:
        if room.name == "corridor":
            continue
        x0, y0, x1, y1 = room.rect_m
        xy = positions_xy
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        if inside.any():
            continue
        doors = []
        for i, d in enumerate(world.doors):
            ax, ay, bx, by = d.closed_m
            on_x = math.isclose(ax, bx) and (math.isclose(ax, x0) or math.isclose(ax, x1))
            on_y = math.isclose(ay, by) and (math.isclose(ay, y0) or math.isclose(ay, y1))
            within = (x0 <= min(ax, bx) and max(ax, bx) <= x1) and (
                y0 <= min(ay, by) and max(ay, by) <= y1
            )
            if (on_x or on_y) and within:
                doors.append(i)
        if not any(ever_open[i] for i in doors):
            out.append(room.name)
    return out


def map_figures(r: PatrolResult) -> list[Figure]:
    pm, gt, geo = r.patrol_map, r.truth_map, r.geometry
    observed = pm != UNKNOWN
    agree = float(np.mean(pm[observed] == gt[observed])) * 100.0 if observed.any() else 0.0
    occ = observed & (pm == OCCUPIED)
    occ_agree = float(np.mean(gt[occ] == OCCUPIED)) * 100.0 if occ.any() else 0.0
    rows, cols = np.indices(geo.shape)
    cx, cy = geo.cell_centres(rows, cols).transpose(2, 0, 1)
    # Cells farther than range_max (plus half a cell diagonal) from every laser position.
    reach = r.range_max_m + geo.resolution_m
    nearest, _ = cKDTree(r.laser_xy).query(np.stack([cx.ravel(), cy.ravel()], axis=1))
    far = (nearest > reach).reshape(geo.shape)
    # Cells more than two cells (the allowance for the localisation error) outside.
    m = 2.0 * geo.resolution_m
    x0, y0, x1, y1 = r.bounds_m
    outside = (cx < x0 - m) | (cx > x1 + m) | (cy < y0 - m) | (cy > y1 + m)
    # Cells inside sealed rooms, two cells in from the walls.
    sealed = np.zeros(geo.shape, dtype=bool)
    for name in r.sealed_rooms:
        rx0, ry0, rx1, ry1 = r.room_rects[name]
        sealed |= (cx > rx0 + m) & (cx < rx1 - m) & (cy > ry0 + m) & (cy < ry1 - m)
    return [
        Figure("patrol map: observed cells", int(observed.sum()), "cells", "-"),
        Figure("patrol map: observed cells agreeing with truth", agree, "%", ">= 97"),
        Figure("patrol map: occupied cells occupied in truth", occ_agree, "%", "-"),
        Figure("patrol map: cells beyond range_max of the track", int(far.sum()), "cells", "-"),
        Figure("patrol map:   of which not unknown", int((observed & far).sum()), "cells", "<= 0"),
        Figure("patrol map: cells > 2 cells outside the building", int(outside.sum()), "cells", "-"),
        Figure("patrol map:   of which not unknown", int((observed & outside).sum()), "cells",
               "<= 0"),
        Figure(f"patrol map: cells in sealed rooms ({len(r.sealed_rooms)})", int(sealed.sum()),
               "cells", "-"),
        Figure("patrol map:   of which not unknown", int((observed & sealed).sum()), "cells",
               "<= 0"),
    ]


# --------------------------------------------------------------------------- experiments 2 + 3


@dataclass(frozen=True)
class TrialResult:
    """One global-localisation or kidnapping trial."""

    start: tuple[float, float, float]
    converged: bool
    travel_to_converge_m: float
    travel_m: float
    final_error_m: float


def _converged_at(
    errors: Sequence[tuple[float, float, float]], limit_m: float
) -> tuple[bool, float]:
    """Whether and at which travel the errors enter the bounds for good, by ``limit_m``.

    ``errors`` are ``(travel_m, position_error_m, heading_error_rad)`` in time order.
    """
    arr = np.array(errors, dtype=np.float64).reshape(-1, 3)
    if arr.shape[0] == 0:
        return False, math.inf
    good = (arr[:, 1] <= CONVERGED_M) & (arr[:, 2] <= CONVERGED_RAD)
    if not good[-1]:
        return False, math.inf
    bad = np.flatnonzero(~good)
    first = 0 if bad.size == 0 else int(bad[-1]) + 1
    travel = float(arr[first, 0])
    return travel <= limit_m, travel


def _trial_time(world: World, i: int) -> float:
    """Trial i's start: across the working day (08:00 to 18:00), a different slot each."""
    day_s = 2 * 3600.0 + (i * 2357.0) % (10 * 3600.0)
    return world.start_time_s + day_s


def _wander_trial(
    cfg: SimConfig,
    seed: np.random.SeedSequence,
    t0: float,
    mcl_cfg: MclConfig,
    kidnap: bool,
    max_time_s: float,
) -> TrialResult:
    world = cfg.world
    laser = laser_20m(cfg.laser)
    geo = _geometry(world)
    sim_seed, mcl_seed, pose_seed, wander_seed = seed.spawn(4)
    sim = _Sim(cfg, laser, sim_seed)
    pose_rng = np.random.default_rng(pose_seed)
    cells = _start_cells(world, geo, t0)
    start = _random_pose(cells, geo.resolution_m, pose_rng)
    mcl = MonteCarloLocaliser(_field_at(world, geo, t0), mcl_cfg, np.random.default_rng(mcl_seed))
    if kidnap:
        mcl.initialise(np.array(start), _INITIAL_COV, n=INITIAL_PARTICLES)
    else:
        mcl.global_localisation()
    tracker = _Tracker(mcl)
    wander = _Wander(laser, np.random.default_rng(wander_seed))
    state = BaseState(t_s=t0, pose=start)
    errors: list[tuple[float, float, float]] = []
    kidnapped = not kidnap
    travel0 = 0.0
    limit = KIDNAP_RECOVERY_M if kidnap else GLOBAL_TRAVEL_M
    goal = limit + STAY_M
    good_since: float | None = None
    bumped = False
    while state.t_s - t0 < max_time_s:
        if not kidnapped and sim.travel_m >= KIDNAP_AFTER_M:
            # Teleport the true pose only: the odometry and the filter are not told.
            cells_now = _start_cells(world, geo, state.t_s)
            here = np.array([state.pose.x_m, state.pose.y_m])
            dist = np.hypot(*(cells_now - here).T)
            far = cells_now[(dist >= 3.0) & (dist <= 10.0)]
            new = _random_pose(far if far.shape[0] else cells_now, geo.resolution_m, pose_rng)
            state = replace(state, pose=new, v_mps=0.0, w_radps=0.0)
            kidnapped, travel0 = True, sim.travel_m
        ranges, ls = sim.scan(state)
        est = tracker.update(state.odom, ls)
        if kidnapped:
            d, a = _error(est, state.pose)
            travel = sim.travel_m - travel0
            if d <= CONVERGED_M and a <= CONVERGED_RAD:
                if good_since is None:
                    good_since = travel
            else:
                good_since = None
            errors.append((travel, d, a))
            if travel >= goal or (good_since is not None and travel - good_since >= STAY_M):
                break
        bumps = sim.bumps
        state = sim.advance(state, wander.command(ranges, bumped))
        bumped = sim.bumps > bumps
    ok, travel = _converged_at(errors, limit)
    return TrialResult(
        start=(start.x_m, start.y_m, start.yaw_rad),
        converged=ok,
        travel_to_converge_m=travel,
        travel_m=sim.travel_m - travel0,
        final_error_m=errors[-1][1] if errors else math.inf,
    )


def global_localisation_trials(
    cfg: SimConfig, seed: int, trials: int, mcl_cfg: MclConfig | None = None
) -> list[TrialResult]:
    """Experiment 2: global localisation from random reachable poses."""
    seeds = np.random.SeedSequence([seed, 2]).spawn(trials)
    return [
        _wander_trial(cfg, s, _trial_time(cfg.world, i), mcl_cfg or mcl_config(), False, 150.0)
        for i, s in enumerate(seeds)
    ]


def kidnap_trials(
    cfg: SimConfig, seed: int, trials: int, mcl_cfg: MclConfig | None = None
) -> list[TrialResult]:
    """Experiment 3: kidnapping after tracking, recovered by random-particle injection."""
    seeds = np.random.SeedSequence([seed, 3]).spawn(trials)
    return [
        _wander_trial(
            cfg, s, _trial_time(cfg.world, i + 7), mcl_cfg or mcl_config(), True, 200.0
        )
        for i, s in enumerate(seeds)
    ]


def trial_figures(kind: str, results: Sequence[TrialResult], limit_m: float, share: float) -> list[Figure]:
    n = len(results)
    ok = sum(r.converged for r in results)
    travel = [r.travel_to_converge_m for r in results if math.isfinite(r.travel_to_converge_m)]
    need = math.ceil(share * n)
    return [
        Figure(f"{kind}: within {limit_m:g} m of travel, of {n}", ok, "trials", f">= {need}"),
        Figure(
            f"{kind}: median travel to converge",
            float(np.median(travel)) if travel else math.inf,
            "m",
            "-",
        ),
    ]


# --------------------------------------------------------------------------- entry points


def run(trials: int = 10, seed: int = 0, quick: bool = False) -> list[Figure]:
    """All four experiments; ``quick`` shortens the patrol and uses 3 trials."""
    cfg = load_sim_config()
    if quick:
        trials = min(trials, 3)
    patrol = run_patrol(cfg, seed, quick)
    figures = patrol_figures(patrol) + map_figures(patrol)
    figures += trial_figures(
        "global localisation", global_localisation_trials(cfg, seed, trials), GLOBAL_TRAVEL_M, 0.9
    )
    figures += trial_figures(
        "kidnapping: recovered", kidnap_trials(cfg, seed, trials), KIDNAP_RECOVERY_M, 0.8
    )
    return figures


def main(trials: int = 10, seed: int = 0, json_path: str | None = None, quick: bool = False) -> int:
    """``fremen-nav experiment sim-localisation``: print the table, optionally write JSON."""
    t = time.perf_counter()
    figures = run(trials, seed, quick)
    elapsed = time.perf_counter() - t
    title = f"fremen-nav experiment sim-localisation (seed {seed}{', quick' if quick else ''})"
    print(format_table(title, figures))
    print(f"ran in {elapsed:.1f} s")
    if json_path:
        write_json(json_path, "sim-localisation", figures,
                   {"seed": seed, "trials": trials, "quick": quick, "runtime_s": round(elapsed, 1)})
        print(f"wrote {json_path}")
    return 0
