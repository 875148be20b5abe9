"""The anomaly score (§III-C): tolerant to a cell of error, rising with misregistration."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from fremen.anomaly import AnomalyScoreConfig, score_patrol_map


def office(h: int = 200, w: int = 300) -> np.ndarray:
    """Rooms of 50 cells with doorways, walls two cells thick, a few pillars (int8 map)."""
    g = np.zeros((h, w), np.int8)
    for r in range(0, h, 50):
        g[r : r + 2, :] = 100
    for c in range(0, w, 50):
        g[:, c : c + 2] = 100
    for r in range(0, h, 50):
        for c in range(20, w, 50):
            g[r : r + 2, c : c + 10] = 0  # doorways
    g[-2:, :] = 100
    g[:, -2:] = 100
    g[30:33, 80:83] = 100
    g[120:123, 210:213] = 100
    # Unknown all round, as outside a building: a shift loses nothing off the edge.
    return np.pad(g, 30, constant_values=-1)


MAP = office()
PRED = np.where(MAP >= 0, MAP / 100.0, np.nan)


def shifted(a: np.ndarray, dy: float, dx: float) -> np.ndarray:
    return ndimage.shift(a, (dy, dx), order=0, cval=-1).astype(np.int8)


def rotated(a: np.ndarray, deg: float) -> np.ndarray:
    return ndimage.rotate(a, deg, reshape=False, order=0, cval=-1).astype(np.int8)


def score(a: np.ndarray) -> float:
    return score_patrol_map(a, PRED).score


def test_a_registered_map_scores_zero() -> None:
    assert score(MAP) == 0.0


def test_one_cell_of_error_costs_nothing() -> None:
    for dy, dx in ((1, 0), (0, 1), (1, 1), (-1, 1), (2, 0), (0, -2)):
        assert score(shifted(MAP, dy, dx)) == 0.0, (dy, dx)


def test_rises_monotonically_with_shift() -> None:
    scores = [score(shifted(MAP, s, 0.6 * s)) for s in (0, 1, 2, 5, 20)]
    assert scores[0] == scores[1] == 0.0
    assert scores[1] < scores[2] < scores[3] <= scores[4]
    assert scores[3] > 0.3


def test_rises_monotonically_with_rotation() -> None:
    scores = [score(rotated(MAP, d)) for d in (0, 1, 2, 5, 10)]
    assert scores[0] == 0.0
    assert all(a <= b for a, b in zip(scores, scores[1:], strict=False))
    assert scores[2] > 0.2 and scores[4] > 0.5


def test_expected_changes_are_explained() -> None:
    """A door the model has seen closed on some patrols (p = 0.3) explains a closed door."""
    pred = PRED.copy()
    pred[30:32, 50:60] = 0.3
    closed = MAP.copy()
    closed[30:32, 50:60] = 100
    assert score_patrol_map(closed, pred).score == 0.0
    # Where the model never saw anything, the same door is unexplained structure.
    assert score_patrol_map(closed, PRED).unexplained > 0.0


def test_unknown_cells_are_not_evidence() -> None:
    half = MAP.copy()
    half[:, 180:] = -1
    assert score(half) == 0.0
    nothing = np.full_like(MAP, -1)
    assert score(nothing) == 1.0


def test_missing_counts_only_walls_that_were_observed_as_free() -> None:
    gone = MAP.copy()
    gone[130:132, 30:330] = 0  # a whole wall seen as free space
    r = score_patrol_map(gone, PRED)
    assert r.missing > 0.05 and r.unexplained == 0.0


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 30.0), st.floats(0.0, 1.0))
def test_score_is_a_share(shift: float, frac: float) -> None:
    r = score_patrol_map(shifted(MAP, shift, frac * shift), PRED,
                         AnomalyScoreConfig(tolerance_cells=2.0))
    assert 0.0 <= r.unexplained <= 1.0 and 0.0 <= r.missing <= 1.0
    assert r.score == max(r.unexplained, r.missing, r.registration)
    assert 0.0 <= r.registration <= 1.0


def corridor() -> np.ndarray:
    """A 1.5 m corridor, 20 m long, with doorways: along it, a shift moves little."""
    g = np.full((60, 440), -1, np.int8)
    g[15:45, 20:420] = 0
    g[15, 20:420] = 100
    g[45, 20:420] = 100
    for x in range(60, 400, 60):
        g[15, x : x + 20] = 0  # doorways in one wall
    return g


def test_a_shift_along_a_corridor_is_caught_by_registration() -> None:
    c = corridor()
    pred = np.where(c >= 0, c / 100.0, np.nan)
    for cells, caught in ((0, False), (2, False), (3, False), (6, True), (10, True), (20, True)):
        r = score_patrol_map(shifted(c, 0, cells), pred)
        assert (r.registration > 0.3) == caught, (cells, r)
        if caught:
            # The structure shares barely move; the registration finds the shift back.
            assert r.unexplained < 0.2 and abs(r.offset_m[0] + 0.05 * cells) < 1e-9


def test_doors_shut_where_the_model_has_them_mostly_open_do_not_hide_a_shift() -> None:
    # The evening: every door shut, flush with its wall, where the model has them open
    # on most patrols (p 0.3). Only the corridor's west end places it along its length.
    open_ = corridor()
    open_[15:46, 20] = 100
    shut = open_.copy()
    shut[15, 20:420] = 100
    pred = np.where(open_ >= 0, open_ / 100.0, np.nan)
    pred[15, 20:420] = np.where(open_[15, 20:420] == 0, 0.3, pred[15, 20:420])
    assert score_patrol_map(shut, pred).score == 0.0
    for cells in (6, 10, 20):
        r = score_patrol_map(shifted(shut, 0, cells), pred)
        assert r.registration > 0.3 and abs(r.offset_m[0] + 0.05 * cells) < 1e-9, (cells, r)


def test_new_furniture_does_not_hide_a_shift_along_a_corridor() -> None:
    # A row of cabinets 5 cells in front of the north wall, which the model has never
    # held: its front is far from the model's structure at every shift.
    c = corridor()
    pred = np.where(c >= 0, c / 100.0, np.nan)
    moved = c.copy()
    moved[40, 60:300] = 100
    r = score_patrol_map(moved, pred)
    assert r.registration == 0.0 and r.unexplained > 0.2  # the cabinets, unexplained
    for cells in (6, 10):
        r = score_patrol_map(shifted(moved, 0, cells), pred)
        assert r.registration > 0.5 and abs(r.offset_m[0] + 0.05 * cells) < 1e-9, (cells, r)
