"""``fremen-nav import rosbag``: ROS 1, rosbag2 sqlite3 and MCAP bags into a replayable .rrd.

The bags are written here with rosbags' own writers, each with the types of its ROS
version (ROS 1 Noetic, ROS 2 Humble), so the import converts rather than copies.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from nodes.cli import main
from nodes.recording.archive import read_archive
from nodes.recording.playback import ReplayOptions, schedule
from nodes.runtime import keys, messages
from nodes.tools.rosbag import BagError, import_rosbag, parse_mapping

N = 20


def bag_messages(ts: Any, ros1: bool, odometry: bool) -> list[tuple[str, str, Any, float]]:
    T = ts.types
    def hdr(t: float, frame: str) -> Any:
        kw: dict[str, Any] = {"stamp": T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9))),
                              "frame_id": frame}
        if ros1:
            kw["seq"] = 7
        return T["std_msgs/msg/Header"](**kw)

    vec, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    out = []
    for i in range(N):
        t = 1000.0 + 0.1 * i
        yaw = 0.02 * i
        q = quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        out.append(("/base_scan", "sensor_msgs/msg/LaserScan", T["sensor_msgs/msg/LaserScan"](
            header=hdr(t, "base_laser_link"), angle_min=-1.0, angle_max=1.0, angle_increment=0.5,
            time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=20.0,
            ranges=np.array([1.0, 2.0, 3.0, np.inf, 5.0], np.float32) + i,
            intensities=np.zeros(0, np.float32)), t))
        if odometry:
            P, PWC = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
            TW, TWC = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
            out.append(("/odom", "nav_msgs/msg/Odometry", T["nav_msgs/msg/Odometry"](
                header=hdr(t, "odom"), child_frame_id="base_link",
                pose=PWC(pose=P(position=T["geometry_msgs/msg/Point"](x=0.1 * i, y=0.0, z=0.0),
                                orientation=q), covariance=np.arange(36, dtype=np.float64)),
                twist=TWC(twist=TW(linear=vec(x=1.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.2)),
                          covariance=np.zeros(36))), t))
        tf = T["geometry_msgs/msg/TransformStamped"](
            header=hdr(t, "odom"), child_frame_id="base_link",
            transform=T["geometry_msgs/msg/Transform"](translation=vec(x=0.1 * i, y=0.0, z=0.0), rotation=q))
        other = T["geometry_msgs/msg/TransformStamped"](
            header=hdr(t, "base_link"), child_frame_id="laser",
            transform=T["geometry_msgs/msg/Transform"](translation=vec(x=0.2, y=0.0, z=0.0), rotation=q))
        out.append(("/tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[other, tf]), t))
    out.append(("/chatter", "std_msgs/msg/String", T["std_msgs/msg/String"](data="hi"), 1000.05))
    return sorted(out, key=lambda r: r[3])


def write_bag(path: Path, kind: str, odometry: bool = False) -> Path:
    if kind == "ros1":
        ts = get_typestore(Stores.ROS1_NOETIC)
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        bag = path / "session.bag"
        with Writer1(bag) as w:
            conns: dict[str, Any] = {}
            for topic, typ, msg, t in bag_messages(ts, True, odometry):
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, typ, typestore=ts)
                w.write(conns[topic], int(round(t * 1e9)), ts.serialize_ros1(msg, typ))
        return bag
    ts = get_typestore(Stores.ROS2_HUMBLE)
    bag = path / f"session_{kind}"
    shutil.rmtree(bag, ignore_errors=True)
    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    with Writer2(bag, version=8, storage_plugin=plugin) as w:
        conns = {}
        for topic, typ, msg, t in bag_messages(ts, False, odometry):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], int(round(t * 1e9)), bytes(ts.serialize_cdr(msg, typ)))
    return bag


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_scans_and_tf_odometry_become_our_keys_and_replay(tmp_path: Path, kind: str) -> None:
    bag = write_bag(tmp_path, kind)
    out = tmp_path / "s.rrd"
    summary = import_rosbag(bag, out, ns="robot")
    assert summary.written == {"robot/scan": N, "robot/odom": N}
    assert "/chatter" in summary.skipped
    a = read_archive(out)
    assert a.namespace == "robot" and a.timeline == "robot_time"
    scans = [m for m in a.messages if m.key == "robot/scan"]
    odoms = [m for m in a.messages if m.key == "robot/odom"]
    assert [m.encoding for m in scans[:1]] == ["application/cdr;sensor_msgs/msg/LaserScan"]
    s5 = messages.decode(scans[5].payload, keys.SCAN.msgtype)
    assert messages.stamp_to_s(s5.header.stamp) == pytest.approx(1000.5)
    np.testing.assert_array_equal(s5.ranges, np.array([6, 7, 8, np.inf, 10], np.float32))
    assert s5.header.frame_id == "base_laser_link" and scans[5].t_s == pytest.approx(1000.5)
    o = [messages.decode(m.payload, keys.ODOM.msgtype) for m in odoms]
    assert o[5].header.frame_id == "odom" and o[5].child_frame_id == "base_link"
    assert o[5].pose.pose.position.x == pytest.approx(0.5)
    assert messages.yaw_of(o[5].pose.pose.orientation) == pytest.approx(0.1)
    # The twist comes from successive transforms: 0.1 m (along x, while the heading is
    # 0.08 rad) and 0.02 rad per 0.1 s.
    assert o[5].twist.twist.linear.x == pytest.approx(math.cos(0.08), rel=1e-6)
    assert o[5].twist.twist.angular.z == pytest.approx(0.2, rel=1e-3)
    ev = schedule(a, ReplayOptions())
    assert sum(e.key == "robot/clock" for e in ev) > 100  # a synthetic clock at 100 Hz


def test_an_odometry_topic_is_converted_as_is_and_tf_is_not_needed(tmp_path: Path) -> None:
    bag = write_bag(tmp_path, "ros1", odometry=True)
    summary = import_rosbag(bag, tmp_path / "s.rrd", ns="r2")
    assert summary.written == {"r2/scan": N, "r2/odom": N}
    assert "odometry" in summary.skipped["/tf"]
    a = read_archive(tmp_path / "s.rrd")
    o = messages.decode([m for m in a.messages if m.key == "r2/odom"][3].payload, keys.ODOM.msgtype)
    np.testing.assert_array_equal(o.pose.covariance, np.arange(36))
    assert o.twist.twist.linear.x == 1.0


def test_an_explicit_map_and_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_bag(tmp_path, "mcap", odometry=True)
    out = tmp_path / "m.rrd"
    assert main(["import", "rosbag", str(bag), "-o", str(out), "--map", "/odom=ground_truth"]) == 0
    text = capsys.readouterr().out
    assert "robot/ground_truth" in text
    a = read_archive(out)
    gt = [m for m in a.messages if m.key == "robot/ground_truth"]
    assert len(gt) == N and messages.decode(gt[2].payload, keys.GROUND_TRUTH.msgtype).pose.position.x == pytest.approx(0.2)
    assert main(["import", "rosbag", str(bag), "-o", str(out)]) == 1
    assert "exists" in capsys.readouterr().err
    assert parse_mapping("/scan=scan, odom=robot/odom") == {"/scan": "scan", "/odom": "robot/odom"}
    with pytest.raises(ValueError, match="not TOPIC=KEY"):
        parse_mapping("/scan")


def test_bad_bags_get_a_clear_error_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = write_bag(tmp_path, "ros1")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good.read_bytes()[:300])
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    mcap_dir = write_bag(tmp_path, "mcap")
    mcap_file = next(mcap_dir.glob("*.mcap"))
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(mcap_file.read_bytes()[:200])
    text = tmp_path / "notes.db3"
    text.write_text("not a database")
    for path in (cut, junk, broken, text, tmp_path / "missing.bag"):
        with pytest.raises(BagError) as err:
            import_rosbag(path, tmp_path / "o.rrd", overwrite=True)
        assert str(err.value).startswith(f"{path}: "), err.value
        assert main(["import", "rosbag", str(path), "-o", str(tmp_path / "o.rrd"), "--force"]) == 1
        e = capsys.readouterr().err
        assert e.startswith(f"fremen-nav: {path}: ") and "Traceback" not in e
    assert not (tmp_path / "o.rrd").exists()


def test_a_bag_with_nothing_for_the_stack_is_refused(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    bag = tmp_path / "chatter"
    with Writer2(bag, version=8) as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.write(c, 1, bytes(ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="x"),
                                             "std_msgs/msg/String")))
    with pytest.raises(BagError, match="no topic maps onto the stack's keys.*/chatter"):
        import_rosbag(bag, tmp_path / "o.rrd")
    with pytest.raises(ValueError, match="not one of the stack's keys"):
        import_rosbag(bag, tmp_path / "o.rrd", mapping={"/chatter": "speech"})
