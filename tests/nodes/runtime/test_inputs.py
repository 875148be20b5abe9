"""Input plumbing (nodes/inputs.py)."""

from __future__ import annotations

from nodes.runtime.inputs import StampedBuffer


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
