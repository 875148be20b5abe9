"""The patrol node: the routine of §III (undock, visit the waypoints, dock) on a schedule.

Subscribes ``{ns}/pose``, ``{ns}/nav/status``, ``{ns}/battery``, ``{ns}/base/state`` and
``{ns}/map`` (for the report's ``map_used``); publishes ``{ns}/goal``,
``{ns}/patrol/state`` (latched; ``mapping`` starts and stops the mapper) and
``{ns}/patrol/report``. The routine is :class:`planner.patrol.PatrolExecutive`; this node
decodes, steps it every ``step_period_s`` of the node's clock, encodes and publishes.

Goals and their ids: each goal's header stamp is unique (the node's time, bumped by a
nanosecond if need be) and ``NavStatus.goal_id`` names a goal by that stamp
(:func:`goal_id_of`); status for any other goal is ignored. A cancel is a goal whose
frame is :data:`CANCEL_FRAME`. E-stop is ``estop_button or estop_latched`` of
``{ns}/base/state``; the battery fraction is ``BatteryState.percentage`` (NaN: unknown).
A goal that fails with a planning failure counts as one planning failure of the patrol.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.keys import CANCEL_FRAME
from nodes.runtime.messages import goal_id_of
from nodes.runtime.node import Node
from planner.patrol import (
    NavOutcome,
    NavResult,
    PatrolConfig,
    PatrolExecutive,
    PatrolInput,
    PatrolOutput,
    PatrolPhase,
    PatrolReport,
    PatrolSchedule,
)

PLANNING_FAILURES = ("start_occupied", "goal_occupied", "no_path", "timeout")
# NavStatus.state values (nodes/runtime/msgs/NavStatus.msg).
_NAV_SUCCEEDED, _NAV_FAILED = 4, 5
# PatrolState.state values (nodes/runtime/msgs/PatrolState.msg).
PHASE_STATE = {
    PatrolPhase.IDLE: 0,
    PatrolPhase.UNDOCKING: 1,
    PatrolPhase.PATROLLING: 2,
    PatrolPhase.RETURNING: 3,
    PatrolPhase.PAUSED: 5,
}

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class ScheduleSection:
    """When patrols start: every ``period_s`` within ``[start_hour, end_hour)`` local time
    (``utc_offset_s`` east of UTC) on ``weekdays`` (0 = Monday)."""

    period_s: float = 600.0
    start_hour: float = 0.0
    end_hour: float = 24.0
    weekdays: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
    utc_offset_s: float = 0.0


@dataclass(frozen=True)
class PatrolNodeConfig:
    """Settings of the patrol node (``nodes.patrol`` in a stack config).

    Attributes:
        waypoints: ``[[x_m, y_m, yaw_rad], ...]`` in the map frame, visited in order.
        dock_pose: the charging station's pose for base_link (the office's by default).
        undock_distance_m: the undock goal is this far ahead of the dock pose.
        low_battery_fraction: below it the patrol goes home.
        start_battery_fraction: no patrol starts below it.
        step_period_s: how often the executive runs (node clock).
        state_period_s: republish ``patrol/state`` this often.
    """

    waypoints: tuple[Pose, ...]
    dock_pose: Pose = (0.55, 9.75, 0.0)
    undock_distance_m: float = 0.6
    schedule: ScheduleSection = field(default_factory=ScheduleSection)
    low_battery_fraction: float = 0.2
    start_battery_fraction: float = 0.5
    step_period_s: float = 0.5
    state_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.waypoints:
            raise ValueError("waypoints must not be empty")
        if self.step_period_s <= 0 or self.state_period_s <= 0:
            raise ValueError("step_period_s and state_period_s must be positive")

    def executive(self) -> PatrolConfig:
        s = self.schedule
        return PatrolConfig(
            waypoints=self.waypoints,
            dock_pose=self.dock_pose,
            undock_distance_m=self.undock_distance_m,
            schedule=PatrolSchedule(s.period_s, s.start_hour, s.end_hour, s.weekdays,
                                    s.utc_offset_s),
            low_battery_fraction=self.low_battery_fraction,
            start_battery_fraction=self.start_battery_fraction,
        )


class PatrolNode(Node):
    def __init__(self, stack: StackConfig, cfg: PatrolNodeConfig, name: str = "patrol") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        self.exec = PatrolExecutive(cfg.executive())
        self._lock = threading.Lock()
        self._pose: Pose | None = None
        self._battery: float | None = None
        self._estop = False
        self._nav: Any = None
        self._map_used = ""
        self._ids: dict[str, int] = {}  # goal_id string -> executive goal id
        self._last_goal_stamp = -1
        self._last_state: tuple[int, int, bool] | None = None
        self._last_state_t = -math.inf
        self.reports: list[PatrolReport] = []
        self.goal_pub = self.publisher(keys.GOAL)
        self.state_pub = self.publisher(keys.PATROL_STATE, latched=True)
        self.report_pub = self.publisher(keys.PATROL_REPORT, latched=True)
        self.subscribe(keys.POSE, self.on_pose, latched=True)
        self.subscribe(keys.NAV_STATUS, self.on_nav)
        self.subscribe(keys.BATTERY, self.on_battery, latched=True)
        self.subscribe(keys.BASE_STATE, self.on_base_state, latched=True)
        self.subscribe(keys.MAP, self.on_map, latched=True)
        self.spawn(self.loop, "executive")

    # ------------------------------------------------------------------ inputs
    def on_pose(self, msg: Any) -> None:
        p = msg.pose.pose
        pose = (float(p.position.x), float(p.position.y), messages.yaw_of(p.orientation))
        if not all(math.isfinite(v) for v in pose):
            self.drops.drop("bad_pose", str(pose))
            return
        self._pose = pose

    def on_nav(self, msg: Any) -> None:
        with self._lock:
            self._nav = msg

    def on_battery(self, msg: Any) -> None:
        f = float(msg.percentage)
        self._battery = f if math.isfinite(f) else None

    def on_base_state(self, msg: Any) -> None:
        self._estop = bool(msg.estop_button or msg.estop_latched)

    def on_map(self, msg: Any) -> None:
        self._map_used = f"{self.ns}/map t={messages.stamp_to_s(msg.header.stamp):.0f}"

    # ------------------------------------------------------------------ the routine
    def loop(self) -> None:
        next_t = -math.inf
        while not self._stop.wait(0.01):
            if not self.clock_ready:
                continue
            now = self.now()
            if next_t - 10 * self.cfg.step_period_s < now < next_t:
                continue
            next_t = now + self.cfg.step_period_s
            try:
                self.step(now)
            except Exception:
                self.log.exception("patrol step failed")
                self.drops.drop("step_error")

    def _nav_result(self) -> NavResult | None:
        with self._lock:
            msg, self._nav = self._nav, None
        if msg is None or msg.goal_id not in self._ids:
            return None
        if msg.state == _NAV_SUCCEEDED:
            outcome = NavOutcome.SUCCEEDED
        elif msg.state == _NAV_FAILED:
            outcome = NavOutcome.FAILED
        else:
            outcome = NavOutcome.ACTIVE
        failures = int(outcome is NavOutcome.FAILED and msg.failure in PLANNING_FAILURES)
        return NavResult(self._ids[msg.goal_id], outcome, int(msg.recoveries), failures)

    def step(self, now: float) -> PatrolOutput:
        out = self.exec.step(PatrolInput(now, self._pose, self._battery, self._estop,
                                         self._nav_result(), self._map_used))
        if out.cancel:
            self.send_goal(now, (0.0, 0.0, 0.0), CANCEL_FRAME)
        if out.goal is not None:
            gid = self.send_goal(now, out.goal.pose, "map")
            self._ids = {gid: out.goal.goal_id}
            self.log.info("goal %s: %s at (%.2f, %.2f)", gid, out.goal.purpose, *out.goal.pose[:2])
        if out.report is not None:
            self.publish_report(out.report)
        patrol_id = len(self.reports) + (out.phase is not PatrolPhase.IDLE)
        state = (patrol_id, PHASE_STATE[out.phase], out.mapping_active)
        if state != self._last_state or now - self._last_state_t >= self.cfg.state_period_s:
            self.publish_state(now, *state)
        return out

    # ------------------------------------------------------------------ outputs
    def send_goal(self, now: float, pose: Pose, frame: str) -> str:
        ns = max(int(round(now * 1e9)), self._last_goal_stamp + 1)
        self._last_goal_stamp = ns
        msg = messages.msg_class("geometry_msgs/msg/PoseStamped")(
            header=messages.header(ns * 1e-9, frame), pose=messages.pose(*pose))
        msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self.goal_pub.put(msg)
        return goal_id_of(msg)

    def publish_state(self, now: float, patrol_id: int, state: int, mapping: bool) -> None:
        self._last_state, self._last_state_t = (patrol_id, state, mapping), now
        cls = messages.msg_class(keys.PATROL_STATE.msgtype)
        self.state_pub.put(cls(header=messages.header(now, "map"), patrol_id=patrol_id,
                               state=state, mapping=mapping))

    def publish_report(self, r: PatrolReport) -> None:
        self.reports.append(r)
        self.log.info("patrol %d: %.1f m at %.2f m/s, %d recoveries, %d visited, %d missed",
                      r.patrol_id, r.distance_m, r.average_speed_mps, r.recovery_events,
                      r.waypoints_visited, r.waypoints_missed)
        cls = messages.msg_class(keys.PATROL_REPORT.msgtype)
        self.report_pub.put(cls(
            header=messages.header(r.end_s, "map"), patrol_id=r.patrol_id,
            start=messages.stamp(r.start_s), end=messages.stamp(r.end_s),
            distance_m=r.distance_m, average_speed_mps=r.average_speed_mps,
            recovery_events=r.recovery_events, planning_failures=r.planning_failures,
            waypoints_visited=r.waypoints_visited, waypoints_missed=r.waypoints_missed,
            map_used=r.map_used))


def run(stack: StackConfig, name: str = "patrol") -> None:
    cfg = stack.node_config(name, PatrolNodeConfig)
    PatrolNode(stack, cfg, name).spin()
