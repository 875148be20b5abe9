"""The simulated office: static walls and furniture plus scheduled doors, chairs and people.

Everything is geometry in the map frame (x right, y up, metres): walls and furniture are
line segments ``x0, y0, x1, y1``; a door is a leaf segment with a closed and an open
position (or none, for cupboard fronts that disappear when open); chairs are squares and
people are small polygons. :meth:`World.segments_at` gives every obstacle segment present
at a Unix time, and :meth:`World.rasterise` turns that into a ground-truth
``nav_msgs/OccupancyGrid`` raster, the oracle for the mapper and the map server.

Built from typed values by :func:`make_world`; reading a world file
(``configs/office.yaml``) is the nodes layer's job (:mod:`nodes.runtime.worldfile`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.sim.physics import BaseConfig
from drivers.sim.raycast import LaserConfig, Pose2D
from drivers.sim.schedule import (
    BinarySchedule,
    ChoiceSchedule,
    OpenProbability,
    Walk,
    WalkSchedule,
    object_id,
    slot_uniform,
    week_bin,
)

__all__ = [
    "FREE",
    "FRONTS",
    "OCCUPIED",
    "UNKNOWN",
    "Chair",
    "Cupboard",
    "Door",
    "Person",
    "Room",
    "SimConfig",
    "World",
    "WorldState",
    "box_segments",
    "cupboard_parts",
    "make_world",
    "path_length_m",
    "rasterise_segments",
]

FREE = 0
OCCUPIED = 100
UNKNOWN = -1

Segment = tuple[float, float, float, float]
Rect = tuple[float, float, float, float]
XY = tuple[float, float]

# Outline vertices of a person: an octagon is round enough for a laser at 0.25 rad/beam
# spacing at several metres, and cheap to cast against.
_PERSON_SIDES = 8

_T = TypeVar("_T")


# --------------------------------------------------------------------------- objects


@dataclass(frozen=True)
class Room:
    """A named room, axis-aligned ``rect_m = (xmin, ymin, xmax, ymax)``; for reference only."""

    name: str
    rect_m: Rect


@dataclass(frozen=True, eq=False)
class Door:
    """A door leaf: ``closed_m`` across the doorway, ``open_m`` when open (None: absent)."""

    name: str
    closed_m: Segment
    open_m: Segment | None
    schedule: BinarySchedule
    kind: str = "room"

    @property
    def id(self) -> int:
        """Stable identifier for the counter-based random draws."""
        return object_id(self.name)


@dataclass(frozen=True)
class Cupboard:
    """A cupboard of interior ``rect_m``, opening on side ``front`` ("north", "south", "east",
    "west"); its front door is the :class:`Door` called ``name``."""

    name: str
    rect_m: Rect
    front: str


@dataclass(frozen=True, eq=False)
class Chair:
    """A square chair of side ``size_m`` at one of ``positions_m`` (index 0 is home)."""

    name: str
    positions_m: tuple[XY, ...]
    size_m: float
    schedule: ChoiceSchedule

    @property
    def id(self) -> int:
        """Stable identifier for the counter-based random draws."""
        return object_id(self.name)


@dataclass(frozen=True, eq=False)
class Person:
    """A person of radius ``radius_m`` who walks along one of ``paths_m`` (polylines)."""

    name: str
    radius_m: float
    paths_m: tuple[tuple[XY, ...], ...]
    schedule: WalkSchedule

    @property
    def id(self) -> int:
        """Stable identifier for the counter-based random draws."""
        return object_id(self.name)

    def position_at(self, t_s: float, seed: int, utc_offset_s: float) -> XY | None:
        """Map-frame position (m) at Unix time ``t_s``, or None when not walking."""
        walk = self.schedule.walk_at(t_s, seed, self.id, utc_offset_s)
        return None if walk is None else self.position_on(walk, t_s)

    def position_on(self, walk: Walk, t_s: float) -> XY:
        """Map-frame position (m) at Unix time ``t_s`` during ``walk``."""
        pts = np.asarray(self.paths_m[walk.path_index], dtype=np.float64)
        if walk.reverse:
            pts = pts[::-1]
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        s = (t_s - walk.start_s) * self.schedule.speed_mps
        return float(np.interp(s, cum, pts[:, 0])), float(np.interp(s, cum, pts[:, 1]))


@dataclass(frozen=True)
class WorldState:
    """The state of every dynamic object at one time (for logging and tests)."""

    t_s: float
    doors_open: Mapping[str, bool]
    chair_positions_m: Mapping[str, XY]
    people_m: Mapping[str, XY | None]


# --------------------------------------------------------------------------- raster


def rasterise_segments(
    segments: ArrayLike,
    resolution_m: float,
    origin_xy: tuple[float, float],
    shape_hw: tuple[int, int],
    supersample: int = 4,
    background: NDArray[np.int8] | None = None,
) -> NDArray[np.int8]:
    """Mark every cell a segment passes through as occupied (100); the rest stay free (0).

    The grid follows ``nav_msgs/OccupancyGrid``: cell ``[row, col]`` covers
    ``x in [ox + col*res, ox + (col+1)*res)`` and ``y in [oy + row*res, ...)``, so row 0
    is at the origin and the flat index is ``row * width + col``. A wall lying exactly on
    a cell boundary marks the cells on both sides of it: walls here have no thickness, and
    marking only one side would put every such wall half a cell (2.5 cm at 5 cm) off, a
    bias a localiser on the map then inherits. Each segment is sampled
    at a spacing of ``resolution_m / supersample``; a segment that only clips a cell's
    corner by less than that may miss it. ``background`` (shape ``shape_hw``) gives the
    values of untouched cells instead of free.
    """
    h, w = int(shape_hw[0]), int(shape_hw[1])
    if background is None:
        grid = np.zeros((h, w), dtype=np.int8)
    else:
        grid = np.array(background, dtype=np.int8, copy=True)
        if grid.shape != (h, w):
            raise ValueError(f"background has shape {grid.shape}, expected {(h, w)}")
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    if seg.shape[0] == 0:
        return grid
    if supersample < 1 or not resolution_m > 0.0:
        raise ValueError("need supersample >= 1 and resolution_m > 0")
    step = resolution_m / supersample
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    n = np.ceil(length / step).astype(np.int64) + 1
    which = np.repeat(np.arange(seg.shape[0]), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    f = k / np.maximum(n - 1, 1)[which]
    s = seg[which]
    x = s[:, 0] + f * (s[:, 2] - s[:, 0])
    y = s[:, 1] + f * (s[:, 3] - s[:, 1])
    fx = (x - origin_xy[0]) / resolution_m
    fy = (y - origin_xy[1]) / resolution_m
    col = np.floor(fx).astype(np.int64)
    row = np.floor(fy).astype(np.int64)
    # A segment lying along a cell boundary (to rounding) belongs to the cells on both
    # sides of it; a point of a crossing segment that happens to fall on a boundary, or
    # the end of a wall there, does not (the wall would grow by a cell).
    vertical = np.abs(s[:, 2] - s[:, 0]) < 1e-9
    horizontal = np.abs(s[:, 3] - s[:, 1]) < 1e-9
    on_x = vertical & (np.abs(fx - np.rint(fx)) < 1e-6)
    on_y = horizontal & (np.abs(fy - np.rint(fy)) < 1e-6)
    # On the boundary b the two cells are b - 1 and b; floor() gave one of them.
    bx, by = np.rint(fx).astype(np.int64), np.rint(fy).astype(np.int64)
    other_col = np.where(on_x, np.where(col == bx, bx - 1, bx), col)
    other_row = np.where(on_y, np.where(row == by, by - 1, by), row)
    flat = grid.reshape(-1)
    for r_, c_ in ((row, col), (row, other_col), (other_row, col)):
        inside = (r_ >= 0) & (r_ < h) & (c_ >= 0) & (c_ < w)
        flat[r_[inside] * w + c_[inside]] = OCCUPIED
    return grid


# --------------------------------------------------------------------------- world


def _rect_segments(rect: Rect) -> NDArray[np.float64]:
    x0, y0, x1, y1 = rect
    return np.array(
        [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]], dtype=np.float64
    )


def _table_stack(profiles: Sequence[OpenProbability]) -> NDArray[np.float64]:
    """(M, bins) week tables of ``profiles``, well-shaped even when there are none."""
    bins = OpenProbability.constant(0.0).week_table.size
    return np.array([p.week_table for p in profiles], dtype=np.float64).reshape(-1, bins)


@dataclass(frozen=True, eq=False)
class World:
    """The office at any time. Build with :func:`make_world`.

    ``start_time_s`` is the Unix time the simulation starts at; local time of day is
    ``t_s + utc_offset_s``. ``seed`` drives every schedule. ``bounds_m`` is the building's
    outline ``(xmin, ymin, xmax, ymax)``; ``dock`` is the charging-station pose for the
    robot's ``base_link`` (map frame).
    """

    name: str
    start_time_s: float
    utc_offset_s: float
    seed: int
    bounds_m: Rect
    dock: Pose2D
    rooms: tuple[Room, ...]
    static_segments: NDArray[np.float64] = field(repr=False)
    doors: tuple[Door, ...] = ()
    cupboards: tuple[Cupboard, ...] = ()
    chairs: tuple[Chair, ...] = ()
    people: tuple[Person, ...] = ()
    _door_closed: NDArray[np.float64] = field(init=False, repr=False)
    _door_open: NDArray[np.float64] = field(init=False, repr=False)
    _door_ids: NDArray[np.uint64] = field(init=False, repr=False)
    _door_slot_s: NDArray[np.float64] = field(init=False, repr=False)
    _door_tables: NDArray[np.float64] = field(init=False, repr=False)
    _chair_segments: NDArray[np.float64] = field(init=False, repr=False)
    _chair_ids: NDArray[np.uint64] = field(init=False, repr=False)
    _chair_n: NDArray[np.int64] = field(init=False, repr=False)
    _chair_slot_s: NDArray[np.float64] = field(init=False, repr=False)
    _chair_tables: NDArray[np.float64] = field(init=False, repr=False)
    _person_ids: NDArray[np.uint64] = field(init=False, repr=False)
    _person_slot_s: NDArray[np.float64] = field(init=False, repr=False)
    _person_tables: NDArray[np.float64] = field(init=False, repr=False)
    _person_speed: NDArray[np.float64] = field(init=False, repr=False)
    _person_n_paths: NDArray[np.int64] = field(init=False, repr=False)
    _person_lengths: NDArray[np.float64] = field(init=False, repr=False)
    _memo: dict[str, tuple[object, object]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # Stack per-object parameters once, so every query is a handful of array ops
        # however many doors and chairs the office has.
        static = np.asarray(self.static_segments, dtype=np.float64).reshape(-1, 4)
        static.setflags(write=False)
        put = object.__setattr__
        put(self, "static_segments", static)
        nan4 = (np.nan,) * 4
        put(self, "_door_closed", np.array([d.closed_m for d in self.doors]).reshape(-1, 4))
        put(
            self,
            "_door_open",
            np.array([d.open_m if d.open_m is not None else nan4 for d in self.doors]).reshape(
                -1, 4
            ),
        )
        put(self, "_door_ids", np.array([d.id for d in self.doors], dtype=np.uint64))
        put(self, "_door_slot_s", np.array([d.schedule.slot_s for d in self.doors], dtype=float))
        put(
            self,
            "_door_tables",
            _table_stack([d.schedule.probability for d in self.doors]),
        )
        k_max = max((len(c.positions_m) for c in self.chairs), default=1)
        chair_seg = np.full((len(self.chairs), k_max, 4, 4), np.nan)
        for i, c in enumerate(self.chairs):
            half = 0.5 * c.size_m
            for j, (cx, cy) in enumerate(c.positions_m):
                chair_seg[i, j] = _rect_segments((cx - half, cy - half, cx + half, cy + half))
        put(self, "_chair_segments", chair_seg)
        put(self, "_chair_ids", np.array([c.id for c in self.chairs], dtype=np.uint64))
        put(self, "_chair_n", np.array([len(c.positions_m) for c in self.chairs], dtype=np.int64))
        put(self, "_chair_slot_s", np.array([c.schedule.slot_s for c in self.chairs], dtype=float))
        put(
            self,
            "_chair_tables",
            _table_stack([c.schedule.away for c in self.chairs]),
        )
        people = self.people
        put(self, "_person_ids", np.array([p.id for p in people], dtype=np.uint64))
        put(self, "_person_slot_s", np.array([p.schedule.slot_s for p in people], dtype=float))
        put(
            self,
            "_person_tables",
            _table_stack([p.schedule.start for p in people]),
        )
        put(self, "_person_speed", np.array([p.schedule.speed_mps for p in people], dtype=float))
        n_paths = np.array([len(p.schedule.path_lengths_m) for p in people], dtype=np.int64)
        put(self, "_person_n_paths", n_paths)
        lengths = np.zeros((len(people), int(n_paths.max(initial=1))))
        for i, p in enumerate(people):
            lengths[i, : n_paths[i]] = p.schedule.path_lengths_m
        put(self, "_person_lengths", lengths)
        # The last answer of each schedule query, by its (seed, slots) key: a simulator
        # asks every 100 ms and the slots change every few minutes.
        put(self, "_memo", {})

    def _memoised(self, name: str, key: object, make: Callable[[], _T]) -> _T:
        hit = self._memo.get(name)
        if hit is not None and hit[0] == key:
            return hit[1]  # type: ignore[return-value]
        value = make()
        self._memo[name] = (key, value)
        return value

    # ---- schedules, vectorised over objects (and over times)

    def _seed(self, seed: int | None) -> int:
        return self.seed if seed is None else int(seed)

    def door_states(self, t_s: ArrayLike, seed: int | None = None) -> NDArray[np.bool_]:
        """Open (True) / closed for every door at Unix times ``t_s``: shape ``t.shape + (D,)``.

        ``seed`` overrides the world's seed (for statistics over many worlds).
        """
        t = np.asarray(t_s, dtype=np.float64)[..., None]
        slot = np.floor(t / self._door_slot_s).astype(np.int64)
        bins = week_bin(slot * self._door_slot_s, self.utc_offset_s)
        p = self._door_tables[np.arange(len(self.doors)), bins]
        return slot_uniform(self._seed(seed), self._door_ids, slot) < p

    def chair_choices(self, t_s: ArrayLike, seed: int | None = None) -> NDArray[np.int64]:
        """Position index of every chair at Unix times ``t_s``: shape ``t.shape + (C,)``."""
        t = np.asarray(t_s, dtype=np.float64)[..., None]
        slot = np.floor(t / self._chair_slot_s).astype(np.int64)
        bins = week_bin(slot * self._chair_slot_s, self.utc_offset_s)
        p = self._chair_tables[np.arange(len(self.chairs)), bins]
        u = slot_uniform(self._seed(seed), self._chair_ids[:, None], slot[..., None], (0, 1))
        moved = u[..., 0] < p
        alt = 1 + np.floor(u[..., 1] * (self._chair_n - 1))
        return np.where(moved & (self._chair_n > 1), alt, 0).astype(np.int64)

    def people_positions(self, t_s: float, seed: int | None = None) -> list[XY | None]:
        """Position of every person at Unix time ``t_s`` (None: not walking).

        Equal to :meth:`Person.position_at` for each person, but the schedule draws for all
        people are made in one vectorised call and only walkers are interpolated.
        """
        n = len(self.people)
        out: list[XY | None] = [None] * n
        if n == 0:
            return out
        seed_ = self._seed(seed)
        slot = np.floor(t_s / self._person_slot_s).astype(np.int64)
        path, start, dur, happens, reverse = self._memoised(
            "walks", (seed_, slot.tobytes()), lambda: self._walks(seed_, slot))
        live = happens & (start <= t_s) & (t_s < start + dur)
        for i in np.flatnonzero(live):
            pts, cum = self._walk_path(int(i), int(path[i]), bool(reverse[i]))
            s = (t_s - float(start[i])) * self.people[i].schedule.speed_mps
            out[i] = float(np.interp(s, cum, pts[:, 0])), float(np.interp(s, cum, pts[:, 1]))
        return out

    def _walks(self, seed: int, slot: NDArray[np.int64]) -> tuple[
            NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_],
            NDArray[np.bool_]]:
        """Every person's walk in the slots ``slot`` (P,): path index, start (Unix s),
        duration (s), whether it happens, whether it runs backwards."""
        n = len(self.people)
        p = self._person_tables[
            np.arange(n), week_bin(slot * self._person_slot_s, self.utc_offset_s)
        ]
        u = slot_uniform(seed, self._person_ids[:, None], slot[:, None], np.arange(4))
        happens = u[:, 0] < p
        path = np.minimum(np.floor(u[:, 1] * self._person_n_paths), self._person_n_paths - 1)
        path = path.astype(np.int64)
        dur = self._person_lengths[np.arange(n), path] / self._person_speed
        start = slot * self._person_slot_s + u[:, 2] * (self._person_slot_s - dur)
        return path, start, dur, happens, u[:, 3] < 0.5

    def _walk_path(self, i: int, path_index: int, reverse: bool) -> tuple[
            NDArray[np.float64], NDArray[np.float64]]:
        """Person ``i``'s path (K, 2) in walking order, m, and the distance along it at
        each vertex (K,), m (:meth:`Person.position_on`)."""
        def make() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            pts = np.asarray(self.people[i].paths_m[path_index], dtype=np.float64)
            if reverse:
                pts = pts[::-1]
            return pts, np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        return self._memoised(f"path{i}", (path_index, reverse), make)

    def state_at(self, t_s: float, seed: int | None = None) -> WorldState:
        """Every dynamic object's state at Unix time ``t_s``, by name."""
        doors = self.door_states(t_s, seed).reshape(-1)
        chairs = self.chair_choices(t_s, seed).reshape(-1)
        return WorldState(
            t_s=float(t_s),
            doors_open={d.name: bool(o) for d, o in zip(self.doors, doors, strict=True)},
            chair_positions_m={
                c.name: c.positions_m[int(k)] for c, k in zip(self.chairs, chairs, strict=True)
            },
            people_m={
                p.name: xy
                for p, xy in zip(self.people, self.people_positions(t_s, seed), strict=True)
            },
        )

    # ---- geometry

    def segments_at(self, t_s: float, seed: int | None = None) -> NDArray[np.float64]:
        """All obstacle segments present at Unix time ``t_s``: (N, 4) ``x0, y0, x1, y1``, m
        (a new array, the caller's to change)."""
        seed_ = self._seed(seed)
        door_slot = np.floor(t_s / self._door_slot_s).astype(np.int64)
        chair_slot = np.floor(t_s / self._chair_slot_s).astype(np.int64)
        fixed = self._memoised("fixed", (seed_, door_slot.tobytes(), chair_slot.tobytes()),
                               lambda: self._fixed_segments(t_s, seed_))
        walkers = [
            (xy, p.radius_m)
            for p, xy in zip(self.people, self.people_positions(t_s, seed_), strict=True)
            if xy is not None
        ]
        if not walkers:
            return fixed.copy()
        centre = np.array([xy for xy, _ in walkers])
        radius = np.array([r for _, r in walkers])
        a = np.linspace(0.0, 2.0 * np.pi, _PERSON_SIDES + 1)
        vx = centre[:, 0, None] + radius[:, None] * np.cos(a)
        vy = centre[:, 1, None] + radius[:, None] * np.sin(a)
        poly = np.stack([vx[:, :-1], vy[:, :-1], vx[:, 1:], vy[:, 1:]], axis=-1)
        return np.concatenate([fixed, poly.reshape(-1, 4)], axis=0)

    def _fixed_segments(self, t_s: float, seed: int) -> NDArray[np.float64]:
        """The walls, door leaves and chairs at ``t_s`` (the doors' and chairs' slots), (N, 4),
        read-only: it is memoised."""
        parts = [self.static_segments]
        if self.doors:
            is_open = self.door_states(t_s, seed).reshape(-1)
            leaf = np.where(is_open[:, None], self._door_open, self._door_closed)
            parts.append(leaf[~np.isnan(leaf[:, 0])])
        if self.chairs:
            k = self.chair_choices(t_s, seed).reshape(-1)
            parts.append(self._chair_segments[np.arange(len(self.chairs)), k].reshape(-1, 4))
        out = np.concatenate(parts, axis=0)
        out.setflags(write=False)
        return out

    def grid_geometry(
        self, resolution_m: float, margin_m: float = 1.0
    ) -> tuple[tuple[float, float], tuple[int, int]]:
        """An ``(origin_xy, shape_hw)`` covering the building plus ``margin_m`` all round."""
        x0, y0, x1, y1 = self.bounds_m
        origin = (x0 - margin_m, y0 - margin_m)
        width = int(np.ceil((x1 - x0 + 2.0 * margin_m) / resolution_m))
        height = int(np.ceil((y1 - y0 + 2.0 * margin_m) / resolution_m))
        return origin, (height, width)

    def floor_plan(
        self,
        resolution_m: float,
        origin_xy: tuple[float, float],
        shape_hw: tuple[int, int],
        outside: int = UNKNOWN,
        leaves_shut: bool = False,
    ) -> NDArray[np.int8]:
        """The building as an architect draws it: walls and fixed furniture occupied,
        every door leaf and cupboard front unknown (−1) in both its positions, since a plan
        cannot say whether it is open, no chairs, nobody in it; free elsewhere inside the
        building, ``outside`` beyond. A seed map that knows nothing of what changes.

        With ``leaves_shut``, the leaves and fronts are drawn shut instead (occupied in
        their closed position, unknown in their open one), as a plan draws its doors and
        as the building stands at night."""
        h, w = int(shape_hw[0]), int(shape_hw[1])
        cx = origin_xy[0] + (np.arange(w) + 0.5) * resolution_m
        cy = origin_xy[1] + (np.arange(h) + 0.5) * resolution_m
        bx0, by0, bx1, by1 = self.bounds_m
        inside = ((cy >= by0) & (cy <= by1))[:, None] & ((cx >= bx0) & (cx <= bx1))[None, :]
        background = np.where(inside, FREE, outside).astype(np.int8)
        leaves = np.concatenate([self._door_closed, self._door_open], axis=0)
        leaves = leaves[~np.isnan(leaves[:, 0])]
        doors = rasterise_segments(leaves, resolution_m, origin_xy, shape_hw) == OCCUPIED
        plan = rasterise_segments(self.static_segments, resolution_m, origin_xy, shape_hw,
                                  background=background)
        plan[doors & (plan != OCCUPIED)] = UNKNOWN
        if leaves_shut:
            closed = self._door_closed[~np.isnan(self._door_closed[:, 0])]
            plan[rasterise_segments(closed, resolution_m, origin_xy, shape_hw) == OCCUPIED] = OCCUPIED
        return plan

    def rasterise(
        self,
        t_s: float,
        resolution_m: float,
        origin_xy: tuple[float, float],
        shape_hw: tuple[int, int],
        supersample: int = 4,
        outside: int = UNKNOWN,
        seed: int | None = None,
    ) -> NDArray[np.int8]:
        """Ground-truth occupancy grid at Unix time ``t_s`` (OccupancyGrid convention).

        Cells crossed by an obstacle are 100; other cells whose centre lies inside
        ``bounds_m`` are 0 and those outside it are ``outside`` (-1: nobody can see out
        of the building). See :func:`rasterise_segments` for the cell layout.
        """
        h, w = int(shape_hw[0]), int(shape_hw[1])
        cx = origin_xy[0] + (np.arange(w) + 0.5) * resolution_m
        cy = origin_xy[1] + (np.arange(h) + 0.5) * resolution_m
        bx0, by0, bx1, by1 = self.bounds_m
        inside = ((cy >= by0) & (cy <= by1))[:, None] & ((cx >= bx0) & (cx <= bx1))[None, :]
        background = np.where(inside, FREE, outside).astype(np.int8)
        return rasterise_segments(
            self.segments_at(t_s, seed), resolution_m, origin_xy, shape_hw, supersample, background
        )


# --------------------------------------------------------------------------- building


@dataclass(frozen=True, eq=False)
class SimConfig:
    """Everything the simulator runs: the world, the robot base's model and the laser."""

    world: World
    base: BaseConfig
    laser: LaserConfig


FRONTS = ("north", "south", "east", "west")


def box_segments(rect_m: Rect) -> NDArray[np.float64]:
    """The four sides of an axis-aligned box ``(xmin, ymin, xmax, ymax)``: south, east,
    north, west."""
    return _rect_segments(rect_m)


def cupboard_parts(
    cupboard: Cupboard, schedule: BinarySchedule
) -> tuple[NDArray[np.float64], Door]:
    """A cupboard's three fixed sides and its front, a :class:`Door` of the same name that
    disappears when open."""
    if cupboard.front not in FRONTS:
        raise ValueError(f"cupboard front must be one of {FRONTS}, got {cupboard.front!r}")
    sides = _rect_segments(cupboard.rect_m)
    i = ("south", "east", "north", "west").index(cupboard.front)
    x0, y0, x1, y1 = (float(v) for v in sides[i])
    door = Door(cupboard.name, (x0, y0, x1, y1), None, schedule, kind="cupboard")
    return np.delete(sides, i, axis=0), door


def path_length_m(path_m: Sequence[XY]) -> float:
    """Length of a polyline, m."""
    pts = np.asarray(path_m, dtype=np.float64).reshape(-1, 2)
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))


def make_world(
    *,
    name: str,
    start_time_s: float,
    utc_offset_s: float,
    seed: int,
    bounds_m: Rect,
    dock: Pose2D,
    walls: Sequence[Segment],
    rooms: Sequence[Room] = (),
    boxes: Sequence[Rect] = (),
    cupboards: Sequence[tuple[Cupboard, BinarySchedule]] = (),
    doors: Sequence[Door] = (),
    chairs: Sequence[Chair] = (),
    people: Sequence[Person] = (),
) -> World:
    """A :class:`World` from its parts: walls and box furniture become static segments,
    each cupboard its fixed sides plus a front door (listed before ``doors``)."""
    static = [np.asarray(walls, dtype=np.float64).reshape(-1, 4)]
    static.extend(_rect_segments(b) for b in boxes)
    all_doors: list[Door] = []
    for c, schedule in cupboards:
        body, front = cupboard_parts(c, schedule)
        static.append(body)
        all_doors.append(front)
    all_doors.extend(doors)
    return World(
        name=name,
        start_time_s=start_time_s,
        utc_offset_s=utc_offset_s,
        seed=seed,
        bounds_m=bounds_m,
        dock=dock,
        rooms=tuple(rooms),
        static_segments=np.concatenate(static, axis=0),
        doors=tuple(all_doors),
        cupboards=tuple(c for c, _ in cupboards),
        chairs=tuple(chairs),
        people=tuple(people),
    )
