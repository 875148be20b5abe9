"""The CARMEN log reader: literal lines, corrupt lines, gzip, and the ACES log."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from fremen.carmen import LaserRecord, OdomRecord, ReadStats, iter_log, parse_line, read_log
from tests.helpers import ACES, needs_aces

FLASER_3 = "FLASER 3 1.0 2.0 50.0 1.5 -2.0 0.25 1.4 -2.1 0.2 12.5 host 12.6"
ODOM = "ODOM 1.0 2.0 0.5 0.3 0.1 0.0 10.25 pippo 10.26"
ROBOTLASER = (
    "ROBOTLASER1 0 -1.5708 3.14159 0.0174533 81.9 0.01 0 4 1.0 2.0 3.0 4.0 0 "
    "0.1 0.2 0.3 0.0 0.1 0.25 0.5 0.0 0.5 0.3 0.2 99.0 host 99.1"
)


def test_literal_lines() -> None:
    o = parse_line(ODOM)
    assert isinstance(o, OdomRecord)
    assert o.pose == (1.0, 2.0, 0.5) and o.timestamp_s == 10.25 and o.tv_mps == 0.3
    f = parse_line(FLASER_3)
    assert isinstance(f, LaserRecord)
    np.testing.assert_array_equal(f.ranges_m, [1.0, 2.0, 50.0])
    assert f.laser_pose == (1.5, -2.0, 0.25) and f.odom_pose == (1.4, -2.1, 0.2)
    assert math.isclose(f.angle_min_rad, -math.pi / 2) and math.isclose(
        f.angle_increment_rad, math.pi / 2
    )
    r = parse_line(ROBOTLASER)
    assert isinstance(r, LaserRecord)
    assert r.max_range_m == 81.9 and r.ranges_m.size == 4 and r.laser_pose == (0.1, 0.2, 0.3)
    assert r.odom_pose == (0.0, 0.1, 0.25) and r.timestamp_s == 99.0
    rl = parse_line(FLASER_3.replace("FLASER", "RLASER"))
    assert isinstance(rl, LaserRecord) and math.isclose(rl.angle_min_rad, math.pi / 2)
    even = parse_line("FLASER 180 " + " ".join(["1"] * 180) + " 0 0 0 0 0 0 1 h 1")
    assert isinstance(even, LaserRecord)
    assert math.isclose(even.angle_min_rad, -math.pi / 2) and math.isclose(
        even.angle_increment_rad, math.radians(1)
    )
    assert (
        parse_line("# comment") is None and parse_line("NEFF 30") is None and parse_line("") is None
    )


@pytest.mark.parametrize(
    "line",
    [
        "FLASER 3 1.0 2.0",  # truncated
        "FLASER x 1 2 3",  # bad count
        "FLASER 3 1.0 abc 3.0 0 0 0 0 0 0 1 h 1",  # non-numeric range
        "FLASER 1 1.0 0 0 0 0 0 0 1 h",  # missing logger timestamp
        "ODOM 1 2 nan 0 0 0 1 h 1",  # non-finite pose
        "ODOM 1 2",
        "ROBOTLASER1 0 0 3.1 0.1 80 0.01 0 2 1.0",
    ],
)
def test_corrupt_lines_raise_value_error(line: str) -> None:
    with pytest.raises(ValueError):
        parse_line(line)


def test_iter_counts_and_skips(tmp_path: Path) -> None:
    text = "\n".join(
        [
            "# header",
            "PARAM robot_front_laser_max 50.0 nohost 0",
            ODOM,
            "FLASER 3 1.0",
            FLASER_3,
            "NEFF 30",
            "\x00\x01garbage",
            ROBOTLASER,
            "",
        ]
    )
    plain = tmp_path / "log.txt"
    plain.write_text(text)
    gz = tmp_path / "log.gz"
    with gzip.open(gz, "wt") as fh:
        fh.write(text)
    for path in (plain, gz):
        stats = ReadStats()
        recs = list(iter_log(path, stats))
        assert [type(r).__name__ for r in recs] == ["OdomRecord", "LaserRecord", "LaserRecord"]
        assert stats.records == {"ODOM": 1, "FLASER": 1, "ROBOTLASER1": 1}
        assert stats.n_skipped == 1 and stats.skipped[0][0] == 4 and "FLASER" in stats.skipped[0][1]
        assert stats.ignored["NEFF"] == 1 and stats.params == {"robot_front_laser_max": "50.0"}


def test_truncated_gzip_keeps_what_was_read(tmp_path: Path) -> None:
    raw = gzip.compress(("\n".join([ODOM] * 2000) + "\n").encode())
    path = tmp_path / "cut.gz"
    path.write_bytes(raw[: len(raw) // 2])
    log = read_log(path)
    assert 0 < len(log.odometry) < 2000
    assert log.stats.skipped and "read error" in log.stats.skipped[-1][1]


@needs_aces
def test_aces_log() -> None:
    log = read_log(ACES)
    assert len(log.lasers) == 440 and len(log.odometry) == 7814
    assert log.stats.n_skipped == 0 and log.stats.ignored["NEFF"] == 440
    first = log.lasers[0]
    assert first.kind == "FLASER" and first.ranges_m.size == 180 and first.laser_pose is not None
    ts = np.array([r.timestamp_s for r in log.lasers])
    assert np.all(np.diff(ts) > 0)
