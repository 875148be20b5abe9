"""The MCL filter: weights, invariance, convergence, KLD, recovery, map swap, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen.localisation import (
    LaserScan,
    MapGeometry,
    MclConfig,
    MonteCarloLocaliser,
    OdometryMotionConfig,
    SensorModelConfig,
    build_likelihood_field,
    covariance_from_ros,
    relative,
    ros_pose_covariance,
)
from fremen.localisation.mcl import (
    _dense_components,
    _sparse_components,
    _unique_bins,
    kld_sample_bound,
    low_variance_indices,
)

from .conftest import room_geometry, room_grid, room_scan

FIELD = build_likelihood_field(room_grid(), room_geometry())
TRUE = np.array([3.1, 3.2, 0.4])
SCAN = room_scan(TRUE)


def _mcl(**kw: object) -> MonteCarloLocaliser:
    return MonteCarloLocaliser(FIELD, MclConfig(**kw), np.random.default_rng(0))  # type: ignore[arg-type]


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 2**31),
    st.sampled_from(["nav2", "product"]),
    st.sampled_from(["likelihood_field", "beam"]),
)
def test_weights_normalised(seed: int, combine: str, model: str) -> None:
    rng = np.random.default_rng(seed)
    mcl = MonteCarloLocaliser(
        FIELD,
        MclConfig(sensor=SensorModelConfig(combine=combine, model=model, max_beams=20)),  # type: ignore[arg-type]
        rng,
    )
    mcl.set_particles(TRUE + rng.normal(0, [1.0, 1.0, 0.5], (200, 3)))
    assert mcl.correct(SCAN)
    w = mcl.weights
    assert np.all(w >= 0) and math.isclose(w.sum(), 1.0, rel_tol=1e-12)


def test_true_pose_weighs_most() -> None:
    mcl = _mcl(sensor=SensorModelConfig(combine="product", max_beams=120))
    offsets = np.array([[0, 0, 0], [0.15, 0, 0], [0, -0.15, 0], [0, 0, 0.08], [0.5, 0.5, 0.3]])
    mcl.set_particles(TRUE + offsets)
    mcl.correct(SCAN)
    assert int(np.argmax(mcl.weights)) == 0


def _rot90(poses: np.ndarray) -> np.ndarray:
    """Rotate map-frame poses 90° CCW about the map origin (grid rotated with g[::-1].T)."""
    out = np.empty_like(poses)
    out[:, 0] = -poses[:, 1]
    out[:, 1] = poses[:, 0]
    out[:, 2] = poses[:, 2] + np.pi / 2
    return out


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 3))
def test_estimate_invariant_under_90_degree_rotation(seed: int, turns: int) -> None:
    grid = room_grid()
    geo = MapGeometry((grid.shape[0], grid.shape[1]), 0.05, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(seed)
    parts = np.array([5.0, 3.0, 0.3]) + rng.normal(0, [0.4, 0.4, 0.3], (300, 3))
    cfg = MclConfig(min_particles=100, max_particles=300, selective_resampling=False)

    def run(g: np.ndarray, gm: MapGeometry, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mcl = MonteCarloLocaliser(build_likelihood_field(g, gm), cfg, np.random.default_rng(seed))
        mcl.set_particles(p)
        mcl.correct(SCAN)
        w = mcl.weights
        mcl.resample()
        est = mcl.estimate()
        assert est is not None
        return w, est.pose

    w0, e0 = run(grid, geo, parts)
    g, p = grid, parts
    for _ in range(turns):
        g = g[::-1].T.copy()
        p = _rot90(p)
    geo = MapGeometry(
        (g.shape[0], g.shape[1]), 0.05, _origin_after(turns, (grid.shape[0], grid.shape[1]))
    )
    w1, e1 = run(g, geo, p)
    # Endpoints are computed in float32, so an endpoint within ~1e-5 cells of a cell
    # boundary may fall on either side after rotation: almost all weights agree exactly
    # up to the normalisation, which one such particle shifts for all the others.
    ratio = w1 / np.maximum(w0, 1e-300)
    rel = np.abs(ratio / np.median(ratio) - 1.0)
    assert np.median(rel) < 1e-4
    expected = e0.copy()
    for _ in range(turns):
        expected = _rot90(expected[None, :])[0]
    np.testing.assert_allclose(e1[:2], expected[:2], atol=0.01)
    assert abs(math.remainder(e1[2] - expected[2], 2 * math.pi)) < math.radians(0.5)


def _origin_after(turns: int, shape: tuple[int, int]) -> tuple[float, float, float]:
    """Origin (lower-left corner) of the room grid after `turns` 90° CCW rotations."""
    h, w = shape[0] * 0.05, shape[1] * 0.05
    corners = [(0.0, 0.0), (-h, 0.0), (-w, -h), (0.0, -w)]
    x, y = corners[turns % 4]
    return (x, y, 0.0)


def _drive(mcl: MonteCarloLocaliser, steps: int = 25) -> tuple[np.ndarray, np.ndarray]:
    start = np.array([2.0, 2.5, 0.2])
    last = start
    for i in range(steps):
        pose = start + np.array([0.12 * i, 0.04 * i, 0.02 * i])
        if mcl.update(relative(start, pose), room_scan(pose)):
            last = pose
    est = mcl.estimate()
    assert est is not None
    return est.pose, last


def test_tracking_converges_from_offset_initial_pose() -> None:
    mcl = _mcl(motion=OdometryMotionConfig(0.05, 0.05, 0.05, 0.05), update_min_d_m=0.1)
    assert mcl.initialise([2.3, 2.3, 0.3], np.diag([0.09, 0.09, 0.04]))
    est, truth = _drive(mcl)
    assert np.hypot(*(est[:2] - truth[:2])) < 0.08
    assert abs(math.remainder(est[2] - truth[2], 2 * math.pi)) < math.radians(3)


def test_global_localisation_converges() -> None:
    mcl = _mcl(
        motion=OdometryMotionConfig(0.05, 0.05, 0.05, 0.05),
        update_min_d_m=0.1,
        global_particles=8000,
        max_particles=8000,
        sensor=SensorModelConfig(combine="product", product_exponent=0.2),
    )
    assert mcl.global_localisation()
    particles = mcl.particles
    assert np.all(
        FIELD.state[
            ((particles[:, 1] + 0.5) / 0.05).astype(int),
            ((particles[:, 0] + 1.0) / 0.05).astype(int),
        ]
        == 0
    )
    est, truth = _drive(mcl)
    assert np.hypot(*(est[:2] - truth[:2])) < 0.15
    assert mcl.particles.shape[0] < 8000  # KLD shrank the set once converged


def test_kld_bound_and_sampler() -> None:
    assert kld_sample_bound(1, 0.01, 0.99) == 1
    b = kld_sample_bound(np.array([2, 10, 100]), 0.01, 0.99)
    assert np.all(np.diff(b) > 0) and b[1] > 400
    idx = low_variance_indices(np.array([0.0, 0.5, 0.0, 0.5]), 10, np.random.default_rng(0))
    assert set(np.unique(idx)) == {1, 3} and np.sum(idx == 1) == 5


def test_selective_resampling_and_count_bounds() -> None:
    mcl = _mcl(min_particles=50, max_particles=400)
    mcl.set_particles(np.tile(TRUE, (400, 1)))
    assert not mcl.resample()  # uniform weights: N_eff = N
    mcl.set_particles(TRUE + np.random.default_rng(3).normal(0, 0.01, (400, 3)))
    mcl.correct(SCAN)
    mcl._weights = np.r_[np.ones(10), np.full(390, 1e-6)] / (10 + 390e-6)  # force N_eff small
    assert mcl.resample()
    assert 50 <= mcl.particles.shape[0] <= 400


def test_random_injection_when_likelihood_drops() -> None:
    mcl = _mcl(recovery_alpha_slow=0.001, recovery_alpha_fast=0.1, selective_resampling=False)
    mcl.set_particles(np.tile(TRUE, (2000, 1)))
    mcl.correct(SCAN)
    # Kidnap: the scan no longer fits; the fast average drops below the slow one.
    wrong = room_scan(np.array([7.5, 1.0, 2.5]))
    for _ in range(5):
        mcl.correct(wrong)
    w_slow, w_fast = mcl.recovery_rates
    assert w_fast < w_slow
    mcl.resample()
    spread = np.hypot(*(mcl.particles[:, :2] - TRUE[:2]).T)
    assert np.mean(spread > 1.0) > 0.01


def test_set_map_keeps_particles() -> None:
    mcl = _mcl()
    mcl.initialise(TRUE, np.diag([0.01, 0.01, 0.01]))
    before = mcl.particles
    grid = room_grid()
    grid[60:80, 60:80] = 100  # a new cupboard in the predicted map
    mcl.set_map(build_likelihood_field(grid, room_geometry()))
    np.testing.assert_array_equal(mcl.particles, before)
    assert mcl.update([0.0, 0.0, 0.0], SCAN)  # forced update after the swap


@pytest.mark.parametrize(
    "ranges",
    [
        np.array([]),
        np.full(360, np.nan),
        np.full(360, np.inf),
        np.full(360, -np.inf),
        np.full(360, 0.01),
    ],
)
def test_bad_scans_do_not_crash_or_change_weights(ranges: np.ndarray) -> None:
    mcl = _mcl()
    mcl.initialise(TRUE, np.diag([0.1, 0.1, 0.1]))
    w = mcl.weights
    scan = LaserScan.from_ranges(ranges, -2.0, 0.01, 0.05, 20.0)
    assert not mcl.correct(scan)
    np.testing.assert_array_equal(mcl.weights, w)


def test_partly_bad_scan_is_used() -> None:
    r = SCAN.ranges_m.copy()
    r[::2] = np.nan
    mcl = _mcl()
    mcl.initialise(TRUE, np.diag([0.1, 0.1, 0.1]))
    assert mcl.correct(
        LaserScan.from_ranges(r, SCAN.angle_min_rad, SCAN.angle_increment_rad, 0.05, 20.0)
    )


def test_bad_initial_pose_and_odometry_rejected() -> None:
    mcl = _mcl()
    assert not mcl.initialise([np.nan, 0, 0], np.eye(3))
    assert mcl.initialise(TRUE, -np.eye(3))  # indefinite covariance: clipped, not fatal
    assert not mcl.update([np.inf, 0, 0], SCAN)


def test_update_gating() -> None:
    mcl = _mcl(update_min_d_m=0.25, update_min_a_rad=0.2)
    mcl.initialise(TRUE, np.diag([0.01, 0.01, 0.01]))
    assert mcl.update([0, 0, 0], SCAN)  # first: forced
    assert not mcl.update([0.1, 0.0, 0.1], SCAN)
    assert mcl.update([0.3, 0.0, 0.1], SCAN)
    assert mcl.update([0.3, 0.0, 0.35], SCAN)


def test_covariance_helpers() -> None:
    c = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    ros = ros_pose_covariance(c)
    assert ros.shape == (6, 6) and ros[0, 5] == 0.2 and ros[5, 5] == 3.0 and ros[2, 2] == 0.0
    np.testing.assert_array_equal(covariance_from_ros(ros.ravel()), c)
    mcl = _mcl()
    mcl.initialise(TRUE, ros.ravel() * 0.01)
    est = mcl.estimate()
    assert est is not None and est.covariance.shape == (3, 3)
    np.testing.assert_allclose(est.covariance, c * 0.01, atol=0.004)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4), st.integers(0, 5)),
                min_size=2, max_size=60, unique=True), st.sampled_from([1, 2, 3, 6]))
def test_the_dense_and_sparse_cluster_labellings_agree(
        cells: list[tuple[int, int, int]], n_yaw: int) -> None:
    """Small sets of occupied KLD bins are clustered on a dense adjacency matrix, large
    ones on a sparse graph: both give the same components, numbered alike."""
    bins = np.array([(x, y, t % n_yaw) for x, y, t in cells], dtype=np.int64)
    uniq, _ = _unique_bins(bins)
    n_d, lab_d = _dense_components(uniq, n_yaw)
    n_s, lab_s = _sparse_components(uniq, n_yaw)
    assert n_d == n_s
    assert np.array_equal(lab_d, lab_s)
    ref, inv = np.unique(bins, axis=0, return_inverse=True)
    assert np.array_equal(uniq, ref) and np.array_equal(_unique_bins(bins)[1], inv.reshape(-1))
