"""Localisation against ground truth: the error of stamped poses.

Used wherever a localiser's output is scored against a simulator's or a dataset's ground
truth (the demo's observer, ``fremen-nav drift``). Times in s, positions in m, both
series in the map frame.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["pose_errors"]

FloatArray = npt.NDArray[np.float64]


def pose_errors(pose_t: FloatArray, pose_xy: FloatArray, gt_t: FloatArray,
                gt_xy: FloatArray, max_gap_s: float = 0.5) -> FloatArray:
    """Position errors (m) of poses against the ground truth at their stamps.

    The ground truth is interpolated linearly between its samples; a pose outside the
    ground truth's span, or between two samples more than ``max_gap_s`` apart (a warp, a
    stalled sim), is skipped. Times in s, positions (x, y) in m, map frame.
    """
    pose_t = np.asarray(pose_t, dtype=float)
    gt_t = np.asarray(gt_t, dtype=float)
    if pose_t.size == 0 or gt_t.size < 2:
        return np.zeros(0)
    i = np.searchsorted(gt_t, pose_t)
    ok = (i > 0) & (i < gt_t.size)
    i = np.clip(i, 1, gt_t.size - 1)
    t0, t1 = gt_t[i - 1], gt_t[i]
    ok &= (t1 - t0) <= max_gap_s
    f = np.where(t1 > t0, (pose_t - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0)
    gx = gt_xy[i - 1, 0] + f * (gt_xy[i, 0] - gt_xy[i - 1, 0])
    gy = gt_xy[i - 1, 1] + f * (gt_xy[i, 1] - gt_xy[i - 1, 1])
    err = np.hypot(np.asarray(pose_xy)[:, 0] - gx, np.asarray(pose_xy)[:, 1] - gy)
    return np.asarray(err[ok], dtype=float)
