"""The recorder's pipeline and the .rrd raw form, without Zenoh."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
import rerun as rr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nodes.recording import archive, synthetic
from nodes.recording.archive import ArchiveError, RawMessage, read_archive, write_archive
from nodes.recording.blueprint import blueprint
from nodes.recording.session import SessionRecorder, clock_of
from nodes.recording.views import Views
from nodes.runtime import keys, messages
from nodes.runtime.node import encoding_for

NS = "robot"


def entities(path: Path) -> set[str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {c.entity_path for c in rr.chunk.RrdReader(path).stream()}


def record(path: Path, msgs, **kw) -> SessionRecorder:
    rec = archive.new_recording()
    rec.save(archive.partial_path(path), default_blueprint=blueprint(archive.SIM_TIME))
    core = SessionRecorder(rec, NS, archive.SIM_TIME, Views(NS, (0.15, 0.0, 0.0)), **kw)
    for i, (key, enc, payload) in enumerate(msgs):
        core.submit(key, enc, payload, 1.0e9 + i)
        if i % 300 == 0:
            core.step()
            core.step_maps()
    core.step()
    core.step_maps()
    core.log_summary()
    archive.finish(rec, path)
    return core


def session_msgs(seconds: float = 4.0):
    return [(m.topic.key(NS), str(encoding_for(m.topic.msgtype)), m.payload)
            for m in synthetic.session(seconds, particles=200, map_shape=(30, 40))]


def test_a_session_is_recorded_raw_and_drawn(tmp_path: Path) -> None:
    path = tmp_path / "s.rrd"
    msgs = session_msgs()
    core = record(path, msgs)
    assert not archive.partial_path(path).exists()
    a = read_archive(path)
    assert [(m.key, m.encoding, m.payload) for m in a.messages] == msgs
    # Session times: the clock before each message (none before the first clock).
    clock_key = keys.CLOCK.key(NS)
    clock = None
    for m in a.messages:
        if m.key == clock_key:
            clock = clock_of(m.payload)
        assert (m.t_s is None) == (clock is None)
        if clock is not None:
            assert m.t_s == pytest.approx(clock, abs=1e-6)
    stats = core.stats()
    assert all(c["received"] == c["recorded"] and c["dropped"] == 0 for c in stats.values())
    got = entities(path)
    for e in ("/world/map", "/world/robot/scan", "/world/robot/particles", "/world/robot/plan",
              "/world/robot/pose", "/world/robot/ground_truth",
              "/speed/cmd_vel/v", "/speed/odom/v", "/battery/voltage_v", "/localisation/error_m",
              "/log/rosout/localiser", "/log/nav", "/recorder/stats", "/raw/robot/scan"):
        assert e in got, e
    assert rr.chunk.RrdReader(path).blueprints(), "the blueprint is saved with the recording"


def test_an_overfull_queue_drops_and_counts_per_key(tmp_path: Path) -> None:
    rec = archive.new_recording()
    rec.save(archive.partial_path(tmp_path / "d.rrd"))
    core = SessionRecorder(rec, NS, archive.ROBOT_TIME, None, max_pending_bytes=100)
    assert core.submit("robot/a", "x", b"1" * 60, 1.0)
    assert not core.submit("robot/b", "x", b"2" * 60, 2.0)
    core.step()
    assert core.submit("robot/b", "x", b"3" * 60, 3.0)
    core.step()
    archive.finish(rec, tmp_path / "d.rrd")
    s = core.stats()
    assert (s["robot/b"]["received"], s["robot/b"]["recorded"], s["robot/b"]["dropped"]) == (2, 1, 1)
    assert "dropped" in core.summary()
    assert [m.payload[:1] for m in read_archive(tmp_path / "d.rrd").messages] == [b"1", b"3"]


keys_st = st.sampled_from(["robot/scan", "robot/odom", "robot/map/events", "other/x-y_z"])


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(keys_st, st.text(max_size=30), st.binary(max_size=300),
                          st.one_of(st.none(), st.floats(0, 2e9, allow_nan=False))), max_size=40))
def test_the_raw_form_round_trips_any_bytes(tmp_path: Path, rows) -> None:
    msgs = [RawMessage(i, k, e, p, t) for i, (k, e, p, t) in enumerate(rows)]
    path = tmp_path / "r.rrd"
    write_archive(path, msgs, namespace=NS, timeline=archive.ROBOT_TIME, source="test")
    back = read_archive(path)
    assert [(m.seq, m.key, m.encoding, m.payload) for m in back.messages] == \
        [(m.seq, m.key, m.encoding, m.payload) for m in msgs]
    for a, b in zip(msgs, back.messages, strict=True):
        assert (a.t_s is None) == (b.t_s is None)
        if a.t_s is not None:
            assert b.t_s == pytest.approx(a.t_s, abs=1e-6)


def test_clock_payloads() -> None:
    c = messages.msg_class(keys.CLOCK.msgtype)(clock=messages.stamp(12.25))
    assert clock_of(messages.encode(c, keys.CLOCK.msgtype)) == 12.25
    assert clock_of(b"junk") is None


# ---------------------------------------------------------------------- bad input
def test_bad_rrd_files_get_a_clear_error_naming_the_file(tmp_path: Path) -> None:
    good = tmp_path / "good.rrd"
    write_archive(good, [RawMessage(i, "robot/scan", "x", bytes(200), float(i)) for i in range(3000)],
                  namespace=NS, timeline=archive.ROBOT_TIME, source="test")
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    text = tmp_path / "text.rrd"
    text.write_text("hello, I am not a recording\n" * 10)
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    foreign = tmp_path / "foreign.rrd"
    rec = rr.RecordingStream("someone-else")
    rec.save(foreign)
    rec.log("points", rr.Points3D([[0.0, 0.0, 0.0]]))
    rec.flush()
    rec.disconnect()
    cases = {
        tmp_path / "missing.rrd": "no such file",
        tmp_path: "is a directory",
        text: "not a readable rerun recording",
        empty: "not a readable rerun recording",
        cut: "truncated",
        foreign: "not a fremen-nav session",
    }
    for path, what in cases.items():
        with pytest.raises(ArchiveError, match=what) as err:
            read_archive(path)
        assert str(err.value).startswith(f"{path}: ")
    part = read_archive(cut, allow_truncated=True)
    assert part.truncated and 0 < len(part.messages) < 3000


def test_the_cli_reports_bad_files_without_a_traceback(tmp_path: Path, capsys) -> None:
    from nodes.cli import main

    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"RRF2" + bytes(100))
    assert main(["replay", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"fremen-nav: {bad}: ") and "Traceback" not in err
    assert main(["import", "rosbag", str(bad), "-o", str(tmp_path / "o.rrd")]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"fremen-nav: {bad}: not a readable ROS bag") and "Traceback" not in err
