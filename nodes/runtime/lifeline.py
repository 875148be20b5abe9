"""Child processes that die with their parent.

``fremen-nav up`` runs every node as a child, and the demo, the tests and the stack
helpers run ``up`` as a child. A parent that is killed outright (SIGKILL, a test's
timeout, the OOM killer) runs no clean-up, and its stack would live on, driving a robot
and holding ports and CPU. So a spawner names itself in the child's environment, and the
child asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) for SIGTERM when that parent
dies; its own SIGTERM handler then stops it cleanly. Elsewhere the child only checks that
its parent is still there when it starts.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Mapping

#: The spawner's pid, in the child's environment.
PARENT_PID_ENV = "FREMEN_NAV_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def child_env(base: Mapping[str, str] | None = None, **extra: str) -> dict[str, str]:
    """The environment for a child that must die with this process."""
    env = dict(os.environ if base is None else base)
    env.update(extra)
    env[PARENT_PID_ENV] = str(os.getpid())
    return env


def die_with_parent() -> None:
    """Call first in a child: SIGTERM when the parent named in the environment dies.

    Exits at once if that parent has died already (between its fork and this call).
    Without the variable (a process started by hand) nothing changes.
    """
    raw = os.environ.pop(PARENT_PID_ENV, None)
    if not raw:
        return
    try:
        parent = int(raw)
    except ValueError:
        return
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:
        raise SystemExit(f"fremen-nav: parent process {parent} is gone; not starting")


def stop_child(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT,
               timeout_s: float = 30.0) -> None:
    """Stop a child cleanly: ``sig`` (SIGINT, as Ctrl-C), then SIGKILL if it lingers
    past ``timeout_s``."""
    if proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
