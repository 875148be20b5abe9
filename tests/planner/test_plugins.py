"""The plugin registries: names, factories, the config unions, wrong names and types."""

from __future__ import annotations

import typing

import pytest

from planner import plugins
from planner.global_planner import OmplPlanner, OmplPlannerConfig
from planner.local import DwaConfig, DwaController
from planner.recovery import BackUp, RecoveryAction, RecoveryConfig, Rotate, Wait
from planner.robot import RobotModel

ROBOT = RobotModel(radius_m=0.3, length_m=0.5, width_m=0.4)


def _members(union: object) -> set[type]:
    return set(typing.get_args(union)) or {union}  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("registry", "union"),
    [(plugins.GLOBAL_PLANNERS, plugins.GlobalPlannerConfig),
     (plugins.CONTROLLERS, plugins.ControllerConfig)],
)
def test_each_registered_plugin_has_its_config_in_the_union(registry, union) -> None:
    members = _members(union)
    assert {registry.config_type(n) for n in registry.names} == members
    for cls in members:  # the default of a config's `plugin` is its registered name
        assert cls().plugin in registry.names
        assert registry.config_type(cls().plugin) is cls


def test_factories_get_the_robot() -> None:
    gp = plugins.global_planner(OmplPlannerConfig(), ROBOT)
    assert isinstance(gp, OmplPlanner) and gp.robot is ROBOT
    ctrl = plugins.controller(DwaConfig(lookahead_m=0.5), ROBOT)
    assert isinstance(ctrl, DwaController) and ctrl.robot is ROBOT
    assert ctrl.config.lookahead_m == 0.5


def test_recoveries_for_the_sequence() -> None:
    cfg = RecoveryConfig()
    got = plugins.recoveries(cfg, ROBOT)
    assert set(got) == {RecoveryAction.ROTATE, RecoveryAction.BACK_UP, RecoveryAction.WAIT}
    assert isinstance(got[RecoveryAction.ROTATE], Rotate)
    assert isinstance(got[RecoveryAction.BACK_UP], BackUp)
    assert isinstance(got[RecoveryAction.WAIT], Wait)
    only = RecoveryConfig(sequence=(RecoveryAction.REPLAN_WITH_SCAN, RecoveryAction.WAIT))
    assert set(plugins.recoveries(only, ROBOT)) == {RecoveryAction.WAIT}
    # Every motion recovery an action can name has a registered behaviour.
    motions = {a.value for a in RecoveryAction} - {"replan_with_scan", "give_up"}
    assert set(plugins.RECOVERIES.names) == motions


def test_unknown_names_and_wrong_configs_are_refused() -> None:
    with pytest.raises(ValueError, match="no global_planner plugin 'dijkstra' .*ompl"):
        plugins.GLOBAL_PLANNERS.create("dijkstra", OmplPlannerConfig(), ROBOT)
    with pytest.raises(TypeError, match="takes a AStarPlannerConfig"):
        plugins.GLOBAL_PLANNERS.create("astar", OmplPlannerConfig(), ROBOT)
    with pytest.raises(TypeError, match="takes a DwaConfig"):
        plugins.CONTROLLERS.create("dwa", OmplPlannerConfig(), ROBOT)


def test_a_planner_section_selects_its_plugin_by_name() -> None:
    from nodes.runtime.config import ConfigError, from_mapping
    from planner.astar import AStarPlannerConfig
    from planner.nav_link import PlannerConfig

    cfg = from_mapping(PlannerConfig, {"global_planner": {"plugin": "astar", "smooth": False}},
                       "t.yaml")
    assert cfg.global_planner == AStarPlannerConfig(smooth=False)
    assert isinstance(from_mapping(PlannerConfig, {"global_planner": {"cost_weight": 1.0}},
                                   "t.yaml").global_planner, OmplPlannerConfig)
    # The error is about the chosen plugin's keys, not every member's.
    with pytest.raises(ConfigError, match=r"t.yaml: .*global_planner.*refine_time_s"):
        from_mapping(PlannerConfig, {"global_planner": {"plugin": "astar",
                                                        "refine_time_s": 1.0}}, "t.yaml")
    with pytest.raises(ConfigError, match=r"t.yaml: .*plugin must be one of .*'dijkstra'"):
        from_mapping(PlannerConfig, {"global_planner": {"plugin": "dijkstra"}}, "t.yaml")
    from planner.astar import AStarPlanner

    nav = plugins.make_navigator(planner=AStarPlannerConfig(), robot=ROBOT)
    assert isinstance(nav.planner, AStarPlanner) and nav.planner.robot is ROBOT


def test_make_navigator_wires_the_plugins() -> None:
    nav = plugins.make_navigator(robot=ROBOT)
    assert isinstance(nav.planner, OmplPlanner) and isinstance(nav.controller, DwaController)
    assert set(nav.recoveries) == set(plugins.recoveries(RecoveryConfig(), ROBOT))
