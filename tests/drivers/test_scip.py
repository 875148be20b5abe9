"""Hokuyo SCIP 2.0 codec: literal fixtures, round trips, corrupt input, fuzzing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import scip
from drivers.scip import (
    URG_04LX,
    UST_10LX,
    InfoReply,
    RejectedCommand,
    ScanReply,
    ScipChecksumError,
    ScipCommand,
    ScipCommandError,
    ScipCommandStream,
    ScipError,
    ScipFormatError,
    ScipStreamDecoder,
    StatusReply,
    TimestampUnwrapper,
)

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# The protocol document's own examples (C-42-03320B, sections 6 and 8.12).
SPEC_PP_URG04LX = (
    b"PP\n00P\n"
    b"MODL:URG-04LX(Hokuyo Automatic Co.,Ltd.);N\n"
    b"DMIN:20;4\n"
    b"DMAX:5600;_\n"
    b"ARES:1024;\\\n"
    b"AMIN:44;7\n"
    b"AMAX:725;o\n"
    b"AFRT:384;6\n"
    b"SCAN:600;e\n"
    b"\n"
)
# Hand-built: 5432 -> "1Dh", 1234 -> "0CB", 20 -> "00D"; sum("1Dh0CB00D") = 566,
# 566 & 0x3F = 54, + 0x30 -> 'f'. Timestamp "0000" sums to 192 -> checksum '0'.
GD_3_VALUES = b"GD0044004601\n00P\n00000\n1Dh0CB00Df\n\n"
# Same data from MD, timestamp 16,000,000 ms = "m2@0" (sum 271 -> '?').
MD_3_VALUES = b"MD0044004601000\n99b\nm2@0?\n1Dh0CB00Df\n\n"


# ------------------------------------------------------------------ characters


def test_spec_encoding_examples() -> None:
    assert scip.encode_value(1234, 2) == b"CB"
    assert scip.encode_value(5432, 3) == b"1Dh"
    assert scip.encode_value(16_000_000, 4) == b"m2@0"
    assert scip.decode_value(b"CB") == 1234
    assert scip.decode_value(b"1Dh") == 5432
    assert scip.decode_value(b"m2@0") == 16_000_000


def test_status_checksums() -> None:
    assert scip.checksum(b"00") == ord("P")
    assert scip.checksum(b"99") == ord("b")
    assert scip.checksum(b"DMIN:20") == ord("4")


@given(
    st.integers(2, 4).flatmap(
        lambda w: st.tuples(st.just(w), st.lists(st.integers(0, (1 << (6 * w)) - 1), max_size=200))
    )
)
def test_chars_roundtrip(case: tuple[int, list[int]]) -> None:
    width, values = case
    enc = scip.encode_chars(values, width)
    assert len(enc) == width * len(values)
    assert scip.decode_chars(enc, width).tolist() == values


def test_encode_value_rejects_overflow() -> None:
    with pytest.raises(ValueError):
        scip.encode_value(4096, 2)
    with pytest.raises(ValueError):
        scip.encode_chars([1 << 18], 3)


# ------------------------------------------------------------------ replies


def test_literal_gd_reply() -> None:
    r = scip.decode_reply(GD_3_VALUES)
    assert isinstance(r, ScanReply)
    assert (r.command, r.start, r.end, r.cluster, r.status) == ("GD", 44, 46, 1, "00")
    assert r.timestamp_ms == 0
    assert r.ranges_mm.tolist() == [5432, 1234, 20]
    assert r.remaining_scans is None
    assert scip.encode_scan_reply(ScipCommand("GD", 44, 46, 1), [5432, 1234, 20], 0) == GD_3_VALUES


def test_literal_md_reply() -> None:
    r = scip.decode_reply(MD_3_VALUES)
    assert isinstance(r, ScanReply)
    assert (r.command, r.interval, r.remaining_scans, r.status) == ("MD", 0, 0, "99")
    assert r.timestamp_ms == 16_000_000
    assert r.ranges_mm.tolist() == [5432, 1234, 20]


def test_spec_pp_reply() -> None:
    r = scip.decode_reply(SPEC_PP_URG04LX)
    assert isinstance(r, InfoReply)
    params = scip.SensorParams.from_pp(r.fields, rated_max_m=4.0)
    assert params == URG_04LX
    assert scip.encode_pp_reply(URG_04LX) == SPEC_PP_URG04LX


def test_pp_roundtrip_ust() -> None:
    r = scip.decode_reply(scip.encode_pp_reply(UST_10LX))
    assert isinstance(r, InfoReply)
    assert scip.SensorParams.from_pp(r.fields, rated_max_m=10.0) == UST_10LX


def test_info_checksum_including_semicolon_is_accepted() -> None:
    body = b"DMIN:20;"
    block = b"PP\n00P\n" + body + bytes((scip.checksum(body),)) + b"\n\n"
    r = scip.decode_reply(block)
    assert isinstance(r, InfoReply) and r.fields == {"DMIN": "20"}


def test_vv_ii_replies() -> None:
    vv = scip.decode_reply(scip.encode_vv_reply(product="UST-10LX", serial="H123"))
    assert (
        isinstance(vv, InfoReply)
        and vv.fields["PROD"] == "UST-10LX"
        and vv.fields["SERI"] == "H123"
    )
    ii = scip.decode_reply(scip.encode_ii_reply(UST_10LX, laser_on=True, timestamp_ms=1234))
    assert isinstance(ii, InfoReply)
    assert ii.fields["LASR"] == "ON"
    assert scip.decode_value(ii.fields["TIME"].encode()) == 1234


@pytest.mark.parametrize("name", ["BM", "QT", "RS"])
def test_simple_commands_and_replies(name: str) -> None:
    assert scip.encode_simple(name) == name.encode() + b"\n"
    r = scip.decode_reply(scip.encode_status_reply(name.encode(), "00"))
    assert isinstance(r, StatusReply) and r.command == name and r.ok


def test_bm_already_on_is_ok_and_errors_are_not() -> None:
    assert scip.decode_reply(b"BM\n02R\n\n") == StatusReply("BM", b"BM", "02")
    assert scip.decode_reply(b"BM\n02R\n\n").ok  # type: ignore[union-attr]
    err = scip.decode_reply(scip.encode_status_reply(b"MD0000999901000", "04"))
    assert isinstance(err, StatusReply) and not err.ok and err.status == "04"


def test_handshake() -> None:
    assert scip.encode_handshake() == b"SCIP2.0\n"
    ok = scip.decode_reply(scip.encode_handshake_reply())
    assert isinstance(ok, StatusReply) and ok.command == "SCIP2.0" and ok.ok
    already = scip.decode_reply(scip.encode_handshake_reply(already_scip2=True))
    assert isinstance(already, StatusReply) and already.status == "0E" and not already.ok


def test_md_ack_has_no_data() -> None:
    cmd = ScipCommand("MD", 0, 1080, 1, 0, 0)
    r = scip.decode_reply(scip.encode_status_reply(cmd, "00"))
    assert isinstance(r, StatusReply) and r.command == "MD" and r.ok


def test_tag_is_echoed() -> None:
    cmd = ScipCommand("GD", 0, 10, 1, tag="scan 7")
    assert scip.encode_command(cmd) == b"GD0000001001;scan 7\n"
    r = scip.decode_reply(scip.encode_scan_reply(cmd, np.arange(11) + 100, 5))
    assert isinstance(r, ScanReply) and r.tag == "scan 7"


@settings(max_examples=100, deadline=None)
@given(
    name=st.sampled_from(["MD", "MS", "GD", "GS"]),
    start=st.integers(0, 1080),
    span=st.integers(0, 1080),
    cluster=st.integers(0, 99),
    ts=st.integers(0, (1 << 24) - 1),
    seed=st.integers(0, 2**32 - 1),
)
def test_scan_reply_roundtrip(
    name: str, start: int, span: int, cluster: int, ts: int, seed: int
) -> None:
    cmd = ScipCommand(name, start, min(start + span, 1080), cluster, 0, 0)
    top = 4095 if cmd.encoding == 2 else 30001
    ranges = np.random.default_rng(seed).integers(0, top + 1, cmd.n_values)
    r = scip.decode_reply(scip.encode_scan_reply(cmd, ranges, ts))
    assert isinstance(r, ScanReply)
    assert r.ranges_mm.tolist() == ranges.tolist()
    assert r.timestamp_ms == ts
    assert (r.start, r.end, r.cluster) == (cmd.start, cmd.end, cmd.cluster)


def test_full_ust_scan_has_51_lines() -> None:
    cmd = ScipCommand("GD", 0, 1080, 1)
    block = scip.encode_scan_reply(cmd, np.full(1081, 1000), 0)
    data_lines = block.split(b"\n")[3:-2]
    assert len(data_lines) == math.ceil(1081 * 3 / 64)
    assert all(len(line) == 65 for line in data_lines[:-1])


# ------------------------------------------------------------------ corrupt input


def test_bad_data_checksum() -> None:
    bad = GD_3_VALUES.replace(b"Df\n", b"Dg\n")
    with pytest.raises(ScipChecksumError):
        scip.decode_reply(bad)
    assert isinstance(scip.decode_reply(bad, verify=False), ScanReply)


def test_bad_status_and_timestamp_checksum() -> None:
    with pytest.raises(ScipChecksumError):
        scip.decode_reply(GD_3_VALUES.replace(b"00P", b"00Q"))
    with pytest.raises(ScipChecksumError):
        scip.decode_reply(GD_3_VALUES.replace(b"00000", b"00001"))


def test_truncated_and_wrong_count() -> None:
    with pytest.raises(ScipFormatError):
        scip.decode_reply(b"GD0044004601\n")
    with pytest.raises(ScipFormatError):
        scip.decode_reply(b"GD0044004601\n00P\n")
    # echo says 4 values (44..47), data carries 3
    block = scip.encode_scan_reply(ScipCommand("GD", 44, 46, 1), [1, 2, 3], 0).replace(
        b"0046", b"0047"
    )
    with pytest.raises(ScipFormatError):
        scip.decode_reply(block)


def test_invalid_character_in_data() -> None:
    payload = b"1Dh0CB00~"
    block = b"GD0044004601\n00P\n00000\n" + payload + bytes((scip.checksum(payload),)) + b"\n\n"
    with pytest.raises(ScipFormatError):
        scip.decode_reply(block)


@FUZZ
@given(st.binary(max_size=400))
def test_fuzz_decode_reply_raises_only_scip_error(data: bytes) -> None:
    try:
        scip.decode_reply(data)
    except ScipError:
        pass


@FUZZ
@given(st.integers(0, len(MD_3_VALUES) - 1), st.integers(0, 255))
def test_fuzz_mutated_reply(pos: int, value: int) -> None:
    data = bytearray(MD_3_VALUES)
    data[pos] = value
    try:
        r = scip.decode_reply(bytes(data))
    except ScipError:
        return
    assert isinstance(r, StatusReply | InfoReply | ScanReply)


@FUZZ
@given(st.binary(max_size=300), st.sampled_from([2, 3, 4]))
def test_fuzz_decode_chars_and_lines(data: bytes, width: int) -> None:
    for fn in (scip.decode_chars, scip.decode_data_lines):
        try:
            fn(data, width)
        except ScipError:
            pass


@FUZZ
@given(st.binary(max_size=20))
def test_fuzz_decode_value(data: bytes) -> None:
    try:
        scip.decode_value(data)
    except ScipError:
        pass


@FUZZ
@given(st.binary(max_size=60))
def test_fuzz_decode_command(data: bytes) -> None:
    try:
        cmd = scip.decode_command(data)
    except ScipCommandError as exc:
        assert len(exc.status) == 2
        return
    assert isinstance(cmd, ScipCommand)


# ------------------------------------------------------------------ stream decoding


def test_stream_counts_and_recovers() -> None:
    dec = ScipStreamDecoder()
    good = MD_3_VALUES
    bad = good.replace(b"Df\n", b"Dg\n")
    stream = good + bad + b"garbage\n\n" + good
    out = []
    for i in range(0, len(stream), 7):  # arbitrary chunking
        out.extend(dec.feed(stream[i : i + 7]))
    assert len(out) == 2 and all(isinstance(m, ScanReply) for m in out)
    assert dec.drops["bad_checksum"] == 1
    assert dec.drops["corrupt"] == 1
    assert dec.drops["internal_error"] == 0
    assert dec.decoded == 2


def test_stream_overflow() -> None:
    dec = ScipStreamDecoder(max_reply=100)
    assert dec.feed(b"x" * 200) == []
    assert dec.drops["overflow"] == 1
    assert dec.feed(GD_3_VALUES) != []


@FUZZ
@given(st.lists(st.binary(max_size=80), max_size=20))
def test_fuzz_stream_never_raises(chunks: list[bytes]) -> None:
    dec = ScipStreamDecoder()
    for c in chunks:
        dec.feed(c)
    dec.feed(b"\n\n" + GD_3_VALUES)
    assert dec.drops["internal_error"] == 0


@FUZZ
@given(st.binary(max_size=200), st.integers(1, 50))
def test_fuzz_stream_resyncs_after_garbage(garbage: bytes, chunk: int) -> None:
    dec = ScipStreamDecoder()
    stream = garbage + b"\n\n" + MD_3_VALUES + MD_3_VALUES
    out = []
    for i in range(0, len(stream), chunk):
        out.extend(dec.feed(stream[i : i + chunk]))
    assert sum(isinstance(m, ScanReply) for m in out) >= 2
    assert dec.drops["internal_error"] == 0


# ------------------------------------------------------------------ commands


def test_command_encoding() -> None:
    assert scip.encode_md(0, 1080) == b"MD0000108001000\n"
    assert scip.encode_md(44, 725, 1, 0, 5, encoding=2) == b"MS0044072501005\n"
    assert scip.encode_gd(0, 1080) == b"GD0000108001\n"
    assert scip.encode_gd(44, 725, 2, encoding=2) == b"GS0044072502\n"
    with pytest.raises(ValueError):
        scip.encode_simple("XX")
    with pytest.raises(ValueError):
        scip.encode_md(0, 1080, tag="x" * 17)


@pytest.mark.parametrize(
    "cmd",
    [
        ScipCommand("MD", 0, 1080, 1, 0, 0),
        ScipCommand("MS", 44, 725, 3, 2, 10, tag="a b"),
        ScipCommand("GD", 0, 1080, 1),
        ScipCommand("GS", 100, 200, 0),
        ScipCommand("BM"),
        ScipCommand("QT"),
        ScipCommand("RS"),
        ScipCommand("II"),
        ScipCommand("VV"),
        ScipCommand("PP"),
        ScipCommand("SCIP2.0"),
    ],
)
def test_command_roundtrip(cmd: ScipCommand) -> None:
    assert scip.decode_command(scip.encode_command(cmd)) == cmd


@pytest.mark.parametrize(
    ("line", "status"),
    [
        (b"MDxxxx108001000", "01"),
        (b"MD0000xxxx01000", "02"),
        (b"MD00001080xx000", "03"),
        (b"MD000010800100", "0C"),
        (b"ZZ", "0E"),
        (b"GD0000108001;" + b"a" * 17, "0G"),
        (b"GD0000108001;a!", "0H"),
    ],
)
def test_command_errors(line: bytes, status: str) -> None:
    with pytest.raises(ScipCommandError) as info:
        scip.decode_command(line)
    assert info.value.status == status


def test_validate_command() -> None:
    assert scip.validate_command(ScipCommand("GD", 0, 1080), UST_10LX) is None
    assert scip.validate_command(ScipCommand("GD", 0, 1081), UST_10LX) == "04"
    assert scip.validate_command(ScipCommand("GD", 500, 400), UST_10LX) == "05"
    assert scip.validate_command(ScipCommand("GD", 0, 725), URG_04LX) == "04"


def test_command_stream() -> None:
    s = ScipCommandStream()
    out = s.feed(b"SCIP2.0\nBM\r\nZZ\nGD00001080")
    assert out[:2] == [ScipCommand("SCIP2.0"), ScipCommand("BM")]
    assert out[2] == RejectedCommand(b"ZZ", "0E")
    assert s.feed(b"01\n") == [ScipCommand("GD", 0, 1080, 1)]
    assert s.rejected == {"0E": 1} and s.commands == 3


@FUZZ
@given(st.lists(st.binary(max_size=40), max_size=10))
def test_fuzz_command_stream_never_raises(chunks: list[bytes]) -> None:
    s = ScipCommandStream(max_line=64)
    for c in chunks:
        for item in s.feed(c):
            assert isinstance(item, ScipCommand | RejectedCommand)


# ------------------------------------------------------------------ time and geometry


def test_timestamp_unwrap() -> None:
    u = TimestampUnwrapper()
    m = 1 << 24
    assert u.update(m - 25) == m - 25
    assert u.update(m - 5) == m - 5
    assert u.update(20) == m + 20  # wrapped
    assert u.wraps == 1
    assert u.update(10) == m + 20  # a step back is ignored, counted
    assert u.backward_steps == 1
    assert u.update(45) == m + 45
    u.reset()
    assert u.update(7) == 7


@given(st.integers(0, (1 << 24) - 1), st.lists(st.integers(0, (1 << 23) - 1), max_size=50))
def test_timestamp_unwrap_property(first: int, steps: list[int]) -> None:
    u = TimestampUnwrapper()
    t = first
    assert u.update(t) == first
    for s in steps:
        t += s
        assert u.update(t % (1 << 24)) == t


def test_sensor_params() -> None:
    assert UST_10LX.n_steps == 1081
    assert math.degrees(UST_10LX.angle_max - UST_10LX.angle_min) == pytest.approx(270.0)
    assert UST_10LX.scan_hz == pytest.approx(40.0)
    assert URG_04LX.n_steps == 682  # steps 44..725 inclusive
    assert math.degrees(URG_04LX.angle_max - URG_04LX.angle_min) == pytest.approx(681 * 360 / 1024)
    assert URG_04LX.scan_hz == pytest.approx(10.0)


def test_step_angles_rep103() -> None:
    a = scip.step_angles(UST_10LX, 0, 1080)
    assert a.size == 1081
    assert a[540] == pytest.approx(0.0)
    assert a[0] == pytest.approx(-math.radians(135))  # right of the sensor: negative
    assert a[-1] == pytest.approx(math.radians(135))
    assert np.all(np.diff(a) > 0)  # counter-clockwise
    c = scip.step_angles(UST_10LX, 539, 541, cluster=3)
    assert c.tolist() == pytest.approx([0.0])  # a cluster sits at its centre


def test_ranges_to_m_rep117() -> None:
    r = scip.ranges_to_m([0, 1, 19, 20, 1500, 30000, 30001, 65533], UST_10LX)
    assert np.isnan(r[:3]).all()
    assert r[3] == pytest.approx(0.02)
    assert r[4] == pytest.approx(1.5)
    assert r[5] == pytest.approx(30.0)
    assert np.isposinf(r[6:]).all()
    rated = scip.ranges_to_m([3999, 4001], URG_04LX, range_max_m=4.0)
    assert np.isfinite(rated[0]) and np.isposinf(rated[1])


def test_meters_roundtrip_keeps_rep117() -> None:
    m = np.array([np.nan, np.inf, 0.001, 0.02, 1.234, 29.999, 1e300, -np.inf])
    mm = scip.meters_to_ranges_mm(m, UST_10LX)
    back = scip.ranges_to_m(mm, UST_10LX)
    assert np.isnan(back[[0, 2, 7]]).all()
    assert np.isposinf(back[[1, 6]]).all()
    assert back[[3, 4, 5]] == pytest.approx([0.02, 1.234, 29.999])
