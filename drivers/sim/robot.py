"""The simulated robot: world, base physics and ray-cast laser behind the emulated devices.

:class:`SimulatedRobot` advances the office, the base (:class:`~drivers.sim.base_device.SimulatedBase`)
and the laser in sim time and serves them on loopback as the robot's hardware: the base
over socketcand, the laser as a UST-10LX over SCIP 2.0, so the driver node runs the same
code against it as against the robot.

Time: sim time in Unix seconds, passed in by the caller. The socketcand frame timestamps
are sim time; the SCIP timestamp counts sim milliseconds since the Unix epoch (modulo 2**24,
as the real sensor's counter wraps): the simulated sensor's clock is the simulation's, so a
driver may stamp its scans with it (``stamp: device``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers import scip
from drivers.sim.base_device import SimulatedBase
from drivers.sim.lasers import ScipLaserServer
from drivers.sim.physics import BaseState, at_dock
from drivers.sim.raycast import Pose2D
from drivers.sim.raycast import scan as raycast_scan
from drivers.sim.scip_device import sensor_params_for
from drivers.sim.transports import SocketcandServer
from drivers.sim.world import SimConfig

__all__ = ["DevicePorts", "SimulatedRobot"]


@dataclass(frozen=True)
class DevicePorts:
    """Where the emulated devices listen (loopback only); 0 picks a free port."""

    can_port: int = 0
    can_channel: str = "vcan0"
    laser_port: int = 0


class SimulatedRobot:
    """World + base physics + laser, advanced in sim time, behind the emulated devices.

    Args:
        cfg: the world, the base model and the laser.
        start_time_s: sim time to start at (Unix s); default the world's start.
        seed: the random generator's seed for odometry and range noise.
        ports: where to serve the devices; ``serve=False`` serves nothing (benchmarks).
        start_pose: the robot's ground-truth start; default the dock.
    """

    def __init__(
        self,
        cfg: SimConfig,
        start_time_s: float | None = None,
        seed: int = 0,
        ports: DevicePorts | None = None,
        start_pose: Pose2D | None = None,
        cmd_timeout_s: float = 0.5,
        serve: bool = True,
    ) -> None:
        self.cfg = cfg
        self.world = cfg.world
        t0 = self.world.start_time_s if start_time_s is None else start_time_s
        self.t0_s = t0
        self.rng = np.random.default_rng(seed)
        pose = start_pose or self.world.dock
        self.base = SimulatedBase(cfg.base, BaseState(t_s=t0, pose=pose), self.world.dock,
                                  cmd_timeout_s=cmd_timeout_s)
        self.params = sensor_params_for(cfg.laser.num_beams, cfg.laser.fov_rad)
        self.next_scan_t = t0
        self.scans = 0
        self.can: SocketcandServer | None = None
        self.laser: ScipLaserServer | None = None
        self.segments = self.world.segments_at(t0)
        if serve:
            p = ports or DevicePorts()
            self.can = SocketcandServer(self.base.handle_frame, "127.0.0.1", p.can_port,
                                        p.can_channel, clock=lambda: self.t_s)
            self.laser = ScipLaserServer(self.params, "127.0.0.1", p.laser_port)

    @property
    def t_s(self) -> float:
        return self.base.state.t_s

    @property
    def step_s(self) -> float:
        """The physics step, s."""
        return self.cfg.base.drive.step_s

    def advance_to(self, t_target_s: float, max_steps: int = 10_000) -> int:
        """Step the physics until sim time reaches ``t_target_s``; returns the steps taken.

        The world's segments are refreshed once per call (doors and chairs change on
        15-minute slots; people move a few cm per call). At most one scan is rendered per
        call, the latest one due, so under strong time compression the laser skips scans
        rather than stall the simulation.
        """
        dt = self.step_s
        self.segments = self.world.segments_at(self.t_s)
        # Each cycle's frames carry that cycle's time, as a bus's receive stamps would:
        # faster than real time one call covers several 20 ms cycles, and stamped all
        # at its end they would pair the first cycles' odometry with the last instant.
        cycles: list[tuple[float, list[tuple[int, bytes]]]] = []
        n = 0
        while self.t_s + dt <= t_target_s + 1e-9 and n < max_steps:
            frames = self.base.step(self.segments, self.rng)
            n += 1
            if frames:
                cycles.append((self.t_s, frames))
        if self.can is not None and cycles:
            self.can.broadcast_cycles(cycles)
        if self.t_s >= self.next_scan_t:
            self.render_scan()
            period = self.cfg.laser.scan_period_s
            missed = int((self.t_s - self.next_scan_t) // period)
            self.next_scan_t += (missed + 1) * period
        return n

    def render_scan(self) -> npt.NDArray[np.float32]:
        s = self.base.state
        ranges = raycast_scan(self.segments, s.pose, self.cfg.laser, self.rng)
        self.scans += 1
        if self.laser is not None:
            mm = scip.meters_to_ranges_mm(ranges, self.params)
            self.laser.publish(mm, int(round(self.t_s * 1000.0)))
        return ranges

    def docked_idle(self) -> bool:
        s = self.base.state
        return (at_dock(s.pose, self.world.dock, self.cfg.base.battery)
                and s.v_mps == 0.0 and s.w_radps == 0.0 and self.base.cmd == (0.0, 0.0))

    def warp(self, duration_s: float) -> bool:
        """Fast-forward the world by ``duration_s`` if the robot stands on the dock."""
        if not self.docked_idle():
            return False
        self.base.warp(duration_s)
        self.next_scan_t = self.t_s
        return True

    def drop_laser_clients(self) -> None:
        """Close the laser's TCP connections (fault injection: a pulled cable)."""
        if self.laser is not None:
            self.laser.drop_clients()

    def close(self) -> None:
        if self.can is not None:
            self.can.close()
        if self.laser is not None:
            self.laser.close()
