"""The predict query's parameters: accepted forms and every refusal, with its reason."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fremen.query import PredictQuery, QueryError, parse_predict


def _parse(params: dict[str, str], now: float | None = 100.0) -> PredictQuery:
    return parse_predict(params, now, float)


def test_defaults_are_now_fremen_and_the_grids_order() -> None:
    assert _parse({}) == PredictQuery(100.0, "fremen", None)
    assert _parse({"t": "now"}) == PredictQuery(100.0, "fremen", None)


def test_all_parameters() -> None:
    assert _parse({"t": "1458518400", "model": "averaged", "order": "3"}) == PredictQuery(
        1458518400.0, "averaged", 3)


@pytest.mark.parametrize(("params", "reason"), [
    ({"when": "1"}, "unknown parameter"),
    ({"t": "soon"}, "t:"),
    ({"t": "nan"}, "finite"),
    ({"t": "3e9"}, "int32"),
    ({"model": "magic"}, "model must be"),
    ({"order": "two"}, "order must be an integer"),
    ({"order": "-1"}, "order must be within"),
    ({"order": "1000"}, "order must be within"),
])
def test_refusals_name_the_parameter(params: dict[str, str], reason: str) -> None:
    with pytest.raises(QueryError, match=reason):
        _parse(params)


def test_now_needs_a_clock() -> None:
    with pytest.raises(QueryError, match="no clock"):
        _parse({}, now=None)


@given(st.dictionaries(st.text(max_size=8), st.text(max_size=12), max_size=4))
def test_any_parameters_give_a_query_or_a_query_error(params: dict[str, str]) -> None:
    try:
        q = _parse(params)
    except QueryError:
        return
    assert q.model in ("fremen", "averaged", "static")
