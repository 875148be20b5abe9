"""Helpers shared by the test suite: the shared data folder and polling for a condition.

The real data (``../shared/data``, or ``$FREMEN_SHARED_DATA``) is always present in CI,
which sets ``FREMEN_REQUIRE_DATA=1``: there a missing file fails the test instead of
skipping it, so a moved dataset cannot silently turn a real-data test into a no-op.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

from nodes.runtime.lifeline import child_env, stop_child

REPO = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    """The shared data root: ``$FREMEN_SHARED_DATA`` or ``../shared/data`` beside the repo."""
    env = os.environ.get("FREMEN_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def data_required() -> bool:
    return os.environ.get("FREMEN_REQUIRE_DATA", "") not in ("", "0")


def shared_file(relative: str) -> Path:
    """A file of the shared data; skips the test when absent, or fails it under CI."""
    path = shared_data() / relative
    if not path.exists():
        message = f"shared data file {path} not found (set FREMEN_SHARED_DATA)"
        if data_required():
            pytest.fail(message)
        pytest.skip(message)
    return path


def wait_until(pred: Callable[[], bool], timeout_s: float = 10.0, what: str = "") -> None:
    """Poll ``pred`` every 5 ms until it holds; AssertionError after ``timeout_s``.

    For conditions that no event announces (a counter in another thread); processes are
    synchronised on liveliness or matching status instead.
    """
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or pred}")
        time.sleep(0.005)


def needs_data(*relative: str) -> pytest.MarkDecorator:
    """Skip when a shared data file is missing, except under CI, where the test runs and
    fails on the missing file."""
    missing = [r for r in relative if not (shared_data() / r).exists()]
    return pytest.mark.skipif(
        bool(missing) and not data_required(),
        reason=f"shared data not found under {shared_data()}: {', '.join(missing)}",
    )


ACES = shared_data() / "carmen" / "aces-corrected.log.gz"
MAPS = shared_data() / "maps"
DOOR = shared_data() / "greg_door"
needs_aces = needs_data("carmen/aces-corrected.log.gz")
needs_maps = needs_data("maps/tb3_sandbox.yaml", "maps/depot.yaml")
needs_door = needs_data("greg_door/training_data.txt")


def _drop_file_override() -> None:
    # Drop CAP_DAC_OVERRIDE (1) and CAP_DAC_READ_SEARCH (2) from the bounding set before
    # exec, so that root's child loses them; harmless (EPERM) for other users.
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    pr_capbset_drop = 24
    for cap in (1, 2):
        libc.prctl(pr_capbset_drop, cap, 0, 0, 0)


def write_stack(path: Path, endpoint: str, nodes: dict, ns: str = "t") -> Path:
    doc = {"namespace": ns, "zenoh": {"router_listen": [endpoint]}, "nodes": nodes}
    path.write_text(yaml.safe_dump(doc))
    return path


@contextlib.contextmanager
def launched(config: Path, *, unprivileged_files: bool = False,
             ) -> Iterator[subprocess.Popen[bytes]]:
    """``fremen-nav up CONFIG`` as a real process; stopped with SIGINT like Ctrl-C.

    With ``unprivileged_files`` the process honours file permission bits even when the
    tests run as root (as in a container), so that a read-only directory is read-only.
    """
    proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "up", str(config)], cwd=REPO,
                            env=child_env(PYTHONUNBUFFERED="1"), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT,
                            preexec_fn=_drop_file_override if unprivileged_files else None)
    try:
        yield proc
    finally:
        stop_child(proc, signal.SIGINT, timeout_s=20)
        if proc.stdout is not None:
            proc.stdout.close()


@contextlib.contextmanager
def launched_logged(config: Path, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``fremen-nav up CONFIG`` with its output and its nodes' in the file ``log`` (a pipe
    nobody reads would stall a chatty stack); stopped with SIGINT like Ctrl-C."""
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "up", str(config)],
                                cwd=REPO, env=child_env(PYTHONUNBUFFERED="1"), stdout=out,
                                stderr=subprocess.STDOUT)
        try:
            yield proc
        finally:
            stop_child(proc, signal.SIGINT, timeout_s=30)
