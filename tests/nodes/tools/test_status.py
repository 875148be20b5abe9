"""``fremen-nav status`` in-process on loopback Zenoh: live nodes with their keys and
types, rates, the last error (from a node's info and from ``{ns}/rosout``), nodes
without an info queryable, and the exit code when an expected node is missing."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from nodes import cli
from nodes.gt_localiser import GroundTruthLocaliserConfig, GroundTruthLocaliserNode
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.tools.status import _later, collect


@pytest.fixture
def localiser(stack: StackConfig, router: zenoh.Session) -> Iterator[GroundTruthLocaliserNode]:
    node = GroundTruthLocaliserNode(stack, GroundTruthLocaliserConfig(pose_period_s=0.0))
    node.announce()
    yield node
    node.close()


@pytest.fixture
def traffic(client: zenoh.Session) -> Iterator[None]:
    """Ground truth at about 50 Hz, and a node of one's own (a bare liveliness token, no
    info) that logs an error on rosout, for as long as the test runs."""
    stop = threading.Event()
    token = client.liveliness().declare_token(keys.liveliness_key("t", "bare"))
    gt_cls = messages.msg_class(keys.GROUND_TRUTH.msgtype)
    log_cls = messages.msg_class(keys.ROSOUT.msgtype)

    def run() -> None:
        t = 1000.0
        while not stop.wait(0.02):
            t += 0.02
            client.put(keys.GROUND_TRUTH.key("t"), messages.encode(
                gt_cls(header=messages.header(t, "map"), pose=messages.pose(1.0, 2.0, 0.0)),
                keys.GROUND_TRUTH.msgtype))
            client.put(keys.ROSOUT.key("t"), messages.encode(log_cls(
                stamp=messages.stamp(t), level=40, name="bare.io", msg="disk full\nsecond line",
                file="", function="", line=0), keys.ROSOUT.msgtype))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    yield
    stop.set()
    thread.join()
    token.undeclare()


def test_lists_nodes_keys_rates_and_last_errors(localiser: GroundTruthLocaliserNode,
                                                client: zenoh.Session, traffic: Any) -> None:
    localiser.log.warning("ground truth is late")  # before the window: in the node's info
    report = collect(client, "t", window_s=1.0, expected=("localiser", "bare"))
    assert report.ok and report.missing == []
    loc = report.nodes["localiser"]
    assert loc.info is not None and loc.info["implementation"] == "ground_truth"
    assert loc.publishes == {"t/pose": keys.POSE.msgtype, "t/particles": keys.PARTICLES.msgtype,
                             "t/rosout": keys.ROSOUT.msgtype}
    assert loc.subscribes == {"t/ground_truth": keys.GROUND_TRUTH.msgtype}
    assert loc.last_warning is not None and loc.last_warning["msg"] == "ground truth is late"
    assert report.rates_hz["t/ground_truth"] > 5.0 and report.rates_hz["t/pose"] > 5.0
    bare = report.nodes["bare"]
    assert bare.info is None
    assert bare.last_warning is not None and bare.last_warning["msg"] == "disk full"
    text = report.text()
    assert "localiser [ground_truth]" in text and "pub pose" in text
    assert "bare: alive (no info queryable)" in text and "ERROR" in text and "disk full" in text
    assert text.splitlines()[-1] == "ok"


def test_a_missing_expected_node_fails(localiser: GroundTruthLocaliserNode, endpoint: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["status", "--connect", endpoint, "--ns", "t", "--window", "0.3"]
    assert cli.main([*argv, "--expect", "localiser"]) == 0
    assert cli.main([*argv, "--expect", "localiser,mapper"]) == 1
    out = capsys.readouterr().out
    assert "mapper: MISSING" in out and out.rstrip().endswith("NOT OK: missing mapper")
    assert cli.main([*argv, "--expect", "mapper", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is False and doc["missing"] == ["mapper"]
    assert doc["nodes"]["localiser"]["info"]["publishes"]["t/pose"] == keys.POSE.msgtype


def test_the_later_warning_wins() -> None:
    a, b = {"stamp_s": 1.0, "msg": "a"}, {"stamp_s": 2.0, "msg": "b"}
    assert _later(a, b) is b and _later(b, a) is b and _later(None, a) is a
    assert _later(None, None) is None
