"""The shipped stack configs parse with the strict loader, with every enabled node's
section valid for the implementation it selects and the robot description they name."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from nodes.runtime import registry
from nodes.runtime.config import ConfigError, load_stack
from nodes.runtime.robot import load_robot
from tests.helpers import REPO

CONFIGS = sorted(p for p in (REPO / "configs").rglob("*.yaml")
                 if "nodes" in (yaml.safe_load(p.read_text()) or {}))


def test_the_deployment_configs_are_shipped() -> None:
    names = {p.relative_to(REPO / "configs").as_posix() for p in CONFIGS}
    assert {"robot_scitos.yaml", "server_scitos.yaml", "sim_office.yaml",
            "examples/sim_odom_localiser.yaml"} <= names


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.relative_to(REPO / "configs").as_posix())
def test_stack_config_parses_strictly(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # configs name their files relative to the repo
    stack = load_stack(path)
    robot = load_robot(stack.robot)
    for name in stack.nodes:
        entry = stack.node_entry(name)
        if entry.enabled and not entry.command:
            registry.validate_node_config(stack, name)
    assert robot.footprint.radius_m > 0


def test_the_robot_config_drives_the_real_hardware(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)
    from nodes.driver import DriverConfig

    stack = load_stack(REPO / "configs" / "robot_scitos.yaml")
    assert not stack.use_sim_time and stack.zenoh.router_connect
    drv = stack.node_config("driver", DriverConfig)
    assert drv.can.interface == "socketcan" and drv.laser.kind in ("scip", "s300")
    assert registry.resolve(stack, "localiser").simulation_only is False
    assert not {"sim"} & set(stack.nodes)


def test_a_wrong_key_in_a_shipped_config_names_key_and_file(tmp_path: Path) -> None:
    doc = yaml.safe_load((REPO / "configs" / "robot_scitos.yaml").read_text())
    doc["nodes"]["driver"]["can"]["bitrat"] = 500000
    bad = tmp_path / "robot.yaml"
    bad.write_text(yaml.safe_dump(doc))
    stack = load_stack(bad)
    with pytest.raises(ConfigError, match=r"robot.yaml.*bitrat"):
        registry.validate_node_config(stack, "driver")
    doc["nodes"]["localiser"]["implementation"] = "slam"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"robot.yaml: nodes.localiser: .*'slam'.*mcl"):
        registry.resolve(load_stack(bad), "localiser")


def test_a_simulation_only_implementation_is_refused_on_a_robot(tmp_path: Path) -> None:
    doc = {"namespace": "r", "use_sim_time": False,
           "nodes": {"localiser": {"implementation": "ground_truth"}}}
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"robot.yaml: nodes.localiser: .*'ground_truth' runs "
                                          r"only in simulation"):
        registry.validate_node_config(load_stack(path), "localiser")
    doc["use_sim_time"] = True
    path.write_text(yaml.safe_dump(doc))
    assert registry.validate_node_config(load_stack(path), "localiser").pose_period_s > 0


def test_the_example_node_uses_no_project_code() -> None:
    """examples/ speak the contract with zenoh and rosbags alone (numpy: rosbags' arrays)."""
    import ast
    import sys

    allowed = {"zenoh", "rosbags", "numpy"} | set(sys.stdlib_module_names)
    examples = sorted((REPO / "examples").glob("*.py"))
    assert examples
    for path in examples:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] in allowed, f"{path.name} imports {name}"
