"""The base's CAN link: connect, exchange frames with :class:`~drivers.base.BaseDriverCore`,
reconnect.

* :class:`BaseBusSession` is one connection's decisions, pure: what to send on
  connecting (``EnableMotors``), what a received frame gives to publish (or that it was
  dropped), which velocity frame is due, and when the base counts as lost (no odometry
  for ``base_timeout_s`` after connecting), which ends the connection.
* :class:`BaseLink` runs sessions over a bus from an injected ``open_bus``
  (:func:`open_bus` in the node, a virtual bus in tests), reconnecting with :class:`drivers.ports.Backoff`;
  the back-off resets only after a connection on which odometry arrived. Its clocks and
  sleep are injected, so it runs without Zenoh or a real bus.

Time: ``now_s`` is the stamp clock (sim time under ``use_sim_time``) that the watchdog
runs on; ``wall_s`` is monotonic seconds, for the link's own timeouts.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import can

from drivers import ports
from drivers.base import BaseDriverCore, BaseStatus, FrameOutputs, OdometrySample
from drivers.ports import Backoff
from drivers.scitos_can import (
    BatteryStatus,
    EmergencyStopReset,
    EnableMotors,
    ScitosCodec,
    VelocityCommand,
)

__all__ = ["BaseBusSession", "BaseLink", "BusPoll", "CanConfig", "Frame", "open_bus"]

log = logging.getLogger("fremen_nav.driver.can")

Frame = tuple[int, bytes]


@dataclass(frozen=True)
class CanConfig:
    """The base's CAN bus (``nodes.driver.can`` in a stack config; the interfaces as in
    :class:`drivers.ports.CanPortConfig`), and how the link treats the base."""

    interface: Literal["virtual", "socketcand", "socketcan", "pcan"] = "socketcand"
    channel: str = "vcan0"
    host: str = "127.0.0.1"
    port: int = ports.SOCKETCAND_PORT
    bitrate: int | None = None
    dbc_path: str | None = None
    enable_motors_on_connect: bool = True
    base_timeout_s: float = 1.0
    cmd_period_s: float = 0.05
    #: ``frame``: odometry is stamped with its CAN frame's timestamp (socketcan's kernel
    #: receive time on the robot, the simulator's clock through socketcand); ``receipt``:
    #: with the robot's clock when it is decoded.
    stamp: Literal["frame", "receipt"] = "frame"


def open_bus(cfg: CanConfig) -> can.BusABC:
    """Open the configured bus (raises ``OSError``, ``can.CanError`` or ``TimeoutError``)."""
    if cfg.interface == "socketcand":
        # python-can's socketcand client retries a refused connect for 10 s without
        # pause; probe first so the link's own back-off paces the attempts.
        socket.create_connection((cfg.host, cfg.port), timeout=0.5).close()
    return ports.open_can_bus(ports.CanPortConfig(
        interface=cfg.interface, channel=cfg.channel, host=cfg.host, port=cfg.port,
        bitrate=cfg.bitrate))


@dataclass(frozen=True)
class BusPoll:
    """What is due now: frames to send, and whether to give up on this connection."""

    send: tuple[Frame, ...] = ()
    lost: bool = False


class BaseBusSession:
    """One CAN connection's decisions (pure).

    Args:
        core: the driver's state, shared across connections.
        codec: the DBC codec.
        enable_motors_on_connect: send ``EnableMotors(True)`` when the bus opens.
        base_timeout_s: wall time after connecting without odometry before the base
            counts as lost.
    """

    def __init__(self, core: BaseDriverCore, codec: ScitosCodec, *,
                 enable_motors_on_connect: bool = True, base_timeout_s: float = 1.0) -> None:
        self.core = core
        self.codec = codec
        self.enable_motors_on_connect = enable_motors_on_connect
        self.base_timeout_s = base_timeout_s
        self.opened_wall_s = 0.0
        self.got_odometry = False

    def open(self, wall_s: float) -> list[Frame]:
        """The bus just opened: odometry pairing and send pacing start over; returns the
        frames to send first."""
        self.core.forget_base()
        self.opened_wall_s = wall_s
        self.got_odometry = False
        return [self.codec.encode(EnableMotors(True))] if self.enable_motors_on_connect else []

    def on_frame(self, can_id: int, data: bytes, wall_s: float) -> FrameOutputs | None:
        """A frame from the bus; what it gives to publish, or None when the codec dropped
        it (counted in ``codec.drops``)."""
        msg = self.codec.decode_or_drop(can_id, data)
        if msg is None:
            return None
        out = self.core.on_frame(msg, wall_s)
        if out.odometry:
            self.got_odometry = True
        return out

    def poll(self, now_s: float, wall_s: float, force: bool = False) -> BusPoll:
        """The velocity frame due at ``now_s`` (``force``: a new ``cmd_vel`` came), and
        whether the base is lost."""
        cmd = self.core.velocity_to_send(now_s, force=force, wall_s=wall_s)
        send: tuple[Frame, ...] = ()
        if cmd is not None:
            send = (self.codec.encode(VelocityCommand(round(cmd[0], 3), round(cmd[1], 3),
                                                      self.core.seq)),)
        if self.core.bumper_reset_due(wall_s):
            send = (*send, self.codec.encode(EmergencyStopReset(True)))
        lost = (not self.core.base_alive(wall_s)
                and wall_s - self.opened_wall_s > self.base_timeout_s)
        return BusPoll(send, lost)


class BaseLink:
    """Connect, serve, reconnect. :meth:`run` blocks on a thread of the caller.

    Args:
        core: the driver's state; every access goes through this link's lock.
        codec: the DBC codec.
        open_bus: opens the bus (raises ``OSError``, ``can.CanError`` or
            ``TimeoutError`` on failure).
        now: the stamp clock the watchdog runs on.
        on_odometry, on_battery, on_status: called (on the link's thread) with what to
            publish; ``on_odometry`` also gets the frame's timestamp (s, None when the
            interface gives none); ``on_status`` when the reported state changed.
        on_drop: called with a reason for each frame the codec refused.
        clock: monotonic seconds; sleep: waits, and returns early on :meth:`stop`.
        name: how the log names the bus.
    """

    def __init__(
        self,
        core: BaseDriverCore,
        codec: ScitosCodec,
        open_bus: Callable[[], can.BusABC],
        *,
        now: Callable[[], float],
        on_odometry: Callable[[OdometrySample, float | None], None],
        on_battery: Callable[[BatteryStatus], None],
        on_status: Callable[[], None],
        on_drop: Callable[[str], None],
        enable_motors_on_connect: bool = True,
        base_timeout_s: float = 1.0,
        backoff: Backoff | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], object] | None = None,
        recv_timeout_s: float = 0.01,
        name: str = "CAN bus",
    ) -> None:
        self.core = core
        self.codec = codec
        self._open_bus = open_bus
        self._now = now
        self._on_odometry = on_odometry
        self._on_battery = on_battery
        self._on_status = on_status
        self._on_drop = on_drop
        self.session = BaseBusSession(core, codec, enable_motors_on_connect=enable_motors_on_connect,
                                      base_timeout_s=base_timeout_s)
        self.backoff = backoff or Backoff(0.1, 2.0)
        self._clock = clock
        self._stop = threading.Event()
        self._sleep: Callable[[float], object] = sleep or self._stop.wait
        self._recv_timeout_s = recv_timeout_s
        self._name = name
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self.connects = 0

    # ------------------------------------------------------------ from other threads
    def command(self, v_mps: float, w_radps: float) -> tuple[float, float] | None:
        """A ``cmd_vel``: clamped and due at once; None when refused (non-finite)."""
        with self._lock:
            out = self.core.on_cmd_vel(v_mps, w_radps, self._now(), self._clock())
        self._wake.set()
        return out

    def reported_status(self) -> BaseStatus | None:
        """The base state to report (None before the first motor status)."""
        with self._lock:
            return self.core.reported_status

    def stop(self) -> None:
        self._stop.set()

    # ------------------------------------------------------------ the loop
    def run(self) -> None:
        while not self._stop.is_set():
            try:
                bus = self._open_bus()
            except (OSError, can.CanError, TimeoutError) as exc:
                delay = self.backoff.next_delay()
                log.debug("CAN connect failed (%s); retrying in %.2f s", exc, delay)
                self._sleep(delay)
                continue
            self.connects += 1
            log.info("%s open", self._name)
            try:
                if self._serve(bus):
                    self.backoff.reset()
            except (OSError, can.CanError) as exc:
                log.warning("%s failed: %s", self._name, exc)
            finally:
                try:
                    bus.shutdown()
                except Exception:  # a bus that failed may fail to close too
                    pass
            if not self._stop.is_set():
                self._sleep(self.backoff.next_delay())

    def _send(self, bus: can.BusABC, frames: list[Frame] | tuple[Frame, ...]) -> None:
        for can_id, data in frames:
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def _serve(self, bus: can.BusABC) -> bool:
        """Run one connection; returns whether odometry ever arrived on it."""
        s = self.session
        with self._lock:
            first = s.open(self._clock())
        self._send(bus, first)
        while not self._stop.is_set():
            msg = bus.recv(timeout=self._recv_timeout_s)
            wall = self._clock()
            if msg is not None and not msg.is_error_frame:
                with self._lock:
                    out = s.on_frame(msg.arbitration_id, bytes(msg.data), wall)
                if out is None:
                    self._on_drop(f"id {msg.arbitration_id:#x}")
                else:
                    frame_t = float(msg.timestamp) if msg.timestamp else None
                    for sample in out.odometry:
                        self._on_odometry(sample, frame_t)
                    if out.battery is not None:
                        self._on_battery(out.battery)
                    if out.status_changed:
                        self._on_status()
            force = self._wake.is_set()
            self._wake.clear()
            with self._lock:
                due = s.poll(self._now(), wall, force)
            self._send(bus, due.send)
            if due.lost:
                log.warning("no odometry for %.1f s; reconnecting", s.base_timeout_s)
                break
        return s.got_odometry
