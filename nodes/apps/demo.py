"""``fremen-nav demo``: the map server learning a changing office, end to end.

Starts the stack (embedded router + map-server process) on a free loopback port, then
plays a patrolling robot for ``days`` simulated days in the simulator's office: every
two hours it sends the patrol map (rasterised ground truth of the doors, cupboards,
chairs and people at that instant) to ``{ns}/map/integrate``. Half-way it sends one
misregistered map (shifted by 1 m, as after a localisation failure), which the
anomaly gate must reject. Then it asks ``{ns}/map/predict`` for the following week and
scores the FreMEn, averaged and static models against the ground truth on the cells
that change, and writes PNGs of the predictions.

The patrol maps are rasterised ground truth rather than the output of the sim → driver
→ localiser → mapper chain, so the demo measures the map server alone.
"""

from __future__ import annotations

import threading
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

from fremen import mapio
from nodes.runtime import keys, messages
from nodes.runtime.launcher import stack_process
from nodes.runtime.node import call, free_tcp_port
from nodes.runtime.worldfile import load_world

RESOLUTION_M = 0.1
PATROL_PERIOD_S = 2 * 3600.0
NS = "demo"


def _stack_config(out: Path, endpoint: str, shape: tuple[int, int], origin: tuple[float, float]) -> Path:
    cfg = {
        "namespace": NS,
        "log_level": "info",
        "zenoh": {"router_listen": [endpoint]},
        "nodes": {
            "map_server": {
                "grid_path": str(out / "office.fremen"),
                "shape_hw": list(shape),
                "resolution_m": RESOLUTION_M,
                "origin": [origin[0], origin[1], 0.0],
                "publish_period_s": 5.0,
            }
        },
    }
    path = out / "demo-stack.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).strftime("%a %Y-%m-%d %H:%M")


def run_demo(out: Path, days: int = 14) -> int:
    out.mkdir(parents=True, exist_ok=True)
    for stale in [out / "office.fremen", *out.glob("office.fremen.hypotheses/*/*.map")]:
        stale.unlink(missing_ok=True)
    world = load_world()
    origin, shape = world.grid_geometry(RESOLUTION_M, margin_m=1.0)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg_path = _stack_config(out, endpoint, shape, origin)
    log_path = out / "stack.log"
    print(f"fremen-nav demo: the office is {shape[1]}x{shape[0]} cells of {RESOLUTION_M} m; "
          f"stack on {endpoint}, log in {log_path}")
    maps_seen = [0]
    lock = threading.Lock()

    def on_map(_sample: Any) -> None:
        with lock:
            maps_seen[0] += 1

    with open(log_path, "wb") as log, stack_process(cfg_path, ["map_server"], log=log) as session:
        sub = session.declare_subscriber(keys.MAP.key(NS), on_map)
        try:
            return _play(session, world, origin, shape, out, days, maps_seen)
        finally:
            sub.undeclare()


def _integrate(session: zenoh.Session, cells: np.ndarray, origin: tuple[float, float], t: float) -> Any:
    msg = messages.occupancy_grid(cells, RESOLUTION_M, (origin[0], origin[1], 0.0), t)
    return call(session, NS, keys.MAP_INTEGRATE, request=msg, timeout_s=30.0)


def _play(session: zenoh.Session, world: Any, origin: tuple[float, float], shape: tuple[int, int],
          out: Path, days: int, maps_seen: list[int]) -> int:
    t0 = world.start_time_s
    times = t0 + np.arange(0.0, days * 86400.0, PATROL_PERIOD_S)
    accepted = rejected = 0
    changing = np.zeros(shape, dtype=bool)
    first = None
    bad_at = times[len(times) // 2] + 60.0
    bad_rejected = False
    for i, t in enumerate(times):
        truth = world.rasterise(float(t), RESOLUTION_M, origin, shape)
        if first is None:
            first = truth
        changing |= truth != first
        r = _integrate(session, truth, origin, float(t))
        accepted += bool(r.accepted)
        rejected += not r.accepted
        if i % 24 == 0:
            print(f"  patrol {i:4d} {_iso(t)}: {'accepted' if r.accepted else 'REJECTED'} "
                  f"score {r.score:.3f}")
        if t < bad_at <= t + PATROL_PERIOD_S:
            shifted = np.roll(world.rasterise(bad_at, RESOLUTION_M, origin, shape), 10, axis=1)
            r = _integrate(session, shifted, origin, bad_at)
            print(f"  misregistered map {_iso(bad_at)}: "
                  f"{'accepted (!)' if r.accepted else 'rejected'}, score {r.score:.3f}: {r.reason}")
            bad_rejected = not r.accepted
    print(f"integrated {accepted} patrol maps, rejected {rejected}; "
          f"{int(changing.sum())} cells changed at least once")

    # The following week: predictions against the ground truth on the changing cells.
    test_times = times[-1] + 3600.0 + np.arange(0.0, 7 * 86400.0, 5 * 3600.0 + 7 * 60.0)
    models = ("fremen", "averaged", "static")
    errors: dict[str, list[float]] = {m: [] for m in models}
    for t in test_times:
        truth = world.rasterise(float(t), RESOLUTION_M, origin, shape)
        for model in models:
            pred = messages.grid_of(call(session, NS, keys.MAP_PREDICT,
                                         {"t": f"{t:.0f}", "model": model}))[0]
            known = changing & (pred >= 0)
            wrong = (pred[known] >= 50) != (truth[known] >= 50)
            errors[model].append(float(wrong.mean()) if known.any() else float("nan"))
    print("\nprediction error on the changing cells over the following week "
          f"({len(test_times)} test times, 0.5 threshold):")
    for model in models:
        print(f"  {model:<9} {100 * np.nanmean(errors[model]):6.2f} %")

    weekday = t0 + 7 * 86400.0 * (days // 7 + 1) + 4 * 3600.0  # next Monday 10:00
    night = weekday - 86400.0 - 3 * 3600.0  # the Sunday before, 07:00
    for label, t in (("weekday-10h", weekday), ("sunday-07h", night)):
        msg = call(session, NS, keys.MAP_PREDICT, {"t": f"{t:.0f}"})
        cells = messages.grid_of(msg)[0].astype(np.float64)
        p = np.where(cells < 0, np.nan, cells / 100.0)
        mapio.save_probability_png(p, out / f"predicted-{label}.png")
        truth = world.rasterise(float(t), RESOLUTION_M, origin, shape).astype(np.float64)
        mapio.save_probability_png(np.where(truth < 0, np.nan, truth / 100.0),
                                   out / f"truth-{label}.png")
    print(f"\nwrote predicted-*.png and truth-*.png to {out}; {maps_seen[0]} {keys.MAP.key(NS)} "
          "publications seen")
    fremen_err = np.nanmean(errors["fremen"])
    ok = bad_rejected and fremen_err <= min(np.nanmean(errors["static"]), np.nanmean(errors["averaged"]))
    print("demo " + ("passed: the misregistered map was rejected and FreMEn predicted best"
                     if ok else "FAILED its own checks"))
    return 0 if ok else 1
