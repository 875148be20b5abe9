"""The driver node: the SCITOS-G5 base over CAN and a laser: a Hokuyo over SCIP 2.0 (TCP,
or serial with the ``SCIP2.0`` handshake) or a SICK S300's continuous telegrams (serial,
or TCP through a converter).

Publishes ``{ns}/scan`` (LaserScan, REP-117: NaN for no valid echo, +inf beyond
range_max), ``{ns}/odom``, ``{ns}/battery`` and ``{ns}/base/state``; subscribes
``{ns}/cmd_vel``. The decisions (clamping, the 0.5 s watchdog, the e-stop latch,
reconnects, staleness) live in :mod:`drivers.base` and :mod:`drivers.laser`; this node
decodes, calls them, encodes and publishes. Stamps are :meth:`Node.now`: the robot's
clock, or ``{ns}/clock`` with ``use_sim_time``.

A latched e-stop is released by an ``EStopReset`` frame on the bus (from an operator
panel or any other host) once the base reports itself clear.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import can
import numpy as np

from drivers import ports
from drivers.base import BaseDriverCore, BaseLimits, OdometrySample
from drivers.laser import (
    LaserReader,
    LaserScanData,
    LaserSession,
    ScipSession,
    Transport,
    open_serial_link,
)
from drivers.s300_reader import S300Session
from drivers.scitos_can import BatteryStatus, EnableMotors, ScitosCodec, VelocityCommand
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.node import Node


@dataclass(frozen=True)
class CanConfig:
    """The base's CAN bus (see :class:`drivers.ports.CanPortConfig`)."""

    interface: Literal["virtual", "socketcand", "socketcan", "pcan"] = "socketcand"
    channel: str = "vcan0"
    host: str = "127.0.0.1"
    port: int = ports.SOCKETCAND_PORT
    bitrate: int | None = None
    dbc_path: str | None = None
    enable_motors_on_connect: bool = True
    base_timeout_s: float = 1.0
    cmd_period_s: float = 0.05


@dataclass(frozen=True)
class LaserDriverConfig:
    """The laser.

    * ``kind``: ``scip`` (Hokuyo SCIP 2.0: geometry from ``PP``, then ``MD`` streaming) or
      ``s300`` (SICK S300 continuous data output: 541 values over 270 deg, 25 Hz).
    * ``transport``: ``tcp`` (``host``/``port``: a UST-10LX, or an S300 behind a
      serial-to-Ethernet converter) or ``serial`` (``device`` at ``baudrate`` bit/s: a
      URG-04LX on USB, which gets the ``SCIP2.0`` handshake first; an S300 on RS-422,
      e.g. at 500000 as set in SICK's CDS).
    * ``range_max_m``: beyond it ranges are +inf (default: the SCIP sensor's DMAX, 30 m
      for the S300); e.g. 4.0 for a URG-04LX's rated range.
    * ``cluster``: SCIP ``MD`` cluster count (1: every step); unused for the S300.
    * ``stale_periods``: no scan for this many scan periods drops and reopens the link.
    * ``read_timeout_s``: how long one read blocks, s.
    * ``s300_inverted``: the S300 is mounted upside down.
    """

    enabled: bool = True
    kind: Literal["scip", "s300"] = "scip"
    transport: Literal["tcp", "serial"] = "tcp"
    host: str = "127.0.0.1"
    port: int = ports.HOKUYO_TCP_PORT
    device: str = "/dev/ttyACM0"
    baudrate: int = 115200
    range_max_m: float | None = None
    cluster: int = 1
    stale_periods: float = 3.0
    read_timeout_s: float = 0.02
    s300_inverted: bool = False

    def __post_init__(self) -> None:
        if self.transport == "serial" and not self.device:
            raise ValueError("laser.device is required with transport 'serial'")
        if self.baudrate <= 0:
            raise ValueError("laser.baudrate must be positive")
        if not 1 <= self.cluster <= 99:
            raise ValueError("laser.cluster must be within 1..99")
        if not self.stale_periods > 0 or not self.read_timeout_s > 0:
            raise ValueError("laser.stale_periods and laser.read_timeout_s must be positive")
        if self.range_max_m is not None and not self.range_max_m > 0:
            raise ValueError("laser.range_max_m must be positive")


@dataclass(frozen=True)
class DriverConfig:
    """Settings of the driver node (``nodes.driver`` in a stack config)."""

    can: CanConfig = field(default_factory=CanConfig)
    laser: LaserDriverConfig = field(default_factory=LaserDriverConfig)
    limits: BaseLimits = field(default_factory=BaseLimits)
    watchdog_timeout_s: float = 0.5
    reconnect_initial_s: float = 0.1
    reconnect_max_s: float = 2.0
    state_period_s: float = 0.5
    battery_design_capacity_ah: float = math.nan
    odom_frame_id: str = "odom"
    base_frame_id: str = "base_link"
    laser_frame_id: str = "laser"

    def __post_init__(self) -> None:
        if not self.watchdog_timeout_s > 0:
            raise ValueError("watchdog_timeout_s must be positive")
        if not 0 < self.reconnect_initial_s <= self.reconnect_max_s:
            raise ValueError("need 0 < reconnect_initial_s <= reconnect_max_s")


def _diag(values: tuple[float, ...]) -> np.ndarray:
    cov = np.zeros(36, dtype=np.float64)
    for i, v in enumerate(values):
        cov[i * 7] = v
    return cov


_POSE_COV = _diag((1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-3))
_TWIST_COV = _diag((1e-3, 1e6, 1e6, 1e6, 1e6, 1e-3))


#: python-can's socketcand client warns whenever a TCP read ends inside a frame, which
#: is normal for a stream; keep its real errors only.
SOCKETCAND_LOGGER = "can.interfaces.socketcand.socketcand"


class DriverNode(Node):
    def __init__(self, stack: StackConfig, cfg: DriverConfig, name: str = "driver") -> None:
        logging.getLogger(SOCKETCAND_LOGGER).setLevel(logging.ERROR)
        super().__init__(name, stack)
        self.cfg = cfg
        self.codec = ScitosCodec(cfg.can.dbc_path)
        self.core = BaseDriverCore(cfg.limits, cfg.watchdog_timeout_s, cfg.can.cmd_period_s,
                                   cfg.can.base_timeout_s)
        self._core_lock = threading.Lock()
        self._wake = threading.Event()
        self.scan_pub = self.publisher(keys.SCAN)
        self.odom_pub = self.publisher(keys.ODOM)
        self.battery_pub = self.publisher(keys.BATTERY, latched=True)
        self.state_pub = self.publisher(keys.BASE_STATE, latched=True)
        self.can_connects = 0
        self.subscribe(keys.CMD_VEL, self.on_cmd_vel)
        self.spawn(self.can_loop, "can")
        self.every(cfg.state_period_s, self.publish_state, "state")
        self.laser: LaserReader | None = None
        if cfg.laser.enabled:
            self.laser = LaserReader(
                self._open_laser,
                self.publish_scan,
                session=self._laser_session(),
                backoff=ports.Backoff(cfg.reconnect_initial_s, cfg.reconnect_max_s),
                stale_periods=cfg.laser.stale_periods,
                on_stale=lambda: self.drops.drop("laser_stale", "no scan within the limit"),
                on_drop=self._on_laser_drop,
                sleep=self._stop.wait,
            )
            self.spawn(self.laser.run, "laser")

    # ------------------------------------------------------------------ inputs
    def on_cmd_vel(self, msg: Any) -> None:
        with self._core_lock:
            ok = self.core.on_cmd_vel(float(msg.linear.x), float(msg.angular.z), self.now(),
                                      time.monotonic())
        if ok is None:
            self.drops.drop("bad_cmd_vel", "non-finite velocity")
        self._wake.set()

    # ------------------------------------------------------------------ CAN
    def _open_bus(self) -> can.BusABC:
        c = self.cfg.can
        if c.interface == "socketcand":
            # python-can's socketcand client retries a refused connect for 10 s without
            # pause; probe first so our own back-off paces the attempts.
            socket.create_connection((c.host, c.port), timeout=0.5).close()
        return ports.open_can_bus(ports.CanPortConfig(
            interface=c.interface, channel=c.channel, host=c.host, port=c.port,
            bitrate=c.bitrate))

    def can_loop(self) -> None:
        backoff = ports.Backoff(self.cfg.reconnect_initial_s, self.cfg.reconnect_max_s)
        while not self.stopping:
            try:
                bus = self._open_bus()
            except (OSError, can.CanError, TimeoutError) as exc:
                delay = backoff.next_delay()
                self.log.debug("CAN connect failed (%s); retrying in %.2f s", exc, delay)
                self._stop.wait(delay)
                continue
            self.can_connects += 1
            self.log.info("CAN bus open (%s %s)", self.cfg.can.interface, self.cfg.can.channel)
            try:
                if self._serve_bus(bus):
                    backoff.reset()
            except (OSError, can.CanError) as exc:
                self.log.warning("CAN bus failed: %s", exc)
            finally:
                try:
                    bus.shutdown()
                except Exception:
                    pass
            if not self.stopping:
                self._stop.wait(backoff.next_delay())

    def _send(self, bus: can.BusABC, frame: tuple[int, bytes]) -> None:
        bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))

    def _serve_bus(self, bus: can.BusABC) -> bool:
        """Run one connection; returns whether odometry ever arrived on it."""
        with self._core_lock:
            self.core.forget_base()
        if self.cfg.can.enable_motors_on_connect:
            self._send(bus, self.codec.encode(EnableMotors(True)))
        opened = time.monotonic()
        got_odom = False
        while not self.stopping:
            msg = bus.recv(timeout=0.01)
            mono = time.monotonic()
            if msg is not None and not msg.is_error_frame:
                decoded = self.codec.decode_or_drop(msg.arbitration_id, bytes(msg.data))
                if decoded is None:
                    self.drops.drop("can_frame", f"id {msg.arbitration_id:#x}")
                else:
                    with self._core_lock:
                        out = self.core.on_frame(decoded, mono)
                    for sample in out.odometry:
                        got_odom = True
                        self.publish_odom(sample)
                    if out.battery is not None:
                        self.publish_battery(out.battery)
                    if out.status_changed:
                        self.publish_state()
            force = self._wake.is_set()
            self._wake.clear()
            with self._core_lock:
                cmd = self.core.velocity_to_send(self.now(), force=force, wall_s=mono)
                seq = self.core.seq
                alive = self.core.base_alive(mono)
            if cmd is not None:
                self._send(bus, self.codec.encode(VelocityCommand(
                    round(cmd[0], 3), round(cmd[1], 3), seq)))
            if not alive and mono - opened > self.cfg.can.base_timeout_s:
                self.log.warning("no odometry for %.1f s; reconnecting", self.cfg.can.base_timeout_s)
                return got_odom
        return got_odom

    # ------------------------------------------------------------------ outputs
    def publish_odom(self, s: OdometrySample) -> None:
        t = self.now()
        m = messages
        pwc = m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(s.x_m, s.y_m, s.yaw_rad), covariance=_POSE_COV)
        vec = m.msg_class("geometry_msgs/msg/Vector3")
        twist = m.msg_class("geometry_msgs/msg/Twist")(
            linear=vec(x=s.v_mps, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=s.w_radps))
        twc = m.msg_class("geometry_msgs/msg/TwistWithCovariance")(twist=twist,
                                                                   covariance=_TWIST_COV)
        self.odom_pub.put(m.msg_class("nav_msgs/msg/Odometry")(
            header=m.header(t, self.cfg.odom_frame_id), child_frame_id=self.cfg.base_frame_id,
            pose=pwc, twist=twc))

    def publish_battery(self, b: BatteryStatus) -> None:
        cls = messages.msg_class("sensor_msgs/msg/BatteryState")
        if b.charging:
            status = cls.POWER_SUPPLY_STATUS_CHARGING
        elif b.percent >= 100 and self.core.status.docked:
            status = cls.POWER_SUPPLY_STATUS_FULL
        else:
            status = cls.POWER_SUPPLY_STATUS_DISCHARGING
        nan = math.nan
        self.battery_pub.put(cls(
            header=messages.header(self.now(), self.cfg.base_frame_id),
            voltage=b.voltage, temperature=nan, current=b.current, charge=nan, capacity=nan,
            design_capacity=self.cfg.battery_design_capacity_ah, percentage=b.percent / 100.0,
            power_supply_status=status, power_supply_health=cls.POWER_SUPPLY_HEALTH_UNKNOWN,
            power_supply_technology=cls.POWER_SUPPLY_TECHNOLOGY_UNKNOWN, present=True,
            cell_voltage=np.zeros(0, np.float32), cell_temperature=np.zeros(0, np.float32),
            location="base", serial_number=""))

    def publish_state(self) -> None:
        with self._core_lock:
            s = self.core.status
            if self.core.motor is None:
                return
        cls = messages.msg_class(messages.own_type("BaseState"))
        self.state_pub.put(cls(
            header=messages.header(self.now(), self.cfg.base_frame_id),
            motors_enabled=s.motors_enabled, estop_button=s.estop_button,
            estop_latched=s.estop_latched, bumper=s.bumper, free_run=s.free_run,
            stall=s.stall, bus_error=s.bus_error, charging=s.charging, docked=s.docked,
            motor_status_bits=s.motor_status_bits))

    def _laser_session(self) -> LaserSession:
        c = self.cfg.laser
        if c.kind == "s300":
            return S300Session(c.range_max_m, inverted=c.s300_inverted)
        # Over serial the sensor is a URG-04LX, which may still be in SCIP 1.1.
        return ScipSession(c.range_max_m, c.cluster, handshake=c.transport == "serial")

    def _on_laser_drop(self, reason: str, n: int) -> None:
        for _ in range(n):
            self.drops.drop(f"laser_{reason}", f"{self.cfg.laser.kind} input")

    def _open_laser(self) -> Transport:
        c = self.cfg.laser
        if c.transport == "serial":
            return open_serial_link(c.device, c.baudrate, timeout_s=c.read_timeout_s)
        sock = ports.open_tcp(c.host, c.port, timeout_s=1.0)
        sock.settimeout(c.read_timeout_s)
        return sock

    def publish_scan(self, d: LaserScanData) -> None:
        cls = messages.msg_class("sensor_msgs/msg/LaserScan")
        self.scan_pub.put(cls(
            header=messages.header(self.now(), self.cfg.laser_frame_id),
            angle_min=d.angle_min_rad, angle_max=d.angle_max_rad,
            angle_increment=d.angle_increment_rad, time_increment=d.time_increment_s,
            scan_time=d.scan_time_s, range_min=d.range_min_m, range_max=d.range_max_m,
            ranges=d.ranges_m.astype(np.float32), intensities=np.zeros(0, np.float32)))

    def close(self) -> None:
        if self.laser is not None:
            self.laser.stop()
        super().close()


def run(stack: StackConfig, name: str = "driver") -> None:
    cfg = stack.node_config(name, DriverConfig)
    DriverNode(stack, cfg, name).spin()
