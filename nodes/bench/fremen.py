"""``fremen-nav bench fremen``: the FreMEn grid's figures, as a table and JSON.

Not timed tests: the figures are medians over repeated runs, and the comparison with
a naive dense store is a ratio measured in the same run, so a noisy shared machine
shifts both sides alike.

Three cases: idealised patrol maps (every cell inside the building seen every time);
patrol maps with the live mapper's coverage (rooms unknown behind shut doors in a
random subset of patrols, 1–5 % of the cells missed at random, furniture moved now and
then) over 1000 maps; and one building of 48M cells (400 m × 300 m at 5 cm).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import statistics
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import psutil
import yaml
import zenoh

from fremen.dense import DenseFremenStore
from fremen.grid import FremenGrid
from fremen.synthetic import (
    LiveCoverage,
    Rearrangement,
    make_world,
    patrol_times,
    patrols,
)
from nodes.harness import Figure, report
from nodes.runtime import keys
from nodes.runtime.launcher import stack_process
from nodes.runtime.node import call, free_tcp_port


def _ms(samples: list[float]) -> float:
    return 1e3 * statistics.median(samples)


def _rss() -> int:
    """Resident bytes of live data: freed temporaries are handed back to the OS first.

    glibc keeps freed multi-megabyte temporaries in its heap (its mmap threshold grows
    after the first large free), which would count a predict's scratch arrays as model
    memory; malloc_trim(0) returns them.
    """
    gc.collect()
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    return int(psutil.Process().memory_info().rss)


@contextlib.contextmanager
def running_map_server(grid_path: Path, workdir: Path) -> Iterator[tuple[zenoh.Session, str]]:
    """Start ``fremen-nav up`` with one map server on a free loopback port."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = {
        "namespace": "bench",
        "log_level": "warning",
        "zenoh": {"router_listen": [endpoint]},
        "nodes": {"map_server": {"grid_path": str(grid_path), "publish_period_s": 0.0}},
    }
    cfg_path = workdir / "bench-stack.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    with stack_process(cfg_path, ["map_server"]) as session:
        yield session, "bench"


def bench_fremen(quick: bool = False) -> list[Figure]:
    shape = (200, 200) if quick else (1000, 1000)
    n_maps = 20 if quick else 100
    rng = np.random.default_rng(2016)
    world = make_world(shape, 0.02, rng)
    times = patrol_times(n_maps, rng)
    maps = list(patrols(world, times, rng))
    rss0 = _rss()
    grid = FremenGrid(shape, 0.05)
    t_int, t_pred, t_score = [], [], []
    for m, t in maps:
        a = time.perf_counter()
        grid.integrate(m, t)
        t_int.append(time.perf_counter() - a)
        a = time.perf_counter()
        grid.predict(t + 600.0)
        t_pred.append(time.perf_counter() - a)
    for m, t in maps[-10:]:
        a = time.perf_counter()
        grid.score(m, t + 1800.0)
        t_score.append(time.perf_counter() - a)
    rss_sparse = _rss() - rss0
    sparse_bytes = grid.model_bytes()

    # The dense baseline, on the same maps (fewer of them: its cost does not depend on
    # how many came before, only its memory matters, and that is fixed at allocation).
    rss1 = _rss()
    dense = DenseFremenStore(shape[0] * shape[1], grid.periods_s)
    d_int, d_pred = [], []
    for m, t in maps[: min(10, n_maps)]:
        a = time.perf_counter()
        dense.integrate(m, t)
        d_int.append(time.perf_counter() - a)
    for _, t in maps[:3]:
        a = time.perf_counter()
        dense.predict(t + 600.0)
        d_pred.append(time.perf_counter() - a)
    rss_dense = _rss() - rss1
    dense_bytes = dense.nbytes()
    del dense

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.fremen"
        grid.save(path)
        disk = path.stat().st_size
        rtt = []
        with running_map_server(path, Path(tmp)) as (session, ns):
            for i in range(11):
                a = time.perf_counter()
                msg = call(session, ns, keys.MAP_PREDICT, {"t": f"{times[-1] + 3600.0 * i:.0f}"})
                rtt.append(time.perf_counter() - a)
                if msg.info.width * msg.info.height != shape[0] * shape[1]:
                    raise RuntimeError("predict returned a map of the wrong size")
        rtt = rtt[1:]  # the first includes connection set-up

    cells = shape[0] * shape[1]
    return [
        Figure("grid", cells, "cells", "-"),
        Figure("patrol maps", n_maps, "maps", "-"),
        Figure("changing cells tracked", grid.tracked_cells, "cells", "-"),
        Figure("integrate, median", _ms(t_int), "ms", "<= 40"),
        Figure("predict, median", _ms(t_pred), "ms", "<= 30"),
        Figure("anomaly score, median", _ms(t_score), "ms", "-"),
        Figure("model arrays after patrols", sparse_bytes / 2**20, "MiB", "-"),
        Figure("resident memory growth after patrols", rss_sparse / 2**20, "MiB", "-"),
        Figure("bytes on disk", disk / 2**20, "MiB", "-"),
        Figure("dense store: integrate, median", _ms(d_int), "ms", "-"),
        Figure("dense store: predict, median", _ms(d_pred), "ms", "-"),
        Figure("dense store: model arrays", dense_bytes / 2**20, "MiB", "-"),
        Figure("dense store: resident memory", rss_dense / 2**20, "MiB", "-"),
        Figure("memory, sparse / dense (arrays)", sparse_bytes / dense_bytes, "ratio", "<= 0.05"),
        Figure("memory, sparse / dense (resident)", max(rss_sparse, 1) / max(rss_dense, 1),
               "ratio", "<= 0.05"),
        Figure("disk, sparse / dense arrays", disk / dense_bytes, "ratio", "-"),
        Figure("integrate time, sparse / dense", _ms(t_int) / _ms(d_int), "ratio", "-"),
        Figure("predict round trip over Zenoh, median", _ms(rtt), "ms", "<= 150"),
    ]


def bench_live_coverage(quick: bool = False) -> list[Figure]:
    """Patrol maps as incomplete as the live mapper's, over many patrols."""
    shape = (200, 200) if quick else (1000, 1000)
    n_maps = 80 if quick else 1000
    rng = np.random.default_rng(2012)
    world = make_world(shape, 0.02, rng)
    times = patrol_times(n_maps, rng)
    maps = patrols(world, times, rng, coverage=LiveCoverage(),
                   rearrange=Rearrangement(every_maps=50, side_cells=8))
    rss0 = _rss()
    grid = FremenGrid(shape, 0.05)
    t_int, t_new, t_pred, unknown = [], [], [], []
    inside = np.count_nonzero(world.base >= 0)
    for i, (m, t) in enumerate(maps):
        unknown.append(1.0 - np.count_nonzero(m >= 0) / inside)
        rows = grid.tracked_cells
        a = time.perf_counter()
        grid.integrate(m, t)
        dt = time.perf_counter() - a
        t_int.append(dt)
        # After the first week every changing cell of the world is tracked: a later
        # promotion is furniture that moved, the expensive case of a long history.
        if times[i] - times[0] > 8 * 86400.0 and grid.tracked_cells > rows:
            t_new.append(dt)
        if i % 10 == 9:
            a = time.perf_counter()
            grid.predict(t + 600.0)
            t_pred.append(time.perf_counter() - a)
    # The generator's state and the last map belong to the bench, not to the model.
    del maps, m
    rss = _rss() - rss0
    model = grid.model_bytes()
    dense = DenseFremenStore.nbytes_for(shape[0] * shape[1], len(grid.periods_s))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "live.fremen"
        a = time.perf_counter()
        grid.save(path)
        t_save = time.perf_counter() - a
        disk = path.stat().st_size
        a = time.perf_counter()
        FremenGrid.load(path)
        t_load = time.perf_counter() - a
    p = "live coverage: "
    return [
        Figure(p + "grid", shape[0] * shape[1], "cells", "-"),
        Figure(p + "patrol maps", n_maps, "maps", "-"),
        Figure(p + "unknown cells inside, median", 100 * statistics.median(unknown), "%", "-"),
        Figure(p + "unknown cells inside, max", 100 * max(unknown), "%", "-"),
        Figure(p + "changing cells tracked", grid.tracked_cells, "cells", "-"),
        Figure(p + "integrate, median", _ms(t_int), "ms", "<= 40"),
        Figure(p + "integrate with first-time changes, median",
               _ms(t_new) if t_new else float("nan"), "ms", "-"),
        Figure(p + "integrate with first-time changes, max",
               1e3 * max(t_new) if t_new else float("nan"), "ms", "-"),
        Figure(p + "predict, median", _ms(t_pred), "ms", "<= 30"),
        Figure(p + "model arrays", model / 2**20, "MiB", "-"),
        Figure(p + "of which gap records", grid.gap_bytes() / 2**20, "MiB", "-"),
        Figure(p + "gap records per map", grid.gap_bytes() / n_maps / 2**10, "KiB", "-"),
        Figure(p + "resident memory growth", rss / 2**20, "MiB", "-"),
        Figure(p + "dense store: model arrays", dense / 2**20, "MiB", "-"),
        Figure(p + "memory, sparse / dense (arrays)", model / dense, "ratio", "<= 0.05"),
        Figure(p + "memory, sparse / dense (resident)", max(rss, 1) / dense, "ratio", "<= 0.05"),
        Figure(p + "bytes on disk", disk / 2**20, "MiB", "-"),
        Figure(p + "save", 1e3 * t_save, "ms", "-"),
        Figure(p + "load", 1e3 * t_load, "ms", "-"),
    ]


def bench_building(quick: bool = False) -> list[Figure]:
    """One building of 48M cells, 400 m × 300 m at 5 cm (8000 × 6000 cells), patrolled
    with the live mapper's coverage. Its first patrols are the costly ones: every one
    brings hundreds of thousands of cells that change for the first time."""
    shape = (600, 800) if quick else (6000, 8000)
    n_maps = 3 if quick else 8
    rng = np.random.default_rng(48)
    world = make_world(shape, 0.02, rng)
    times = patrol_times(n_maps, rng)
    rss0 = _rss()
    grid = FremenGrid(shape, 0.05)
    t_int, t_pred = [], []
    for m, t in patrols(world, times, rng, coverage=LiveCoverage()):
        a = time.perf_counter()
        grid.integrate(m, t)
        t_int.append(time.perf_counter() - a)
        del m
        a = time.perf_counter()
        grid.predict(t + 600.0)
        t_pred.append(time.perf_counter() - a)
    rss = _rss() - rss0
    cells = shape[0] * shape[1]
    dense = DenseFremenStore.nbytes_for(cells, len(grid.periods_s))
    p = "building: "
    return [
        Figure(p + "grid", cells, "cells", "-"),
        Figure(p + "patrol maps", n_maps, "maps", "-"),
        Figure(p + "changing cells tracked", grid.tracked_cells, "cells", "-"),
        Figure(p + "integrate, median", _ms(t_int), "ms", "<= 2000"),
        Figure(p + "integrate, max", 1e3 * max(t_int), "ms", "-"),
        Figure(p + "predict, median", _ms(t_pred), "ms", "<= 2000"),
        Figure(p + "model arrays", grid.model_bytes() / 2**20, "MiB", "-"),
        Figure(p + "resident memory growth", rss / 2**20, "MiB", "-"),
        Figure(p + "dense store would hold", dense / 2**20, "MiB", "-"),
        Figure(p + "memory, sparse / dense (arrays)", grid.model_bytes() / dense, "ratio", "-"),
    ]


def main(what: str, json_path: str | None, quick: bool = False) -> int:
    if what == "fremen":
        figures = bench_fremen(quick=quick) + bench_live_coverage(quick) + bench_building(quick)
    else:
        raise ValueError(f"unknown benchmark {what!r}")
    return report(f"fremen-nav bench {what}{' (quick)' if quick else ''}", what, figures,
                  json_path)
