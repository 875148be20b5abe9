"""``fremen-nav bench recorder``: what recording and replaying a session cost.

* The recorder's CPU at the demo's rates: the recorder node runs as its own process on an
  embedded router while this process publishes a synthetic patrolling session
  (:mod:`nodes.recording.synthetic`) at ``speedup`` × real time (10×: ~100 scans, ~500
  odometry and ~200 clock messages per wall second, ~1200 messages/s in all). The figure
  is the recorder process's CPU time (user + system, all its threads) per wall second
  while the session plays (target ≤ 1 core), and every message published must be in the
  ``.rrd`` (target 0 dropped).
* The ``.rrd`` size per simulated hour at those message rates, and its raw payload part.
* Replay throughput at ``--fast``: the recording replayed by :class:`nodes.recording.playback.Player`
  to a subscriber in this process; messages delivered per wall second.

:func:`measure_recorder` and :func:`measure_replay` are what ``fremen-nav bench stack``
reuses.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil
import yaml
import zenoh

from nodes.harness import Figure, report
from nodes.recording import synthetic
from nodes.recording.archive import read_archive
from nodes.recording.playback import Player, ReplayOptions, schedule
from nodes.runtime.config import ZenohConfig, load_stack
from nodes.runtime.node import (
    encoding_for,
    free_tcp_port,
    node_stats,
    open_router,
    wait_for_nodes,
    zenoh_config,
)

NS = "bench"
REPO = Path(__file__).resolve().parents[2]


@dataclass
class RecorderRun:
    """What one recorder run measured."""

    cpu_cores: float
    wall_s: float
    sim_s: float
    published: Counter[str] = field(default_factory=Counter)
    recorded: Counter[str] = field(default_factory=Counter)
    rrd_bytes: int = 0
    payload_bytes: int = 0
    rrd_path: str = ""

    @property
    def dropped(self) -> int:
        return sum(max(0, n - self.recorded[k]) for k, n in self.published.items())

    @property
    def rate_hz(self) -> float:
        return sum(self.published.values()) / self.wall_s

    def mib_per_sim_hour(self, nbytes: int) -> float:
        return nbytes / 2**20 / self.sim_s * 3600.0


def measure_recorder(sim_s: float, speedup: float = 10.0, workdir: str | Path | None = None,
                     log: Any = None) -> RecorderRun:
    """Play ``sim_s`` of synthetic session at ``speedup`` × real time into a recorder process."""
    tmp = Path(workdir or tempfile.mkdtemp(prefix="fremen-bench-recorder-"))
    rrd = tmp / "bench.rrd"
    port = free_tcp_port()
    cfg = tmp / "stack.yaml"
    cfg.write_text(yaml.safe_dump({
        "namespace": NS, "use_sim_time": True, "log_level": "warning",
        "zenoh": {"router_listen": [f"tcp/127.0.0.1:{port}"]},
        "nodes": {"recorder": {"rrd_path": str(rrd), "stats_period_s": 0.0}}}))
    stack = load_stack(cfg)
    msgs = list(synthetic.session(sim_s))
    router = open_router(stack.zenoh.router_listen)
    proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "node", "recorder", "--config", str(cfg)],
                            cwd=REPO, stdout=log or subprocess.DEVNULL, stderr=subprocess.STDOUT)
    session = zenoh.open(zenoh_config(stack.zenoh))
    published: Counter[str] = Counter()
    try:
        wait_for_nodes(session, NS, ["recorder"], timeout_s=60)
        pubs = {t.suffix: session.declare_publisher(t.key(NS), encoding=encoding_for(t.msgtype),
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
                for t in {m.topic for m in msgs}}
        deadline = time.monotonic() + 30
        while not all(_matching(p) for p in pubs.values()):
            if time.monotonic() > deadline:
                raise RuntimeError("the recorder's subscription did not reach the bench")
            time.sleep(0.01)
        ps = psutil.Process(proc.pid)
        cpu0 = _cpu(ps)
        wall0 = time.monotonic()
        t0 = msgs[0].t_s
        for m in msgs:
            ahead = wall0 + (m.t_s - t0) / speedup - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            pubs[m.topic.suffix].put(m.payload)
            published[m.topic.key(NS)] += 1
        wall = time.monotonic() - wall0
        cpu = _cpu(ps) - cpu0
        # The last messages may still be on their way through the router when the loop
        # ends; stopping the recorder then would lose them and count them as dropped.
        _wait_received(session, published, timeout_s=30.0)
        for p in pubs.values():
            p.undeclare()
    finally:
        session.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        router.close()
    archive = read_archive(rrd)
    recorded = Counter(m.key for m in archive.messages)
    return RecorderRun(cpu_cores=cpu / wall, wall_s=wall, sim_s=sim_s, published=published,
                       recorded=recorded, rrd_bytes=os.path.getsize(rrd),
                       payload_bytes=sum(len(m.payload) for m in archive.messages), rrd_path=str(rrd))


def _wait_received(session: zenoh.Session, published: Counter[str], timeout_s: float) -> bool:
    """Until the recorder reports (its stats queryable) at least ``published`` messages
    received on every key, or ``timeout_s``; whether it did."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        stats = node_stats(session, NS, "recorder", timeout_s=max(0.1, deadline - time.monotonic()))
        got = (stats or {}).get("keys", {})
        if all(got.get(k, {}).get("received", 0) >= n for k, n in published.items()):
            return True
        time.sleep(0.01)  # between polls of the status, not a guess of the delay
    return False


def _matching(pub: Any) -> bool:
    return bool(pub.matching_status.matching)


def _cpu(p: psutil.Process) -> float:
    t = p.cpu_times()
    return float(t.user + t.system)


def measure_replay(rrd: str | Path, keys_: tuple[str, ...] | None = None) -> tuple[int, float]:
    """Replay ``rrd`` at ``--fast`` (an embedded router, as ``--listen``) to one subscriber
    in another session over loopback TCP; (messages delivered, wall s)."""
    archive = read_archive(rrd)
    opts = ReplayOptions(keys=keys_, fast=True, start_delay_s=10.0)
    events = schedule(archive, opts)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router((endpoint,))
    client = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
    got = [0]
    done = threading.Event()
    lock = threading.Lock()
    n = len(events)

    def on_sample(_s: Any) -> None:
        with lock:
            got[0] += 1
            if got[0] >= n:
                done.set()

    sub = client.declare_subscriber(f"{archive.namespace}/**", on_sample)
    player = Player(router, events, opts)
    try:
        player.wait_for_subscribers(10.0)
        t0 = time.monotonic()
        player.play()
        done.wait(60)
        wall = time.monotonic() - t0
    finally:
        player.close()
        sub.undeclare()
        client.close()
        router.close()
    return got[0], wall


def main(json_path: str | None, quick: bool = False) -> int:
    sim_s = 60.0 if quick else 300.0
    with tempfile.TemporaryDirectory(prefix="fremen-bench-recorder-") as tmp:
        run = measure_recorder(sim_s, 10.0, tmp)
        delivered, wall = measure_replay(run.rrd_path)
    figures = [
        Figure("recorder CPU at 10x the demo's rates", run.cpu_cores, "cores", "<= 1"),
        Figure("messages published per wall second", run.rate_hz, "msgs/s", "-"),
        Figure("messages dropped by the recorder", float(run.dropped), "msgs", "<= 0"),
        Figure(".rrd size per simulated hour", run.mib_per_sim_hour(run.rrd_bytes), "MiB/h", "-"),
        Figure("  of which raw payloads", run.mib_per_sim_hour(run.payload_bytes), "MiB/h", "-"),
        Figure("replay throughput at --fast", delivered / wall, "msgs/s", "-"),
    ]
    meta = {"sim_s": sim_s, "speedup": 10.0, "published": dict(run.published),
            "recorded": dict(run.recorded), "rates_hz_per_sim_s": synthetic.RATES_HZ,
            "replayed_messages": delivered}
    return report(f"fremen-nav bench recorder ({sim_s:.0f} s of a patrolling robot at 10x)",
                  "recorder", figures, json_path, meta)

