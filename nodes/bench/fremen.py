"""``fremen-nav bench fremen``: the FreMEn grid's figures, as a table and JSON.

Not timed tests: the figures are medians over repeated runs, and the comparison with
a naive dense store is a ratio measured in the same run, so a noisy shared machine
shifts both sides alike.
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
from fremen.synthetic import make_world, patrol_times, patrols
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


def main(what: str, json_path: str | None, quick: bool = False) -> int:
    if what == "fremen":
        figures = bench_fremen(quick=quick)
    else:
        raise ValueError(f"unknown benchmark {what!r}")
    return report(f"fremen-nav bench {what}{' (quick)' if quick else ''}", what, figures,
                  json_path)
