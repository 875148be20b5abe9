"""Costmap construction, probability weighting, inflation and scan marking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from planner.costmap import (
    INSCRIBED_COST,
    LETHAL,
    CostmapConfig,
    CostmapError,
    UnknownPolicy,
    build_costmap,
    clear_cells,
    mark_scan,
    probabilities_from_grid,
    scan_cells,
)

RES = 0.05


def test_int8_and_float_inputs_agree() -> None:
    occ = np.zeros((40, 40), dtype=np.int8)
    occ[20, 20] = 100
    occ[0, 0] = -1
    prob = occ.astype(float) / 100.0
    prob[0, 0] = np.nan
    a = build_costmap(occ, RES)
    b = build_costmap(prob, RES)
    np.testing.assert_allclose(a.cost, b.cost)
    assert np.isnan(probabilities_from_grid(occ)[0, 0])


def test_lethal_inflation_and_decay() -> None:
    p = np.zeros((60, 60))
    p[30, 30] = 0.9
    cm = build_costmap(p, RES, config=CostmapConfig(inscribed_margin_m=0.05), robot_radius_m=0.3)
    assert cm.inscribed_radius_m == pytest.approx(0.35)
    assert cm.obstacle[30, 30]
    assert cm.cost[30, 30 + 6] == LETHAL  # 0.30 m away: inside the inscribed radius
    just_out = cm.cost[30, 30 + 8]  # 0.40 m
    further = cm.cost[30, 30 + 14]  # 0.70 m
    assert 0 < further < just_out < INSCRIBED_COST
    assert cm.cost[0, 0] == 0.0  # beyond the inflation radius


def test_probability_weighting_door() -> None:
    p = np.zeros((40, 40))
    p[10, 10] = 0.6  # a door closed on 60 % of afternoons
    p[30, 30] = 0.02  # an always-open one (below free_probability)
    cm = build_costmap(p, RES)
    assert 0.5 < cm.cost[10, 10] < LETHAL
    assert cm.cost[30, 30] == 0.0
    assert not cm.obstacle.any()


@pytest.mark.parametrize(
    ("policy", "expect_lethal"),
    [(UnknownPolicy.LETHAL, True), (UnknownPolicy.FREE, False), (UnknownPolicy.COST, False)],
)
def test_unknown_policy(policy: UnknownPolicy, expect_lethal: bool) -> None:
    p = np.zeros((40, 40))
    p[20, 20] = np.nan
    cm = build_costmap(p, RES, config=CostmapConfig(unknown_policy=policy))
    assert bool(cm.lethal[20, 20]) is expect_lethal
    if policy is UnknownPolicy.COST:
        assert 0 < cm.cost[20, 20] < LETHAL


def test_bad_input_raises_typed_error() -> None:
    with pytest.raises(CostmapError):
        build_costmap(np.zeros(5), RES)
    with pytest.raises(CostmapError):
        build_costmap(np.zeros((5, 5)), -1.0)
    with pytest.raises(CostmapError):
        build_costmap(np.zeros((5, 5), dtype=bool).astype(object), RES)


def test_world_cell_conversion_with_origin() -> None:
    cm = build_costmap(np.zeros((10, 20)), 0.5, origin=(-2.0, 1.0, 0.0))
    row, col, inside = cm.world_to_cell(np.array([-1.9, 7.9, 100.0]), np.array([1.1, 5.9, 0.0]))
    assert inside.tolist() == [True, True, False]
    assert (int(row[0]), int(col[0])) == (0, 0)
    assert (int(row[1]), int(col[1])) == (9, 19)
    x, y = cm.cell_to_world(0, 0)
    assert (float(x), float(y)) == (-1.75, 1.25)
    assert cm.cost_at(100.0, 0.0)[()] == LETHAL  # off the map
    # A rotated origin: cell (0, 1) lies along the rotated x axis.
    rot = build_costmap(np.zeros((4, 4)), 1.0, origin=(0.0, 0.0, math.pi / 2))
    r, c, ok = rot.world_to_cell(-0.5, 1.5)
    assert bool(ok) and (int(r), int(c)) == (0, 1)


def test_mark_scan_adds_obstacles_and_counts_drops() -> None:
    cm = build_costmap(np.zeros((80, 80)), RES)
    ranges = np.array([1.0, np.nan, -1.0, 100.0, 1.0])
    angles = np.array([0.0, 0.0, 0.0, 0.0, np.nan])
    res = mark_scan(cm, ranges, angles, laser_pose=(1.0, 2.0, 0.0))
    assert res.marked == 1 and res.dropped == 4
    r, c, _ = cm.world_to_cell(2.0, 2.0)
    assert res.costmap.obstacle[int(r), int(c)]
    assert res.costmap.lethal[int(r), int(c)]
    assert not cm.obstacle.any()  # the original is untouched
    assert (res.costmap.cost >= cm.cost).all()
    off = mark_scan(cm, [1.0], [0.0], laser_pose=(100.0, 0.0, 0.0))
    assert off.marked == 0 and off.dropped == 1
    nan_pose = mark_scan(cm, [1.0], [0.0], laser_pose=(math.nan, 0.0, 0.0))
    assert nan_pose.dropped == 1


probs = hnp.arrays(
    np.float64,
    (12, 12),
    elements=st.floats(0.0, 1.0, allow_nan=False),
)


@settings(max_examples=40, deadline=None)
@given(p=probs, bump=probs)
def test_cost_monotone_in_probability(p: np.ndarray, bump: np.ndarray) -> None:
    q = np.clip(p + bump * (bump > 0.5), 0.0, 1.0)
    a = build_costmap(p, 0.1)
    b = build_costmap(q, 0.1)
    assert (b.cost >= a.cost - 1e-12).all()


@settings(max_examples=40, deadline=None)
@given(p=probs)
def test_inflation_never_reduces_cost(p: np.ndarray) -> None:
    cfg = CostmapConfig()
    cm = build_costmap(p, 0.1, config=cfg)
    levels = cfg.probability_levels
    own = np.where(
        p >= cfg.lethal_probability,
        LETHAL,
        np.where(p < cfg.free_probability, 0.0, np.floor(p * levels) / levels * INSCRIBED_COST),
    )
    assert (cm.cost >= own - 1e-12).all()
    assert ((cm.cost >= 0) & (cm.cost <= LETHAL)).all()


@settings(max_examples=40, deadline=None)
@given(radius=st.floats(0.0, 1.5), margin=st.floats(-0.5, 0.5))
def test_inscribed_radius_is_the_robots_plus_the_margin(radius: float, margin: float) -> None:
    cfg = CostmapConfig(inscribed_margin_m=margin, inflation_radius_m=1.0)
    r = radius + margin
    grid = np.zeros((20, 20))
    grid[10, 10] = 1.0
    if 0.0 <= r <= 1.0:
        cm = build_costmap(grid, 0.1, config=cfg, robot_radius_m=radius)
        assert cm.inscribed_radius_m == pytest.approx(r)
        assert mark_scan(cm, np.array([0.5]), np.array([0.0]), (0.5, 0.5, 0.0)).costmap \
            .inscribed_radius_m == cm.inscribed_radius_m
    else:
        with pytest.raises(CostmapError, match="inscribed radius"):
            build_costmap(grid, 0.1, config=cfg, robot_radius_m=radius)


def test_clearing_a_scan_opens_what_the_laser_sees_through_and_keeps_the_rest() -> None:
    """A wall across the map at x = 2 m with a 1 m door (y 1..2) that the map has shut:
    beams through the doorway clear the door's cells and their inflation, so the two
    halves connect; the wall beside the door, hit by the other beams, stays, and so
    does the unknown space behind it."""
    g = np.zeros((60, 80), dtype=np.int8)
    g[:, 40] = 100  # the wall and the shut door, x = 2.0..2.05
    g[:, 41:] = -1  # never seen: lethal by the default policy
    cm = build_costmap(g, RES)
    angles = np.linspace(-1.2, 1.2, 241)
    laser = (1.0, 1.5, 0.0)
    # The world: the same wall with the door (rows 20..39) open; beams reach x = 4 m
    # through the doorway and hit the wall elsewhere.
    yh = laser[1] + np.tan(angles) * 1.0
    through = (yh >= 1.0) & (yh < 2.0)
    ranges = np.where(through, 3.0 / np.cos(angles), 1.0 / np.cos(angles))
    ranges[0] = np.nan
    cells = scan_cells(cm, ranges, angles, laser)
    assert cells.dropped == 1 and cells.used == angles.size - 1
    seen = clear_cells(cm, cells.free)
    door = seen.obstacle[22:38, 40]
    assert not door.any() and cm.obstacle[22:38, 40].all()
    # The door's middle is passable for the robot's centre, the wall away from it is not.
    assert bool(seen.is_free(2.025, 1.5))
    assert seen.obstacle[:15, 40].all() and seen.obstacle[45:, 40].all()
    assert not cm.is_free(2.025, 1.5)
    # Behind the wall the wedge of beams through the doorway is cleared, the rest not.
    p = seen.probability
    assert p is not None
    assert (p[28:32, 41:78] == 0.0).all() and (p[28:32, 79] == 1.0).all()
    assert (p[:14, 41:50] == 1.0).all() and (p[46:, 41:50] == 1.0).all()
    # A non-finite laser pose clears nothing.
    blind = scan_cells(cm, ranges, angles, (math.nan, 0.0, 0.0))
    assert blind.used == 0 and clear_cells(cm, blind.free) is cm


def _grazed_doorway() -> tuple[object, object]:
    """A wall drawn two cells thick (y 1.5..1.6) across a 5 m x 3 m map, with a 1 m
    door (x 1..2) that the map has shut. The real wall is a line at y = 1.55, the door
    stands open, and the laser at (0.2, 2.0) looks down at it at a shallow angle: beams
    past the east jamb run along inside the drawn wall to their hit on its line."""
    g = np.zeros((60, 100), dtype=np.int8)
    g[30:32, :] = 100
    cm = build_costmap(g, RES)
    laser = (0.2, 2.0, 0.0)
    angles = np.linspace(-0.6, -0.05, 400)
    to_wall = (2.0 - 1.55) / -np.sin(angles)
    x_cross = laser[0] + to_wall * np.cos(angles)
    through = (x_cross >= 1.0) & (x_cross <= 2.0)
    ranges = np.where(through, (2.0 - 0.2) / -np.sin(angles), to_wall)
    return cm, scan_cells(cm, ranges, angles, laser)


def test_a_beam_grazing_a_jamb_does_not_free_the_wall_it_runs_into() -> None:
    """The beams through the doorway free the door's cells; those that pass the east
    jamb and hit the wall beyond it crossed the wall's drawn cells on their side of its
    line (row 31) on the way, but never came out of them, and free none of them. (The
    beams through the doorway pass under the line, through row 30, and do free it.)"""
    cm, cells = _grazed_doorway()
    wall = cm.obstacle.copy()
    wall[:, 20:40] = False  # the door's columns
    assert cells.free[30:32, 22:38].all()  # the door, seen through
    assert wall[31].sum() == 80 and not (cells.free[31] & wall[31]).any()
    # In front of the wall the beams still free what they crossed.
    assert cells.free[33:40, 40:60].any()


def test_beams_without_a_return_clear_to_range_max() -> None:
    g = np.zeros((40, 80), dtype=np.int8)
    g[20, 30] = 100  # a chair the map predicts, 0.5 m ahead of the laser
    cm = build_costmap(g, RES)
    cells = scan_cells(cm, [np.inf, 10.0], [0.0, 0.0], (1.0, 1.025, 0.0), range_max_m=2.0)
    seen = clear_cells(cm, cells.free)
    assert cells.used == 2 and not seen.obstacle.any()
    assert seen.cost.max() == 0.0


def test_scan_cells_of_a_scan_with_an_infinite_range_max_stop_at_the_map() -> None:
    cm = build_costmap(np.zeros((20, 20), dtype=np.int8), RES)
    cells = scan_cells(cm, [np.inf, 0.5, np.nan], [0.0, math.pi / 2, 0.0], (0.1, 0.1, 0.0),
                       range_max_m=math.inf)
    assert (cells.used, cells.dropped) == (2, 1)
    assert cells.free[2, 2:].all()  # the beam east saw the row free to the map's edge
    r, c, _ = cm.world_to_cell(0.1, 0.6)
    assert cells.hit[int(r), int(c)] and not cells.free[int(r), int(c)]

