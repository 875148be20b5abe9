"""The robot description: the shipped file parses, its odometry error reaches the
localiser's motion model, and unknown keys are errors naming the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from fremen.localisation.localiser import default_mcl
from fremen.localisation.motion import OdometryMotionConfig
from nodes.localiser import LocaliserNodeConfig, with_robot_odometry
from nodes.runtime.config import ConfigError
from nodes.runtime.robot import DEFAULT_ROBOT_PATH, RobotDescription, load_robot


def test_the_shipped_robot_gives_its_odometry_error_to_the_localiser() -> None:
    robot = load_robot()
    assert robot.source == str(DEFAULT_ROBOT_PATH)
    assert robot.odometry == OdometryMotionConfig(0.05, 0.05, 0.001, 0.05)
    cfg = with_robot_odometry(LocaliserNodeConfig(), robot)
    assert cfg.mcl.motion == robot.odometry
    assert cfg.mcl.sensor == default_mcl().sensor  # only the motion model changes


def test_a_robot_without_odometry_keeps_the_filter_prior() -> None:
    cfg = LocaliserNodeConfig()
    assert with_robot_odometry(cfg, RobotDescription()) is cfg


def test_an_unknown_odometry_key_names_the_key_and_the_file(tmp_path: Path) -> None:
    p = tmp_path / "robot.yaml"
    p.write_text(DEFAULT_ROBOT_PATH.read_text().replace("alpha3:", "alpha_3:"))
    with pytest.raises(ConfigError, match=r"robot\.yaml.*alpha_3"):
        load_robot(p)
