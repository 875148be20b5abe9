"""Differential-drive base physics: kinematics, wheel odometry, bumper and battery.

Frames: the ground-truth pose is ``base_link`` in the map frame and the odometry pose is
``base_link`` in the odom frame (x right, y up, metres, yaw CCW radians). Velocities are
in ``base_link``: ``v_mps`` forward, ``w_radps`` CCW.

The model is integrated at the fixed step ``DiffDriveConfig.step_s``. Each step:

1. The command is clamped to the speed limits and the velocities move towards it no faster
   than the acceleration limits allow (braking has its own, larger, limit).
2. The pose advances by the mean velocity over the step (midpoint heading).
3. If the circular footprint would then come closer to a segment than its radius, the
   move is refused, both velocities drop to zero and the bumper is set (a real bumper
   cuts the motors; it latches until :func:`reset_stop` when ``bumper_latches``).
4. Wheel odometry integrates the travelled increment with noise whose *variance* grows in
   proportion to the distance and angle travelled, so its statistics do not depend on the
   step size, plus a systematic scale error and yaw drift per metre (unequal wheels).
5. The battery drains with idle and driving power and charges when the robot stands on
   the dock.

Every random draw comes from the generator passed in, two normals per step whether or not
the robot moves, so equal seeds give equal runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.sim.raycast import Pose2D

__all__ = [
    "BaseConfig",
    "BaseState",
    "BatteryConfig",
    "DiffDriveConfig",
    "OdometryNoise",
    "advance",
    "at_dock",
    "battery_current_a",
    "battery_voltage_v",
    "footprint_clearance_m",
    "reset_stop",
    "step",
    "warp",
]


@dataclass(frozen=True)
class DiffDriveConfig:
    """Kinematic limits and footprint of the base (defaults: a SCITOS-G5-like robot)."""

    max_speed_mps: float = 0.6
    max_reverse_speed_mps: float = 0.3
    max_yaw_rate_radps: float = 1.0
    max_accel_mps2: float = 0.5
    max_decel_mps2: float = 1.0
    max_yaw_accel_radps2: float = 1.5
    radius_m: float = 0.35
    step_s: float = 0.02
    bumper_latches: bool = True

    def __post_init__(self) -> None:
        for name in (
            "max_speed_mps",
            "max_yaw_rate_radps",
            "max_accel_mps2",
            "max_decel_mps2",
            "max_yaw_accel_radps2",
            "radius_m",
            "step_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive")
        if self.max_reverse_speed_mps < 0.0:
            raise ValueError("max_reverse_speed_mps must be non-negative")


@dataclass(frozen=True)
class OdometryNoise:
    """Wheel-odometry error model.

    Random errors are zero-mean Gaussian with variance proportional to the motion of each
    step: ``trans_var_m2_per_m * |d|`` for translation ``d`` and ``rot_var_rad2_per_rad *
    |dθ| + rot_var_rad2_per_m * |d|`` for rotation. Systematic errors: ``scale_error``
    multiplies translation (0.01 = odometry reads 1 % long) and ``yaw_drift_rad_per_m``
    adds heading per metre driven.
    """

    trans_var_m2_per_m: float = 1e-4
    rot_var_rad2_per_rad: float = 1e-4
    rot_var_rad2_per_m: float = 2.5e-5
    scale_error: float = 0.0
    yaw_drift_rad_per_m: float = 0.0

    def __post_init__(self) -> None:
        if min(self.trans_var_m2_per_m, self.rot_var_rad2_per_rad, self.rot_var_rad2_per_m) < 0:
            raise ValueError("odometry noise variances must be non-negative")


@dataclass(frozen=True)
class BatteryConfig:
    """Battery and charger. The state of charge is a fraction in [0, 1].

    Driving power scales with ``|v| / max_speed_mps``. The voltage is modelled as linear in
    the state of charge between ``voltage_empty_v`` and ``voltage_full_v``. The robot
    charges when its pose is within ``dock_tolerance_m`` / ``dock_yaw_tolerance_rad`` of
    the dock pose and it stands still.
    """

    capacity_wh: float = 1440.0
    idle_power_w: float = 40.0
    drive_power_w: float = 60.0
    charge_power_w: float = 300.0
    voltage_empty_v: float = 23.0
    voltage_full_v: float = 28.8
    dock_tolerance_m: float = 0.1
    dock_yaw_tolerance_rad: float = 0.2

    def __post_init__(self) -> None:
        if not self.capacity_wh > 0.0:
            raise ValueError("capacity_wh must be positive")
        if min(self.idle_power_w, self.drive_power_w, self.charge_power_w) < 0.0:
            raise ValueError("battery powers must be non-negative")


@dataclass(frozen=True)
class BaseConfig:
    """Everything the base model needs."""

    drive: DiffDriveConfig = field(default_factory=DiffDriveConfig)
    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    battery: BatteryConfig = field(default_factory=BatteryConfig)


@dataclass(frozen=True)
class BaseState:
    """Full state of the simulated base at sim time ``t_s`` (Unix seconds).

    ``pose`` is the ground truth (map frame); ``odom`` is what the wheel encoders report
    (odom frame, starting wherever the caller starts it, usually at the origin).
    ``odom_v_mps`` / ``odom_w_radps`` are the velocities the encoders measured over the last
    step. ``battery_power_w`` is the net power into the battery (negative when
    discharging).
    """

    t_s: float
    pose: Pose2D
    odom: Pose2D = Pose2D(0.0, 0.0, 0.0)
    v_mps: float = 0.0
    w_radps: float = 0.0
    odom_v_mps: float = 0.0
    odom_w_radps: float = 0.0
    bumper: bool = False
    estop: bool = False
    motors_enabled: bool = True
    battery_soc: float = 1.0
    battery_power_w: float = 0.0
    charging: bool = False


def footprint_clearance_m(segments: ArrayLike, xy: tuple[float, float]) -> float:
    """Distance (m) from the point ``xy`` to the nearest segment; +inf with no segments."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    if seg.shape[0] == 0:
        return float("inf")
    x0 = seg[:, 0]
    y0 = seg[:, 1]
    ax = xy[0] - x0
    ay = xy[1] - y0
    ex = seg[:, 2] - x0
    ey = seg[:, 3] - y0
    len2 = ex * ex + ey * ey
    long = len2 > 0.0
    # A point segment's parameter is 0; dividing by 1 there keeps the division quiet.
    u = np.where(long, (ax * ex + ay * ey) / np.where(long, len2, 1.0), 0.0)
    # The sign of a zero u cannot change the distance below, only ax - u * ex's zero.
    u = np.minimum(np.maximum(u, 0.0), 1.0)
    return float(np.hypot(ax - u * ex, ay - u * ey).min())


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of a scalar, for bounds lo and hi that are not NaN (same result, the
    sign of a zero included, without numpy's per-call overhead)."""
    r = lo if x < lo else x
    return hi if r > hi else r


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def at_dock(pose: Pose2D, dock: Pose2D | None, cfg: BatteryConfig) -> bool:
    """Whether ``pose`` is on the charging contacts of ``dock`` (both map frame)."""
    if dock is None:
        return False
    near = np.hypot(pose.x_m - dock.x_m, pose.y_m - dock.y_m) <= cfg.dock_tolerance_m
    return bool(near and abs(_wrap(pose.yaw_rad - dock.yaw_rad)) <= cfg.dock_yaw_tolerance_rad)


def battery_voltage_v(soc: float, cfg: BatteryConfig) -> float:
    """Terminal voltage (V) for a state of charge in [0, 1]."""
    return cfg.voltage_empty_v + soc * (cfg.voltage_full_v - cfg.voltage_empty_v)


def battery_current_a(state: BaseState, cfg: BatteryConfig) -> float:
    """Battery current (A), negative when discharging (sensor_msgs/BatteryState)."""
    return state.battery_power_w / battery_voltage_v(state.battery_soc, cfg)


def _approach(value: float, target: float, up: float, down: float) -> float:
    # Speeding up (|target| beyond |value|, same sign) is limited by `up`; slowing down or
    # reversing by `down`, as motor controllers brake harder than they accelerate.
    delta = target - value
    speeding_up = value * delta > 0.0 or (value == 0.0)
    limit = up if speeding_up else down
    return value + float(_clip(delta, -limit, limit))


def _battery(
    soc: float, speed_frac: float, docked: bool, dt_s: float, cfg: BatteryConfig
) -> tuple[float, float]:
    power = -(cfg.idle_power_w + cfg.drive_power_w * speed_frac)
    if docked and soc < 1.0:
        power += cfg.charge_power_w
    new_soc = float(_clip(soc + power * dt_s / (3600.0 * cfg.capacity_wh), 0.0, 1.0))
    return new_soc, power


def step(
    state: BaseState,
    cmd: tuple[float, float],
    segments: ArrayLike,
    cfg: BaseConfig,
    rng: np.random.Generator,
    dock: Pose2D | None = None,
) -> BaseState:
    """Advance the base by one fixed step of ``cfg.drive.step_s`` seconds.

    Args:
        state: the state at ``state.t_s``.
        cmd: commanded ``(v_mps, w_radps)`` in ``base_link``; clamped to the limits.
        segments: (N, 4) obstacle segments present now, map frame, metres.
        cfg: base configuration.
        rng: generator for the odometry noise.
        dock: charging-station pose in the map frame, or None for no dock.
    """
    d = cfg.drive
    dt = d.step_s
    stopped = state.estop or (state.bumper and d.bumper_latches)
    v0, w0 = (0.0, 0.0) if stopped else (state.v_mps, state.w_radps)
    if stopped or not state.motors_enabled or state.battery_soc <= 0.0:
        target_v, target_w = 0.0, 0.0
    else:
        target_v = float(_clip(cmd[0], -d.max_reverse_speed_mps, d.max_speed_mps))
        target_w = float(_clip(cmd[1], -d.max_yaw_rate_radps, d.max_yaw_rate_radps))
    v1 = _approach(v0, target_v, d.max_accel_mps2 * dt, d.max_decel_mps2 * dt)
    w1 = _approach(w0, target_w, d.max_yaw_accel_radps2 * dt, d.max_yaw_accel_radps2 * dt)

    dist = 0.5 * (v0 + v1) * dt
    turn = 0.5 * (w0 + w1) * dt
    p = state.pose
    heading = p.yaw_rad + 0.5 * turn
    nx = p.x_m + dist * np.cos(heading)
    ny = p.y_m + dist * np.sin(heading)

    bumper = state.bumper if d.bumper_latches else False
    if dist != 0.0:
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        after = footprint_clearance_m(seg, (nx, ny))
        # Only motion *towards* an obstacle is blocked, so a robot already touching one
        # (spawned there, or a door swung into it) can still back away.
        if after < d.radius_m and after < footprint_clearance_m(seg, (p.x_m, p.y_m)):
            nx, ny, dist, turn = p.x_m, p.y_m, 0.0, 0.0
            v1, w1 = 0.0, 0.0
            bumper = True
    new_pose = Pose2D(float(nx), float(ny), _wrap(p.yaw_rad + turn))

    n = cfg.odometry
    z = rng.standard_normal(2)
    odist = dist * (1.0 + n.scale_error) + z[0] * np.sqrt(n.trans_var_m2_per_m * abs(dist))
    oturn = (
        turn
        + n.yaw_drift_rad_per_m * abs(dist)
        + z[1] * np.sqrt(n.rot_var_rad2_per_rad * abs(turn) + n.rot_var_rad2_per_m * abs(dist))
    )
    o = state.odom
    oheading = o.yaw_rad + 0.5 * oturn
    new_odom = Pose2D(
        float(o.x_m + odist * np.cos(oheading)),
        float(o.y_m + odist * np.sin(oheading)),
        _wrap(o.yaw_rad + oturn),
    )

    docked = v1 == 0.0 and at_dock(new_pose, dock, cfg.battery)
    soc, power = _battery(state.battery_soc, abs(v1) / d.max_speed_mps, docked, dt, cfg.battery)
    return BaseState(
        t_s=state.t_s + dt,
        pose=new_pose,
        odom=new_odom,
        v_mps=v1,
        w_radps=w1,
        odom_v_mps=float(odist / dt),
        odom_w_radps=float(oturn / dt),
        bumper=bumper,
        estop=state.estop,
        motors_enabled=state.motors_enabled,
        battery_soc=soc,
        battery_power_w=power,
        charging=docked,
    )


def advance(
    state: BaseState,
    cmd: tuple[float, float],
    duration_s: float,
    segments: ArrayLike | Callable[[float], NDArray[np.float64]],
    cfg: BaseConfig,
    rng: np.random.Generator,
    dock: Pose2D | None = None,
) -> BaseState:
    """Hold ``cmd`` for ``duration_s`` seconds (rounded to whole steps).

    ``segments`` is either a fixed (N, 4) array or a function of Unix time returning the
    segments present then (e.g. ``World.segments_at``).
    """
    n_steps = round(duration_s / cfg.drive.step_s)
    for _ in range(n_steps):
        seg = segments(state.t_s) if callable(segments) else segments
        state = step(state, cmd, seg, cfg, rng, dock)
    return state


def warp(
    state: BaseState, duration_s: float, cfg: BaseConfig, dock: Pose2D | None = None
) -> BaseState:
    """Jump ``duration_s`` seconds ahead with the robot standing still.

    For fast-forwarding the world while the robot is docked: only time and the battery
    change (charging on the dock, idling elsewhere). No random numbers are drawn.
    """
    if duration_s < 0.0:
        raise ValueError("cannot warp backwards in time")
    docked = at_dock(state.pose, dock, cfg.battery)
    soc, power = _battery(state.battery_soc, 0.0, docked, duration_s, cfg.battery)
    return replace(
        state,
        t_s=state.t_s + duration_s,
        v_mps=0.0,
        w_radps=0.0,
        odom_v_mps=0.0,
        odom_w_radps=0.0,
        battery_soc=soc,
        battery_power_w=power,
        charging=docked,
    )


def reset_stop(state: BaseState) -> BaseState:
    """Clear a latched bumper and e-stop (the base's "reset" command)."""
    return replace(state, bumper=False, estop=False)
