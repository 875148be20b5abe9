"""Calibrating the anomaly gate (§III-C) on the live mapper's own patrol maps.

The gate must pass the patrol maps a working robot makes and reject those of a patrol
during which the localiser was off. The patrol maps of a live run (``fremen-nav demo``
keeps them) are the normal cases. The failures are those maps as a localiser knocked by
``(d, θ)`` at the patrol's start would have made them: a pose error made at the start
pose ``P0`` and carried rigidly through the patrol moves every cell by
``P0 ⊕ E ⊕ P0⁻¹``, so the faulty map is the normal one under that rigid transform (the
live ``--inject-failure`` path builds such maps through the real mapper, and checks the
gate on them end to end).

Each map is scored against the model *as it stood before that patrol*: the grid is
rebuilt in process from the floor plan and the maps in their order, with the same cores
the map server runs (:class:`fremen.grid.FremenGrid`, :func:`fremen.anomaly.score_patrol_map`).
The threshold is chosen on the first half of the patrols (above every normal score there,
with a margin) and the ROC is reported on the second half only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from fremen.anomaly import AnomalyScoreConfig, score_patrol_map
from fremen.grid import FremenGrid
from nodes.harness import Figure

#: Pose faults of the ROC: (translation m, rotation deg), as the issue's 0.1-1.0 m, 2-20°.
FAULTS: tuple[tuple[float, float], ...] = (
    (0.1, 0.0), (0.2, 0.0), (0.3, 0.0), (0.5, 0.0), (1.0, 0.0),
    (0.0, 2.0), (0.0, 5.0), (0.0, 10.0), (0.0, 20.0), (0.5, 10.0),
)


@dataclass(frozen=True)
class PatrolMapRecord:
    """One live patrol map: its stamp (s), cells (H, W) int8, and the patrol's start
    pose (x_m, y_m, yaw_rad, map frame)."""

    t_s: float
    cells: npt.NDArray[np.int8]
    start_pose: tuple[float, float, float]


def knocked(cells: npt.NDArray[np.int8], resolution_m: float, origin: tuple[float, float],
            start_pose: tuple[float, float, float], d_m: float, theta_rad: float,
            heading_rad: float = 0.0) -> npt.NDArray[np.int8]:
    """The patrol map a localiser knocked by ``d_m`` along ``heading_rad`` (in the robot's
    frame at ``start_pose``) and ``theta_rad`` about it would have built: every cell moved
    by ``P0 ⊕ E ⊕ P0⁻¹`` (nearest cell; what moves in from outside is unknown)."""
    x0, y0, yaw0 = start_pose
    c0, s0 = math.cos(yaw0 + heading_rad), math.sin(yaw0 + heading_rad)
    tx, ty = x0 + d_m * c0, y0 + d_m * s0  # where P0 appears to be
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    # A world point q maps to tx,ty + R(θ)(q − P0). Output cell (r, col) takes its value
    # from input coordinates q = P0 + R(−θ)(p − (tx, ty)).
    h, w = cells.shape
    rr, cc = np.mgrid[0:h, 0:w]
    px = origin[0] + (cc + 0.5) * resolution_m - tx
    py = origin[1] + (rr + 0.5) * resolution_m - ty
    qx = x0 + c * px + s * py
    qy = y0 - s * px + c * py
    src_c = (qx - origin[0]) / resolution_m - 0.5
    src_r = (qy - origin[1]) / resolution_m - 0.5
    out = ndimage.map_coordinates(cells.astype(np.int16), [src_r, src_c], order=0, cval=-1)
    return np.asarray(out, dtype=np.int8)


@dataclass(frozen=True)
class GateRoc:
    threshold: float
    normal_scores: list[float]  # the held-out half
    calibration_scores: list[float]
    fault_scores: dict[tuple[float, float], list[float]]

    def rejected(self, fault: tuple[float, float]) -> float:
        scores = self.fault_scores[fault]
        return float(np.mean([s > self.threshold for s in scores])) if scores else math.nan

    def false_rejections(self) -> float:
        return float(np.mean([s > self.threshold for s in self.normal_scores])) \
            if self.normal_scores else math.nan


def gate_roc(
    seed: npt.NDArray[np.int8],
    seed_t_s: float,
    maps: Sequence[PatrolMapRecord],
    resolution_m: float,
    origin: tuple[float, float],
    periods_s: tuple[float, ...],
    config: AnomalyScoreConfig | None = None,
    faults: Sequence[tuple[float, float]] = FAULTS,
    margin: float = 1.5,
) -> GateRoc:
    """Scores of the live maps and of their knocked versions against the model before
    each; the threshold from the first half (``margin`` × its highest normal score), the
    rates on the second."""
    cfg = config or AnomalyScoreConfig()
    grid = FremenGrid(seed.shape, resolution_m, (origin[0], origin[1], 0.0), periods_s)
    grid.integrate(seed, seed_t_s)
    half = len(maps) // 2
    calib: list[float] = []
    normal: list[float] = []
    fault_scores: dict[tuple[float, float], list[float]] = {f: [] for f in faults}
    for k, rec in enumerate(maps):
        pred = grid.predict(rec.t_s).reshape(grid.shape)
        s = score_patrol_map(rec.cells, pred, cfg).score
        (calib if k < half else normal).append(s)
        if k >= half:
            for d, deg in faults:
                bad = knocked(rec.cells, resolution_m, origin, rec.start_pose, d,
                              math.radians(deg))
                fault_scores[(d, deg)].append(score_patrol_map(bad, pred, cfg).score)
        grid.integrate(rec.cells, rec.t_s)
    threshold = margin * max(calib) if calib else math.nan
    return GateRoc(threshold, normal, calib, fault_scores)


def roc_figures(roc: GateRoc, live_threshold: float) -> list[Figure]:
    """The gate's figures: normal maps passed and each fault's rejection rate, at the
    live gate's threshold (the one the map server runs with)."""
    at = GateRoc(live_threshold, roc.normal_scores, roc.calibration_scores, roc.fault_scores)
    figs = [
        Figure("gate: threshold calibrated on the first half", roc.threshold, "", "-"),
        Figure("gate: highest normal score, first half",
               max(roc.calibration_scores) if roc.calibration_scores else math.nan, "", "-"),
        Figure("gate: normal maps passed, held-out half",
               100.0 * (1.0 - at.false_rejections()), "%", ">= 95"),
    ]
    for d, deg in roc.fault_scores:
        big = d >= 0.3 or deg >= 5.0
        figs.append(Figure(f"gate: rejected, knocked {d:g} m {deg:g} deg",
                           100.0 * at.rejected((d, deg)), "%", ">= 100" if big else "-"))
    return figs
