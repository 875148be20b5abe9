"""The SCITOS-G5 base driver's decisions, pure: no I/O, no clock (time is an argument).

* :func:`clamp_twist` limits a velocity command to the configured limits; a non-finite
  command is refused (None), never passed on.
* :class:`CmdVelWatchdog`: zero velocity when no command has arrived for ``timeout_s``.
* :class:`EStopLatch`: an e-stop reported by the base (button or latched bit) latches
  in the driver too, and only a reset (an ``EStopReset`` frame seen on the bus, ours or
  another host's) *and* a base that reports itself clear releases it.
* :class:`BaseDriverCore` combines them with odometry pairing: frames in, the velocity
  frame to send and the odometry/battery/state to publish out.
* :func:`supply_status`: what the battery reports as (charging, full, discharging).

The connection to the bus around them is :mod:`drivers.base_link`.

Units: m, rad, m/s, rad/s, seconds (whatever clock the caller uses, consistently).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from drivers.scitos_can import (
    BatteryStatus,
    BumperState,
    ChargerStatus,
    EmergencyStopReset,
    MotorStatus,
    OdometryPose,
    OdometryVelocity,
    ScitosMessage,
)

__all__ = [
    "BaseDriverCore",
    "BaseLimits",
    "BaseStatus",
    "CmdVelWatchdog",
    "EStopLatch",
    "FrameOutputs",
    "OdometrySample",
    "clamp_twist",
    "motor_status_bits",
    "supply_status",
]


@dataclass(frozen=True)
class BaseLimits:
    """Velocity limits applied to every ``cmd_vel`` before it reaches the base."""

    max_speed_mps: float = 0.6
    max_reverse_speed_mps: float = 0.3
    max_yaw_rate_radps: float = 1.0

    def __post_init__(self) -> None:
        if not (self.max_speed_mps >= 0 and self.max_reverse_speed_mps >= 0
                and self.max_yaw_rate_radps >= 0):
            raise ValueError("velocity limits must be non-negative")


def clamp_twist(v_mps: float, w_radps: float, limits: BaseLimits) -> tuple[float, float] | None:
    """``(v, w)`` clamped to ``limits``; None when either is NaN or infinite."""
    if not (math.isfinite(v_mps) and math.isfinite(w_radps)):
        return None
    v = min(max(v_mps, -limits.max_reverse_speed_mps), limits.max_speed_mps)
    w = min(max(w_radps, -limits.max_yaw_rate_radps), limits.max_yaw_rate_radps)
    return v, w


class CmdVelWatchdog:
    """Holds the last command for ``timeout_s``, then zero until the next one.

    Time is the stamp clock (sim time with ``use_sim_time``). A clock that jumps
    backwards (sim restart) counts as a timeout: safe, not sorry. With ``wall_s`` given
    to :meth:`command` and :meth:`output`, the command also expires ``timeout_s`` of wall
    (monotonic) time after it arrived, so a sim clock that stops ticking (the clock
    publisher lost, the CAN link to the base still up) cannot hold a command forever.
    """

    def __init__(self, timeout_s: float = 0.5) -> None:
        if timeout_s <= 0:
            raise ValueError("timeout_s must be positive")
        self.timeout_s = timeout_s
        self._cmd: tuple[float, float] = (0.0, 0.0)
        self._t: float | None = None
        self._wall: float | None = None
        self.timeouts = 0
        self._timed_out = True

    def command(self, v_mps: float, w_radps: float, now_s: float,
                wall_s: float | None = None) -> None:
        self._cmd = (v_mps, w_radps)
        self._t = now_s
        self._wall = wall_s
        self._timed_out = False

    def expired(self, now_s: float, wall_s: float | None = None) -> bool:
        t = self._t
        if t is None or now_s - t >= self.timeout_s or now_s < t:
            return True
        w = self._wall
        return w is not None and wall_s is not None and wall_s - w >= self.timeout_s

    def output(self, now_s: float, wall_s: float | None = None) -> tuple[float, float]:
        """The velocity to command at ``now_s``."""
        if self.expired(now_s, wall_s):
            if not self._timed_out:
                self._timed_out = True
                self.timeouts += 1
            return (0.0, 0.0)
        return self._cmd


class EStopLatch:
    """The driver's own e-stop latch over the base's reports."""

    def __init__(self) -> None:
        self.latched = False
        self._reset_requested = False
        self.engagements = 0

    def update(self, status: MotorStatus) -> bool:
        """Feed a motor-status frame; returns whether the e-stop is latched."""
        active = status.estop_button or status.estop_latched
        if active:
            if not self.latched:
                self.engagements += 1
            self.latched = True
            # A reset sent while the base still reports the stop counts once the base
            # agrees: the next clear status releases the latch.
        elif self.latched and self._reset_requested:
            self.latched = False
            self._reset_requested = False
        return self.latched

    def request_reset(self) -> None:
        """An ``EStopReset`` was sent or seen on the bus."""
        if self.latched:
            self._reset_requested = True


@dataclass(frozen=True)
class OdometrySample:
    """One odometry cycle: pose in the odom frame and body velocity."""

    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float
    w_radps: float
    seq: int


@dataclass(frozen=True)
class BaseStatus:
    """What ``{ns}/base/state`` reports."""

    motors_enabled: bool = False
    estop_button: bool = False
    estop_latched: bool = False
    bumper: bool = False
    free_run: bool = False
    stall: bool = False
    bus_error: bool = False
    charging: bool = False
    docked: bool = False
    motor_status_bits: int = 0


def motor_status_bits(s: MotorStatus) -> int:
    """The raw bit field, in the DBC's bit order."""
    bits = (s.normal, s.stopped, s.free_run, s.estop_button, s.bumper, s.bus_error, s.stall,
            s.estop_latched, s.motors_enabled)
    return sum(1 << i for i, b in enumerate(bits) if b)


@dataclass
class FrameOutputs:
    """What one frame from the bus gives to publish."""

    odometry: list[OdometrySample] = field(default_factory=list)
    battery: BatteryStatus | None = None
    status_changed: bool = False


SupplyStatus = Literal["charging", "full", "discharging"]


def supply_status(battery: BatteryStatus, docked: bool) -> SupplyStatus:
    """The battery's state as ``sensor_msgs/BatteryState`` reports it: full only when it
    reads 100 % on the dock and is not charging."""
    if battery.charging:
        return "charging"
    if battery.percent >= 100 and docked:
        return "full"
    return "discharging"


class BaseDriverCore:
    """The base driver's state: feed it decoded frames and commands, ask it what to send.

    Args:
        limits: clamp for ``cmd_vel``.
        watchdog_timeout_s: zero velocity after this long without ``cmd_vel``.
        cmd_period_s: resend the velocity command at most this often (the base has its
            own 0.5 s timeout, so the driver keeps the command alive).
        base_timeout_s: the base counts as lost after this long without odometry.
        bumper_reset_after_s: a bump cuts the motors until a reset; after the base has
            reported its bumper this long (and the e-stop button is not pressed) the
            driver sends the reset itself, again every such period while it stays
            (0: never; a person resets). A robot left alone for months cannot wait for
            a person after every touch of a door leaf or its charger, and it backs away
            under the planner's recoveries once the motors are on again. The clock is
            the one frames are fed with.
    """

    def __init__(
        self,
        limits: BaseLimits,
        watchdog_timeout_s: float = 0.5,
        cmd_period_s: float = 0.05,
        base_timeout_s: float = 1.0,
        bumper_reset_after_s: float = 0.0,
    ) -> None:
        if not (math.isfinite(bumper_reset_after_s) and bumper_reset_after_s >= 0):
            raise ValueError("bumper_reset_after_s must be finite and >= 0")
        self.bumper_reset_after_s = bumper_reset_after_s
        self._bumper_since: float | None = None
        self.bumper_resets = 0
        self.limits = limits
        self.watchdog = CmdVelWatchdog(watchdog_timeout_s)
        self.estop = EStopLatch()
        self.cmd_period_s = cmd_period_s
        self.base_timeout_s = base_timeout_s
        self._pose: OdometryPose | None = None
        self._last_odom_t: float | None = None
        self._last_sent_t: float | None = None
        self._last_sent: tuple[float, float] | None = None
        self.status = BaseStatus()
        self.refused_commands = 0
        self.seq = 0
        self.motor: MotorStatus | None = None
        self.charger: ChargerStatus | None = None

    # ------------------------------------------------------------ inputs
    def on_cmd_vel(
        self, v_mps: float, w_radps: float, now_s: float, wall_s: float | None = None
    ) -> tuple[float, float] | None:
        """A ``cmd_vel``: clamped and fed to the watchdog; None if refused (non-finite)."""
        c = clamp_twist(v_mps, w_radps, self.limits)
        if c is None:
            self.refused_commands += 1
            return None
        self.watchdog.command(c[0], c[1], now_s, wall_s)
        return c

    def on_frame(self, msg: ScitosMessage, now_s: float) -> FrameOutputs:
        """A decoded frame from the bus; returns what there is to publish."""
        out = FrameOutputs()
        if isinstance(msg, OdometryPose):
            self._pose = msg
        elif isinstance(msg, OdometryVelocity):
            self._last_odom_t = now_s
            if self._pose is not None:
                p = self._pose
                out.odometry.append(OdometrySample(p.x, p.y, p.phi, msg.v, msg.omega, msg.seq))
        elif isinstance(msg, MotorStatus):
            self.motor = msg
            self.estop.update(msg)
            if msg.bumper and not msg.estop_button:
                if self._bumper_since is None:
                    self._bumper_since = now_s
            else:
                self._bumper_since = None
            out.status_changed = self._set_status(msg, self.charger)
        elif isinstance(msg, ChargerStatus):
            self.charger = msg
            if self.motor is not None:
                out.status_changed = self._set_status(self.motor, msg)
        elif isinstance(msg, BatteryStatus):
            out.battery = msg
        elif isinstance(msg, BumperState):
            pass  # the motor status carries the bumper bit the state reports
        elif isinstance(msg, EmergencyStopReset) and msg.reset:
            self.estop.request_reset()
        return out

    @property
    def reported_status(self) -> BaseStatus | None:
        """The state to report, or None before the base's first motor status."""
        return None if self.motor is None else self.status

    def request_estop_reset(self) -> None:
        self.estop.request_reset()

    def bumper_reset_due(self, now_s: float) -> bool:
        """Whether to send the base a reset now for a bump (see ``bumper_reset_after_s``);
        counts it, and the next is due a period later."""
        since = self._bumper_since
        after = self.bumper_reset_after_s
        if after <= 0 or since is None or now_s - since < after:
            return False
        self._bumper_since = now_s
        self.bumper_resets += 1
        return True

    def _set_status(self, m: MotorStatus, ch: ChargerStatus | None) -> bool:
        new = BaseStatus(
            motors_enabled=m.motors_enabled,
            estop_button=m.estop_button,
            estop_latched=self.estop.latched,
            bumper=m.bumper,
            free_run=m.free_run,
            stall=m.stall,
            bus_error=m.bus_error,
            charging=bool(ch and ch.charging),
            docked=bool(ch and ch.connected),
            motor_status_bits=motor_status_bits(m),
        )
        changed = new != self.status
        self.status = new
        return changed

    # ------------------------------------------------------------ outputs
    def velocity(self, now_s: float, wall_s: float | None = None) -> tuple[float, float]:
        """The velocity the base should get now: zero when latched or timed out."""
        if self.estop.latched:
            return (0.0, 0.0)
        return self.watchdog.output(now_s, wall_s)

    def velocity_to_send(
        self, now_s: float, force: bool = False, wall_s: float | None = None
    ) -> tuple[float, float] | None:
        """The command to send at ``now_s``, or None if it is not due yet.

        Due when it changed, when ``cmd_period_s`` passed since the last send, or
        ``force``. The caller sends it with the rolling :attr:`seq`.
        """
        cmd = self.velocity(now_s, wall_s)
        last = self._last_sent_t
        due = (force or last is None or cmd != self._last_sent or now_s - last >= self.cmd_period_s
               or now_s < last)
        if not due:
            return None
        self._last_sent_t = now_s
        self._last_sent = cmd
        self.seq = (self.seq + 1) & 0xFF
        return cmd

    def base_alive(self, now_s: float) -> bool:
        t = self._last_odom_t
        return t is not None and 0.0 <= now_s - t <= self.base_timeout_s

    def forget_base(self) -> None:
        """After a reconnect: odometry pairing and send pacing start over."""
        self._pose = None
        self._last_odom_t = None
        self._last_sent_t = None
