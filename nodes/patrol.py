"""The patrol node: the routine of §III (undock, visit the waypoints, dock) on a schedule.

Subscribes ``{ns}/pose``, ``{ns}/nav/status``, ``{ns}/battery``, ``{ns}/base/state``,
``{ns}/map`` (for the report's ``map_used``) and ``{ns}/map/events`` (the verdict on each
patrol's map, for its report); publishes ``{ns}/goal``,
``{ns}/patrol/state`` (latched; ``mapping`` starts and stops the mapper) and
``{ns}/patrol/report``. A timer on the node's clock steps
:class:`planner.patrol_link.PatrolLink` (the executive, goal stamps and ids, status and
state bookkeeping) every ``step_period_s``; this node decodes and publishes. The dock is
the robot description's; the schedule's hours are in the stack's ``utc_offset_s``.
E-stop is ``estop_button or estop_latched`` of ``{ns}/base/state``; the battery fraction
is ``BatteryState.percentage`` (NaN: unknown).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.keys import CANCEL_FRAME, DOCK_FRAME
from nodes.runtime.node import Node
from nodes.runtime.robot import Dock
from planner.patrol import PatrolConfig, PatrolReport, PatrolSchedule
from planner.patrol_link import GoalMessage, MapEvent, NavStatusIn, PatrolLink

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class PatrolNodeConfig:
    """Settings of the patrol node (``nodes.patrol`` in a stack config).

    Attributes:
        waypoints: ``[[x_m, y_m, yaw_rad], ...]`` in the map frame, visited in order.
        schedule: when patrols start (:class:`planner.patrol.PatrolSchedule`), in the
            stack's time zone.
        low_battery_fraction: below it the patrol goes home.
        start_battery_fraction: no patrol starts below it.
        step_period_s: how often the executive runs (s of the node's clock).
        state_period_s: republish ``patrol/state`` this often (s).
        report_wait_s: a patrol's report waits this long (s) for the map server's
            verdict on its map.
        redock_period_s: after a patrol ended off the charger, docking is tried again
            this often (s) while idle (0: never).
    """

    waypoints: tuple[Pose, ...]
    schedule: PatrolSchedule = field(default_factory=PatrolSchedule)
    low_battery_fraction: float = 0.2
    start_battery_fraction: float = 0.5
    step_period_s: float = 0.5
    state_period_s: float = 1.0
    report_wait_s: float = 60.0
    redock_period_s: float = 120.0

    def __post_init__(self) -> None:
        if not self.waypoints:
            raise ValueError("waypoints must not be empty")
        if self.step_period_s <= 0 or self.state_period_s <= 0:
            raise ValueError("step_period_s and state_period_s must be positive")

    def executive(self, dock: Dock, utc_offset_s: float) -> PatrolConfig:
        return PatrolConfig(self.waypoints, dock.pose, dock.undock_distance_m, self.schedule,
                            utc_offset_s, self.low_battery_fraction, self.start_battery_fraction,
                            redock_period_s=self.redock_period_s)


class PatrolNode(Node):
    def __init__(self, stack: StackConfig, cfg: PatrolNodeConfig, name: str = "patrol") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        self.link = PatrolLink(cfg.executive(self.robot.dock, stack.utc_offset_s),
                               cfg.state_period_s, cfg.report_wait_s)
        self._lock = threading.Lock()
        self.pose: Pose | None = None
        self._battery: float | None = None
        self._estop = False
        self._status: NavStatusIn | None = None
        self._map_used = ""
        self.goal_pub = self.publisher(keys.GOAL)
        self.state_pub = self.publisher(keys.PATROL_STATE, latched=True)
        self.report_pub = self.publisher(keys.PATROL_REPORT, latched=True)
        self.subscribe(keys.POSE, self.on_pose, latched=True)
        self.subscribe(keys.NAV_STATUS, self.on_nav)
        self.subscribe(keys.BATTERY, self.on_battery, latched=True)
        self.subscribe(keys.BASE_STATE, self.on_base_state, latched=True)
        self.subscribe(keys.MAP, self.on_map, latched=True)
        self.subscribe(keys.MAP_EVENTS, self.on_map_event)
        self.timer(cfg.step_period_s, self.step, "executive")

    # ------------------------------------------------------------------ inputs
    def on_pose(self, msg: Any) -> None:
        p = msg.pose.pose
        pose = (float(p.position.x), float(p.position.y), messages.yaw_of(p.orientation))
        if not all(math.isfinite(v) for v in pose):
            self.drops.drop("bad_pose", str(pose))
            return
        self.pose = pose

    def on_nav(self, msg: Any) -> None:
        status = NavStatusIn(str(msg.goal_id), int(msg.state), str(msg.failure),
                             int(msg.recoveries), messages.stamp_to_s(msg.header.stamp))
        with self._lock:
            self._status = status

    def on_battery(self, msg: Any) -> None:
        f = float(msg.percentage)
        self._battery = f if math.isfinite(f) else None

    def on_base_state(self, msg: Any) -> None:
        self._estop = bool(msg.estop_button or msg.estop_latched)

    def on_map_event(self, msg: Any) -> None:
        event = MapEvent(messages.stamp_to_s(msg.map_stamp), bool(msg.accepted),
                         float(msg.score), str(msg.reason))
        with self._lock:
            self.link.on_map_event(event)

    def on_map(self, msg: Any) -> None:
        self._map_used = f"{self.ns}/map t={messages.stamp_to_s(msg.header.stamp):.0f}"

    # ------------------------------------------------------------------ the routine
    def step(self, now: float) -> None:
        with self._lock:
            status, self._status = self._status, None
            out = self.link.step(now, pose=self.pose, battery_fraction=self._battery,
                                 estop=self._estop, status=status, map_used=self._map_used)
        for goal in out.goals:
            self.send_goal(goal)
        if out.report is not None:
            self.publish_report(out.report)
        if out.state is not None:
            self.state_pub.put(messages.msg_class(keys.PATROL_STATE.msgtype)(
                header=messages.header(now, "map"), patrol_id=out.state.patrol_id,
                state=out.state.state, mapping=out.state.mapping))

    # ------------------------------------------------------------------ outputs
    def send_goal(self, goal: GoalMessage) -> None:
        sec, nanosec = divmod(goal.stamp_ns, 1_000_000_000)
        msg = messages.msg_class(keys.GOAL.msgtype)(
            header=messages.header(
                0.0, CANCEL_FRAME if goal.cancel else DOCK_FRAME if goal.straight else "map"),
            pose=messages.pose(*goal.pose))
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        self.goal_pub.put(msg)
        if not goal.cancel:
            self.log.info("goal %s: %s at (%.2f, %.2f)", goal.goal_id, goal.purpose,
                          *goal.pose[:2])

    def publish_report(self, r: PatrolReport) -> None:
        self.log.info("patrol %d: %.1f m at %.2f m/s, %d recoveries, %d visited, %d missed, "
                      "%s; patrol map: %s", r.patrol_id, r.distance_m, r.average_speed_mps,
                      r.recovery_events, r.waypoints_visited, r.waypoints_missed,
                      "docked" if r.docked else "NOT docked", r.patrol_map_result)
        self.report_pub.put(messages.msg_class(keys.PATROL_REPORT.msgtype)(
            header=messages.header(r.end_s, "map"), patrol_id=r.patrol_id,
            start=messages.stamp(r.start_s), end=messages.stamp(r.end_s),
            distance_m=r.distance_m, average_speed_mps=r.average_speed_mps,
            recovery_events=r.recovery_events, planning_failures=r.planning_failures,
            waypoints_visited=r.waypoints_visited, waypoints_missed=r.waypoints_missed,
            map_used=r.map_used, docked=r.docked, patrol_map_judged=r.patrol_map_judged,
            patrol_map_accepted=r.patrol_map_accepted,
            patrol_map_score=float(r.patrol_map_score), patrol_map_result=r.patrol_map_result))


def run(stack: StackConfig, name: str = "patrol") -> None:
    cfg = stack.node_config(name, PatrolNodeConfig)
    PatrolNode(stack, cfg, name).spin()
