"""The one time parser: numbers, ISO 8601, and naive times in the world's zone."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from hypothesis import given
from hypothesis import strategies as st

from nodes.runtime.timebase import TimeFormatError, iso, parse_time

MONDAY_6_UTC = datetime(2016, 3, 7, 6, 0, tzinfo=UTC).timestamp()


def test_naive_iso_is_the_worlds_zone_not_the_machines() -> None:
    assert parse_time("2016-03-07T06:00:00", 0.0) == MONDAY_6_UTC
    # A world one hour east of UTC: its 06:00 is 05:00 UTC.
    assert parse_time("2016-03-07T06:00:00", 3600.0) == MONDAY_6_UTC - 3600.0


def test_explicit_offset_wins() -> None:
    assert parse_time("2016-03-07T06:00:00+00:00", -18000.0) == MONDAY_6_UTC


def test_numbers() -> None:
    assert parse_time("1457330400", 3600.0) == 1457330400.0
    assert parse_time(12.5, 0.0) == 12.5


@pytest.mark.parametrize("bad", ["", "yesterday", "nan", "inf", "1e12", True, None])
def test_refusals(bad: object) -> None:
    with pytest.raises(TimeFormatError):
        parse_time(bad, 0.0)  # type: ignore[arg-type]


@given(st.integers(0, 2**31 - 1), st.integers(-12, 14))
def test_iso_round_trip(t: int, hours: int) -> None:
    off = hours * 3600.0
    assert parse_time(iso(t, off), off) == t
    # The naive form of the same text reads back in the same zone.
    assert parse_time(iso(t, off)[:19], off) == t
