"""``fremen-nav drift``: straight legs, the estimate's and the odometry's displacement
errors over them, and the command on a recorded session."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nodes import cli
from nodes.recording import synthetic
from nodes.recording.archive import SIM_TIME
from nodes.recording.session import write_session
from nodes.runtime import keys
from nodes.runtime.node import encoding_for
from nodes.tools.drift import Tracks, legs


def corridor(seconds: float = 60.0, hz: float = 10.0, v_mps: float = 0.5) -> np.ndarray:
    t = np.arange(0.0, seconds, 1.0 / hz)
    return np.stack([t, v_mps * t, np.full(t.size, 9.75)], axis=1)


def in_frame(track: np.ndarray, yaw: float, dx: float, dy: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    out = track.copy()
    out[:, 1] = c * track[:, 1] - s * track[:, 2] + dx
    out[:, 2] = s * track[:, 1] + c * track[:, 2] + dy
    return out


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), yaw=st.floats(-math.pi, math.pi))
def test_an_estimate_that_follows_the_odometry_has_its_error_on_every_leg(seed: int, yaw: float) -> None:
    truth = corridor()
    rng = np.random.default_rng(seed)
    walk = truth.copy()
    walk[:, 1] += np.cumsum(rng.normal(0.0, 0.003, truth.shape[0]))
    odom = in_frame(walk, yaw, 3.0, -2.0)  # its own frame: rotated and shifted
    est = walk.copy()
    est[:, 1:3] += (0.05, -0.02)  # an offset in the map frame changes no displacement
    found = legs(Tracks(truth, est, odom), leg_m=10.0)
    assert len(found) == 2  # 30 m driven: legs of 10 m that do not overlap
    for leg in found:
        assert leg.est_error_m == pytest.approx(leg.odom_error_m, abs=1e-9)
        assert leg.length_m >= 10.0


def test_an_estimate_kept_right_has_no_displacement_error() -> None:
    truth = corridor()
    odom = truth.copy()
    odom[:, 1] *= 1.01  # a 1 % scale error
    found = legs(Tracks(truth, truth.copy(), odom), leg_m=10.0)
    assert len(found) == 2
    for leg in found:
        assert leg.est_error_m == pytest.approx(0.0, abs=1e-9)
        assert leg.odom_error_m == pytest.approx(0.01 * leg.length_m, rel=1e-3)


def test_a_curved_path_or_a_warp_gives_no_leg() -> None:
    t = np.arange(0.0, 60.0, 0.1)
    a = t / 6.0
    circle = np.stack([t, 3.0 * np.sin(a), 3.0 - 3.0 * np.cos(a)], axis=1)
    assert legs(Tracks(circle, circle, circle), leg_m=10.0) == []
    truth = corridor()
    warped = truth.copy()
    warped[truth[:, 0] > 25.0, 0] += 3600.0  # a gap of an hour in the middle of a 30 m drive
    found = legs(Tracks(warped, warped, warped), leg_m=10.0)
    assert len(found) == 2
    assert all(leg.t1_s < 26.0 or leg.t0_s > 3600.0 for leg in found)


def test_bad_arguments_are_refused() -> None:
    truth = corridor()
    with pytest.raises(ValueError):
        legs(Tracks(truth, truth, truth), leg_m=0.0)


def test_the_command_on_a_recorded_session(tmp_path: Path) -> None:
    ns = "bench"
    msgs = [(m.topic.key(ns), str(encoding_for(m.topic.msgtype)), m.payload, m.t_s)
            for m in synthetic.session(40.0, particles=50, map_shape=(30, 40))]
    pose_key = keys.POSE.key(ns)
    msgs.insert(200, (pose_key, str(encoding_for(keys.POSE.msgtype)), b"not cdr", msgs[199][3]))
    rrd = tmp_path / "s.rrd"
    write_session(rrd, msgs, namespace=ns, timeline=SIM_TIME, source="test",
                  laser_mount=(0.0, 0.0, 0.0))
    out = tmp_path / "drift.json"
    assert cli.main(["drift", str(rrd), "--leg-m", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    fig = {f["name"]: f["value"] for f in doc["figures"]}
    # A 3 m circle at 0.5 m/s: a 1 m arc is straight enough (chord 0.995 m), 20 legs.
    assert fig["straight legs"] == len(doc["legs"]) >= 15
    assert fig["messages left out (undecodable or not finite)"] == 1
    # The synthetic estimate is the truth with 2 cm of noise per axis, the odometry
    # drifts by (1, -0.5) cm/s in its frame.
    assert 0.02 < fig["localisation error p95"] < 0.08
    assert 0.005 < fig["odometry's displacement error over a leg, sd"] < 0.05
    assert abs(fig["estimate's error against the odometry's, correlation"]) < 0.6


def test_a_recording_without_poses_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ns = "bench"
    msgs = [(m.topic.key(ns), str(encoding_for(m.topic.msgtype)), m.payload, m.t_s)
            for m in synthetic.session(2.0, particles=10, map_shape=(10, 10))
            if m.topic is not keys.POSE]
    rrd = tmp_path / "s.rrd"
    write_session(rrd, msgs, namespace=ns, timeline=SIM_TIME, source="test",
                  laser_mount=(0.0, 0.0, 0.0))
    assert cli.main(["drift", str(rrd)]) == 1
    assert "needs poses" in capsys.readouterr().err
