"""The sim node: the office and the robot's hardware, as the driver sees them.

Runs :class:`drivers.sim.robot.SimulatedRobot` (world, diff-drive physics, ray-cast
laser), paced by :class:`drivers.sim.runner.SimRunner` against the wall clock at
``real_time_factor`` from a configured start date, and serves the emulated devices on
loopback: the SCITOS base over socketcand on ``can_port`` and a UST-10LX over SCIP 2.0 on
``laser_port``. The base's limits and footprint and the laser's mount and geometry are
the robot description's; the world file adds the simulation-only parameters. Publishes
``{ns}/clock`` and ``{ns}/ground_truth`` every tick.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from drivers.sim.raycast import Pose2D
from drivers.sim.robot import DevicePorts, SimulatedRobot
from drivers.sim.runner import RunnerConfig, SimRunner
from nodes.runtime import keys, messages
from nodes.runtime.config import ConfigError, StackConfig
from nodes.runtime.node import Node
from nodes.runtime.robot import load_robot
from nodes.runtime.timebase import TimeFormatError, parse_time
from nodes.runtime.worldfile import read_world_file, sim_config


@dataclass(frozen=True)
class SimNodeConfig:
    """Settings of the sim node (``nodes.sim`` in a stack config).

    Attributes:
        world_path: the world file (walls, schedules, the simulator's own parameters).
        start_time: ISO 8601 sim start; naive means the world's (and the stack's) local
            time. Default: the world file's ``start``.
        real_time_factor: sim seconds per wall second.
        seed: odometry and range noise seed (the world's schedules have their own).
        can_port, can_channel: the socketcand server (loopback) and its CAN channel name.
        laser_port: the SCIP 2.0 server (loopback).
        tick_period_s: wall time between simulation ticks (clock/ground-truth publishes).
        max_clock_step_s: sim time between ticks is at most this: faster than real time
            the sim ticks more often, so that ``{ns}/clock``, which every node's timers
            and stamps run on, stays fine-grained (a 10 Hz controller needs ≤ 0.1 s).
        cmd_timeout_s: the emulated base stops without a velocity frame for this long.
        start_pose: ground-truth start ``[x_m, y_m, yaw_rad]``; default the dock.
        warp_when_docked_s: jump this far ahead when docked and idle (0: never).
        warp_idle_s: sim seconds of docked idleness before a warp.
        warp_idle_wall_s: and wall seconds of it (see :class:`RunnerConfig`).
        warp_align_s: warps end on multiples of this in local time (0: no alignment).
        warp_hours: warps end at the next of these local hours (the patrol schedule's).
        laser_drop_period_s: fault injection, sim s: the laser drops its TCP clients this
            often (0: never).
        max_stack_lag_s: once the clock is this many sim seconds ahead of the newest
            ``{ns}/pose`` stamp, it slows to ``lagging_real_time_factor`` until the
            localiser catches up (0: never; see :class:`RunnerConfig`). Faster than real
            time this keeps a node that a busy machine stalls for a moment from waking
            to many seconds of unseen motion.
        lagging_real_time_factor: the clock's rate meanwhile (1: real time, at which the
            devices stream as on the robot).
        stack_silent_wall_s: a localiser silent this many wall seconds is not waited for.
    """

    world_path: str = "configs/office.yaml"
    start_time: str | None = None
    real_time_factor: float = 1.0
    seed: int = 0
    can_port: int = 29536
    can_channel: str = "vcan0"
    laser_port: int = 10940
    tick_period_s: float = 0.02
    max_clock_step_s: float = 0.05
    cmd_timeout_s: float = 0.5
    start_pose: tuple[float, float, float] | None = None
    warp_when_docked_s: float = 0.0
    warp_idle_s: float = 60.0
    warp_idle_wall_s: float = 0.0
    warp_align_s: float = 0.0
    warp_hours: tuple[float, ...] = ()
    laser_drop_period_s: float = 0.0
    max_stack_lag_s: float = 2.0
    lagging_real_time_factor: float = 1.0
    stack_silent_wall_s: float = 3.0

    def __post_init__(self) -> None:
        if not (self.tick_period_s > 0 and self.max_clock_step_s > 0):
            raise ValueError("tick_period_s and max_clock_step_s must be positive")
        self.runner()  # validates the pacing settings

    def runner(self) -> RunnerConfig:
        return RunnerConfig(self.real_time_factor, self.warp_when_docked_s, self.warp_idle_s,
                            self.warp_idle_wall_s, self.warp_align_s, self.warp_hours,
                            self.laser_drop_period_s,
                            max_stack_lag_s=self.max_stack_lag_s,
                            lagging_real_time_factor=self.lagging_real_time_factor,
                            stack_silent_wall_s=self.stack_silent_wall_s)


def build_robot(stack: StackConfig, cfg: SimNodeConfig) -> SimulatedRobot:
    """The simulated robot of ``cfg``'s world and the stack's robot description; refuses
    a world whose time zone is not the stack's (naive times would differ between nodes)."""
    wf = read_world_file(cfg.world_path)
    world = wf.world
    if world.utc_offset_s != stack.utc_offset_s:
        raise ConfigError(
            f"{wf.source}: world.utc_offset_s is {world.utc_offset_s:g} but {stack.source} "
            f"has utc_offset_s {stack.utc_offset_s:g}; a naive time would mean different "
            "instants to the sim and the other nodes, so set them equal")
    start = None
    if cfg.start_time:
        try:
            start = parse_time(cfg.start_time, world.utc_offset_s)
        except TimeFormatError as exc:
            raise ConfigError(f"{stack.source}: nodes.sim.start_time: {exc}") from None
    return SimulatedRobot(
        sim_config(world, wf.sim, load_robot(stack.robot)),
        start_time_s=start,
        seed=cfg.seed,
        ports=DevicePorts(cfg.can_port, cfg.can_channel, cfg.laser_port),
        start_pose=Pose2D(*cfg.start_pose) if cfg.start_pose else None,
        cmd_timeout_s=cfg.cmd_timeout_s,
    )


class SimNode(Node):
    def __init__(self, stack: StackConfig, cfg: SimNodeConfig, name: str = "sim") -> None:
        # The devices come up (or the config is refused) before the node joins Zenoh.
        self.sim = build_robot(stack, cfg)
        super().__init__(name, stack)
        self.cfg = cfg
        self.clock_pub = self.publisher(keys.CLOCK)
        self.gt_pub = self.publisher(keys.GROUND_TRUTH)
        self.clock_cls = messages.msg_class("rosgraph_msgs/msg/Clock")
        self.pose_cls = messages.msg_class("geometry_msgs/msg/PoseStamped")
        self.log.info("socketcand on 127.0.0.1:%d (%s), SCIP on 127.0.0.1:%d, rtf %.1f",
                      self.sim.can.port if self.sim.can else 0, cfg.can_channel,
                      self.sim.laser.port if self.sim.laser else 0, cfg.real_time_factor)
        self.runner = SimRunner(self.sim, self.cfg.runner(), time.monotonic())
        # No warp while a patrol is under way, even before it has moved the robot.
        self.subscribe(keys.PATROL_STATE, self.on_patrol_state, latched=True)
        if cfg.max_stack_lag_s > 0:
            self.subscribe(keys.POSE, self.on_pose)
        self.spawn(self.loop, "physics")

    def on_patrol_state(self, msg: Any) -> None:
        self.runner.hold_warps = int(msg.state) != 0  # not IDLE

    def on_pose(self, msg: Any) -> None:
        self.runner.stack_answered(messages.stamp_to_s(msg.header.stamp), time.monotonic())

    def publish(self) -> None:
        t = self.sim.t_s
        self.clock_pub.put(self.clock_cls(clock=messages.stamp(t)))
        p = self.sim.base.state.pose
        self.gt_pub.put(self.pose_cls(header=messages.header(t, "map"),
                                      pose=messages.pose(p.x_m, p.y_m, p.yaw_rad)))

    def loop(self) -> None:
        # The sim is the clock's source, so it paces itself on the wall clock: a fixed
        # tick rate that absorbs each tick's work, not a timer on the node's clock.
        runner = self.runner
        period = min(self.cfg.tick_period_s, self.cfg.max_clock_step_s / self.cfg.real_time_factor)
        while not self.stopping:
            tick_start = time.monotonic()
            tick = runner.tick(tick_start)
            if tick.warped_s:
                self.log.info("warped %.0f s ahead while docked", tick.warped_s)
            if tick.drop_laser:
                self.sim.drop_laser_clients()
                self.log.info("fault injection: dropped the laser's TCP clients")
            self.publish()
            if tick.report is not None:
                self.log.info("sim time %.1f, achieved real-time factor %.1f; slowed for the "
                              "localiser %d times, %.1f s in all", *tick.report,
                              runner.slowed, runner.slowed_wall_s)
            self._stop.wait(max(0.0, period - (time.monotonic() - tick_start)))

    def close(self) -> None:
        super().close()
        self.sim.close()


def run(stack: StackConfig, name: str = "sim") -> None:
    cfg = stack.node_config(name, SimNodeConfig)
    SimNode(stack, cfg, name).spin()
