"""The device decoders under malformed input (drivers/scip.py, drivers/laser.py,
drivers/s300.py, drivers/s300_reader.py, drivers/scitos_can.py): each returns a value or
raises its documented error, and the stream decoders never raise. The targets and their
mutations are ``fremen-nav bench fuzz``'s; here hypothesis draws a few hundred each."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import scip
from drivers.laser import ScipSession
from nodes.bench import fuzz

TARGETS = {t.name: t for t in fuzz.targets()}
DRIVERS = sorted(n for n in TARGETS if n.split(".")[0] in
                 ("scip", "laser", "s300", "s300_reader", "scitos_can"))
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def test_every_driver_decoder_is_a_target():
    assert {"scip.decode_reply", "scip.ScipStreamDecoder", "scip.ScipCommandStream",
            "laser.ScipSession", "s300.decode_telegram", "s300_reader.S300Session",
            "scitos_can.ScitosCodec.decode"} == set(DRIVERS)


@pytest.mark.parametrize("name", DRIVERS)
@FUZZ
@given(seed=st.integers(0, 2**63 - 1))
def test_mutated_input_gives_a_value_or_the_documented_error(name, seed):
    target = TARGETS[name]
    seeds = target.seeds()
    target.check(target.mutate(seeds[seed % len(seeds)], np.random.default_rng(seed)))


@FUZZ
@given(st.binary(max_size=600))
def test_arbitrary_bytes_as_a_scip_reply(data):
    TARGETS["scip.decode_reply"].check(data)


@FUZZ
@given(st.lists(st.binary(max_size=300), max_size=5))
def test_arbitrary_chunks_on_the_scip_and_s300_streams(chunks):
    for name in ("scip.ScipStreamDecoder", "laser.ScipSession", "scip.ScipCommandStream",
                 "s300_reader.S300Session"):
        TARGETS[name].check(chunks)


@FUZZ
@given(st.binary(max_size=1200))
def test_arbitrary_bytes_as_an_s300_telegram(data):
    TARGETS["s300.decode_telegram"].check(data)


@FUZZ
@given(st.integers(0, 2**29 - 1) | st.sampled_from([0x10, 0x100, 0x180, 0x300]),
       st.binary(max_size=9))
def test_arbitrary_can_frames(frame_id, data):
    TARGETS["scitos_can.ScitosCodec.decode"].check((frame_id, data))


@pytest.mark.parametrize("field,value", [("ARES", "0"), ("SCAN", "0"), ("AMAX", "99999"),
                                         ("AMIN", "1200"), ("DMAX", "10"), ("AFRT", "-1")])
def test_a_pp_reply_no_sensor_could_send_is_counted_not_used(field, value):
    """A PP with no steps or no rotation would divide by zero on the next scan."""
    fields = scip.UST_10LX.pp_fields() | {field: value}
    with pytest.raises(scip.ScipFormatError, match="implausible PP"):
        scip.SensorParams.from_pp(fields)
    session = ScipSession()
    session.start()
    md = scip.decode_command(scip.encode_md(0, 1080).rstrip(b"\n"))
    stream = scip.encode_info_reply(b"PP", fields) + scip.encode_scan_reply(
        md, np.full(md.n_values, 1000), 5)
    scans, reply = session.feed(stream)
    assert scans == [] and reply == b"" and session.errors == {"bad_pp": 1}
