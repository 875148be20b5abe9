"""Strict typed config (nodes/config.py)."""

from __future__ import annotations

import pytest

from nodes.map_server import MapServerConfig
from nodes.runtime.config import ConfigError, load_stack


def write(tmp_path, text):
    p = tmp_path / "stack.yaml"
    p.write_text(text)
    return p


def test_a_full_config_loads_into_typed_frozen_dataclasses(tmp_path):
    p = write(tmp_path, """
namespace: r1
zenoh: {router_listen: [tcp/127.0.0.1:7500], connect_timeout_s: 5}
nodes:
  map_server:
    grid_path: g.fremen
    order: 3
    gate: {max_score: 0.2, promote_after: 2}
    enabled: true
""")
    stack = load_stack(p)
    assert stack.namespace == "r1" and stack.zenoh.connect_timeout_s == 5.0
    cfg = stack.node_config("map_server", MapServerConfig)
    assert cfg.order == 3 and cfg.gate.max_score == 0.2 and cfg.gate.promote_after == 2
    assert stack.node_entry("map_server").enabled
    with pytest.raises(AttributeError):
        cfg.order = 4  # type: ignore[misc]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("namespce: r1\n", "unknown key 'namespce'"),
        ("zenoh: {routr_listen: []}\n", "unknown key 'zenoh.routr_listen'"),
        ("nodes: {map_server: {grid_path: g, max_speed: 1}}\n", "unknown key 'nodes.map_server.max_speed'"),
        ("nodes: {map_server: {grid_path: g, gate: {max_scor: 1}}}\n", "unknown key 'nodes.map_server.gate.max_scor'"),
        ("nodes: {map_server: {grid_path: g, order: two}}\n", "nodes.map_server.order must be an integer"),
        ("nodes: {map_server: {grid_path: g, gate: {max_score: 3}}}\n", "max_score must be in"),
        ("nodes: {map_server: {order: 2}}\n", "missing required key 'nodes.map_server.grid_path'"),
        ("use_sim_time: 1\n", "use_sim_time must be true or false"),
        ("namespace: 'a/*'\n", "not a valid Zenoh key prefix"),
        ("- a list\n", "top level must be a mapping"),
        ("a: [\n", "invalid YAML"),
    ],
)
def test_bad_configs_name_the_key_and_the_file(tmp_path, text, message):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        stack = load_stack(p)
        stack.node_config("map_server", MapServerConfig)
    assert message in str(exc.value)
    assert str(p) in str(exc.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_stack(tmp_path / "nope.yaml")


def test_shipped_configs_are_valid():
    from pathlib import Path

    from nodes.runtime.registry import NODES, validate_node_config

    root = Path(__file__).resolve().parents[3] / "configs"
    stacks = [p for p in root.rglob("*.yaml") if "nodes:" in p.read_text()]
    assert stacks
    for path in stacks:
        stack = load_stack(path)
        for name in stack.nodes:
            if name in NODES and not stack.node_entry(name).command:
                validate_node_config(stack, name)


def test_enums_are_read_by_value_and_bad_values_named(tmp_path):
    from nodes.planner import PlannerNodeConfig
    from planner.costmap import UnknownPolicy
    from planner.global_planner import PlannerType
    from planner.recovery import RecoveryAction

    p = write(tmp_path, """
nodes:
  planner:
    costmap: {unknown_policy: free}
    global_planner: {planner: bitstar}
    recovery: {sequence: [rotate, wait]}
""")
    cfg = load_stack(p).node_config("planner", PlannerNodeConfig)
    assert cfg.costmap.unknown_policy is UnknownPolicy.FREE
    assert cfg.global_planner.planner is PlannerType.BIT_STAR
    assert cfg.recovery.sequence == (RecoveryAction.ROTATE, RecoveryAction.WAIT)
    p = write(tmp_path, "nodes: {planner: {global_planner: {planner: astar}}}\n")
    with pytest.raises(ConfigError, match="nodes.planner.global_planner.planner must be one of"):
        load_stack(p).node_config("planner", PlannerNodeConfig)


def test_a_node_section_picks_an_implementation_or_a_command_not_both(tmp_path):
    from nodes.runtime import registry

    p = write(tmp_path, "nodes: {localiser: {implementation: ground_truth, command: [x]}}\n")
    with pytest.raises(ConfigError, match="either implementation or command") as exc:
        load_stack(p).node_entry("localiser")
    assert str(p) in str(exc.value)
    p = write(tmp_path, "use_sim_time: true\n"
                        "nodes: {localiser: {implementation: ground_truth, std_xy_m: 0.02}}\n")
    stack = load_stack(p)
    assert registry.resolve(stack, "localiser").module == "nodes.gt_localiser"
    assert registry.validate_node_config(stack, "localiser").std_xy_m == 0.02
    # The section is the chosen implementation's: the MCL's keys are unknown to it.
    p = write(tmp_path, "use_sim_time: true\n"
                        "nodes: {localiser: {implementation: ground_truth, seed: 1}}\n")
    with pytest.raises(ConfigError, match="unknown key 'nodes.localiser.seed'"):
        registry.validate_node_config(load_stack(p), "localiser")
