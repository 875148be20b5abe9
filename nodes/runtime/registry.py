"""The built-in nodes: for each role (:mod:`nodes.runtime.roles`), its implementations,
each a module and a config class.

A stack config names a node by its role (the section ``nodes.localiser``) and may pick
one of the role's implementations with the launcher's ``implementation`` key; the first
implementation listed is the default::

    nodes:
      localiser:
        implementation: ground_truth   # default: mcl
        pose_period_s: 0.1

The CLI (``fremen-nav node NAME``) and the launcher (``fremen-nav up``) both look nodes
up here, so neither imports the other. Each module has ``run(stack, name)``; importing
it is deferred until the node runs, because a node's module pulls in its cores (OMPL for
the planner) and a launcher should not pay for all of them.

To add an implementation of a role: write its module with ``run(stack, name)`` and a
frozen config dataclass, add a :class:`NodeSpec` to the role's entry in
:data:`IMPLEMENTATIONS`, and add it to the contract tests' cases.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nodes.runtime.config import ConfigError, StackConfig


@dataclass(frozen=True)
class NodeSpec:
    """A built-in implementation of a role: its module (with ``run(stack, name)``) and its
    config class.

    Attributes:
        simulation_only: it reads what only the simulator knows (``{ns}/ground_truth``).
    """

    module: str
    config_class: str | None
    simulation_only: bool = False

    def run_function(self) -> Callable[[StackConfig, str], None]:
        run: Callable[[StackConfig, str], None] = importlib.import_module(self.module).run
        return run

    def config_type(self) -> type | None:
        if self.config_class is None:
            return None
        cls: type = getattr(importlib.import_module(self.module), self.config_class)
        return cls


#: role → implementation name → spec; the first implementation is the role's default.
IMPLEMENTATIONS: dict[str, dict[str, NodeSpec]] = {
    "map_server": {"fremen": NodeSpec("nodes.map_server", "MapServerConfig")},
    "sim": {"office": NodeSpec("nodes.sim", "SimNodeConfig")},
    "driver": {"scitos": NodeSpec("nodes.driver", "DriverConfig")},
    "localiser": {
        "mcl": NodeSpec("nodes.localiser", "LocaliserNodeConfig"),
        "ground_truth": NodeSpec("nodes.gt_localiser", "GroundTruthLocaliserConfig",
                                 simulation_only=True),
    },
    "mapper": {"occupancy": NodeSpec("nodes.mapper", "MapperNodeConfig")},
    "planner": {"navigator": NodeSpec("nodes.planner", "PlannerNodeConfig")},
    "patrol": {"routine": NodeSpec("nodes.patrol", "PatrolNodeConfig")},
    "recorder": {"rerun": NodeSpec("nodes.recorder", "RecorderNodeConfig")},
}

#: The default implementation of each role, by the role's (the node's) name.
NODES: dict[str, NodeSpec] = {role: next(iter(impls.values()))
                              for role, impls in IMPLEMENTATIONS.items()}


def default_implementation(role: str) -> str:
    return next(iter(_implementations(role)))


def implementation_of(module: str) -> str | None:
    """The implementation name whose node lives in ``module``, e.g. ``ground_truth`` for
    ``nodes.gt_localiser`` (None: not a built-in node)."""
    for impls in IMPLEMENTATIONS.values():
        for name, s in impls.items():
            if s.module == module:
                return name
    return None


def _implementations(role: str) -> dict[str, NodeSpec]:
    try:
        return IMPLEMENTATIONS[role]
    except KeyError:
        raise ValueError(f"no built-in node {role!r} "
                         f"(built-in: {', '.join(sorted(IMPLEMENTATIONS))})") from None


def spec(name: str, implementation: str | None = None) -> NodeSpec:
    """The spec of role ``name``'s ``implementation`` (None: the default); raises
    ValueError naming the choices."""
    impls = _implementations(name)
    if implementation is None:
        return next(iter(impls.values()))
    try:
        return impls[implementation]
    except KeyError:
        raise ValueError(f"node {name!r} has no implementation {implementation!r} "
                         f"(implementations: {', '.join(impls)})") from None


def resolve(stack: StackConfig, name: str) -> NodeSpec:
    """The built-in implementation that node section ``name`` selects; ConfigError naming
    the file on an unknown node or implementation."""
    entry = stack.node_entry(name)
    try:
        return spec(name, entry.implementation)
    except ValueError as exc:
        raise ConfigError(f"{stack.source}: nodes.{name}: {exc}") from None


def validate_node_config(stack: StackConfig, name: str) -> Any:
    """The typed config of built-in node ``name`` for the implementation its section
    selects; raises ConfigError on a bad section, or on an implementation for simulation
    only in a stack without ``use_sim_time`` (a robot has no ground truth to read)."""
    s = resolve(stack, name)
    if s.simulation_only and not stack.use_sim_time:
        raise ConfigError(f"{stack.source}: nodes.{name}: implementation "
                          f"{stack.node_entry(name).implementation!r} runs only in simulation "
                          "(use_sim_time: true)")
    cls = s.config_type()
    if cls is None:
        return None
    return stack.node_config(name, cls)
