"""The role contracts (:mod:`nodes.runtime.roles`), held against every implementation of
the swappable roles, each run by ``fremen-nav up`` on loopback Zenoh.

For each implementation: it declares its liveliness token; its description
(``{ns}/@node/{name}/info``) lists only keys its role may read and write, with their
registered types, and every key its role publishes; fed its inputs, it writes its role's
output keys with messages that decode as the registered types; killed, it is restarted
by the launcher (a new pid behind the token) and works again.
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from nodes.runtime import keys, messages, registry, roles
from nodes.runtime.config import ZenohConfig
from nodes.runtime.node import wait_for_nodes, zenoh_config
from nodes.tools.status import node_info
from tests.helpers import REPO, launched_logged, wait_until, write_stack

NS = "c"
RES = 0.1
EXAMPLE = REPO / "examples" / "odom_localiser.py"


def room_grid() -> np.ndarray:
    """An 8 m x 6 m walled room at 0.1 m with a block in the middle."""
    g = np.zeros((60, 80), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[25:35, 35:45] = 100
    return g


class Feeder:
    """The test's side of the bus: typed puts and a queue of every sample per key."""

    def __init__(self, session: zenoh.Session) -> None:
        self.s = session
        self.got: dict[str, queue.Queue[bytes]] = {}
        self._subs: list[Any] = []

    def listen(self, topic: keys.Topic) -> None:
        q: queue.Queue[bytes] = queue.Queue()
        self.got[topic.suffix] = q
        self._subs.append(self.s.declare_subscriber(
            topic.key(NS), lambda smp: q.put(smp.payload.to_bytes())))

    def put(self, topic: keys.Topic, msg: Any) -> None:
        self.s.put(topic.key(NS), messages.encode(msg, topic.msgtype))

    def stamped_pose(self, topic: keys.Topic, p: tuple[float, float, float], t: float) -> None:
        m = messages
        pose = m.pose(*p)
        if topic.msgtype == "geometry_msgs/msg/PoseStamped":
            self.put(topic, m.msg_class(topic.msgtype)(header=m.header(t, "map"), pose=pose))
            return
        cov = np.diag([0.01, 0.01, 0, 0, 0, 0.005]).ravel()
        pwc = m.msg_class("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=cov)
        self.put(topic, m.msg_class(topic.msgtype)(header=m.header(t, "map"), pose=pwc))

    def odom(self, p: tuple[float, float, float], t: float) -> None:
        m = messages
        vec = m.msg_class("geometry_msgs/msg/Vector3")
        self.put(keys.ODOM, m.msg_class(keys.ODOM.msgtype)(
            header=m.header(t, "odom"), child_frame_id="base_link",
            pose=m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
                pose=m.pose(*p), covariance=np.zeros(36)),
            twist=m.msg_class("geometry_msgs/msg/TwistWithCovariance")(
                twist=m.msg_class("geometry_msgs/msg/Twist")(
                    linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36))))

    def scan(self, t: float) -> None:
        """A 270° scan of walls 2 m away all round (enough for a filter to weigh)."""
        angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 271)
        self.put(keys.SCAN, messages.msg_class(keys.SCAN.msgtype)(
            header=messages.header(t, "laser"), angle_min=float(angles[0]),
            angle_max=float(angles[-1]), angle_increment=float(angles[1] - angles[0]),
            time_increment=0.0, scan_time=0.1, range_min=0.06, range_max=10.0,
            ranges=np.full(angles.shape, 2.0, np.float32),
            intensities=np.zeros(0, np.float32)))

    def map(self, t: float) -> None:
        self.put(keys.MAP, messages.occupancy_grid(room_grid(), RES, (0.0, 0.0, 0.0), t))

    def wait(self, topic: keys.Topic, poke: Callable[[], None], timeout_s: float = 60.0) -> Any:
        """The first sample on ``topic`` after draining, decoded as its registered type;
        ``poke`` (re)sends the inputs every 0.2 s until it comes."""
        q = self.got[topic.suffix]
        while not q.empty():
            q.get_nowait()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            poke()
            try:
                return messages.decode(q.get(timeout=0.2), topic.msgtype)
            except queue.Empty:
                continue
        raise AssertionError(f"no {topic.suffix} within {timeout_s} s")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _exercise_localiser(f: Feeder) -> None:
    t = time.time()

    def poke() -> None:
        now = time.time()
        f.put(keys.CLOCK, messages.msg_class(keys.CLOCK.msgtype)(clock=messages.stamp(now)))
        f.map(now)
        f.stamped_pose(keys.INITIAL_POSE, (2.0, 2.0, 0.0), now)
        f.stamped_pose(keys.GROUND_TRUTH, (2.0, 2.0, 0.0), now)
        f.odom((0.0, 0.0, 0.0), now)
        f.scan(now)

    msg = f.wait(keys.POSE, poke)
    assert msg.header.frame_id == "map" and messages.stamp_to_s(msg.header.stamp) >= t - 1
    assert math.isfinite(msg.pose.pose.position.x)
    assert len(f.wait(keys.PARTICLES, poke).poses) >= 1


def _exercise_planner(f: Feeder) -> None:
    goal_t = time.time()

    def poke() -> None:
        now = time.time()
        f.map(now)
        f.stamped_pose(keys.POSE, (1.0, 1.0, 0.0), now)
        f.stamped_pose(keys.GOAL, (7.0, 5.0, 0.0), goal_t)

    plan = f.wait(keys.PLAN, poke)
    xy = np.array([(p.pose.position.x, p.pose.position.y) for p in plan.poses])
    assert plan.header.frame_id == "map"
    assert np.allclose(xy[0], (1.0, 1.0), atol=0.05) and np.allclose(xy[-1], (7.0, 5.0))
    f.wait(keys.NAV_STATUS, poke)
    f.wait(keys.CMD_VEL, poke)


@dataclass(frozen=True)
class Case:
    """One implementation of a role, as a stack config's node section selects it."""

    role: str
    label: str
    section: dict[str, Any]
    exercise: Callable[[Feeder], None]

    @property
    def implementation(self) -> str | None:
        return self.section.get("implementation")

    @property
    def simulation_only(self) -> bool:
        impl = self.implementation
        return impl is not None and registry.spec(self.role, impl).simulation_only


PLANNER_FAST = {"global_planner": {"plugin": "ompl", "time_budget_s": 0.5,
                                   "refine_time_s": 0.05}, "ompl_seed": 1}
CASES = [
    Case("localiser", "mcl", {"implementation": "mcl", "seed": 1}, _exercise_localiser),
    Case("localiser", "ground_truth", {"implementation": "ground_truth", "pose_period_s": 0.0},
         _exercise_localiser),
    Case("localiser", "example_odom",
         {"command": [sys.executable, str(EXAMPLE), "--ns", NS, "--initial-pose", "2,2,0"]},
         _exercise_localiser),
    Case("planner", "navigator_ompl", {"implementation": "navigator", **PLANNER_FAST},
         _exercise_planner),
    Case("planner", "navigator_astar",
         {"implementation": "navigator",
          # A budget for a loaded CI box: the search is pure Python.
          "global_planner": {"plugin": "astar", "time_budget_s": 10.0}},
         _exercise_planner),
]


def test_every_implementation_of_a_swappable_role_has_a_case() -> None:
    for role, impls in registry.IMPLEMENTATIONS.items():
        assert role in roles.ROLES, role
        if len(impls) > 1 or role == "planner":
            covered = {c.implementation for c in CASES if c.role == role}
            assert set(impls) <= covered, (role, set(impls) - covered)
    from planner import plugins

    planner_plugins = {c.section.get("global_planner", {}).get("plugin", "ompl")
                       for c in CASES if c.role == "planner"}
    assert set(plugins.GLOBAL_PLANNERS.names) <= planner_plugins


def test_every_registered_implementation_loads_its_config() -> None:
    for role, impls in registry.IMPLEMENTATIONS.items():
        for name, spec in impls.items():
            cls = spec.config_type()
            assert cls is not None and callable(spec.run_function()), (role, name)
            assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen


def _check_declared(info: dict[str, Any], role: roles.Role, simulation: bool) -> None:
    by_key = {t.key(NS): t for t in keys.TOPICS}
    for key, tp in info["publishes"].items():
        topic = by_key.get(key)
        assert topic is not None and role.may_publish(topic), f"{role.name} writes {key}"
        assert tp == topic.msgtype, (key, tp)
    for key, tp in info["subscribes"].items():
        topic = by_key.get(key)
        assert topic is not None and role.may_read(topic, simulation), f"{role.name} reads {key}"
        assert tp == topic.msgtype, (key, tp)
    missing = {t.key(NS) for t in role.publishes} - set(info["publishes"])
    assert not missing, f"{role.name} does not publish {missing}"
    served = {s.key(NS) for s in role.serves}
    assert served <= set(info.get("serves", {})), served


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
def test_implementation_keeps_its_role_contract_and_survives_a_restart(
        case: Case, tmp_path: Path, endpoint: str) -> None:
    role = roles.role(case.role)
    section = dict(case.section)
    if "command" in section:
        section["command"] = [*section["command"], "--connect", endpoint]
    cfg = write_stack(tmp_path / "stack.yaml", endpoint, {case.role: section}, ns=NS)
    if case.simulation_only:  # on the simulator's clock, which the feeder publishes
        doc = yaml.safe_load(cfg.read_text())
        cfg.write_text(yaml.safe_dump({**doc, "use_sim_time": True}))
    log = tmp_path / "up.log"
    try:
        _run_case(case, role, cfg, log, endpoint)
    except BaseException:
        print(log.read_text(errors="replace")[-4000:])
        raise


def _run_case(case: Case, role: roles.Role, cfg: Path, log: Path, endpoint: str) -> None:
    with launched_logged(cfg, log):
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        feeder = Feeder(session)
        try:
            for t in (*role.publishes, keys.ROSOUT):
                feeder.listen(t)
            wait_for_nodes(session, NS, [case.role], timeout_s=60)
            info = node_info(session, NS, case.role)
            assert info is not None and info["name"] == case.role
            _check_declared(info, role, simulation=case.simulation_only)
            case.exercise(feeder)

            pid = int(info["pid"])
            gone = _token_watch(session, case.role)
            os.kill(pid, signal.SIGKILL)
            gone.wait_deleted(timeout_s=30)
            wait_for_nodes(session, NS, [case.role], timeout_s=60)
            again: dict[str, Any] = {}

            def answered() -> bool:
                again.update(node_info(session, NS, case.role) or {})
                return bool(again) and int(again["pid"]) != pid

            wait_until(answered, timeout_s=30, what="the restarted node's info")
            case.exercise(feeder)
            gone.close()
        finally:
            feeder.close()
            session.close()


class _TokenWatch:
    def __init__(self, session: zenoh.Session, name: str) -> None:
        self.deleted = threading.Event()
        key = keys.liveliness_key(NS, name)

        def on_token(sample: Any) -> None:
            if str(sample.key_expr) == key and sample.kind == zenoh.SampleKind.DELETE:
                self.deleted.set()

        self.sub = session.liveliness().declare_subscriber(key, on_token)

    def wait_deleted(self, timeout_s: float) -> None:
        assert self.deleted.wait(timeout_s), "the killed node's token stayed"

    def close(self) -> None:
        self.sub.undeclare()


def _token_watch(session: zenoh.Session, name: str) -> _TokenWatch:
    return _TokenWatch(session, name)
