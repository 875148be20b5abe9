"""``fremen-nav bench sim``: the simulator's and the device protocols' performance.

* ray-cast time per 1081-beam scan in the office (target <= 1 ms)
* SCIP decode time of a 1081-step MD reply (target <= 0.5 ms)
* CAN frames per second through the socketcand emulator to python-can, on loopback
* the sim's achievable real-time factor with the driver attached (target >= 20x): the
  sim and driver nodes run as processes on an embedded router, the sim is asked for far
  more than it can do, and the rate of ``{ns}/clock`` against the wall clock is measured.

Prints a table and, with ``--json FILE``, writes a list of ``{name, value, unit, target}``.
"""

from __future__ import annotations

import json
import logging
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers import ports, scip
from drivers.scitos_can import ScitosCodec
from drivers.sim.raycast import scan
from drivers.sim.transports import SocketcandServer
from fremen.storage import atomic_write_bytes
from nodes.runtime.worldfile import default_world_path, load_sim_config


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench_raycast(n: int) -> float:
    cfg = load_sim_config()
    w = cfg.world
    rng = np.random.default_rng(0)
    poses = [(0.55 + 38.0 * k / n, 9.75, 0.1 * k) for k in range(n)]
    seg = w.segments_at(w.start_time_s + 5 * 3600)
    scan(seg, poses[0], cfg.laser, rng)
    times = []
    for p in poses:
        t0 = time.perf_counter()
        scan(seg, p, cfg.laser, rng)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def bench_scip_decode(n: int) -> float:
    p = scip.UST_10LX
    md = scip.decode_command(scip.encode_md(p.amin, p.amax))
    rng = np.random.default_rng(0)
    blocks = [scip.encode_scan_reply(md, rng.integers(20, 30000, p.n_steps), k) for k in range(n)]
    dec = scip.ScipStreamDecoder()
    times = []
    for b in blocks:
        t0 = time.perf_counter()
        out = dec.feed(b)
        times.append(time.perf_counter() - t0)
        assert len(out) == 1
    return float(np.median(times)) * 1e3


def bench_can(duration_s: float) -> float:
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    codec = ScitosCodec()
    srv = SocketcandServer(lambda i, d: None)
    bus = ports.open_can_bus(ports.CanPortConfig("socketcand", "vcan0", port=srv.port))
    received = 0
    stop = threading.Event()
    try:
        while srv.raw_clients < 1:
            time.sleep(0.01)
        frame = codec.encode_odometry_pose(1.0, 2.0, 0.3)
        batch = [frame] * 50

        def pump() -> None:
            while not stop.is_set():
                srv.broadcast(batch, time.time())

        t = threading.Thread(target=pump, daemon=True)
        t.start()
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < duration_s:
            if bus.recv(timeout=0.1) is not None:
                received += 1
        elapsed = time.perf_counter() - t0
        stop.set()
        t.join(2.0)
    finally:
        stop.set()
        bus.shutdown()
        srv.close()
    return received / elapsed


def bench_rtf(duration_s: float) -> float:
    import zenoh

    from nodes.runtime import keys, messages
    from nodes.runtime.config import load_stack
    from nodes.runtime.node import open_router, wait_for_nodes, zenoh_config

    can_port, laser_port, zport = _free_port(), _free_port(), _free_port()
    cfg = {
        "namespace": "bench",
        "use_sim_time": True,
        "log_level": "warning",
        "zenoh": {"router_listen": [f"tcp/127.0.0.1:{zport}"]},
        "nodes": {
            "sim": {"world_path": str(default_world_path()), "real_time_factor": 1000.0,
                    "can_port": can_port, "laser_port": laser_port,
                    "start_pose": [5.0, 9.75, 0.0]},
            "driver": {"can": {"port": can_port}, "laser": {"port": laser_port}},
        },
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(yaml.safe_dump(cfg))
        stack = load_stack(path)
        router = open_router(stack.zenoh.router_listen)
        procs = [subprocess.Popen([sys.executable, "-m", "nodes.cli", "node", n, "--config",
                                   str(path)]) for n in ("sim", "driver")]
        session = zenoh.open(zenoh_config(stack.zenoh))
        samples: list[tuple[float, float]] = []
        scans = [0]

        def on_clock(sample: Any) -> None:
            msg = messages.decode(sample.payload.to_bytes(), keys.CLOCK.msgtype)
            samples.append((time.perf_counter(), messages.stamp_to_s(msg.clock)))

        def on_scan(_sample: Any) -> None:
            scans[0] += 1

        subs = [session.declare_subscriber(keys.CLOCK.key("bench"), on_clock),
                session.declare_subscriber(keys.SCAN.key("bench"), on_scan)]
        try:
            wait_for_nodes(session, "bench", ["sim", "driver"], timeout_s=30.0)
            deadline = time.monotonic() + 20.0
            while scans[0] < 5:  # the driver is attached and streaming
                if time.monotonic() > deadline:
                    raise RuntimeError("the driver published no scans")
                time.sleep(0.05)
            samples.clear()
            time.sleep(duration_s)
            (w0, s0), (w1, s1) = samples[0], samples[-1]
            return (s1 - s0) / (w1 - w0)
        finally:
            for s in subs:
                s.undeclare()
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    p.kill()
            session.close()
            router.close()


def main(json_path: str | None, quick: bool = False) -> int:
    rows: list[dict[str, Any]] = [
        {"name": "raycast_1081_beams", "value": bench_raycast(50 if quick else 500),
         "unit": "ms/scan", "target": "<= 1"},
        {"name": "scip_decode_1081_steps", "value": bench_scip_decode(50 if quick else 500),
         "unit": "ms/scan", "target": "<= 0.5"},
        {"name": "socketcand_frames_per_s", "value": bench_can(0.5 if quick else 2.0),
         "unit": "frames/s", "target": ">= 150 (3 frames per 20 ms cycle)"},
        {"name": "sim_real_time_factor_with_driver", "value": bench_rtf(1.5 if quick else 5.0),
         "unit": "x", "target": ">= 20"},
    ]
    print(f"{'benchmark':<36} {'value':>12}  {'unit':<10} target")
    for r in rows:
        print(f"{r['name']:<36} {r['value']:>12.3f}  {r['unit']:<10} {r['target']}")
    if json_path:
        atomic_write_bytes(json_path, json.dumps(rows, indent=2).encode())
        print(f"wrote {json_path}")
    return 0
