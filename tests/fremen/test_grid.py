"""Properties of the FreMEn grid (fremen/grid.py), §IV of Krajník et al. 2016."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen import storage
from fremen.dense import DenseFremenStore
from fremen.grid import (
    DAY_S,
    WEEK_S,
    FremenGrid,
    GridMismatchError,
    ObservationError,
)
from fremen.synthetic import LiveCoverage, Rearrangement, make_world, patrol_times, patrols

T0 = 1_700_000_000.0
PERIODS = (WEEK_S, DAY_S, DAY_S / 2, DAY_S / 3)


@st.composite
def map_sequences(draw, max_cells=12, max_maps=25):
    h = draw(st.integers(1, 3))
    w = draw(st.integers(1, max_cells // h))
    m = draw(st.integers(1, max_maps))
    # Cells take few values so that "never changed" and "changed" both occur; some
    # cells keep one value and are only sometimes seen.
    values = st.sampled_from([-1, -1, 0, 0, 0, 100, 100, 37])
    maps = np.array(draw(
        st.lists(st.lists(values, min_size=h * w, max_size=h * w), min_size=m, max_size=m)
    ), dtype=np.int8).reshape(m, h, w)
    steady = np.array(draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w))).reshape(h, w)
    maps = np.where(steady & (maps >= 0), maps[0].clip(0), maps).astype(np.int8)
    # Whole rooms behind a shut door: a rectangle unknown in a subset of the maps.
    for _ in range(draw(st.integers(0, 2))):
        r0, c0 = draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))
        r1, c1 = draw(st.integers(r0 + 1, h)), draw(st.integers(c0 + 1, w))
        shut = draw(st.lists(st.booleans(), min_size=m, max_size=m))
        maps[np.array(shut), r0:r1, c0:c1] = -1
    gaps = draw(st.lists(st.floats(60.0, 3 * DAY_S), min_size=m, max_size=m))
    times = T0 + np.cumsum(gaps)
    return (h, w), maps.reshape(m, h * w), times


def batch_model(maps: np.ndarray, times: np.ndarray, periods=PERIODS):
    """The closed form over all observations, per cell: n, μ, α, λ."""
    omega = 2 * np.pi / np.asarray(periods)
    out = []
    for c in range(maps.shape[1]):
        seen = maps[:, c] >= 0
        s = maps[seen, c] / 100.0
        t = times[seen]
        if s.size == 0:
            out.append((0, np.nan, np.zeros(len(periods), complex), 0.0))
            continue
        e = np.exp(-1j * np.outer(t, omega))
        mu = s.mean()
        alpha = (s @ e - mu * e.sum(axis=0)) / s.size
        lam = 0.0
        if s.size > 1:
            lam = float(np.mean(np.abs(np.diff(s)) / np.diff(t)))
        out.append((s.size, mu, alpha, lam))
    return out


@settings(max_examples=150, deadline=None)
@given(map_sequences())
def test_incremental_equals_batch(seq):
    shape, maps, times = seq
    g = FremenGrid(shape, 0.05, periods_s=PERIODS)
    for m, t in zip(maps, times, strict=True):
        g.integrate(m.reshape(shape), t)
    mu, alpha = g.spectrum(np.arange(maps.shape[1]))
    lam = g.persistence_rate(np.arange(maps.shape[1]))
    for c, (n, mu_b, alpha_b, lam_b) in enumerate(batch_model(maps, times)):
        if n == 0:
            assert np.isnan(mu[c])
            continue
        assert mu[c] == pytest.approx(mu_b, abs=1e-9)
        np.testing.assert_allclose(alpha[c], alpha_b, atol=1e-5)
        assert lam[c] == pytest.approx(lam_b, rel=1e-9, abs=1e-15)
    # The round trip through the on-disk format keeps the model exactly.
    g2 = FremenGrid.from_bytes(g.to_bytes())
    mu2, alpha2 = g2.spectrum(np.arange(maps.shape[1]))
    np.testing.assert_array_equal(alpha2, alpha)
    np.testing.assert_array_equal(mu2, mu)


@settings(max_examples=100, deadline=None)
@given(map_sequences(), st.integers(1, 24))
def test_incremental_equals_batch_across_a_save(seq, cut):
    """A grid saved mid-way and loaded again continues exactly like the original."""
    shape, maps, times = seq
    cut = min(cut, maps.shape[0])
    g = FremenGrid(shape, 0.05, periods_s=PERIODS)
    for m, t in zip(maps[:cut], times[:cut], strict=True):
        g.integrate(m, t)
    g = FremenGrid.from_bytes(g.to_bytes())
    for m, t in zip(maps[cut:], times[cut:], strict=True):
        g.integrate(m, t)
    cells = np.arange(maps.shape[1])
    mu, alpha = g.spectrum(cells)
    for c, (n, mu_b, alpha_b, _) in enumerate(batch_model(maps, times)):
        if n:
            assert mu[c] == pytest.approx(mu_b, abs=1e-9)
            np.testing.assert_allclose(alpha[c], alpha_b, atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(map_sequences())
def test_only_cells_that_change_value_are_tracked(seq):
    """Gaps, however many, never cost a cell its small record."""
    shape, maps, times = seq
    g = FremenGrid(shape, 0.05, periods_s=PERIODS)
    for m, t in zip(maps, times, strict=True):
        g.integrate(m, t)
    changing = sum(len(set(col[col >= 0].tolist())) > 1 for col in maps.T)
    assert g.tracked_cells == changing


@settings(max_examples=100, deadline=None)
@given(map_sequences(), st.floats(0, 30 * DAY_S), st.integers(0, 6), st.booleans())
def test_probabilities_stay_in_unit_interval(seq, dt, order, persistence):
    shape, maps, times = seq
    g = FremenGrid(shape, 0.05, periods_s=PERIODS, order=2)
    for m, t in zip(maps, times, strict=True):
        g.integrate(m, t)
    for model in ("fremen", "averaged", "static"):
        p = g.predict(times[-1] + dt, order=order, model=model, persistence=persistence)
        assert p.shape == shape
        finite = p[np.isfinite(p)]
        assert np.all((finite >= 0) & (finite <= 1))
    never = (maps < 0).all(axis=0).reshape(shape)
    assert np.isnan(g.predict(times[-1] + dt)[never]).all()


@settings(max_examples=60, deadline=None)
@given(
    amplitude=st.floats(0.1, 0.45),
    phase=st.floats(-np.pi + 0.01, np.pi - 0.01),
    k=st.sampled_from([1, 2, 3]),
)
def test_planted_periodicity_is_recovered(amplitude, phase, k):
    period = PERIODS[k]
    g = FremenGrid((1, 1), 0.05, periods_s=PERIODS, order=1, persistence=False)
    # Hourly samples over two whole weeks: the candidate periods are then orthogonal.
    times = T0 - (T0 % WEEK_S) + np.arange(0, 2 * WEEK_S, 3600.0)
    s = 0.5 + amplitude * np.cos(2 * np.pi / period * times + phase)
    for t, v in zip(times, np.rint(s * 100).astype(np.int8), strict=True):
        g.integrate(np.array([[v]], dtype=np.int8), t)
    _, alpha = g.spectrum([0])
    assert int(np.argmax(np.abs(alpha[0]))) == k
    assert 2 * abs(alpha[0, k]) == pytest.approx(amplitude, abs=0.01)
    assert np.angle(alpha[0, k] * np.exp(-1j * phase)) == pytest.approx(0.0, abs=0.05)
    # eq. (3) reproduces the signal, a week after the data ends.
    t_future = times[-1] + WEEK_S + 1234.0
    expected = 0.5 + amplitude * np.cos(2 * np.pi / period * t_future + phase)
    assert g.predict(t_future)[0, 0] == pytest.approx(expected, abs=0.02)


@settings(max_examples=80, deadline=None)
@given(map_sequences(), st.data())
def test_unknown_cells_never_change_a_cells_model(seq, data):
    shape, maps, times = seq
    g = FremenGrid(shape, 0.05, periods_s=PERIODS)
    for m, t in zip(maps, times, strict=True):
        g.integrate(m, t)
    cells = np.arange(maps.shape[1])
    mu, alpha = g.spectrum(cells)
    lam = g.persistence_rate(cells)
    nxt = np.array(data.draw(st.lists(st.sampled_from([-1, 0, 100]),
                                      min_size=cells.size, max_size=cells.size)), np.int8)
    g.integrate(nxt, times[-1] + 600.0)
    mu2, alpha2 = g.spectrum(cells)
    lam2 = g.persistence_rate(cells)
    unknown = nxt < 0
    np.testing.assert_array_equal(mu2[unknown], mu[unknown])
    np.testing.assert_allclose(alpha2[unknown], alpha[unknown], atol=1e-12)
    np.testing.assert_array_equal(lam2[unknown], lam[unknown])


def test_models_static_averaged_and_persistence():
    g = FremenGrid((1, 3), 0.1, periods_s=PERIODS, order=2)
    g.integrate(np.array([[0, 100, -1]], np.int8), T0)
    g.integrate(np.array([[100, 100, 0]], np.int8), T0 + 600)
    g.integrate(np.array([[100, 100, 0]], np.int8), T0 + 1200)
    static = g.predict(T0 + 1800, model="static")
    assert static[0, 0] == 0.0 and static[0, 1] == 1.0 and np.isnan(static[0, 2])
    avg = g.predict(T0 + 1800, model="averaged")
    np.testing.assert_allclose(avg[0], [2 / 3, 1.0, 0.0])
    # Right after an observation eq. (2) trusts the last state...
    assert g.predict(T0 + 1200)[0, 0] == pytest.approx(1.0)
    # ... and far in the future the weight of the last state has decayed.
    lam = g.persistence_rate([0])[0]
    assert lam == pytest.approx((1 / 600 + 0) / 2)
    far = g.predict(T0 + 1200 + 50 / lam, persistence=True)[0, 0]
    assert far == pytest.approx(g.predict(T0 + 1200 + 50 / lam, persistence=False)[0, 0], abs=1e-6)
    # A time long before the last observation is as far from it: the model, not the
    # last state, answers (a held-out time already past is not the last state's).
    past = g.predict(T0 + 1200 - 50 / lam, persistence=True)[0, 0]
    assert past == pytest.approx(g.predict(T0 + 1200 - 50 / lam, persistence=False)[0, 0], abs=1e-6)
    series = g.predict_series([0], [T0 + 1200 - 50 / lam, T0 + 1200, T0 + 1200 + 50 / lam])[0]
    np.testing.assert_allclose(series, [past, 1.0, far], atol=1e-6)


def test_memory_grows_with_changing_cells_only():
    rng = np.random.default_rng(1)
    shape = (200, 300)
    g = FremenGrid(shape, 0.05)
    base = np.where(rng.random(shape) < 0.1, 100, 0).astype(np.int8)
    changing = rng.choice(base.size, 300, replace=False)
    for i in range(30):
        m = base.copy().reshape(-1)
        m[changing] = 100 if i % 2 else 0
        g.integrate(m.reshape(shape), T0 + 3600 * i)
    assert g.tracked_cells == 300
    dense_bytes = base.size * (2 * len(g.periods_s) * 16 + 40)
    assert g.model_bytes() < dense_bytes / 20
    # A cell that never changed costs a few bytes.
    still = FremenGrid(shape, 0.05)
    for i in range(30):
        still.integrate(base, T0 + 3600 * i)
    assert still.tracked_cells == 0
    assert still.model_bytes() / base.size < 16


def test_closed_rooms_and_scattered_misses_cost_little():
    """Patrol maps with the live mapper's coverage: rooms behind shut doors in some
    patrols and 1-5 % scattered misses leave the never-changing cells untracked."""
    rng = np.random.default_rng(4)
    world = make_world((120, 150), 0.02, rng, room_cells=30)
    times = patrol_times(60, rng)
    g = FremenGrid(world.base.shape, 0.05)
    full = FremenGrid(world.base.shape, 0.05)
    unknown_inside = []
    for (m, t), (m_full, _) in zip(patrols(world, times, rng, coverage=LiveCoverage()),
                                   patrols(world, times, rng), strict=True):
        g.integrate(m, t)
        full.integrate(m_full, t)
        unknown_inside.append(np.mean(m[world.base >= 0] < 0))
    assert max(unknown_inside) > 0.1  # some rooms were shut
    assert g.tracked_cells <= full.tracked_cells == world.cells.size
    # The misses cost their gap records, and a little in the deflated first map...
    assert g.model_bytes() - g.gap_bytes() <= full.model_bytes() + world.base.size // 50
    # ... which take about a byte per missed cell, less in shut rooms.
    missed = sum(unknown_inside) * np.count_nonzero(world.base >= 0)
    assert g.gap_bytes() < 0.5 * missed


def test_live_coverage_memory_is_a_twentieth_of_the_dense_store_after_1000_maps():
    """The figure of ``fremen-nav bench fremen`` (live coverage, 1000 × 1000 cells),
    on a quarter of the area with the same proportions: 2 % changing cells, rooms shut in
    random patrols, 1-5 % scattered misses, and as many moved squares per cell."""
    rng = np.random.default_rng(2012)
    world = make_world((500, 500), 0.02, rng)
    times = patrol_times(1000, rng)
    g = FremenGrid(world.base.shape, 0.05)
    for m, t in patrols(world, times, rng, coverage=LiveCoverage(),
                        rearrange=Rearrangement(every_maps=200, side_cells=8)):
        g.integrate(m, t)
    dense = DenseFremenStore.nbytes_for(world.base.size, len(g.periods_s))
    assert g.model_bytes() <= dense / 20


def test_map_indices_outgrow_int16_without_losing_anything():
    g = FremenGrid((1, 2), 0.05, periods_s=PERIODS)
    n = 32770
    values = np.where(np.arange(n) % 3 == 0, 100, 0).astype(np.int8)
    times = T0 + 600.0 * np.arange(n)
    for v, t in zip(values, times, strict=True):
        g.integrate(np.array([v, 0], np.int8), t)
    assert g.maps_integrated == n
    mu, alpha = g.spectrum([0, 1])
    (_, mu_b, alpha_b, _), (n1, *_) = batch_model(
        np.stack([values, np.zeros(n, np.int8)], axis=1), times)
    assert mu[0] == pytest.approx(mu_b, abs=1e-9) and n1 == n and g.tracked_cells == 1
    np.testing.assert_allclose(alpha[0], alpha_b, atol=1e-6)
    h = FremenGrid.from_bytes(g.to_bytes())
    np.testing.assert_array_equal(h.predict(times[-1] + 60), g.predict(times[-1] + 60))


def test_a_version_1_file_is_read_and_continues_exactly():
    """Version 1 had no gap records: its untracked cells were observed contiguously."""
    rng = np.random.default_rng(7)
    shape, n_maps = (4, 6), 12
    maps = rng.choice([0, 100], size=(n_maps, 24)).astype(np.int8)
    steady = np.arange(24) % 2 == 0
    maps[:, steady] = maps[0, steady]
    # Steady cells seen in one stretch each, some of them no longer seen at the end.
    for c in np.flatnonzero(steady):
        a, b = sorted(rng.integers(0, n_maps + 1, size=2))
        maps[:a, c] = -1
        maps[b:, c] = -1
    times = T0 + 3600.0 * np.arange(n_maps)
    g = FremenGrid(shape, 0.05, periods_s=PERIODS)
    for m, t in zip(maps, times, strict=True):
        g.integrate(m, t)
    _, meta, arrays = storage.unpack(g.to_bytes(), "fremen-grid", (2,))
    state = arrays["state"].astype(np.int64)
    v1 = {k: v for k, v in arrays.items() if not k.startswith("gap_") and k != "static_z"}
    v1["state"] = np.where(state == 127, 255, state & 0x7F).astype(np.uint8)
    slot = np.full(24, -1, np.int32)
    slot[arrays["cells"]] = np.arange(arrays["cells"].size)
    v1["slot"] = slot
    v1["static"] = maps[0]
    old = FremenGrid.from_bytes(storage.pack("fremen-grid", 1, meta, v1))
    more = rng.choice([-1, 0, 100], size=(8, 24)).astype(np.int8)
    more[:, steady] = np.where(more[:, steady] < 0, -1, maps[0, steady])
    later = times[-1] + 3600.0 * np.arange(1, 9)
    for m, t in zip(more, later, strict=True):
        g.integrate(m, t)
        old.integrate(m, t)
    np.testing.assert_array_equal(old.predict(later[-1] + 60), g.predict(later[-1] + 60))
    np.testing.assert_array_equal(old.predict(0.0, model="static"), g.predict(0.0, model="static"))
    assert old.tracked_cells == g.tracked_cells
    mu, alpha = old.spectrum(np.arange(24))
    all_maps, all_times = np.vstack([maps, more]), np.concatenate([times, later])
    for c, (n, mu_b, alpha_b, _) in enumerate(batch_model(all_maps, all_times)):
        if n:
            assert mu[c] == pytest.approx(mu_b, abs=1e-9)
            np.testing.assert_allclose(alpha[c], alpha_b, atol=1e-5)


@pytest.mark.parametrize("periods", [[], [0.0], [5e-324], [np.inf], [np.nan, DAY_S]])
def test_periods_without_a_finite_frequency_are_refused(periods):
    with pytest.raises(ValueError, match="periods_s"):
        FremenGrid((2, 2), 0.05, periods_s=periods)


def test_bad_maps_are_refused_with_clear_errors():
    g = FremenGrid((2, 2), 0.05)
    with pytest.raises(GridMismatchError, match="shape"):
        g.integrate(np.zeros((3, 2), np.int8), T0)
    with pytest.raises(ObservationError, match="outside -1..100"):
        g.integrate(np.array([[0, 101], [0, 0]], np.int16), T0)
    with pytest.raises(ObservationError, match="integers"):
        g.integrate(np.zeros((2, 2)), T0)
    g.integrate(np.zeros((2, 2), np.int8), T0)
    with pytest.raises(ObservationError, match="time order"):
        g.integrate(np.zeros((2, 2), np.int8), T0)
    with pytest.raises(GridMismatchError, match="resolution"):
        g.check_geometry((2, 2), 0.1, (0, 0, 0))
    with pytest.raises(GridMismatchError, match="origin"):
        g.check_geometry((2, 2), 0.05, (0.5, 0, 0))
    g.check_geometry((2, 2), 0.05 + 1e-12, (1e-9, 0, 2 * np.pi))


def test_save_load_round_trip(tmp_path):
    g = FremenGrid((4, 5), 0.05, origin=(-1.0, 2.0, 0.0), order=3)
    rng = np.random.default_rng(3)
    for i in range(10):
        g.integrate(rng.choice([-1, 0, 100], size=(4, 5)).astype(np.int8), T0 + 700 * i)
    path = tmp_path / "grid.fremen"
    g.save(path)
    h = FremenGrid.load(path)
    assert (h.shape, h.resolution_m, h.origin, h.order) == (g.shape, g.resolution_m, g.origin, 3)
    np.testing.assert_array_equal(h.predict(T0 + 1e5), g.predict(T0 + 1e5))
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_crash_during_save_keeps_the_previous_file(tmp_path, monkeypatch):
    g = FremenGrid((3, 3), 0.05)
    g.integrate(np.zeros((3, 3), np.int8), T0)
    path = tmp_path / "grid.fremen"
    g.save(path)
    before = path.read_bytes()
    g.integrate(np.full((3, 3), 100, np.int8), T0 + 60)

    def crash(*_args, **_kw):
        raise OSError("simulated power loss before rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="power loss"):
        g.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert FremenGrid.load(path).maps_integrated == 1
    assert [p.name for p in tmp_path.iterdir()] == ["grid.fremen"]


@pytest.mark.parametrize("damage", ["flip", "truncate", "empty", "magic", "geometry", "list"])
def test_corrupt_files_are_detected(tmp_path, damage):
    g = FremenGrid((3, 3), 0.05)
    g.integrate(np.zeros((3, 3), np.int8), T0)
    data = bytearray(g.to_bytes())
    if damage == "flip":
        data[-10] ^= 0xFF
    elif damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "empty":
        data = bytearray()
    elif damage == "geometry":
        # Same length, valid JSON: only the header checksum can tell.
        data = bytearray(bytes(data).replace(b'"resolution_m": 0.05', b'"resolution_m": 0.09', 1))
    elif damage == "list":
        data = bytearray(storage.MAGIC + (2).to_bytes(8, "little") + b"[]")
    else:
        data[0] ^= 0xFF
    path = tmp_path / "bad.fremen"
    path.write_bytes(bytes(data))
    with pytest.raises(storage.StorageError, match="bad.fremen"):
        FremenGrid.load(path)


def test_score_against_the_prediction_is_the_anomaly_score():
    room = np.zeros((40, 40), np.int8)
    room[::10, :] = 100
    g = FremenGrid(room.shape, 0.05, (0.0, 0.0, 0.0))
    g.integrate(room, 0.0)
    assert g.score(room, 10.0).score == 0.0
    assert g.score(np.roll(room, 5, axis=0), 10.0).score > 0.5
