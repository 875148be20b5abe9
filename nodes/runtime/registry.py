"""The built-in nodes: name → module and config class.

The CLI (``fremen-nav node NAME``) and the launcher (``fremen-nav up``) both look nodes
up here, so neither imports the other. Each module has ``run(stack, name)``; importing
it is deferred until the node runs, because a node's module pulls in its cores (OMPL for
the planner) and a launcher should not pay for all of them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nodes.runtime.config import StackConfig


@dataclass(frozen=True)
class NodeSpec:
    """A built-in node: its module (with ``run(stack, name)``) and its config class."""

    module: str
    config_class: str | None

    def run_function(self) -> Callable[[StackConfig, str], None]:
        run: Callable[[StackConfig, str], None] = importlib.import_module(self.module).run
        return run


NODES: dict[str, NodeSpec] = {
    "map_server": NodeSpec("nodes.map_server", "MapServerConfig"),
    "sim": NodeSpec("nodes.sim", "SimNodeConfig"),
    "driver": NodeSpec("nodes.driver", "DriverConfig"),
    "localiser": NodeSpec("nodes.localiser", "LocaliserNodeConfig"),
    "mapper": NodeSpec("nodes.mapper", "MapperNodeConfig"),
    "planner": NodeSpec("nodes.planner", "PlannerNodeConfig"),
    "patrol": NodeSpec("nodes.patrol", "PatrolNodeConfig"),
    "recorder": NodeSpec("nodes.recorder", "RecorderNodeConfig"),
}


def spec(name: str) -> NodeSpec:
    try:
        return NODES[name]
    except KeyError:
        raise ValueError(f"no built-in node {name!r} (built-in: {', '.join(sorted(NODES))})") from None


def validate_node_config(stack: StackConfig, name: str) -> Any:
    """The typed config of built-in node ``name``; raises ConfigError on a bad section."""
    s = spec(name)
    if s.config_class is None:
        return None
    cls = getattr(importlib.import_module(s.module), s.config_class)
    return stack.node_config(name, cls)
