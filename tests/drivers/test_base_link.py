"""The base's CAN link: one connection's decisions with injected time, and the reconnecting
loop on an in-process virtual bus (no Zenoh, no sockets)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from itertools import count

import can
import pytest

from drivers import ports
from drivers.base import BaseDriverCore, BaseLimits, OdometrySample
from drivers.base_link import BaseBusSession, BaseLink
from drivers.scitos_can import (
    BatteryStatus,
    EmergencyStopReset,
    EnableMotors,
    MotorStatus,
    ScitosCodec,
    VelocityCommand,
)
from tests.helpers import wait_until

CODEC = ScitosCodec()
LIMITS = BaseLimits(max_speed_mps=0.6, max_reverse_speed_mps=0.3, max_yaw_rate_radps=1.0)


def session(enable: bool = True) -> BaseBusSession:
    core = BaseDriverCore(LIMITS, watchdog_timeout_s=0.5, cmd_period_s=0.05, base_timeout_s=1.0)
    return BaseBusSession(core, CODEC, enable_motors_on_connect=enable, base_timeout_s=1.0)


def test_opening_enables_the_motors_once_configured() -> None:
    assert session().open(0.0) == [CODEC.encode(EnableMotors(True))]
    assert session(enable=False).open(0.0) == []


def test_frames_give_odometry_and_bad_frames_are_dropped() -> None:
    s = session()
    s.open(10.0)
    assert s.on_frame(0x7FF, b"\x00", 10.0) is None  # no such message in the DBC
    assert s.codec.drops["unknown_id"] >= 1
    out = s.on_frame(*CODEC.encode_odometry_pose(1.0, 2.0, 0.5), 10.01)
    assert out is not None and out.odometry == [] and not s.got_odometry
    out = s.on_frame(*CODEC.encode_odometry_velocity(0.2, 0.1, 3), 10.02)
    assert s.got_odometry and out is not None
    assert out.odometry == [OdometrySample(1.0, 2.0, 0.5, 0.2, 0.1, 3)]
    out = s.on_frame(*CODEC.encode_motor_status(MotorStatus(normal=True, motors_enabled=True)),
                     10.03)
    assert out is not None and out.status_changed


def test_velocity_is_clamped_paced_and_zero_after_the_watchdog() -> None:
    s = session()
    s.open(0.0)
    s.core.on_cmd_vel(2.0, 0.0, now_s=100.0, wall_s=0.0)
    (frame,) = s.poll(100.0, 0.0, force=True).send
    assert CODEC.decode(*frame) == VelocityCommand(0.6, 0.0, 1)
    assert s.poll(100.01, 0.01).send == ()  # within cmd_period_s and unchanged
    (again,) = s.poll(100.06, 0.06).send  # kept alive for the base's own timeout
    assert CODEC.decode(*again) == VelocityCommand(0.6, 0.0, 2)
    (stop,) = s.poll(100.6, 0.6).send  # no cmd_vel for 0.5 s
    assert CODEC.decode(*stop) == VelocityCommand(0.0, 0.0, 3)


def _resets(frames: tuple[tuple[int, bytes], ...]) -> int:
    return sum(isinstance(CODEC.decode(*f), EmergencyStopReset) for f in frames)


def test_a_bump_is_reset_by_the_driver_after_its_hold_and_again_while_it_stays() -> None:
    core = BaseDriverCore(LIMITS, bumper_reset_after_s=5.0)
    s = BaseBusSession(core, CODEC)
    s.open(0.0)
    bumped = CODEC.encode_motor_status(MotorStatus(normal=False, motors_enabled=False, bumper=True))
    clear = CODEC.encode_motor_status(MotorStatus(normal=True, motors_enabled=True))
    s.on_frame(*bumped, 10.0)
    assert _resets(s.poll(0.0, 14.9).send) == 0
    assert _resets(s.poll(0.0, 15.0).send) == 1
    assert _resets(s.poll(0.0, 15.1).send) == 0
    s.on_frame(*bumped, 16.0)  # still pressed against the door leaf
    assert _resets(s.poll(0.0, 20.0).send) == 1 and core.bumper_resets == 2
    s.on_frame(*clear, 20.5)
    assert _resets(s.poll(0.0, 40.0).send) == 0


def test_a_bump_waits_for_a_person_by_default_and_so_does_the_estop_button() -> None:
    s = session()
    s.open(0.0)
    s.on_frame(*CODEC.encode_motor_status(MotorStatus(motors_enabled=False, bumper=True)), 1.0)
    assert _resets(s.poll(0.0, 1e6).send) == 0
    core = BaseDriverCore(LIMITS, bumper_reset_after_s=5.0)
    b = BaseBusSession(core, CODEC)
    b.open(0.0)
    b.on_frame(*CODEC.encode_motor_status(MotorStatus(motors_enabled=False, bumper=True,
                                                      estop_button=True)), 1.0)
    assert _resets(b.poll(0.0, 1e6).send) == 0
    with pytest.raises(ValueError, match="bumper_reset_after_s"):
        BaseDriverCore(LIMITS, bumper_reset_after_s=-1.0)


def test_the_base_is_lost_without_odometry_after_the_timeout() -> None:
    s = session()
    s.open(50.0)
    assert not s.poll(0.0, 50.9).lost  # connecting: its grace
    assert s.poll(0.0, 51.1).lost
    s.open(60.0)
    s.on_frame(*CODEC.encode_odometry_velocity(0.0, 0.0, 1), 60.5)
    assert not s.poll(0.0, 61.4).lost and s.poll(0.0, 61.6).lost


# ----------------------------------------------------------- the loop


class Base:
    """The other end of a virtual bus: records what the driver sends, sends status."""

    def __init__(self, channel: str) -> None:
        self.bus = ports.open_can_bus(ports.CanPortConfig("virtual", channel))
        self.got: list[object] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.01)
            if msg is not None:
                self.got.append(CODEC.decode(msg.arbitration_id, bytes(msg.data)))

    def send(self, frame: tuple[int, bytes]) -> None:
        self.bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


_channels = count()


@pytest.fixture
def channel() -> str:
    return f"base-link-{next(_channels)}"


@pytest.fixture
def base(channel: str) -> Iterator[Base]:
    b = Base(channel)
    yield b
    b.close()


def test_link_serves_the_bus_and_reconnects_when_the_base_goes_silent(
    channel: str, base: Base
) -> None:
    odom: list[OdometrySample] = []
    battery: list[BatteryStatus] = []
    status: list[int] = []
    drops: list[str] = []
    core = BaseDriverCore(LIMITS, base_timeout_s=0.2)
    link = BaseLink(
        core, CODEC, lambda: ports.open_can_bus(ports.CanPortConfig("virtual", channel)),
        now=lambda: 0.0, on_odometry=lambda s, t: odom.append(s), on_battery=battery.append,
        on_status=lambda: status.append(1), on_drop=drops.append, base_timeout_s=0.2,
        backoff=ports.Backoff(0.01, 0.02))
    t = threading.Thread(target=link.run, daemon=True)
    t.start()
    try:
        wait_until(lambda: EnableMotors(True) in base.got, what="EnableMotors")
        base.send(CODEC.encode_odometry_pose(1.0, 2.0, 0.0))
        base.send(CODEC.encode_odometry_velocity(0.0, 0.0, 1))
        base.send(CODEC.encode_motor_status(MotorStatus(normal=True, motors_enabled=True)))
        base.send(CODEC.encode(BatteryStatus(26.0, -2.0, 80, False)))
        base.send((0x7FF, b"\x00"))
        wait_until(lambda: odom and battery and status and drops, what="outputs")
        assert odom[0].x_m == 1.0 and battery[0].percent == 80 and "0x7ff" in drops[0]
        assert link.reported_status() is not None
        assert link.command(5.0, 0.0) == (0.6, 0.0)
        assert link.command(float("nan"), 0.0) is None
        wait_until(lambda: any(isinstance(m, VelocityCommand) and m.v == 0.6
                               for m in base.got), what="the clamped command")
        # No more odometry: after 0.2 s the link gives up on this connection and reopens.
        wait_until(lambda: link.connects >= 2, what="a reconnect")
    finally:
        link.stop()
        t.join(2.0)
    assert not t.is_alive()


def test_link_backs_off_while_the_bus_cannot_be_opened() -> None:
    delays: list[float] = []
    link: BaseLink

    def refuse() -> can.BusABC:
        raise OSError("no bus")

    def sleep(d: float) -> None:
        delays.append(d)
        if len(delays) == 4:
            link.stop()

    link = BaseLink(BaseDriverCore(LIMITS), CODEC, refuse, now=lambda: 0.0,
                    on_odometry=lambda s, t: None, on_battery=lambda b: None,
                    on_status=lambda: None, on_drop=lambda d: None,
                    backoff=ports.Backoff(0.1, 0.5), sleep=sleep)
    link.run()
    assert delays == [0.1, 0.2, 0.4, 0.5] and link.connects == 0
