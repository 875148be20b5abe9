"""Monte Carlo localisation: pure numpy/scipy cores (no middleware, no clock, no global RNG).

* :mod:`fremen.localisation.common`: map geometry, laser scans, 2-D pose algebra.
* :mod:`fremen.localisation.likelihood`: the likelihood field (capped exact EDT), ray casting.
* :mod:`fremen.localisation.motion`: the odometry motion model.
* :mod:`fremen.localisation.sensor`: the laser models behind the :class:`SensorModel` seam.
* :mod:`fremen.localisation.mcl`: the filter.
* :mod:`fremen.localisation.stamped`: buffers pairing a scan with the odometry at its stamp.
* :mod:`fremen.localisation.localiser`: the localiser's event logic around the filter.
"""

from fremen.localisation.common import LaserScan, MapGeometry, Pose2, compose, relative, wrap_angle
from fremen.localisation.likelihood import (
    LikelihoodField,
    LikelihoodFieldConfig,
    build_likelihood_field,
    capped_squared_distance,
    raycast,
)
from fremen.localisation.localiser import Localiser, LocaliserConfig
from fremen.localisation.mcl import (
    MclConfig,
    MonteCarloLocaliser,
    PoseEstimate,
    covariance_from_ros,
    ros_pose_covariance,
)
from fremen.localisation.motion import OdometryMotionConfig, sample_motion_model_odometry
from fremen.localisation.sensor import (
    SensorModel,
    SensorModelConfig,
    make_sensor_model,
    register_sensor_model,
    sensor_model_names,
)

__all__ = [
    "LaserScan",
    "LikelihoodField",
    "LikelihoodFieldConfig",
    "Localiser",
    "LocaliserConfig",
    "MapGeometry",
    "MclConfig",
    "MonteCarloLocaliser",
    "OdometryMotionConfig",
    "Pose2",
    "PoseEstimate",
    "SensorModel",
    "SensorModelConfig",
    "build_likelihood_field",
    "capped_squared_distance",
    "compose",
    "covariance_from_ros",
    "raycast",
    "make_sensor_model",
    "register_sensor_model",
    "relative",
    "ros_pose_covariance",
    "sample_motion_model_odometry",
    "sensor_model_names",
    "wrap_angle",
]
