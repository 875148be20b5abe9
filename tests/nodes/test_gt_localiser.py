"""The ground-truth localiser in-process on loopback Zenoh: the simulator's pose as the
localiser's outputs, bad input dropped and counted, outputs paced by stamp."""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from nodes.gt_localiser import GroundTruthLocaliserConfig, GroundTruthLocaliserNode, _due
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig


@pytest.fixture
def node(stack: StackConfig, router: zenoh.Session) -> Iterator[GroundTruthLocaliserNode]:
    n = GroundTruthLocaliserNode(stack, GroundTruthLocaliserConfig(
        pose_period_s=0.5, particles_period_s=-1.0, std_xy_m=0.02))
    n.announce()
    yield n
    n.close()


def truth(t: float, x: float, y: float, yaw: float, frame: str = "map") -> Any:
    return messages.msg_class(keys.GROUND_TRUTH.msgtype)(
        header=messages.header(t, frame), pose=messages.pose(x, y, yaw))


def test_publishes_the_ground_truth_as_the_pose_paced_by_stamp(
        node: GroundTruthLocaliserNode, client: zenoh.Session) -> None:
    got: queue.Queue[Any] = queue.Queue()
    sub = client.declare_subscriber(keys.POSE.key("t"), lambda s: got.put(
        messages.decode(s.payload.to_bytes(), keys.POSE.msgtype)))
    parts = client.declare_subscriber(keys.PARTICLES.key("t"), lambda s: got.put("particles"))
    try:
        # Until the subscription is matched: probe stamps, before the real ones.
        deadline = time.monotonic() + 30
        while got.empty():
            assert time.monotonic() < deadline, "the pose subscription never matched"
            node._last_pose_t = None
            node.on_ground_truth(truth(1.0, 0.0, 0.0, 0.0))
            time.sleep(0.05)
        node._last_pose_t = None
        for i in range(11):  # 1.0 s of stamps at 10 Hz: due at 0, 0.5, 1.0
            node.on_ground_truth(truth(100.0 + 0.1 * i, 1.0 + i, 2.0, 0.3))
        node.on_ground_truth(truth(50.0, 7.0, 8.0, -1.0))  # the sim restarted: at once
        msgs: list[Any] = []
        while len(msgs) < 4:  # a late probe (stamp 1.0) may still come in
            m = got.get(timeout=10)
            if m == "particles" or messages.stamp_to_s(m.header.stamp) != 1.0:
                msgs.append(m)
    finally:
        sub.undeclare()
        parts.undeclare()
    assert "particles" not in msgs
    assert [round(messages.stamp_to_s(m.header.stamp), 3) for m in msgs] == [
        100.0, 100.5, 101.0, 50.0]
    assert [m.pose.pose.position.x for m in msgs] == pytest.approx([1.0, 6.0, 11.0, 7.0])
    assert messages.yaw_of(msgs[0].pose.pose.orientation) == pytest.approx(0.3)
    assert all(m.header.frame_id == "map" for m in msgs)
    cov = np.asarray(msgs[0].pose.covariance).reshape(6, 6)
    assert cov[0, 0] == pytest.approx(0.02 ** 2) and cov[5, 5] > 0


def test_bad_ground_truth_is_dropped_and_counted(node: GroundTruthLocaliserNode) -> None:
    node.on_ground_truth(truth(1.0, 1.0, 2.0, 0.0, frame="odom"))
    node.on_ground_truth(truth(1.0, math.nan, 2.0, 0.0))
    assert node.drops.counts["bad_ground_truth"] == 2
    assert node._last_pose_t is None


@given(st.floats(0.0, 10.0), st.lists(st.floats(0.0, 100.0), min_size=1, max_size=30))
def test_due_at_most_once_per_period_unless_time_goes_back(period: float, ts: list[float]) -> None:
    last = None
    for t in ts:
        if _due(last, period, t):
            assert last is None or t - last >= period or t < last
            last = t
    assert not _due(None, -1.0, 0.0)


def test_config_refuses_bad_values() -> None:
    for bad in ({"pose_period_s": -1.0}, {"pose_period_s": math.inf}, {"std_xy_m": 0.0}):
        with pytest.raises(ValueError):
            GroundTruthLocaliserConfig(**bad)
