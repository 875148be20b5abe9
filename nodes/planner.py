"""The planner node: OMPL global plans on the predicted map, DWA local control, recoveries.

Subscribes ``{ns}/goal``, ``{ns}/pose``, ``{ns}/scan``, ``{ns}/odom`` (measured velocity)
and ``{ns}/map`` (latched); publishes ``{ns}/plan`` (nav_msgs/Path), ``{ns}/cmd_vel`` and
``{ns}/nav/status`` (latched). The sequencing is :class:`planner.navigator.Navigator`;
this node decodes, calls it, encodes and publishes.

* **Map → costmap.** Each new ``{ns}/map`` is turned into a costmap from its cell
  probabilities (0..100 = p·100, -1 unknown) and a planner on a background thread, and
  swapped in between control steps. A map with the same cells and geometry as the
  current one is not rebuilt (the map server republishes its prediction).
* **Goals.** A ``geometry_msgs/PoseStamped`` in frame ``map`` (or ``""``) starts a new
  goal; its id (``NavStatus.goal_id``) is its header stamp as ``"<sec>.<nanosec>"``
  (:func:`nodes.runtime.messages.goal_id_of`). A goal whose frame is ``cancel`` cancels the
  current goal. Other frames and non-finite poses are counted and dropped.
* **Control** runs every ``controller.control_period_s`` of the node's clock (sim time
  in simulation), so the rate holds at any real-time factor. ``cmd_vel`` is sent while a
  goal is active, and a few zero commands when it ends.
* **Status** on every change (state, failure, recovery count, new plan) and every
  ``status_period_s``.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.keys import CANCEL_FRAME
from nodes.runtime.messages import goal_id_of
from nodes.runtime.node import Node
from planner.costmap import CostmapConfig, CostmapError, build_costmap
from planner.global_planner import (
    GlobalPlanner,
    GlobalPlannerConfig,
    Plan,
    seed_ompl,
)
from planner.local import ControllerConfig, Scan
from planner.navigator import TERMINAL, Navigator, NavigatorConfig, NavInput, NavState, NavStep
from planner.recovery import RecoveryConfig

MAP_FRAMES = ("", "map")
ZERO_COMMANDS = 3  # zero cmd_vel sent when a goal ends


@dataclass(frozen=True)
class PlannerNodeConfig:
    """Settings of the planner node (``nodes.planner`` in a stack config).

    Attributes:
        costmap, global_planner, controller, recovery: the cores' own config dataclasses
            (enums by value, e.g. ``planner: rrtconnect``, ``unknown_policy: lethal``).
        ompl_seed: OMPL's process-wide seed, for repeatable runs.
        laser_pose: the laser in base_link ``[x_m, y_m, yaw_rad]`` (the sim's UST-10LX
            sits 0.15 m ahead of the axle).
        progress_required_movement_m, progress_time_allowance_s: stuck when the robot
            has not moved this far for this long.
        blocked_timeout_s: stuck when the controller finds no admissible trajectory
            this long.
        status_period_s: republish ``nav/status`` this often (s of the node's clock).
        odom_max_age_s: an odometry velocity older than this is not used; the last
            command is used instead.
    """

    # The costmap's inscribed radius matches what the controller treats as contact
    # (0.35 m + its margin + grid error), so plans don't hug corners it won't drive.
    costmap: CostmapConfig = field(default_factory=lambda: CostmapConfig(inscribed_radius_m=0.40))
    global_planner: GlobalPlannerConfig = field(default_factory=GlobalPlannerConfig)
    ompl_seed: int | None = None
    controller: ControllerConfig = field(
        default_factory=lambda: ControllerConfig(safety_margin_m=0.03)
    )
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    laser_pose: tuple[float, float, float] = (0.15, 0.0, 0.0)
    progress_required_movement_m: float = 0.3
    progress_time_allowance_s: float = 10.0
    blocked_timeout_s: float = 2.0
    status_period_s: float = 0.5
    odom_max_age_s: float = 0.5

    def navigator(self) -> NavigatorConfig:
        return NavigatorConfig(
            planner=self.global_planner,
            controller=self.controller,
            recovery=self.recovery,
            progress_required_movement_m=self.progress_required_movement_m,
            progress_time_allowance_s=self.progress_time_allowance_s,
            blocked_timeout_s=self.blocked_timeout_s,
        )


class PlannerNode(Node):
    def __init__(self, stack: StackConfig, cfg: PlannerNodeConfig, name: str = "planner") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        if cfg.ompl_seed is not None:
            seed_ompl(cfg.ompl_seed)
        self.nav = Navigator(cfg.navigator())
        self._costmap_cfg = cfg.costmap
        self._lock = threading.Lock()
        self._map_ready = threading.Condition(self._lock)
        self._map_msg: Any = None
        self._map_digest = b""
        self._swap: tuple[Any, GlobalPlanner] | None = None
        self._goal: tuple[str, tuple[float, float, float]] | None = None
        self._cancel = False
        self._pose: tuple[float, float, float] | None = None
        self._scan: Scan | None = None
        self._odom: tuple[float, float, float] | None = None  # v, w, stamp
        self._last_cmd = (0.0, 0.0)
        self._zeros_left = 0
        self._last_status = -math.inf
        self.maps_built = 0
        self.plans_published = 0
        self.cmd_pub = self.publisher(keys.CMD_VEL)
        self.plan_pub = self.publisher(keys.PLAN, latched=True)
        self.status_pub = self.publisher(keys.NAV_STATUS, latched=True)
        self.subscribe(keys.MAP, self.on_map, latched=True)
        self.subscribe(keys.GOAL, self.on_goal)
        self.subscribe(keys.POSE, self.on_pose, latched=True)
        self.subscribe(keys.SCAN, self.on_scan)
        self.subscribe(keys.ODOM, self.on_odom)
        self.spawn(self.costmap_loop, "costmap")
        self.spawn(self.control_loop, "control")

    # ------------------------------------------------------------------ inputs
    def on_map(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("wrong_frame", f"map in {msg.header.frame_id!r}")
            return
        with self._lock:
            self._map_msg = msg
            self._map_ready.notify()

    def on_goal(self, msg: Any) -> None:
        frame = msg.header.frame_id
        if frame == CANCEL_FRAME:
            with self._lock:
                self._cancel, self._goal = True, None
            return
        p = msg.pose
        goal = (float(p.position.x), float(p.position.y), messages.yaw_of(p.orientation))
        if frame not in MAP_FRAMES or not all(math.isfinite(v) for v in goal):
            self.drops.drop("bad_goal", f"frame {frame!r}, pose {goal}")
            return
        with self._lock:
            self._goal, self._cancel = (goal_id_of(msg), goal), False

    def on_pose(self, msg: Any) -> None:
        p = msg.pose.pose
        pose = (float(p.position.x), float(p.position.y), messages.yaw_of(p.orientation))
        if msg.header.frame_id not in MAP_FRAMES or not all(math.isfinite(v) for v in pose):
            self.drops.drop("bad_pose", f"frame {msg.header.frame_id!r}, pose {pose}")
            return
        self._pose = pose

    def on_scan(self, msg: Any) -> None:
        r = np.asarray(msg.ranges, dtype=np.float64)
        a0, da = float(msg.angle_min), float(msg.angle_increment)
        if r.size == 0 or not (math.isfinite(a0) and math.isfinite(da)):
            self.drops.drop("bad_scan", f"{r.size} beams, angle_min {a0}, increment {da}")
            return
        self._scan = Scan(r, a0 + da * np.arange(r.size, dtype=np.float64), self.cfg.laser_pose,
                          float(msg.range_min), float(msg.range_max))

    def on_odom(self, msg: Any) -> None:
        tw = msg.twist.twist
        v, w = float(tw.linear.x), float(tw.angular.z)
        if math.isfinite(v) and math.isfinite(w):
            self._odom = (v, w, messages.stamp_to_s(msg.header.stamp))

    # ------------------------------------------------------------------ costmaps
    def costmap_loop(self) -> None:
        while not self.stopping:
            with self._lock:
                if self._map_msg is None:
                    self._map_ready.wait(0.2)
                msg, self._map_msg = self._map_msg, None
            if msg is not None:
                try:
                    self.build(msg)
                except Exception as exc:  # the thread must outlive any one bad map
                    self.drops.drop("bad_map", repr(exc))
                    self.log.exception("costmap not built")

    def build(self, msg: Any) -> None:
        try:
            cells, res, origin, _ = messages.grid_of(msg)
        except messages.MessageError as exc:
            self.drops.drop("malformed_map", str(exc))
            return
        digest = hashlib.sha1(cells.tobytes() + repr((res, origin)).encode()).digest()
        if digest == self._map_digest:
            return
        try:
            cm = build_costmap(cells, res, origin, self._costmap_cfg)
        except CostmapError as exc:
            self.drops.drop("bad_map", str(exc))
            return
        planner = GlobalPlanner(cm, self.nav.config.planner)
        self._map_digest = digest
        with self._lock:
            self._swap = (cm, planner)
        self.maps_built += 1
        self.log.info("costmap %dx%d at %.3f m built", cells.shape[1], cells.shape[0], res)

    # ------------------------------------------------------------------ control
    def control_loop(self) -> None:
        period = self.cfg.controller.control_period_s
        next_t = -math.inf
        while not self._stop.wait(0.005):
            if not self.clock_ready:
                continue
            now = self.now()
            if now < next_t and now > next_t - 10 * period:  # a clock jump back resets
                continue
            next_t = now + period
            try:
                self.control_step(now)
            except Exception:
                self.log.exception("control step failed")
                self.drops.drop("control_error")

    def _velocity(self, now: float) -> tuple[float, float]:
        odom = self._odom
        if odom is not None and abs(now - odom[2]) <= self.cfg.odom_max_age_s:
            return odom[0], odom[1]
        return self._last_cmd

    def control_step(self, now: float) -> NavStep:
        with self._lock:
            swap, self._swap = self._swap, None
            goal, self._goal = self._goal, None
            cancel, self._cancel = self._cancel, False
        if swap is not None:
            self.nav.set_costmap(swap[0], swap[1])
        if cancel:
            self.nav.cancel()
        if goal is not None:
            self.nav.set_goal(goal[0], goal[1], now)
            self.log.info("goal %s: (%.2f, %.2f, %.2f)", goal[0], *goal[1])
        step = self.nav.step(NavInput(now, self._pose, self._velocity(now), self._scan))
        if step.plan is not None:
            self.publish_plan(step.plan, now)
        if step.state not in TERMINAL:
            self.send_cmd(step.v_mps, step.w_radps)
            self._zeros_left = ZERO_COMMANDS
        elif self._zeros_left > 0:
            self._zeros_left -= 1
            self.send_cmd(0.0, 0.0)
        if step.changed or cancel or goal is not None or (
            now - self._last_status >= self.cfg.status_period_s
        ):
            if step.changed and step.state in (NavState.SUCCEEDED, NavState.FAILED):
                self.log.info("goal %s: %s %s (%d recoveries)", step.goal_id,
                              step.state.name, step.failure, step.recoveries)
            self.publish_status(step, now)
        return step

    # ------------------------------------------------------------------ outputs
    def send_cmd(self, v: float, w: float) -> None:
        self._last_cmd = (v, w)
        vec = messages.msg_class("geometry_msgs/msg/Vector3")
        self.cmd_pub.put(messages.msg_class("geometry_msgs/msg/Twist")(
            linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w)))

    def publish_plan(self, plan: Plan, now: float) -> None:
        ps = messages.msg_class("geometry_msgs/msg/PoseStamped")
        hdr = messages.header(now, "map")
        self.plan_pub.put(messages.msg_class("nav_msgs/msg/Path")(
            header=hdr, poses=[ps(header=hdr, pose=messages.pose(*p)) for p in plan.waypoints]))
        self.plans_published += 1

    def publish_status(self, step: NavStep, now: float) -> None:
        self._last_status = now
        cls = messages.msg_class(keys.NAV_STATUS.msgtype)
        self.status_pub.put(cls(
            header=messages.header(now, "map"), goal_id=step.goal_id, state=int(step.state),
            failure=step.failure, recoveries=step.recoveries, message=step.message))


def run(stack: StackConfig, name: str = "planner") -> None:
    cfg = stack.node_config(name, PlannerNodeConfig)
    PlannerNode(stack, cfg, name).spin()
    # OMPL's bindings report reference leaks at interpreter exit: the node has closed
    # cleanly, so leave without finalisation to keep them out of the launcher's output.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
