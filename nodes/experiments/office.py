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

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.sim.world import SimConfig, World
from nodes.experiments.loop import (
    RESOLUTION_M,
    InProcessStack,
    MapSource,
    PatrolRun,
    StackSettings,
)
from nodes.runtime.robot import RobotDescription, load_robot
from nodes.runtime.worldfile import load_sim_config

__all__ = [
    "ROUTINE",
    "TRAIN_HOURS",
    "Office",
    "observed_mask",
    "quiet_night",
    "setup",
    "train",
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


@dataclass(frozen=True)
class Office:
    """The simulated office and what the map server is seeded with."""

    sim: SimConfig
    robot: RobotDescription
    origin: tuple[float, float]
    shape: tuple[int, int]
    floor_plan: npt.NDArray[np.int8]

    @property
    def world(self) -> World:
        return self.sim.world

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
        """An in-process stack on the dock at ``start_s``, its grid seeded with the floor
        plan an hour before the office's start."""
        return InProcessStack(self.sim, self.robot, settings, start_s, seed, self.floor_plan,
                              self.start_s - 3600.0, map_source,
                              geometry=(self.origin, self.shape))


def setup() -> Office:
    sim = load_sim_config()
    world = sim.world
    origin, shape = world.grid_geometry(RESOLUTION_M, margin_m=1.0)
    return Office(sim, load_robot(), origin, shape,
                  world.floor_plan(RESOLUTION_M, origin, shape))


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
