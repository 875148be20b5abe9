"""The likelihood field of a map: distance from every cell to its nearest obstacle.

This is the precomputation behind the likelihood-field range-finder model
(Probabilistic Robotics, Table 6.3, ``likelihood_field_range_finder_model``) and behind
nav2_amcl's ``map_update_cspace``. Building it is a pure function of the map, so a node
can run :func:`build_likelihood_field` in a background thread and hand the result to
:meth:`fremen.localisation.mcl.MonteCarloLocaliser.set_map`.

Distance transform. The field only matters up to ``max_dist_m`` (nav2's
``laser_likelihood_max_dist``, 2 m by default): beyond it the sensor model is flat. We
therefore compute an *exact* Euclidean distance transform capped at K = ⌈max_dist / res⌉
cells, with the separable formulation d²(x, y) = min_k [h²(x + k, y) + k²], where h² is
the 1-D squared distance along the columns and |k| ≤ K. Each of the two passes is 2K
vectorised min/add sweeps over small unsigned integers, done in row blocks that fit in
cache. Capping makes the result exact wherever d ≤ K and ≥ K elsewhere (a capped term
is ≥ (K+1)², never an underestimate of a distance ≤ K). It is chosen over
``scipy.ndimage.distance_transform_edt`` (exact and uncapped, with a full feature
transform) because it is several times faster on large maps (about 5× on a 2000 × 4000
map with a 2 m cap); the tests check that both agree cell for cell within the cap.

Cell states. As in nav2, the distance is to *occupied* cells only; unknown cells are no
obstacles. A cell is occupied when its value ≥ ``occupied_threshold`` and free when
0 ≤ value ≤ ``free_threshold`` (nav2_amcl reads only exactly 0 and 100 this way and treats
everything else as unknown; with a trinary map_server map both rules agree, and the
thresholds let a FreMEn prediction with intermediate values be used directly).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from fremen.localisation.common import MapGeometry

UnknownEndpoint = Literal["nav2", "far"]

#: Elements per block of the distance-transform sweeps: small enough to stay in L2.
_BLOCK_ELEMS = 131072


@dataclass(frozen=True)
class LikelihoodFieldConfig:
    """How a map becomes a likelihood field.

    Attributes:
        max_dist_m: distances are exact up to this and capped beyond it (nav2
            ``laser_likelihood_max_dist``).
        occupied_threshold: cell values ≥ this (0..100) are obstacles.
        free_threshold: cell values in 0..this are free space (used for global
            localisation and random-particle injection).
        unknown_endpoint: ``"nav2"`` scores a beam ending in an unknown cell by its
            distance to the nearest obstacle, as nav2_amcl does; ``"far"`` scores it
            as if it were ``max_dist_m`` away (Beluga's ``model_unknown_space``-like
            choice), so that unexplored space neither attracts nor repels particles.
    """

    max_dist_m: float = 2.0
    occupied_threshold: int = 65
    free_threshold: int = 25
    unknown_endpoint: UnknownEndpoint = "nav2"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_dist_m) and self.max_dist_m > 0):
            raise ValueError(f"max_dist_m must be > 0, got {self.max_dist_m}")
        if not (0 <= self.free_threshold < self.occupied_threshold <= 100):
            raise ValueError("need 0 <= free_threshold < occupied_threshold <= 100")
        if self.unknown_endpoint not in ("nav2", "far"):
            raise ValueError(
                f"unknown_endpoint must be 'nav2' or 'far', got {self.unknown_endpoint}"
            )


@dataclass(frozen=True, eq=False)
class LikelihoodField:
    """A map prepared for the sensor models. Immutable once built; share it freely.

    Attributes:
        geometry: the map's shape, resolution and origin.
        d2_padded: (H + 2, W + 2) squared distance from each cell centre to the nearest
            occupied cell centre, in cells², capped at ``max_cells²``, with a border of
            ``max_cells²`` (off-map); :attr:`d2_cells` is its interior.
        max_cells: the cap K in cells (⌈max_dist_m / resolution⌉).
        state: (H, W) int8: −1 unknown, 0 free, 1 occupied.
        free_count: number of free cells.
    """

    geometry: MapGeometry
    d2_padded: npt.NDArray[np.unsignedinteger]
    max_cells: int
    state: npt.NDArray[np.int8]
    free_count: int

    @property
    def d2_cells(self) -> npt.NDArray[np.unsignedinteger]:
        """(H, W) capped squared distance to the nearest obstacle, cells² (a view)."""
        return self.d2_padded[1:-1, 1:-1]

    @property
    def max_dist_m(self) -> float:
        return self.max_cells * self.geometry.resolution_m

    def distance_m(self) -> npt.NDArray[np.float32]:
        """The capped distance field in metres, (H, W) float32 (for display and tests)."""
        return (np.sqrt(self.d2_cells.astype(np.float32)) * self.geometry.resolution_m).astype(
            np.float32
        )


def _min_plus_sweeps(src: np.ndarray, dst: np.ndarray, k_max: int, axis: int, workers: int) -> None:
    """dst = min_{|k| ≤ k_max} src[shifted by k along axis] + k², for src padded by k_max.

    ``src`` is ``dst``'s shape plus ``k_max`` padding cells on both sides of ``axis``.
    """
    h, w = dst.shape
    dtype = dst.dtype.type
    block = max(1, _BLOCK_ELEMS // max(w, 1))

    def work(r0: int) -> None:
        r1 = min(r0 + block, h)
        out = dst[r0:r1]
        tmp = np.empty_like(out)
        if axis == 0:
            out[...] = src[k_max + r0 : k_max + r1]
            for k in range(1, k_max + 1):
                k2 = dtype(k * k)
                np.add(src[k_max + r0 + k : k_max + r1 + k], k2, out=tmp)
                np.minimum(out, tmp, out=out)
                np.add(src[k_max + r0 - k : k_max + r1 - k], k2, out=tmp)
                np.minimum(out, tmp, out=out)
        else:
            band = src[r0:r1]
            out[...] = band[:, k_max : k_max + w]
            for k in range(1, k_max + 1):
                k2 = dtype(k * k)
                np.add(band[:, k_max + k : k_max + k + w], k2, out=tmp)
                np.minimum(out, tmp, out=out)
                np.add(band[:, k_max - k : k_max - k + w], k2, out=tmp)
                np.minimum(out, tmp, out=out)

    starts = range(0, h, block)
    if workers > 1:
        # numpy releases the GIL inside these ufunc loops, so row blocks run in parallel.
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(work, starts))
    else:
        for r0 in starts:
            work(r0)


def capped_squared_distance(
    occupied: npt.ArrayLike, max_cells: int, workers: int = 1, border: int = 0
) -> npt.NDArray[np.unsignedinteger]:
    """Exact squared Euclidean distance (cells²) to the nearest True cell, capped at K².

    Args:
        occupied: (H, W) bool, True at obstacles.
        max_cells: the cap K ≥ 1 in cells.
        workers: threads for the sweeps (1 = in the calling thread).
        border: cells of K² padding around the result (for bounds-free lookups).

    Returns:
        (H + 2·border, W + 2·border) uint16 (uint32 for K > 170) with min(d², K²); K²
        where no obstacle is within K cells (including a map without obstacles).
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 2:
        raise ValueError(f"occupied must be 2-D, got shape {occ.shape}")
    k = max(1, int(max_cells))
    h, w = occ.shape
    # (K+1)² + K² must fit the dtype; uint16 halves the memory traffic of the sweeps.
    dtype: type[np.unsignedinteger] = np.uint16 if 2 * (k + 1) ** 2 < 65535 else np.uint32
    cap2 = dtype((k + 1) ** 2)
    col_src = np.full((h + 2 * k, w), cap2, dtype=dtype)
    col_src[k : k + h][occ] = 0
    row_src = np.full((h, w + 2 * k), cap2, dtype=dtype)
    _min_plus_sweeps(col_src, row_src[:, k : k + w], k, axis=0, workers=workers)
    del col_src
    # A 1-D distance beyond K can never produce a 2-D one within K: cap it to keep sums small.
    np.minimum(row_src, cap2, out=row_src)
    b = max(0, int(border))
    full = np.full((h + 2 * b, w + 2 * b), k * k, dtype=dtype)
    out = full[b : b + h, b : b + w]
    _min_plus_sweeps(row_src, out, k, axis=1, workers=workers)
    np.minimum(out, dtype(k * k), out=out)
    return full


def classify_cells(occupancy: npt.ArrayLike, config: LikelihoodFieldConfig) -> npt.NDArray[np.int8]:
    """OccupancyGrid values → −1 unknown, 0 free, 1 occupied (int8, same shape)."""
    grid = np.asarray(occupancy)
    state = np.full(grid.shape, -1, dtype=np.int8)
    state[(grid >= 0) & (grid <= config.free_threshold)] = 0
    state[(grid >= config.occupied_threshold) & (grid <= 100)] = 1
    return state


def build_likelihood_field(
    occupancy: npt.ArrayLike,
    geometry: MapGeometry,
    config: LikelihoodFieldConfig | None = None,
    workers: int = 1,
    extra_obstacles: npt.ArrayLike | None = None,
) -> LikelihoodField:
    """Build the likelihood field of an OccupancyGrid. Pure; safe in a worker thread.

    Args:
        occupancy: (H, W) int OccupancyGrid values (−1 unknown, 0..100), or flat (H·W,).
        geometry: the grid's shape, resolution and origin (map frame).
        config: thresholds and distance cap.
        workers: threads for the distance transform.
        extra_obstacles: (H, W) or flat bool, cells that count as obstacles in the
            distance field besides the map's occupied ones (e.g. cells that other
            recent predictions had occupied). They leave :attr:`LikelihoodField.state`
            alone, so free-space sampling still follows the map.

    Raises:
        ValueError: if the array does not match ``geometry.shape``.
    """
    cfg = config or LikelihoodFieldConfig()
    grid = np.asarray(occupancy)
    if grid.size != geometry.height * geometry.width:
        raise ValueError(f"map has {grid.size} cells, geometry says {geometry.shape}")
    grid = grid.reshape(geometry.shape)
    state = classify_cells(grid, cfg)
    k = max(1, math.ceil(cfg.max_dist_m / geometry.resolution_m - 1e-9))
    obstacles = state == 1
    if extra_obstacles is not None:
        extra = np.asarray(extra_obstacles, dtype=bool)
        if extra.size != obstacles.size:
            raise ValueError(f"extra_obstacles has {extra.size} cells, geometry says "
                             f"{geometry.shape}")
        obstacles = obstacles | extra.reshape(geometry.shape)
    d2 = capped_squared_distance(obstacles, k, workers=workers, border=1)
    if cfg.unknown_endpoint == "far":
        d2[1:-1, 1:-1][(state == -1) & ~obstacles] = k * k
    return LikelihoodField(
        geometry=geometry,
        d2_padded=d2,
        max_cells=k,
        state=state,
        free_count=int(np.count_nonzero(state == 0)),
    )


def endpoint_d2(
    field: LikelihoodField, gx: npt.NDArray[np.floating], gy: npt.NDArray[np.floating]
) -> npt.NDArray[np.unsignedinteger]:
    """Squared distance (cells²) at grid-frame points in cell units; off-map → K².

    nav2 likewise scores an endpoint outside the map (and here also a NaN one) as
    ``max_occ_dist``. The lookup goes through a copy of the field with a one-cell border
    of K², so that clipping the indices replaces all the bounds tests.
    """
    h, w = field.geometry.shape
    padded = field.d2_padded
    with np.errstate(invalid="ignore"):
        # +1 moves into padded coordinates; truncation is floor there for x > −1, and
        # anything at or below −1 (or NaN) lands on the border after clipping.
        ix = (np.asarray(gx) + 1).astype(np.int32)
        iy = (np.asarray(gy) + 1).astype(np.int32)
    np.clip(ix, 0, w + 1, out=ix)
    np.clip(iy, 0, h + 1, out=iy)
    iy *= w + 2
    iy += ix
    return padded.reshape(-1)[iy]


def raycast(
    field: LikelihoodField,
    origins_grid: npt.NDArray[np.floating],
    angles_grid: npt.NDArray[np.floating],
    max_range_m: float,
    max_iterations: int = 256,
) -> npt.NDArray[np.float64]:
    """Expected ranges by sphere tracing on the distance field, vectorised over rays.

    Args:
        field: the likelihood field (its capped distances are the safe step lengths).
        origins_grid: (..., 2) ray origins in the grid frame, cell units.
        angles_grid: (...) ray directions in the grid frame, radians.
        max_range_m: rays that hit nothing report this.
        max_iterations: bound on the marching steps.

    Returns:
        (...) range in metres to the first occupied cell, or ``max_range_m``.

    Every step advances by the distance to the nearest obstacle minus one cell (so it
    can never jump over one), but at least 0.7 cells; a ray grazing a wall may thus
    clip a corner, like a Bresenham trace. Off-map rays stop at ``max_range_m``.
    """
    res = field.geometry.resolution_m
    h, w = field.geometry.shape
    shape = np.shape(angles_grid)
    ox = np.asarray(origins_grid[..., 0], dtype=np.float64).reshape(-1)
    oy = np.asarray(origins_grid[..., 1], dtype=np.float64).reshape(-1)
    ang = np.asarray(angles_grid, dtype=np.float64).reshape(-1)
    max_cells = max_range_m / res
    out = np.full(ang.shape, float(max_range_m))
    t = np.zeros(ang.shape)
    cx, cy = np.cos(ang), np.sin(ang)
    active = np.flatnonzero(np.isfinite(ox) & np.isfinite(oy) & np.isfinite(ang))
    flat = field.d2_cells.reshape(-1)
    for _ in range(max_iterations):
        if active.size == 0:
            break
        px = ox[active] + t[active] * cx[active]
        py = oy[active] + t[active] * cy[active]
        inside = (px >= 0) & (px < w) & (py >= 0) & (py < h) & (t[active] < max_cells)
        active = active[inside]
        px, py = px[inside], py[inside]
        d2 = flat[py.astype(np.intp) * w + px.astype(np.intp)]
        hit = d2 == 0
        out[active[hit]] = t[active[hit]] * res
        active = active[~hit]
        step = np.maximum(np.sqrt(d2[~hit].astype(np.float64)) - 1.0, 0.7)
        t[active] += step
    return np.minimum(out, max_range_m).reshape(shape)
