"""The planner node in-process on loopback Zenoh: plans, typed failures, stopping, rate,
the robot description's limits, and its config."""

from __future__ import annotations

import dataclasses
import math
import queue
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from nodes.planner import PlannerNode, PlannerNodeConfig
from nodes.runtime import keys, messages
from nodes.runtime.config import ConfigError, StackConfig, load_stack
from nodes.runtime.robot import DEFAULT_ROBOT_PATH
from planner.costmap import CostmapConfig
from planner.global_planner import OmplPlanner, OmplPlannerConfig, PlannerType
from planner.recovery import RecoveryAction, RecoveryConfig

NS = "t"
RES = 0.1
START = (1.0, 5.25, 0.0)
GOAL = (11.0, 5.25, 0.0)
ANGLES = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 1081)
FAILED, FOLLOWING = 5, 2


def office_like_grid() -> np.ndarray:
    """12 m x 6 m: a block in the middle with a sealed room inside it (x 4.5..7.5,
    y 2.2..3.8), passages north and south."""
    g = np.zeros((60, 120), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[15:45, 30:90] = 100
    g[22:38, 45:75] = 0
    return g


def fast_config(**kw: Any) -> PlannerNodeConfig:
    base: dict[str, Any] = {
        "costmap": CostmapConfig(inscribed_margin_m=0.07, inflation_radius_m=0.8),
        "global_planner": OmplPlannerConfig(time_budget_s=0.5, refine_time_s=0.05),
        "ompl_seed": 3,
        "recovery": RecoveryConfig(wait_s=0.5, rotate_angle_rad=0.5),
        "blocked_timeout_s": 0.5,
        "progress_time_allowance_s": 3.0,
    }
    base.update(kw)
    return PlannerNodeConfig(**base)


def with_robot(stack: StackConfig, tmp_path: Path, **limits: float) -> StackConfig:
    """The stack with the shipped robot description, but these limits."""
    doc = yaml.safe_load(DEFAULT_ROBOT_PATH.read_text())
    doc["limits"].update(limits)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(doc))
    return dataclasses.replace(stack, robot=str(path))


class Peer:
    """The test's side of the bus: raw publishers and queues of decoded messages."""

    def __init__(self, session: zenoh.Session) -> None:
        self.s = session
        self.queues: dict[str, queue.Queue[Any]] = {}
        self._subs = []
        for t in (keys.NAV_STATUS, keys.PLAN, keys.CMD_VEL):
            q: queue.Queue[Any] = queue.Queue()
            self.queues[t.suffix] = q
            self._subs.append(session.declare_subscriber(
                t.key(NS), lambda smp, t=t, q=q: q.put(
                    messages.decode(smp.payload.to_bytes(), t.msgtype))))

    def put(self, topic: keys.Topic, msg: Any) -> None:
        self.s.put(topic.key(NS), messages.encode(msg, topic.msgtype))

    def map(self, grid: np.ndarray) -> None:
        self.put(keys.MAP, messages.occupancy_grid(grid, RES, (0.0, 0.0, 0.0), 1.0))

    def pose(self, p: tuple[float, float, float]) -> None:
        cls = messages.msg_class(keys.POSE.msgtype)
        pwc = messages.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=messages.pose(*p), covariance=np.zeros(36))
        self.put(keys.POSE, cls(header=messages.header(time.time(), "map"), pose=pwc))

    def goal(self, p: tuple[float, float, float], t_s: float, frame: str = "map") -> str:
        msg = messages.msg_class(keys.GOAL.msgtype)(header=messages.header(t_s, frame),
                                                    pose=messages.pose(*p))
        self.put(keys.GOAL, msg)
        st = msg.header.stamp
        return f"{st.sec}.{st.nanosec:09d}"

    def scan(self, wall_ahead_m: float | None) -> None:
        """A scan from the laser (0.15 m ahead of base_link) of a wall across the path
        ``wall_ahead_m`` ahead of base_link (None: nothing in range)."""
        r = np.full(ANGLES.shape, np.inf)
        if wall_ahead_m is not None:
            cos = np.cos(ANGLES)
            with np.errstate(divide="ignore"):
                r = np.where(cos > 0.05, (wall_ahead_m - 0.15) / cos, np.inf)
        cls = messages.msg_class(keys.SCAN.msgtype)
        self.put(keys.SCAN, cls(
            header=messages.header(time.time(), "laser"), angle_min=float(ANGLES[0]),
            angle_max=float(ANGLES[-1]), angle_increment=float(ANGLES[1] - ANGLES[0]),
            time_increment=0.0, scan_time=0.025, range_min=0.06, range_max=10.0,
            ranges=r.astype(np.float32), intensities=np.zeros(0, np.float32)))

    def wait(self, topic: keys.Topic, pred: Callable[[Any], bool], timeout_s: float = 10.0,
             poke: Callable[[], None] | None = None) -> Any:
        q = self.queues[topic.suffix]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if poke is not None:
                poke()
            try:
                msg = q.get(timeout=0.1)
            except queue.Empty:
                continue
            if pred(msg):
                return msg
        raise AssertionError(f"no matching {topic.suffix} within {timeout_s} s")

    def drain(self, topic: keys.Topic) -> None:
        q = self.queues[topic.suffix]
        while not q.empty():
            q.get_nowait()

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


@pytest.fixture
def peer(client: zenoh.Session) -> Iterator[Peer]:
    p = Peer(client)
    yield p
    p.close()


def start_node(stack: StackConfig, peer: Peer, cfg: PlannerNodeConfig) -> PlannerNode:
    node = PlannerNode(stack, cfg)
    node.announce()
    grid = office_like_grid()
    deadline = time.monotonic() + 20.0
    while node.maps_built == 0:  # until the subscription is matched and the map built
        assert time.monotonic() < deadline, "no costmap built"
        peer.map(grid)
        time.sleep(0.05)
    return node


def test_plan_starts_and_ends_at_poses_collision_free_and_control_at_10hz(
    stack: StackConfig, peer: Peer
) -> None:
    node = start_node(stack, peer, fast_config())
    try:
        peer.pose(START)
        peer.scan(None)
        gid = peer.goal(GOAL, 100.0)
        plan = peer.wait(keys.PLAN, lambda m: True, poke=lambda: peer.pose(START))
        xy = np.array([(p.pose.position.x, p.pose.position.y) for p in plan.poses])
        assert plan.header.frame_id == "map"
        assert np.allclose(xy[0], START[:2]) and np.allclose(xy[-1], GOAL[:2])
        cm = node.nav.costmap
        assert cm is not None and cm.inscribed_radius_m == pytest.approx(0.42)  # 0.35 + 0.07
        assert OmplPlanner(costmap=cm).path_valid(xy)
        st = peer.wait(keys.NAV_STATUS, lambda m: m.state == FOLLOWING)
        assert st.goal_id == gid and st.failure == "" and st.recoveries == 0
        peer.drain(keys.CMD_VEL)
        t0 = time.monotonic()
        cmds = [peer.wait(keys.CMD_VEL, lambda m: True) for _ in range(20)]
        rate = 20 / (time.monotonic() - t0)
        assert rate >= 9.0, rate
        assert max(c.linear.x for c in cmds) > 0.0
        assert all(abs(c.linear.x) <= 0.6 and abs(c.angular.z) <= 1.0 for c in cmds)
    finally:
        node.close()


@pytest.mark.parametrize(
    ("pose", "goal", "failure"),
    [
        ((3.5, 3.0, 0.0), GOAL, "start_occupied"),
        (START, (3.5, 3.0, 0.0), "goal_occupied"),
        (START, (6.0, 3.0, 0.0), "no_path"),
    ],
)
def test_typed_failures_are_reported(stack: StackConfig, peer: Peer, pose: Any, goal: Any,
                                     failure: str) -> None:
    node = start_node(stack, peer, fast_config())
    try:
        peer.pose(pose)
        gid = peer.goal(goal, 200.0)
        st = peer.wait(keys.NAV_STATUS, lambda m: m.goal_id == gid and m.state == FAILED,
                       poke=lambda: peer.pose(pose))
        assert st.failure == failure and st.recoveries == 0 and st.message
    finally:
        node.close()


def test_timeout_is_reported_after_a_counted_recovery(stack: StackConfig, peer: Peer) -> None:
    cfg = fast_config(
        global_planner=OmplPlannerConfig(time_budget_s=1e-6, refine_time_s=0.0,
                                            grid_fallback_s=0.0),
        recovery=RecoveryConfig(sequence=(RecoveryAction.REPLAN_WITH_SCAN,), cycles=1),
    )
    node = start_node(stack, peer, cfg)
    try:
        peer.pose(START)
        gid = peer.goal((11.0, 0.75, 0.0), 300.0)
        st = peer.wait(keys.NAV_STATUS, lambda m: m.goal_id == gid and m.state == FAILED,
                       poke=lambda: peer.pose(START))
        assert st.failure == "timeout" and st.recoveries == 1
    finally:
        node.close()


def test_stops_before_obstacle_in_scan_then_recovers_and_cancels(
    stack: StackConfig, peer: Peer, tmp_path: Path
) -> None:
    fast = with_robot(stack, tmp_path, max_speed_mps=0.3, max_accel_mps2=2.0)
    node = start_node(fast, peer, fast_config())
    try:
        peer.pose(START)
        peer.scan(None)
        gid = peer.goal(GOAL, 400.0)
        going = peer.wait(keys.CMD_VEL, lambda m: m.linear.x > 0.25, poke=lambda: peer.scan(None))
        assert going.linear.x <= 0.3  # the robot description's limit, not the default 0.6
        # A wall appears 0.45 m ahead: the robot must brake to a stop ...
        stop = peer.wait(keys.CMD_VEL, lambda m: m.linear.x == 0.0,
                         poke=lambda: peer.scan(0.45))
        assert stop.linear.x == 0.0
        # ... and once blocked for blocked_timeout_s that is a counted recovery.
        st = peer.wait(keys.NAV_STATUS, lambda m: m.goal_id == gid and m.recoveries >= 1,
                       poke=lambda: peer.scan(0.45))
        assert st.state != FAILED or st.failure in ("stuck", "no_path", "start_occupied")
        peer.goal((0.0, 0.0, 0.0), 401.0, frame="cancel")
        peer.wait(keys.NAV_STATUS, lambda m: m.goal_id == gid and m.state == 6)
        # Bad input is counted and dropped, never a crash.
        peer.goal((math.nan, 0.0, 0.0), 402.0)
        peer.goal(GOAL, 403.0, frame="odom")
        peer.s.put(keys.SCAN.key(NS), b"\x00\x01garbage")
        deadline = time.monotonic() + 5.0
        while node.drops.counts["bad_goal"] < 2 or node.drops.counts["malformed"] < 1:
            assert time.monotonic() < deadline, dict(node.drops.counts)
            time.sleep(0.02)
    finally:
        node.close()


def test_config_names_plugins_and_refuses_what_the_robot_describes(tmp_path: Path) -> None:
    def load(planner: dict[str, Any]) -> PlannerNodeConfig:
        path = tmp_path / "stack.yaml"
        path.write_text(yaml.safe_dump({"nodes": {"planner": planner}}))
        return load_stack(path).node_config("planner", PlannerNodeConfig)

    cfg = load({"global_planner": {"plugin": "ompl", "planner": "bitstar"},
                "controller": {"plugin": "dwa", "lookahead_m": 0.5},
                "costmap": {"inscribed_margin_m": 0.1}})
    assert cfg.global_planner.planner is PlannerType.BIT_STAR
    assert cfg.controller.lookahead_m == 0.5 and cfg.costmap.inscribed_margin_m == 0.1
    assert load({}).global_planner.plugin == "ompl" and load({}).controller.plugin == "dwa"
    with pytest.raises(ConfigError, match=r"stack.yaml.*global_planner.plugin must be one of"):
        load({"global_planner": {"plugin": "dijkstra"}})
    for key, section in [("laser_pose", None), ("max_speed_mps", "controller"),
                         ("footprint_length_m", "global_planner"),
                         ("inscribed_radius_m", "costmap")]:
        doc: dict[str, Any] = {key: 1.0} if section is None else {section: {key: 1.0}}
        with pytest.raises(ConfigError, match=f"stack.yaml: unknown key '.*{key}'"):
            load(doc)


def test_a_costmap_the_robot_cannot_have_is_a_config_error(stack: StackConfig, peer: Peer) -> None:
    with pytest.raises(ConfigError, match="inscribed radius"):
        PlannerNode(stack, fast_config(costmap=CostmapConfig(inflation_radius_m=0.2)))
