"""The sim node: the office and the robot's hardware, as the driver sees them.

Runs :class:`drivers.sim.devices.SimulatedRobot` (world, diff-drive physics, ray-cast
laser) against the wall clock at ``real_time_factor`` from a configured start date, and
serves the emulated devices on loopback: the SCITOS base over socketcand on ``can_port``
and a UST-10LX over SCIP 2.0 on ``laser_port``. Publishes ``{ns}/clock`` and
``{ns}/ground_truth`` every tick. When ``warp_when_docked_s`` is set, the world jumps that
far ahead whenever the robot has stood idle on the dock for ``warp_idle_s``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone

from drivers.sim.devices import DevicePorts, SimulatedRobot
from drivers.sim.raycast import Pose2D
from drivers.sim.world import load_config
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.node import Node


@dataclass(frozen=True)
class SimNodeConfig:
    """Settings of the sim node (``nodes.sim`` in a stack config).

    Attributes:
        world_path: the world file (walls, schedules, robot, laser).
        start_time: ISO 8601 sim start; naive means the world's local time. Default: the
            world file's ``start``.
        real_time_factor: sim seconds per wall second.
        seed: odometry and range noise seed (the world's schedules have their own).
        can_port, can_channel: the socketcand server (loopback) and its CAN channel name.
        laser_port: the SCIP 2.0 server (loopback).
        tick_period_s: wall time between simulation ticks (clock/ground-truth publishes).
        cmd_timeout_s: the emulated base stops without a velocity frame for this long.
        start_pose: ground-truth start ``[x_m, y_m, yaw_rad]``; default the dock.
        warp_when_docked_s: jump this far ahead when docked and idle (0: never).
        warp_idle_s: sim seconds of docked idleness before a warp.
        laser_drop_period_s: fault injection, sim s: the laser drops its TCP clients this
            often (0: never).
    """

    world_path: str = "configs/office.yaml"
    start_time: str | None = None
    real_time_factor: float = 1.0
    seed: int = 0
    can_port: int = 29536
    can_channel: str = "vcan0"
    laser_port: int = 10940
    tick_period_s: float = 0.02
    cmd_timeout_s: float = 0.5
    start_pose: tuple[float, float, float] | None = None
    warp_when_docked_s: float = 0.0
    warp_idle_s: float = 60.0
    laser_drop_period_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.real_time_factor > 0:
            raise ValueError("real_time_factor must be positive")
        if not self.tick_period_s > 0:
            raise ValueError("tick_period_s must be positive")
        if self.warp_when_docked_s < 0 or self.laser_drop_period_s < 0:
            raise ValueError("warp_when_docked_s and laser_drop_period_s must be >= 0")


def parse_start(text: str, utc_offset_s: float) -> float:
    """Unix seconds of an ISO 8601 time; naive times are in the world's local time."""
    t = datetime.fromisoformat(text)
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone(timedelta(seconds=utc_offset_s)))
    return t.timestamp()


class SimNode(Node):
    def __init__(self, stack: StackConfig, cfg: SimNodeConfig, name: str = "sim") -> None:
        world_cfg = load_config(cfg.world_path)
        start = (parse_start(cfg.start_time, world_cfg.world.utc_offset_s)
                 if cfg.start_time else None)
        self.sim = SimulatedRobot(
            world_cfg,
            start_time_s=start,
            seed=cfg.seed,
            ports=DevicePorts(cfg.can_port, cfg.can_channel, cfg.laser_port),
            start_pose=Pose2D(*cfg.start_pose) if cfg.start_pose else None,
            cmd_timeout_s=cfg.cmd_timeout_s,
        )
        super().__init__(name, stack)
        self.cfg = cfg
        self.clock_pub = self.publisher(keys.CLOCK)
        self.gt_pub = self.publisher(keys.GROUND_TRUTH)
        self.clock_cls = messages.msg_class("rosgraph_msgs/msg/Clock")
        self.pose_cls = messages.msg_class("geometry_msgs/msg/PoseStamped")
        self.idle_since: float | None = None
        self.next_drop_t = (self.sim.t_s + cfg.laser_drop_period_s
                            if cfg.laser_drop_period_s > 0 else None)
        self.warps = 0
        self.log.info("socketcand on 127.0.0.1:%d (%s), SCIP on 127.0.0.1:%d, rtf %.1f",
                      self.sim.can.port if self.sim.can else 0, cfg.can_channel,
                      self.sim.laser.port if self.sim.laser else 0, cfg.real_time_factor)
        self.spawn(self.loop, "physics")

    def publish(self) -> None:
        t = self.sim.t_s
        self.clock_pub.put(self.clock_cls(clock=messages.stamp(t)))
        p = self.sim.base.state.pose
        self.gt_pub.put(self.pose_cls(header=messages.header(t, "map"),
                                      pose=messages.pose(p.x_m, p.y_m, p.yaw_rad)))

    def maybe_warp(self) -> float:
        cfg, r = self.cfg, self.sim
        if cfg.warp_when_docked_s <= 0:
            return 0.0
        if not r.docked_idle():
            self.idle_since = None
            return 0.0
        if self.idle_since is None:
            self.idle_since = r.t_s
        if r.t_s - self.idle_since >= cfg.warp_idle_s and r.warp(cfg.warp_when_docked_s):
            self.warps += 1
            self.idle_since = r.t_s
            self.log.info("warped %.0f s ahead while docked", cfg.warp_when_docked_s)
            return cfg.warp_when_docked_s
        return 0.0

    def loop(self) -> None:
        cfg, r = self.cfg, self.sim
        wall0, sim0 = time.monotonic(), r.t_s
        report_at = wall0 + 10.0
        report_sim, report_wall = r.t_s, wall0
        while not self.stopping:
            tick_start = time.monotonic()
            target = sim0 + (tick_start - wall0) * cfg.real_time_factor
            r.advance_to(target, max_steps=max(1, int(5.0 / r.cfg.base.drive.step_s)))
            if target - r.t_s > 1.0:
                # Cannot keep up: run as fast as possible rather than spiral.
                wall0, sim0 = tick_start, r.t_s
            sim0 += self.maybe_warp()
            if self.next_drop_t is not None and r.t_s >= self.next_drop_t:
                if r.laser is not None:
                    r.laser.drop_clients()
                self.next_drop_t = r.t_s + cfg.laser_drop_period_s
                self.log.info("fault injection: dropped the laser's TCP clients")
            self.publish()
            if tick_start >= report_at:
                rtf = (r.t_s - report_sim) / (tick_start - report_wall)
                self.log.info("sim time %.1f, achieved real-time factor %.1f", r.t_s, rtf)
                report_at, report_sim, report_wall = tick_start + 10.0, r.t_s, tick_start
            self._stop.wait(max(0.0, cfg.tick_period_s - (time.monotonic() - tick_start)))

    def close(self) -> None:
        super().close()
        self.sim.close()


def run(stack: StackConfig, name: str = "sim") -> None:
    cfg = stack.node_config(name, SimNodeConfig)
    SimNode(stack, cfg, name).spin()
