"""Independent runs of an experiment on forked worker processes, in a fixed order.

Each task is run in a child forked from the parent as it stands when :func:`fork_map` is
called, so every task starts from the same state: the parent's data (a trained grid, a
recorded pass) without pickling it, and the same process-wide generators (OMPL's, which
can be seeded only once per process). A task's result therefore does not depend on
which worker ran it or what that worker ran before, and the results come back in the
tasks' order: a run is as deterministic as with one worker. Results must pickle.

A child per task costs a fork (milliseconds); the tasks here take seconds.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

__all__ = ["WORKERS", "fork_map"]

T = TypeVar("T")
R = TypeVar("R")

#: Workers by default: this machine's cores, at most two (others share it).
WORKERS = max(1, min(2, os.cpu_count() or 1))

_TASK: list[Callable[[Any], Any]] = []


def _run(item: Any) -> Any:
    return _TASK[-1](item)


def fork_map(fn: Callable[[T], R], items: Sequence[T], workers: int = WORKERS,
             on_result: Callable[[int], None] | None = None) -> list[R]:
    """``[fn(x) for x in items]``, each call in its own forked child, ``workers`` at a
    time; ``on_result(i)`` is called as results arrive (for a progress bar). With one
    worker or one item, or where fork is unavailable, the calls run here, in order."""
    if workers <= 1 or len(items) <= 1 or "fork" not in mp.get_all_start_methods():
        out = []
        for i, x in enumerate(items):
            out.append(fn(x))
            if on_result is not None:
                on_result(i)
        return out
    _TASK.append(fn)
    try:
        ctx = mp.get_context("fork")
        with ctx.Pool(workers, maxtasksperchild=1) as pool:
            results: list[R] = []
            it: Iterator[R] = pool.imap(_run, items, chunksize=1)
            for i, r in enumerate(it):
                results.append(r)
                if on_result is not None:
                    on_result(i)
            return results
    finally:
        _TASK.pop()
