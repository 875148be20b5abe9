"""The office over time, and the ground-truth rasteriser."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest

from drivers.sim.physics import footprint_clearance_m
from drivers.sim.raycast import cast
from drivers.sim.schedule import local_day_and_hour
from drivers.sim.world import OCCUPIED, UNKNOWN, World, rasterise_segments
from nodes.runtime.robot import load_robot
from nodes.runtime.worldfile import load_world

HOUR = 3600.0


@pytest.fixture(scope="module")
def world() -> World:
    return load_world()


def monday(world: World, hour: float) -> float:
    return world.start_time_s + (hour - 6.0) * HOUR


# ----------------------------------------------------------------- the office


def test_office_layout(world: World) -> None:
    x0, y0, x1, y1 = world.bounds_m
    assert (x1 - x0, y1 - y0) == (40.0, 20.0)
    assert datetime.fromtimestamp(world.start_time_s, UTC) == datetime(2016, 3, 7, 6, tzinfo=UTC)
    dow, hour = local_day_and_hour(world.start_time_s, world.utc_offset_s)
    assert int(dow) == 0 and float(hour) == 6.0
    assert len(world.cupboards) == 8
    for c in world.cupboards:
        xmin, ymin, xmax, ymax = c.rect_m
        assert ymax - ymin == pytest.approx(0.5)  # depth
        assert c.front == "south" and ymin == pytest.approx(10.5)
    corridor = next(r for r in world.rooms if r.name == "corridor")
    assert corridor.rect_m[3] - corridor.rect_m[1] == pytest.approx(1.5)
    assert len(world.doors) >= 8 + 5 and len(world.chairs) >= 3 and len(world.people) >= 2
    # Every static segment and door leaf lies inside the building.
    seg = world.segments_at(monday(world, 10.0))
    assert np.all((seg[:, [0, 2]] >= x0) & (seg[:, [0, 2]] <= x1))
    assert np.all((seg[:, [1, 3]] >= y0) & (seg[:, [1, 3]] <= y1))


def test_dock_is_clear_and_sees_the_corridor(world: World) -> None:
    radius_m = load_robot().footprint.radius_m
    dock = world.dock
    for hour in (3.0, 10.0, 14.0, 20.0):
        seg = world.segments_at(monday(world, hour))
        assert footprint_clearance_m(seg, (dock.x_m, dock.y_m)) > radius_m
    r = cast(world.segments_at(monday(world, 3.0)), dock, np.array([0.0]), 50.0)
    assert r[0] > 30.0  # straight down the corridor


def test_cupboards_change_the_corridor_wall(world: World) -> None:
    night, day = monday(world, 3.0), monday(world, 14.0)
    seg_night = world.segments_at(night)
    fronts = np.array([[12.0 + i, 10.5, 13.0 + i, 10.5] for i in range(8)])
    present = [np.any(np.all(np.isclose(seg_night, f), axis=1)) for f in fronts]
    states = world.state_at(night).doors_open
    assert present == [not states[f"cupboard_{i + 1}"] for i in range(8)]
    # Looking north from the corridor at a cupboard: 1.5 - 0.75 m when shut, 0.5 m more open.
    day_states = world.state_at(day).doors_open
    for i in range(8):
        r = cast(world.segments_at(day), (12.5 + i, 9.75, np.pi / 2), np.array([0.0]), 10.0)[0]
        expect = 1.25 if day_states[f"cupboard_{i + 1}"] else 0.75
        assert r == pytest.approx(expect)


def test_segments_deterministic_and_order_independent(world: World) -> None:
    times = monday(world, 8.0) + np.arange(0.0, 8 * HOUR, 97.0)
    forward = [world.segments_at(t) for t in times]
    rng = np.random.default_rng(1)
    again = load_world()
    for i in rng.permutation(len(times)):
        np.testing.assert_array_equal(again.segments_at(times[i]), forward[i])
    other = [world.segments_at(t, seed=world.seed + 1) for t in times]
    assert any(
        a.shape != b.shape or not np.array_equal(a, b) for a, b in zip(forward, other, strict=True)
    )


def test_people_walk_in_working_hours_only(world: World) -> None:
    night = monday(world, 0.0) + np.arange(0.0, 6 * HOUR, 20.0)
    assert all(p is None for t in night for p in world.people_positions(t))
    day = monday(world, 9.0) + np.arange(0.0, 8 * HOUR, 20.0)
    seen = [p for t in day for p in world.people_positions(t) if p is not None]
    assert len(seen) > 20
    pts = np.array(seen)
    assert np.all((pts[:, 0] > 0) & (pts[:, 0] < 40) & (pts[:, 1] > 0) & (pts[:, 1] < 20))
    # A walker moves continuously at walking pace.
    t = next(t for t in day if world.people_positions(t)[0] is not None) + 0.1
    a, b = world.people_positions(t)[0], world.people_positions(t + 1.0)[0]
    if a is not None and b is not None:
        assert 0.5 < np.hypot(b[0] - a[0], b[1] - a[1]) <= 1.2 + 1e-9


def test_chairs_move_between_candidates(world: World) -> None:
    times = monday(world, 9.0) + np.arange(0.0, 5 * 24 * HOUR, 1800.0)
    k = world.chair_choices(times)
    assert k.shape == (times.size, len(world.chairs))
    for j, chair in enumerate(world.chairs):
        assert set(np.unique(k[:, j])) == set(range(len(chair.positions_m)))


# ----------------------------------------------------------------- rasteriser


def test_rasterise_horizontal_segment_literal() -> None:
    grid = rasterise_segments([[0.5, 2.5, 2.5, 2.5]], 1.0, (0.0, 0.0), (4, 4))
    expected = np.array(
        [
            [0, 0, 0, 0],
            [0, 0, 0, 0],
            [100, 100, 100, 0],  # row 2 is y in [2, 3): rows count up from the origin
            [0, 0, 0, 0],
        ],
        dtype=np.int8,
    )
    np.testing.assert_array_equal(grid, expected)
    assert grid.dtype == np.int8
    flat = grid.reshape(-1)
    assert flat[2 * 4 + 1] == OCCUPIED  # index = row * width + col


def test_rasterise_diagonal_and_origin_literal() -> None:
    # Origin at (-1, -1), 0.5 m cells: the diagonal from (-1, -1) to (0, 0) fills the
    # first two diagonal cells only; a segment partly off the grid is clipped.
    grid = rasterise_segments(
        [[-0.99, -0.99, -0.01, -0.01], [-0.75, 0.25, 5.0, 0.25]], 0.5, (-1.0, -1.0), (3, 3)
    )
    expected = np.array(
        [[100, 0, 0], [0, 100, 0], [0, 0, 0]],
        dtype=np.int8,
    )
    expected[2, :] = 100
    np.testing.assert_array_equal(grid, expected)


def test_rasterise_vertical_thin_grid_literal() -> None:
    # x = 1.25 is the boundary of columns 4 and 5: a wall there marks both.
    grid = rasterise_segments([[1.25, 0.1, 1.25, 0.9]], 0.25, (0.0, 0.0), (4, 6))
    expected = np.zeros((4, 6), dtype=np.int8)
    expected[:, 4:6] = 100
    np.testing.assert_array_equal(grid, expected)
    grid = rasterise_segments([[1.3, 0.1, 1.3, 0.9]], 0.25, (0.0, 0.0), (4, 6))
    expected = np.zeros((4, 6), dtype=np.int8)
    expected[:, 5] = 100
    np.testing.assert_array_equal(grid, expected)
    empty = rasterise_segments(np.empty((0, 4)), 0.25, (0.0, 0.0), (2, 2))
    np.testing.assert_array_equal(empty, np.zeros((2, 2), dtype=np.int8))


def test_world_rasterise(world: World) -> None:
    origin, shape = world.grid_geometry(0.1, margin_m=0.5)
    assert shape == (210, 410)
    t = monday(world, 3.0)
    grid = world.rasterise(t, 0.1, origin, shape)
    assert set(np.unique(grid)) == {UNKNOWN, 0, OCCUPIED}

    def cell(x: float, y: float) -> int:
        return int(grid[int((y - origin[1]) / 0.1), int((x - origin[0]) / 0.1)])

    assert cell(-0.25, 5.0) == UNKNOWN  # outside the building
    assert cell(5.0, 9.75) == 0  # corridor
    assert cell(world.dock.x_m, world.dock.y_m) == 0
    assert cell(5.05, 9.0) == OCCUPIED  # corridor's south wall
    # A wall exactly on a cell boundary marks the cells on both sides, not one further.
    assert cell(40.05, 5.05) == OCCUPIED and cell(39.95, 5.05) == OCCUPIED
    assert cell(39.85, 5.05) == 0
    # Closed cupboard fronts appear in the raster exactly when the door is shut.
    states = world.state_at(t).doors_open
    for i in range(8):
        assert (cell(12.55 + i, 10.5) == OCCUPIED) != states[f"cupboard_{i + 1}"]
    # The raster is the segments' raster over the in-building background.
    raw = rasterise_segments(world.segments_at(t), 0.1, origin, shape)
    np.testing.assert_array_equal(grid == OCCUPIED, raw == OCCUPIED)


def test_floor_plan_leaves_unknown_or_drawn_shut(world: World) -> None:
    origin, shape = world.grid_geometry(0.1, margin_m=0.5)
    plan = world.floor_plan(0.1, origin, shape)
    shut = world.floor_plan(0.1, origin, shape, leaves_shut=True)

    def cell(grid: np.ndarray, x: float, y: float) -> int:
        return int(grid[int((y - origin[1]) / 0.1), int((x - origin[0]) / 0.1)])

    # office_a's doorway (x 7-8 on the corridor's south wall) and cupboard_1's front.
    for x, y in ((7.55, 9.0), (12.55, 10.5)):
        assert cell(plan, x, y) == UNKNOWN and cell(shut, x, y) == OCCUPIED
    # office_a's leaf swung open (x 7, y 8-9) stays unknown: the plan cannot say.
    assert cell(plan, 7.05, 8.45) == UNKNOWN == cell(shut, 7.05, 8.45)
    # Everything else is the same plan.
    differ = plan != shut
    assert np.all(plan[differ] == UNKNOWN) and np.all(shut[differ] == OCCUPIED)
    assert cell(shut, 5.0, 9.75) == 0 and cell(shut, 5.05, 9.0) == OCCUPIED
