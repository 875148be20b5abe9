"""OMPL global planner: endpoints, collision-freeness, cost-awareness, typed failures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.costmap import Costmap, CostmapConfig, build_costmap
from planner.global_planner import (
    OmplPlanner,
    OmplPlannerConfig,
    PlannerType,
    StateSpaceType,
    seed_ompl,
)
from planner.robot import RobotModel
from planner.seams import Plan, PlanFailed, PlanFailure

RES = 0.05


def _room(width_m: float = 8.0, height_m: float = 6.0) -> np.ndarray:
    """Probability grid of a walled room (walls 0.1 m thick)."""
    h, w = int(height_m / RES), int(width_m / RES)
    p = np.zeros((h, w))
    p[:2, :] = p[-2:, :] = p[:, :2] = p[:, -2:] = 1.0
    return p


def _cells(y0_m: float, y1_m: float) -> slice:
    return slice(int(y0_m / RES), int(y1_m / RES))


def _door_map(door_p: float) -> Costmap:
    """A 10 m x 6 m room split by a wall at x = 5 m with a door (probability
    ``door_p``) at y 1.2-2.4 m and an open gap at y 3.2-4.8 m."""
    p = _room(10.0, 6.0)
    wall = slice(int(5.0 / RES) - 1, int(5.0 / RES) + 1)
    p[:, wall] = 1.0
    # The door leaf's swept area is where the predicted map sees it.
    swept = slice(int(4.8 / RES), int(5.2 / RES))
    p[_cells(1.2, 2.4), swept] = door_p
    p[_cells(3.2, 4.8), wall] = 0.0
    return build_costmap(p, RES)


def _dense_free(cm: Costmap, waypoints: list[tuple[float, float, float]]) -> bool:
    xy = np.array([(w[0], w[1]) for w in waypoints])
    seg = np.diff(xy, axis=0)
    t = np.linspace(0.0, 1.0, 200)[None, :, None]
    pts = (xy[:-1, None, :] + seg[:, None, :] * t).reshape(-1, 2)
    return bool(cm.is_free(pts[:, 0], pts[:, 1]).all())


@pytest.fixture(scope="module", autouse=True)
def _seed() -> None:
    seed_ompl(1234)


def _plan(gp: OmplPlanner, start, goal) -> Plan:
    plan = gp.plan(start, goal, 0.0)
    assert isinstance(plan, Plan), plan
    return plan


def _failure(gp: OmplPlanner, start, goal) -> PlanFailure:
    result = gp.plan(start, goal, 0.0)
    assert isinstance(result, PlanFailed), result
    assert str(result).startswith(result.failure.value)
    return result.failure


@pytest.mark.parametrize(
    ("planner", "space"),
    [
        (PlannerType.RRT_CONNECT, StateSpaceType.R2),
        (PlannerType.RRT_STAR, StateSpaceType.R2),
        (PlannerType.INFORMED_RRT_STAR, StateSpaceType.R2),
        (PlannerType.PRM_STAR, StateSpaceType.R2),
        (PlannerType.BIT_STAR, StateSpaceType.R2),
        (PlannerType.RRT_CONNECT, StateSpaceType.SE2),
    ],
)
def test_path_endpoints_and_collision_free(planner: PlannerType, space: StateSpaceType) -> None:
    cm = _door_map(0.0)
    cfg = OmplPlannerConfig(planner=planner, state_space=space, refine_time_s=0.1)
    gp = OmplPlanner(cfg, costmap=cm)
    start, goal = (1.0, 1.0, 0.3), (7.0, 5.0, -1.0)
    plan = _plan(gp, start, goal)
    assert plan.waypoints[0] == start
    assert plan.waypoints[-1] == goal
    assert _dense_free(cm, plan.waypoints)
    assert gp.path_valid(plan.waypoints)
    assert plan.length_m >= math.hypot(6.0, 4.0) - 1e-6
    assert plan.time_to_first_solution_s <= plan.planning_time_s
    gaps = np.hypot(*np.diff(np.array(plan.waypoints)[:, :2], axis=0).T)
    assert gaps.max() <= cfg.waypoint_spacing_m + 1e-9


def test_likely_closed_door_avoided_when_detour_is_cheap() -> None:
    # The default planner (RRTConnect, best of restarts under the costmap objective).
    # RRT*/BIT* converge too slowly with Python callbacks to be tested on this reliably.
    planner = PlannerType.RRT_CONNECT
    start, goal = (1.0, 2.3, 0.0), (9.0, 2.3, 0.0)
    cfg = OmplPlannerConfig(planner=planner, cost_weight=4.0, refine_time_s=0.4,
                            refine_min_restarts=12)
    open_door = _plan(OmplPlanner(cfg, costmap=_door_map(0.0)), start, goal)
    closed_planner = OmplPlanner(cfg, costmap=_door_map(0.6))
    likely_closed = _plan(closed_planner, start, goal)

    def through_door(plan_waypoints: list[tuple[float, float, float]]) -> bool:
        xy = np.array(plan_waypoints)[:, :2]
        near_wall = np.abs(xy[:, 0] - 4.0) < 0.2
        return bool(((xy[near_wall, 1] > 1.2) & (xy[near_wall, 1] < 2.4)).any())

    assert through_door(open_door.waypoints)
    assert not through_door(likely_closed.waypoints)
    # The cost model, not luck: on the map where the door is likely closed, the way
    # through it costs more under the objective than the detour taken. (The door's way
    # and the gap's are within a few mm of each other on the open map, so which of two
    # random restarts is cheaper there says nothing.)
    door_way = [(w[0], w[1]) for w in open_door.waypoints]
    assert closed_planner.path_cost(door_way) > likely_closed.cost


def test_start_and_goal_occupied() -> None:
    gp = OmplPlanner(costmap=_door_map(0.0))
    # Inside the wall's inflation.
    assert _failure(gp, (5.0, 0.5, 0.0), (7.0, 2.0, 0.0)) is PlanFailure.START_OCCUPIED
    assert _failure(gp, (2.0, 2.0, 0.0), (0.01, 0.01, 0.0)) is PlanFailure.GOAL_OCCUPIED
    for bad in [(math.nan, 1.0, 0.0), (100.0, 1.0, 0.0), (1.0, 1.0, math.inf)]:
        assert _failure(gp, bad, (6.0, 2.0, 0.0)) is PlanFailure.START_OCCUPIED


def test_no_path_between_separate_rooms() -> None:
    cm = _door_map(1.0)
    p = np.array(cm.probability)
    p[:, int(5.0 / RES) - 1 : int(5.0 / RES) + 1] = 1.0  # close the gap too
    gp = OmplPlanner(costmap=build_costmap(p, RES))
    assert _failure(gp, (2.0, 2.0, 0.0), (8.0, 2.0, 0.0)) is PlanFailure.NO_PATH


def test_timeout_with_a_tiny_budget() -> None:
    # A long maze-like detour that no planner solves in 20 microseconds.
    p = _room(12.0, 6.0)
    for i, x in enumerate(np.arange(1.5, 11.0, 1.5)):
        col = int(x / RES)
        if i % 2 == 0:
            p[: int(5.0 / RES), col - 1 : col + 1] = 1.0
        else:
            p[int(1.0 / RES) :, col - 1 : col + 1] = 1.0
    cm = build_costmap(p, RES)
    gp = OmplPlanner(OmplPlannerConfig(time_budget_s=2e-5, grid_fallback_s=0.0), costmap=cm)
    assert _failure(gp, (0.75, 0.75, 0.0), (11.4, 0.75, 0.0)) is PlanFailure.TIMEOUT


@pytest.mark.parametrize("fallback", [True, False])
def test_a_doorway_one_cell_wider_than_the_lethal_zone_is_planned_on_the_grid(
        fallback: bool) -> None:
    """A wall across the room with a doorway whose free band for the robot's centre is
    one cell wide: RRTConnect within a short budget rarely samples into it, the regions
    say the far side is reachable, and the grid's plan goes through the doorway."""
    p = _room(8.0, 6.0)
    p[:, int(4.0 / RES) - 1:int(4.0 / RES) + 1] = 1.0
    cm0 = build_costmap(p, RES)
    r = cm0.inscribed_radius_m
    # Obstacle cell centres 2 r + one cell apart: one cell column is farther than r
    # from both.
    lo = 3.0
    hi_cell = int(lo / RES) + int(math.ceil(2 * r / RES)) + 1
    p[int(lo / RES) + 1:hi_cell, int(4.0 / RES) - 1:int(4.0 / RES) + 1] = 0.0
    cm = build_costmap(p, RES)
    band = cm.free[:, int(4.0 / RES)]
    assert 1 <= int(band.sum()) <= 2
    gp = OmplPlanner(OmplPlannerConfig(time_budget_s=1e-4, refine_time_s=0.0,
                                       grid_fallback_s=1.0 if fallback else 0.0), costmap=cm)
    start, goal = (1.0, 1.0, 0.0), (7.0, 5.0, 0.0)
    results = [gp.plan(start, goal, 0.0) for _ in range(5)]
    if fallback:
        for res in results:
            assert isinstance(res, Plan), res
            assert res.waypoints[0] == start and res.waypoints[-1] == goal
            assert gp.path_valid(np.array(res.waypoints))
        assert any(res.planner.startswith("astar") for res in results)
    else:
        assert any(isinstance(res, PlanFailed) and res.failure is PlanFailure.TIMEOUT
                   for res in results)


def test_se2_footprint_is_orientation_dependent() -> None:
    # A 0.65 m wide slot: the 0.6 m x 0.7 m robot fits only lengthwise along it.
    p = np.zeros((60, 60))
    p[:, :15] = 1.0
    p[:, 28:] = 1.0
    cfg = OmplPlannerConfig(state_space=StateSpaceType.SE2)
    cm = build_costmap(p, RES, config=CostmapConfig(inflation_radius_m=0.5), robot_radius_m=0.0)
    gp = OmplPlanner(cfg, RobotModel(length_m=0.7, width_m=0.6), costmap=cm)
    x = 21.5 * RES
    assert gp.is_valid((x, 1.5, math.pi / 2))
    assert not gp.is_valid((x, 1.5, 0.0))
    # The footprint is the robot's: a narrower one fits crosswise too.
    narrow = OmplPlanner(cfg, RobotModel(length_m=0.6, width_m=0.3), costmap=cm)
    assert narrow.is_valid((x, 1.5, 0.0))


def test_plans_on_the_costmap_it_was_last_given() -> None:
    open_map = _door_map(0.0)
    p = np.array(_door_map(1.0).probability)
    p[:, int(5.0 / RES) - 1 : int(5.0 / RES) + 1] = 1.0
    sealed, other = build_costmap(p, RES), _door_map(0.6)
    start, goal = (2.0, 2.0, 0.0), (8.0, 2.0, 0.0)
    gp = OmplPlanner()
    with pytest.raises(RuntimeError):
        gp.plan(start, goal, 0.0)
    # Back and forth between two maps (kept), then via a third (rebuilt).
    for cm, ok in [(open_map, True), (sealed, False), (open_map, True), (other, True),
                   (sealed, False), (open_map, True)]:
        gp.set_costmap(cm)
        assert gp.costmap is cm
        assert isinstance(gp.plan(start, goal, 0.0), Plan) is ok


def test_a_start_in_the_inflated_zone_is_planned_from_the_nearest_valid_point() -> None:
    import math

    from planner.costmap import CostmapConfig, build_costmap
    from planner.global_planner import OmplPlanner, OmplPlannerConfig
    from planner.robot import RobotModel
    from planner.seams import Plan, PlanFailed

    grid = np.zeros((60, 100), np.int8)
    grid[0, :] = grid[-1, :] = 100
    grid[:, 0] = grid[:, -1] = 100
    cm = build_costmap(grid, 0.05, (0.0, 0.0, 0.0), CostmapConfig(), 0.35)
    planner = OmplPlanner(OmplPlannerConfig(), RobotModel())
    planner.set_costmap(cm)
    near_wall = (2.0, 0.3, 0.0)  # 0.3 m from the wall: inside the 0.40 m inscribed zone
    assert not planner.is_valid(near_wall)
    plan = planner.plan(near_wall, (4.0, 1.5, 0.0))
    assert isinstance(plan, Plan), plan
    assert plan.waypoints[0] == near_wall
    assert planner.is_valid(plan.waypoints[1])
    assert math.dist(plan.waypoints[0][:2], plan.waypoints[1][:2]) <= 0.3 + 1e-9
    # Without an escape, or pressed into the wall itself, the start is occupied.
    strict = OmplPlanner(OmplPlannerConfig(start_escape_m=0.0), RobotModel())
    strict.set_costmap(cm)
    assert isinstance(strict.plan(near_wall, (4.0, 1.5, 0.0)), PlanFailed)
    assert isinstance(planner.plan((2.0, 0.02, 0.0), (4.0, 1.5, 0.0)), PlanFailed)



def test_plans_keep_a_driveable_distance_from_a_door_frame() -> None:
    """A 1 m doorway; with the lethal zone at the robot's radius + 8 cm (the planner
    node's default) no plan comes nearer than 0.40 m to the frame's corners, whatever
    way it crosses."""
    from planner.costmap import build_costmap
    from planner.global_planner import OmplPlanner, OmplPlannerConfig, seed_ompl
    from planner.nav_link import PlannerConfig
    from planner.robot import RobotModel
    from planner.seams import Plan

    assert PlannerConfig().costmap.inscribed_margin_m == 0.08
    grid = np.zeros((100, 100), np.int8)  # 5 m x 5 m, a wall at y = 2.5 with a 1 m door
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    grid[50, :] = 100
    grid[50, 40:60] = 0  # the doorway: x in [2.0, 3.0)
    cm = build_costmap(grid, 0.05, (0.0, 0.0, 0.0), PlannerConfig().costmap, 0.35)
    frame = np.array([(2.0, 2.5), (2.0, 2.55), (3.0, 2.5), (3.0, 2.55)])
    for seed in range(3):
        seed_ompl(seed)
        planner = OmplPlanner(OmplPlannerConfig(), RobotModel())
        planner.set_costmap(cm)
        for start, goal in (((1.0, 1.0, 0.0), (4.0, 4.0, 0.0)), ((4.2, 1.2, 0.0), (0.8, 4.0, 0.0))):
            plan = planner.plan(start, goal)
            assert isinstance(plan, Plan)
            xy = np.array([w[:2] for w in plan.waypoints])
            gap = np.hypot(xy[:, None, 0] - frame[None, :, 0], xy[:, None, 1] - frame[None, :, 1])
            assert gap.min() > 0.40, gap.min()
