"""The patrol mapper core: map→odom, stillness, the patrol's life cycle, drops, bootstrap."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import binary_dilation

from fremen.localisation import LaserScan, MapGeometry, compose, relative
from fremen.localisation.stamped import OdomSample
from fremen.mapping import OccupancyMapper
from fremen.mapping.patrol import PatrolMapper, PatrolMapperConfig, Stillness, map_to_odom

from ..localisation.conftest import room_geometry, room_grid, room_scan

GEO = room_geometry()
POSE = np.array([3.1, 3.2, 0.4])
SCAN = room_scan(POSE, n_beams=181)
#: The odom frame is rotated and shifted against the map frame.
ODOM_IN_MAP = np.array([1.5, -0.5, 0.7])

poses = st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-math.pi, math.pi))


def _angle_close(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < 1e-9


@given(poses, poses, poses)
def test_the_correction_carries_the_localiser_pose_along_the_odometry(pose, odom, step) -> None:
    t = map_to_odom(pose, odom)
    back = compose(t, odom)
    np.testing.assert_allclose(back[:2], pose[:2], atol=1e-9)
    assert _angle_close(back[2], pose[2])
    # Motion since the pose: odometry and map agree on it, so T ⊕ odom' = pose ⊕ step.
    later = compose(t, compose(odom, step))
    expected = compose(pose, step)
    np.testing.assert_allclose(later[:2], expected[:2], atol=1e-8)
    assert _angle_close(later[2], expected[2])


def _sample(t: float, moving: bool, pose: np.ndarray | None = None) -> OdomSample:
    return OdomSample(t, np.zeros(3) if pose is None else pose, 0.2 if moving else 0.0, 0.0)


@settings(deadline=None)
@given(st.lists(st.tuples(st.floats(0.01, 1.0), st.booleans()), min_size=1, max_size=40))
def test_stillness_is_the_span_of_the_trailing_still_samples(steps) -> None:
    s = Stillness(0.01, 0.01)
    t, stamps = 0.0, []
    for dt, moving in steps:
        t += dt
        stamps.append((t, moving))
        s.add(_sample(t, moving))
    trailing = []
    for ts, moving in reversed(stamps):
        if moving:
            break
        trailing.append(ts)
    if trailing:
        assert s.still_for_s == stamps[-1][0] - min(trailing)
    else:
        assert s.still_for_s is None


def _core(**kw: object) -> PatrolMapper:
    core = PatrolMapper(PatrolMapperConfig(**kw))  # type: ignore[arg-type]
    core.on_map_geometry(GEO)
    return core


def _odom(core: PatrolMapper, t: float, base_in_map: np.ndarray, moving: bool = True) -> None:
    """Odometry of base_link at ``base_in_map``, expressed in the odom frame."""
    core.on_odom(_sample(t, moving, relative(ODOM_IN_MAP, base_in_map)))


def test_a_patrol_maps_at_the_localiser_pose_and_hands_over_when_still() -> None:
    core = _core(still_time_s=1.0)
    assert core.on_patrol_state(7, True, 10.0).logs[0].message.startswith("patrol 7: mapping")
    assert core.mapping
    _odom(core, 10.0, POSE)
    assert core.on_pose(10.0, POSE).drops == []
    assert core.on_scan(SCAN, 10.0).drops == []
    assert core.scans_inserted == 1
    # The localiser's pose lags: a scan 0.1 s later still composes with that correction.
    later = compose(POSE, [0.3, 0.0, 0.0])
    _odom(core, 10.1, later)
    core.on_scan(room_scan(later, n_beams=181), 10.1)
    assert core.scans_inserted == 2
    out = core.on_patrol_state(7, False, 11.0)
    assert not core.mapping and core.awaiting_stillness and "stand still" in out.logs[0].message
    assert core.tick().patrol_map is None  # still moving
    for k in range(6):
        _odom(core, 11.0 + 0.25 * k, later, moving=False)
        pm = core.tick().patrol_map
        if pm is not None:
            break
    assert pm is not None and k == 4  # 1.0 s of stillness
    assert (pm.patrol_id, pm.t_s, pm.scans_inserted) == (7, 11.0, 2)
    expected = OccupancyMapper(GEO)
    expected.insert(SCAN, POSE)
    expected.insert(room_scan(later, n_beams=181), later)
    np.testing.assert_array_equal(pm.cells, expected.occupancy_grid(thresholded=True))
    assert pm.cells_observed == int(expected.observed.sum())
    assert set(np.unique(pm.cells).tolist()) <= {-1, 0, 100}
    assert not core.awaiting_stillness and core.tick().patrol_map is None


def test_scans_wait_for_motion_before_they_are_inserted() -> None:
    core = _core(insert_min_d_m=0.1, insert_min_a_rad=0.1)
    core.on_patrol_state(1, True, 1.0)
    _odom(core, 1.0, POSE)
    core.on_pose(1.0, POSE)
    for i, dx in enumerate([0.0, 0.05, 0.09, 0.12]):
        p = compose(POSE, [dx, 0.0, 0.0])
        _odom(core, 1.0 + 0.1 * i, p)
        core.on_scan(SCAN, 1.0 + 0.1 * i)
    assert core.scans_inserted == 2 and core.scans_processed == 4


def test_bad_and_unpaired_input_is_dropped_with_a_reason() -> None:
    core = PatrolMapper(PatrolMapperConfig(max_pose_age_s=0.5, max_odom_age_s=0.5))
    assert core.on_scan(SCAN, 1.0).drops == [] and core.scans_processed == 0  # not mapping
    core.on_patrol_state(1, True, 1.0)
    assert core.on_scan(SCAN, 1.0).drop_reasons == ["no_odom"]
    _odom(core, 1.0, POSE)
    assert core.on_scan(SCAN, 1.0).drop_reasons == ["no_map"]
    core.on_map_geometry(GEO)
    assert core.on_scan(SCAN, 1.0).drop_reasons == ["no_pose"]
    assert core.on_pose(0.5, POSE).drop_reasons == ["pose_without_odom"]
    assert core.on_pose(1.0, [math.nan, 0.0, 0.0]).drop_reasons == ["bad_pose"]
    core.on_pose(1.0, POSE)
    _odom(core, 1.8, POSE)
    assert core.on_scan(SCAN, 1.8).drop_reasons == ["stale_pose"]
    assert core.on_scan(SCAN, 2.4).drop_reasons == ["stale_odom"]
    bad = LaserScan(SCAN.ranges_m, SCAN.angle_min_rad, math.nan, 0.05, 20.0)
    assert core.on_scan(bad, 1.0).drop_reasons == ["bad_scan"]
    assert core.scans_inserted == 0 and core.scans_processed == 6


def test_scans_taken_while_turning_fast_are_skipped() -> None:
    core = _core(max_yaw_rate_radps=0.2)
    core.on_patrol_state(1, True, 1.0)
    core.on_odom(OdomSample(1.0, POSE, 0.0, 0.5))
    core.on_pose(1.0, compose(ODOM_IN_MAP, POSE))
    assert core.on_scan(SCAN, 1.0).drops == []
    assert core.scans_turning == 1 and core.scans_inserted == 0


def test_a_patrol_that_never_stood_still_is_discarded_by_the_next() -> None:
    core = _core()
    core.on_patrol_state(1, True, 1.0)
    _odom(core, 1.0, POSE)
    core.on_pose(1.0, POSE)
    core.on_scan(SCAN, 1.0)
    core.on_patrol_state(1, False, 2.0)
    out = core.on_patrol_state(2, True, 3.0)
    assert out.drop_reasons == ["patrol_interrupted"]
    assert out.logs[0].level == logging.WARNING
    assert core.mapping and not core.awaiting_stillness and core.scans_inserted == 0


def test_a_patrol_without_scans_gives_no_map() -> None:
    core = _core(still_time_s=0.0)
    core.on_patrol_state(1, True, 1.0)
    core.on_patrol_state(1, False, 2.0)
    _odom(core, 2.0, POSE, moving=False)
    out = core.tick()
    assert out.patrol_map is None and "no scan was inserted" in out.logs[0].message


def test_the_map_geometry_is_logged_when_it_changes() -> None:
    core = PatrolMapper(PatrolMapperConfig())
    assert len(core.on_map_geometry(GEO).logs) == 1
    assert core.on_map_geometry(GEO).logs == [] and core.geometry == GEO


def test_bootstrap_mode_maps_from_odometry_on_its_own_geometry() -> None:
    core = PatrolMapper(PatrolMapperConfig(
        mode="bootstrap", autostart=True, shape_hw=GEO.shape, resolution_m=GEO.resolution_m,
        origin=GEO.origin, initial_pose=tuple(POSE), still_time_s=0.0))
    assert not core.mapping
    assert "bootstrap mode" in core.on_start(5.0).logs[0].message and core.mapping
    other = MapGeometry((10, 10), 0.1, (0.0, 0.0, 0.0))
    core.on_map_geometry(other)  # a grid's geometry does not apply in bootstrap mode
    assert core.geometry == GEO
    core.on_odom(_sample(5.0, True, np.zeros(3)))
    core.on_scan(SCAN, 5.0)
    boot = core.bootstrap
    assert boot is not None and core.scans_inserted == 1
    np.testing.assert_allclose(boot.pose, POSE)
    core.on_patrol_state(0, False, 6.0)
    core.on_odom(_sample(6.0, False, np.zeros(3)))
    pm = core.tick().patrol_map
    assert pm is not None and pm.geometry == GEO and pm.t_s == 6.0 and pm.patrol_id == 0


def test_an_injected_pose_fault_misregisters_only_its_patrol() -> None:
    import math

    import numpy as np

    from fremen.localisation.stamped import OdomSample
    from fremen.mapping.patrol import PatrolMapper, PatrolMapperConfig

    knock = (0.5, 0.0, math.radians(10.0))
    m = PatrolMapper(PatrolMapperConfig(pose_faults={2: knock}))
    for k in range(40):
        m.on_odom(OdomSample(0.1 * k, np.array([0.0, 0.0, 0.0]), 0.0, 0.0))

    def correction_at(t: float) -> np.ndarray:
        m.on_pose(t, [1.0, 2.0, 0.0])
        got = m.map_odom.at_or_before(t)
        assert got is not None
        return got[1]

    m.on_patrol_state(1, True, 0.0)
    np.testing.assert_allclose(correction_at(0.5), [1.0, 2.0, 0.0], atol=1e-12)
    m.on_patrol_state(1, False, 1.0)
    m.on_patrol_state(2, True, 1.5)
    faulty = correction_at(2.0)
    # Knocked 0.5 m along the robot's heading and 10 degrees about it.
    np.testing.assert_allclose(faulty, [1.5, 2.0, math.radians(10.0)], atol=1e-12)
    m.on_patrol_state(2, False, 2.5)
    m.on_patrol_state(3, True, 3.0)
    np.testing.assert_allclose(correction_at(3.5), [1.0, 2.0, 0.0], atol=1e-12)


def test_pose_faults_load_from_yaml_keys() -> None:
    from fremen.mapping.patrol import PatrolMapperConfig
    from nodes.runtime.config import ConfigError, from_mapping

    cfg = from_mapping(PatrolMapperConfig, {"pose_faults": {3: [0.5, 0.0, 0.17]}}, "x.yaml")
    assert cfg.pose_faults == {3: (0.5, 0.0, 0.17)}
    import pytest

    with pytest.raises(ConfigError, match="keys must be integers"):
        from_mapping(PatrolMapperConfig, {"pose_faults": {"third": [0, 0, 0]}}, "x.yaml")


def test_an_anchor_pins_the_map_to_the_fixed_walls() -> None:
    """The localiser's pose 7 cm and 1° off: with the room's walls as the anchor, every
    wall the patrol map marks lies within a cell of the room's; without, a fifth do not."""
    walls = room_grid() == 100
    near_walls = binary_dilation(walls)
    off = compose(POSE, [0.04, -0.06, math.radians(1.0)])
    on_walls = {}
    for anchored in (False, True):
        core = _core(still_time_s=0.0)
        if anchored:
            assert core.set_anchor(walls, GEO).logs
        core.on_patrol_state(1, True, 10.0)
        _odom(core, 10.0, POSE)
        core.on_pose(10.0, off)
        core.on_scan(room_scan(POSE, n_beams=720), 10.0)
        assert (core.scans_anchored, core.scans_unanchored) == ((1, 0) if anchored else (0, 0))
        core.on_patrol_state(1, False, 10.5)
        _odom(core, 10.5, POSE, moving=False)
        pm = core.tick().patrol_map
        assert pm is not None and pm.scans_anchored == int(anchored)
        occ = pm.cells == 100
        on_walls[anchored] = np.count_nonzero(occ & near_walls) / np.count_nonzero(occ)
    assert on_walls[True] > 0.99 and on_walls[False] < 0.9, on_walls


def test_an_anchor_must_match_its_geometry() -> None:
    with pytest.raises(ValueError, match="does not match"):
        _core().set_anchor(np.zeros((4, 4), dtype=bool), GEO)


@pytest.mark.parametrize("score", [-0.1, 1.5, math.nan])
def test_an_anchor_score_outside_what_a_match_can_score_is_refused(score: float) -> None:
    with pytest.raises(ValueError, match="anchor_min_score"):
        PatrolMapperConfig(anchor_min_score=score)
    PatrolMapperConfig(anchor_min_score=0.0)
    PatrolMapperConfig(anchor_min_score=1.0)
