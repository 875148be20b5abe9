"""``fremen-nav demo``: the paper's life-long loop, live, over simulated days.

Every node runs as its own process behind the embedded router (``fremen-nav up``): the
simulator (the office and the robot's devices), the driver (CAN base and SCIP laser, the
code that runs on the robot), the localiser, the patrol mapper, the FreMEn map server, the
planner and the patrol executive, and the recorder when it is installed. The patrols run
on a schedule over ``days`` simulated days; while the robot is docked and charging the
simulator warps time to the next hour, so that a week takes minutes.

The loop (§III): at each patrol's start the map server publishes the map predicted for
that time, which the localiser and the planner use; the mapper builds the patrol map at
the localiser's pose; when the robot has docked and stands still, the map server's gate
judges it against the prediction (§III-C) and the grid integrates it (§IV); the next
patrol predicts from the updated model. Nothing is fed from the ground truth: the grid is
seeded with the building's plan (walls and fixed furniture, doors and cupboards drawn
shut, as a plan draws them and as the building stands at night; no chairs, nobody), the
patrol maps are anchored to the plan's fixed walls, and when the doors, cupboards,
chairs and people are open, moved or about is learnt from the robot's own patrol maps.

An observer outside the stack (:mod:`nodes.apps.observer`) measures what the stack
cannot vouch for itself: localisation error against ground truth, the achieved real-time
factor, and, at the end, the prediction error of the FreMEn, averaged and static models
against the simulator's ground truth on the cells that change, at held-out times of the
last day. It writes ``summary.json``, ``demo.png`` (the paper's Fig. 2: predicted maps
for the early morning and the afternoon beside the ground truth) and ``stack.log``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
import zenoh
from scipy import ndimage

from fremen import mapio
from fremen.gate import GateConfig
from fremen.grid import DEFAULT_PERIODS_S
from fremen.storage import atomic_write_bytes
from nodes.apps.observer import StackObserver
from nodes.experiments.gate import PatrolMapRecord, gate_roc, roc_figures
from nodes.harness import Figure, format_table
from nodes.runtime import keys, messages, registry
from nodes.runtime.config import ZenohConfig
from nodes.runtime.lifeline import child_env, stop_child
from nodes.runtime.node import ServiceError, call, free_tcp_port, wait_for_nodes, zenoh_config
from nodes.runtime.robot import Dock, load_robot
from nodes.runtime.timebase import iso, parse_time
from nodes.runtime.worldfile import default_world_path, load_world
from planner.robot import RobotModel

NS = "robot"
RESOLUTION_M = 0.05
#: Patrol times of day (local hours), the first ``patrols_per_day`` of them, sorted:
#: mid-morning and afternoon first (the cupboards are open), then early morning and
#: evening (they are shut).
PATROL_HOURS = (10.0, 15.0, 7.0, 19.0, 12.0, 17.0, 8.0, 21.0)
#: A Wednesday, just before its first patrol (10:00): a week from it has the weekend in
#: its middle and ends on a weekday. The first patrol meets the world roughly as the
#: floor plan draws it; the early-morning one (doors and cupboards shut) comes a day
#: later, when the model has seen the place change.
START = "2016-03-09T09:30:00"
WAYPOINTS = (
    (5.0, 9.75, 0.0),
    (7.5, 7.0, -math.pi / 2),  # office_a, through its door (shut: no_path)
    (13.0, 9.75, 0.0),
    (19.5, 9.75, 0.0),
)
NODE_NAMES = ("sim", "driver", "map_server", "localiser", "mapper", "planner", "patrol")
#: The fault --inject-failure gives a patrol by default: 0.5 m and 10 degrees (§V-C).
DEFAULT_FAULT = (0.5, 0.0, math.radians(10.0))


@dataclass(frozen=True)
class DemoConfig:
    """One run of the demo; see the module docstring.

    Attributes:
        out: where the outputs go.
        days, patrols_per_day: how long, how often.
        seed: the simulator's noise seed (the world's schedules are fixed).
        real_time_factor: what the simulator aims at; the achieved one is measured.
        listen: the embedded router's endpoint (default: a free loopback port).
        inject_failure: patrol ids whose patrol map is built at a knocked pose, with the
            knock (dx_m, dy_m, dyaw_rad).
        start: the simulated start, ISO 8601 in the world's time zone.
    """

    out: Path = Path("out/demo")
    days: int = 7
    patrols_per_day: int = 4
    seed: int = 0
    real_time_factor: float = 12.0
    listen: str | None = None
    inject_failure: tuple[tuple[int, tuple[float, float, float]], ...] = ()
    start: str = START

    def __post_init__(self) -> None:
        if self.days < 1 or not 1 <= self.patrols_per_day <= len(PATROL_HOURS):
            raise ValueError(f"need days >= 1 and 1 <= patrols_per_day <= {len(PATROL_HOURS)}")
        if not self.real_time_factor > 0:
            raise ValueError("real_time_factor must be positive")

    @property
    def patrols(self) -> int:
        return self.days * self.patrols_per_day

    @property
    def hours(self) -> tuple[float, ...]:
        return tuple(sorted(PATROL_HOURS[: self.patrols_per_day]))


def parse_failure(text: str) -> tuple[int, tuple[float, float, float]]:
    """``N`` or ``N:dx,dy,dyaw_deg`` → (patrol id, knock in m, m, rad)."""
    head, _, tail = text.partition(":")
    try:
        pid = int(head)
        if not tail:
            return pid, DEFAULT_FAULT
        dx, dy, dyaw = (float(v) for v in tail.split(","))
    except ValueError:
        raise ValueError(f"--inject-failure {text!r}: use N or N:dx_m,dy_m,dyaw_deg") from None
    if pid < 1:
        raise ValueError("--inject-failure: patrol ids start at 1")
    return pid, (dx, dy, math.radians(dyaw))


# ---------------------------------------------------------------------- the stack
def stack_doc(cfg: DemoConfig, endpoint: str, seed_yaml: Path, can_port: int,
              laser_port: int, anchor_yaml: Path | None = None) -> dict[str, Any]:
    """The stack config: every node, sim time, the plan with its doors shut as the seed
    (``seed_yaml``) and the floor plan's fixed walls as the mapper's anchor
    (``anchor_yaml``, by default the seed)."""
    out = cfg.out.resolve()
    start_s = parse_time(cfg.start, load_world().utc_offset_s)
    nodes: dict[str, Any] = {
        "sim": {
            "world_path": str(default_world_path()), "start_time": cfg.start,
            "real_time_factor": cfg.real_time_factor, "seed": cfg.seed,
            "can_port": can_port, "laser_port": laser_port,
            # Docked and idle for 20 s, and 3 s of wall time (the patrol map has gone to
            # the map server), with no patrol under way: jump to the next patrol time.
            "warp_when_docked_s": 86400.0, "warp_idle_s": 20.0, "warp_idle_wall_s": 3.0,
            "warp_hours": list(cfg.hours),
        },
        "driver": {
            "can": {"interface": "socketcand", "host": "127.0.0.1", "port": can_port},
            # Nobody is there to reset a bump during a simulated week.
            "bumper_reset_after_s": 5.0,
            "laser": {"kind": "scip", "host": "127.0.0.1", "port": laser_port,
                      "range_max_m": 10.0, "stamp": "device", "skip": 3},
        },
        # Eq. (2)'s persistence off: it models a state that lasts an exponentially
        # distributed time, while these doors open and shut on a timetable. Three hours
        # after the 07:00 patrol saw office_a's door shut, it still held the 10:00
        # prediction at p 0.7-0.9, so the planner found no way in on every 10:00 patrol
        # of the training run (seed 1), though the door is open then on 85 % of days;
        # its held-out error there was 0.42 with it and 0.41 without.
        "map_server": {
            "grid_path": str(out / "office.fremen"), "seed_map_yaml": str(seed_yaml),
            "seed_time": iso(start_s - 3600.0, load_world().utc_offset_s),
            "persistence": False,
        },
        "localiser": {"initial_pose": list(load_robot().dock.pose),
                      "initial_std": [0.05, 0.05, 0.03], "recent_obstacles_s": 86400.0},
        # The floor plan is also the structure that never changes: the patrol maps are
        # anchored to its walls (fremen.mapping.patrol).
        "mapper": {"mode": "patrol", "max_usable_range_m": 5.0,
                   "anchor_map_yaml": str(anchor_yaml or seed_yaml),
                   "pose_faults": {pid: list(k) for pid, k in cfg.inject_failure}},
        "planner": {"ompl_seed": cfg.seed + 1},
        "patrol": {"waypoints": [list(w) for w in WAYPOINTS],
                   # The run's patrols and no more: the figures are the table's.
                   "schedule": {"times_h": list(cfg.hours), "grace_s": 1800.0,
                                "until_s": schedule_end_s(cfg, start_s, load_world().utc_offset_s)},
                   "report_wait_s": 120.0},
    }
    if "recorder" in registry.NODES:
        nodes["recorder"] = {"rrd_path": str(out / "demo.rrd")}
    return {"namespace": NS, "utc_offset_s": load_world().utc_offset_s, "use_sim_time": True,
            "log_level": "info", "zenoh": {"router_listen": [endpoint]}, "nodes": nodes}


@contextlib.contextmanager
def running_stack(config: Path, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``fremen-nav up CONFIG`` as a child process; SIGINT (like Ctrl-C) at the end."""
    with open(log, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "up", str(config)],
                                stdout=f, stderr=subprocess.STDOUT,
                                env=child_env(PYTHONUNBUFFERED="1"))
        try:
            yield proc
        finally:
            stop_child(proc, signal.SIGINT, timeout_s=30)


class Progress:
    """One status line: on a terminal rewritten in place, otherwise every ``every_s``."""

    def __init__(self, every_s: float = 15.0) -> None:
        self.tty = sys.stderr.isatty()
        self.every_s = every_s
        self._last = -math.inf

    def show(self, text: str, force: bool = False) -> None:
        now = time.monotonic()
        if self.tty:
            sys.stderr.write("\r" + text[:160].ljust(160))
            sys.stderr.flush()
        elif force or now - self._last >= self.every_s:
            sys.stderr.write(text + "\n")
            sys.stderr.flush()
            self._last = now

    def done(self) -> None:
        if self.tty:
            sys.stderr.write("\n")


def schedule_end_s(cfg: DemoConfig, start_s: float, utc_offset_s: float) -> float:
    """The start of the first patrol slot after the run's ``days × patrols_per_day``
    (Unix s): no patrol starts from then on, so that no map the table does not show is
    integrated while the run is scored."""
    n = cfg.days * cfg.patrols_per_day
    local0 = start_s + utc_offset_s
    day0 = math.floor(local0 / 86400.0) * 86400.0
    slots: list[float] = []
    k = 0
    while len(slots) <= n:
        slots += [t for h in cfg.hours if (t := day0 + k * 86400.0 + h * 3600.0) >= local0]
        k += 1
    return slots[n] - utc_offset_s


# ---------------------------------------------------------------------- evaluation
def held_out_times(cfg: DemoConfig, start_s: float, utc_offset_s: float) -> list[float]:
    """Every hour and a half of the last day's 06:00-21:00, off the patrol times."""
    local0 = start_s + utc_offset_s
    last_day = math.floor(local0 / 86400.0) * 86400.0 + (cfg.days - 1) * 86400.0
    hours = [h + 0.5 for h in range(6, 21)]
    return [last_day + h * 3600.0 - utc_offset_s for h in hours if h not in cfg.hours]


def prediction_errors(session: zenoh.Session, times: list[float], world: Any,
                      origin: tuple[float, float], shape: tuple[int, int],
                      observed: npt.NDArray[np.bool_] | None) -> dict[str, float]:
    """Mean |p − s| per model on the cells whose true state changes over ``times`` and
    that the patrols have seen (a room never entered cannot be learnt, by any model)."""
    truth = np.stack([world.rasterise(t, RESOLUTION_M, origin, shape) for t in times])
    inside = np.all(truth >= 0, axis=0)
    occ = truth == 100
    changing = inside & occ.any(axis=0) & ~occ.all(axis=0)
    if observed is not None:
        changing &= observed
    out: dict[str, float] = {"changing_cells": float(changing.sum())}
    for model in ("fremen", "averaged", "static"):
        errs = []
        for t, s in zip(times, occ, strict=True):
            cells = messages.grid_of(call(session, NS, keys.MAP_PREDICT,
                                          {"t": f"{t:.0f}", "model": model}, timeout_s=30.0))[0]
            p = np.where(cells >= 0, cells / 100.0, 0.5)
            errs.append(np.abs(p[changing] - s[changing]).mean())
        out[model] = float(np.mean(errs))
    return out


def reachable(grid: npt.NDArray[np.int8], resolution_m: float, origin: tuple[float, float],
              a_xy: tuple[float, float], b_xy: tuple[float, float], radius_m: float) -> bool:
    """Whether a disc of ``radius_m`` can move from ``a_xy`` to ``b_xy`` (m, map frame)
    on an OccupancyGrid ``grid`` (cell (0, 0)'s corner at ``origin``; 100 occupied, -1
    unknown, both blocking): both centres in one 8-connected region of the cells farther
    than ``radius_m`` from every blocking cell's centre."""
    g = np.asarray(grid)
    clear = ndimage.distance_transform_edt(~((g >= 100) | (g < 0))) * resolution_m > radius_m
    labels, _ = ndimage.label(clear, structure=np.ones((3, 3), dtype=bool))
    h, w = g.shape
    cells = []
    for x, y in (a_xy, b_xy):
        c = int(math.floor((x - origin[0]) / resolution_m))
        r = int(math.floor((y - origin[1]) / resolution_m))
        if not (0 <= r < h and 0 <= c < w) or labels[r, c] == 0:
            return False
        cells.append(int(labels[r, c]))
    return cells[0] == cells[1]


def waypoint_outcomes(obs: StackObserver, world: Any, origin: tuple[float, float],
                      shape: tuple[int, int], radius_m: float) -> list[dict[str, Any]]:
    """Every patrol waypoint goal the observer saw end: reached, or failed and whether it
    was reachable in the simulator's world (:func:`reachable`, from the robot's true
    position) both when the goal was sent and when it failed. A waypoint reachable
    throughout and missed is the stack's failure; one behind a door shut at either time
    is not."""
    out = []
    for (gid, t0, x, y, _frame), end in obs.goal_outcomes():
        if end is None or not any(math.hypot(x - w[0], y - w[1]) < 0.01 for w in WAYPOINTS):
            continue
        state, failure, recoveries, t1 = end
        row: dict[str, Any] = {"goal_id": gid, "t": t0, "end": t1, "x": x, "y": y,
                               "reached": state == 4, "failure": failure,
                               "recoveries": recoveries, "reachable": True}
        if state != 4:
            for t in (t0, t1):
                at = obs.truth_at(t)
                truth = world.rasterise(t, RESOLUTION_M, origin, shape)
                if at is None or not reachable(truth, RESOLUTION_M, origin, at, (x, y),
                                               radius_m):
                    row["reachable"] = False
                    break
        out.append(row)
    return out


def figure_png(session: zenoh.Session, path: Path, times: tuple[float, float], world: Any,
               origin: tuple[float, float], shape: tuple[int, int], utc_offset_s: float) -> None:
    """The paper's Fig. 2: predictions for an early morning and an afternoon (top) and the
    ground truth at those times (bottom). Grey is the probability of occupancy (black:
    certainly occupied), light blue unknown."""
    from PIL import Image, ImageDraw

    tiles = []
    for t in times:
        cells = messages.grid_of(call(session, NS, keys.MAP_PREDICT, {"t": f"{t:.0f}"},
                                      timeout_s=30.0))[0]
        tiles.append(("FreMEn prediction", t, cells))
    for t in times:
        tiles.append(("ground truth", t, world.rasterise(t, RESOLUTION_M, origin, shape)))
    h, w = shape
    label_h = 18
    img = Image.new("RGB", (2 * w, 2 * (h + label_h)), "white")
    draw = ImageDraw.Draw(img)
    for k, (what, t, cells) in enumerate(tiles):
        c = np.asarray(cells, dtype=np.int32)
        grey = np.where(c >= 0, 255 - np.clip(c, 0, 100) * 255 // 100, 0).astype(np.uint8)
        rgb = np.stack([grey] * 3, axis=-1)
        rgb[cells < 0] = (200, 225, 245)
        tile = Image.fromarray(np.flipud(rgb), "RGB")  # row 0 is the map's bottom
        x, y = (k % 2) * w, (k // 2) * (h + label_h)
        img.paste(tile, (x, y + label_h))
        draw.text((x + 4, y + 3), f"{what}, {iso(t, utc_offset_s)}", fill="black")
    tmp = path.with_suffix(".tmp.png")
    img.save(tmp)
    os.replace(tmp, path)


# ---------------------------------------------------------------------- the run
def on_charger(obs: StackObserver, t: float, dock: Dock | None = None) -> bool:
    """Whether the robot truly stood on the charger's contacts at ``t`` (sim s): its
    ground-truth pose within the robot description's dock tolerances. A patrol that
    reports itself docked is checked against this, since the report trusts the
    contacts' last word and the robot may have slid off them since. ``dock``: the
    robot description's (default: the default robot's)."""
    dock = dock or load_robot().dock
    p = obs.truth_pose_at(t)
    if p is None:
        return False
    dyaw = math.remainder(p[2] - dock.pose[2], 2.0 * math.pi)
    return (math.hypot(p[0] - dock.pose[0], p[1] - dock.pose[1]) <= dock.tolerance_m
            and abs(dyaw) <= dock.yaw_tolerance_rad)


def patrol_rows(obs: StackObserver, settle_s: float = 1.0) -> list[dict[str, Any]]:
    """One row per patrol report. ``docked`` needs both the report's word and the robot
    on the charger by ground truth ``settle_s`` after the patrol's end."""
    windows, reports, _ = obs.snapshot()
    dock = load_robot().dock
    rows = []
    for r in sorted(reports, key=lambda r: r.patrol_id):
        t0, t1 = messages.stamp_to_s(r.start), messages.stamp_to_s(r.end)
        e = obs.errors_between(t0, t1)
        rows.append({
            "patrol": int(r.patrol_id), "start": t0, "end": t1,
            "distance_m": float(r.distance_m), "speed_mps": float(r.average_speed_mps),
            "recoveries": int(r.recovery_events), "visited": int(r.waypoints_visited),
            "missed": int(r.waypoints_missed),
            "err_p50_m": float(np.percentile(e, 50)) if e.size else math.nan,
            "err_p95_m": float(np.percentile(e, 95)) if e.size else math.nan,
            "err_max_m": float(e.max()) if e.size else math.nan,
            "poses": int(e.size),
            "map_judged": bool(r.patrol_map_judged), "map_accepted": bool(r.patrol_map_accepted),
            "map_score": float(r.patrol_map_score), "map_result": str(r.patrol_map_result),
            "docked": bool(r.docked) and on_charger(obs, t1 + settle_s, dock),
            "docked_reported": bool(r.docked), "map_used": str(r.map_used),
            "bumps": len(obs.bumps(t0, t1)),
        })
    return rows


def format_rows(rows: list[dict[str, Any]], utc_offset_s: float) -> str:
    head = (f"{'#':>3} {'start':<20}{'dist m':>7}{'m/s':>6}{'rec':>4}{'vis':>4}{'mis':>4}"
            f"{'p50 cm':>7}{'p95 cm':>7}{'bump':>5} {'patrol map':<22}{'docked':>7}")
    lines = [head]
    for r in rows:
        verdict = ("accepted" if r["map_accepted"] else "REJECTED") if r["map_judged"] else "-"
        lines.append(
            f"{r['patrol']:>3} {iso(r['start'], utc_offset_s)[:16]:<20}{r['distance_m']:>7.1f}"
            f"{r['speed_mps']:>6.2f}{r['recoveries']:>4}{r['visited']:>4}{r['missed']:>4}"
            f"{100 * r['err_p50_m']:>7.1f}{100 * r['err_p95_m']:>7.1f}{r.get('bumps', 0):>5} "
            f"{verdict + ' ' + format(r['map_score'], '.3f'):<22}"
            f"{'yes' if r['docked'] else 'NO':>7}")
    return "\n".join(lines)


def summary_figures(cfg: DemoConfig, rows: list[dict[str, Any]], obs: StackObserver,
                    pred: dict[str, float],
                    waypoints: list[dict[str, Any]] | None = None) -> list[Figure]:
    injected = {pid for pid, _ in cfg.inject_failure}
    normal = [r for r in rows if r["patrol"] not in injected]
    faulty = [r for r in rows if r["patrol"] in injected]
    all_err = np.concatenate([obs.errors_between(r["start"], r["end"]) for r in rows]) \
        if rows else np.zeros(0)
    missed = sum(1 for r in rows if r["missed"] > 0)
    figs = [
        Figure("patrols completed", float(len(rows)), "", f">= {cfg.patrols}"),
        Figure("localisation error p95, all patrols",
               float(np.percentile(all_err, 95)) if all_err.size else math.nan, "m", "<= 0.1"),
        Figure("localisation error max, all patrols",
               float(all_err.max()) if all_err.size else math.nan, "m", "<= 0.25"),
        Figure("patrols docked",
               100.0 * float(np.mean([r["docked"] for r in rows])) if rows else 0.0,
               "%", ">= 100"),
        Figure("normal patrol maps accepted",
               100.0 * float(np.mean([r["map_accepted"] for r in normal])) if normal else math.nan,
               "%", ">= 95"),
        Figure("patrols with a waypoint missed", float(missed), "", "-"),
        # Contacts: a person walking into the robot is one too, so no target of 0.
        Figure("bumper contacts while patrolling", float(sum(r.get("bumps", 0) for r in rows)),
               "", "-"),
        Figure("achieved real-time factor while patrolling", obs.real_time_factor(), "x",
               ">= 10"),
    ]
    if waypoints is not None:
        shut = [w for w in waypoints if not w["reached"] and not w["reachable"]]
        figs += [
            Figure("waypoints missed though reachable",
                   float(sum(1 for w in waypoints if not w["reached"] and w["reachable"])),
                   "", "<= 0"),
            Figure("waypoints missed behind a shut door", float(len(shut)), "", "-"),
            # The navigator's design: one replan with the scan and one wait, then no_path.
            Figure("recoveries before an unreachable waypoint failed, most",
                   float(max((w["recoveries"] for w in shut), default=0)), "", "<= 2"),
        ]
    if faulty:
        figs.append(Figure("injected failures rejected",
                           100.0 * float(np.mean([not r["map_accepted"] for r in faulty])), "%",
                           ">= 100"))
    if pred:
        figs += [
            Figure("changing cells: FreMEn prediction error", pred["fremen"], "", "-"),
            Figure("changing cells: averaged map error", pred["averaged"], "", "-"),
            Figure("changing cells: static map error", pred["static"], "", "-"),
            Figure("FreMEn error / static error", pred["fremen"] / pred["static"], "", "<= 0.75"),
            Figure("FreMEn error / averaged error", pred["fremen"] / pred["averaged"], "",
                   "<= 1"),
        ]
    return figs


def gate_calibration(cfg: DemoConfig, obs: StackObserver, world: Any, seed_yaml: Path,
                     start_s: float) -> list[Figure]:
    """The gate's ROC on this run's own patrol maps (:mod:`nodes.experiments.gate`),
    leaving out the patrols whose maps were knocked on purpose; the maps are kept in
    ``patrol_maps.npz`` for a calibration of one's own."""
    injected = {pid for pid, _ in cfg.inject_failure}
    _, reports, _ = obs.snapshot()
    ends = {round(messages.stamp_to_s(r.end), 3): int(r.patrol_id) for r in reports}
    maps = obs.maps()
    keep = [(t, c) for t, c in maps if ends.get(round(t, 3)) not in injected]
    if len(keep) < 4:
        return []
    seed, meta = mapio.load_map_yaml(seed_yaml)
    dock = load_robot().dock.pose
    np.savez_compressed(cfg.out / "patrol_maps.tmp.npz", times=np.array([t for t, _ in keep]),
                        cells=np.stack([c for _, c in keep]), seed=seed,
                        seed_t=start_s - 3600.0, dock=np.array(dock),
                        resolution=meta.resolution_m, origin=np.array(meta.origin[:2]))
    os.replace(cfg.out / "patrol_maps.tmp.npz", cfg.out / "patrol_maps.npz")
    records = [PatrolMapRecord(t, c, dock) for t, c in keep]
    roc = gate_roc(seed, start_s - 3600.0, records, meta.resolution_m, meta.origin[:2],
                   DEFAULT_PERIODS_S)
    return roc_figures(roc, GateConfig().max_score)


def seed_floor_plan(out: Path) -> tuple[Path, Path]:
    """The office's plan as two map_server maps in ``out``: the grid's seed, with every
    door and cupboard drawn shut as the building stands at night (``seed_plan.yaml``),
    and the floor plan with them unknown, whose walls are the mapper's anchor
    (``floor_plan.yaml``)."""
    world = load_world()
    origin, shape = world.grid_geometry(RESOLUTION_M, margin_m=1.0)
    meta = mapio.MapMeta(resolution_m=RESOLUTION_M, origin=(origin[0], origin[1], 0.0),
                         free_thresh=0.196)
    seed, anchor = out / "seed_plan.yaml", out / "floor_plan.yaml"
    mapio.save_map_yaml(world.floor_plan(RESOLUTION_M, origin, shape, leaves_shut=True),
                        meta, seed)
    mapio.save_map_yaml(world.floor_plan(RESOLUTION_M, origin, shape), meta, anchor)
    return seed, anchor


def run_demo(cfg: DemoConfig) -> int:
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    for stale in (out / "office.fremen",):
        stale.unlink(missing_ok=True)
    import shutil

    shutil.rmtree(out / "office.fremen.hypotheses", ignore_errors=True)
    world = load_world()
    utc = world.utc_offset_s
    origin, shape = world.grid_geometry(RESOLUTION_M, margin_m=1.0)
    seed_yaml, anchor_yaml = seed_floor_plan(out)
    endpoint = cfg.listen or f"tcp/127.0.0.1:{free_tcp_port()}"
    doc = stack_doc(cfg, endpoint, seed_yaml, free_tcp_port(), free_tcp_port(), anchor_yaml)
    config = out / "demo-stack.yaml"
    atomic_write_bytes(config, yaml.safe_dump(doc, sort_keys=False).encode())
    start_s = parse_time(cfg.start, utc)
    print(f"fremen-nav demo: {cfg.days} simulated days from {iso(start_s, utc)}, "
          f"{cfg.patrols_per_day} patrols a day at {', '.join(f'{h:g}h' for h in cfg.hours)}; "
          f"router on {endpoint}; log in {out / 'stack.log'}")
    wanted = [n for n in doc["nodes"]]
    wall0 = time.monotonic()
    rows: list[dict[str, Any]] = []
    waypoints: list[dict[str, Any]] = []
    pred: dict[str, float] = {}
    bumps: list[dict[str, Any]] = []
    progress = Progress()
    with running_stack(config, out / "stack.log") as proc:
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        try:
            wait_for_nodes(session, NS, wanted, timeout_s=120.0)
            obs = StackObserver(session, NS)
            deadline = wall0 + max(900.0, 150.0 * cfg.patrols)
            while True:
                if proc.poll() is not None:
                    raise RuntimeError(f"the stack exited with {proc.returncode}; "
                                       f"see {out / 'stack.log'}")
                windows, reports, events = obs.snapshot()
                t = obs.sim_time
                day = 1 + int(((t or start_s) - start_s) // 86400.0)
                progress.show(
                    f"day {min(day, cfg.days)}/{cfg.days}  patrol {len(reports)}/{cfg.patrols}"
                    f"  sim {iso(t, utc) if t else '-'}  rtf {obs.real_time_factor(20.0):.1f}x"
                    f"  maps judged {len(events)}  wall {time.monotonic() - wall0:.0f} s")
                if len(reports) >= cfg.patrols:
                    break
                if time.monotonic() > deadline:
                    progress.show("time is up before every patrol was done", force=True)
                    break
                time.sleep(0.5)
            progress.done()
            rows = patrol_rows(obs)
            times = held_out_times(cfg, start_s, utc)
            try:
                pred = prediction_errors(session, times, world, origin, shape, obs.observed())
                figure_png(session, out / "demo.png", (times[0], times[len(times) // 2 + 1]),
                           world, origin, shape, utc)
            except ServiceError as exc:
                print(f"fremen-nav demo: no predictions: {exc}", file=sys.stderr)
            radius = RobotModel.of(load_robot().footprint, load_robot().limits).radius_m
            waypoints = waypoint_outcomes(obs, world, origin, shape, radius)
            figures = summary_figures(cfg, rows, obs, pred, waypoints)
            figures += gate_calibration(cfg, obs, world, seed_yaml, start_s)
            bumps = [b.__dict__ for b in obs.bumps()]
            obs.close()
        finally:
            session.close()
    wall = time.monotonic() - wall0
    print(format_rows(rows, utc))
    print(format_table(f"fremen-nav demo: {len(rows)} patrols over {cfg.days} simulated days "
                       f"in {wall / 60:.1f} min", figures))
    summary = {"name": "demo", "days": cfg.days, "patrols_per_day": cfg.patrols_per_day,
               "seed": cfg.seed, "wall_s": wall, "patrols": rows, "waypoints": waypoints,
               "bumps": bumps,
               "prediction": pred,
               "figures": [f.__dict__ | {"met": f.met()} for f in figures]}
    atomic_write_bytes(out / "summary.json", json.dumps(summary, indent=2).encode())
    print(f"wrote {out / 'summary.json'}" + (f", {out / 'demo.png'}" if pred else ""))
    return 0 if rows else 1
