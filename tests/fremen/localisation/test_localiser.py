"""The localiser core: start-up, drops, the pose carried forward, rate limits, map swaps."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen.localisation import LaserScan, MclConfig, compose, relative
from fremen.localisation.localiser import Localiser, LocaliserConfig
from fremen.localisation.stamped import OdomSample

from .conftest import room_geometry, room_grid, room_scan

GEO = room_geometry()
GRID = room_grid()
START = np.array([3.1, 3.2, 0.4])
SCAN = room_scan(START)
#: The gate never opens by motion: only the forced first update corrects.
GATED = MclConfig(update_min_d_m=10.0, update_min_a_rad=4.0, min_particles=200,
                  max_particles=500)


def _core(**kw: object) -> Localiser:
    cfg = LocaliserConfig(**{"mcl": GATED, **kw})  # type: ignore[arg-type]
    return Localiser(cfg, np.random.default_rng(0))


def _map(core: Localiser, grid: np.ndarray = GRID) -> list[str]:
    return core.on_map(core.prepare_map(grid, GEO)).drop_reasons


def _odom(core: Localiser, t: float, pose: np.ndarray) -> None:
    core.on_odom(OdomSample(t, np.asarray(pose, float), 0.0, 0.0))


def test_scans_before_the_map_or_the_initial_pose_are_dropped() -> None:
    core = _core()
    _odom(core, 1.0, START)
    assert core.on_scan(SCAN, 1.0).drop_reasons == ["no_map"]
    assert _map(core) == [] and core.maps_applied == 1 and not core.initialised
    out = core.on_scan(SCAN, 1.0)
    assert out.drop_reasons == ["not_initialised"] and out.pose is None
    bad = LaserScan(SCAN.ranges_m, SCAN.angle_min_rad, math.nan, 0.05, 20.0)
    assert core.on_scan(bad, 1.0).drop_reasons == ["bad_scan"]


def test_scans_without_fresh_odometry_are_dropped() -> None:
    core = _core(initial_pose=tuple(START), max_odom_age_s=0.5)
    _map(core)
    assert core.on_scan(SCAN, 1.0).drop_reasons == ["no_odom"]
    _odom(core, 1.0, START)
    assert core.on_scan(SCAN, 1.6).drop_reasons == ["stale_odom"]
    assert core.on_scan(SCAN, 1.2).pose is not None


def test_an_initial_pose_before_the_map_is_applied_with_its_covariance() -> None:
    core = _core()
    cov = np.diag([0.01, 0.04, 0.0025])
    out = core.on_initial_pose([4.0, 2.0, 0.5], cov)
    assert out.drops == [] and out.logs[0].level == logging.INFO
    _map(core)
    p = core.mcl.particles if core.mcl is not None else np.zeros((0, 3))
    np.testing.assert_allclose(p.mean(0), [4.0, 2.0, 0.5], atol=0.03)
    np.testing.assert_allclose(p.std(0), [0.1, 0.2, 0.05], rtol=0.15)


def test_bad_initial_poses_are_dropped_and_a_zero_covariance_means_the_default() -> None:
    core = _core(initial_std=(0.3, 0.3, 0.1))
    _map(core)
    assert core.on_initial_pose([math.nan, 0.0, 0.0], np.eye(3)).drop_reasons == ["bad_initial_pose"]
    assert core.on_initial_pose([1.0, 2.0], np.eye(3)).drop_reasons == ["bad_initial_pose"]
    assert not core.initialised
    assert core.on_initial_pose(START, np.zeros(36)).drops == []
    p = core.mcl.particles if core.mcl is not None else np.zeros((0, 3))
    np.testing.assert_allclose(p.std(0), [0.3, 0.3, 0.1], rtol=0.15)


def test_global_localisation_spreads_over_free_space_or_says_why_not() -> None:
    core = _core(global_localisation=True)
    out = core.on_map(core.prepare_map(GRID, GEO))
    assert core.initialised and "global localisation" in out.logs[0].message
    walled = _core(global_localisation=True)
    out = walled.on_map(walled.prepare_map(np.full(GRID.shape, 100, np.int8), GEO))
    assert not walled.initialised and out.logs[0].level == logging.WARNING


def test_a_republished_map_is_not_rebuilt_and_a_new_one_keeps_the_particles() -> None:
    core = _core(initial_pose=tuple(START))
    _map(core)
    before = core.mcl.particles if core.mcl is not None else None
    again = core.prepare_map(GRID.copy(), GEO)
    assert again.field is None
    core.on_map(again)
    assert (core.maps_applied, core.maps_unchanged) == (1, 1)
    changed = GRID.copy()
    changed[60:70, 60:70] = 100
    _map(core, changed)
    assert core.maps_applied == 2 and core.mcl is not None
    np.testing.assert_array_equal(core.mcl.particles, before)


def test_a_scan_without_returns_is_counted_and_the_odometry_still_moves() -> None:
    core = _core(initial_pose=tuple(START), initial_std=(0.01, 0.01, 0.01))
    _map(core)
    _odom(core, 1.0, START)
    assert core.on_scan(SCAN, 1.0).pose is not None
    blind = LaserScan.from_ranges(np.full(SCAN.size, np.nan), SCAN.angle_min_rad,
                                  SCAN.angle_increment_rad, 0.05, 20.0)
    moved = compose(START, [0.5, 0.0, 0.0])
    _odom(core, 2.0, moved)
    out = core.on_scan(blind, 2.0)
    assert out.drop_reasons == ["no_returns"]
    assert out.pose is not None and not out.pose.corrected
    np.testing.assert_allclose(out.pose.pose[:2], moved[:2], atol=0.05)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-1.0, 1.0)),
                min_size=1, max_size=5))
def test_between_corrections_the_pose_is_the_estimate_carried_by_odometry(
    steps: list[tuple[float, float, float]],
) -> None:
    core = _core(initial_pose=tuple(START), pose_period_s=0.0)
    _map(core)
    odom0 = np.array([10.0, -3.0, 2.0])  # odom and map frames differ
    _odom(core, 1.0, odom0)
    first = core.on_scan(SCAN, 1.0).pose
    assert first is not None and first.corrected
    odom = odom0
    for i, step in enumerate(steps):
        odom = compose(odom, step)
        t = 2.0 + i
        _odom(core, t, odom)
        p = core.on_scan(SCAN, t).pose
        assert p is not None and not p.corrected and p.t_s == t
        np.testing.assert_allclose(p.pose, compose(first.pose, relative(odom0, odom)), atol=1e-9)
        np.testing.assert_array_equal(p.covariance, first.covariance)


def test_poses_and_particles_are_rate_limited_on_the_scan_stamps() -> None:
    core = _core(initial_pose=tuple(START), pose_period_s=0.25, particles_period_s=-1.0)
    _map(core)
    stamps = [1.0 + 0.1 * i for i in range(11)]
    published = []
    for t in stamps:
        _odom(core, t, START)
        out = core.on_scan(SCAN, t)
        assert out.particles is None
        if out.pose is not None:
            published.append(round(t, 3))
    assert published == [1.0, 1.3, 1.6, 1.9]
    _odom(core, 0.5, START)  # the clock jumped back: due at once
    assert core.on_scan(SCAN, 0.5).pose is not None


def test_particles_follow_corrections() -> None:
    core = _core(initial_pose=tuple(START), particles_period_s=0.0)
    _map(core)
    _odom(core, 1.0, START)
    out = core.on_scan(SCAN, 1.0)
    assert out.particles is not None and 200 <= out.particles.shape[0] <= 500
    _odom(core, 1.1, START)
    assert core.on_scan(SCAN, 1.1).particles is None  # no correction, no particles
    assert (core.scans_processed, core.corrections) == (2, 1)


def _door_maps() -> tuple[np.ndarray, np.ndarray]:
    """The room with a door leaf at (row 75, cols 60-80) shut, and the same room with it open."""
    shut = GRID.copy()
    shut[75, 60:80] = 100
    return shut, GRID.copy()


def _field_at_door(core: Localiser) -> np.ndarray:
    assert core.mcl is not None
    return core.mcl.field.d2_cells[75, 60:80]


def test_recent_maps_obstacles_stay_in_the_field_but_not_in_its_free_space() -> None:
    shut, open_ = _door_maps()
    core = _core(initial_pose=tuple(START), recent_obstacles_s=3600.0)
    core.on_map(core.prepare_map(shut, GEO, 1000.0))
    core.on_map(core.prepare_map(open_, GEO, 2000.0))
    assert core.maps_applied == 2
    # A beam ending on the shut leaf scores as a hit, though this map has the door open.
    assert np.all(_field_at_door(core) == 0)
    assert core.mcl is not None and np.all(core.mcl.field.state[75, 60:80] == 0)

    forgetful = _core(initial_pose=tuple(START))
    forgetful.on_map(forgetful.prepare_map(shut, GEO, 1000.0))
    forgetful.on_map(forgetful.prepare_map(open_, GEO, 2000.0))
    assert np.all(_field_at_door(forgetful) > 0)


def test_maps_older_than_the_span_unstamped_or_of_another_geometry_are_forgotten() -> None:
    shut, open_ = _door_maps()
    core = _core(initial_pose=tuple(START), recent_obstacles_s=3600.0)
    core.on_map(core.prepare_map(shut, GEO, 1000.0))
    core.on_map(core.prepare_map(open_, GEO, 1000.0 + 3601.0))
    assert np.all(_field_at_door(core) > 0)

    unstamped = _core(initial_pose=tuple(START), recent_obstacles_s=3600.0)
    unstamped.on_map(unstamped.prepare_map(shut, GEO, 1000.0))
    unstamped.on_map(unstamped.prepare_map(open_, GEO))
    assert np.all(_field_at_door(unstamped) > 0)

    moved = _core(initial_pose=tuple(START), recent_obstacles_s=3600.0)
    other = type(GEO)(GEO.shape, GEO.resolution_m, (GEO.origin[0] + 1.0, GEO.origin[1], 0.0))
    moved.on_map(moved.prepare_map(shut, other, 1000.0))
    moved.on_map(moved.prepare_map(open_, GEO, 1500.0))
    assert np.all(_field_at_door(moved) > 0)


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_recent_obstacles_span_must_be_finite_and_not_negative(bad: float) -> None:
    with pytest.raises(ValueError, match="recent_obstacles_s"):
        LocaliserConfig(recent_obstacles_s=bad)
