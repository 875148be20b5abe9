"""Gate calibration: knocked patrol maps, and the ROC on the office's maps."""

from __future__ import annotations

import math

import numpy as np

from fremen.grid import DEFAULT_PERIODS_S
from nodes.experiments.gate import PatrolMapRecord, gate_roc, knocked, roc_figures
from nodes.runtime.worldfile import load_world

RES = 0.05


def test_a_knock_moves_the_map_rigidly_about_the_start_pose() -> None:
    cells = np.full((40, 60), -1, np.int8)
    cells[20, 30] = 100  # one obstacle cell at x = 1.525, y = 1.025 (origin 0, 0)
    p0 = (1.025, 1.025, 0.0)
    moved = knocked(cells, RES, (0.0, 0.0), p0, 0.5, 0.0)
    assert np.argwhere(moved == 100).tolist() == [[20, 40]]  # 0.5 m along the heading
    turned = knocked(cells, RES, (0.0, 0.0), p0, 0.0, math.pi / 2)
    assert np.argwhere(turned == 100).tolist() == [[30, 20]]  # 90 deg about P0
    assert np.array_equal(knocked(cells, RES, (0.0, 0.0), p0, 0.0, 0.0), cells)


def test_office_maps_pass_and_knocked_ones_are_rejected() -> None:
    world = load_world()
    origin, shape = world.grid_geometry(RES, 1.0)
    seed = world.floor_plan(RES, origin, shape)
    t0 = world.start_time_s
    dock = (world.dock.x_m, world.dock.y_m, world.dock.yaw_rad)
    # Patrol maps the corridor sees: the truth there, unknown elsewhere.
    cy0, cy1 = int((8.5 - origin[1]) / RES), int((11.0 - origin[1]) / RES)
    records = []
    for k in range(12):
        t = t0 + 3600.0 * (2 + 5 * k)
        truth = world.rasterise(t, RES, origin, shape)
        seen = np.full(shape, -1, np.int8)
        seen[cy0:cy1, :] = truth[cy0:cy1, :]
        records.append(PatrolMapRecord(t, seen, dock))
    roc = gate_roc(seed, t0 - 3600.0, records, RES, origin, DEFAULT_PERIODS_S)
    figs = {f.name: f for f in roc_figures(roc, 0.15)}
    assert figs["gate: normal maps passed, held-out half"].value == 100.0
    for f in figs.values():
        if f.target == ">= 100":
            assert f.met(), f
