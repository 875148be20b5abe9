"""Two "machines" on loopback: two ``fremen-nav up`` launchers, each with its own router on
its own port, the robot's router connected to the server's.

* robot (router B → A): sim, driver, localiser (MCL), planner;
* server (router A): map server, recorder.

Across the routers: every node's liveliness token is seen from either side; the map the
server publishes reaches the robot's localiser (it logs the map in use) and planner; the
localiser's poses and a plan for a goal sent from the server's side come back there;
``fremen-nav status`` on the server's router lists all six nodes, and exits 1 when one it
expects is not running. The recorder on the server writes the robot's messages.
"""

from __future__ import annotations

import queue
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

from fremen import mapio
from nodes.runtime import keys, messages
from nodes.runtime.config import ZenohConfig
from nodes.runtime.node import free_tcp_port, wait_for_nodes, zenoh_config
from nodes.runtime.timebase import parse_time
from nodes.runtime.worldfile import load_world
from tests.helpers import REPO, launched_logged

NS = "two"
START_ISO = "2016-03-07T10:00:00"
DOCK = (0.55, 9.75, 0.0)
GOAL = (3.0, 9.75, 0.0)
RES = 0.05
ROBOT_NODES = ["sim", "driver", "localiser", "planner"]
SERVER_NODES = ["map_server", "recorder"]


def _configs(tmp: Path, a: str, b: str) -> tuple[Path, Path]:
    robot = yaml.safe_load((REPO / "configs" / "robots" / "scitos_g5.yaml").read_text())
    robot["laser"]["scan_period_s"] = 0.05  # 20 Hz: a lighter load on a small CI box
    robot_path = tmp / "robot.yaml"
    robot_path.write_text(yaml.safe_dump(robot))
    world_path = REPO / "configs" / "office.yaml"
    world = load_world(world_path)
    t0 = parse_time(START_ISO, world.utc_offset_s)
    origin, shape = world.grid_geometry(RES, margin_m=1.0)
    seed = tmp / "seed.yaml"
    mapio.save_map_yaml(world.rasterise(t0, RES, origin, shape),
                        mapio.MapMeta(resolution_m=RES, origin=(*origin, 0.0),
                                      free_thresh=0.196), seed)
    common = {"namespace": NS, "robot": str(robot_path), "use_sim_time": True,
              "log_level": "info"}
    server = {**common, "zenoh": {"router_listen": [a]}, "nodes": {
        "map_server": {"grid_path": str(tmp / "office.fremen"), "seed_map_yaml": str(seed),
                       "seed_time": START_ISO, "publish_period_s": 2.0},
        "recorder": {"rrd_path": str(tmp / "server.rrd"), "viewer": "none"},
    }}
    can_port, laser_port = free_tcp_port(), free_tcp_port()
    robot_cfg = {**common, "zenoh": {"router_listen": [b], "router_connect": [a]}, "nodes": {
        "sim": {"world_path": str(world_path), "start_time": START_ISO,
                "start_pose": list(DOCK), "real_time_factor": 1.0,
                "can_port": can_port, "laser_port": laser_port},
        "driver": {"can": {"interface": "socketcand", "port": can_port},
                   "laser": {"port": laser_port, "range_max_m": 10.0, "stamp": "device"}},
        "localiser": {"initial_pose": list(DOCK), "initial_std": [0.1, 0.1, 0.05], "seed": 0,
                      "particles_period_s": -1.0},
        "planner": {"global_planner": {"plugin": "astar", "time_budget_s": 10.0}},
    }}
    paths = tmp / "server_stack.yaml", tmp / "robot_stack.yaml"
    paths[0].write_text(yaml.safe_dump(server))
    paths[1].write_text(yaml.safe_dump(robot_cfg))
    return paths


def _status(endpoint: str, expect: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "nodes.cli", "status", "--connect", endpoint,
                           "--ns", NS, "--expect", ",".join(expect), "--window", "2"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)


def test_robot_and_server_on_two_routers_close_the_loop(tmp_path: Path) -> None:
    a = f"tcp/127.0.0.1:{free_tcp_port()}"
    b = f"tcp/127.0.0.1:{free_tcp_port()}"
    server_cfg, robot_cfg = _configs(tmp_path, a, b)
    logs = tmp_path / "server.log", tmp_path / "robot.log"
    try:
        with launched_logged(server_cfg, logs[0]), launched_logged(robot_cfg, logs[1]):
            _check_loop(a, b)
    except BaseException:
        for log in logs:
            print(f"--- {log.name}\n{log.read_text(errors='replace')[-4000:]}")
        raise
    # The recorder, on the server, wrote what the robot's nodes published.
    rrd = tmp_path / "server.rrd"
    assert rrd.exists() and rrd.stat().st_size > 10_000


def _check_loop(a: str, b: str) -> None:
    on_server = zenoh.open(zenoh_config(ZenohConfig(), connect=(a,)))
    on_robot = zenoh.open(zenoh_config(ZenohConfig(), connect=(b,)))
    got: dict[str, queue.Queue[Any]] = {}
    subs = []

    def listen(session: zenoh.Session, topic: keys.Topic, where: str) -> None:
        q: queue.Queue[Any] = queue.Queue()
        got[f"{where}:{topic.suffix}"] = q
        subs.append(session.declare_subscriber(topic.key(NS), lambda s: q.put(
            messages.decode(s.payload.to_bytes(), topic.msgtype))))

    try:
        listen(on_robot, keys.MAP, "robot")
        for t in (keys.POSE, keys.PLAN, keys.ROSOUT, keys.CLOCK):
            listen(on_server, t, "server")
        # Each side sees every node, its own machine's and the other's.
        wait_for_nodes(on_server, NS, ROBOT_NODES + SERVER_NODES, timeout_s=90)
        wait_for_nodes(on_robot, NS, ROBOT_NODES + SERVER_NODES, timeout_s=30)

        def first(name: str, pred: Any = lambda m: True, timeout_s: float = 60.0) -> Any:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                try:
                    m = got[name].get(timeout=0.5)
                except queue.Empty:
                    continue
                if pred(m):
                    return m
            raise AssertionError(f"nothing matching on {name} within {timeout_s} s")

        grid = first("robot:map")  # the server's map on the robot's router
        assert grid.info.resolution == np.float32(RES)
        first("server:rosout", lambda m: m.name == "localiser" and "in use" in m.msg)
        pose = first("server:pose")  # the robot's localiser, seen on the server
        p = pose.pose.pose.position
        assert np.hypot(p.x - DOCK[0], p.y - DOCK[1]) < 0.3
        # A goal from the server's side: the robot's planner plans on the served map.
        clock = messages.stamp_to_s(first("server:clock").clock)
        goal = messages.msg_class(keys.GOAL.msgtype)(header=messages.header(clock, "map"),
                                                     pose=messages.pose(*GOAL))
        on_server.put(keys.GOAL.key(NS), messages.encode(goal, keys.GOAL.msgtype))
        plan = first("server:plan")
        end = plan.poses[-1].pose.position
        assert np.hypot(end.x - GOAL[0], end.y - GOAL[1]) < 0.05

        ok = _status(a, ROBOT_NODES + SERVER_NODES)
        print(ok.stdout)
        assert ok.returncode == 0, ok.stdout + ok.stderr
        for name in ROBOT_NODES + SERVER_NODES:
            assert f"  {name} [" in ok.stdout, ok.stdout
        assert "pub pose" in ok.stdout and "ok" in ok.stdout.splitlines()[-1]
        missing = _status(a, [*ROBOT_NODES, "mapper"])
        assert missing.returncode == 1 and "mapper: MISSING" in missing.stdout, missing.stdout
    finally:
        for s in subs:
            s.undeclare()
        on_server.close()
        on_robot.close()
