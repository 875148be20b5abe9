"""The anomaly score of §III-C: does a patrol map line up with the map predicted for its time?

The paper rejects a patrol map that departs too far from the prediction, because such a
map is most likely the product of a localisation failure during mapping. A cell-by-cell
comparison cannot tell a misregistered map from a noisy one: a wall one cell (5 cm) off
disagrees on every wall cell, exactly as a wall one metre off does. So the score here
compares *structure with a tolerance in distance*, like a chamfer match:

* ``unexplained``: the share of the patrol map's occupied cells that lie farther than
  ``tolerance_cells`` from every cell the model considers *possibly* occupied
  (p ≥ ``possible_probability``). A door the model has seen closed now and then, or a
  cupboard it has seen open, explains what the patrol map shows; a wall where the model
  has never seen anything does not.
* ``missing``: the share of the cells the model is *sure* are occupied
  (p ≥ ``sure_probability``) and the patrol map observed (known, not −1), that lie
  farther than ``tolerance_cells`` from every occupied cell of the patrol map: walls the
  model is certain of and the robot looked at, but did not see where they should be.

A misregistered map moves every wall that is not parallel to the error, so both shares
grow with the error; doors, cupboards, chairs and people that the model has learnt to
expect add little. But along a corridor a shift moves only the few cells at door frames
and wall ends, and the shares hardly notice. So the score has a third part:

* ``registration``: the patrol map's structure is matched against the model's
  structure over shifts of up to ``register_within_m`` (a chamfer match on the
  distance transform, capped at ``register_cap_m``). When the best shift is more than
  ``register_tolerance_m`` from none, the part is the share of the chamfer cost that
  shift removes, over the points that shift brings within ``tolerance_cells`` of the
  model's structure (new furniture, explained by no shift, would otherwise dilute it):
  a map 0.3 m off along a corridor is matched far better 0.3 m back, however few cells
  say so. The match is against what the model deems *possibly*
  occupied (p ≥ ``possible_probability``), as ``unexplained`` is: in the evening a
  corridor's doors are shut where the model has them open on most patrols, and against
  the likely structure alone each shut leaf would cost the same at every shift and hide
  the few cells (the corridor's end) that a shift does move.

The score is the largest of the three, in [0, 1]. A map one cell off scores as a
perfectly registered one. Distances use the localiser's exact capped distance transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fremen.localisation.likelihood import capped_squared_distance


@dataclass(frozen=True)
class AnomalyScoreConfig:
    """How a patrol map is scored against a prediction.

    Attributes:
        tolerance_cells: structure within this many cells of the other map's structure
            agrees (2 cells = 10 cm at 5 cm resolution: scan noise, the mapper's
            discretisation and sub-cell registration error are all below it).
        occupied_value: patrol-map cells at or above this (0..100) are occupied.
        possible_probability: the model deems a cell possibly occupied at or above it.
        sure_probability: the model is sure a cell is occupied at or above it.
        min_structure_cells: with fewer occupied cells on a side, that side's share is
            not computed (too little evidence either way).
        register_within_m, register_step_m: the shifts the registration tries (each axis,
            m); 0 turns it off.
        register_tolerance_m: a best shift this small is no misregistration.
        register_cap_m: chamfer distances are capped here (a change is not an offset).
        register_points: the patrol map's occupied cells used, evenly thinned to this.
    """

    tolerance_cells: float = 2.0
    occupied_value: int = 50
    possible_probability: float = 0.2
    sure_probability: float = 0.8
    min_structure_cells: int = 20
    register_within_m: float = 1.0
    register_step_m: float = 0.05
    register_tolerance_m: float = 0.15
    register_cap_m: float = 0.3
    register_points: int = 3000

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tolerance_cells) and self.tolerance_cells >= 0):
            raise ValueError("tolerance_cells must be >= 0")
        if not 0 < self.occupied_value <= 100:
            raise ValueError("occupied_value must be within 1..100")
        if not 0 < self.possible_probability <= self.sure_probability <= 1:
            raise ValueError("need 0 < possible_probability <= sure_probability <= 1")
        if self.min_structure_cells < 1:
            raise ValueError("min_structure_cells must be >= 1")
        if self.register_within_m < 0 or not self.register_step_m > 0 or \
                self.register_tolerance_m < 0 or not self.register_cap_m > 0 or \
                self.register_points < 1:
            raise ValueError("registration settings must be >= 0 (steps, cap, points > 0)")


@dataclass(frozen=True)
class AnomalyScore:
    """A patrol map's score against a prediction, with its two parts.

    Attributes:
        score: max(unexplained, missing, registration), in [0, 1]; 1.0 when nothing can
            be compared.
        unexplained: share of the patrol map's occupied cells the model does not explain.
        missing: share of the model's sure, observed structure the patrol map lacks.
        observed_structure: occupied cells in the patrol map.
        model_structure: sure-occupied model cells the patrol map observed.
        registration: share of the chamfer cost the best shift removes, when that shift
            is beyond the tolerance (else 0).
        offset_m: the best shift (dx, dy) in the map frame, m.
    """

    score: float
    unexplained: float
    missing: float
    observed_structure: int
    model_structure: int
    registration: float = 0.0
    offset_m: tuple[float, float] = (0.0, 0.0)


def _far(targets: npt.NDArray[np.bool_], sources: npt.NDArray[np.bool_], tol: float) -> npt.NDArray[np.bool_]:
    """For each True cell of ``sources``, whether no True cell of ``targets`` lies within
    ``tol`` cells (Euclidean)."""
    k = int(math.floor(tol)) + 1
    d2 = capped_squared_distance(targets, k)
    return d2[sources] > tol * tol


def score_patrol_map(
    observed: npt.ArrayLike,
    predicted: npt.ArrayLike,
    config: AnomalyScoreConfig | None = None,
) -> AnomalyScore:
    """Score a patrol map against the prediction for its time (§III-C).

    Args:
        observed: (H, W) patrol map, int −1 unknown or 0..100.
        predicted: (H, W) predicted probabilities in [0, 1], NaN unknown.
        config: tolerances and thresholds.

    Returns:
        The score and its parts; see the module docstring.
    """
    cfg = config or AnomalyScoreConfig()
    obs = np.asarray(observed)
    pred = np.asarray(predicted, dtype=np.float64)
    if obs.ndim != 2 or obs.shape != pred.shape:
        raise ValueError(f"maps must be 2-D of one shape, got {obs.shape} and {pred.shape}")
    known_pred = np.isfinite(pred)
    occ = (obs >= cfg.occupied_value) & known_pred
    possible = known_pred & (pred >= cfg.possible_probability)
    sure = known_pred & (pred >= cfg.sure_probability) & (obs >= 0)
    n_occ, n_sure = int(occ.sum()), int(sure.sum())
    if n_occ < cfg.min_structure_cells and n_sure < cfg.min_structure_cells:
        compared = bool(((obs >= 0) & known_pred).any())
        return AnomalyScore(0.0 if compared else 1.0, 0.0, 0.0, n_occ, n_sure)
    unexplained = (
        float(_far(possible, occ, cfg.tolerance_cells).mean())
        if n_occ >= cfg.min_structure_cells else 0.0
    )
    # A wall the model is sure of is present when the patrol map has structure near it.
    missing = (
        float(_far(obs >= cfg.occupied_value, sure, cfg.tolerance_cells).mean())
        if n_sure >= cfg.min_structure_cells else 0.0
    )
    registration, offset = _registration(occ, known_pred & (pred >= cfg.possible_probability), cfg)
    return AnomalyScore(max(unexplained, missing, registration), unexplained, missing, n_occ,
                        n_sure, registration, offset)


def _registration(
    occ: npt.NDArray[np.bool_], structure: npt.NDArray[np.bool_], cfg: AnomalyScoreConfig,
    resolution_m: float = 0.05,
) -> tuple[float, tuple[float, float]]:
    """The best shift of ``occ`` onto ``structure`` (cells) and the share of the chamfer
    cost it removes, 0 when within the tolerance. Shifts in cells; the resolution only
    converts the config's metres (the grid's own: the map server's are 5 cm)."""
    if cfg.register_within_m <= 0 or not occ.any() or not structure.any():
        return 0.0, (0.0, 0.0)
    step = max(1, int(round(cfg.register_step_m / resolution_m)))
    k = int(cfg.register_within_m / resolution_m) // step
    cap = max(1, int(math.ceil(cfg.register_cap_m / resolution_m)))
    d = np.sqrt(capped_squared_distance(structure, cap).astype(np.float64))
    pts = np.argwhere(occ)
    if pts.shape[0] > cfg.register_points:
        pts = pts[:: int(math.ceil(pts.shape[0] / cfg.register_points))]
    # Pad by the largest shift at the cap: what is moved off the map matches nothing.
    pad = int(k * step)
    d = np.pad(d, pad, constant_values=float(cap))
    offs = np.arange(-k, k + 1) * step
    cols = pts[:, 1][None, :] + pad + offs[:, None]  # (S, N)
    cost = np.empty((offs.size, offs.size))
    for i, dr in enumerate(offs):
        rows = pts[:, 0] + pad + dr
        cost[i] = d[rows[None, :], cols].mean(axis=1)
    bi, bj = (int(v) for v in np.unravel_index(int(np.argmin(cost)), cost.shape))
    dy, dx = float(offs[bi] * resolution_m), float(offs[bj] * resolution_m)
    if math.hypot(dx, dy) <= cfg.register_tolerance_m + 1e-9:
        return 0.0, (dx, dy)
    # The share is taken over the points the best shift explains (within the structure
    # tolerance): structure the model has never held (furniture moved in) is far from
    # the model's at every shift, and counted in would dilute a misregistration of the
    # rest.
    at_best = d[pts[:, 0] + pad + offs[bi], pts[:, 1] + pad + offs[bj]]
    at_zero = d[pts[:, 0] + pad, pts[:, 1] + pad]
    inliers = at_best <= cfg.tolerance_cells
    if np.count_nonzero(inliers) < cfg.min_structure_cells:
        return 0.0, (dx, dy)
    c0 = float(at_zero[inliers].mean())
    if c0 <= 0:
        return 0.0, (dx, dy)
    return float((c0 - at_best[inliers].mean()) / c0), (dx, dy)
