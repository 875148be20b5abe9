"""Live faults on the real stack: ``fremen-nav up`` (the launcher, which restarts a node
that dies) with sim, driver, map server, localiser and planner as separate processes on
loopback; a node is killed with SIGKILL, as a crash or the OOM killer would.

The simulated base's own command timeout is long (30 s), so only the driver's watchdog can
stop the robot when the planner dies.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from nodes.apps.demo import seed_floor_plan
from nodes.localiser import read_saved_pose
from nodes.runtime import keys, messages
from nodes.runtime.config import load_stack
from nodes.runtime.node import free_tcp_port, wait_for_nodes, zenoh_config
from tests.helpers import REPO, wait_until
from tests.nodes.faults import MutableLink, Probe, stop, up

pytestmark = pytest.mark.system

NS = "f"
START = (5.0, 9.75, 0.0)  # the corridor, facing +x
NAMES = ["sim", "driver", "map_server", "localiser", "planner"]
FOLLOWING, SUCCEEDED = 2, 4
WATCHDOG_S = 0.5
DECEL_MPS2 = 1.0
SLACK_S = 0.6  # process scheduling on a loaded 2-core machine


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Probe, Path, MutableLink]]:
    tmp = tmp_path_factory.mktemp("faults")
    can_port, laser_port = free_tcp_port(), free_tcp_port()
    # The driver reaches the laser through a relay that the laser test can silence.
    relay = MutableLink(laser_port)
    doc: dict[str, Any] = {
        "namespace": NS, "use_sim_time": True, "log_level": "info",
        "zenoh": {"router_listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]},
        "nodes": {
            "sim": {"world_path": str(REPO / "configs" / "office.yaml"),
                    "start_time": "2016-03-09T10:00:00", "start_pose": list(START),
                    "real_time_factor": 1.0, "can_port": can_port, "laser_port": laser_port,
                    "cmd_timeout_s": 30.0},
            "driver": {"can": {"interface": "socketcand", "port": can_port},
                       "laser": {"port": relay.port, "range_max_m": 10.0, "skip": 3}},
            "map_server": {"grid_path": str(tmp / "office.fremen"),
                           "seed_map_yaml": str(seed_floor_plan(tmp)[0]),
                           "seed_time": "2016-03-09T09:00:00", "publish_period_s": 0.0},
            "localiser": {"initial_pose": list(START), "initial_std": [0.05, 0.05, 0.03],
                          "particles_period_s": -1.0, "seed": 0,
                          "pose_path": str(tmp / "localiser.pose")},
            "planner": {"ompl_seed": 1},
        },
    }
    config = tmp / "stack.yaml"
    config.write_text(yaml.safe_dump(doc))
    stack = load_stack(config)
    with up(config, tmp / "stack.log"):
        session = zenoh.open(zenoh_config(stack.zenoh))
        probe = Probe(session, NS)
        try:
            wait_for_nodes(session, NS, NAMES, timeout_s=90)
            wait_until(lambda: probe.get("pose") is not None, 60, "a first pose")
            yield probe, tmp, relay
        finally:
            probe.close()
            session.close()
            relay.close()


def _status(probe: Probe, goal_id: str, state: int) -> bool:
    with probe.lock:
        return any(s.goal_id == goal_id and int(s.state) == state for s in probe.statuses)


def _dist(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def test_killed_planner_the_watchdog_stops_the_base_and_the_launcher_restarts_it(live):
    probe, _, _ = live
    goal = probe.goal(15.0, 9.75, 0.0)
    wait_until(lambda: _status(probe, goal, FOLLOWING), 60, "the planner following its plan")
    with probe.lock:
        probe.speeds.clear()
    wait_until(lambda: any(v > 0.2 for _, v in probe.speeds), 30, "the robot under way")
    pid = probe.pid("planner")
    t_kill = probe.sim_time()
    os.kill(pid, signal.SIGKILL)

    def stopped() -> bool:
        with probe.lock:
            return any(t > t_kill and v < 1e-3 for t, v in probe.speeds)

    wait_until(stopped, 30, "the wheels at rest")
    with probe.lock:
        after = [(t - t_kill, v) for t, v in probe.speeds if t > t_kill]
    v0 = after[0][1]
    rest = next(dt for dt, v in after if v < 1e-3)
    print(f"planner killed at {v0:.2f} m/s: wheels at rest {rest:.2f} s (sim) after the kill")
    # The last command went out up to one control period before the kill: the watchdog
    # zeroes the command 0.5 s after it, then the base brakes at 1 m/s^2.
    assert rest <= WATCHDOG_S + v0 / DECEL_MPS2 + SLACK_S, after[:40]
    new = probe.wait_restarted("planner", pid)
    assert new != pid
    # The new planner takes goals again: the robot gets where it was sent.
    wait_for_nodes(probe.session, NS, ["planner"], timeout_s=30)
    goal = probe.goal(9.0, 9.75, 0.0)
    wait_until(lambda: _status(probe, goal, SUCCEEDED), 60, "the goal reached after the restart")


def test_killed_localiser_resumes_from_its_last_pose(live):
    probe, tmp, _ = live
    # Away from the configured initial pose, so that resuming from it would be wrong.
    goal = probe.goal(11.0, 9.75, 0.0)
    wait_until(lambda: _status(probe, goal, SUCCEEDED), 60, "the robot moved")
    wait_until(lambda: probe.stats("localiser") is not None, 10, "the localiser")
    saved, _, _ = read_saved_pose(tmp / "localiser.pose")
    truth = probe.truth_xy()
    assert _dist(truth, START[:2]) > 3.0
    wait_until(lambda: _dist(tuple(read_saved_pose(tmp / "localiser.pose")[0][:2]), truth)
               < 0.2, 10, "the saved pose where the robot is")
    pid = probe.pid("localiser")
    n = probe.count("pose")
    os.kill(pid, signal.SIGKILL)
    probe.wait_restarted("localiser", pid)
    wait_until(lambda: probe.count("pose") > n + 20, 60, "poses from the new localiser")
    assert _dist(probe.pose_xy(), probe.truth_xy()) < 0.2, (probe.pose_xy(), probe.truth_xy())


def test_a_silent_laser_stops_the_robot_with_the_reason_and_it_goes_on_after(live):
    probe, _, relay = live
    x0 = probe.truth_xy()[0]
    target = 16.0 if x0 < 12.0 else 6.0
    goal = probe.goal(target, 9.75, 0.0 if target > x0 else math.pi)
    with probe.lock:
        probe.speeds.clear()
    wait_until(lambda: any(v > 0.2 for _, v in probe.speeds), 60, "the robot under way")
    t_silent = probe.sim_time()
    relay.silent.set()
    try:
        def held() -> bool:
            with probe.lock:
                return any(s.goal_id == goal and "laser silent" in s.message
                           for s in probe.statuses)

        wait_until(held, 30, "nav/status saying the laser is silent")
        with probe.lock:
            probe.speeds.clear()
        wait_until(lambda: any(v < 1e-3 for _, v in probe.speeds), 30, "the wheels at rest")
        rest_s = next(t for t, v in probe.speeds if v < 1e-3) - t_silent
        x_held = probe.truth_xy()[0]
        print(f"laser silent: wheels at rest {rest_s:.2f} s (sim) after its last scans")
        assert rest_s <= 1.0 + 0.5 + SLACK_S + 1.0  # the scan age limit, braking, the driver
    finally:
        relay.silent.clear()
    wait_until(lambda: _status(probe, goal, SUCCEEDED), 90, "the goal reached once it is back")
    assert abs(probe.truth_xy()[0] - x_held) > 1.0


def test_a_restarted_router_is_rejoined_and_traffic_resumes(tmp_path):
    can_port, laser_port = free_tcp_port(), free_tcp_port()
    doc = {"namespace": "r", "use_sim_time": True,
           "zenoh": {"router_listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]},
           "nodes": {"sim": {"world_path": str(REPO / "configs" / "office.yaml"),
                             "start_pose": list(START), "can_port": can_port,
                             "laser_port": laser_port},
                     "driver": {"can": {"interface": "socketcand", "port": can_port},
                                "laser": {"port": laser_port, "range_max_m": 10.0}}}}
    config = tmp_path / "stack.yaml"
    config.write_text(yaml.safe_dump(doc))
    stack = load_stack(config)
    log = tmp_path / "stack.log"
    router = subprocess.Popen([sys.executable, "-m", "nodes.cli", "router", str(config)],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with up(config, log, "--no-router"):
            session = zenoh.open(zenoh_config(stack.zenoh))
            probe = Probe(session, "r")
            try:
                wait_for_nodes(session, "r", ["sim", "driver"], timeout_s=60)
                pids = {n: probe.pid(n) for n in ("sim", "driver")}
                wait_until(lambda: probe.count("odom") > 10, 30, "odometry")
                router.kill()
                router.wait()
                n = probe.count("odom")
                router = subprocess.Popen(
                    [sys.executable, "-m", "nodes.cli", "router", str(config)], cwd=REPO,
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                # Everyone, this probe included, finds the new router by itself.
                wait_until(lambda: probe.count("odom") > n + 50, 60, "odometry again")
                assert {n: probe.pid(n) for n in ("sim", "driver")} == pids
            finally:
                probe.close()
                session.close()
    finally:
        stop(router)


def test_a_patrol_goes_on_when_its_planner_is_killed_mid_goal(tmp_path):
    can_port, laser_port = free_tcp_port(), free_tcp_port()
    dock = [0.55, 9.75, 0.0]
    doc: dict[str, Any] = {
        "namespace": "p", "use_sim_time": True,
        "zenoh": {"router_listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]},
        "nodes": {
            "sim": {"world_path": str(REPO / "configs" / "office.yaml"),
                    "start_time": "2016-03-09T10:00:00", "real_time_factor": 2.0,
                    "can_port": can_port, "laser_port": laser_port, "cmd_timeout_s": 30.0},
            "driver": {"can": {"interface": "socketcand", "port": can_port},
                       "laser": {"port": laser_port, "range_max_m": 10.0, "skip": 3}},
            "map_server": {"grid_path": str(tmp_path / "office.fremen"),
                           "seed_map_yaml": str(seed_floor_plan(tmp_path)[0]),
                           "seed_time": "2016-03-09T09:00:00", "publish_period_s": 0.0},
            "localiser": {"initial_pose": dock, "initial_std": [0.05, 0.05, 0.03],
                          "particles_period_s": -1.0, "seed": 0},
            "planner": {"ompl_seed": 1},
            "patrol": {"waypoints": [[9.0, 9.75, 0.0], [4.0, 9.75, math.pi]],
                       "schedule": {"times_h": [10.0]}},
        },
    }
    config = tmp_path / "stack.yaml"
    config.write_text(yaml.safe_dump(doc))
    stack = load_stack(config)
    with up(config, tmp_path / "stack.log"):
        session = zenoh.open(zenoh_config(stack.zenoh))
        probe = Probe(session, "p", topics=(keys.CLOCK, keys.ODOM, keys.NAV_STATUS,
                                            keys.GOAL))
        try:
            wait_for_nodes(session, "p", NAMES + ["patrol"], timeout_s=90)
            t0 = time.monotonic()

            def following_waypoint() -> Any:
                with probe.lock:
                    goals = {messages.goal_id_of(g): g for g in probe.goals}
                    for s in probe.statuses:
                        g = goals.get(s.goal_id)
                        if (g is not None and int(s.state) == FOLLOWING
                                and g.header.frame_id == "map"):
                            return g
                return None

            wait_until(lambda: following_waypoint() is not None, 90, "a waypoint under way")
            goal = following_waypoint()
            t_goal = time.monotonic() - t0
            patrol_pid = probe.pid("patrol")
            pid = probe.pid("planner")
            os.kill(pid, signal.SIGKILL)
            probe.wait_restarted("planner", pid)
            t_restart = time.monotonic() - t0

            def resumed() -> bool:
                # The patrol sends the same waypoint again, and the new planner takes it.
                with probe.lock:
                    again = {messages.goal_id_of(g) for g in probe.goals
                             if g.pose == goal.pose and g.header.stamp != goal.header.stamp}
                    return any(s.goal_id in again and int(s.state) in (FOLLOWING, SUCCEEDED)
                               for s in probe.statuses)

            wait_until(resumed, 60, "the waypoint resumed under the new planner")
            print(f"wall s from the nodes up: waypoint under way {t_goal:.1f}, planner back "
                  f"{t_restart:.1f}, waypoint resumed {time.monotonic() - t0:.1f}")
            assert probe.pid("patrol") == patrol_pid
        finally:
            probe.close()
            session.close()
