"""FreMEn: the spatio-temporal occupancy grid of Krajník et al., IROS 2016 (§IV).

Pure numpy/scipy. Never imports zenoh, rerun or ``nodes``.
"""

from fremen.anomaly import AnomalyScore, AnomalyScoreConfig, score_patrol_map
from fremen.gate import GateConfig, IntegrationResult, MapGate
from fremen.grid import (
    DEFAULT_PERIODS_S,
    FremenGrid,
    GridMismatchError,
    ObservationError,
)
from fremen.storage import StorageError

__all__ = [
    "AnomalyScore",
    "AnomalyScoreConfig",
    "DEFAULT_PERIODS_S",
    "FremenGrid",
    "GateConfig",
    "GridMismatchError",
    "IntegrationResult",
    "MapGate",
    "ObservationError",
    "StorageError",
    "score_patrol_map",
]
