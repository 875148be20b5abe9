"""Regression: the live stack's drift along the office corridor.

The localiser once fell behind the robot by about 4 % of the distance driven along the
corridor (0.44 m p95 on the first patrol): nav2's motion noise spread the particles'
headings, the side walls killed those that drifted sideways, and the survivors had moved
less than the robot; nav2's flat beam combination could not pull them back. This drives
the simulated SCITOS-G5 down the corridor and back, with its odometry noise and the
ray-cast laser, through the localiser core with the shipped settings, and holds the error
to the live target; with nav2's settings the same drive lags.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.sim.physics import BaseState, step
from drivers.sim.raycast import Pose2D, scan
from fremen.localisation.common import LaserScan, MapGeometry
from fremen.localisation.localiser import Localiser, LocaliserConfig
from fremen.localisation.mcl import MclConfig
from fremen.localisation.stamped import OdomSample
from nodes.runtime.worldfile import load_sim_config

RES = 0.05


def drive(cfg: LocaliserConfig, seed: int = 0) -> tuple[np.ndarray, list[int]]:
    sim = load_sim_config()
    world, base, laser = sim.world, sim.base, sim.laser
    origin, shape = world.grid_geometry(RES, 1.0)
    t0 = world.start_time_s  # Monday 06:00: nobody about; the map is the world then
    grid = world.rasterise(t0, RES, origin, shape)
    geo = MapGeometry(shape, RES, (origin[0], origin[1], 0.0))
    start = Pose2D(1.2, 9.75, 0.0)
    core = Localiser(dataclasses.replace(cfg, initial_pose=(start.x_m, start.y_m, 0.0),
                                         initial_std=(0.02, 0.02, 0.01)),
                     np.random.default_rng(seed))
    core.on_map(core.prepare_map(grid, geo))
    rng = np.random.default_rng(seed + 1)
    state = BaseState(t_s=t0, pose=start)
    seg = world.segments_at(t0)
    errors, particles = [], []
    n_steps = round(0.1 / base.drive.step_s)  # a scan every 0.1 s, as the driver sends them
    legs = [(18.0, 0.0), (1.5, math.pi)]
    for goal_x, heading in legs:
        # Turn on the spot to the leg's heading, then drive at full speed.
        while abs(math.remainder(heading - state.pose.yaw_rad, 2 * math.pi)) > 0.05:
            for _ in range(n_steps):
                e = math.remainder(heading - state.pose.yaw_rad, 2 * math.pi)
                state = step(state, (0.0, float(np.clip(2.0 * e, -1.0, 1.0))), seg, base, rng)
            _update(core, state, seg, laser, rng, errors, particles)
        while (goal_x - state.pose.x_m) * math.cos(heading) > 0.1:
            assert not state.bumper, "the simulated robot ran into something"
            for _ in range(n_steps):
                # Keep to the corridor's middle (a perfect controller on ground truth).
                off = (state.pose.y_m - 9.75) * math.cos(heading)
                e = math.remainder(heading - state.pose.yaw_rad, 2 * math.pi)
                w = float(np.clip(2.0 * e - 1.5 * off, -1.0, 1.0))
                state = step(state, (0.6, w), seg, base, rng)
            _update(core, state, seg, laser, rng, errors, particles)
    return np.asarray(errors), particles


def _update(core, state, seg, laser, rng, errors, particles) -> None:  # type: ignore[no-untyped-def]
    o = state.odom
    core.on_odom(OdomSample(state.t_s, np.array([o.x_m, o.y_m, o.yaw_rad]),
                            state.odom_v_mps, state.odom_w_radps))
    ranges = scan(seg, state.pose, laser, rng)
    ls = LaserScan.from_ranges(ranges, laser.angle_min_rad, laser.angle_increment_rad,
                               laser.range_min_m, laser.range_max_m,
                               (laser.mount_x_m, laser.mount_y_m, laser.mount_yaw_rad))
    out = core.on_scan(ls, state.t_s)
    if out.pose is not None:
        p = out.pose.pose
        errors.append(math.hypot(p[0] - state.pose.x_m, p[1] - state.pose.y_m))
    if core.mcl is not None:
        particles.append(core.mcl.n_particles)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_shipped_filter_holds_the_corridor(seed: int) -> None:
    errors, particles = drive(LocaliserConfig(), seed)
    assert np.percentile(errors, 95) <= 0.10, np.percentile(errors, 95)
    assert errors.max() <= 0.25
    # Tracking needs few particles; the localiser keeps up with every scan then.
    assert np.median(particles) <= 800


def test_nav2s_settings_fall_behind() -> None:
    nav2 = LocaliserConfig(mcl=MclConfig(min_particles=500, max_particles=2000))
    errors, _ = drive(nav2)
    assert np.percentile(errors, 95) > 0.2
