"""The planner's model of the robot: from a description, and validated."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from planner.robot import RobotModel


def test_of_a_description() -> None:
    fp = SimpleNamespace(radius_m=0.3, length_m=0.6, width_m=0.5)
    lim = SimpleNamespace(max_speed_mps=0.4, max_yaw_rate_radps=0.8, max_accel_mps2=0.3,
                          max_decel_mps2=0.6, max_yaw_accel_radps2=1.2)
    assert RobotModel.of(fp, lim) == RobotModel(0.3, 0.6, 0.5, 0.4, 0.8, 0.3, 0.6, 1.2)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_sizes_and_limits_must_be_positive(bad: float) -> None:
    with pytest.raises(ValueError, match="radius_m"):
        RobotModel(radius_m=bad)
    with pytest.raises(ValueError, match="max_decel_mps2"):
        RobotModel(max_decel_mps2=bad)
