"""What the §V experiments share: the office, the patrol routine, two weeks of training.

* :func:`setup` loads the simulated office (``configs/office.yaml``), the robot
  description and the FreMEn grid's geometry (0.05 m, the building plus 1 m), and
  rasterises the floor plan that seeds the map server (walls and fixed furniture; door
  leaves and cupboard fronts unknown).
* :data:`ROUTINE`: the patrol of the localisation and navigation experiments, five
  waypoints down the corridor past the cupboards and every doorway to its far end.
* :func:`train`: the in-process stack (:mod:`nodes.experiments.loop`) patrolling from the
  world's start (a Monday, 06:00) at the demo's four patrol hours, every patrol map judged
  by the gate and integrated, for ``days`` days. The scored runs come afterwards, at
  other times and with other seeds.
* :func:`quiet_night`: a night instant with every door and cupboard shut and nobody
  about: the world as the *static* map shows it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TextIO

import numpy as np
import numpy.typing as npt

from drivers.sim.world import SimConfig, World
from fremen.grid import FremenGrid
from fremen.localisation.common import MapGeometry
from nodes.experiments.loop import (
    RESOLUTION_M,
    InProcessStack,
    MapSource,
    PatrolRun,
    StackSettings,
    occupancy_cells,
)
from nodes.harness import Progress
from nodes.runtime.robot import RobotDescription, load_robot
from nodes.runtime.worldfile import load_sim_config

__all__ = [
    "ROUTINE",
    "TRAINING_DAYS",
    "local_times",
    "patrols_in",
    "quiet",
    "TRAIN_HOURS",
    "Office",
    "observed_mask",
    "patrol_at",
    "static_map",
    "quiet_night",
    "setup",
    "train",
    "trained",
]

Pose = tuple[float, float, float]

#: Down the corridor (y = 9.75) past the cupboards (x 12-20) and every doorway to its far
#: end, turning there; the way home is the executive's.
ROUTINE: tuple[Pose, ...] = (
    (5.0, 9.75, 0.0),
    (12.5, 9.75, 0.0),
    (20.5, 9.75, 0.0),
    (28.5, 9.75, 0.0),
    (37.5, 9.75, math.pi),
)
#: The demo's four patrol hours (nodes.apps.demo.PATROL_HOURS[:4]): early morning and
#: evening (doors and cupboards mostly shut), mid-morning and afternoon (mostly open).
TRAIN_HOURS = (7.0, 10.0, 15.0, 19.0)
DAY_S = 86400.0
#: Training before the scored runs: two simulated weeks (§V).
TRAINING_DAYS = 14.0


@dataclass(frozen=True)
class Office:
    """The simulated office and what the map server is seeded with."""

    sim: SimConfig
    robot: RobotDescription
    origin: tuple[float, float]
    shape: tuple[int, int]
    floor_plan: npt.NDArray[np.int8]
    seed_plan: npt.NDArray[np.int8]

    @property
    def world(self) -> World:
        return self.sim.world

    @property
    def stack_geometry(self) -> MapGeometry:
        """The grid's geometry as the localiser and the mapper take it."""
        return MapGeometry(self.shape, RESOLUTION_M, (self.origin[0], self.origin[1], 0.0))

    @property
    def start_s(self) -> float:
        """The world's start: a Monday, 06:00 local time."""
        return self.world.start_time_s

    def truth(self, t_s: float, world: World | None = None) -> npt.NDArray[np.int8]:
        """The ground truth at ``t_s`` on the grid (−1 outside the building)."""
        w = world or self.world
        return w.rasterise(t_s, RESOLUTION_M, self.origin, self.shape)

    def stack(self, settings: StackSettings, start_s: float, seed: int,
              map_source: MapSource | None = None) -> InProcessStack:
        """An in-process stack on the dock at ``start_s``, as ``fremen-nav demo`` runs it:
        its grid seeded with the plan with the doors shut an hour before the office's
        start, the patrol maps anchored to the floor plan's walls."""
        return InProcessStack(self.sim, self.robot, settings, start_s, seed, self.seed_plan,
                              self.start_s - 3600.0, map_source,
                              geometry=(self.origin, self.shape),
                              anchor=self.floor_plan == 100)


def setup() -> Office:
    sim = load_sim_config()
    world = sim.world
    origin, shape = world.grid_geometry(RESOLUTION_M, margin_m=1.0)
    return Office(sim, load_robot(), origin, shape,
                  world.floor_plan(RESOLUTION_M, origin, shape),
                  world.floor_plan(RESOLUTION_M, origin, shape, leaves_shut=True))


def train(stack: InProcessStack, days: float,
          on_patrol: Callable[[PatrolRun], None] | None = None) -> list[PatrolRun]:
    """Patrol on the stack's schedule until ``days`` days after its start; every patrol
    map goes through the stack's gate. ``on_patrol`` sees each patrol as it ends."""
    end = stack.t_s + days * DAY_S
    runs = []
    while stack.next_start() < end:
        run = stack.run_patrol()
        runs.append(run)
        if on_patrol is not None:
            on_patrol(run)
    return runs


_TRAINED: dict[tuple[object, ...], tuple[FremenGrid, list[PatrolRun]]] = {}


def trained(off: Office, settings: StackSettings, seed: int, days: float,
            progress: bool = True) -> tuple[FremenGrid, list[PatrolRun]]:
    """The grid after :func:`train` from the office's start for ``days`` days, and the
    training patrols; kept for the process, so that the experiments of one report share
    it. The grid returned is the cache's: copy it before integrating into it."""
    key = (seed, days, repr(settings))
    if key not in _TRAINED:
        stack = off.stack(settings, off.start_s, seed)
        n = patrols_in(stack, days)
        stream = None if progress else quiet()
        with Progress(n, f"training: {days:g} simulated days", stream=stream) as bar:
            runs = train(stack, days, on_patrol=lambda _: bar.step())
        _TRAINED[key] = (stack.grid, runs)
    return _TRAINED[key]


def quiet() -> TextIO:
    """A stream for a silent progress bar."""
    return io.StringIO()


_STATIC: dict[tuple[object, ...], tuple[float, npt.NDArray[np.int8]]] = {}


def patrol_at(off: Office, settings: StackSettings, grid: FremenGrid, t_s: float, seed: int,
              map_source: MapSource | None = None, gate: bool = True) -> PatrolRun:
    """One patrol starting at ``t_s`` from the dock, the map server serving a copy of
    ``grid`` (or ``map_source`` standing in for it)."""
    h = ((t_s + off.world.utc_offset_s) % DAY_S) / 3600.0
    st = off.stack(replace(settings, hours=(h,)), t_s - 120.0, seed, map_source)
    st.adopt(grid.copy(), gate=gate)
    return st.run_patrol()


def static_map(off: Office, settings: StackSettings, grid: FremenGrid, seed: int,
               after_s: float) -> tuple[float, npt.NDArray[np.int8]]:
    """The *static* map: one patrol on the first :func:`quiet_night` after ``after_s``,
    its map integrated into a fresh grid seeded with the plan, predicted at order 0
    (the world as a map built once, at night, shows it). Kept for the process."""
    key = (seed, after_s, repr(settings))
    if key not in _STATIC:
        night = quiet_night(off.world, after_s)
        run = patrol_at(off, settings, grid, night, seed * 1000 + 999)
        if run.patrol_map is None:
            raise RuntimeError("the night patrol made no map")
        g = FremenGrid(off.shape, RESOLUTION_M, (off.origin[0], off.origin[1], 0.0),
                       settings.periods_s)
        g.integrate(off.seed_plan, off.start_s - 3600.0)
        g.integrate(run.patrol_map.cells, night)
        _STATIC[key] = (night, occupancy_cells(g.predict(night, order=0)))
    return _STATIC[key]


def patrols_in(stack: InProcessStack, days: float) -> int:
    """How many patrols :func:`train` will run (for a progress bar)."""
    per_day = len(stack.settings.hours)
    return int(round(days * per_day))


def quiet_night(world: World, after_s: float) -> float:
    """The first instant after ``after_s``, between 01:00 and 05:00 local time on 20-minute
    steps, with every door and cupboard shut and nobody walking."""
    utc = world.utc_offset_s
    day0 = math.floor((after_s + utc) / DAY_S) * DAY_S - utc
    for d in range(0, 60):
        for k in range(12):
            t = day0 + d * DAY_S + 3600.0 + k * 1200.0
            if t <= after_s:
                continue
            if not world.door_states(t).any() and all(
                    p is None for p in world.people_positions(t)):
                return t
    raise ValueError("no night with every door shut in 60 days")


def observed_mask(runs: list[PatrolRun], shape: tuple[int, int]) -> npt.NDArray[np.bool_]:
    """Cells some patrol map observed (0 or 100)."""
    seen = np.zeros(shape, dtype=bool)
    for r in runs:
        if r.patrol_map is not None:
            seen |= r.patrol_map.cells >= 0
    return seen


def local_times(world: World, after_s: float, n: int, hours: tuple[float, float],
                weekend: bool, spacing_s: float = 3600.0,
                accept: Callable[[float], bool] | None = None) -> list[float]:
    """The first ``n`` instants after ``after_s`` on 10-minute steps, ``spacing_s`` apart
    at least, between local ``hours[0]`` and ``hours[1]`` on weekends (``weekend``) or
    weekdays, for which ``accept`` (if given) holds. Deterministic: a pure function of the
    world's schedules."""
    utc = world.utc_offset_s
    out: list[float] = []
    day0 = math.floor((after_s + utc) / DAY_S) * DAY_S - utc
    for d in range(0, 400):
        start = day0 + d * DAY_S
        # 1970-01-01 was a Thursday: weekday index 0 = Monday.
        wd = (int((start + utc) // DAY_S) + 3) % 7
        if (wd >= 5) != weekend:
            continue
        t = start + hours[0] * 3600.0
        while t < start + hours[1] * 3600.0 and len(out) < n:
            if t > after_s and (not out or t - out[-1] >= spacing_s) and (
                    accept is None or accept(t)):
                out.append(t)
            t += 600.0
        if len(out) >= n:
            return out
    raise ValueError(f"only {len(out)} of {n} times found")
