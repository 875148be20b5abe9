"""Benchmarks of the localiser and mapper cores (for ``fremen-nav bench localiser|mapper``).

Pure functions on synthetic office-like maps: walls on a lattice of rooms plus clutter.
``time.perf_counter`` is used only to measure, never in the algorithms.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from fremen.localisation.common import LaserScan, MapGeometry
from fremen.localisation.likelihood import LikelihoodField, build_likelihood_field, raycast
from fremen.localisation.mcl import MclConfig, MonteCarloLocaliser, SensorModelConfig
from fremen.mapping.occupancy import OccupancyMapper
from fremen.mapping.patrol import PatrolMapperConfig
from fremen.mapping.scanmatch import anchor_field, match_scan_to_field


def office_grid(
    shape: tuple[int, int], rng: np.random.Generator, room_cells: int = 100
) -> np.ndarray:
    """An int8 OccupancyGrid: free rooms of ``room_cells`` with door gaps, clutter, unknown border."""
    h, w = shape
    g = np.zeros((h, w), dtype=np.int8)
    g[::room_cells, :] = 100
    g[:, ::room_cells] = 100
    # Doors: a gap in every wall segment.
    for off in range(room_cells // 2, max(h, w), room_cells):
        g[::room_cells, off : off + 16] = 0
        g[off : off + 16, ::room_cells] = 0
    n = h * w // 2000
    g[rng.integers(0, h, n), rng.integers(0, w, n)] = 100
    g[: h // 50, :] = -1
    return g


def simulated_scan(
    field: LikelihoodField, pose: np.ndarray, n_beams: int, range_max_m: float
) -> tuple[LaserScan, np.ndarray]:
    """A 270° scan of ``n_beams`` ray-cast on ``field`` from base_link ``pose`` (map
    frame, the laser at base_link), and its raw ranges (``range_max_m`` for no return)."""
    geo = field.geometry
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, n_beams)
    g = geo.to_grid_frame(pose)
    r = raycast(field, np.tile(g[:2], (n_beams, 1)), g[2] + angles, range_max_m,
                max_iterations=2000)
    scan = LaserScan.from_ranges(
        np.where(r >= range_max_m, np.inf, r), angles[0], angles[1] - angles[0], 0.02, range_max_m
    )
    return scan, r


def bench_field_build(
    shape: tuple[int, int], resolution_m: float = 0.05, repeats: int = 1, seed: int = 0
) -> float:
    """Median seconds to build the likelihood field of a ``shape`` office map."""
    g = office_grid(shape, np.random.default_rng(seed))
    geo = MapGeometry(shape, resolution_m)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        build_likelihood_field(g, geo)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_update(
    n_particles: int = 2000, n_beams: int = 60, repeats: int = 200, seed: int = 0
) -> dict[str, Any]:
    """Median milliseconds of one full filter step (motion + correction + resampling).

    The KLD bounds are pinned to ``n_particles`` so every step has that many particles,
    and resampling runs every step (selective resampling off), the worst case.
    """
    rng = np.random.default_rng(seed)
    shape = (400, 400)
    g = office_grid(shape, rng)
    geo = MapGeometry(shape, 0.05)
    field = build_likelihood_field(g, geo)
    truth = np.array([7.3, 7.6, 0.3])
    scan, _ = simulated_scan(field, truth, 1081, 20.0)
    cfg = MclConfig(
        min_particles=n_particles,
        max_particles=n_particles,
        selective_resampling=False,
        update_min_d_m=0.0,
        update_min_a_rad=0.0,
        sensor=SensorModelConfig(max_beams=n_beams),
    )
    mcl = MonteCarloLocaliser(field, cfg, rng)
    mcl.initialise(truth, np.diag([0.05, 0.05, 0.02]))
    full, correct = [], []
    odom = np.zeros(3)
    for i in range(repeats + 5):
        odom = odom + np.array([0.01, 0.0, 0.001])
        t0 = time.perf_counter()
        mcl.update(odom, scan)
        t1 = time.perf_counter()
        mcl.correct(scan)
        t2 = time.perf_counter()
        if i >= 5:
            full.append(t1 - t0)
            correct.append(t2 - t1)
    return {
        "particles": n_particles,
        "beams": n_beams,
        "update_median_ms": 1e3 * float(np.median(full)),
        "correct_median_ms": 1e3 * float(np.median(correct)),
    }


def bench_insert(
    n_beams: int = 1081, repeats: int = 100, seed: int = 0, range_max_m: float = 30.0
) -> dict[str, Any]:
    """Median milliseconds to insert one ``n_beams`` scan into a 2500 × 2500 patrol map."""
    rng = np.random.default_rng(seed)
    shape = (2500, 2500)
    g = office_grid(shape, rng, room_cells=160)
    geo = MapGeometry(shape, 0.05)
    field = build_likelihood_field(g, geo)
    pose = np.array([62.1, 61.7, 0.4])
    scan, r = simulated_scan(field, pose, n_beams, range_max_m)
    mapper = OccupancyMapper(geo)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        mapper.insert(scan, pose)
        times.append(time.perf_counter() - t)
    finite = r[r < range_max_m]
    return {
        "beams": n_beams,
        "mean_range_m": float(finite.mean()) if finite.size else float("nan"),
        "no_return_beams": int(np.sum(r >= range_max_m)),
        "insert_median_ms": 1e3 * float(np.median(times)),
    }


def bench_anchor(repeats: int = 100, seed: int = 0) -> dict[str, Any]:
    """The patrol mapper's anchoring on the 2500 × 2500 office: seconds to prepare the
    fixed structure once, and median milliseconds to match one 1081-beam scan (10 m
    range) against it, from a pose 5 cm and 1° off, with the mapper's default window."""
    rng = np.random.default_rng(seed)
    shape = (2500, 2500)
    g = office_grid(shape, rng, room_cells=160)
    geo = MapGeometry(shape, 0.05)
    field = build_likelihood_field(g, geo)
    pose = np.array([62.1, 61.7, 0.4])
    scan, _ = simulated_scan(field, pose, 1081, 10.0)
    cfg = PatrolMapperConfig().anchor_match
    t = time.perf_counter()
    anchor = anchor_field(g == 100, geo, cfg.sigma_m)
    prepare_s = time.perf_counter() - t
    off = pose + np.array([0.04, -0.03, math.radians(1.0)])
    times, errs = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        res = match_scan_to_field(anchor, scan, off, cfg)
        times.append(time.perf_counter() - t)
        errs.append(math.hypot(*(res.pose[:2] - pose[:2])))
    return {"prepare_s": prepare_s, "match_median_ms": 1e3 * float(np.median(times)),
            "error_m": float(np.median(errs))}
