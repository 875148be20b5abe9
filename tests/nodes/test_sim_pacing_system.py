"""The sim node slows for a localiser that falls behind, in its own process on loopback.

``python -m nodes.cli node sim`` at 10x, and this test in the localiser's place: it
answers on ``{ns}/pose`` with a stamp that stops advancing (a localiser stalled on a busy
machine), and then falls silent (a localiser that died).
"""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh

from nodes.runtime import keys, messages
from nodes.runtime.config import load_stack
from nodes.runtime.node import (
    encoding_for,
    free_tcp_port,
    open_router,
    wait_for_nodes,
    zenoh_config,
)
from tests.helpers import wait_until

pytestmark = pytest.mark.system

NS = "robot"
REPO = Path(__file__).resolve().parents[2]
RTF = 10.0
MAX_LAG_S = 2.0
SILENT_WALL_S = 2.0


class Clock:
    """The sim's ``{ns}/clock``, as last heard."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.t_s: float | None = None

    def on_sample(self, sample: Any) -> None:
        msg = messages.decode(sample.payload.to_bytes(), keys.CLOCK.msgtype)
        with self._lock:
            self.t_s = messages.stamp_to_s(msg.clock)

    def now(self) -> float:
        with self._lock:
            assert self.t_s is not None
            return self.t_s


@pytest.fixture
def sim(tmp_path: Path) -> Iterator[tuple[zenoh.Session, Clock]]:
    zport = free_tcp_port()
    cfg = {
        "namespace": NS,
        "robot": str(REPO / "configs" / "robots" / "scitos_g5.yaml"),
        "use_sim_time": True,
        "zenoh": {"router_listen": [f"tcp/127.0.0.1:{zport}"]},
        "nodes": {"sim": {
            "world_path": str(REPO / "configs" / "office.yaml"),
            "can_port": free_tcp_port(), "laser_port": free_tcp_port(),
            "real_time_factor": RTF, "max_stack_lag_s": MAX_LAG_S,
            "stack_silent_wall_s": SILENT_WALL_S,
        }},
    }
    path = tmp_path / "stack.yaml"
    path.write_text(yaml.safe_dump(cfg))
    stack = load_stack(path)
    router = open_router(stack.zenoh.router_listen)
    proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "node", "sim", "--config",
                             str(path)], cwd=REPO)
    session = zenoh.open(zenoh_config(stack.zenoh))
    clock = Clock()
    sub = session.declare_subscriber(keys.CLOCK.key(NS), clock.on_sample)
    try:
        wait_for_nodes(session, NS, ["sim"], timeout_s=30.0)
        wait_until(lambda: clock.t_s is not None, timeout_s=10.0, what="the sim's clock")
        yield session, clock
    finally:
        sub.undeclare()
        session.close()
        proc.terminate()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
        router.close()


def pose_payload(t_s: float) -> bytes:
    m = messages
    pwc = m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
        pose=m.pose(0.55, 9.75, 0.0), covariance=np.zeros(36))
    return m.encode(m.msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
        header=m.header(t_s, "map"), pose=pwc), keys.POSE.msgtype)


def test_the_clock_slows_for_a_stalled_localiser_and_not_for_a_dead_one(
        sim: tuple[zenoh.Session, Clock]) -> None:
    session, clock = sim
    pub = session.declare_publisher(keys.POSE.key(NS))
    wait_until(lambda: pub.matching_status.matching, what="the sim's pose subscription")
    stalled_at = clock.now()
    enc = zenoh.Encoding(str(encoding_for(keys.POSE.msgtype)))
    stop = threading.Event()

    def answer() -> None:  # alive, but stuck on one scan
        while not stop.wait(0.1):
            pub.put(pose_payload(stalled_at), encoding=enc)

    answering = threading.Thread(target=answer, daemon=True)
    answering.start()
    try:
        # At 10x, 1.5 wall s would be 15 s of sim time; 2 s past the stall the clock
        # slows to real time, at which the devices go on streaming.
        wait_until(lambda: clock.now() >= stalled_at + MAX_LAG_S - 0.1, timeout_s=5.0,
                   what="the clock to reach the stall's allowance")
        slowed_from = clock.now()
        stop.wait(1.5)
        ran = clock.now() - slowed_from
        assert 0.5 < ran < 3.0, f"{ran:.2f} s of sim time in 1.5 wall s: not about real time"
    finally:
        stop.set()
        answering.join()
    # Silent for SILENT_WALL_S: not waited for any longer, the clock runs at 10x again.
    wait_until(lambda: clock.now() > stalled_at + MAX_LAG_S + 10.0,
               timeout_s=SILENT_WALL_S + 5.0, what="the clock to run on without a localiser")
    pub.undeclare()
