"""The live stack's loop in one process, on a simulated clock: patrols without middleware.

``fremen-nav demo`` runs every node as its own process behind Zenoh. The experiments of
§V need hundreds of patrols, too many for that, so :class:`InProcessStack` drives the same
cores the same way the node shells do, in one thread, with sim time as the only clock:

* the simulator (:class:`drivers.sim.robot.SimulatedRobot`, no sockets): the office of
  ``configs/office.yaml``, the base's physics at its 20 ms step, the laser ray-cast at
  10 Hz (the driver's ``skip: 3`` of the 40 Hz UST-10LX), ranges in whole millimetres as
  SCIP sends them, at most the driver's ``range_max_m``;
* the localiser (:class:`fremen.localisation.localiser.Localiser`, :func:`default_mcl`)
  fed odometry at 50 Hz and every scan, as :mod:`nodes.localiser` feeds it;
* the patrol mapper (:class:`fremen.mapping.patrol.PatrolMapper`), fed odometry, the
  localiser's poses, scans, the patrol state and a tick every 50 ms, as :mod:`nodes.mapper`;
* the map server's part: a :class:`fremen.grid.FremenGrid` seeded with the floor plan
  behind a :class:`fremen.gate.MapGate` (or no gate: every map integrated), publishing
  the prediction for a patrol's start when the patrol state leaves idle and the
  prediction for now after each accepted map, as :mod:`nodes.map_server` does;
* the planner (:func:`planner.nav_link.build`: the map intake and the navigator link)
  with the pose tracker the planner node keeps, stepped every control period;
* the patrol executive (:class:`planner.patrol_link.PatrolLink`) every 0.5 s.

Messages carry no latency here: each output reaches its consumers in the same 20 ms
step. The live loop's latencies and skipped scans are what the comparison with the demo
(``fremen-nav demo``) shows. The settings are the demo's
(:func:`demo_settings`; a test checks them against ``nodes.apps.demo.stack_doc``).

A map source may stand in for the map server's predictions (the static map of the
navigation experiment): the localiser and the planner then get that map at each
patrol's start instead, while the patrol maps are still judged and integrated.

Time is Unix seconds of sim time. Everything random is seeded: the simulator's noise, the
filter, and OMPL's process-wide generator (:func:`planner.global_planner.seed_ompl`). The
global planner's restarts are bounded by wall time in the live stack; here they are
counted (``refine_time_s`` 0: the first solution, post-processed) so that a run does not
depend on the machine's load.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from drivers.scitos_can import EmergencyStopReset, ScitosCodec, VelocityCommand
from drivers.sim.base_device import SimulatedBase
from drivers.sim.physics import at_dock
from drivers.sim.raycast import LaserConfig, Pose2D
from drivers.sim.raycast import scan as raycast_scan
from drivers.sim.robot import SimulatedRobot
from drivers.sim.world import SimConfig, World
from fremen.gate import GateConfig, IntegrationResult, MapGate
from fremen.grid import DAY_S, DEFAULT_PERIODS_S, FremenGrid
from fremen.localisation.common import LaserScan, MapGeometry
from fremen.localisation.localiser import Localiser, LocaliserConfig, default_mcl
from fremen.localisation.stamped import OdomSample
from fremen.mapping.patrol import PatrolMap, PatrolMapper, PatrolMapperConfig
from nodes.runtime.robot import RobotDescription
from planner.global_planner import OmplPlannerConfig, seed_ompl
from planner.nav_link import NavEvents, NavLink, PlannerConfig, build, motors_cut_reason
from planner.patrol import PatrolConfig, PatrolReport, PatrolSchedule
from planner.patrol_link import MapEvent, NavStatusIn, PatrolLink
from planner.robot import RobotModel
from planner.seams import Scan
from planner.tracking import PoseTracker, compose_pose

__all__ = [
    "DEMO_WAYPOINTS",
    "InProcessStack",
    "PatrolRun",
    "StackSettings",
    "demo_settings",
    "occupancy_cells",
]

Pose = tuple[float, float, float]
Cells = npt.NDArray[np.int8]
#: The demo's driver resets a bump after 5 s of wall time (``bumper_reset_after_s``),
#: a minute of its sim time at 12x.
BUMPER_RESET_AFTER_S = 60.0
#: What the localiser and the planner are given at a patrol's start (Unix s -> cells).
MapSource = Callable[[float], Cells]

#: The demo's patrol (nodes.apps.demo.WAYPOINTS).
DEMO_WAYPOINTS: tuple[Pose, ...] = (
    (5.0, 9.75, 0.0),
    (7.5, 7.0, -math.pi / 2),
    (13.0, 9.75, 0.0),
    (19.5, 9.75, 0.0),
)
RESOLUTION_M = 0.05
PHYSICS_PER_SCAN = 5  # 20 ms physics, 100 ms scans
MAPPER_TICK_STEPS = 3  # ~the mapper node's 50 ms timer
PATROL_STEP_STEPS = 25  # the patrol node's 0.5 s


def occupancy_cells(p: npt.NDArray[np.float64]) -> Cells:
    """A prediction (probabilities, NaN unknown) as the OccupancyGrid cells the map server
    publishes: 0..100 rounded, −1 unknown (``nodes.runtime.messages.occupancy_grid``)."""
    flat = np.asarray(p, dtype=np.float64)
    out = np.full(flat.shape, -1, dtype=np.int8)
    known = np.isfinite(flat)
    out[known] = np.rint(np.clip(flat[known], 0.0, 1.0) * 100.0).astype(np.int8)
    return out


@dataclass(frozen=True)
class StackSettings:
    """The nodes' settings, as a stack config gives them.

    Attributes:
        waypoints: the patrol (map frame).
        hours: the patrol schedule's local hours.
        laser_range_m: the driver's ``range_max_m``.
        scan_usable_m: the scans the localiser sees are cut here (None: not cut); the
            planner and the mapper get the driver's scans.
        localiser, mapper, planner: the node sections.
        gate: the map server's gate; None: every patrol map is integrated.
        report_wait_s: the patrol node's wait for the verdict on a map.
        periods_s: Ω of the grid.
        persistence: the grid's eq. (2) blend (the map server's ``persistence``).
    """

    waypoints: tuple[Pose, ...] = DEMO_WAYPOINTS
    hours: tuple[float, ...] = (10.0, 15.0)
    laser_range_m: float = 10.0
    scan_usable_m: float | None = None
    localiser: LocaliserConfig = field(default_factory=LocaliserConfig)
    mapper: PatrolMapperConfig = field(default_factory=PatrolMapperConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    gate: GateConfig | None = field(default_factory=GateConfig)
    report_wait_s: float = 120.0
    periods_s: tuple[float, ...] = DEFAULT_PERIODS_S
    persistence: bool = True


def demo_settings(robot: RobotDescription, hours: tuple[float, ...] = (10.0, 15.0),
                  waypoints: tuple[Pose, ...] = DEMO_WAYPOINTS, seed: int = 0) -> StackSettings:
    """The settings ``fremen-nav demo`` gives its nodes (``nodes.apps.demo.stack_doc``),
    with the global planner's restarts counted rather than timed (module docstring)."""
    planner = PlannerConfig(ompl_seed=seed + 1,
                            global_planner=OmplPlannerConfig(refine_time_s=0.0))
    mcl = default_mcl()
    if robot.odometry is not None:  # as the localiser node takes the base's own
        mcl = replace(mcl, motion=robot.odometry)
    return StackSettings(
        waypoints=waypoints,
        hours=tuple(sorted(hours)),
        localiser=LocaliserConfig(initial_pose=robot.dock.pose,
                                  initial_std=(0.05, 0.05, 0.03), mcl=mcl,
                                  recent_obstacles_s=DAY_S),
        mapper=PatrolMapperConfig(mode="patrol", max_usable_range_m=5.0),
        planner=planner,
        persistence=False,
    )


@dataclass
class PatrolRun:
    """One patrol as the stack and an observer saw it.

    Attributes:
        report: the patrol executive's report (with the map server's verdict).
        pose_t, pose_err: the stamp and the position error (m) of every localiser pose.
        patrol_map: the mapper's map of the patrol (None if it made none).
        result: the map server's verdict on it (None if no map).
        start_pose: the localiser's first pose of the patrol (map frame).
        map_t_s: the time the localiser's and the planner's map was predicted for.
    """

    report: PatrolReport
    pose_t: npt.NDArray[np.float64]
    pose_err: npt.NDArray[np.float64]
    patrol_map: PatrolMap | None
    result: IntegrationResult | None
    start_pose: Pose | None
    map_t_s: float | None

    def error_percentile(self, q: float) -> float:
        return float(np.percentile(self.pose_err, q)) if self.pose_err.size else math.nan


class _QuietBase(SimulatedBase):
    """The emulated base without its CAN status frames: in one process nobody reads the
    bus (odometry is taken from the base's state), and encoding them costs a tenth of a
    patrol's time."""

    def frames(self) -> list[tuple[int, bytes]]:
        return []


class InProcessStack:
    """The live loop in one process; see the module docstring.

    Args:
        sim: the world, base and laser models (the laser's range is overridden by
            ``settings.laser_range_m``).
        robot: the robot description (footprint, limits, laser mount, dock).
        settings: the nodes' settings.
        start_s: sim start (Unix s); the robot stands on the dock.
        seed: the simulator's and the filter's seed.
        seed_map: the map server's seed (the floor plan), integrated at ``seed_t_s``.
        map_source: stands in for the map server's predictions (see the module docstring).
    """

    def __init__(
        self,
        sim: SimConfig,
        robot: RobotDescription,
        settings: StackSettings,
        start_s: float,
        seed: int,
        seed_map: Cells,
        seed_t_s: float,
        map_source: MapSource | None = None,
        geometry: tuple[tuple[float, float], tuple[int, int]] | None = None,
        anchor: npt.NDArray[np.bool_] | None = None,
    ) -> None:
        self.settings = settings
        self.robot = robot
        self.world: World = sim.world
        laser = replace(sim.laser, range_max_m=settings.laser_range_m,
                        scan_period_s=sim.laser.scan_period_s * 4)
        self.laser: LaserConfig = laser
        ss = np.random.SeedSequence([seed, 11])
        sim_seed, mcl_seed = ss.spawn(2)
        self.sim = SimulatedRobot(replace(sim, laser=laser), start_time_s=start_s,
                                  seed=int(sim_seed.generate_state(1)[0]), serve=False)
        self.sim.base = _QuietBase(sim.base, self.sim.base.state, self.world.dock)
        self._codec = ScitosCodec()
        origin, shape = geometry or self.world.grid_geometry(RESOLUTION_M, margin_m=1.0)
        self.geometry = MapGeometry(shape, RESOLUTION_M, (origin[0], origin[1], 0.0))
        self.grid = FremenGrid(shape, RESOLUTION_M, (origin[0], origin[1], 0.0),
                               settings.periods_s, persistence=settings.persistence)
        self.grid.integrate(seed_map, seed_t_s)
        self.gate = MapGate(self.grid, settings.gate) if settings.gate is not None else None
        self.map_source = map_source
        self.localiser = Localiser(settings.localiser, np.random.default_rng(mcl_seed))
        self.mapper = PatrolMapper(settings.mapper)
        if anchor is not None:
            self.mapper.set_anchor(anchor, self.geometry)
        if settings.planner.ompl_seed is not None:
            seed_ompl(settings.planner.ompl_seed)
        model = RobotModel.of(robot.footprint, robot.limits)
        self.link: NavLink
        self.link, self.intake = build(settings.planner, model)
        self.tracker = PoseTracker()
        self.events = NavEvents()
        patrol_cfg = PatrolConfig(settings.waypoints, robot.dock.pose,
                                  robot.dock.undock_distance_m,
                                  PatrolSchedule(times_h=settings.hours, grace_s=1800.0),
                                  self.world.utc_offset_s)
        self.patrol = PatrolLink(patrol_cfg, 1.0, settings.report_wait_s)
        self._status: NavStatusIn | None = None
        self._scan: tuple[float, Scan] | None = None
        self._odom: tuple[float, float, float] | None = None
        self._served_patrol: int | None = None
        self._k = 0
        self._cmd_seq = 0
        self._bumped_since: float | None = None
        self._mapping = False
        self.map_t_s: float | None = None
        self.results: list[tuple[PatrolMap, IntegrationResult]] = []
        self._last_report: PatrolReport | None = None
        self.publish_map(self.t_s)

    # ------------------------------------------------------------------ state
    @property
    def t_s(self) -> float:
        return self.sim.t_s

    @property
    def true_pose(self) -> Pose2D:
        return self.sim.base.state.pose

    # ------------------------------------------------------------------ the map server
    def prediction(self, t_s: float) -> Cells:
        return occupancy_cells(self.grid.predict(t_s))

    def publish_map(self, t_s: float, cells: Cells | None = None) -> None:
        """What the localiser, the mapper and the planner do with a map on ``{ns}/map``."""
        if cells is None:
            cells = self.map_source(t_s) if self.map_source is not None else self.prediction(t_s)
        self.map_t_s = t_s
        geo = self.geometry
        self.localiser.on_map(self.localiser.prepare_map(cells, geo, t_s))
        self.mapper.on_map_geometry(geo)
        prepared = self.intake.prepare(cells, geo.resolution_m, geo.origin)
        if prepared is not None:
            self.events = replace(self.events, map=prepared)

    def _integrate(self, pm: PatrolMap) -> IntegrationResult:
        if self.gate is not None:
            result = self.gate.submit(pm.cells, pm.t_s, pm.geometry.resolution_m,
                                      pm.geometry.origin)
        else:
            self.grid.integrate(pm.cells, pm.t_s)
            result = IntegrationResult(True, math.nan, "no gate", 0, 0,
                                       int(np.count_nonzero(pm.cells >= 0)))
        self.results.append((pm, result))
        self.patrol.on_map_event(MapEvent(pm.t_s, result.accepted,
                                          float(result.score), result.reason))
        if result.accepted and self.map_source is None:
            self.publish_map(self.t_s)
        return result

    # ------------------------------------------------------------------ the driver
    def _command(self, v: float, w: float) -> None:
        self._cmd_seq = (self._cmd_seq + 1) & 0xFF
        can_id, data = self._codec.encode(VelocityCommand(v, w, self._cmd_seq))
        self.sim.base.handle_frame(can_id, data)

    def _reset_bump(self, t: float) -> None:
        """The driver's ``bumper_reset_after_s``: a bump that has lasted
        :data:`BUMPER_RESET_AFTER_S` (the e-stop button released) gets the base's reset,
        again every such period while it stays. Without it a person walking into the
        robot would stop it for good."""
        s = self.sim.base.state
        if not s.bumper or self.sim.base.estop_button:
            self._bumped_since = None
            return
        if self._bumped_since is None:
            self._bumped_since = t
        elif t - self._bumped_since >= BUMPER_RESET_AFTER_S:
            self._bumped_since = t
            self.sim.base.handle_frame(*self._codec.encode(EmergencyStopReset(True)))

    def _odom_sample(self) -> OdomSample:
        s = self.sim.base.state
        return OdomSample(s.t_s, np.array([s.odom.x_m, s.odom.y_m, s.odom.yaw_rad]),
                          s.odom_v_mps, s.odom_w_radps)

    def _render_scan(self) -> tuple[LaserScan, Scan]:
        s = self.sim.base.state
        ranges = raycast_scan(self.sim.segments, s.pose, self.laser, self.sim.rng)
        # SCIP carries whole millimetres.
        r = np.where(np.isfinite(ranges), np.round(ranges.astype(np.float64), 3), ranges)
        las = self.laser
        mount = self.robot.laser.mount
        ls = LaserScan.from_ranges(r, las.angle_min_rad, las.angle_increment_rad,
                                   las.range_min_m, las.range_max_m, mount)
        ps = Scan(r, las.angles(), mount, las.range_min_m, las.range_max_m)
        return ls, ps

    # ------------------------------------------------------------------ one step
    def step(self, observe: Callable[[float, Pose, Pose2D], None] | None = None) -> None:
        """One physics step (20 ms), with whatever falls due in it."""
        sim = self.sim
        base = sim.base
        if self._k % PHYSICS_PER_SCAN == 0:
            sim.segments = self.world.segments_at(self.t_s)
        base.step(sim.segments, sim.rng)
        self._k += 1
        t = self.t_s
        odom = self._odom_sample()
        self.localiser.on_odom(odom)
        self.mapper.on_odom(odom)
        self._odom = (odom.v_mps, odom.w_radps, t)
        self.tracker.on_odom(t, (float(odom.pose[0]), float(odom.pose[1]), float(odom.pose[2])))
        if self._k % PHYSICS_PER_SCAN == 0:
            ls, ps = self._render_scan()
            loc_scan = ls if self.settings.scan_usable_m is None else \
                ls.limited(self.settings.scan_usable_m)
            out = self.localiser.on_scan(loc_scan, t)
            if out.pose is not None:
                est = (float(out.pose.pose[0]), float(out.pose.pose[1]), float(out.pose.pose[2]))
                self.mapper.on_pose(t, out.pose.pose)
                self.tracker.on_pose(t, est)
                if observe is not None:
                    observe(t, est, base.state.pose)
            self.mapper.on_scan(ls, t)
            self._scan = (t, ps)
            self._reset_bump(t)
            self._control(t)
        if self._k % MAPPER_TICK_STEPS == 0:
            done = self.mapper.tick()
            if done.patrol_map is not None:
                self._integrate(done.patrol_map)
        if self._k % PATROL_STEP_STEPS == 0:
            self._patrol_step(t)

    def _control(self, t: float) -> None:
        events, self.events = self.events, NavEvents()
        scan = None
        if self._scan is not None:
            ts, sc = self._scan
            moved = self.tracker.since(ts)
            scan = sc if moved is None else replace(
                sc, laser_pose=compose_pose(moved, sc.laser_pose))
        s = self.sim.base.state
        docked = at_dock(s.pose, self.world.dock, self.sim.cfg.base.battery)
        cut = motors_cut_reason(bumper=s.bumper, estop_latched=s.estop,
                                estop_button=self.sim.base.estop_button,
                                motors_enabled=s.motors_enabled)
        out = self.link.step(t, self.tracker.pose(), scan, self._odom, events, docked,
                             motors_cut=cut)
        if out.cmd is not None:
            self._command(*out.cmd)
        if out.publish_status:
            st = out.step
            self._status = NavStatusIn(st.goal_id, int(st.state), st.failure, st.recoveries)

    def _patrol_step(self, t: float) -> PatrolReport | None:
        s = self.sim.base.state
        status, self._status = self._status, None
        out = self.patrol.step(t, pose=self.tracker.pose(), battery_fraction=s.battery_soc,
                               estop=s.estop, status=status, map_used="")
        for g in out.goals:
            if g.cancel:
                self.events = replace(self.events, cancel=True, goal=None)
            else:
                self.events = replace(self.events, goal=(g.goal_id, g.pose), cancel=False,
                                      straight=g.straight)
        if out.state is not None:
            st = out.state
            self.mapper.on_patrol_state(st.patrol_id, st.mapping, t)
            self._mapping = st.mapping
            if st.state != 0 and st.patrol_id != self._served_patrol:
                self._served_patrol = st.patrol_id
                self.publish_map(t)
        self._last_report = out.report
        return out.report

    # ------------------------------------------------------------------ patrols
    def next_start(self) -> float:
        """The next scheduled patrol start after now (Unix s)."""
        utc = self.world.utc_offset_s
        local = self.t_s + utc
        day0 = math.floor(local / 86400.0) * 86400.0
        for d in range(0, 8):
            for h in sorted(self.settings.hours):
                start = day0 + d * 86400.0 + h * 3600.0
                if start > local + 1.0:
                    return start - utc
        raise AssertionError("no patrol hour")

    def warp_to(self, t_s: float) -> None:
        """Jump ahead to ``t_s`` with the robot standing where it is (the sim's warp)."""
        if t_s > self.t_s:
            self.sim.base.warp(t_s - self.t_s)
            self._odom = None

    def run_patrol(self, max_s: float = 1800.0, mode: Literal["next", "now"] = "next"
                   ) -> PatrolRun:
        """Warp to the next patrol time (``mode="next"``) and run until its report is out."""
        if mode == "next":
            self.warp_to(self.next_start() + 1.0)
        pid = self.patrol.reports + 1
        pose_t: list[float] = []
        pose_err: list[float] = []
        start: list[Pose] = []

        def observe(t: float, est: Pose, truth: Pose2D) -> None:
            if not self._mapping:
                return
            if not start:
                start.append(est)
            pose_t.append(t)
            pose_err.append(math.hypot(est[0] - truth.x_m, est[1] - truth.y_m))

        n_results = len(self.results)
        t0 = self.t_s
        self._last_report = None
        while self.t_s - t0 < max_s + self.settings.report_wait_s:
            self.step(observe)
            if self._last_report is not None:
                break
        report = self._last_report
        if report is None:
            raise RuntimeError(f"patrol {pid} did not finish within {max_s:.0f} s of sim time")
        new = self.results[n_results:]
        pm, res = new[-1] if new else (None, None)
        return PatrolRun(report, np.array(pose_t), np.array(pose_err), pm, res,
                         start[0] if start else None, self.map_t_s)

    def adopt(self, grid: FremenGrid, gate: bool = True) -> None:
        """Serve ``grid`` from now on (a trained model), behind the settings' gate if
        ``gate``, else integrating every map."""
        self.grid = grid
        cfg = self.settings.gate
        self.gate = MapGate(grid, cfg) if gate and cfg is not None else None
        self.publish_map(self.t_s)

    # ------------------------------------------------------------------ the world
    def set_world(self, world: World) -> None:
        """Change the office for good from now on (furniture moved): the simulator's world."""
        self.world = world
        self.sim.world = world
        self.sim.cfg = replace(self.sim.cfg, world=world)
        self.sim.segments = world.segments_at(self.t_s)
