"""End to end in simulation: a door closed in the robot's way.

sim + driver + map_server + localiser + planner as separate node processes. The map
server's seed map is the rasterised office with the fire door between open_office and
seminar_room OPEN; the simulated world has it CLOSED for the whole run (a Wednesday
afternoon, chosen so that ``World.door_states`` says so, with both corridor doors open).
The robot starts in open_office facing the fire door and is sent just beyond it: the
first plan goes through the doorway, the live scan shows the leaf, the planner counts a
recovery (the scan is marked into the costmap) and publishes a new plan round by the
corridor doors (x 22–23 and 31–32), and the goal is reached.
"""

from __future__ import annotations

import math
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from drivers.sim.world import UNKNOWN, rasterise_segments
from fremen import mapio
from nodes.runtime import keys, messages
from nodes.runtime.config import load_stack
from nodes.runtime.messages import goal_id_of
from nodes.runtime.node import free_tcp_port, open_router, wait_for_nodes, zenoh_config
from nodes.runtime.timebase import parse_time
from nodes.runtime.worldfile import load_world

REPO = Path(__file__).resolve().parents[2]
NS = "door"
START_ISO = "2016-03-23T14:00:00"  # a Wednesday: the seminar door is open, the fire door shut
RUN_SIM_S = 600.0  # the world's doors are checked over this much sim time from the start
START_POSE = (26.3, 15.5, 0.0)  # open_office, facing the fire door (x = 28, y 15–16)
GOAL = (29.6, 15.5, 0.0)  # seminar_room, just beyond it
RES = 0.05
RTF = 4.0  # the planner's control loop runs on sim time
WALL_TIMEOUT_S = 75.0
FIRE, OFFICE, SEMINAR = "door_fire", "door_open_office", "door_seminar"
LASER = [0.15, 0.0, 0.0]
RECOVERING, SUCCEEDED, FAILED = 3, 4, 5  # NavStatus.state
NAMES = ["sim", "driver", "map_server", "localiser", "planner"]


def through_fire_door(wps: np.ndarray) -> bool:
    """A waypoint in the fire doorway (x ≈ 28, y 15–16)."""
    return bool(np.any((np.abs(wps[:, 0] - 28.0) < 0.3) & (wps[:, 1] > 14.9)
                       & (wps[:, 1] < 16.1)))


class Stack:
    """The node processes, a router, and a session that records the data."""

    def __init__(self, tmp: Path) -> None:
        robot = yaml.safe_load((REPO / "configs" / "robots" / "scitos_g5.yaml").read_text())
        robot["laser"]["scan_period_s"] = 0.05  # 20 Hz: a lighter load on a small CI box
        robot_path = tmp / "robot.yaml"
        robot_path.write_text(yaml.safe_dump(robot))
        world_path = REPO / "configs" / "office.yaml"
        self.world = world = load_world(world_path)
        self.t0 = parse_time(START_ISO, world.utc_offset_s)
        self.door = {d.name: i for i, d in enumerate(world.doors)}

        # The seed map: the office at t0, but with the fire door's leaf where it is when
        # open (the doorway free), i.e. the map believes the short way is open.
        (ox, oy), shape = world.grid_geometry(RES, margin_m=1.0)
        self.origin = (ox, oy)
        truth = world.rasterise(self.t0, RES, (ox, oy), shape)
        fire = world.doors[self.door[FIRE]]
        segs = world.segments_at(self.t0)
        leaf = np.all(np.isclose(segs, fire.closed_m), axis=1)
        assert leaf.sum() == 1, "the fire door's closed leaf is in the world at t0"
        segs[leaf] = fire.open_m
        background = np.where(truth == UNKNOWN, UNKNOWN, 0).astype(np.int8)
        seed = rasterise_segments(segs, RES, (ox, oy), shape, background=background)
        self.doorway = (slice(int((15.2 - oy) / RES), int((15.8 - oy) / RES)),
                        slice(int((27.9 - ox) / RES), int((28.1 - ox) / RES) + 1))
        assert np.all(truth[self.doorway].max(axis=1) == 100)  # closed in the world
        assert np.all(seed[self.doorway] == 0)  # open on the map
        seed_yaml = tmp / "seed_map.yaml"
        mapio.save_map_yaml(seed, mapio.MapMeta(resolution_m=RES, origin=(ox, oy, 0.0),
                                                free_thresh=0.196), seed_yaml)

        can_port, laser_port = free_tcp_port(), free_tcp_port()
        cfg = {
            "namespace": NS, "robot": str(robot_path), "use_sim_time": True,
            "log_level": "info", "zenoh": {"router_listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]},
            "nodes": {
                "sim": {"world_path": str(world_path), "start_time": START_ISO,
                        "start_pose": list(START_POSE), "real_time_factor": RTF,
                        "can_port": can_port, "laser_port": laser_port},
                "driver": {"can": {"interface": "socketcand", "port": can_port},
                           "laser": {"port": laser_port, "range_max_m": 10.0}},
                "map_server": {"grid_path": str(tmp / "office.fremen"),
                               "seed_map_yaml": str(seed_yaml), "seed_time": START_ISO,
                               "publish_period_s": 2.0},
                "localiser": {"initial_pose": list(START_POSE), "initial_std": [0.1, 0.1, 0.05],
                              "seed": 0, "particles_period_s": -1.0,
                              "mcl": {"motion": {"alpha1": 0.01, "alpha2": 0.005,
                                                 "alpha3": 0.01, "alpha4": 0.005}}},
                # The 1 m corridor doors leave the 0.35 m robot ~0.13 m of play each side:
                # a carrot 1 m ahead (the default, for open space) cuts the doorway's
                # corner on a diagonal approach; a nearer one tracks the plan.
                "planner": {"ompl_seed": 1, "controller": {"lookahead_m": 0.5}},
            },
        }
        self.config = tmp / "stack.yaml"
        self.config.write_text(yaml.safe_dump(cfg))
        stack = load_stack(self.config)
        self.router = open_router(stack.zenoh.router_listen)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.logs = {n: tmp / f"{n}.log" for n in NAMES}
        self._files = [self.logs[n].open("wb") for n in NAMES]
        self.procs = [
            subprocess.Popen([sys.executable, "-m", "nodes.cli", "node", n, "--config",
                              str(self.config)], cwd=REPO, env=env, stdout=f,
                             stderr=subprocess.STDOUT)
            for n, f in zip(NAMES, self._files, strict=True)
        ]
        self.session = zenoh.open(zenoh_config(stack.zenoh))
        self.lock = threading.Lock()
        self.clock = math.nan
        self.truth: list[tuple[float, float, float]] = []  # t, x, y
        self.poses: queue.Queue[Any] = queue.Queue()
        self.statuses: queue.Queue[Any] = queue.Queue()
        self.plans: list[tuple[float, np.ndarray]] = []  # stamp, (N, 3) waypoints
        self.pose_log: list[tuple[float, float, float]] = []  # t, x, y
        self._subs = [
            self.session.declare_subscriber(keys.CLOCK.key(NS), self._on_clock),
            self.session.declare_subscriber(keys.GROUND_TRUTH.key(NS), self._on_truth),
            self.session.declare_subscriber(keys.POSE.key(NS), self._on_pose),
            self.session.declare_subscriber(keys.NAV_STATUS.key(NS), lambda s: self.statuses.put(
                messages.decode(s.payload.to_bytes(), keys.NAV_STATUS.msgtype))),
            self.session.declare_subscriber(keys.PLAN.key(NS), self._on_plan),
        ]
        self.goal_pub = self.session.declare_publisher(keys.GOAL.key(NS))

    def _on_clock(self, sample: Any) -> None:
        m = messages.decode(sample.payload.to_bytes(), keys.CLOCK.msgtype)
        self.clock = messages.stamp_to_s(m.clock)

    def _on_truth(self, sample: Any) -> None:
        m = messages.decode(sample.payload.to_bytes(), keys.GROUND_TRUTH.msgtype)
        with self.lock:
            self.truth.append((messages.stamp_to_s(m.header.stamp), float(m.pose.position.x),
                               float(m.pose.position.y)))

    def _on_pose(self, sample: Any) -> None:
        m = messages.decode(sample.payload.to_bytes(), keys.POSE.msgtype)
        p = m.pose.pose
        self.poses.put(m)
        with self.lock:
            self.pose_log.append((messages.stamp_to_s(m.header.stamp), float(p.position.x),
                                  float(p.position.y)))

    def pose_errors(self) -> np.ndarray:
        """The localiser's position error against the nearest ground truth in time, m."""
        with self.lock:
            tr = np.array(self.truth)
            est = np.array(self.pose_log)
        i = np.clip(np.searchsorted(tr[:, 0], est[:, 0]), 0, len(tr) - 1)
        return np.hypot(est[:, 1] - tr[i, 1], est[:, 2] - tr[i, 2])

    def _on_plan(self, sample: Any) -> None:
        m = messages.decode(sample.payload.to_bytes(), keys.PLAN.msgtype)
        wps = np.array([[p.pose.position.x, p.pose.position.y, messages.yaw_of(p.pose.orientation)]
                        for p in m.poses]).reshape(-1, 3)
        with self.lock:
            self.plans.append((messages.stamp_to_s(m.header.stamp), wps))

    def send_goal(self, pose: tuple[float, float, float]) -> str:
        msg = messages.msg_class(keys.GOAL.msgtype)(
            header=messages.header(self.clock, "map"), pose=messages.pose(*pose))
        self.goal_pub.put(messages.encode(msg, keys.GOAL.msgtype))
        return goal_id_of(msg)

    def tail(self) -> str:
        return "\n".join(f"--- {n}\n" + p.read_text(errors="replace")[-3000:]
                         for n, p in self.logs.items())

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.goal_pub.undeclare()
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for f in self._files:
            f.close()
        self.session.close()
        self.router.close()


def _next(q: queue.Queue[Any], deadline: float, what: str) -> Any:
    try:
        return q.get(timeout=max(0.01, deadline - time.monotonic()))
    except queue.Empty:
        raise AssertionError(f"timed out waiting for {what}") from None


@pytest.mark.system
def test_closed_door_triggers_counted_recovery_and_new_route(tmp_path: Path) -> None:
    wall0 = time.monotonic()
    s = Stack(tmp_path)
    try:
        # The world: the fire door shut and both corridor doors open for the whole run.
        ts = s.t0 + np.arange(0.0, RUN_SIM_S, 5.0)
        states = s.world.door_states(ts)
        assert not states[:, s.door[FIRE]].any()
        assert states[:, s.door[OFFICE]].all() and states[:, s.door[SEMINAR]].all()

        wait_for_nodes(s.session, NS, NAMES, timeout_s=40.0)
        deadline = time.monotonic() + 30.0
        _next(s.poses, deadline, "the localiser's first pose")  # localised on the map
        assert math.isfinite(s.clock)

        # Send the goal until the planner reports on it (goals are not latched).
        gid, first = "", None
        deadline = time.monotonic() + 20.0
        while first is None:
            gid = s.send_goal(GOAL)
            poke = time.monotonic() + 1.0
            while first is None and time.monotonic() < poke:
                st = _next(s.statuses, deadline, "a status for the goal")
                if st.goal_id == gid:
                    first = st
        seen: list[Any] = [first]
        deadline = time.monotonic() + WALL_TIMEOUT_S
        while seen[-1].state not in (SUCCEEDED, FAILED):
            st = _next(s.statuses, deadline, f"the goal's end (last: {seen[-1]})")
            if st.goal_id == gid:
                seen.append(st)
        final = seen[-1]
        with s.lock:
            plans = list(s.plans)
            truth = list(s.truth)
        t_end = truth[-1][0]
        print(f"\ndoor recovery: {final.recoveries} recoveries, {len(plans)} plans, "
              f"{t_end - s.t0:.1f} sim s, {time.monotonic() - wall0:.1f} wall s")
        last = None
        for st in seen:
            key = (st.state, st.recoveries, st.message)
            if key != last:
                t_st = messages.stamp_to_s(st.header.stamp)
                k = min(range(len(truth)), key=lambda j: abs(truth[j][0] - t_st))
                print(f"  +{t_st - s.t0:6.1f} s state "
                      f"{st.state} recoveries {st.recoveries}: {st.message} at truth "
                      f"({truth[k][1]:.2f}, {truth[k][2]:.2f})")
                last = key
        for t, wps in plans:
            print(f"  plan at +{t - s.t0:.1f} s: {len(wps)} waypoints, min y "
                  f"{wps[:, 1].min():.2f}, via fire door {through_fire_door(wps)}")
        err = s.pose_errors()
        print(f"  localiser error: median {np.median(err):.3f} m, max {err.max():.3f} m; "
              f"truth at the end {truth[-1]}")
        assert final.state == SUCCEEDED, (final, s.tail())

        # The world really had the door shut while the robot was out.
        run_ts = np.linspace(s.t0, t_end, 50)
        assert not s.world.door_states(run_ts)[:, s.door[FIRE]].any()

        # The first plan went through the fire door (the map said it was open) ...
        assert plans and through_fire_door(plans[0][1])
        # ... a recovery was counted, and seen as such ...
        counted = [st for st in seen if st.recoveries >= 1]
        assert counted and final.recoveries >= 1
        assert any(st.state == RECOVERING for st in seen), [st.state for st in seen]
        # ... and the plan made then goes round by the corridor, not through the doorway.
        t_rec = messages.stamp_to_s(counted[0].header.stamp)
        after = [wps for t, wps in plans if t >= t_rec - 1e-6]
        assert after, "no plan after the recovery"
        new = after[0]
        assert new[:, 1].min() < 10.5 and not through_fire_door(new)
        assert np.any(np.abs(new[:, 0] - 22.5) < 0.6) and np.any(np.abs(new[:, 0] - 31.5) < 0.6)
        # The robot did so too: it went down into the corridor, never through the doorway,
        # and ended at the goal.
        xy = np.array([(x, y) for _, x, y in truth])
        assert xy[:, 1].min() < 10.5
        assert not np.any((np.abs(xy[:, 0] - 28.0) < 0.35) & (xy[:, 1] > 14.5)
                          & (xy[:, 1] < 16.5))
        assert math.hypot(xy[-1, 0] - GOAL[0], xy[-1, 1] - GOAL[1]) < 0.5
        assert time.monotonic() - wall0 < 90.0
    except BaseException:
        print(s.tail())
        raise
    finally:
        s.close()
