"""Times in configs and queries: one parser, one rule for a naive time.

A time is Unix seconds, or ISO 8601. An ISO time without an offset is in the world's
(the robot's) time zone, given as ``utc_offset_s`` east of UTC, never in the machine's
local zone: the robot, the simulator and an operator's laptop west of UTC must read
``2016-03-07T06:00:00`` as the same instant. Day and week rhythms (§IV's periods, the
patrol schedule) are local time in that zone.
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

#: CDR stamps carry int32 seconds.
MAX_STAMP_S = float(2**31 - 1)


class TimeFormatError(ValueError):
    """A time is neither Unix seconds nor ISO 8601, or out of the stamp range."""


def zone(utc_offset_s: float) -> timezone:
    return timezone(timedelta(seconds=utc_offset_s))


def parse_time(value: str | float | int | datetime, utc_offset_s: float) -> float:
    """Unix seconds of ``value``: a number, a numeric string, or ISO 8601.

    Args:
        value: the time as written in a config, a query or on a command line.
        utc_offset_s: the world's offset east of UTC, applied to a naive ISO time.

    Raises:
        TimeFormatError: unparsable, non-finite, or outside CDR's int32 seconds.
    """
    if isinstance(value, bool):
        raise TimeFormatError(f"bad time {value!r}: use Unix seconds or ISO 8601")
    if isinstance(value, int | float):
        t = float(value)
    elif isinstance(value, datetime):
        t = (value if value.tzinfo else value.replace(tzinfo=zone(utc_offset_s))).timestamp()
    elif isinstance(value, str):
        text = value.strip()
        try:
            t = float(text)
        except ValueError:
            try:
                d = datetime.fromisoformat(text)
            except ValueError:
                raise TimeFormatError(
                    f"bad time {value!r}: use Unix seconds or ISO 8601") from None
            t = (d if d.tzinfo else d.replace(tzinfo=zone(utc_offset_s))).timestamp()
    else:
        raise TimeFormatError(f"bad time {value!r}: use Unix seconds or ISO 8601")
    if not (math.isfinite(t) and -MAX_STAMP_S <= t <= MAX_STAMP_S):
        raise TimeFormatError(f"time {value!r} is not a finite Unix time within int32 seconds")
    return t


def iso(t_s: float, utc_offset_s: float) -> str:
    """``t_s`` as ISO 8601 in the world's zone, to the second."""
    return datetime.fromtimestamp(t_s, zone(utc_offset_s)).isoformat(timespec="seconds")
