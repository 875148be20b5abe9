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

The score is the larger of the two, in [0, 1]. A misregistered map moves every wall that
is not parallel to the error, so both shares grow with the error until the tolerance is
exceeded everywhere; a map one cell off scores as a perfectly registered one; doors,
cupboards, chairs and people that the model has learnt to expect add little. Distances
use the localiser's exact capped distance transform.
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
    """

    tolerance_cells: float = 2.0
    occupied_value: int = 50
    possible_probability: float = 0.2
    sure_probability: float = 0.8
    min_structure_cells: int = 20

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tolerance_cells) and self.tolerance_cells >= 0):
            raise ValueError("tolerance_cells must be >= 0")
        if not 0 < self.occupied_value <= 100:
            raise ValueError("occupied_value must be within 1..100")
        if not 0 < self.possible_probability <= self.sure_probability <= 1:
            raise ValueError("need 0 < possible_probability <= sure_probability <= 1")
        if self.min_structure_cells < 1:
            raise ValueError("min_structure_cells must be >= 1")


@dataclass(frozen=True)
class AnomalyScore:
    """A patrol map's score against a prediction, with its two parts.

    Attributes:
        score: max(unexplained, missing), in [0, 1]; 1.0 when nothing can be compared.
        unexplained: share of the patrol map's occupied cells the model does not explain.
        missing: share of the model's sure, observed structure the patrol map lacks.
        observed_structure: occupied cells in the patrol map.
        model_structure: sure-occupied model cells the patrol map observed.
    """

    score: float
    unexplained: float
    missing: float
    observed_structure: int
    model_structure: int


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
    return AnomalyScore(max(unexplained, missing), unexplained, missing, n_occ, n_sure)
