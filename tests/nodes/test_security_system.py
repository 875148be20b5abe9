"""A secure stack: the router admits only the users of the stack's users file, over TLS
with a CA the tests make, and its access rules let only the planner drive the base and
only the mapper write the map (nodes/runtime/security.py, configs/secure/)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from fremen.grid import FremenGrid
from nodes.runtime import keys, messages, security
from nodes.runtime.config import ConfigError, SecurityConfig, ZenohConfig, load_stack
from nodes.runtime.node import ServiceError, call, free_tcp_port, wait_for_nodes, zenoh_config
from tests.helpers import REPO, launched, wait_until, write_stack

pytestmark = pytest.mark.system

NS = "t"
SHAPE = (20, 30)
ORIGIN = (-1.0, -1.5, 0.0)


def office() -> np.ndarray:
    m = np.zeros(SHAPE, np.int8)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = 100
    return m


@pytest.fixture(scope="module")
def secure_stack(tmp_path_factory: pytest.TempPathFactory) -> Any:
    tmp = tmp_path_factory.mktemp("secure")
    users = sorted(["sim", "driver", "map_server", "planner", "mapper", "localiser",
                    *security.OUTSIDE_USERS])
    security.write_users(tmp / "users.txt", users)
    certs = security.make_certificates(tmp / "tls")
    endpoint = f"tls/localhost:{free_tcp_port()}"
    can_port, laser_port = free_tcp_port(), free_tcp_port()
    cfg = write_stack(tmp / "stack.yaml", endpoint, ns=NS, nodes={
        "sim": {"world_path": str(REPO / "configs" / "office.yaml"),
                "start_pose": [5.0, 9.75, 0.0], "can_port": can_port, "laser_port": laser_port},
        "driver": {"can": {"interface": "socketcand", "port": can_port},
                   "laser": {"port": laser_port, "range_max_m": 10.0}},
        "map_server": {"grid_path": str(tmp / "grid.fremen"), "shape_hw": list(SHAPE),
                       "resolution_m": 0.05, "origin": list(ORIGIN),
                       "gate": {"min_observed_cells": 10}},
    })
    doc = yaml.safe_load(cfg.read_text())
    doc["use_sim_time"] = True
    doc["zenoh"]["security"] = {
        "users_file": str(tmp / "users.txt"), "tls_ca_certificate": str(certs["ca"]),
        "tls_router_certificate": str(certs["router_certificate"]),
        "tls_router_private_key": str(certs["router_private_key"])}
    cfg.write_text(yaml.safe_dump(doc))
    stack = load_stack(cfg)
    with launched(cfg) as proc:
        observer = zenoh.open(zenoh_config(stack.zenoh, identity="observer"))
        try:
            wait_for_nodes(observer, NS, ["sim", "driver", "map_server"], timeout_s=60)
            yield stack, observer, proc, tmp
        finally:
            observer.close()


def session_as(stack: Any, user: str | None, password: str | None = None) -> zenoh.Session:
    zc = stack.zenoh
    cfg = zenoh_config(ZenohConfig(router_listen=zc.router_listen, connect_timeout_s=3.0,
                                   security=zc.security), identity=user)
    if password is not None:
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(cfg)


class Truth:
    """The simulator's ground-truth position, as the observer sees it."""

    def __init__(self, session: zenoh.Session) -> None:
        self.xy: tuple[float, float] | None = None
        self._sub = session.declare_subscriber(keys.GROUND_TRUTH.key(NS), self._on)

    def _on(self, sample: Any) -> None:
        p = messages.decode(sample.payload.to_bytes(), keys.GROUND_TRUTH.msgtype).pose.position
        self.xy = (float(p.x), float(p.y))

    def close(self) -> None:
        self._sub.undeclare()


def drive(session: zenoh.Session, seconds: float, v: float = 0.3) -> None:
    vec = messages.msg_class("geometry_msgs/msg/Vector3")
    twist = messages.msg_class(keys.CMD_VEL.msgtype)(linear=vec(x=v, y=0.0, z=0.0),
                                                      angular=vec(x=0.0, y=0.0, z=0.0))
    pub = session.declare_publisher(keys.CMD_VEL.key(NS))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pub.put(messages.encode(twist, keys.CMD_VEL.msgtype))
        time.sleep(0.05)
    pub.undeclare()


def moved(truth: Truth, session: zenoh.Session, seconds: float) -> float:
    wait_until(lambda: truth.xy is not None, 20, "ground truth")
    assert truth.xy is not None
    x0, y0 = truth.xy
    drive(session, seconds)
    time.sleep(1.0)  # the base decelerates; the pose is what it reached
    x1, y1 = truth.xy
    return math.hypot(x1 - x0, y1 - y0)


def test_a_session_without_credentials_or_with_a_wrong_password_cannot_connect(secure_stack):
    stack = secure_stack[0]
    with pytest.raises(zenoh.ZError):
        session_as(stack, None)
    with pytest.raises(zenoh.ZError):
        session_as(stack, "planner", "not-the-password")
    # Plain TCP on the TLS port is refused too.
    plain = ZenohConfig(router_listen=(stack.zenoh.router_listen[0].replace("tls/", "tcp/"),),
                        connect_timeout_s=2.0)
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(plain))


def test_only_the_planner_drives_the_robot(secure_stack):
    stack, observer, _, _ = secure_stack
    truth = Truth(observer)
    try:
        for user in ("observer", "localiser", "mapper", "operator"):
            s = session_as(stack, user)
            try:
                assert moved(truth, s, 1.5) < 0.01, f"{user} moved the robot"
            finally:
                s.close()
        planner = session_as(stack, "planner")
        try:
            assert moved(truth, planner, 1.5) > 0.1
        finally:
            planner.close()
    finally:
        truth.close()


def test_only_the_mapper_writes_the_map(secure_stack):
    stack, observer, _, tmp = secure_stack
    clock: list[float] = []
    sub = observer.declare_subscriber(keys.CLOCK.key(NS), lambda s: clock.append(
        messages.stamp_to_s(messages.decode(s.payload.to_bytes(), keys.CLOCK.msgtype).clock)))
    events: list[Any] = []
    ev = observer.declare_subscriber(keys.MAP_EVENTS.key(NS), lambda s: events.append(s))
    try:
        wait_until(lambda: bool(clock), 20, "the sim clock")
        for user in ("observer", "localiser", "planner"):
            s = session_as(stack, user)
            try:
                t = clock[-1]
                grid = messages.occupancy_grid(office(), 0.05, ORIGIN, t)
                with pytest.raises(ServiceError, match="no reply"):
                    call(s, NS, keys.MAP_INTEGRATE, request=grid, timeout_s=3.0)
                pub = s.declare_publisher(keys.PATROL_MAP.key(NS))
                pub.put(messages.encode(grid, keys.PATROL_MAP.msgtype))
                pub.undeclare()
            finally:
                s.close()
        time.sleep(1.0)
        assert not events, "a map from an unauthorised identity was judged"
        assert not (tmp / "grid.fremen").exists()
        # Reading is open to every identity: the observer may ask for predictions.
        with pytest.raises(ServiceError, match="no map yet"):
            call(observer, NS, keys.MAP_PREDICT, {"t": f"{clock[-1]:.0f}"})
        mapper = session_as(stack, "mapper")
        try:
            t = clock[-1]
            r = call(mapper, NS, keys.MAP_INTEGRATE,
                     request=messages.occupancy_grid(office(), 0.05, ORIGIN, t), timeout_s=10.0)
            assert r.accepted, r.reason
        finally:
            mapper.close()
        assert FremenGrid.load(tmp / "grid.fremen").maps_integrated == 1
    finally:
        sub.undeclare()
        ev.undeclare()


def test_the_access_rules_cover_every_key_and_fail_closed(tmp_path: Path):
    assert set(security.WRITERS) == set(keys.TOPICS), "give every new key its writers"
    assert set(security.SERVERS) == set(keys.SERVICES)
    acl = security.access_control("robot", ["planner", "mapper", "stranger"])
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    granted = {p["subjects"][0]: [k for rid in p["rules"] if rules[rid]["permission"] == "allow"
                                  and "put" in rules[rid]["messages"]
                                  and "ingress" in rules[rid]["flows"]
                                  for k in rules[rid]["key_exprs"]]
               for p in acl["policies"]}
    assert "robot/cmd_vel" in granted["user-planner"]
    assert "robot/cmd_vel" not in granted["user-mapper"]
    assert "robot/patrol_map" in granted["user-mapper"]
    assert granted["user-stranger"] == ["robot/rosout"]
    (tmp_path / "bad.txt").write_text("planner\n")
    with pytest.raises(ConfigError, match="bad.txt:1"):
        security.read_users(tmp_path / "bad.txt")
    (tmp_path / "u.txt").write_text("planner:x\n")
    with pytest.raises(ConfigError, match="no user 'ghost'"):
        security.client_settings(SecurityConfig(users_file=str(tmp_path / "u.txt")), "ghost")


def test_secure_init_writes_private_credentials(tmp_path: Path):
    from nodes.cli import main

    assert main(["secure", "init", str(tmp_path / "s")]) == 0
    users = security.read_users(tmp_path / "s" / "users.txt")
    assert {"planner", "mapper", "observer"} <= set(users)
    assert len(set(users.values())) == len(users)
    assert (tmp_path / "s" / "users.txt").stat().st_mode & 0o077 == 0
    assert (tmp_path / "s" / "ca.pem").read_text().startswith("-----BEGIN CERTIFICATE")

