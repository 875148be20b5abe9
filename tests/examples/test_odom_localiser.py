"""The example localiser (``examples/odom_localiser.py``, zenoh and rosbags only) in its
documented config, ``configs/examples/sim_odom_localiser.yaml``: with the config's
ports and files moved to free ones and a temporary folder, the whole stack runs on it,
the A* planner drives the simulated robot to a goal on its poses, and those poses track
the simulator's ground truth."""

from __future__ import annotations

import queue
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
from nodes.runtime.worldfile import load_world
from tests.helpers import REPO, launched_logged

CONFIG = REPO / "configs" / "examples" / "sim_odom_localiser.yaml"
GOAL = (2.5, 9.75, 0.0)


def _config(tmp: Path) -> tuple[Path, str, str]:
    doc = yaml.safe_load(CONFIG.read_text())
    ns = doc["namespace"]
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    doc["zenoh"]["router_listen"] = [endpoint]
    nodes = doc["nodes"]
    can, laser = free_tcp_port(), free_tcp_port()
    nodes["sim"].update(can_port=can, laser_port=laser)
    nodes["driver"]["can"]["port"] = can
    nodes["driver"]["laser"]["port"] = laser
    world = load_world(REPO / nodes["sim"]["world_path"])
    origin, shape = world.grid_geometry(0.05, margin_m=1.0)
    seed = tmp / "office.yaml"
    mapio.save_map_yaml(world.rasterise(world.start_time_s, 0.05, origin, shape),
                        mapio.MapMeta(resolution_m=0.05, origin=(*origin, 0.0),
                                      free_thresh=0.196), seed)
    nodes["planner"]["global_planner"]["time_budget_s"] = 10.0  # a loaded CI box
    nodes["map_server"].update(grid_path=str(tmp / "office.fremen"), seed_map_yaml=str(seed),
                               publish_period_s=2.0)
    argv = nodes["localiser"]["command"]
    assert argv[:2] == ["python3", "examples/odom_localiser.py"]
    argv[0] = sys.executable
    argv[argv.index("--connect") + 1] = endpoint
    path = tmp / "stack.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path, endpoint, ns


def test_the_documented_config_runs_the_stack_on_the_example(tmp_path: Path) -> None:
    cfg, endpoint, ns = _config(tmp_path)
    log = tmp_path / "up.log"
    try:
        with launched_logged(cfg, log):
            _drive(endpoint, ns)
    except BaseException:
        print(log.read_text(errors="replace")[-4000:])
        raise


def _drive(endpoint: str, ns: str) -> None:
    s = zenoh.open(zenoh_config(ZenohConfig(), connect=(endpoint,)))
    poses: queue.Queue[Any] = queue.Queue()
    truth: list[tuple[float, float, float]] = []
    subs = [
        s.declare_subscriber(keys.POSE.key(ns), lambda smp: poses.put(
            messages.decode(smp.payload.to_bytes(), keys.POSE.msgtype))),
        s.declare_subscriber(keys.GROUND_TRUTH.key(ns), lambda smp: truth.append(_xy_t(
            messages.decode(smp.payload.to_bytes(), keys.GROUND_TRUTH.msgtype)))),
    ]
    try:
        wait_for_nodes(s, ns, ["sim", "driver", "map_server", "localiser", "planner"],
                       timeout_s=90)
        first = poses.get(timeout=60)
        t0 = messages.stamp_to_s(first.header.stamp)
        goal = messages.msg_class(keys.GOAL.msgtype)(header=messages.header(t0, "map"),
                                                     pose=messages.pose(*GOAL))
        s.put(keys.GOAL.key(ns), messages.encode(goal, keys.GOAL.msgtype))
        deadline = time.monotonic() + 90
        last = first
        while last.pose.pose.position.x < GOAL[0] - 0.5:
            assert time.monotonic() < deadline, "the robot did not move on the example's poses"
            last = poses.get(timeout=30)
        t = messages.stamp_to_s(last.header.stamp)
        gt = np.array(truth)
        k = int(np.argmin(np.abs(gt[:, 0] - t)))
        p = last.pose.pose.position
        assert abs(gt[k, 0] - t) < 0.1
        assert np.hypot(p.x - gt[k, 1], p.y - gt[k, 2]) < 0.15  # dead reckoning over ~1.5 m
    finally:
        for sub in subs:
            sub.undeclare()
        s.close()


def _xy_t(msg: Any) -> tuple[float, float, float]:
    return (messages.stamp_to_s(msg.header.stamp), float(msg.pose.position.x),
            float(msg.pose.position.y))
