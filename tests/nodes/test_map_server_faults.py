"""The map server's store under faults, behind ``fremen-nav up`` (the launcher): killed
with SIGKILL in the middle of integrations, and a store that cannot take a larger file.

A map counts as accepted once its reply says so; the grid is saved (write, fsync,
rename) before that reply goes out, so a kill at any point leaves the last complete
model on disk, holding every acknowledged map.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from fremen.grid import FremenGrid
from nodes.runtime import keys, messages
from nodes.runtime.config import ZenohConfig
from nodes.runtime.node import ServiceError, call, wait_for_nodes, zenoh_config
from tests.helpers import REPO, wait_until, write_stack
from tests.nodes.faults import Probe, stop, up

pytestmark = pytest.mark.system

T0 = 1457337600.0  # Mon 2016-03-07 08:00 UTC
SHAPE = (600, 800)  # 480k cells: a save takes long enough to be killed in
ORIGIN = (0.0, 0.0, 0.0)


def patrol_map(i: int) -> np.ndarray:
    """A walled room whose door (a few cells) is open on even maps, shut on odd ones."""
    m = np.zeros(SHAPE, np.int8)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = 100
    m[:, 400] = 100
    m[290:310, 400] = 0 if i % 2 == 0 else 100
    return m


def grid_msg(i: int, t: float) -> Any:
    return messages.occupancy_grid(patrol_map(i), 0.05, ORIGIN, t)


def server_nodes(path: Path) -> dict[str, Any]:
    return {"map_server": {"grid_path": str(path), "shape_hw": list(SHAPE),
                           "resolution_m": 0.05, "origin": list(ORIGIN),
                           "publish_period_s": 0.0,
                           "gate": {"min_observed_cells": 10, "max_score": 1.0}}}


def test_kill_9_during_integrations_keeps_every_acknowledged_map(tmp_path, endpoint):
    grid_path = tmp_path / "grid.fremen"
    cfg = write_stack(tmp_path / "stack.yaml", endpoint, server_nodes(grid_path))
    acked: list[int] = []
    stop_sending = threading.Event()
    n_acked = 0
    with up(cfg, tmp_path / "stack.log"):
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        probe = Probe(session, "t", topics=())
        try:
            wait_for_nodes(session, "t", ["map_server"], timeout_s=60)
            pid = probe.pid("map_server")

            def send() -> None:
                i = 0
                while not stop_sending.is_set():
                    try:
                        r = call(session, "t", keys.MAP_INTEGRATE,
                                 request=grid_msg(i, T0 + 600.0 * i), timeout_s=5.0)
                    except ServiceError:
                        return  # the server died under this call: not acknowledged
                    assert r.accepted, r.reason
                    acked.append(int(r.maps_integrated))
                    i += 1

            sender = threading.Thread(target=send)
            sender.start()
            wait_until(lambda: len(acked) >= 3, 60, "a few acknowledged maps")
            # Kill it while it writes the grid: its temporary file is there.
            wait_until(lambda: any(tmp_path.glob(".grid.fremen.*.tmp")), 60, "a save")
            os.kill(pid, signal.SIGKILL)
            sender.join(timeout=30)
            stop_sending.set()
            n_acked = acked[-1]
            probe.wait_restarted("map_server", pid)
            # The restarted server holds every acknowledged map (and at most the one that
            # was being saved when it died), and goes on integrating.
            loaded = FremenGrid.load(grid_path).maps_integrated
            assert n_acked <= loaded <= n_acked + 1, (n_acked, loaded)
            t_next = T0 + 600.0 * (loaded + 1)
            r = call(session, "t", keys.MAP_INTEGRATE, request=grid_msg(loaded, t_next),
                     timeout_s=10.0)
            assert r.accepted and r.maps_integrated == loaded + 1, r.reason
            print(f"killed after {n_acked} acknowledged maps; the restarted server loaded "
                  f"{loaded}")
        finally:
            stop_sending.set()
            probe.close()
            session.close()
    # The restarted server removed the interrupted save's temporary file.
    assert not any(tmp_path.glob(".grid.fremen.*.tmp"))


def _limit_file_size(limit: int) -> Any:
    def pre() -> None:
        # A file-size limit stands in for a full disk: a write past it fails (EFBIG)
        # like one on a full file system (ENOSPC), on the same path through the code.
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


def test_a_full_store_refuses_integrations_and_keeps_the_saved_model(tmp_path, endpoint):
    grid_path = tmp_path / "grid.fremen"
    grid = FremenGrid(SHAPE, 0.05, ORIGIN)
    for i in range(3):
        grid.integrate(patrol_map(i), T0 + 600.0 * i)
    grid.save(grid_path)
    saved = grid_path.read_bytes()
    cfg = write_stack(tmp_path / "stack.yaml", endpoint, server_nodes(grid_path))
    proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "up", str(cfg)], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=_limit_file_size(len(saved)))
    try:
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        try:
            wait_for_nodes(session, "t", ["map_server"], timeout_s=60)
            for i in (3, 4):  # the door changes: the grid grows, past the limit
                r = call(session, "t", keys.MAP_INTEGRATE,
                         request=grid_msg(i, T0 + 600.0 * i), timeout_s=10.0)
                assert not r.accepted
                assert "not stored" in r.reason and "unchanged" in r.reason, r.reason
                assert r.maps_integrated == 3
            pred = call(session, "t", keys.MAP_PREDICT, {"t": f"{T0 + 3600:.0f}"})
            assert messages.grid_of(pred)[0].shape == SHAPE
            assert proc.poll() is None
            print(f"refused: {r.reason}")
        finally:
            session.close()
    finally:
        stop(proc)
    assert grid_path.read_bytes() == saved
