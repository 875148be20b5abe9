"""The stamped buffers that pair a scan with the odometry or correction at its stamp."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen.localisation.events import Drop
from fremen.localisation.stamped import OdomBuffer, OdomSample, StampedBuffer


def test_buffer_pairs_by_stamp_and_trims_to_its_horizon():
    b: StampedBuffer[str] = StampedBuffer(horizon_s=10.0)
    for t in (1.0, 2.0, 3.0):
        b.add(t, f"s{t}")
    b.add(2.5, "late")  # samples on different keys arrive out of order
    assert b.at_or_before(2.7) == (2.5, "late")
    assert b.nearest(2.9) == (3.0, "s3.0")
    b.add(12.5, "new")
    assert b.at_or_before(2.0) is None  # older than the horizon: trimmed


def test_a_clock_jump_or_bogus_stamp_does_not_wedge_the_buffer():
    b: StampedBuffer[str] = StampedBuffer(horizon_s=10.0)
    b.add(100.0, "a")
    b.add(4e9, "from the future")
    b.add(101.0, "b")
    b.add(102.0, "c")
    assert b.at_or_before(101.5) == (101.0, "b")
    b.add(5.0, "after a sim restart")
    assert b.at_or_before(5.0) == (5.0, "after a sim restart")
    assert b.jumps == 3


def test_wait_for_returns_at_once_when_the_sample_is_there():
    b: StampedBuffer[int] = StampedBuffer(horizon_s=10.0)
    assert not b.wait_for(1.0, 0.0)
    b.add(1.0, 1)
    assert b.wait_for(1.0, 0.0) and not b.wait_for(1.5, 0.0)


stamps = st.lists(st.floats(0.0, 5.0, allow_nan=False), min_size=1, max_size=30)


@settings(deadline=None)
@given(stamps, st.floats(-1.0, 6.0, allow_nan=False))
def test_lookups_agree_with_a_brute_force_search(ts: list[float], query: float) -> None:
    b: StampedBuffer[int] = StampedBuffer(horizon_s=10.0)
    for i, t in enumerate(ts):
        b.add(t, i)
    before = [t for t in ts if t <= query + 1e-9]
    got = b.at_or_before(query)
    if before:
        assert got is not None and got[0] == max(before)
    else:
        assert got is None
    near = b.nearest(query)
    assert near is not None and abs(near[0] - query) == min(abs(t - query) for t in ts)
    latest = b.latest()
    assert latest is not None and latest[0] == max(ts)


def _odom(t: float) -> OdomSample:
    return OdomSample(t, np.array([t, 0.0, 0.0]), 0.0, 0.0)


def test_odometry_for_a_scan_is_the_latest_before_it_and_fresh_enough():
    b = OdomBuffer(horizon_s=5.0)
    assert b.for_scan(1.0, 0.5) == Drop("no_odom", "no odometry at or before 1.000")
    b.add(_odom(1.0))
    b.add(_odom(2.0))
    got = b.for_scan(1.4, 0.5)
    assert isinstance(got, OdomSample) and got.t_s == 1.0
    stale = b.for_scan(1.9, 0.5)
    assert isinstance(stale, Drop) and stale.reason == "stale_odom"
    got = b.for_scan(2.0, 0.5)
    assert isinstance(got, OdomSample) and got.t_s == 2.0


def test_odometry_is_interpolated_at_the_scan_stamp() -> None:
    import math

    import numpy as np

    from fremen.localisation.events import Drop
    from fremen.localisation.stamped import OdomBuffer, OdomSample

    buf = OdomBuffer(5.0)
    buf.add(OdomSample(1.00, np.array([0.0, 0.0, math.pi - 0.01]), 0.5, 1.0))
    buf.add(OdomSample(1.02, np.array([0.01, 0.0, -math.pi + 0.01]), 0.5, 1.0))
    mid = buf.for_scan(1.01, 0.5)
    assert not isinstance(mid, Drop)
    assert mid.t_s == 1.01 and abs(mid.pose[0] - 0.005) < 1e-12
    # Across ±π the heading goes the short way round.
    assert abs(abs(mid.pose[2]) - math.pi) < 1e-9
    # After the last sample: the last sample, until it is too old.
    assert buf.for_scan(1.1, 0.5).t_s == 1.02  # type: ignore[union-attr]
    assert isinstance(buf.for_scan(2.0, 0.5), Drop)
    assert isinstance(buf.for_scan(0.5, 0.5), Drop)
