"""Properties of the temporal baselines (fremen/temporal.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen.temporal import (
    DAY_S,
    WEEK_S,
    HyperTimeGmm,
    HyperTimeGmmConfig,
    PeriodicKde,
    PeriodicKdeConfig,
    fit_gmm,
    hypertime,
    strongest_period,
)

T0 = 1_457_308_800.0  # a Monday, 00:00 UTC


def _office_door(t: np.ndarray) -> np.ndarray:
    hour = (t % DAY_S) / 3600
    return ((9 <= hour) & (hour < 17)).astype(float)


@given(st.lists(st.floats(0, 1e10, allow_nan=False), min_size=1, max_size=20),
       st.lists(st.floats(60, 1e7), min_size=1, max_size=4))
def test_hypertime_points_lie_on_unit_circles(times: list[float], periods: list[float]) -> None:
    x = hypertime(times, periods)
    assert x.shape == (len(times), 2 * len(periods))
    np.testing.assert_allclose(x[:, 0::2] ** 2 + x[:, 1::2] ** 2, 1.0, atol=1e-9)
    # One period later is the same point.
    np.testing.assert_allclose(hypertime(np.asarray(times) + periods[0], periods[:1]),
                               x[:, :2], atol=1e-5)


def test_strongest_period_finds_the_planted_one() -> None:
    t = T0 + np.arange(0, 4 * WEEK_S, 600.0)
    s = _office_door(t)
    cands = tuple(WEEK_S / k for k in range(1, 29))
    assert strongest_period(t, s, cands) == pytest.approx(DAY_S)
    assert strongest_period(t, s, cands, exclude=(DAY_S,)) != pytest.approx(DAY_S)


@settings(max_examples=25, deadline=None)
@given(st.floats(0, 1), st.sampled_from([0.0, 3.0, 30.0]), st.sampled_from([10.0, 300.0]),
       st.sampled_from([math.inf, 3 * DAY_S]))
def test_kde_of_a_constant_is_that_constant(c: float, kw: float, kd: float, forget: float) -> None:
    t = T0 + np.arange(0, 2 * WEEK_S, 1800.0)
    cfg = PeriodicKdeConfig(kappa_day=kd, kappa_week=kw, forget_s=forget)
    p = PeriodicKde(cfg).fit(t, np.full(t.size, c)).predict(t[:50] + 5 * WEEK_S)
    np.testing.assert_allclose(p, c, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(st.lists(st.sampled_from([0.0, 1.0, 0.5]), min_size=20, max_size=200),
       st.floats(0, 100), st.floats(0, 1000))
def test_kde_predictions_are_probabilities(states: list[float], kw: float, kd: float) -> None:
    t = T0 + 3600.0 * np.arange(len(states))
    p = PeriodicKde(PeriodicKdeConfig(kappa_day=kd, kappa_week=kw)).fit(t, states).predict(
        T0 + np.linspace(0, 2 * WEEK_S, 97))
    assert np.all((p >= 0) & (p <= 1))


def test_kde_recovers_a_daily_profile_and_forgets() -> None:
    t = T0 + np.arange(0, 3 * WEEK_S, 300.0)
    s = _office_door(t)
    cfg = PeriodicKdeConfig(kappa_day=2000.0, kappa_week=0.0, prior_count=0.1)
    later = T0 + 5 * WEEK_S + np.arange(0, DAY_S, 300.0)
    p = PeriodicKde(cfg).fit(t, s).predict(later)
    assert np.mean((p >= 0.5) == (_office_door(later) >= 0.5)) > 0.95
    # The door stops opening in the last week: a short memory follows, a long one does not.
    s2 = np.where(t >= T0 + 2 * WEEK_S, 0.0, s)
    noon = np.array([T0 + 5 * WEEK_S + 12 * 3600.0])
    short = PeriodicKde(PeriodicKdeConfig(kappa_day=100.0, forget_s=DAY_S)).fit(t, s2)
    long_ = PeriodicKde(PeriodicKdeConfig(kappa_day=100.0)).fit(t, s2)
    assert short.predict(noon)[0] < 0.1 < 0.5 < long_.predict(noon)[0]


def test_gmm_recovers_separated_clusters() -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal([-3, 0], 0.3, (400, 2)), rng.normal([3, 1], 0.3, (200, 2))])
    g = fit_gmm(x, 2, np.random.default_rng(1))
    order = np.argsort(g.means[:, 0])
    np.testing.assert_allclose(g.means[order], [[-3, 0], [3, 1]], atol=0.1)
    np.testing.assert_allclose(g.weights[order], [2 / 3, 1 / 3], atol=0.02)
    # A density: it integrates to about one over a box holding the data.
    gx, gy = np.meshgrid(np.linspace(-6, 6, 241), np.linspace(-4, 5, 181))
    pts = np.c_[gx.ravel(), gy.ravel()]
    area = (12 / 240) * (9 / 180)
    assert np.exp(g.log_density(pts)).sum() * area == pytest.approx(1.0, abs=0.02)


def test_hypertime_gmm_predicts_an_office_door() -> None:
    t = T0 + np.arange(0, 3 * WEEK_S, 600.0)
    model = HyperTimeGmm(HyperTimeGmmConfig(n_periods=2, clusters=3),
                         np.random.default_rng(0)).fit(t, _office_door(t))
    assert model.periods_s[0] == pytest.approx(DAY_S)
    later = T0 + 4 * WEEK_S + np.arange(0, DAY_S, 600.0)
    for n in (1, 2):
        p = model.predict(later, n_periods=n)
        assert np.all((p >= 0) & (p <= 1))
        assert np.mean((p >= 0.5) == (_office_door(later) >= 0.5)) > 0.9
    with pytest.raises(ValueError):
        model.predict(later, n_periods=3)


def test_models_refuse_bad_series() -> None:
    with pytest.raises(ValueError):
        PeriodicKde(PeriodicKdeConfig()).fit([1.0, 2.0], [0.0])
    with pytest.raises(ValueError):
        PeriodicKde(PeriodicKdeConfig()).fit([], [])
    with pytest.raises(ValueError):
        PeriodicKdeConfig(bin_s=1000.0)
    with pytest.raises(ValueError):
        HyperTimeGmm(HyperTimeGmmConfig(), np.random.default_rng(0)).fit([0.0, math.nan], [0, 1])
    # A series that never changes predicts its one value.
    t = T0 + np.arange(0, WEEK_S, 3600.0)
    m = HyperTimeGmm(HyperTimeGmmConfig(n_periods=1), np.random.default_rng(0)).fit(t, np.zeros(t.size))
    assert np.all(m.predict(t) == 0.0)
