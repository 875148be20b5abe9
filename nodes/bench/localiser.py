"""``fremen-nav bench localiser`` and ``fremen-nav bench mapper``: the cores' figures.

The measurements are :mod:`nodes.bench.localiser_cases`'s (medians over repeated runs on
synthetic office maps); this module picks the set-ups (MCL update cost at two particle
counts, the likelihood field on two map sizes, one scan insertion), formats the table
and writes the JSON. Also the table of ``fremen-nav experiment carmen``.
"""

from __future__ import annotations

from nodes.bench import localiser_cases as core
from nodes.harness import Figure, report


def bench_localiser(quick: bool = False) -> list[Figure]:
    repeats = 20 if quick else 200
    small = core.bench_update(2000, 60, repeats=repeats)
    big = core.bench_update(20000, 60, repeats=max(5, repeats // 10))
    mid_shape = (500, 500) if quick else (2500, 2500)
    big_shape = (800, 2400) if quick else (4000, 12000)
    mid_s = core.bench_field_build(mid_shape, repeats=1 if quick else 3)
    big_s = core.bench_field_build(big_shape, repeats=1)
    return [
        Figure("MCL update, 2000 particles x 60 beams", small["update_median_ms"], "ms", "<= 3"),
        Figure("MCL correction only, 2000 x 60", small["correct_median_ms"], "ms", "-"),
        Figure("MCL update, 20000 particles x 60 beams", big["update_median_ms"], "ms", "-"),
        Figure("MCL correction only, 20000 x 60", big["correct_median_ms"], "ms", "-"),
        Figure(f"likelihood field, {mid_shape[0]} x {mid_shape[1]} map", mid_s, "s", "-"),
        Figure(f"likelihood field, {big_shape[0]} x {big_shape[1]} map", big_s, "s",
               "<= 2.4" if not quick else "-"),
    ]


def bench_mapper(quick: bool = False) -> list[Figure]:
    r = core.bench_insert(1081, repeats=20 if quick else 200)
    r_short = core.bench_insert(1081, repeats=20 if quick else 200, range_max_m=10.0)
    a = core.bench_anchor(repeats=20 if quick else 200)
    return [
        Figure("insert one 1081-beam scan (30 m range)", r["insert_median_ms"], "ms", "<= 2"),
        Figure("insert one 1081-beam scan (10 m range)", r_short["insert_median_ms"], "ms", "-"),
        Figure("mean beam length (30 m set-up)", r["mean_range_m"], "m", "-"),
        # The demo inserts about 40 scans per wall second (12x real time): 3 ms each is
        # an eighth of a core.
        Figure("anchor: match one scan to the fixed walls", a["match_median_ms"], "ms", "<= 3"),
        Figure("anchor: position error after the match (from 5 cm off)", a["error_m"], "m",
               "<= 0.025"),
        Figure("anchor: prepare the fixed walls, 2500 x 2500", a["prepare_s"], "s", "-"),
    ]


def main(what: str, json_path: str | None, quick: bool = False) -> int:
    if what == "localiser":
        figures = bench_localiser(quick)
    elif what == "mapper":
        figures = bench_mapper(quick)
    else:
        raise ValueError(f"unknown benchmark {what!r}")
    report(f"fremen-nav bench {what}{' (quick)' if quick else ''}", what, figures, json_path)
    return 0

