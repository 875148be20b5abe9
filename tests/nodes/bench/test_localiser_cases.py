"""The mapper benchmark's anchoring case: its match is the accuracy it reports."""

from __future__ import annotations

from nodes.bench.localiser_cases import bench_anchor


def test_the_anchor_case_matches_back_to_within_half_a_cell() -> None:
    r = bench_anchor(repeats=3)
    # From 5 cm and 1° off: the fixed walls bring the pose back within half a 5 cm cell.
    assert r["error_m"] <= 0.025
    assert r["match_median_ms"] > 0 and r["prepare_s"] > 0
