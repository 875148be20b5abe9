"""Poses scored against a ground truth at their stamps."""

from __future__ import annotations

import numpy as np

from fremen.localisation.evaluation import pose_errors


def corridor(seconds: float = 60.0, hz: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, seconds, 1.0 / hz)
    return t, np.stack([0.5 * t, np.full(t.size, 9.75)], axis=1)


def test_the_truth_is_interpolated_at_each_pose_stamp() -> None:
    gt_t, gt_xy = corridor()
    pose_t = gt_t[::5] + 0.05  # between the truth's samples
    pose_xy = gt_xy[::5] + (0.0, 0.1)
    err = pose_errors(pose_t, pose_xy, gt_t, gt_xy)
    assert err.size == pose_t.size
    assert np.allclose(err, np.hypot(0.1, 0.5 * 0.05))


def test_poses_outside_the_truth_or_in_a_gap_of_it_are_skipped() -> None:
    gt_t, gt_xy = corridor()
    gt_t = np.where(gt_t > 30.0, gt_t + 100.0, gt_t)  # no truth for 100 s
    pose_t = np.array([-1.0, 10.0, 80.0, 150.0, 500.0])
    pose_xy = np.zeros((5, 2))
    err = pose_errors(pose_t, pose_xy, gt_t, gt_xy)
    assert err.tolist() == [float(np.hypot(5.0, 9.75)), float(np.hypot(0.5 * (150.0 - 100.0), 9.75))]
