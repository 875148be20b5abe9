"""Shared machinery of the live fault tests: a stack behind ``fremen-nav up`` with its log
in a file, and a probe session that watches the robot and asks each node for its stats."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zenoh

from nodes.runtime import keys, messages
from tests.helpers import REPO, wait_until


@contextlib.contextmanager
def up(config: Path, log: Path, *extra: str) -> Iterator[subprocess.Popen[bytes]]:
    """``fremen-nav up CONFIG`` (the launcher), its output in ``log``; SIGINT at the end."""
    with open(log, "ab") as f:
        proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "up", str(config), *extra],
                                cwd=REPO, stdout=f, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            yield proc
        finally:
            stop(proc)


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Probe:
    """What an outside observer sees: the latest message on each watched key (with the
    wall time it came), every odometry speed, and each node's stats on request."""

    def __init__(self, session: zenoh.Session, ns: str,
                 topics: tuple[keys.Topic, ...] = (keys.CLOCK, keys.ODOM, keys.POSE,
                                                   keys.GROUND_TRUTH, keys.NAV_STATUS)) -> None:
        self.session, self.ns = session, ns
        self.lock = threading.Lock()
        self.latest: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        #: (odom stamp s, |linear speed| m/s): the simulated base's wheel speeds as the
        #: driver reads them off the CAN bus.
        self.speeds: list[tuple[float, float]] = []
        self.statuses: list[Any] = []
        self.goals: list[Any] = []
        self._subs = [session.declare_subscriber(t.key(ns), self._on(t)) for t in topics]

    def _on(self, topic: keys.Topic) -> Any:
        def on_sample(sample: Any) -> None:
            try:
                msg = messages.decode(sample.payload.to_bytes(), topic.msgtype)
            except messages.MessageError:
                return
            with self.lock:
                self.latest[topic.suffix] = msg
                self.counts[topic.suffix] = self.counts.get(topic.suffix, 0) + 1
                if topic is keys.ODOM:
                    self.speeds.append((messages.stamp_to_s(msg.header.stamp),
                                        abs(float(msg.twist.twist.linear.x))))
                elif topic is keys.NAV_STATUS:
                    self.statuses.append(msg)
                elif topic is keys.GOAL:
                    self.goals.append(msg)
        return on_sample

    def get(self, suffix: str) -> Any:
        with self.lock:
            return self.latest.get(suffix)

    def count(self, suffix: str) -> int:
        with self.lock:
            return self.counts.get(suffix, 0)

    def sim_time(self) -> float:
        clock = self.get("clock")
        return math.nan if clock is None else messages.stamp_to_s(clock.clock)

    def truth_xy(self) -> tuple[float, float]:
        p = self.get("ground_truth").pose.position
        return float(p.x), float(p.y)

    def pose_xy(self) -> tuple[float, float]:
        p = self.get("pose").pose.pose.position
        return float(p.x), float(p.y)

    def stats(self, node: str, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """The node's :meth:`Node.stats`, or None when it does not answer."""
        for reply in self.session.get(keys.stats_key(self.ns, node), timeout=timeout_s):
            if reply.ok is not None:
                return dict(json.loads(reply.ok.payload.to_bytes()))
        return None

    def pid(self, node: str) -> int:
        s = self.stats(node)
        assert s is not None, f"{node} does not answer its stats"
        return int(s["pid"])

    def wait_restarted(self, node: str, old_pid: int, timeout_s: float = 40.0) -> int:
        """Block until ``node`` answers again from a process other than ``old_pid``."""
        new: list[int] = []

        def answered() -> bool:
            s = self.stats(node, timeout_s=1.0)
            if s is not None and int(s["pid"]) != old_pid:
                new.append(int(s["pid"]))
                return True
            return False

        wait_until(answered, timeout_s, f"{node} restarted")
        return new[-1]

    def goal(self, x: float, y: float, yaw: float, frame: str = "map") -> str:
        cls = messages.msg_class(keys.GOAL.msgtype)
        msg = cls(header=messages.header(self.sim_time(), frame), pose=messages.pose(x, y, yaw))
        self.session.put(keys.GOAL.key(self.ns), messages.encode(msg, keys.GOAL.msgtype))
        return messages.goal_id_of(msg)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


class MutableLink:
    """A TCP relay on loopback between a client and a device (the driver and the
    simulated laser): while ``silent`` is set it goes on accepting and reading but
    forwards nothing from the device, as a laser whose cable or USB link has gone."""

    def __init__(self, target_port: int) -> None:
        import socket

        self.target_port = target_port
        self.silent = threading.Event()
        self._stop = threading.Event()
        self._server = socket.create_server(("127.0.0.1", 0))
        self._server.settimeout(0.2)
        self.port = int(self._server.getsockname()[1])
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def _accept(self) -> None:
        import socket

        while not self._stop.is_set():
            try:
                client, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                device = socket.create_connection(("127.0.0.1", self.target_port), timeout=5)
            except OSError:
                client.close()
                continue
            for src, dst, mute in ((client, device, False), (device, client, True)):
                t = threading.Thread(target=self._pump, args=(src, dst, mute), daemon=True)
                t.start()
                self._threads.append(t)

    def _pump(self, src: Any, dst: Any, mute: bool) -> None:
        src.settimeout(0.2)
        try:
            while not self._stop.is_set():
                try:
                    data = src.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    break
                if not (mute and self.silent.is_set()):
                    dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.close()

    def close(self) -> None:
        self._stop.set()
        self._server.close()
