"""The demo's schedule: its patrols, and no patrol after them."""

from __future__ import annotations

from datetime import UTC, datetime

from nodes.apps.demo import DemoConfig, schedule_end_s


def _t(s: str) -> float:
    return datetime.fromisoformat(s).replace(tzinfo=UTC).timestamp()


def test_the_schedule_ends_at_the_slot_after_the_last_patrol(tmp_path) -> None:
    # From Wednesday 09:30, 4 a day at 7, 10, 15 and 19 h: day 1 has three, so the 28th
    # patrol of seven days is the eighth morning's 07:00, and 10:00 then is the end.
    cfg = DemoConfig(out=tmp_path, days=7, patrols_per_day=4)
    assert cfg.start.startswith("2016-03-09T09:30")
    assert schedule_end_s(cfg, _t("2016-03-09T09:30:00"), 0.0) == _t("2016-03-16T10:00:00")
    one = DemoConfig(out=tmp_path, days=1, patrols_per_day=4)
    assert schedule_end_s(one, _t("2016-03-09T09:30:00"), 0.0) == _t("2016-03-10T10:00:00")
    # An hour east of UTC: the same local times, an hour earlier in Unix time.
    assert schedule_end_s(one, _t("2016-03-09T08:30:00"), 3600.0) == _t("2016-03-10T09:00:00")
