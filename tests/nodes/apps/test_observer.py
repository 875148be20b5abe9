"""The observer's pure parts: the bumper's contacts from a stream of base states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
from hypothesis import given
from hypothesis import strategies as st

from nodes.apps.demo import DemoConfig, summary_figures
from nodes.apps.observer import BumpLog


def test_a_latched_contact_repeated_by_the_base_is_one_bump() -> None:
    log = BumpLog()
    # The base repeats its state at 10 Hz: released, a contact latched for 0.3 s,
    # released, a second contact while the patrol returns.
    for t, pressed, phase in [(0.0, False, 2), (0.1, True, 2), (0.2, True, 2), (0.3, True, 2),
                              (0.4, False, 2), (0.5, False, 3), (0.6, True, 3), (0.7, True, 3)]:
        log.on_state(t, pressed, phase)
    assert log.onsets == [(0.1, 2), (0.6, 3)]


def test_a_first_state_that_is_pressed_is_a_bump() -> None:
    log = BumpLog()
    log.on_state(5.0, True, 0)
    log.on_state(5.1, True, 0)
    assert log.onsets == [(5.0, 0)]


@given(st.lists(st.booleans(), max_size=60))
def test_bumps_are_the_rising_edges(pressed: list[bool]) -> None:
    log = BumpLog()
    for i, p in enumerate(pressed):
        log.on_state(float(i), p, 2)
    rising = [i for i, p in enumerate(pressed) if p and (i == 0 or not pressed[i - 1])]
    assert [int(t) for t, _ in log.onsets] == rising


class _NoErrors:
    def errors_between(self, t0: float, t1: float) -> npt.NDArray[np.float64]:
        return np.zeros(0)

    def real_time_factor(self) -> float:
        return 12.0


def test_the_summary_counts_every_patrols_contacts() -> None:
    rows = [{"patrol": 1, "start": 0.0, "end": 1.0, "missed": 0, "docked": True,
             "map_accepted": True, "bumps": 2},
            {"patrol": 2, "start": 2.0, "end": 3.0, "missed": 0, "docked": True,
             "map_accepted": True, "bumps": 1}]
    figs = {f.name: f for f in summary_figures(DemoConfig(out=Path("x")), rows, _NoErrors(),  # type: ignore[arg-type]
                                               {})}
    assert figs["bumper contacts while patrolling"].value == 3.0
