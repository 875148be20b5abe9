"""The SCITOS-G5 base controller, emulated: host CAN frames in, physics, status frames out.

:class:`SimulatedBase` decodes host commands with the DBC codec (velocity, e-stop and
reset, enable motors), applies them to the physics of :mod:`drivers.sim.physics` and
emits status frames: odometry pose and velocity every physics step (20 ms, 50 Hz), motor
status and bumper at 10 Hz and on change, battery and charger at 1 Hz and on change. It
stops the motors itself when no velocity command came for ``cmd_timeout_s`` (the DBC's
contract), and its e-stop latches until a reset. No sockets: the socketcand server of
:mod:`drivers.sim.transports` carries the frames.

Time: sim time in Unix seconds, advanced by :meth:`SimulatedBase.step`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.scitos_can import (
    BatteryStatus,
    BumperState,
    CanEncodeError,
    ChargerStatus,
    EmergencyStop,
    EmergencyStopReset,
    EnableMotors,
    MotorStatus,
    ScitosCodec,
    VelocityCommand,
)
from drivers.sim.physics import (
    BaseConfig,
    BaseState,
    at_dock,
    battery_current_a,
    battery_voltage_v,
    reset_stop,
    step,
    warp,
)
from drivers.sim.raycast import Pose2D

__all__ = ["SimulatedBase"]


class SimulatedBase:
    """The SCITOS-G5 base controller: host commands in, physics, status frames out.

    Thread-safe: :meth:`handle_frame` runs on the socketcand threads, :meth:`step` on the
    simulation thread. ``drops`` counts frames the codec refused, by reason.
    """

    def __init__(
        self,
        cfg: BaseConfig,
        state: BaseState,
        dock: Pose2D | None,
        codec: ScitosCodec | None = None,
        cmd_timeout_s: float = 0.5,
        status_period_steps: int = 5,
        battery_period_steps: int = 50,
    ) -> None:
        self.cfg = cfg
        self.state = state
        self.dock = dock
        self.codec = codec or ScitosCodec()
        self.cmd_timeout_s = cmd_timeout_s
        self.status_period_steps = status_period_steps
        self.battery_period_steps = battery_period_steps
        self.estop_button = False
        self.cmd: tuple[float, float] = (0.0, 0.0)
        self.last_cmd_t: float | None = None
        self._inbox: list[Any] = []
        self._lock = threading.Lock()
        self._n = 0
        self._seq = 0
        self._last_status: MotorStatus | None = None
        self._last_bumper: BumperState | None = None
        self._last_charger: ChargerStatus | None = None
        self.commands = 0

    @property
    def drops(self) -> dict[str, int]:
        return self.codec.drops

    def handle_frame(self, can_id: int, data: bytes) -> None:
        msg = self.codec.decode_or_drop(can_id, data)
        if msg is None:
            return
        if isinstance(msg, VelocityCommand | EmergencyStop | EmergencyStopReset | EnableMotors):
            with self._lock:
                self._inbox.append(msg)
        # Status frames of another base on the bus are not ours to act on.

    def press_estop_button(self, pressed: bool) -> None:
        """The red button on the robot (for tests and the sim's fault injection)."""
        with self._lock:
            self.estop_button = pressed

    def _apply(self, msg: Any) -> None:
        s = self.state
        if isinstance(msg, VelocityCommand):
            self.cmd = (msg.v, msg.omega)
            self.last_cmd_t = s.t_s
            self.commands += 1
        elif isinstance(msg, EmergencyStop) and msg.engage:
            self.state = replace(s, estop=True)
        elif isinstance(msg, EmergencyStopReset) and msg.reset:
            if not self.estop_button:
                self.state = reset_stop(s)
        elif isinstance(msg, EnableMotors):
            self.state = replace(s, motors_enabled=msg.enable)

    def motor_status(self) -> MotorStatus:
        s = self.state
        stopped = s.estop or s.bumper or self.estop_button
        return MotorStatus(
            normal=s.motors_enabled and not stopped,
            stopped=s.motors_enabled and stopped,
            free_run=not s.motors_enabled,
            estop_button=self.estop_button,
            bumper=s.bumper,
            estop_latched=s.estop,
            motors_enabled=s.motors_enabled,
        )

    def step(self, segments: npt.ArrayLike, rng: np.random.Generator) -> list[tuple[int, bytes]]:
        """One physics step of ``cfg.drive.step_s``; returns the frames of this cycle."""
        with self._lock:
            inbox, self._inbox = self._inbox, []
            button = self.estop_button
        for msg in inbox:
            self._apply(msg)
        if button and not self.state.estop:
            self.state = replace(self.state, estop=True)  # the button latches the e-stop
        s = self.state
        cmd = self.cmd
        if self.last_cmd_t is None or s.t_s - self.last_cmd_t > self.cmd_timeout_s:
            cmd = (0.0, 0.0)
        self.state = step(s, cmd, segments, self.cfg, rng, self.dock)
        return self.frames()

    def warp(self, duration_s: float) -> None:
        """Jump ahead with the robot standing still (see :func:`physics.warp`)."""
        self.state = warp(self.state, duration_s, self.cfg, self.dock)
        self.cmd = (0.0, 0.0)
        self.last_cmd_t = None

    def frames(self) -> list[tuple[int, bytes]]:
        s = self.state
        c = self.codec
        out: list[tuple[int, bytes]] = []

        def put(fn: Callable[..., tuple[int, bytes]], *args: Any) -> None:
            try:
                out.append(fn(*args))
            except CanEncodeError:
                pass  # a value beyond the DBC's range is not sent, as a real base would clip

        self._seq = (self._seq + 1) & 0xFF
        put(c.encode_odometry_pose, s.odom.x_m, s.odom.y_m, s.odom.yaw_rad)
        put(c.encode_odometry_velocity, s.odom_v_mps, s.odom_w_radps, self._seq)
        periodic = self._n % self.status_period_steps == 0
        status = self.motor_status()
        if periodic or status != self._last_status:
            put(c.encode_motor_status, status)
            self._last_status = status
        bumper = BumperState(pressed=s.bumper, front=s.bumper and s.v_mps >= 0.0,
                             rear=s.bumper and s.v_mps < 0.0)
        if periodic or bumper != self._last_bumper:
            put(c.encode_bumper, bumper)
            self._last_bumper = bumper
        contact = at_dock(s.pose, self.dock, self.cfg.battery)
        charger = ChargerStatus(connected=contact, charging=s.charging,
                                full=contact and s.battery_soc >= 1.0)
        slow = self._n % self.battery_period_steps == 0
        if slow or charger != self._last_charger:
            put(c.encode_charger, charger)
            self._last_charger = charger
        if slow:
            b = self.cfg.battery
            put(c.encode, BatteryStatus(
                voltage=round(battery_voltage_v(s.battery_soc, b), 2),
                current=round(float(np.clip(battery_current_a(s, b), -150.0, 150.0)), 2),
                percent=int(round(100.0 * s.battery_soc)),
                charging=s.charging,
            ))
        self._n += 1
        return out
