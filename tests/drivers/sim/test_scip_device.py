"""The emulated Hokuyo's SCIP 2.0 state machine: bytes in, replies out (no sockets)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import scip
from drivers.sim.scip_device import ScipLink, ScipSensor, cluster_ranges, sensor_params_for

UST = scip.UST_10LX
MM = np.arange(1081, dtype=np.int64) + 100


def replies(data: bytes) -> list[scip.ScipMessage]:
    return scip.ScipStreamDecoder().feed(data)


def one(link: ScipLink, cmd: bytes) -> scip.ScipMessage:
    (msg,) = replies(link.feed(cmd))
    return msg


def scan(sensor: ScipSensor, link: ScipLink, k: int) -> scip.ScipMessage | None:
    sensor.new_scan(MM, 1000 + k)
    data = link.scan_reply()
    return None if data is None else replies(data)[0]


def test_commands_of_a_ust_10lx() -> None:
    sensor = ScipSensor(UST)
    link = sensor.link()
    pp = one(link, b"PP\n")
    assert isinstance(pp, scip.InfoReply) and pp.fields["AMAX"] == "1080"
    vv = one(link, b"VV;abc\n")
    assert isinstance(vv, scip.InfoReply) and vv.fields["PROD"] == "UST-10LX" and vv.tag == "abc"
    hs = one(link, b"SCIP2.0\n")
    assert isinstance(hs, scip.StatusReply) and hs.status == "0E"  # already in SCIP 2.0
    gd = one(link, b"GD0000108001\n")
    assert isinstance(gd, scip.StatusReply) and gd.status == "10"  # laser off
    assert one(link, b"MD0000200001000\n").status == "04"  # beyond AMAX
    assert one(link, b"XX\n").status == "0E"
    assert one(link, b"BM\n").status == "00" and sensor.laser_on
    assert one(link, b"BM\n").status == "02"  # already on
    sensor.new_scan(MM, 7)
    gd = one(link, b"GD0000108001\n")
    assert isinstance(gd, scip.ScanReply) and gd.timestamp_ms == 7 and gd.ranges_mm[0] == 100
    assert one(link, b"QT\n").status == "00" and not sensor.laser_on
    assert sensor.rejected == {"0E": 1} and sensor.commands["BM"] == 2


def test_md_streams_with_cluster_interval_and_count() -> None:
    sensor = ScipSensor(UST)
    link = sensor.link()
    assert scan(sensor, link, 0) is None  # no stream
    ack = one(link, b"MD0000108002102\n")  # cluster 2, every other scan, two scans
    assert isinstance(ack, scip.StatusReply) and ack.status == "00" and link.streaming
    got = [scan(sensor, link, k) for k in range(5)]
    sent = [m for m in got if m is not None]
    assert [m is not None for m in got] == [True, False, True, False, False]
    assert all(isinstance(m, scip.ScanReply) for m in sent)
    s1, s2 = sent
    assert isinstance(s1, scip.ScanReply) and isinstance(s2, scip.ScanReply)
    assert s1.ranges_mm.size == 541 and s1.ranges_mm[1] == 102
    assert (s1.remaining_scans, s2.remaining_scans) == (1, 0) and not link.streaming


def test_links_have_their_own_streams_on_one_laser() -> None:
    sensor = ScipSensor(UST)
    a, b = sensor.link(), sensor.link()
    one(a, b"MD0000108001000\n")
    assert scan(sensor, a, 0) is not None and b.scan_reply() is None
    one(b, b"QT\n")  # the laser goes off for everyone
    assert scan(sensor, a, 1) is None and a.streaming


def test_a_urg_boots_in_scip11_and_a_power_cycle_returns_there() -> None:
    sensor = ScipSensor(scip.URG_04LX, scip2_at_boot=False)
    link = sensor.link()
    assert link.feed(b"PP\n") == b"" and link.feed(b"??\n") == b""
    assert sensor.ignored_scip1 == 2
    hs = one(link, scip.encode_handshake())
    assert isinstance(hs, scip.StatusReply) and hs.status == "0" and hs.ok
    assert one(link, scip.encode_handshake()).status == "0E"
    assert one(link, scip.encode_md(44, 725)).status == "00" and link.streaming
    sensor.power_cycle()
    assert not link.streaming and not sensor.laser_on
    assert link.feed(b"PP\n") == b"" and sensor.handshakes == 2


def test_sensor_params_only_for_a_ust_10lx_geometry() -> None:
    assert sensor_params_for(1081, 1.5 * np.pi) == UST
    with pytest.raises(ValueError, match="UST-10LX"):
        sensor_params_for(683, np.deg2rad(240.0))


@given(cluster=st.integers(1, 10), start=st.integers(0, 1080), seed=st.integers(0, 2**16))
def test_cluster_is_the_smallest_valid_range(cluster: int, start: int, seed: int) -> None:
    mm = np.random.default_rng(seed).integers(0, 40, 1081) * 100
    cmd = scip.ScipCommand("GD", start, 1080, cluster)
    vals = cluster_ranges(UST, cmd, mm)
    assert vals.size == cmd.n_values
    for i, v in enumerate(vals):
        group = mm[start + i * cluster: min(start + (i + 1) * cluster, 1081)]
        valid = group[group >= UST.dmin_mm]
        assert v == (valid.min() if valid.size else 0)
