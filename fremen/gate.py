"""The anomaly gate in front of the FreMEn grid (§III-C), and alternative hypotheses.

The paper rejects a patrol map that departs too far from the map predicted for its
time, because such a map is most likely the product of a localisation failure. Its
future work keeps such a map as an alternative hypothesis; we do that here. A rejected
map is kept on disk. If the next ``promote_after`` maps agree with it rather than with
the model, the place really changed: the hypothesis and its supporters are integrated.
A map that agrees with the model instead discards the hypothesis (it is archived, not
deleted, so an operator can look at it).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fremen import storage
from fremen.anomaly import AnomalyScoreConfig, score_patrol_map
from fremen.grid import FremenGrid, GridMismatchError, ObservationError


@dataclass(frozen=True)
class GateConfig:
    """Anomaly-gate settings.

    Attributes:
        max_score: maps scoring above this against the prediction are rejected (the
            score is in [0, 1], see :func:`fremen.anomaly.score_patrol_map`). The
            default is calibrated on the live mapper's own patrol maps of a training
            run (``fremen-nav demo --seed 1``, seven days, maps anchored to the floor
            plan): 1.5 × the highest score of its first half's normal maps, 0.166, a
            first evening's map whose shut cupboards and doors the model had only seen
            open (§III-C; the rule of :mod:`nodes.experiments.gate`, which every demo
            run reports).
        promote_after: how many consecutive later maps must agree with a rejected map
            for it to be promoted.
        min_observed_cells: a map observing fewer cells is rejected as empty.
        score: the score's tolerance and thresholds.
    """

    max_score: float = 0.25
    promote_after: int = 3
    min_observed_cells: int = 100
    score: AnomalyScoreConfig = field(default_factory=AnomalyScoreConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_score <= 1.0:
            raise ValueError(f"max_score must be in [0, 1], got {self.max_score}")
        if self.promote_after < 1:
            raise ValueError(f"promote_after must be >= 1, got {self.promote_after}")
        if self.min_observed_cells < 0:
            raise ValueError("min_observed_cells must be >= 0")


@dataclass(frozen=True)
class IntegrationResult:
    """The outcome of one submitted patrol map.

    Attributes:
        accepted: the map is now part of the model.
        score: its anomaly score against the prediction for its time (NaN if none).
        reason: a short human-readable explanation.
        promoted: number of maps integrated from a promoted hypothesis (0 otherwise).
        hypothesis_maps: maps in the pending hypothesis after this one.
        cells_observed: known cells in the submitted map.
        unexplained, missing: the score's parts (:class:`fremen.anomaly.AnomalyScore`).
    """

    accepted: bool
    score: float
    reason: str
    promoted: int = 0
    hypothesis_maps: int = 0
    cells_observed: int = 0
    unexplained: float = float("nan")
    missing: float = float("nan")


@dataclass
class _Pending:
    times_s: list[float] = field(default_factory=list)
    paths: list[Path] = field(default_factory=list)


class MapGate:
    """Scores, integrates or holds back patrol maps for one :class:`FremenGrid`.

    Args:
        grid: the model; it is mutated by accepted maps.
        config: thresholds.
        hypothesis_dir: where rejected maps are kept (``pending/`` and ``archive/``). If
            None, hypotheses live in memory only.
    """

    KIND = "fremen-patrol-map"
    VERSION = 1

    def __init__(
        self,
        grid: FremenGrid,
        config: GateConfig | None = None,
        hypothesis_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        self.grid = grid
        self.config = config or GateConfig()
        self._dir = Path(hypothesis_dir) if hypothesis_dir is not None else None
        self._pending = _Pending()
        self._memory: list[tuple[float, np.ndarray]] = []
        if self._dir is not None:
            self._reload_pending()

    # ------------------------------------------------------------------ disk
    def _reload_pending(self) -> None:
        assert self._dir is not None
        folder = self._dir / "pending"
        if not folder.is_dir():
            return
        last = self.grid.times_s[-1] if self.grid.maps_integrated else -math.inf
        for path in sorted(folder.glob("*.map")):
            try:
                t, _ = self._read(path)
            except storage.StorageError:
                # A corrupt hypothesis is moved aside rather than trusted or lost.
                self._move_aside(path, path.with_suffix(".corrupt"))
                continue
            if t <= last:
                # Already in the model (a promotion whose archiving was interrupted), or
                # too old to be continued: maps are integrated in time order.
                self._move_aside(path, self._dir / "archive" / path.name)
                continue
            self._pending.times_s.append(t)
            self._pending.paths.append(path)

    @staticmethod
    def _move_aside(src: Path, dest: Path) -> None:
        # On a read-only store the file stays where it is; it is skipped all the same.
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dest)
        except OSError:
            pass

    def _read(self, path: Path) -> tuple[float, np.ndarray]:
        """One kept map; a damaged or foreign file raises StorageError naming it."""
        _, meta, arrays = storage.unpack(
            storage.read_file(path), self.KIND, (self.VERSION,), str(path)
        )
        t: Any = meta.get("t_s")
        data = arrays.get("data")
        n = self.grid.shape[0] * self.grid.shape[1]
        try:
            valid_time = not isinstance(t, bool) and math.isfinite(t)
        except (TypeError, OverflowError):
            valid_time = False
        if not valid_time:
            raise storage.StorageError(f"{path}: hypothesis map without a valid time")
        if (
            data is None or data.shape != (n,) or not np.issubdtype(data.dtype, np.integer)
            or (data.size and (data.min() < -1 or data.max() > 100))
        ):
            raise storage.StorageError(
                f"{path}: hypothesis map is not {n} cells of -1..100 for this grid"
            )
        return float(t), data.astype(np.int8)

    def _keep(self, flat: np.ndarray, t_s: float) -> None:
        if self._dir is None:
            self._memory.append((t_s, flat.copy()))
            self._pending.times_s.append(t_s)
            return
        path = self._dir / "pending" / f"{t_s:017.6f}.map"
        data = storage.pack(self.KIND, self.VERSION, {"t_s": t_s}, {"data": flat.astype(np.int8)})
        storage.atomic_write_bytes(path, data)
        self._pending.times_s.append(t_s)
        self._pending.paths.append(path)

    def _pending_maps(self) -> list[tuple[float, np.ndarray]]:
        if self._dir is None:
            return list(self._memory)
        maps = []
        for path in self._pending.paths:
            try:
                maps.append(self._read(path))
            except storage.StorageError:
                # Damaged or removed since it was kept: the hypothesis cannot be
                # trusted, so it is dropped and the map is judged against the model.
                if path.exists():
                    self._move_aside(path, path.with_suffix(".corrupt"))
                self._discard_pending()
                return []
        return maps

    def _discard_pending(self) -> None:
        if self._dir is not None:
            for p in self._pending.paths:
                if p.exists():
                    self._move_aside(p, self._dir / "archive" / p.name)
        self._pending = _Pending()
        self._memory = []

    @property
    def pending_hypothesis(self) -> list[float]:
        """Times (Unix s) of the maps in the pending alternative hypothesis."""
        return list(self._pending.times_s)

    # ------------------------------------------------------------------ decision
    def submit(
        self,
        grid: npt.ArrayLike,
        t_s: float,
        resolution_m: float | None = None,
        origin: tuple[float, float, float] | None = None,
    ) -> IntegrationResult:
        """Score a patrol map and integrate it, hold it as a hypothesis, or refuse it.

        Raises:
            GridMismatchError: the map does not line up with the grid (never resampled).
            ObservationError: values outside −1..100, or the map is older than the model.
        """
        g = self.grid
        arr = np.asarray(grid)
        shape = arr.shape if arr.ndim == 2 else None
        if shape is not None or resolution_m is not None or origin is not None:
            g.check_geometry(
                shape if shape is not None else g.shape,
                g.resolution_m if resolution_m is None else resolution_m,
                g.origin if origin is None else origin,
            )
        if arr.ndim == 1 and arr.size != g.shape[0] * g.shape[1]:
            raise GridMismatchError(f"map has {arr.size} cells, the grid has {g.shape}")
        flat = arr.reshape(-1)
        if not np.issubdtype(flat.dtype, np.integer) or flat.min(initial=0) < -1 or flat.max(
            initial=0
        ) > 100:
            raise ObservationError("map cells must be integers in -1..100")
        if not math.isfinite(t_s):
            raise ObservationError(f"map time must be finite, got {t_s}")
        times = g.times_s
        if times.size and t_s <= times[-1]:
            raise ObservationError(
                f"map time {t_s} is not after the last integrated map's {times[-1]}"
            )
        if self._pending.times_s and t_s <= max(self._pending.times_s):
            # A promotion integrates in time order, so a hypothesis newer than this map
            # cannot be continued; a bogus future stamp must not block the model either.
            self._discard_pending()
        observed = int(np.count_nonzero(flat >= 0))
        if observed < self.config.min_observed_cells:
            return IntegrationResult(
                False, float("nan"), f"map observes only {observed} cells", 0,
                len(self._pending.times_s), observed,
            )
        if g.maps_integrated == 0:
            g.integrate(flat, t_s)
            return IntegrationResult(True, 0.0, "first map: seeds the model", 0, 0, observed)

        detail = g.score(flat, t_s, config=self.config.score)
        score = detail.score
        parts = {"unexplained": detail.unexplained, "missing": detail.missing}
        limit = self.config.max_score
        pending = self._pending_maps()
        if pending:
            _, first_map = pending[0]
            h_score = score_patrol_map(
                flat.reshape(g.shape), _probabilities(first_map).reshape(g.shape),
                self.config.score,
            ).score
            if h_score <= limit and h_score < score:
                self._keep(flat, t_s)
                n = len(self._pending.times_s)
                if n >= self.config.promote_after + 1:
                    maps = self._pending_maps()
                    for tm, mm in maps:
                        g.integrate(mm, tm)
                    self._discard_pending()
                    return IntegrationResult(
                        True, score,
                        f"promoted an alternative hypothesis of {len(maps)} maps: "
                        "the place changed",
                        len(maps), 0, observed, **parts,
                    )
                return IntegrationResult(
                    False, score,
                    f"score {score:.3f} > {limit:.3f}; supports the alternative hypothesis "
                    f"({n} of {self.config.promote_after + 1} maps)",
                    0, n, observed, **parts,
                )
        if score <= limit:
            note = ""
            if pending:
                self._discard_pending()
                note = "; the pending hypothesis was discarded"
            g.integrate(flat, t_s)
            return IntegrationResult(True, score, f"score {score:.3f} <= {limit:.3f}{note}",
                                     0, 0, observed, **parts)
        # Anomalous and not supporting the current hypothesis: it starts a new one.
        if pending:
            self._discard_pending()
        self._keep(flat, t_s)
        return IntegrationResult(
            False, score,
            f"anomalous: score {score:.3f} > {limit:.3f}; kept as an alternative hypothesis",
            0, len(self._pending.times_s), observed, **parts,
        )


def _probabilities(flat: np.ndarray) -> np.ndarray:
    p = flat.astype(np.float64) / 100.0
    p[flat < 0] = np.nan
    return p


def result_to_json(result: IntegrationResult) -> str:
    """A JSON rendering of a result, for logs and the CLI."""
    return json.dumps(asdict(result), sort_keys=True)


__all__ = [
    "GateConfig",
    "GridMismatchError",
    "IntegrationResult",
    "MapGate",
    "ObservationError",
    "result_to_json",
]
