"""The planner node: global plans on the predicted map, local control, recoveries.

Subscribes ``{ns}/goal``, ``{ns}/pose``, ``{ns}/scan``, ``{ns}/odom`` (measured velocity,
and the motion that carries an older pose and scan to now), ``{ns}/base/state`` (the
charger's contacts end a docking move) and ``{ns}/map`` (latched); publishes ``{ns}/plan`` (nav_msgs/Path), ``{ns}/cmd_vel`` and
``{ns}/nav/status`` (latched). Each map becomes a costmap and a prepared planner on the
map inbox's thread (:class:`planner.nav_link.MapIntake`); a timer on the node's clock
runs :class:`planner.nav_link.NavLink` every control period. A goal in frame ``map`` (or
``""``) starts a new goal, named by its header stamp (:func:`goal_id_of`); one in frame
``dock`` is a straight move to a map pose (onto or off the charger); one in frame
``cancel`` cancels; other frames and non-finite poses are counted and dropped.
"""

from __future__ import annotations

import collections
import math
import os
import sys
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from nodes.runtime import keys, messages
from nodes.runtime.config import ConfigError, StackConfig
from nodes.runtime.inputs import MAP_FRAMES
from nodes.runtime.keys import CANCEL_FRAME, DOCK_FRAME
from nodes.runtime.messages import goal_id_of
from nodes.runtime.node import Node
from planner.costmap import CostmapError
from planner.global_planner import seed_ompl
from planner.nav_link import NavEvents, PlannerConfig, build, motors_cut_reason
from planner.robot import RobotModel
from planner.seams import Scan
from planner.tracking import PoseTracker, compose_pose

#: The node's config section (``nodes.planner``) is the core's.
PlannerNodeConfig = PlannerConfig


def _pose2d(p: Any) -> tuple[float, float, float]:
    return float(p.position.x), float(p.position.y), messages.yaw_of(p.orientation)


class PlannerNode(Node):
    def __init__(self, stack: StackConfig, cfg: PlannerConfig, name: str = "planner") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        # Before anything that may fail: close() reads the control inputs' ages, how old
        # (node clock) the pose and the odometry were at each recent control step; faster
        # than real time on a loaded machine, the figure that says whether the controller
        # acts on where the robot is.
        self._lock = threading.Lock()
        self._ages: collections.deque[tuple[float, float]] = collections.deque(maxlen=3000)
        if cfg.ompl_seed is not None:
            seed_ompl(cfg.ompl_seed)
        try:
            self.link, self.intake = build(
                cfg, RobotModel.of(self.robot.footprint, self.robot.limits),
                dock_pose=self.robot.dock.pose, dock_tolerance_m=self.robot.dock.tolerance_m)
        except ValueError as exc:
            self.close()
            raise ConfigError(f"{stack.source}: nodes.{name}: {exc}") from None
        self.nav = self.link.nav
        self._events = NavEvents()
        # The localiser's pose carried to now by the odometry, as TF would compose it.
        self._tracker = PoseTracker()
        self._scan: tuple[float, Scan] | None = None  # stamp, scan
        self._scan_wall: float | None = None  # when the newest scan came (monotonic s)
        self._odom: tuple[float, float, float] | None = None  # v, w, stamp
        self.maps_built = 0
        self.cmd_pub = self.publisher(keys.CMD_VEL)
        self.plan_pub = self.publisher(keys.PLAN, latched=True)
        self.status_pub = self.publisher(keys.NAV_STATUS, latched=True)
        self.inbox(keys.MAP, self.on_map, latest=True, latched=True, name="costmap")
        self.subscribe(keys.GOAL, self.on_goal)
        self.subscribe(keys.POSE, self.on_pose, latched=True)
        self.subscribe(keys.SCAN, self.on_scan)
        self.subscribe(keys.ODOM, self.on_odom)
        self.subscribe(keys.BASE_STATE, self.on_base_state, latched=True)
        self._docked: bool | None = None
        self._motors_cut: str | None = None
        self.timer(self.nav.controller.control_period_s, self.control_step, "control")

    def _event(self, **kw: Any) -> None:
        with self._lock:
            self._events = replace(self._events, **kw)

    # ------------------------------------------------------------------ inputs
    def on_map(self, msg: Any) -> None:
        if msg.header.frame_id not in MAP_FRAMES:
            self.drops.drop("wrong_frame", f"map in {msg.header.frame_id!r}")
            return
        try:
            cells, res, origin, _ = messages.grid_of(msg)
        except messages.MessageError as exc:
            self.drops.drop("malformed_map", str(exc))
            return
        try:
            prepared = self.intake.prepare(cells, res, origin)
        except CostmapError as exc:
            self.drops.drop("bad_map", str(exc))
            return
        if prepared is not None:
            self._event(map=prepared)
            self.maps_built += 1
            self.log.info("costmap %dx%d at %.3f m built", cells.shape[1], cells.shape[0], res)

    def on_goal(self, msg: Any) -> None:
        frame = msg.header.frame_id
        if frame == CANCEL_FRAME:
            self._event(cancel=True, goal=None)
            return
        goal = _pose2d(msg.pose)
        straight = frame == DOCK_FRAME
        if not (frame in MAP_FRAMES or straight) or not all(math.isfinite(v) for v in goal):
            self.drops.drop("bad_goal", f"frame {frame!r}, pose {goal}")
            return
        self._event(goal=(goal_id_of(msg), goal), cancel=False, straight=straight)

    def on_pose(self, msg: Any) -> None:
        pose = _pose2d(msg.pose.pose)
        if msg.header.frame_id not in MAP_FRAMES or not all(math.isfinite(v) for v in pose):
            self.drops.drop("bad_pose", f"frame {msg.header.frame_id!r}, pose {pose}")
            return
        t = messages.stamp_to_s(msg.header.stamp)
        with self._lock:
            carried = self._tracker.on_pose(t, pose)
        if not carried:
            self.drops.drop("stale_pose", f"localiser pose stamped {t:.3f} is older than "
                            f"the odometry's {self._tracker.history_s:.0f} s; the last "
                            "correction stands")

    def on_scan(self, msg: Any) -> None:
        r = np.asarray(msg.ranges, dtype=np.float64)
        a0, da = float(msg.angle_min), float(msg.angle_increment)
        if r.size == 0 or not (math.isfinite(a0) and math.isfinite(da)):
            self.drops.drop("bad_scan", f"{r.size} beams, angle_min {a0}, increment {da}")
            return
        scan = Scan(r, a0 + da * np.arange(r.size, dtype=np.float64),
                    self.robot.laser.mount, float(msg.range_min), float(msg.range_max))
        self._scan = (messages.stamp_to_s(msg.header.stamp), scan)
        self._scan_wall = time.monotonic()

    def on_odom(self, msg: Any) -> None:
        tw = msg.twist.twist
        v, w = float(tw.linear.x), float(tw.angular.z)
        pose = _pose2d(msg.pose.pose)
        t = messages.stamp_to_s(msg.header.stamp)
        if not (math.isfinite(v) and math.isfinite(w) and all(math.isfinite(p) for p in pose)):
            self.drops.drop("bad_odom", "non-finite odometry")
            return
        self._odom = (v, w, t)
        with self._lock:
            self._tracker.on_odom(t, pose)

    def on_base_state(self, msg: Any) -> None:
        self._docked = bool(msg.docked)
        self._motors_cut = motors_cut_reason(
            bumper=bool(msg.bumper), estop_latched=bool(msg.estop_latched),
            estop_button=bool(msg.estop_button), motors_enabled=bool(msg.motors_enabled))

    def input_ages(self) -> dict[str, dict[str, float]]:
        """Percentiles (s of the node's clock) of the localiser pose's and the odometry's
        age at the recent control steps."""
        with self._lock:
            ages = list(self._ages)
        if not ages:
            return {}
        a = np.asarray(ages, dtype=np.float64)
        return {name: {"p50": float(np.percentile(a[:, i], 50)),
                       "p95": float(np.percentile(a[:, i], 95)), "max": float(a[:, i].max())}
                for i, name in enumerate(("pose", "odom"))}

    def stats(self) -> dict[str, Any]:
        return {**super().stats(), "control_input_age_s": self.input_ages()}

    def close(self) -> None:
        ages = self.input_ages()
        if ages:
            self.log.info("age of the control inputs (s): %s", "; ".join(
                f"{k} p50 {v['p50']:.2f} p95 {v['p95']:.2f} max {v['max']:.2f}"
                for k, v in ages.items()))
        super().close()

    # ------------------------------------------------------------------ control
    def _current_scan(self) -> Scan | None:
        """The last scan, its laser pose moved by the odometry since it was taken."""
        if self._scan is None:
            return None
        t, scan = self._scan
        moved = self._tracker.since(t)
        if moved is None:
            return scan
        return replace(scan, laser_pose=compose_pose(moved, scan.laser_pose))

    def _silent_s(self, now: float) -> float | None:
        """How long the laser has been silent: the shorter of the newest scan's age on
        the node's clock and the wall time since it came. A stack running faster than
        real time on a busy machine gets its scans late, which is not silence."""
        if self._scan is None or self._scan_wall is None:
            return None
        return min(now - self._scan[0], time.monotonic() - self._scan_wall)

    def control_step(self, now: float) -> None:
        with self._lock:
            events, self._events = self._events, NavEvents()
            pose = self._tracker.pose()
            scan = self._current_scan()
            silent = self._silent_s(now)
            t_pose, t_odom = self._tracker.pose_stamp_s, self._tracker.odom_stamp_s
            if t_pose is not None and t_odom is not None:
                self._ages.append((now - t_pose, now - t_odom))
        if events.goal is not None:
            self.log.info("goal %s: (%.2f, %.2f, %.2f)", events.goal[0], *events.goal[1])
        out = self.link.step(now, pose, scan, self._odom, events, self._docked, silent,
                             self._motors_cut)
        if out.step.changed and out.step.message.startswith("holding"):
            self.log.warning("goal %s: %s", out.step.goal_id, out.step.message)
        step, hdr = out.step, messages.header(now, "map")
        if step.plan is not None:
            ps = messages.msg_class("geometry_msgs/msg/PoseStamped")
            self.plan_pub.put(messages.msg_class("nav_msgs/msg/Path")(header=hdr, poses=[
                ps(header=hdr, pose=messages.pose(*p)) for p in step.plan.waypoints]))
        if out.cmd is not None:
            vec = messages.msg_class("geometry_msgs/msg/Vector3")
            self.cmd_pub.put(messages.msg_class("geometry_msgs/msg/Twist")(
                linear=vec(x=out.cmd[0], y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=out.cmd[1])))
        if out.finished:
            self.log.info("goal %s: %s %s (%d recoveries)", step.goal_id, step.state.name,
                          step.failure, step.recoveries)
        if out.publish_status:
            self.status_pub.put(messages.msg_class(keys.NAV_STATUS.msgtype)(
                header=hdr, goal_id=step.goal_id, state=int(step.state), failure=step.failure,
                recoveries=step.recoveries, message=step.message))


def run(stack: StackConfig, name: str = "planner") -> None:
    cfg = stack.node_config(name, PlannerNodeConfig)
    PlannerNode(stack, cfg, name).spin()
    # OMPL's bindings report reference leaks at interpreter exit: the node has closed
    # cleanly, so leave without finalisation to keep them out of the launcher's output.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
