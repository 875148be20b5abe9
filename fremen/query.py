"""The ``{ns}/map/predict`` query: its parameters, checked before any prediction is made.

``?t=<time>;model=fremen|averaged|static;order=<m>``: ``t`` is ``now`` (the default: the
robot's clock), Unix seconds or ISO 8601; ``model`` selects eq. (3) (``fremen``), the
mean μ alone (``averaged``, order 0 without persistence) or the first map seen
(``static``); ``order`` is m of eq. (3). Anything else is refused with the reason, which
the map server sends back as the query's error reply.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal

Model = Literal["fremen", "averaged", "static"]
MODELS: tuple[Model, ...] = ("fremen", "averaged", "static")
PARAMETERS = ("t", "model", "order")
#: CDR stamps carry int32 seconds, and a reply is stamped with t.
MAX_T_S = float(2**31 - 1)
MAX_ORDER = 64


class QueryError(ValueError):
    """A predict query's parameter is unknown or invalid; the message says which and why."""


@dataclass(frozen=True)
class PredictQuery:
    """A validated query: Unix time ``t_s``, the model, and m (None: the grid's default)."""

    t_s: float
    model: Model = "fremen"
    order: int | None = None


def parse_predict(
    params: Mapping[str, str],
    now_s: float | None,
    parse_time: Callable[[str], float],
) -> PredictQuery:
    """Validate a predict query's parameters.

    Args:
        params: the selector's parameters, e.g. ``{"t": "1458518400", "order": "2"}``.
        now_s: the robot's clock (s), or None while a sim-time node has heard no clock.
        parse_time: turns a time's text into Unix seconds (the stack's one parser).

    Raises:
        QueryError: naming the parameter and what is wrong with it.
    """
    unknown = sorted(set(params) - set(PARAMETERS))
    if unknown:
        raise QueryError(f"unknown parameter(s) {unknown}: use {', '.join(PARAMETERS)}")
    text = params.get("t", "").strip()
    if text.lower() in ("", "now"):
        if now_s is None:
            raise QueryError("t=now, but no clock has been heard yet: give t explicitly")
        t = now_s
    else:
        try:
            t = parse_time(text)
        except ValueError as exc:
            raise QueryError(f"t: {exc}") from None
    if not (math.isfinite(t) and -MAX_T_S <= t <= MAX_T_S):
        raise QueryError(f"t must be a finite Unix time within int32 seconds, got {text!r}")
    model = params.get("model", "fremen").strip() or "fremen"
    if model not in MODELS:
        raise QueryError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    order: int | None = None
    raw = params.get("order", "").strip()
    if raw:
        try:
            order = int(raw)
        except ValueError:
            raise QueryError(f"order must be an integer, got {raw!r}") from None
        if not 0 <= order <= MAX_ORDER:
            raise QueryError(f"order must be within 0..{MAX_ORDER}, got {order}")
    return PredictQuery(t, model, order)
