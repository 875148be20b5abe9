"""CARMEN logs into ROS 2 bags on our keys (``fremen-nav import carmen``)."""

from __future__ import annotations

import gzip
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from nodes.cli import main
from nodes.runtime import keys
from nodes.tools.carmen import import_carmen, read_bag
from tests.helpers import ACES, needs_aces


def small_log(path: Path, odom_moves: bool = True) -> Path:
    lines = ["# a hand-made log", "PARAM robot_frontlaser_offset 0.1 nohost 0"]
    for k in range(5):
        x = 0.5 * k if odom_moves else 0.0
        lines.append(f"ODOM {x} 0 0 0.5 0 0 {k + 1.0:.1f} host {k + 1.0:.1f}")
        ranges = " ".join(["1.5"] * 179 + ["50"])
        # The laser pose is the *corrected* one: 0.3 m per step, so it differs from ODOM.
        lines.append(f"FLASER 180 {ranges} {0.3 * k + 0.1} 0.2 0.0 {x} 0 0 "
                     f"{k + 1.5:.1f} host {k + 1.5:.1f}")
    lines.append("RLASER 3 1 1 1 0 0 0 0 0 0 9.0 host 9.0")
    lines.append("FLASER 180 1 2 3 truncated")
    with gzip.open(path, "wt") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def test_import_writes_our_types_in_time_order(tmp_path: Path) -> None:
    log = small_log(tmp_path / "tiny.log.gz")
    s = import_carmen(log, tmp_path / "bag", ns="r")
    assert (s.scans, s.ground_truth, s.odometry) == (5, 5, 5)
    assert s.odometry_source == "log ODOM"
    assert s.skipped_lasers == Counter({"RLASER": 1}) and s.skipped_lines == 1
    rows = list(read_bag(tmp_path / "bag"))
    assert Counter(k for k, _, _ in rows) == {"r/scan": 5, "r/odom": 5, "r/ground_truth": 5}
    times = [t for _, t, _ in rows]
    assert times == sorted(times)
    for key, t, msg in rows:
        assert msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 == pytest.approx(t)
        suffix = key.split("/", 1)[1]
        assert msg.__msgtype__ == keys.topic_for_suffix(suffix).msgtype
    scan = next(m for k, _, m in rows if k == "r/scan")
    r = np.asarray(scan.ranges)
    assert r.size == 180 and scan.range_max == 50.0 and math.isinf(r[-1]) and r[0] == 1.5
    # As fremen.carmen reads the old format: 180 readings from -90 deg at 1 deg steps.
    assert scan.angle_min == pytest.approx(-math.pi / 2) and scan.angle_increment == pytest.approx(math.pi / 180)
    assert scan.header.frame_id == "laser"
    # Ground truth is base_link: the laser pose moved back by robot_frontlaser_offset.
    gts = [m for k, _, m in rows if k == "r/ground_truth"]
    assert gts[2].pose.position.x == pytest.approx(0.6) and gts[0].header.frame_id == "map"
    odo = [m for k, _, m in rows if k == "r/odom"]
    assert odo[3].pose.pose.position.x == pytest.approx(1.5)
    assert odo[3].twist.twist.linear.x == pytest.approx(0.5)
    with pytest.raises(FileExistsError):
        import_carmen(log, tmp_path / "bag")


def test_synthetic_odometry_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = small_log(tmp_path / "still.log.gz", odom_moves=False)
    out = tmp_path / "bag.mcap.d"
    assert main(["import", "carmen", str(log), "-o", str(out), "--ns", "q", "--storage", "mcap",
                 "--seed", "4"]) == 0
    assert "synthetic, seed 4" in capsys.readouterr().out
    odo = [m for k, _, m in read_bag(out) if k == "q/odom"]
    x = [m.pose.pose.position.x for m in odo]
    assert len(odo) == 5 and x[0] == 0.0 and 1.0 < x[-1] < 1.4  # 1.2 m with 5 % noise
    assert main(["import", "carmen", str(log), "-o", str(out)]) == 1  # exists, no --force
    assert main(["import", "carmen", str(log), "-o", str(out), "--force",
                 "--odometry", "log"]) == 0


@needs_aces
def test_aces_gets_synthetic_odometry(tmp_path: Path) -> None:
    s = import_carmen(ACES, tmp_path / "aces")
    # Its ODOM lines follow the corrected poses: they are no wheel odometry.
    assert s.odometry_source.startswith("synthetic") and s.scans == s.odometry == 440
    n = Counter(k for k, _, _ in read_bag(tmp_path / "aces"))
    assert n == {"robot/scan": 440, "robot/odom": 440, "robot/ground_truth": 440}


def test_an_rrd_output_holds_the_same_messages_as_the_bag(tmp_path: Path) -> None:
    from nodes.recording.archive import read_archive
    from nodes.runtime import messages

    log = small_log(tmp_path / "tiny.log.gz")
    import_carmen(log, tmp_path / "bag", ns="r")
    s = import_carmen(log, tmp_path / "tiny.rrd", ns="r")
    assert (s.scans, s.ground_truth, s.odometry) == (5, 5, 5)
    a = read_archive(tmp_path / "tiny.rrd")
    assert a.namespace == "r" and a.timeline == "robot_time" and a.source == "carmen:tiny.log.gz"
    bag = [(k, t, messages.encode(m, m.__msgtype__)) for k, t, m in read_bag(tmp_path / "bag")]
    rrd = [(m.key, m.t_s, m.payload) for m in a.messages]
    assert [(k, p) for k, _, p in rrd] == [(k, p) for k, _, p in bag]
    assert [t for _, t, _ in rrd] == pytest.approx([t for _, t, _ in bag])
