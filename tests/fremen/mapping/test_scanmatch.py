"""Correlative scan matching and the bootstrap mapper on the synthetic room."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fremen.localisation import LaserScan, MapGeometry, relative
from fremen.localisation.likelihood import LikelihoodFieldConfig, build_likelihood_field, raycast
from fremen.mapping import (
    BootstrapConfig,
    BootstrapMapper,
    OccupancyMapper,
    ScanMatchConfig,
    align_to_map,
    anchor_field,
    match_scan,
    match_scan_to_field,
)

from ..localisation.conftest import room_geometry, room_grid, room_scan


def test_match_recovers_small_offset() -> None:
    geo = room_geometry()
    truth = np.array([3.0, 3.0, 0.3])
    scan = room_scan(truth, n_beams=720)
    occ = room_grid() == 100
    res = match_scan(
        occ, geo, scan, truth + np.array([0.12, -0.08, math.radians(3)]), ScanMatchConfig()
    )
    assert res.matched
    d = relative(truth, res.pose)
    assert math.hypot(d[0], d[1]) < 0.03 and abs(d[2]) < math.radians(0.7)


def test_match_refuses_without_map_or_points() -> None:
    geo = room_geometry()
    scan = room_scan(np.array([3.0, 3.0, 0.0]))
    empty = np.zeros(geo.shape, dtype=bool)
    assert not match_scan(empty, geo, scan, [3.0, 3.0, 0.0]).matched
    assert not match_scan(room_grid() == 100, geo, scan, [np.nan, 0, 0]).matched


def test_patrol_alignment() -> None:
    geo = room_geometry()
    m = OccupancyMapper(geo)
    p0 = np.array([2.5, 3.0, 0.0])
    m.insert(room_scan(p0, n_beams=720), p0)
    p1 = np.array([2.8, 3.1, 0.1])
    res = align_to_map(m, room_scan(p1, n_beams=720), p1 + np.array([0.05, 0.04, 0.02]))
    assert res.matched and math.hypot(*(res.pose[:2] - p1[:2])) < 0.03


def test_bootstrap_beats_odometry_drift() -> None:
    geo = room_geometry()
    boot = BootstrapMapper(geo, initial_pose=(2.0, 2.5, 0.0))
    rng = np.random.default_rng(0)
    truth = [np.array([2.0 + 0.2 * i, 2.5 + 0.1 * i, 0.05 * i]) for i in range(15)]
    odom = [np.zeros(3)]
    for a, b in zip(truth[:-1], truth[1:], strict=True):
        inc = relative(a, b) * np.array([1.08, 1.08, 1.0]) + np.array(
            [0, 0, 0.02]
        )  # biased odometry
        from fremen.localisation import compose

        odom.append(compose(odom[-1], inc))
        _ = rng
    est = [boot.add(o, room_scan(t, n_beams=720)) for o, t in zip(odom, truth, strict=True)]
    err = np.hypot(*(np.array(est)[-1, :2] - truth[-1][:2]))
    assert err < 0.05
    assert boot.matched >= 12


def test_bootstrap_submap_keeps_only_recent_keyframes() -> None:
    geo = room_geometry()
    cfg = BootstrapConfig(submap_travel_m=1.0, keyframe_d_m=0.2)
    boot = BootstrapMapper(geo, cfg, initial_pose=(2.0, 2.5, 0.0))
    # 0.1 m steps along x: about every other scan is a keyframe.
    truth = [np.array([2.0 + 0.1 * i, 2.5, 0.0]) for i in range(25)]
    est = [boot.add(t - truth[0], room_scan(t, n_beams=720)) for t in truth]
    travel = np.array([k for k, _ in boot._keys])
    assert 0.6 <= travel[-1] - travel[0] <= 1.0
    assert np.all(np.diff(travel) >= 0.2 - 1e-9) and 4 <= travel.size <= 6
    assert boot.matched == 24
    err = np.hypot(*(est[-1][:2] - truth[-1][:2]))
    # Against the whole map instead: as good in this static room (the room's rendering
    # puts both a few centimetres off).
    whole = BootstrapMapper(geo, BootstrapConfig(submap_travel_m=None), initial_pose=truth[0])
    last = [whole.add(t - truth[0], room_scan(t, n_beams=720)) for t in truth][-1]
    assert err < 0.05 and err <= np.hypot(*(last[:2] - truth[-1][:2])) + 0.01


def test_bootstrap_config_refuses_bad_submaps() -> None:
    with pytest.raises(ValueError):
        BootstrapConfig(submap_travel_m=0.0)
    with pytest.raises(ValueError):
        BootstrapConfig(keyframe_d_m=-1.0)


# --------------------------------------------------------------------------- anchoring
def _scan_of(grid: np.ndarray, pose: np.ndarray, range_max_m: float = 6.0) -> LaserScan:
    """A 270° scan of ``grid`` (5 cm cells at the origin) from ``pose``, ray-cast on a 5×
    finer copy so that it is not tied to the lattice."""
    up = 5
    fine = np.kron(grid, np.ones((up, up), dtype=np.int8))
    fgeo = MapGeometry(fine.shape, 0.05 / up, (0.0, 0.0, 0.0))
    fld = build_likelihood_field(fine, fgeo, LikelihoodFieldConfig(max_dist_m=0.2))
    angles = np.linspace(-0.75 * np.pi, 0.75 * np.pi, 541)
    g = fgeo.to_grid_frame(np.asarray(pose, dtype=np.float64))
    r = raycast(fld, np.tile(g[:2], (angles.size, 1)), g[2] + angles, range_max_m,
                max_iterations=4000)
    r = np.where(r >= range_max_m, np.inf, r)
    return LaserScan.from_ranges(r, angles[0], angles[1] - angles[0], 0.05, range_max_m)


def _corridor(door: bool) -> tuple[np.ndarray, MapGeometry]:
    """A 30 m corridor 1.5 m wide (walls at y = 0.5 m and 2 m), with a 1 m door frame
    in the south wall at x = 15-16 m if ``door``."""
    g = np.zeros((50, 600), dtype=np.int8)
    g[10, :] = g[40, :] = 100
    if door:
        g[10, 300:320] = 0
        g[:10, 299] = g[:10, 320] = 100  # the frame's jambs and the room behind
        g[0, 299:321] = 100
    return g, MapGeometry(g.shape, 0.05, (0.0, 0.0, 0.0))


ANCHOR = ScanMatchConfig(search_xy_m=0.15, search_yaw_rad=math.radians(2.0),
                         yaw_step_rad=math.radians(0.5), sigma_m=0.05, max_points=120,
                         fine_steps=2, prior_weight=0.02)


@settings(max_examples=15, deadline=None)
@given(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-2.0, 2.0))
def test_a_prepared_field_matches_as_the_mask_does(dx: float, dy: float, deg: float) -> None:
    geo = room_geometry()
    truth = np.array([3.0, 3.0, 0.3])
    scan = room_scan(truth)
    occ = room_grid() == 100
    pred = truth + np.array([dx, dy, math.radians(deg)])
    a = match_scan(occ, geo, scan, pred, ANCHOR)
    b = match_scan_to_field(anchor_field(occ, geo, ANCHOR.sigma_m), scan, pred, ANCHOR)
    assert a.matched and b.matched
    np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)
    assert a.score == pytest.approx(b.score)


def test_along_a_featureless_corridor_the_prior_keeps_the_prediction() -> None:
    grid, geo = _corridor(door=False)
    truth = np.array([15.0, 1.2, 0.0])
    scan = _scan_of(grid, truth)
    pred = truth + np.array([0.1, 0.06, math.radians(1.0)])
    res = match_scan_to_field(anchor_field(grid == 100, geo, ANCHOR.sigma_m), scan, pred, ANCHOR)
    assert res.matched
    # Nothing along the axis to match: kept. Across it and in heading, corrected to
    # within half a cell (a wall's face is half a cell from the centre of its cell).
    assert abs(res.pose[0] - pred[0]) < 0.005
    assert abs(res.pose[1] - truth[1]) < 0.026 and abs(res.pose[2]) < math.radians(0.3)


def test_a_door_frame_pins_the_match_along_the_corridor() -> None:
    grid, geo = _corridor(door=True)
    truth = np.array([15.3, 1.2, 0.0])
    scan = _scan_of(grid, truth)
    pred = truth + np.array([0.1, -0.05, math.radians(-1.0)])
    res = match_scan_to_field(anchor_field(grid == 100, geo, ANCHOR.sigma_m), scan, pred, ANCHOR)
    assert res.matched
    # 11 cm off before; within half a cell on each axis after.
    assert np.all(np.abs(res.pose[:2] - truth[:2]) < 0.026) and abs(res.pose[2]) < math.radians(0.3)


def test_an_anchor_field_refuses_a_mismatch() -> None:
    geo = room_geometry()
    with pytest.raises(ValueError, match="does not match"):
        anchor_field(np.zeros((3, 3), dtype=bool), geo, 0.05)
    fld = anchor_field(room_grid() == 100, geo, 0.1)
    with pytest.raises(ValueError, match="sigma_m"):
        match_scan_to_field(fld, room_scan(np.array([3.0, 3.0, 0.0])), [3.0, 3.0, 0.0], ANCHOR)


AMBIGUITY = replace(ANCHOR, ambiguity_ratio=0.7)


def test_a_cabinet_row_along_a_wall_makes_the_match_ambiguous() -> None:
    """New furniture 0.25 m in front of the north wall, which the fixed structure lacks:
    its front matches the wall behind it, the south wall (open doorways every 3 m)
    matches itself, and a prediction between the two is pulled onto the front."""
    grid, geo = _corridor(door=False)
    world = grid.copy()
    world[35, 160:440] = 100  # y = 1.75 m, x = 8-22 m: 0.25 m in front of the wall
    for x0 in range(200, 440, 60):
        world[10, x0:x0 + 30] = 0  # 1.5 m doorways, open
    truth = np.array([15.0, 1.1, 0.0])
    scan = _scan_of(world, truth)
    fld = anchor_field(grid == 100, geo, ANCHOR.sigma_m)
    pred = truth + np.array([0.0, 0.12, 0.0])
    plain = match_scan_to_field(fld, scan, pred, ANCHOR)
    assert plain.matched and abs(plain.pose[1] - truth[1]) > 0.1  # half the scan off
    res = match_scan_to_field(fld, scan, pred, AMBIGUITY)
    assert not res.matched and "ambiguous" in res.reason
    np.testing.assert_array_equal(res.pose, pred)


@pytest.mark.parametrize("door", [False, True])
def test_a_corridor_is_not_ambiguous(door: bool) -> None:
    grid, geo = _corridor(door=door)
    truth = np.array([15.3, 1.2, 0.0])
    scan = _scan_of(grid, truth)
    fld = anchor_field(grid == 100, geo, ANCHOR.sigma_m)
    for off in ([0.1, -0.05, math.radians(-1.0)], [-0.12, 0.1, 0.0], [0.0, -0.12, 0.0]):
        pred = truth + np.array(off)
        a = match_scan_to_field(fld, scan, pred, ANCHOR)
        b = match_scan_to_field(fld, scan, pred, AMBIGUITY)
        assert b.matched, (off, b.reason)
        np.testing.assert_allclose(a.pose, b.pose)


def test_the_ambiguity_settings_are_checked() -> None:
    for bad in ({"ambiguity_ratio": 1.5}, {"ambiguity_valley": -0.1},
                {"ambiguity_min_sep_m": -1.0}):
        with pytest.raises(ValueError, match="ambiguity"):
            ScanMatchConfig(**bad)  # type: ignore[arg-type]
