"""Schedules: profiles, counter-based draws, and the statistics they produce."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sim.schedule import (
    BinarySchedule,
    ChoiceSchedule,
    OpenProbability,
    WalkSchedule,
    local_day_and_hour,
    object_id,
    slot_uniform,
)
from nodes.runtime.worldfile import load_world

MONDAY = datetime(2016, 3, 7, tzinfo=UTC).timestamp()
HOUR = 3600.0
DAY = 86400.0


def test_local_day_and_hour() -> None:
    dow, hour = local_day_and_hour([MONDAY, MONDAY + 2 * DAY + 13.5 * HOUR], 0.0)
    assert list(dow) == [0, 2] and list(hour) == [0.0, 13.5]
    # One hour east of UTC, 23:30 UTC on Sunday is already Monday 00:30 locally.
    dow, hour = local_day_and_hour(MONDAY - 0.5 * HOUR, 3600.0)
    assert int(dow) == 0 and float(hour) == pytest.approx(0.5)


def test_profile_steps_and_overrides() -> None:
    p = OpenProbability.from_steps(
        weekday=[(0, 0.1), (8, 0.9), (18.25, 0.2)], weekend=[(0, 0.0)], days={"wed": [(0, 0.5)]}
    )
    t = MONDAY + np.array([7.9, 8.0, 18.2, 18.25, 23.99]) * HOUR
    np.testing.assert_allclose(p.at(t, 0.0), [0.1, 0.9, 0.9, 0.2, 0.2])
    assert float(p.at(MONDAY + 2 * DAY + 12 * HOUR, 0.0)) == 0.5  # Wednesday
    assert float(p.at(MONDAY + 5 * DAY + 12 * HOUR, 0.0)) == 0.0  # Saturday


@pytest.mark.parametrize(
    "steps",
    [
        [],
        [(1, 0.5)],
        [(0, 0.5), (0, 0.2)],
        [(0, 1.5)],
        [(0, 0.1), (8.1, 0.2)],
        [(0, 0.1), (24, 0.2)],
    ],
)
def test_profile_rejects_bad_steps(steps) -> None:
    with pytest.raises(ValueError):
        OpenProbability.from_steps(weekday=steps)


def test_profile_rejects_unknown_day() -> None:
    with pytest.raises(ValueError, match="funday"):
        OpenProbability.from_steps(weekday=[(0, 0.1)], days={"funday": [(0, 0.2)]})


def test_slot_uniform_is_pure_and_uniform() -> None:
    slots = np.arange(20000)
    u = slot_uniform(42, 7, slots)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01
    hist, _ = np.histogram(u, bins=10, range=(0, 1))
    assert hist.min() > 1800 and hist.max() < 2200
    # Same values whatever the order or batch size.
    perm = np.random.default_rng(0).permutation(slots)
    np.testing.assert_array_equal(slot_uniform(42, 7, perm), u[perm])
    assert slot_uniform(42, 7, 123)[0] == u[123]
    # Seed, object and stream each change the numbers.
    assert not np.array_equal(slot_uniform(43, 7, slots[:50]), u[:50])
    assert not np.array_equal(slot_uniform(42, 8, slots[:50]), u[:50])
    assert not np.array_equal(slot_uniform(42, 7, slots[:50], 1), u[:50])
    # Neighbouring slots are not correlated.
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 0.03


def test_object_id_is_stable() -> None:
    assert object_id("cupboard_1") == object_id("cupboard_1")
    assert object_id("cupboard_1") != object_id("cupboard_2")
    assert 0 <= object_id("x") < 2**63


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32), t=st.floats(1.4e9, 1.6e9), dt=st.floats(0.0, 1.0))
def test_state_holds_within_slot(seed: int, t: float, dt: float) -> None:
    sched = BinarySchedule(OpenProbability.constant(0.5), slot_s=600.0)
    start = np.floor(t / 600.0) * 600.0
    inside = start + dt * 599.0
    assert sched.active(start, seed, 1, 0.0)[0] == sched.active(inside, seed, 1, 0.0)[0]


def test_choice_schedule() -> None:
    sched = ChoiceSchedule(OpenProbability.constant(0.75), n_choices=4, slot_s=60.0)
    k = sched.choice(MONDAY + 60.0 * np.arange(20000), 5, 9, 0.0)
    freq = np.bincount(k, minlength=4) / k.size
    np.testing.assert_allclose(freq, [0.25, 0.25, 0.25, 0.25], atol=0.02)
    assert np.all(ChoiceSchedule(OpenProbability.constant(1.0), 1).choice([MONDAY], 0, 0, 0) == 0)


def test_walk_schedule_working_hours_only() -> None:
    walks = WalkSchedule(
        OpenProbability.from_steps(weekday=[(0, 0.0), (9, 1.0), (17, 0.0)], weekend=[(0, 0.0)]),
        path_lengths_m=(20.0, 30.0),
        speed_mps=1.0,
        slot_s=600.0,
    )
    slots = np.arange(int(MONDAY // 600), int((MONDAY + 7 * DAY) // 600))
    happens, path, start, reverse = walks.walks(slots, 11, 3, 0.0)
    dow, hour = local_day_and_hour(slots * 600.0, 0.0)
    working = (dow < 5) & (hour >= 9) & (hour < 17)
    np.testing.assert_array_equal(happens, working)
    dur = np.array([20.0, 30.0])[path]
    assert np.all(start >= slots * 600.0) and np.all(start + dur <= (slots + 1) * 600.0)
    assert 0.4 < reverse.mean() < 0.6 and 0.4 < path.mean() < 0.6
    # Start times are spread through the slot, not periodic.
    assert np.std((start - slots * 600.0)[happens]) > 100.0
    w = walks.walk_at(float(start[happens][0]) + 5.0, 11, 3, 0.0)
    assert w is not None and w.start_s == start[happens][0]
    assert walks.walk_at(MONDAY + 3 * HOUR, 11, 3, 0.0) is None


def test_walk_longer_than_slot_is_rejected() -> None:
    with pytest.raises(ValueError):
        WalkSchedule(OpenProbability.constant(0.5), (700.0,), speed_mps=1.0, slot_s=600.0)


def test_cupboard_statistics_over_many_seeds() -> None:
    """§V-A: cupboard doors open on >= 80 % of weekday afternoons, <= 10 % of nights."""
    world = load_world()
    cup = np.array([d.kind == "cupboard" for d in world.doors])
    assert cup.sum() == 8
    start = world.start_time_s - 6 * HOUR  # Monday 00:00 local
    t = start + np.arange(0.0, 14 * DAY, 1200.0)
    dow, hour = local_day_and_hour(t, world.utc_offset_s)
    afternoon = (dow < 5) & (hour >= 12) & (hour < 18)
    night = (hour < 6) | (hour >= 22)
    weekend_day = (dow >= 5) & (hour >= 10) & (hour < 16)
    open_afternoon, open_night, open_weekend = [], [], []
    for seed in range(150):
        states = world.door_states(t, seed=seed)[:, cup]
        open_afternoon.append(states[afternoon].mean())
        open_night.append(states[night].mean())
        open_weekend.append(states[weekend_day].mean())
    assert np.mean(open_afternoon) >= 0.80
    assert np.mean(open_night) <= 0.10
    assert np.mean(open_weekend) <= 0.10
    # Not just on average: in nearly every seeded world.
    assert np.quantile(open_afternoon, 0.05) >= 0.8


def test_weekly_schedules_differ_by_day() -> None:
    world = load_world()
    names = [d.name for d in world.doors]
    seminar, meeting = names.index("door_seminar"), names.index("door_meeting")
    start = world.start_time_s - 6 * HOUR  # Monday 00:00 local
    wed_pm = start + 2 * DAY + np.arange(13.0, 16.0, 0.25) * HOUR
    tue_pm = start + 1 * DAY + np.arange(13.0, 16.0, 0.25) * HOUR
    tue_meeting = start + 1 * DAY + np.arange(10.0, 12.0, 0.25) * HOUR
    mon_morning = start + np.arange(10.0, 12.0, 0.25) * HOUR
    seeds = range(100)
    frac = {
        k: np.mean([world.door_states(t, seed=s)[:, i].mean() for s in seeds])
        for k, (t, i) in {
            "wed": (wed_pm, seminar),
            "tue": (tue_pm, seminar),
            "meeting": (tue_meeting, meeting),
            "mon": (mon_morning, meeting),
        }.items()
    }
    assert frac["wed"] > 0.8 and frac["tue"] < 0.1
    assert frac["meeting"] < 0.2 and frac["mon"] > 0.7
