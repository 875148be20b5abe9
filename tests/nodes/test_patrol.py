"""The patrol node in-process on loopback Zenoh against a scripted navigator."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from nodes.patrol import PatrolNode, PatrolNodeConfig
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.keys import CANCEL_FRAME, DOCK_FRAME
from nodes.runtime.messages import goal_id_of

NS = "t"
DOCK = (0.55, 9.75, 0.0)
WAYPOINTS = ((2.0, 9.75, 0.0), (3.0, 9.75, 0.0), (4.0, 9.75, 0.0))


class FakeNavigator:
    """Answers each goal: jumps the pose there, then reports SUCCEEDED (or FAILED for
    the goals ``fail`` says), with one recovery each; ``hold`` makes it not answer."""

    def __init__(self, session: zenoh.Session, fail: Callable[[Any], bool]) -> None:
        self.s = session
        self.fail = fail
        self.hold = threading.Event()
        self.node: PatrolNode | None = None
        self.goals: queue.Queue[Any] = queue.Queue()
        self.states: queue.Queue[Any] = queue.Queue()
        self.reports: queue.Queue[Any] = queue.Queue()
        self._subs = [
            session.declare_subscriber(keys.GOAL.key(NS), self._on_goal),
            session.declare_subscriber(keys.PATROL_STATE.key(NS), lambda s: self.states.put(
                messages.decode(s.payload.to_bytes(), keys.PATROL_STATE.msgtype))),
            session.declare_subscriber(keys.PATROL_REPORT.key(NS), lambda s: self.reports.put(
                messages.decode(s.payload.to_bytes(), keys.PATROL_REPORT.msgtype))),
        ]

    def put(self, topic: keys.Topic, msg: Any) -> None:
        self.s.put(topic.key(NS), messages.encode(msg, topic.msgtype))

    def pose(self, x: float, y: float) -> None:
        pwc = messages.msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=messages.pose(x, y, 0.0), covariance=np.zeros(36))
        self.put(keys.POSE, messages.msg_class(keys.POSE.msgtype)(
            header=messages.header(time.time(), "map"), pose=pwc))

    def battery(self, fraction: float) -> None:
        cls = messages.msg_class(keys.BATTERY.msgtype)
        nan = float("nan")
        self.put(keys.BATTERY, cls(
            header=messages.header(time.time(), "base_link"), voltage=26.0, temperature=nan,
            current=nan, charge=nan, capacity=nan, design_capacity=nan, percentage=fraction,
            power_supply_status=2, power_supply_health=0, power_supply_technology=0,
            present=True, cell_voltage=np.zeros(0, np.float32),
            cell_temperature=np.zeros(0, np.float32), location="base", serial_number=""))

    def estop(self, on: bool) -> None:
        cls = messages.msg_class(keys.BASE_STATE.msgtype)
        self.put(keys.BASE_STATE, cls(
            header=messages.header(time.time(), "base_link"), motors_enabled=True,
            estop_button=on, estop_latched=on, bumper=False, free_run=False, stall=False,
            bus_error=False, charging=False, docked=False, motor_status_bits=0))

    def _on_goal(self, sample: Any) -> None:
        msg = messages.decode(sample.payload.to_bytes(), keys.GOAL.msgtype)
        self.goals.put(msg)
        if msg.header.frame_id == CANCEL_FRAME or self.hold.is_set():
            return
        p = msg.pose.position
        self.pose(float(p.x), float(p.y))
        self._wait_until_node_sees(float(p.x), float(p.y))
        failed = self.fail(msg)
        cls = messages.msg_class(keys.NAV_STATUS.msgtype)
        self.put(keys.NAV_STATUS, cls(
            header=messages.header(time.time(), "map"), goal_id=goal_id_of(msg),
            state=5 if failed else 4, failure="no_path" if failed else "", recoveries=1,
            message=""))

    def _wait_until_node_sees(self, x: float, y: float, timeout_s: float = 5.0) -> None:
        """Synchronise on the data: the result must not overtake the pose it depends on."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            seen = None if self.node is None else self.node.pose
            if seen is not None and abs(seen[0] - x) < 1e-6 and abs(seen[1] - y) < 1e-6:
                return
            time.sleep(0.005)
        raise AssertionError(f"the patrol node never saw the pose ({x}, {y})")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _get(q: queue.Queue[Any], pred: Callable[[Any], bool], timeout_s: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        msg = q.get(timeout=max(0.01, deadline - time.monotonic()))
        if pred(msg):
            return msg


@pytest.fixture
def cfg() -> PatrolNodeConfig:
    # The robot's dock: DOCK. No map server here: reports go out after a short wait.
    return PatrolNodeConfig(waypoints=WAYPOINTS, step_period_s=0.05, report_wait_s=0.5)


def _start(stack: StackConfig, cfg: PatrolNodeConfig, nav: FakeNavigator) -> PatrolNode:
    nav.pose(*DOCK[:2])
    nav.battery(0.9)
    nav.estop(False)
    node = PatrolNode(stack, cfg)
    nav.node = node
    return node


@pytest.fixture
def nav(client: zenoh.Session) -> Iterator[FakeNavigator]:
    def fail(msg: Any) -> bool:
        return abs(msg.pose.position.x - WAYPOINTS[1][0]) < 1e-6  # the second waypoint

    f = FakeNavigator(client, fail)
    yield f
    f.close()


def test_patrol_visits_skips_failed_waypoint_docks_and_reports(
    stack: StackConfig, cfg: PatrolNodeConfig, nav: FakeNavigator
) -> None:
    node = _start(stack, cfg, nav)
    try:
        st = _get(nav.states, lambda m: m.state == 1)  # UNDOCKING, mapping on
        assert st.mapping and st.patrol_id == 1
        report = _get(nav.reports, lambda m: True, timeout_s=20.0)
        assert report.patrol_id == 1
        assert (report.waypoints_visited, report.waypoints_missed) == (2, 1)
        assert report.recovery_events == 6  # undock, 3 waypoints, pre-dock, dock: one each
        assert report.docked and not report.patrol_map_judged
        assert report.planning_failures == 1  # the no_path waypoint
        # Out to x = 4 and back (the dock pose may be published before the node listens).
        assert 2 * (4.0 - 1.15) - 0.01 <= report.distance_m <= 2 * (4.0 - 0.55) + 0.01
        assert report.average_speed_mps > 0
        idle = _get(nav.states, lambda m: m.state == 0)
        assert not idle.mapping
        sent = []
        while not nav.goals.empty():
            sent.append(nav.goals.get_nowait())
        xs = [round(g.pose.position.x, 2) for g in sent]
        assert xs == [1.15, 2.0, 3.0, 4.0, 1.15, 0.55]
        # Off the charger and onto it: straight moves; the rest: plans.
        assert [g.header.frame_id for g in sent] == ["dock", "map", "map", "map", "map", "dock"]
        assert len({goal_id_of(g) for g in sent}) == len(sent)
    finally:
        node.close()


def test_low_battery_goes_home_and_estop_pauses(
    stack: StackConfig, cfg: PatrolNodeConfig, nav: FakeNavigator
) -> None:
    nav.hold.set()  # the navigator never finishes a goal on its own
    node = _start(stack, cfg, nav)
    try:
        undock = _get(nav.goals, lambda m: True)
        assert undock.header.frame_id == DOCK_FRAME
        nav.estop(True)
        _get(nav.goals, lambda m: m.header.frame_id == CANCEL_FRAME)
        assert _get(nav.states, lambda m: m.state == 5).mapping  # PAUSED, still mapping
        nav.estop(False)
        again = _get(nav.goals, lambda m: m.header.frame_id == DOCK_FRAME)
        assert again.pose.position.x == pytest.approx(undock.pose.position.x)
        assert goal_id_of(again) != goal_id_of(undock)
        nav.battery(0.1)
        home = _get(nav.goals, lambda m: m.header.frame_id == "map")
        assert home.pose.position.x == pytest.approx(undock.pose.position.x)  # the pre-dock pose
        _get(nav.states, lambda m: m.state == 3)  # RETURNING
        nav.hold.clear()
        nav._on_goal(type("S", (), {"payload": type("P", (), {
            "to_bytes": lambda self: messages.encode(home, keys.GOAL.msgtype)})()})())
        dock = _get(nav.goals, lambda m: m.header.frame_id == DOCK_FRAME)
        assert dock.pose.position.x == pytest.approx(DOCK[0])
        nav._on_goal(type("S", (), {"payload": type("P", (), {
            "to_bytes": lambda self: messages.encode(dock, keys.GOAL.msgtype)})()})())
        report = _get(nav.reports, lambda m: True)
        assert report.waypoints_missed == 3 and report.waypoints_visited == 0
    finally:
        node.close()


def test_dock_and_time_zone_come_from_the_robot_and_the_stack(
    stack: StackConfig, nav: FakeNavigator, tmp_path: Any
) -> None:
    import dataclasses

    import yaml

    from nodes.runtime.robot import DEFAULT_ROBOT_PATH
    from planner.patrol import PatrolSchedule

    doc = yaml.safe_load(DEFAULT_ROBOT_PATH.read_text())
    doc["dock"].update(pose=[1.0, 9.75, 0.0], undock_distance_m=0.5)
    robot = tmp_path / "robot.yaml"
    robot.write_text(yaml.safe_dump(doc))
    # An offset that makes it about noon in the stack's time zone, and hours around noon.
    day_s = time.time() % 86400.0
    offset = round((43200.0 - day_s) / 900.0) * 900.0
    local = dataclasses.replace(stack, robot=str(robot), utc_offset_s=offset)
    cfg = PatrolNodeConfig(waypoints=WAYPOINTS, step_period_s=0.05,
                           schedule=PatrolSchedule(start_hour=11.0, end_hour=13.0))
    nav.hold.set()
    node = _start(local, cfg, nav)
    try:
        undock = _get(nav.goals, lambda m: True)
        assert undock.pose.position.x == pytest.approx(1.5)
    finally:
        node.close()


# ------------------------------------------------ end to end, in simulation (processes)


@pytest.mark.system
def test_patrol_completes_in_simulation(tmp_path: Any) -> None:
    """sim + driver + map_server (seeded with the rasterised office) + planner + patrol,
    with the sim's ground truth relayed as the pose: undock, two corridor waypoints,
    dock, one report."""
    import subprocess
    import sys
    from pathlib import Path

    import yaml

    from nodes.bench.planner import office_map_yaml
    from nodes.runtime.config import load_stack
    from nodes.runtime.node import free_tcp_port, open_router, wait_for_nodes, zenoh_config

    repo = Path(__file__).resolve().parents[2]
    ns = "robot"
    seed = office_map_yaml(tmp_path)
    can_port, laser_port = free_tcp_port(), free_tcp_port()
    doc = {
        "namespace": ns, "use_sim_time": True, "log_level": "warning",
        "zenoh": {"router_listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]},
        "nodes": {
            "sim": {"world_path": str(repo / "configs" / "office.yaml"),
                    "start_time": "2016-03-07T06:00:00", "real_time_factor": 2.0,
                    "can_port": can_port, "laser_port": laser_port},
            "driver": {"can": {"interface": "socketcand", "port": can_port},
                       "laser": {"port": laser_port, "range_max_m": 10.0}},
            "map_server": {"grid_path": str(tmp_path / "office.fremen"),
                           "seed_map_yaml": str(seed), "seed_time": "2016-03-07T06:00:00",
                           "publish_period_s": 1.0},
            "planner": {"ompl_seed": 1},
            "patrol": {"waypoints": [[2.5, 9.75, 0.0], [4.0, 9.75, 0.0]],
                       "step_period_s": 0.25},
        },
    }
    path = tmp_path / "stack.yaml"
    path.write_text(yaml.safe_dump(doc))
    stack = load_stack(path)
    router = open_router(stack.zenoh.router_listen)
    names = ["sim", "driver", "map_server", "planner", "patrol"]
    procs = [subprocess.Popen([sys.executable, "-m", "nodes.cli", "node", n, "--config",
                               str(path)], cwd=repo) for n in names]
    session = zenoh.open(zenoh_config(stack.zenoh))
    reports: queue.Queue[Any] = queue.Queue()
    statuses: list[Any] = []
    pose_cls = messages.msg_class(keys.POSE.msgtype)
    pwc_cls = messages.msg_class("geometry_msgs/msg/PoseWithCovariance")

    def relay(sample: Any) -> None:  # the test's pose source: ground truth as the pose
        gt = messages.decode(sample.payload.to_bytes(), keys.GROUND_TRUTH.msgtype)
        msg = pose_cls(header=gt.header, pose=pwc_cls(pose=gt.pose, covariance=np.zeros(36)))
        session.put(keys.POSE.key(ns), messages.encode(msg, keys.POSE.msgtype))

    subs = [
        session.declare_subscriber(keys.GROUND_TRUTH.key(ns), relay),
        session.declare_subscriber(keys.PATROL_REPORT.key(ns), lambda s: reports.put(
            messages.decode(s.payload.to_bytes(), keys.PATROL_REPORT.msgtype))),
        session.declare_subscriber(keys.NAV_STATUS.key(ns), lambda s: statuses.append(
            messages.decode(s.payload.to_bytes(), keys.NAV_STATUS.msgtype))),
    ]
    try:
        wait_for_nodes(session, ns, names, timeout_s=40.0)
        report = reports.get(timeout=90.0)
        failures = [(s.goal_id, s.failure, s.message) for s in statuses if s.failure]
        assert report.waypoints_visited == 2 and report.waypoints_missed == 0, (report, failures)
        assert report.planning_failures == 0
        assert report.distance_m > 2 * (4.0 - 1.15)
        assert 0.05 < report.average_speed_mps <= 0.6
        print(f"\npatrol report: {report.distance_m:.2f} m, {report.average_speed_mps:.3f} m/s,"
              f" {report.recovery_events} recoveries, "
              f"{messages.stamp_to_s(report.end) - messages.stamp_to_s(report.start):.1f} s")
        assert all(s.failure == "" for s in statuses)
    finally:
        for s in subs:
            s.undeclare()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                p.kill()
        session.close()
        router.close()
