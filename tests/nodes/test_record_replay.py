"""Recorder → .rrd → replay on loopback Zenoh: the bytes replayed are the bytes recorded.

A synthetic session (valid CDR on the stack's keys, plus a malformed payload, an empty
one and a key outside the key space) is published through an in-process router to the
recorder node; the ``.rrd`` is read back and replayed at ``--fast`` to a capturing
subscriber; every message is compared by its SHA-256, per key and in order.
"""

from __future__ import annotations

import hashlib
import threading
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
import zenoh

from nodes.recorder import RecorderNode, RecorderNodeConfig
from nodes.recording import synthetic
from nodes.recording.archive import read_archive
from nodes.recording.playback import Player, ReplayOptions, schedule
from nodes.runtime import keys
from nodes.runtime.config import StackConfig, ZenohConfig
from nodes.runtime.node import encoding_for, wait_for_nodes, zenoh_config
from tests.helpers import wait_until

pytestmark = pytest.mark.system

NS = "t"


def sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


class Capture:
    def __init__(self, session: zenoh.Session, pattern: str) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[str, str, str]] = []
        self.sub = session.declare_subscriber(pattern, self._on)

    def _on(self, s: Any) -> None:
        with self.lock:
            self.items.append((str(s.key_expr), str(s.encoding), sha(s.payload.to_bytes())))

    def by_key(self) -> dict[str, list[tuple[str, str]]]:
        out: dict[str, list[tuple[str, str]]] = defaultdict(list)
        with self.lock:
            for k, e, h in self.items:
                out[k].append((e, h))
        return out


def published_session() -> list[tuple[str, str, bytes]]:
    msgs = [(m.topic.key(NS), str(encoding_for(m.topic.msgtype)), m.payload)
            for m in synthetic.session(3.0, particles=300, map_shape=(40, 60))]
    odd = [
        (keys.SCAN.key(NS), str(encoding_for(keys.SCAN.msgtype)), b"\x00\x01\x00\x00garbage"),
        (keys.ODOM.key(NS), str(encoding_for(keys.ODOM.msgtype)), b""),
        (f"{NS}/custom/note", "text/plain", "not in the key space ✓".encode()),
    ]
    return msgs[:50] + odd + msgs[50:]


def test_recorded_and_replayed_bytes_are_identical(router: zenoh.Session, endpoint: str,
                                                   tmp_path: Path) -> None:
    rrd = tmp_path / "session.rrd"
    stack = StackConfig(namespace=NS, use_sim_time=True, zenoh=ZenohConfig(router_listen=(endpoint,)))
    recorder = RecorderNode(stack, RecorderNodeConfig(rrd_path=str(rrd), stats_period_s=0.0))
    recorder.announce()
    session = zenoh.open(zenoh_config(stack.zenoh))
    sent = published_session()
    try:
        wait_for_nodes(session, NS, ["recorder"])
        pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                for k in dict.fromkeys(k for k, _e, _p in sent)}
        wait_until(lambda: all(p.matching_status.matching for p in pubs.values()),
                   what="the recorder's subscription")
        for k, e, p in sent:
            pubs[k].put(p, encoding=zenoh.Encoding(e))
        ours = {k for k, _e, _p in sent}
        wait_until(lambda: sum(c["received"] for k, c in recorder.core.stats().items()
                               if k in ours) == len(sent), timeout_s=30, what="all messages received")
    finally:
        recorder.close()
    assert rrd.exists()
    archive = read_archive(rrd)
    assert archive.namespace == NS and archive.timeline == "sim_time"
    recorded = defaultdict(list)
    for m in archive.messages:
        recorded[m.key].append((m.encoding, sha(m.payload)))
    expected = defaultdict(list)
    for k, e, p in sent:
        expected[k].append((e, sha(p)))
    for k, rows in expected.items():
        assert recorded[k] == rows, f"{k}: recorded bytes differ from those published"
    # The recorder's own log lines are in it too, on {ns}/rosout.
    assert any(m.key == keys.ROSOUT.key(NS) for m in archive.messages)

    capture = Capture(session, f"{NS}/**")
    events = schedule(archive, ReplayOptions(fast=True, start_delay_s=5.0))
    player = Player(session, events, ReplayOptions(fast=True, start_delay_s=5.0))
    try:
        result = player.play()
        total = sum(len(v) for v in recorded.values())
        wait_until(lambda: len(capture.items) >= total, timeout_s=30, what="the replay captured")
    finally:
        player.close()
        capture.sub.undeclare()
        session.close()
    assert result.messages == total
    assert capture.by_key() == recorded


def test_schedule_keeps_order_times_and_adds_a_clock_when_there_is_none(tmp_path: Path) -> None:
    from nodes.recording.archive import RawMessage, write_archive

    enc = str(encoding_for(keys.SCAN.msgtype))
    msgs = [RawMessage(i, f"{NS}/scan", enc, bytes([i]), 100.0 + 0.5 * i) for i in range(5)]
    msgs.insert(0, RawMessage(99, f"{NS}/map", "x", b"m", None))  # before any clock
    path = tmp_path / "s.rrd"
    write_archive(path, msgs, namespace=NS, timeline="robot_time", source="test")
    a = read_archive(path)
    assert [m.seq for m in a.messages] == [0, 1, 2, 3, 4, 99]
    ev = schedule(a, ReplayOptions(clock_hz=4.0))
    data = [e for e in ev if e.key != keys.CLOCK.key(NS)]
    clocks = [e for e in ev if e.key == keys.CLOCK.key(NS)]
    assert [e.payload for e in data] == [bytes([i]) for i in range(5)] + [b"m"]
    assert [e.t_s for e in data] == [100.0, 100.5, 101.0, 101.5, 102.0, 102.0]
    assert [round(e.t_s, 6) for e in clocks] == [100.0 + 0.25 * k for k in range(9)]
    # Each message follows the clock tick at or before its time.
    for i, e in enumerate(ev):
        if e.key != keys.CLOCK.key(NS):
            last_clock = max(c.t_s for c in ev[:i] if c.key == keys.CLOCK.key(NS))
            assert last_clock <= e.t_s < last_clock + 0.25
    only_scan = schedule(a, ReplayOptions(keys=("scan",), clock="none"))
    assert {e.key for e in only_scan} == {f"{NS}/scan"}
    with pytest.raises(ValueError, match="not in the recording: lidar"):
        schedule(a, ReplayOptions(keys=("lidar",)))


def test_the_replay_command_opens_a_router_with_listen(tmp_path: Path) -> None:
    import subprocess
    import sys

    from nodes.recording.archive import RawMessage, write_archive
    from nodes.runtime.node import free_tcp_port
    from tests.helpers import REPO

    enc = str(encoding_for(keys.ODOM.msgtype))
    msgs = [RawMessage(i, f"{NS}/odom", enc, bytes([i % 256]) * (i + 1), 50.0 + 0.01 * i)
            for i in range(300)]
    path = tmp_path / "l.rrd"
    write_archive(path, msgs, namespace=NS, timeline="sim_time", source="test")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "nodes.cli", "replay", str(path), "--listen",
                             endpoint, "--fast", "--start-delay", "30", "--keys", "odom"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        session = zenoh.open(zenoh_config(ZenohConfig(router_listen=(endpoint,))))
        capture = Capture(session, f"{NS}/**")
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        wait_until(lambda: len(capture.items) >= 600, what="the replayed messages")
        capture.sub.undeclare()
        session.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert [h for k, _e, h in capture.items if k == f"{NS}/odom"] == [sha(m.payload) for m in msgs]
    # The recording has no clock: a synthetic one at 100 Hz of session time goes with it.
    assert sum(k == keys.CLOCK.key(NS) for k, _e, _h in capture.items) == 300
    assert "replayed 600 messages on 2 keys" in out and "no subscriber" not in out
