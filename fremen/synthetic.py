"""Synthetic patrol maps with known daily and weekly rhythms (benchmarks, demo, tests).

A rectangular floor plan with walls; a fraction of cells (doors, cupboards, chairs)
switches on schedules: some follow the working day (occupied 08–18 on weekdays), some
a daily cosine with a random phase, some are weekday-only. Unobserved cells are the
outside of the building. :class:`LiveCoverage` leaves patrol maps as incomplete as the
live mapper's: rooms behind closed doors and scattered cells no beam reached. Everything
is drawn from the generator passed in.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from fremen.grid import DAY_S, WEEK_S

#: Monday 2016-03-07 00:00 UTC, so that day-of-week rhythms mean something.
MONDAY_2016_S = 1457308800.0


@dataclass(frozen=True)
class PatrolWorld:
    """The ground truth: a base map and the changing cells with their rhythms.

    Attributes:
        base: int8 (height, width), 0 free, 100 occupied, −1 never observable.
        cells: flat indices of the changing cells.
        kind: 0 working-hours, 1 daily cosine, 2 weekday-only, per changing cell.
        phase_s: the daily cosine's phase, per changing cell.
        rooms: (R, 4) int, each room's interior as rows [r0, r1) and columns [c0, c1).
    """

    base: np.ndarray
    cells: np.ndarray
    kind: np.ndarray
    phase_s: np.ndarray
    rooms: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), dtype=np.int64))

    def occupancy(self, t_s: float) -> np.ndarray:
        """The true map at Unix time ``t_s`` (UTC used as local time)."""
        m = self.base.reshape(-1).copy()
        hour = (t_s % DAY_S) / 3600.0
        weekday = int(((t_s - MONDAY_2016_S) % WEEK_S) // DAY_S) < 5
        work = weekday and 8.0 <= hour < 18.0
        daily = np.cos(2 * np.pi * (t_s + self.phase_s) / DAY_S) > 0
        on = np.where(self.kind == 0, work, np.where(self.kind == 1, daily, weekday))
        m[self.cells] = np.where(on, 100, 0)
        return m.reshape(self.base.shape)


def make_world(shape: tuple[int, int], changing_fraction: float, rng: np.random.Generator,
               room_cells: int = 80) -> PatrolWorld:
    """A floor plan of rooms on a lattice with a margin of unobservable outside."""
    h, w = shape
    base = np.full(shape, -1, dtype=np.int8)
    my, mx = max(1, h // 20), max(1, w // 20)
    inner = base[my : h - my, mx : w - mx]
    inner[:] = 0
    inner[::room_cells, :] = 100
    inner[:, ::room_cells] = 100
    inner[-1, :] = 100
    inner[:, -1] = 100
    inside = np.flatnonzero(base.reshape(-1) == 0)
    count = min(inside.size, int(round(changing_fraction * h * w)))
    cells = rng.choice(inside, size=count, replace=False)
    # Room interiors lie between consecutive walls of the lattice.
    ih, iw = inner.shape
    rows = np.r_[np.arange(0, ih, room_cells), ih - 1]
    cols = np.r_[np.arange(0, iw, room_cells), iw - 1]
    rooms = np.array(
        [(my + r0 + 1, my + r1, mx + c0 + 1, mx + c1)
         for r0, r1 in zip(rows[:-1], rows[1:], strict=True) if r1 - r0 > 1
         for c0, c1 in zip(cols[:-1], cols[1:], strict=True) if c1 - c0 > 1],
        dtype=np.int64,
    ).reshape(-1, 4)
    return PatrolWorld(
        base=base,
        cells=np.sort(cells),
        kind=rng.integers(0, 3, size=count),
        phase_s=rng.uniform(0, DAY_S, size=count),
        rooms=rooms,
    )


def patrol_times(n_maps: int, rng: np.random.Generator, t0_s: float = MONDAY_2016_S,
                 mean_gap_s: float = 3 * 3600.0) -> np.ndarray:
    """Increasing patrol times: irregular gaps around ``mean_gap_s``."""
    gaps = rng.uniform(0.5, 1.5, size=n_maps) * mean_gap_s
    return t0_s + np.cumsum(gaps)


@dataclass(frozen=True)
class LiveCoverage:
    """What a patrol leaves unknown, like the live mapper's patrol maps.

    Attributes:
        door_closed_max: each room's door is shut, and its interior unknown, in a
            random subset of patrols; the room's chance of that is drawn once, uniformly
            in [0, door_closed_max] (some doors are always open, some often shut).
        scattered_range: each patrol misses this fraction of cells, drawn uniformly in
            the range per patrol, at independent random places (the worst case for
            compression: real misses recur in laser shadows).
    """

    door_closed_max: float = 0.5
    scattered_range: tuple[float, float] = (0.01, 0.05)

    def __post_init__(self) -> None:
        lo, hi = self.scattered_range
        if not (0.0 <= self.door_closed_max <= 1.0 and 0.0 <= lo <= hi <= 1.0):
            raise ValueError("door_closed_max and scattered_range must lie in [0, 1]")


@dataclass(frozen=True)
class Rearrangement:
    """Furniture moved now and then: a square of cells flips for good.

    Attributes:
        every_maps: one square moves every this many patrols (0: never).
        side_cells: the square's side.
    """

    every_maps: int = 0
    side_cells: int = 8


def patrols(world: PatrolWorld, times: np.ndarray, rng: np.random.Generator,
            occlusion_fraction: float = 0.0, coverage: LiveCoverage | None = None,
            rearrange: Rearrangement | None = None) -> Iterator[tuple[np.ndarray, float]]:
    """Yield (patrol map, time).

    Optionally a fraction of random cells is left unobserved (``occlusion_fraction``),
    the maps have the live mapper's coverage (``coverage``), and furniture moves
    (``rearrange``), which gives cells that change for the first time late in the run.
    """
    h, w = world.base.shape
    door_p = (rng.uniform(0.0, coverage.door_closed_max, size=len(world.rooms))
              if coverage is not None else np.zeros(0))
    moved = np.zeros(world.base.shape, dtype=bool)
    for i, t in enumerate(times):
        m = world.occupancy(float(t))
        if rearrange is not None and rearrange.every_maps and i and i % rearrange.every_maps == 0:
            k = min(rearrange.side_cells, h, w)
            r, c = int(rng.integers(0, h - k + 1)), int(rng.integers(0, w - k + 1))
            moved[r : r + k, c : c + k] ^= True
        if moved.any():
            m = np.where(moved & (m >= 0), np.int8(100) - m, m)
        if occlusion_fraction > 0:
            hide = rng.random(m.shape) < occlusion_fraction
            m = np.where(hide, np.int8(-1), m)
        if coverage is not None:
            lo, hi = coverage.scattered_range
            hide = rng.random(m.shape, dtype=np.float32) < rng.uniform(lo, hi)
            for r0, r1, c0, c1 in world.rooms[rng.random(len(world.rooms)) < door_p]:
                hide[r0:r1, c0:c1] = True
            m = np.where(hide, np.int8(-1), m)
        yield m, float(t)
