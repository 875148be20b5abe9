"""The driver node: the SCITOS-G5 base over CAN and a laser from the laser registry
(:mod:`drivers.lasers`: a Hokuyo over SCIP 2.0, a SICK S300's telegrams).

Publishes ``{ns}/scan`` (LaserScan, REP-117: NaN for no valid echo, +inf beyond
range_max), ``{ns}/odom``, ``{ns}/battery`` and ``{ns}/base/state``; subscribes
``{ns}/cmd_vel``. The decisions (clamping to the robot description's limits, the 0.5 s
watchdog, the e-stop latch, reconnects, staleness) live in :mod:`drivers.base`,
:mod:`drivers.base_link` and :mod:`drivers.laser`; this node wires them to the keys.

A latched e-stop is released by an ``EStopReset`` frame on the bus (from an operator
panel or any other host) once the base reports itself clear.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers import lasers, ports
from drivers.base import BaseDriverCore, BaseLimits, OdometrySample, supply_status
from drivers.base_link import BaseLink, CanConfig, open_bus
from drivers.laser import LaserReader, LaserScanData
from drivers.lasers import LaserDriverConfig
from drivers.scitos_can import BatteryStatus, ScitosCodec
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.node import Node

__all__ = ["CanConfig", "DriverConfig", "DriverNode", "LaserDriverConfig", "run"]


@dataclass(frozen=True)
class DriverConfig:
    """Settings of the driver node (``nodes.driver`` in a stack config). The velocity
    limits and the laser's frame are the robot description's. ``bumper_reset_after_s``:
    see :class:`drivers.base.BaseDriverCore` (0: a person resets a bump)."""

    can: CanConfig = field(default_factory=CanConfig)
    laser: LaserDriverConfig = field(default_factory=LaserDriverConfig)
    watchdog_timeout_s: float = 0.5
    bumper_reset_after_s: float = 0.0
    reconnect_initial_s: float = 0.1
    reconnect_max_s: float = 2.0
    state_period_s: float = 0.5
    battery_design_capacity_ah: float = math.nan
    odom_frame_id: str = "odom"
    base_frame_id: str = "base_link"

    def __post_init__(self) -> None:
        if not self.watchdog_timeout_s > 0:
            raise ValueError("watchdog_timeout_s must be positive")
        if not 0 < self.reconnect_initial_s <= self.reconnect_max_s:
            raise ValueError("need 0 < reconnect_initial_s <= reconnect_max_s")


def _diag(values: tuple[float, ...]) -> np.ndarray:
    cov = np.zeros(36, dtype=np.float64)
    cov[::7] = values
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
        lim = self.robot.limits
        self.codec = ScitosCodec(cfg.can.dbc_path)
        self.core = BaseDriverCore(
            BaseLimits(lim.max_speed_mps, lim.max_reverse_speed_mps, lim.max_yaw_rate_radps),
            cfg.watchdog_timeout_s, cfg.can.cmd_period_s, cfg.can.base_timeout_s,
            cfg.bumper_reset_after_s)
        self.scan_pub = self.publisher(keys.SCAN)
        self.odom_pub = self.publisher(keys.ODOM)
        self.battery_pub = self.publisher(keys.BATTERY, latched=True)
        self.state_pub = self.publisher(keys.BASE_STATE, latched=True)
        backoff = ports.Backoff(cfg.reconnect_initial_s, cfg.reconnect_max_s)
        self.base = BaseLink(
            self.core, self.codec, lambda: open_bus(cfg.can), now=self.now, on_odometry=self.publish_odom,
            on_battery=self.publish_battery, on_status=self.publish_state,
            on_drop=lambda detail: self.drops.drop("can_frame", detail),
            enable_motors_on_connect=cfg.can.enable_motors_on_connect,
            base_timeout_s=cfg.can.base_timeout_s, backoff=backoff, sleep=self._stop.wait,
            name=f"CAN bus ({cfg.can.interface} {cfg.can.channel})")
        self.subscribe(keys.CMD_VEL, self.on_cmd_vel)
        self.spawn(self.base.run, "can")
        self.every(cfg.state_period_s, self.publish_state, "state")
        self.laser: LaserReader | None = None
        self.laser_clock = lasers.make_clock(cfg.laser)
        if cfg.laser.enabled:
            c = cfg.laser
            self.laser = LaserReader(
                lambda: lasers.open_link(c), self.publish_scan, session=lasers.make_session(c),
                backoff=ports.Backoff(cfg.reconnect_initial_s, cfg.reconnect_max_s),
                stale_periods=c.stale_periods, min_stale_s=c.min_stale_s,
                on_stale=lambda: self.drops.drop("laser_stale", "no scan within the limit"),
                on_drop=self._on_laser_drop, sleep=self._stop.wait)
            self.spawn(self.laser.run, "laser")

    @property
    def can_connects(self) -> int:
        return self.base.connects

    def on_cmd_vel(self, msg: Any) -> None:
        if self.base.command(float(msg.linear.x), float(msg.angular.z)) is None:
            self.drops.drop("bad_cmd_vel", "non-finite velocity")

    def _on_laser_drop(self, reason: str, n: int) -> None:
        for _ in range(n):
            self.drops.drop(f"laser_{reason}", f"{self.cfg.laser.kind} input")

    # ------------------------------------------------------------------ outputs
    def stamp(self) -> float:
        """The stamp of status messages: the node's clock at the time of publishing (the
        robot's clock, or ``{ns}/clock`` with ``use_sim_time``). Scans and odometry carry
        their devices' stamps (:mod:`drivers.timesync`)."""
        return self.now()

    def publish_odom(self, s: OdometrySample, frame_t: float | None = None) -> None:
        t = frame_t if frame_t is not None and self.cfg.can.stamp == "frame" else self.now()
        m = messages
        pwc = m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=m.pose(s.x_m, s.y_m, s.yaw_rad), covariance=_POSE_COV)
        vec = m.msg_class("geometry_msgs/msg/Vector3")
        twist = m.msg_class("geometry_msgs/msg/Twist")(
            linear=vec(x=s.v_mps, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=s.w_radps))
        twc = m.msg_class("geometry_msgs/msg/TwistWithCovariance")(twist=twist,
                                                                   covariance=_TWIST_COV)
        self.odom_pub.put(m.msg_class("nav_msgs/msg/Odometry")(
            header=m.header(t, self.cfg.odom_frame_id),
            child_frame_id=self.cfg.base_frame_id, pose=pwc, twist=twc))

    def publish_scan(self, d: LaserScanData) -> None:
        t = self.laser_clock.stamp(d.device_timestamp_ms / 1000.0, self.now())
        cls = messages.msg_class("sensor_msgs/msg/LaserScan")
        self.scan_pub.put(cls(
            header=messages.header(t, self.robot.laser.frame_id),
            angle_min=d.angle_min_rad, angle_max=d.angle_max_rad,
            angle_increment=d.angle_increment_rad, time_increment=d.time_increment_s,
            scan_time=d.scan_time_s, range_min=d.range_min_m, range_max=d.range_max_m,
            ranges=d.ranges_m.astype(np.float32), intensities=np.zeros(0, np.float32)))

    def publish_battery(self, b: BatteryStatus) -> None:
        cls = messages.msg_class("sensor_msgs/msg/BatteryState")
        status = {"charging": cls.POWER_SUPPLY_STATUS_CHARGING,
                  "full": cls.POWER_SUPPLY_STATUS_FULL,
                  "discharging": cls.POWER_SUPPLY_STATUS_DISCHARGING}[
            supply_status(b, self.core.status.docked)]
        nan = math.nan
        self.battery_pub.put(cls(
            header=messages.header(self.stamp(), self.cfg.base_frame_id),
            voltage=b.voltage, temperature=nan, current=b.current, charge=nan, capacity=nan,
            design_capacity=self.cfg.battery_design_capacity_ah, percentage=b.percent / 100.0,
            power_supply_status=status, power_supply_health=cls.POWER_SUPPLY_HEALTH_UNKNOWN,
            power_supply_technology=cls.POWER_SUPPLY_TECHNOLOGY_UNKNOWN, present=True,
            cell_voltage=np.zeros(0, np.float32), cell_temperature=np.zeros(0, np.float32),
            location="base", serial_number=""))

    def publish_state(self) -> None:
        s = self.base.reported_status()
        if s is None:
            return
        cls = messages.msg_class(messages.own_type("BaseState"))
        self.state_pub.put(cls(
            header=messages.header(self.stamp(), self.cfg.base_frame_id),
            motors_enabled=s.motors_enabled, estop_button=s.estop_button,
            estop_latched=s.estop_latched, bumper=s.bumper, free_run=s.free_run,
            stall=s.stall, bus_error=s.bus_error, charging=s.charging, docked=s.docked,
            motor_status_bits=s.motor_status_bits))

    def close(self) -> None:
        self.base.stop()
        if self.laser is not None:
            self.laser.stop()
        super().close()


def run(stack: StackConfig, name: str = "driver") -> None:
    cfg = stack.node_config(name, DriverConfig)
    DriverNode(stack, cfg, name).spin()
