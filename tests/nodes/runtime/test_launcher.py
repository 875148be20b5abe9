"""The launcher's supervision (nodes/launcher.py)."""

from __future__ import annotations

import sys
import time

import pytest

from nodes.runtime.config import ConfigError
from nodes.runtime.launcher import BACKOFF_START_S, Launcher
from tests.helpers import write_stack

pytestmark = pytest.mark.system


def test_a_node_that_dies_is_restarted_with_backoff(tmp_path, endpoint):
    marker = tmp_path / "runs"
    script = f"open({str(marker)!r}, 'a').write('x'); raise SystemExit(3)"
    cfg = write_stack(tmp_path / "s.yaml", endpoint, {"flaky": {"command": [sys.executable, "-c", script]}})
    launcher = Launcher(cfg)
    launcher.start()
    try:
        child = launcher.children[0]
        deadline = time.monotonic() + 30
        # Three runs ended: the first and two restarts.
        while len(child.exits) < 3 and time.monotonic() < deadline:
            launcher.poll()
            time.sleep(0.05)
        assert child.restarts >= 2
        assert set(child.exits) == {3}
        assert child.backoff_s >= 4 * BACKOFF_START_S
        assert len(marker.read_text()) >= 3
    finally:
        launcher.shutdown()


def test_unknown_node_or_bad_section_fails_at_start_up(tmp_path, endpoint):
    cfg = write_stack(tmp_path / "s.yaml", endpoint, {"teleporter": {}})
    with pytest.raises(ValueError, match="no built-in node 'teleporter'"):
        Launcher(cfg)
    cfg = write_stack(tmp_path / "s.yaml", endpoint, {"map_server": {"grid_path": "g", "colour": 1}})
    with pytest.raises(ConfigError, match="unknown key 'nodes.map_server.colour'"):
        Launcher(cfg)
