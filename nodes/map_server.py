"""The FreMEn map server node (§III, §IV): integrate patrol maps, predict maps.

Serves ``{ns}/map/predict`` and ``{ns}/map/integrate`` and publishes ``{ns}/map``
(latched): at start and after each integration the prediction for now, and when a patrol
starts (``{ns}/patrol/state`` leaves IDLE with a new patrol id) the prediction for the
patrol's start, which the localiser and the planner then use for the whole patrol
(§III-B); optionally also every ``publish_period_s``. Every integration, accepted or not,
is published on ``{ns}/map/events``. The grid is persisted atomically after each
accepted map, and a map counts as accepted only once it is on disk: if the save fails
(read-only store, full disk) the map is refused with that reason and the model in
memory is the one on disk. ``{ns}/patrol_map`` samples are integrated too, so a mapper
may either publish or query.
"""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fremen import mapio, storage
from fremen.gate import GateConfig, IntegrationResult, MapGate
from fremen.grid import DEFAULT_PERIODS_S, FremenGrid, GridMismatchError, ObservationError
from fremen.query import Model, parse_predict
from nodes.runtime import keys, messages
from nodes.runtime.config import StackConfig
from nodes.runtime.node import Node
from nodes.runtime.timebase import parse_time


@dataclass(frozen=True)
class MapServerConfig:
    """Settings of the map server (``nodes.map_server`` in a stack config).

    Attributes:
        grid_path: the FreMEn grid file; loaded if present, written after each
            accepted map.
        seed_map_yaml: a ROS map_server YAML that seeds a new grid (when grid_path does
            not exist yet).
        seed_time: ISO 8601 time of the seed map; default: the node's start time.
        shape_hw, resolution_m, origin: geometry of an empty new grid when there is
            neither a grid file nor a seed map.
        periods_s: Ω for a new grid.
        order: default m of eq. (3) for predictions.
        persistence: blend in eq. (2) by default.
        publish_period_s: also republish the prediction for now this often (0: never;
            a prediction that changes during a patrol makes the localiser and the
            planner rebuild their fields for nothing).
        hypothesis_dir: where rejected maps are kept; default ``<grid_path>.hypotheses``.
        gate: the anomaly gate's thresholds.
    """

    grid_path: str
    seed_map_yaml: str | None = None
    seed_time: str | None = None
    shape_hw: tuple[int, int] | None = None
    resolution_m: float = 0.05
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    periods_s: tuple[float, ...] = DEFAULT_PERIODS_S
    order: int = 2
    persistence: bool = True
    publish_period_s: float = 0.0
    hypothesis_dir: str | None = None
    gate: GateConfig = field(default_factory=GateConfig)

    def __post_init__(self) -> None:
        if self.publish_period_s < 0:
            raise ValueError("publish_period_s must be >= 0")
        if self.order < 0:
            raise ValueError("order must be >= 0")


def open_grid(cfg: MapServerConfig, now_s: float, utc_offset_s: float) -> tuple[FremenGrid, str]:
    """Load, seed or create the grid, returning it and a note of what was done."""
    path = Path(cfg.grid_path)
    # A save cut short (the process killed) leaves its temporary file; the grid file
    # itself is the last complete save.
    stale = storage.remove_stale_temps(path)
    if path.exists():
        note = f"; removed {len(stale)} unfinished save(s)" if stale else ""
        return FremenGrid.load(path), f"loaded {path}{note}"
    if cfg.seed_map_yaml:
        cells, meta = mapio.load_map_yaml(cfg.seed_map_yaml)
        grid = FremenGrid(cells.shape, meta.resolution_m, meta.origin, cfg.periods_s, cfg.order,
                          cfg.persistence)
        t = parse_time(cfg.seed_time, utc_offset_s) if cfg.seed_time else now_s
        grid.integrate(cells, t)
        grid.save(path)
        return grid, f"seeded {path} from {cfg.seed_map_yaml}"
    if cfg.shape_hw is None:
        raise ValueError(
            f"{path} does not exist: give seed_map_yaml or shape_hw to create a new grid"
        )
    grid = FremenGrid(cfg.shape_hw, cfg.resolution_m, cfg.origin, cfg.periods_s, cfg.order,
                      cfg.persistence)
    return grid, f"created an empty {cfg.shape_hw} grid"


class MapServer(Node):
    def __init__(self, stack: StackConfig, cfg: MapServerConfig, name: str = "map_server") -> None:
        super().__init__(name, stack)
        if stack.use_sim_time and cfg.seed_map_yaml and not cfg.seed_time:
            raise ValueError(f"{stack.source}: nodes.{name}.seed_time is required with use_sim_time")
        self.cfg = cfg
        self.grid, note = open_grid(cfg, self.now(), stack.utc_offset_s)
        self.log.info("%s (%d maps, %d tracked cells)", note, self.grid.maps_integrated,
                      self.grid.tracked_cells)
        self._hypothesis_dir = cfg.hypothesis_dir or f"{cfg.grid_path}.hypotheses"
        self.gate = MapGate(self.grid, cfg.gate, hypothesis_dir=self._hypothesis_dir)
        self._lock = threading.Lock()
        self.map_pub = self.publisher(keys.MAP, latched=True)
        self.events_pub = self.publisher(keys.MAP_EVENTS)
        self._patrol_id: int | None = None
        # Stamps of the maps judged lately: the published copy of a map sent to
        # map/integrate is not judged twice, whatever the verdict was.
        self._handled: collections.deque[float] = collections.deque(maxlen=256)
        self.serve(keys.MAP_PREDICT, self.on_predict)
        self.serve(keys.MAP_INTEGRATE, self.on_integrate)
        self.subscribe(keys.PATROL_MAP, self.on_patrol_map)
        self.subscribe(keys.PATROL_STATE, self.on_patrol_state, latched=True)
        self.publish_now()
        if cfg.publish_period_s > 0:
            self.every(cfg.publish_period_s, self.publish_now, "publish")

    # ------------------------------------------------------------------ helpers
    def prediction_msg(self, t_s: float, model: Model = "fremen", order: int | None = None) -> Any:
        with self._lock:
            p = self.grid.predict(t_s, order=order, model=model)
            g = self.grid
            return messages.occupancy_grid(p, g.resolution_m, g.origin, t_s)

    def on_clock_ready(self) -> None:
        # Under sim time the start-up publish had no "now"; send it as soon as there is one.
        self.spawn(self.publish_now, "first-publish")

    def publish_now(self) -> None:
        # "Now" is unknown until a sim-time node has heard the clock.
        if self.grid.maps_integrated == 0 or not self.clock_ready:
            return
        self.map_pub.put(self.prediction_msg(self.now()))

    def on_patrol_state(self, msg: Any) -> None:
        """A patrol starting gets the map predicted for its start (§III-B)."""
        pid = int(msg.patrol_id)
        if int(msg.state) == 0 or pid == self._patrol_id:  # IDLE, or a patrol already served
            return
        self._patrol_id = pid
        t = messages.stamp_to_s(msg.header.stamp)
        if self.grid.maps_integrated == 0 or not math.isfinite(t):
            return
        self.map_pub.put(self.prediction_msg(t))
        self.log.info("patrol %d: published the map predicted for its start (%.0f)", pid, t)

    # ------------------------------------------------------------------ services
    def on_predict(self, params: Mapping[str, str], _request: Any) -> Any:
        q = parse_predict(params, self.now() if self.clock_ready else None, self.parse_time)
        if self.grid.maps_integrated == 0:
            raise ValueError("the grid holds no map yet")
        return self.prediction_msg(q.t_s, q.model, q.order)

    def integrate(self, msg: Any) -> Any:
        """Judge and integrate one patrol map; the IntegrationResult message, which is
        also published on ``{ns}/map/events``."""
        t = messages.stamp_to_s(msg.header.stamp)
        with self._lock:
            self._handled.append(t)
        result = self._integrate(msg)
        self.log.info("patrol map at %.0f: %s", t, result.reason)
        reply = self.result_msg(result, msg.header.stamp)
        self.events_pub.put(reply)
        if result.accepted:
            self.publish_now()
        return reply

    def _integrate(self, msg: Any) -> IntegrationResult:
        try:
            cells, res, origin, t = messages.grid_of(msg)
        except messages.MessageError as exc:
            return IntegrationResult(False, math.nan, f"malformed map: {exc}")
        if msg.header.frame_id not in ("", "map"):
            return IntegrationResult(False, math.nan,
                                     f"map is in frame {msg.header.frame_id!r}, expected 'map'")
        with self._lock:
            # The gate integrates into the live grid; the copy is what stays if the
            # result cannot be saved, so that memory never runs ahead of the disk.
            before = self.grid.copy()
            try:
                result = self.gate.submit(cells, t, res, origin)
                if result.accepted:
                    self.grid.save(self.cfg.grid_path)
            except (GridMismatchError, ObservationError) as exc:
                # Raised before anything changed, except midway through a promotion.
                if self.grid.maps_integrated != before.maps_integrated:
                    self._roll_back(before)
                return IntegrationResult(False, math.nan, f"refused: {exc}")
            except (storage.StorageError, OSError) as exc:
                self._roll_back(before)
                self.log.error("patrol map at %.0f not stored: %s", t, exc)
                return IntegrationResult(
                    False, math.nan, f"refused, not stored: {exc}; the model is unchanged"
                )
        return result

    def _roll_back(self, grid: FremenGrid) -> None:
        """Back to the grid before a submission, and the hypotheses as they are on disk."""
        self.grid = grid
        self.gate = MapGate(grid, self.cfg.gate, hypothesis_dir=self._hypothesis_dir)

    def result_msg(self, r: IntegrationResult, map_stamp: Any) -> Any:
        cls = messages.msg_class(messages.own_type("IntegrationResult"))
        return cls(
            header=messages.header(self.now(), "map"),
            map_stamp=map_stamp,
            accepted=r.accepted,
            score=float(r.score),
            unexplained=float(r.unexplained),
            missing=float(r.missing),
            reason=r.reason,
            promoted=r.promoted,
            hypothesis_maps=r.hypothesis_maps,
            cells_observed=r.cells_observed,
            maps_integrated=self.grid.maps_integrated,
        )

    def on_integrate(self, _params: Mapping[str, str], request: Any) -> Any:
        return self.integrate(request)

    def on_patrol_map(self, msg: Any) -> None:
        # The mapper both publishes its patrol map and sends it to map/integrate; the
        # second copy of a map already handled is not an error.
        t = messages.stamp_to_s(msg.header.stamp)
        with self._lock:
            seen = t in self._handled or t in self.grid.times_s or t in self.gate.pending_hypothesis
        if seen:
            self.log.debug("patrol map at %.3f already handled", t)
            return
        self.integrate(msg)


def run(stack: StackConfig, name: str = "map_server") -> None:
    cfg = stack.node_config(name, MapServerConfig)
    MapServer(stack, cfg, name).spin()
