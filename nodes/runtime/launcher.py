"""``fremen-nav up CONFIG``: an embedded router and one process per node.

The launcher opens a Zenoh session in router mode on loopback (so a fresh machine
needs no router installed), starts every enabled node of the config as its own
process, restarts a node that dies with exponential back-off, and on Ctrl-C or SIGTERM
stops them all: SIGTERM first, SIGKILL for any that lingers.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from nodes.runtime import registry
from nodes.runtime.config import StackConfig, load_stack
from nodes.runtime.lifeline import child_env, stop_child
from nodes.runtime.node import open_router
from nodes.runtime.robot import load_robot

log = logging.getLogger("fremen_nav.launcher")

BACKOFF_START_S = 0.5
BACKOFF_MAX_S = 30.0
#: A node that ran this long before dying is considered healthy again: its back-off resets.
HEALTHY_AFTER_S = 30.0
STOP_GRACE_S = 5.0


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    backoff_s: float = BACKOFF_START_S
    restart_at: float | None = None
    restarts: int = 0
    exits: list[int] = field(default_factory=list)


def node_argv(stack: StackConfig, name: str, config_path: str) -> list[str]:
    entry = stack.node_entry(name)
    if entry.command:
        return [part.replace("{config}", config_path) for part in entry.command]
    return [sys.executable, "-m", "nodes.cli", "node", name, "--config", config_path]


class Launcher:
    """Supervises the node processes of one stack config.

    Args:
        config_path: the stack config.
        with_router: open the embedded router (off when one already runs).
    """

    def __init__(self, config_path: str | Path, with_router: bool = True) -> None:
        self.config_path = str(config_path)
        self.stack = load_stack(config_path)
        # Fail at start-up, not in a child, on a bad node section: validate them all.
        load_robot(self.stack.robot)
        self.children: list[Child] = []
        for name in self.stack.nodes:
            entry = self.stack.node_entry(name)
            if not entry.enabled:
                continue
            if not entry.command:
                if name not in registry.NODES:
                    raise ValueError(
                        f"{self.config_path}: no built-in node {name!r} "
                        f"(built-in: {', '.join(sorted(registry.NODES))}); give it a command"
                    )
                registry.validate_node_config(self.stack, name)  # and its implementation
            self.children.append(Child(name, node_argv(self.stack, name, self.config_path)))
        self.with_router = with_router
        self.router: Any = None
        self._stop = threading.Event()

    def start(self) -> None:
        if self.with_router:
            zc = self.stack.zenoh
            self.router = open_router(zc.router_listen, zc.security, self.stack.namespace,
                                      connect=zc.router_connect)
            log.info("router listening on %s%s", ", ".join(zc.router_listen),
                     f", connecting to {', '.join(zc.router_connect)}" if zc.router_connect else "")
        for child in self.children:
            self._spawn(child)

    def _spawn(self, child: Child) -> None:
        child.proc = subprocess.Popen(child.argv, env=child_env())
        child.started_at = time.monotonic()
        child.restart_at = None
        log.info("started %s (pid %d)", child.name, child.proc.pid)

    def poll(self) -> None:
        """Restart dead children whose back-off has elapsed."""
        now = time.monotonic()
        for child in self.children:
            if child.proc is not None:
                rc = child.proc.poll()
                if rc is None:
                    continue
                child.exits.append(rc)
                ran = now - child.started_at
                if ran >= HEALTHY_AFTER_S:
                    child.backoff_s = BACKOFF_START_S
                child.restart_at = now + child.backoff_s
                log.warning("%s exited with %d after %.1f s; restarting in %.1f s",
                            child.name, rc, ran, child.backoff_s)
                child.backoff_s = min(child.backoff_s * 2.0, BACKOFF_MAX_S)
                child.proc = None
            elif child.restart_at is not None and now >= child.restart_at:
                child.restarts += 1
                self._spawn(child)

    def stop(self) -> None:
        self._stop.set()

    def shutdown(self) -> None:
        for child in self.children:
            if child.proc is not None and child.proc.poll() is None:
                child.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in self.children:
            if child.proc is None:
                continue
            try:
                child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s; killing it", child.name, STOP_GRACE_S)
                child.proc.kill()
                child.proc.wait()
        if self.router is not None:
            self.router.close()
            self.router = None
        log.info("all nodes stopped")

    def run(self) -> None:
        def handle(signum: int, _frame: Any) -> None:
            log.info("received %s, stopping all nodes", signal.Signals(signum).name)
            self._stop.set()

        signal.signal(signal.SIGINT, handle)
        signal.signal(signal.SIGTERM, handle)
        self.start()
        try:
            while not self._stop.wait(0.2):
                self.poll()
        finally:
            self.shutdown()


def observer_identity(stack: StackConfig) -> str | None:
    """The identity an outside, read-only client of ``stack`` joins as: ``observer``
    on a secure stack, none on an open one."""
    return "observer" if stack.zenoh.security is not None else None


def run_router(config_path: str | Path) -> None:
    """``fremen-nav router CONFIG``: only the stack's router (with its security), until
    SIGINT or SIGTERM; the nodes run elsewhere (``fremen-nav up --no-router``)."""
    stack = load_stack(config_path)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    router = open_router(stack.zenoh.router_listen, stack.zenoh.security, stack.namespace)
    log.info("router listening on %s", ", ".join(stack.zenoh.router_listen))
    try:
        stop.wait()
    finally:
        router.close()


@contextlib.contextmanager
def stack_process(
    config_path: str | Path, wait_for: list[str], log: Any = None, timeout_s: float = 60.0
) -> Iterator[zenoh.Session]:
    """Run ``fremen-nav up CONFIG`` as a child process and yield a client session to it.

    The session is returned once every node in ``wait_for`` has declared its liveliness
    token. On exit the stack gets SIGTERM, then SIGKILL if it lingers.
    """
    from nodes.runtime.node import wait_for_nodes, zenoh_config

    stack = load_stack(config_path)
    out = subprocess.DEVNULL if log is None else log
    proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "up", str(config_path)],
                            stdout=out, stderr=subprocess.STDOUT if log is not None else out,
                            env=child_env())
    try:
        session = zenoh.open(zenoh_config(stack.zenoh, identity=observer_identity(stack)))
        try:
            wait_for_nodes(session, stack.namespace, wait_for, timeout_s=timeout_s)
            yield session
        finally:
            session.close()
    finally:
        stop_child(proc, signal.SIGTERM, timeout_s=15)
