"""The ground-truth localiser: the localiser role in simulation, without localisation error.

``implementation: ground_truth`` in the ``nodes.localiser`` section selects it. It reads
the simulator's ``{ns}/ground_truth`` (PoseStamped, base_link in the map frame) and
publishes it as the localiser does: ``{ns}/pose`` (PoseWithCovarianceStamped, the
ground truth's stamp, a small fixed covariance) and ``{ns}/particles`` (a PoseArray of
the one pose). It declares the localiser's liveliness token, so the planner, the mapper
and the patrol run on it unchanged: planning and control can be tested apart from
localisation, and a localiser's error can be told from the planner's.

The ground truth exists only in simulation; on a robot this node publishes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fremen.localisation.mcl import ros_pose_covariance
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.inputs import MAP_FRAMES, pose_of
from nodes.runtime.node import Node


@dataclass(frozen=True)
class GroundTruthLocaliserConfig:
    """Settings of the ground-truth localiser (``nodes.localiser`` with
    ``implementation: ground_truth``).

    Attributes:
        pose_period_s: publish the pose at most this often, s of the ground truth's
            stamps (0: every sample; the simulator sends one per tick).
        particles_period_s: publish the one-pose particle set at most this often (< 0:
            never).
        std_xy_m, std_yaw_rad: the standard deviations the published covariance states
            (the pose is exact; a consumer that divides by the covariance needs it > 0).
    """

    pose_period_s: float = 0.1
    particles_period_s: float = 1.0
    std_xy_m: float = 0.01
    std_yaw_rad: float = 0.005

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pose_period_s) and self.pose_period_s >= 0):
            raise ValueError("pose_period_s must be finite and >= 0")
        if not (self.std_xy_m > 0 and self.std_yaw_rad > 0):
            raise ValueError("std_xy_m and std_yaw_rad must be positive")


def _due(last_t: float | None, period_s: float, t_s: float) -> bool:
    """An output limited to one per ``period_s`` (< 0: never) is due at ``t_s``; a stamp
    before the last one (the sim restarted) is due at once."""
    if period_s < 0:
        return False
    return last_t is None or t_s - last_t >= period_s or t_s < last_t


class GroundTruthLocaliserNode(Node):
    def __init__(self, stack: StackConfig, cfg: GroundTruthLocaliserConfig,
                 name: str = "localiser") -> None:
        super().__init__(name, stack)
        self.cfg = cfg
        cov = np.diag([cfg.std_xy_m ** 2, cfg.std_xy_m ** 2, cfg.std_yaw_rad ** 2])
        self._cov36 = ros_pose_covariance(cov).ravel()
        self._last_pose_t: float | None = None
        self._last_particles_t: float | None = None
        self.pose_pub = self.publisher(keys.POSE)
        self.particles_pub = self.publisher(keys.PARTICLES)
        self.subscribe(keys.GROUND_TRUTH, self.on_ground_truth)

    def on_ground_truth(self, msg: Any) -> None:
        p = pose_of(msg.pose)
        if msg.header.frame_id not in MAP_FRAMES or not np.isfinite(p).all():
            self.drops.drop("bad_ground_truth", f"frame {msg.header.frame_id!r}, pose {p}")
            return
        t = messages.stamp_to_s(msg.header.stamp)
        m = messages
        pose = m.pose(float(p[0]), float(p[1]), float(p[2]))
        if _due(self._last_pose_t, self.cfg.pose_period_s, t):
            self._last_pose_t = t
            pwc = m.msg_class("geometry_msgs/msg/PoseWithCovariance")(
                pose=pose, covariance=self._cov36)
            self.pose_pub.put(m.msg_class(keys.POSE.msgtype)(header=m.header(t, "map"),
                                                             pose=pwc))
        if _due(self._last_particles_t, self.cfg.particles_period_s, t):
            self._last_particles_t = t
            self.particles_pub.put(m.msg_class(keys.PARTICLES.msgtype)(
                header=m.header(t, "map"), poses=[pose]))


def run(stack: StackConfig, name: str = "localiser") -> None:
    cfg = stack.node_config(name, GroundTruthLocaliserConfig)
    GroundTruthLocaliserNode(stack, cfg, name).spin()
