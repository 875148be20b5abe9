"""The base driver's pure decisions, with injected time."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import (
    BaseDriverCore,
    BaseLimits,
    CmdVelWatchdog,
    EStopLatch,
    clamp_twist,
    motor_status_bits,
    supply_status,
)
from drivers.scitos_can import (
    BatteryStatus,
    ChargerStatus,
    EmergencyStopReset,
    MotorStatus,
    OdometryPose,
    OdometryVelocity,
)

LIMITS = BaseLimits(max_speed_mps=0.6, max_reverse_speed_mps=0.3, max_yaw_rate_radps=1.0)
CLEAR = MotorStatus(normal=True, motors_enabled=True)
LATCHED = MotorStatus(stopped=True, estop_latched=True, motors_enabled=True)


def test_clamp_limits_and_refuses_non_finite() -> None:
    assert clamp_twist(2.0, -3.0, LIMITS) == (0.6, -1.0)
    assert clamp_twist(-2.0, 3.0, LIMITS) == (-0.3, 1.0)
    assert clamp_twist(0.1, 0.2, LIMITS) == (0.1, 0.2)
    assert clamp_twist(math.nan, 0.0, LIMITS) is None
    assert clamp_twist(0.0, math.inf, LIMITS) is None


@given(st.floats(allow_nan=True), st.floats(allow_nan=True))
def test_clamp_never_exceeds_limits(v: float, w: float) -> None:
    out = clamp_twist(v, w, LIMITS)
    if out is not None:
        assert -0.3 <= out[0] <= 0.6 and -1.0 <= out[1] <= 1.0


def test_watchdog_zeroes_after_timeout() -> None:
    wd = CmdVelWatchdog(0.5)
    assert wd.output(0.0) == (0.0, 0.0)  # nothing commanded yet
    wd.command(0.3, 0.1, 10.0)
    assert wd.output(10.0) == (0.3, 0.1)
    assert wd.output(10.49) == (0.3, 0.1)
    assert wd.output(10.5) == (0.0, 0.0)
    assert wd.timeouts == 1
    assert wd.output(11.0) == (0.0, 0.0)
    assert wd.timeouts == 1  # counted once per timeout
    wd.command(0.2, 0.0, 11.0)
    assert wd.output(11.2) == (0.2, 0.0)
    assert wd.output(10.0) == (0.0, 0.0)  # the clock went backwards: stop


def test_watchdog_also_expires_in_wall_time_when_the_sim_clock_freezes() -> None:
    wd = CmdVelWatchdog(0.5)
    wd.command(0.3, 0.0, 100.0, wall_s=0.0)
    assert wd.output(100.0, wall_s=0.4) == (0.3, 0.0)
    assert wd.output(100.0, wall_s=0.5) == (0.0, 0.0)  # sim time frozen at 100.0
    wd.command(0.3, 0.0, 100.0, wall_s=1.0)
    assert wd.output(100.6, wall_s=1.01) == (0.0, 0.0)  # fast sim: sim time decides


def test_estop_latches_until_reset_and_base_clear() -> None:
    e = EStopLatch()
    assert not e.update(CLEAR)
    assert e.update(LATCHED)
    assert e.update(CLEAR)  # the base cleared but nobody reset: still latched
    e.request_reset()
    assert e.update(LATCHED)  # reset seen before the base agreed
    assert not e.update(CLEAR)
    assert e.engagements == 1
    assert e.update(MotorStatus(estop_button=True))
    e.request_reset()
    assert not e.update(CLEAR)


def test_reset_without_estop_does_not_pre_arm() -> None:
    e = EStopLatch()
    e.request_reset()
    assert e.update(LATCHED)
    assert e.update(CLEAR)


def test_core_pairs_odometry_and_gates_velocity() -> None:
    core = BaseDriverCore(LIMITS, watchdog_timeout_s=0.5, cmd_period_s=0.05)
    assert core.on_frame(OdometryVelocity(0.1, 0.0, 1), 0.0).odometry == []  # no pose yet
    core.on_frame(OdometryPose(1.0, 2.0, 0.5), 0.0)
    out = core.on_frame(OdometryVelocity(0.1, 0.2, 2), 0.0)
    assert [(s.x_m, s.y_m, s.yaw_rad, s.v_mps, s.w_radps) for s in out.odometry] == [
        (1.0, 2.0, 0.5, 0.1, 0.2)
    ]
    assert core.base_alive(0.5) and not core.base_alive(2.0)
    assert core.on_cmd_vel(5.0, 0.0, 100.0) == (0.6, 0.0)
    assert core.velocity_to_send(100.0) == (0.6, 0.0)
    assert core.velocity_to_send(100.01) is None  # unchanged and not due
    assert core.velocity_to_send(100.06) == (0.6, 0.0)  # keep-alive
    assert core.velocity_to_send(100.6) == (0.0, 0.0)  # watchdog
    assert core.on_cmd_vel(math.nan, 0.0, 100.7) is None
    assert core.refused_commands == 1
    # e-stop: zero regardless of cmd_vel until reset and clear
    assert core.on_frame(LATCHED, 101.0).status_changed
    assert core.status.estop_latched
    core.on_cmd_vel(0.3, 0.0, 101.0)
    assert core.velocity(101.1) == (0.0, 0.0)
    core.on_frame(CLEAR, 101.1)
    assert core.status.estop_latched and core.velocity(101.1) == (0.0, 0.0)
    core.on_frame(EmergencyStopReset(True), 101.2)
    core.on_frame(CLEAR, 101.2)
    assert not core.status.estop_latched
    assert core.velocity(101.3) == (0.3, 0.0)


def test_core_status_and_battery() -> None:
    core = BaseDriverCore(LIMITS)
    assert core.reported_status is None  # nothing to report before the first motor status
    core.on_frame(CLEAR, 0.0)
    assert core.reported_status == core.status
    out = core.on_frame(ChargerStatus(connected=True, charging=True), 0.0)
    assert out.status_changed and core.status.docked and core.status.charging
    b = BatteryStatus(27.5, 3.0, 80, True)
    assert core.on_frame(b, 0.0).battery == b
    assert motor_status_bits(MotorStatus(normal=True, motors_enabled=True)) == 0x101


def test_limits_validate() -> None:
    with pytest.raises(ValueError):
        BaseLimits(max_speed_mps=-1.0)


def test_battery_supply_status() -> None:
    assert supply_status(BatteryStatus(27.5, 3.0, 80, True), docked=True) == "charging"
    assert supply_status(BatteryStatus(28.8, 0.0, 100, False), docked=True) == "full"
    assert supply_status(BatteryStatus(28.8, -1.0, 100, False), docked=False) == "discharging"
    assert supply_status(BatteryStatus(25.0, -2.0, 60, False), docked=True) == "discharging"
