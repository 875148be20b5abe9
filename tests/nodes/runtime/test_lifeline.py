"""A child started with :func:`child_env` dies with its parent, even a SIGKILLed one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from nodes.runtime.lifeline import PARENT_PID_ENV, child_env, die_with_parent
from tests.helpers import REPO, wait_until

CHILD = ("from nodes.runtime.lifeline import die_with_parent; die_with_parent(); "
         "import sys, time; print('up', flush=True); time.sleep(120)")
PARENT = ("import subprocess, sys; from nodes.runtime.lifeline import child_env; "
          f"c = subprocess.Popen([sys.executable, '-c', {CHILD!r}], env=child_env(), "
          "stdout=subprocess.PIPE, text=True); "
          "assert c.stdout.readline() == 'up\\n'; print(c.pid, flush=True); "
          "import time; time.sleep(120)")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by init) counts as gone.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")
def test_a_child_dies_when_its_parent_is_killed() -> None:
    parent = subprocess.Popen([sys.executable, "-c", PARENT], cwd=REPO, stdout=subprocess.PIPE,
                              text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        assert alive(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        wait_until(lambda: not alive(child), timeout_s=20, what="the orphan to stop")
    finally:
        parent.kill()


def test_the_environment_names_this_process_and_is_not_passed_on(
        monkeypatch: pytest.MonkeyPatch) -> None:
    env = child_env({"A": "1"}, B="2")
    assert env == {"A": "1", "B": "2", PARENT_PID_ENV: str(os.getpid())}
    monkeypatch.setenv(PARENT_PID_ENV, str(os.getppid()))
    die_with_parent()  # our parent is alive: nothing happens
    assert PARENT_PID_ENV not in os.environ


def test_a_child_whose_parent_is_already_gone_does_not_start(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(PARENT_PID_ENV, "999999999")
    with pytest.raises(SystemExit, match="is gone"):
        die_with_parent()
