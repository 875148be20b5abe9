"""The emulated SCITOS-G5 base: CAN frames in, physics, status frames out (no sockets)."""

from __future__ import annotations

import numpy as np

from drivers.scitos_can import (
    EmergencyStop,
    EmergencyStopReset,
    MotorStatus,
    OdometryPose,
    ScitosCodec,
    VelocityCommand,
)
from drivers.sim.base_device import SimulatedBase
from drivers.sim.physics import BaseConfig, BaseState
from drivers.sim.raycast import Pose2D

CODEC = ScitosCodec()
CFG = BaseConfig()
DOCK = Pose2D(0.55, 9.75, 0.0)


def base_at(x: float = 5.0) -> SimulatedBase:
    return SimulatedBase(CFG, BaseState(t_s=0.0, pose=Pose2D(x, 9.75, 0.0)), DOCK)


def test_simulated_base_honours_commands_timeout_and_estop() -> None:
    b = base_at()
    rng = np.random.default_rng(0)
    seg = np.empty((0, 4))
    b.handle_frame(*CODEC.encode(VelocityCommand(0.5, 0.0, 1)))
    for _ in range(20):
        frames = b.step(seg, rng)
    assert b.state.v_mps > 0.1 and b.state.pose.x_m > 5.0
    ids = {i for i, _ in frames}
    assert CODEC.frame_id(OdometryPose) in ids
    for _ in range(40):  # no command for > 0.5 s: the base stops on its own
        b.step(seg, rng)
    assert b.state.v_mps == 0.0
    b.handle_frame(*CODEC.encode(EmergencyStop(True)))
    b.handle_frame(*CODEC.encode(VelocityCommand(0.5, 0.0, 2)))
    for _ in range(10):
        b.step(seg, rng)
    assert b.state.estop and b.state.v_mps == 0.0
    assert b.motor_status() == MotorStatus(stopped=True, estop_latched=True, motors_enabled=True)
    b.press_estop_button(True)
    b.handle_frame(*CODEC.encode(EmergencyStopReset(True)))
    b.step(seg, rng)
    assert b.state.estop  # the button is still pressed: the reset is refused
    b.press_estop_button(False)
    b.handle_frame(*CODEC.encode(EmergencyStopReset(True)))
    b.handle_frame(*CODEC.encode(VelocityCommand(0.5, 0.0, 3)))
    for _ in range(10):
        b.step(seg, rng)
    assert not b.state.estop and b.state.v_mps > 0.0
    b.handle_frame(0x7FF, b"\x00")  # unknown id: counted, not raised
    b.handle_frame(CODEC.frame_id(VelocityCommand), b"\x00")  # wrong DLC
    assert b.drops["unknown_id"] == 1 and b.drops["wrong_dlc"] == 1


def test_battery_drains_and_charges_at_dock() -> None:
    rng = np.random.default_rng(0)
    away = SimulatedBase(CFG, BaseState(t_s=0.0, pose=Pose2D(5.0, 9.75, 0.0), battery_soc=0.5),
                         DOCK)
    home = SimulatedBase(CFG, BaseState(t_s=0.0, pose=DOCK, battery_soc=0.5), DOCK)
    for _ in range(100):
        away.step(np.empty((0, 4)), rng)
        home.step(np.empty((0, 4)), rng)
    assert away.state.battery_soc < 0.5 < home.state.battery_soc
    assert home.state.charging and not away.state.charging
    home.warp(3600.0)
    assert home.state.battery_soc > 0.6 and home.state.t_s > 3600.0
