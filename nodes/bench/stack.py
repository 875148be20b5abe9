"""``fremen-nav bench stack``: the whole stack's pace, measured from outside it.

Runs the demo's stack (every node its own process behind the embedded router) for one
simulated day with two patrols, and measures while the robot patrols:

* the latency from a scan leaving the driver to the pose that uses it: both arrive at an
  outside Zenoh client, which matches them by stamp and takes the wall time between
  (driver → router → localiser → router → client, less driver → router → client);
* the Zenoh hop time of a LaserScan and of a 1M-cell OccupancyGrid between two sessions
  through a router on loopback (half the median round trip of an echo);
* each node's CPU (share of one core) at the demo's rate;
* the stack's achieved real-time factor while patrolling.

A figure is a median of one run; machines are shared, so compare ratios of one run.
"""

from __future__ import annotations

import statistics
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import zenoh

from nodes.apps.demo import NS, DemoConfig, running_stack, stack_doc
from nodes.apps.observer import StackObserver
from nodes.harness import Figure, report
from nodes.runtime import keys, messages
from nodes.runtime.config import ZenohConfig
from nodes.runtime.node import (
    encoding_for,
    free_tcp_port,
    open_router,
    wait_for_nodes,
    wait_until_matched,
    zenoh_config,
)

NODES = ("sim", "driver", "map_server", "localiser", "mapper", "planner", "patrol")


def _scan_msg(t: float) -> Any:
    return messages.msg_class(keys.SCAN.msgtype)(
        header=messages.header(t, "laser"), angle_min=-2.35, angle_max=2.35,
        angle_increment=4.7 / 1080, time_increment=0.0, scan_time=0.025, range_min=0.06,
        range_max=10.0, ranges=np.full(1081, 3.0, np.float32),
        intensities=np.zeros(0, np.float32))


def hop_times(repeats: int = 50) -> dict[str, float]:
    """Median one-way time (ms) of a LaserScan and a 1M-cell map between two sessions
    through a loopback router: half the round trip of an echo."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router((endpoint,))
    zc = ZenohConfig(router_listen=(endpoint,))
    a, b = zenoh.open(zenoh_config(zc)), zenoh.open(zenoh_config(zc))
    out: dict[str, float] = {}
    try:
        for name, topic, payload in (
            ("scan", keys.SCAN, messages.encode(_scan_msg(1.0), keys.SCAN.msgtype)),
            ("grid", keys.MAP, messages.encode(messages.occupancy_grid(
                np.zeros((1000, 1000), np.int8), 0.05, (0.0, 0.0, 0.0), 1.0), keys.MAP.msgtype)),
        ):
            ping, pong = f"bench/{name}/ping", f"bench/{name}/pong"
            got = threading.Event()
            echo_pub = b.declare_publisher(pong)
            def relay(sample: Any, p: Any = echo_pub) -> None:
                p.put(sample.payload)

            def arrived(_sample: Any, e: threading.Event = got) -> None:
                e.set()

            echo = b.declare_subscriber(ping, relay)
            back = a.declare_subscriber(pong, arrived)
            pub = a.declare_publisher(ping, encoding=encoding_for(topic.msgtype))
            wait_until_matched(pub, 10.0)
            rtts = []
            for _ in range(repeats):
                got.clear()
                t0 = time.perf_counter()
                pub.put(payload)
                if got.wait(5.0):
                    rtts.append(time.perf_counter() - t0)
            for x in (echo, back, pub, echo_pub):
                x.undeclare()
            out[name] = 1e3 * statistics.median(rtts) / 2.0 if rtts else float("nan")
    finally:
        a.close()
        b.close()
        router.close()
    return out


class _ScanPoseLatency:
    """Wall time from a scan's arrival to the arrival of the pose with its stamp."""

    def __init__(self, session: zenoh.Session) -> None:
        self._scans: dict[int, float] = {}
        self.latencies: list[float] = []
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber(keys.SCAN.key(NS), self._scan),
                      session.declare_subscriber(keys.POSE.key(NS), self._pose)]

    @staticmethod
    def _stamp_ns(payload: bytes, typ: str) -> int:
        m = messages.decode(payload, typ)
        return int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)

    def _scan(self, s: Any) -> None:
        t = time.perf_counter()
        k = self._stamp_ns(s.payload.to_bytes(), keys.SCAN.msgtype)
        with self._lock:
            self._scans[k] = t
            if len(self._scans) > 2000:
                for old in sorted(self._scans)[:1000]:
                    del self._scans[old]

    def _pose(self, s: Any) -> None:
        t = time.perf_counter()
        k = self._stamp_ns(s.payload.to_bytes(), keys.POSE.msgtype)
        with self._lock:
            t0 = self._scans.get(k)
        if t0 is not None:
            self.latencies.append(t - t0)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def bench_stack(out: Path, quick: bool = False) -> list[Figure]:
    cfg = DemoConfig(out=out, days=1, patrols_per_day=1 if quick else 2, real_time_factor=10.0)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob("office.fremen*"):
        if stale.is_file():
            stale.unlink()
    from nodes.apps.demo import seed_floor_plan

    seed_yaml, anchor_yaml = seed_floor_plan(out)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    doc = stack_doc(cfg, endpoint, seed_yaml, free_tcp_port(), free_tcp_port(), anchor_yaml)
    doc["nodes"].pop("recorder", None)
    import yaml

    config = out / "bench-stack.yaml"
    config.write_text(yaml.safe_dump(doc, sort_keys=False))
    cpu: dict[str, list[float]] = {n: [] for n in NODES}
    with running_stack(config, out / "bench-stack.log"):
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        try:
            wait_for_nodes(session, NS, list(NODES), timeout_s=120.0)
            obs = StackObserver(session, NS)
            lat = _ScanPoseLatency(session)
            procs = {}
            for p in psutil.process_iter(["cmdline"]):
                cl = p.info["cmdline"] or []
                if "nodes.cli" in " ".join(cl) and "node" in cl and str(config) in cl:
                    procs[cl[cl.index("node") + 1]] = p
            for p in procs.values():
                p.cpu_percent(None)
            deadline = time.monotonic() + 600.0
            while time.monotonic() < deadline:
                windows, reports, _ = obs.snapshot()
                if len(reports) >= cfg.patrols:
                    break
                patrolling = bool(windows) and windows[-1].end_s is None
                time.sleep(2.0)
                for name, p in procs.items():
                    c = p.cpu_percent(None)
                    if patrolling:
                        cpu[name].append(c / 100.0)
            rtf = obs.real_time_factor()
            lat.close()
            obs.close()
        finally:
            session.close()
    hops = hop_times(20 if quick else 100)
    ms = [1e3 * v for v in lat.latencies]
    figs = [
        Figure("scan leaving the driver to its pose, median", statistics.median(ms) if ms else
               float("nan"), "ms", "<= 15"),
        Figure("scan to pose, p95", float(np.percentile(ms, 95)) if ms else float("nan"), "ms",
               "-"),
        Figure("Zenoh hop, LaserScan (1081 beams)", hops["scan"], "ms", "-"),
        Figure("Zenoh hop, OccupancyGrid (1M cells)", hops["grid"], "ms", "-"),
        Figure("stack real-time factor while patrolling", rtf, "x", ">= 10"),
    ]
    for name in NODES:
        v = cpu[name]
        figs.append(Figure(f"CPU, {name}", statistics.median(v) if v else float("nan"),
                           "cores", "-"))
    return figs


def main(json_path: str | None, quick: bool = False) -> int:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        figures = bench_stack(Path(tmp), quick)
    return report(f"fremen-nav bench stack{' (quick)' if quick else ''}", "stack", figures,
                  json_path)
