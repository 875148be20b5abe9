"""``fremen-nav soak --days N``: the demo's stack for N simulated days, time-warped, watched
for what months unattended would show: memory that grows, patrols that stop, messages
dropped, the stack stalling.

The stack, its config and its observer are the demo's (:mod:`nodes.apps.demo`). Every
``sample_period_s`` of wall time each node is asked for its stats (``{ns}/@node/<name>/
stats``: resident memory, drops by reason); the clock's arrivals give the stalls (a
wall-time gap over 1 s between two clock messages), counted once ``warm_patrols``
patrols are reported (maps loaded, fields built, the planner's costmaps made). Memory is
compared between whole simulated days, each node's peak over the first day against its
peak over the last: a node's RSS swings by tens of MB with what it is doing (the
planner's with the looks and plans at a shut door, which it gives back to the system
after the patrol), so only the same day's work, patrol for patrol, tells a leak from a
busier stretch.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
import zenoh

from nodes.apps.demo import NS, DemoConfig, Progress, running_stack, seed_floor_plan, stack_doc
from nodes.apps.observer import StackObserver
from nodes.harness import Figure, format_table
from nodes.runtime import keys
from nodes.runtime.config import ZenohConfig
from nodes.runtime.node import free_tcp_port, node_stats, wait_for_nodes, zenoh_config
from nodes.runtime.timebase import iso, parse_time
from nodes.runtime.worldfile import load_world

MAX_RSS_GROWTH_PCT = 10.0
STALL_S = 1.0


@dataclass(frozen=True)
class SoakConfig:
    """One soak run.

    Attributes:
        out: where the log, the stack config and ``soak.json`` go.
        days, patrols_per_day, seed, real_time_factor: as the demo's.
        sample_period_s: wall seconds between two rounds of node stats.
        warm_patrols: stalls are counted from the end of this many patrols: the first
            meet new maps (the floor plan, then the first predictions), whose fields and
            costmaps the nodes build, and stall the clock while they do.
    """

    out: Path = Path("out/soak")
    days: int = 30
    patrols_per_day: int = 4
    seed: int = 0
    real_time_factor: float = 12.0
    sample_period_s: float = 5.0
    warm_patrols: int = 3

    def __post_init__(self) -> None:
        if self.days < 2:
            raise ValueError("days must be at least 2: memory is compared between the first "
                             "day and the last")
        if not 0 < self.warm_patrols < self.days * self.patrols_per_day:
            raise ValueError("warm_patrols must be at least 1 and fewer than the patrols")

    def demo(self) -> DemoConfig:
        return DemoConfig(out=self.out, days=self.days, patrols_per_day=self.patrols_per_day,
                          seed=self.seed, real_time_factor=self.real_time_factor)


class ClockGaps:
    """Wall-time gaps between successive ``{ns}/clock`` messages."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self._last: float | None = None
        self.since: float | None = None
        #: (wall time the gap ended, its length s) of every gap over STALL_S.
        self.stalls: list[tuple[float, float]] = []
        self.longest_s = 0.0
        self._sub = session.declare_subscriber(keys.CLOCK.key(NS), self._on)

    def _on(self, _sample: Any) -> None:
        now = time.monotonic()
        with self._lock:
            if self._last is not None and self.since is not None and self._last >= self.since:
                gap = now - self._last
                self.longest_s = max(self.longest_s, gap)
                if gap > STALL_S:
                    self.stalls.append((now, gap))
            self._last = now

    def count_from(self, wall: float) -> None:
        with self._lock:
            self.since = wall

    def close(self) -> None:
        self._sub.undeclare()


def soak_figures(first: dict[str, int], last: dict[str, int], patrols: int, wanted: int,
                 dropped: dict[str, int], stalls: int, longest_s: float,
                 docked: int | None = None) -> list[Figure]:
    """The soak's figures: RSS per node (peak over the first and the last day, MB), the
    worst growth (%), patrols reported and (``docked``) those that ended on the dock,
    drops, stalls."""
    figs: list[Figure] = []
    growth = []
    for node in sorted(first):
        if node not in last:
            continue
        g = 100.0 * (last[node] - first[node]) / first[node]
        growth.append(g)
        figs.append(Figure(f"RSS {node}: peak first day -> peak last day", last[node] / 1e6,
                           "MB", f"<= {first[node] * (1 + MAX_RSS_GROWTH_PCT / 100) / 1e6:.1f}"))
    figs += [
        Figure("RSS growth first day -> last day, worst node", max(growth, default=0.0), "%",
               f"<= {MAX_RSS_GROWTH_PCT:g}"),
        Figure("patrols completed", patrols, "", f">= {wanted}"),
        Figure("patrols that ended on the dock", patrols if docked is None else docked, "",
               f">= {wanted}"),
        Figure("messages dropped (all nodes, all reasons)", sum(dropped.values()), "", "-"),
        Figure(f"stalls over {STALL_S:g} s once warm", stalls, "", "<= 0"),
        Figure("longest gap between clock messages once warm", longest_s, "s", "-"),
    ]
    return figs


def _day_peak(samples: list[dict[str, Any]], node: str, day: int, patrols_per_day: int,
              days: int) -> int | None:
    """The node's highest RSS (bytes) over the samples taken while the patrols of
    ``day`` (0-based) ran; the samples after the last patrol count to the last day. A
    leak shows as a rising peak, not as the difference of two single samples."""
    values = [x["stats"][node]["rss_bytes"] for x in samples
              if node in x["stats"] and min(x["patrols"] // patrols_per_day, days - 1) == day]
    return max(values) if values else None


def run_soak(cfg: SoakConfig) -> int:
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "office.fremen").unlink(missing_ok=True)
    import shutil

    shutil.rmtree(out / "office.fremen.hypotheses", ignore_errors=True)
    demo = cfg.demo()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    seed_yaml, anchor_yaml = seed_floor_plan(out)
    doc = stack_doc(demo, endpoint, seed_yaml, free_tcp_port(), free_tcp_port(), anchor_yaml)
    doc["nodes"].pop("recorder", None)  # a soak watches the stack, it need not keep it
    config = out / "soak-stack.yaml"
    config.write_text(yaml.safe_dump(doc, sort_keys=False))
    names = list(doc["nodes"])
    utc = load_world().utc_offset_s
    print(f"fremen-nav soak: {cfg.days} simulated days, {demo.patrols} patrols; "
          f"log in {out / 'stack.log'}")
    wall0 = time.monotonic()
    samples: list[dict[str, Any]] = []
    warm_at: int | None = None
    progress = Progress()
    with running_stack(config, out / "stack.log") as proc:
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        try:
            wait_for_nodes(session, NS, names, timeout_s=120.0)
            obs = StackObserver(session, NS)
            gaps = ClockGaps(session)
            deadline = wall0 + max(900.0, 150.0 * demo.patrols)
            next_sample = 0.0
            try:
                while True:
                    if proc.poll() is not None:
                        raise RuntimeError(f"the stack exited with {proc.returncode}; "
                                           f"see {out / 'stack.log'}")
                    _, reports, _ = obs.snapshot()
                    now = time.monotonic()
                    if now >= next_sample or len(reports) >= demo.patrols:
                        stats = {n: s for n in names if (s := node_stats(session, NS, n)) is not None}
                        samples.append({"wall_s": now - wall0, "sim_s": obs.sim_time,
                                        "patrols": len(reports), "stats": stats})
                        next_sample = now + cfg.sample_period_s
                        if warm_at is None and len(reports) >= cfg.warm_patrols:
                            warm_at = len(samples) - 1
                            gaps.count_from(now)
                    t = obs.sim_time
                    progress.show(f"patrol {len(reports)}/{demo.patrols}  "
                                  f"sim {iso(t, utc) if t else '-'}  wall {now - wall0:.0f} s")
                    if len(reports) >= demo.patrols or now > deadline:
                        break
                    time.sleep(0.5)
            except KeyboardInterrupt:
                progress.show("interrupted: reporting what was seen", force=True)
            progress.done()
            gaps.close()
            _, reports, _ = obs.snapshot()
            obs.close()
        finally:
            session.close()
    wall = time.monotonic() - wall0
    if warm_at is None or len(samples) < 2:
        print(f"fremen-nav soak: fewer than {cfg.warm_patrols} patrols were completed",
              file=sys.stderr)
        return 1
    first, warm, last = samples[0]["stats"], samples[warm_at]["stats"], samples[-1]["stats"]
    ppd = cfg.patrols_per_day
    rss = {n: {"start": first.get(n, {}).get("rss_bytes"),
               "first_day": _day_peak(samples, n, 0, ppd, cfg.days),
               "last_day": _day_peak(samples, n, cfg.days - 1, ppd, cfg.days)} for n in warm}
    dropped: dict[str, int] = {}
    for s in last.values():
        for reason, n in s["drops"].items():
            dropped[reason] = dropped.get(reason, 0) + int(n)
    restarted = sorted(n for n in warm if n in last and last[n]["pid"] != warm[n]["pid"])
    figures = soak_figures({n: v["first_day"] for n, v in rss.items() if v["first_day"]},
                           {n: v["last_day"] for n, v in rss.items() if v["last_day"]},
                           samples[-1]["patrols"], demo.patrols, dropped, len(gaps.stalls),
                           gaps.longest_s, sum(bool(r.docked) for r in reports))
    start_s = parse_time(demo.start, utc)
    print(format_table(f"fremen-nav soak: {samples[-1]['patrols']} patrols over {cfg.days} "
                       f"simulated days from {iso(start_s, utc)} in {wall / 60:.1f} min",
                       figures))
    if restarted:
        print(f"restarted during the soak: {', '.join(restarted)}")
    summary = {"days": cfg.days, "patrols_per_day": cfg.patrols_per_day, "wall_s": wall,
               "rss_bytes": rss, "drops": dropped, "restarted": restarted,
               "stalls": [g for _, g in gaps.stalls], "samples": len(samples),
               "rss_series": [{"wall_s": round(x["wall_s"], 1), "patrols": x["patrols"],
                               **{n: st["rss_bytes"] for n, st in x["stats"].items()}}
                              for x in samples]}
    from nodes.harness import write_json

    write_json(out / "soak.json", "soak", figures, summary)
    print(f"wrote {out / 'soak.json'}")
    return 0 if all(f.met() is not False for f in figures) and not restarted else 1
