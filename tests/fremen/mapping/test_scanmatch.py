"""Correlative scan matching and the bootstrap mapper on the synthetic room."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fremen.localisation import relative
from fremen.mapping import (
    BootstrapConfig,
    BootstrapMapper,
    OccupancyMapper,
    ScanMatchConfig,
    align_to_map,
    match_scan,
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
