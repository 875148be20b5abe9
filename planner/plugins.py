"""The planner's plugins, chosen by name in config (like Nav2's plugins).

Each seam of :mod:`planner.seams` has a registry here: a name, the plugin's frozen
config dataclass, and a factory that makes the plugin from that config and the robot.
A stack config picks one by the ``plugin`` key of the seam's section, the rest of the
section being that plugin's parameters::

    global_planner: {plugin: ompl, planner: rrtconnect, time_budget_s: 1.0}
    controller: {plugin: dwa, lookahead_m: 0.5}

``GlobalPlannerConfig`` and ``ControllerConfig`` are the unions of the registered
configs; the strict config loader picks the member whose ``plugin`` matches. Recoveries
are named by the actions of ``recovery.sequence``.

To add a global planner: write the class, which satisfies
:class:`~planner.seams.GlobalPlanner`, with a frozen config dataclass whose first field
is ``plugin: Literal["name"] = "name"``; add that dataclass to the union
``GlobalPlannerConfig`` and the class to ``GLOBAL_PLANNERS`` (as ``astar`` is).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from planner.astar import AStarPlanner, AStarPlannerConfig
from planner.global_planner import OmplPlanner, OmplPlannerConfig
from planner.local import DwaConfig, DwaController
from planner.navigator import Navigator, NavigatorConfig
from planner.recovery import BackUp, RecoveryAction, RecoveryConfig, Rotate, Wait
from planner.robot import RobotModel
from planner.seams import Controller, GlobalPlanner, Recovery

__all__ = [
    "CONTROLLERS",
    "GLOBAL_PLANNERS",
    "RECOVERIES",
    "ControllerConfig",
    "GlobalPlannerConfig",
    "Plugin",
    "Registry",
    "make_navigator",
]

T = TypeVar("T")

#: Every registered global planner's config (one member per plugin; the first is the
#: default when a section names no plugin).
GlobalPlannerConfig = OmplPlannerConfig | AStarPlannerConfig
#: Every registered controller's config (one member per plugin).
ControllerConfig = DwaConfig


@dataclass(frozen=True)
class Plugin(Generic[T]):
    """One registered implementation: its config dataclass and its factory."""

    config_type: type
    factory: Callable[[Any, RobotModel], T]


class Registry(Generic[T]):
    """The implementations of one seam, by name."""

    def __init__(self, seam: str, plugins: Mapping[str, Plugin[T]]) -> None:
        self.seam = seam
        self._plugins = dict(plugins)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._plugins)

    def config_type(self, name: str) -> type:
        return self._get(name).config_type

    def create(self, name: str, config: object, robot: RobotModel) -> T:
        """The plugin ``name`` made from ``config`` (its own config type) and the robot."""
        plugin = self._get(name)
        if not isinstance(config, plugin.config_type):
            raise TypeError(f"{self.seam} {name!r} takes a {plugin.config_type.__name__}, "
                            f"not a {type(config).__name__}")
        return plugin.factory(config, robot)

    def _get(self, name: str) -> Plugin[T]:
        try:
            return self._plugins[name]
        except KeyError:
            raise ValueError(f"no {self.seam} plugin {name!r} "
                             f"(registered: {', '.join(self._plugins)})") from None


GLOBAL_PLANNERS: Registry[GlobalPlanner] = Registry("global_planner", {
    "ompl": Plugin(OmplPlannerConfig, lambda cfg, robot: OmplPlanner(cfg, robot)),
    "astar": Plugin(AStarPlannerConfig, lambda cfg, robot: AStarPlanner(cfg, robot)),
})

CONTROLLERS: Registry[Controller] = Registry("controller", {
    "dwa": Plugin(DwaConfig, lambda cfg, robot: DwaController(cfg, robot)),
})

RECOVERIES: Registry[Recovery] = Registry("recovery", {
    RecoveryAction.ROTATE.value: Plugin(RecoveryConfig, lambda cfg, _robot: Rotate(cfg)),
    RecoveryAction.BACK_UP.value: Plugin(RecoveryConfig, lambda cfg, _robot: BackUp(cfg)),
    RecoveryAction.WAIT.value: Plugin(RecoveryConfig, lambda cfg, _robot: Wait(cfg)),
})


def global_planner(config: GlobalPlannerConfig, robot: RobotModel) -> GlobalPlanner:
    return GLOBAL_PLANNERS.create(config.plugin, config, robot)


def controller(config: ControllerConfig, robot: RobotModel) -> Controller:
    return CONTROLLERS.create(config.plugin, config, robot)


def recoveries(config: RecoveryConfig, robot: RobotModel) -> dict[RecoveryAction, Recovery]:
    """A behaviour for every motion recovery in ``config.sequence``."""
    return {
        a: RECOVERIES.create(a.value, config, robot)
        for a in dict.fromkeys(config.sequence)
        if a is not RecoveryAction.REPLAN_WITH_SCAN
    }


def make_navigator(
    config: NavigatorConfig | None = None,
    planner: GlobalPlannerConfig | None = None,
    control: ControllerConfig | None = None,
    robot: RobotModel | None = None,
) -> Navigator:
    """A :class:`Navigator` with the plugins its configs name (defaults: OMPL, DWA)."""
    cfg = config or NavigatorConfig()
    rob = robot or RobotModel()
    return Navigator(
        cfg,
        planner=global_planner(planner or OmplPlannerConfig(), rob),
        controller=controller(control or DwaConfig(), rob),
        recoveries=recoveries(cfg.recovery, rob),
    )
