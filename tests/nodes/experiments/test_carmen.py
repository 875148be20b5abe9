"""A short, subsampled run of the real-data accuracy experiment on ACES."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nodes.experiments.carmen import (
    figure_value,
    relative_errors,
    run_carmen_experiment,
    synthesise_odometry,
)
from tests.helpers import ACES, needs_aces


def test_relative_errors_and_odometry_model() -> None:
    ref = np.array([[0.5 * i, 0.0, 0.0] for i in range(10)])
    t, r = relative_errors(ref, ref)
    assert t.size == 8 and np.all(t == 0) and np.all(r == 0)
    odo = synthesise_odometry(
        ref, np.random.default_rng(0), trans_noise=0.0, rot_per_m_rad=0.0, rot_noise=0.0
    )
    np.testing.assert_allclose(odo, ref - ref[0], atol=1e-12)
    noisy = synthesise_odometry(ref, np.random.default_rng(0))
    assert not np.allclose(noisy, odo)


def test_needs_poses(tmp_path: Path) -> None:
    p = tmp_path / "empty.log"
    p.write_text("ODOM 0 0 0 0 0 0 1 h 1\n")
    with pytest.raises(ValueError):
        run_carmen_experiment(p)


@needs_aces
def test_aces_short_run() -> None:
    res = run_carmen_experiment(ACES, rng_seed=1, max_scans=120, run_bootstrap=True)
    assert res["scans"] == 120
    names = {f["name"] for f in res["figures"]}
    assert (
        "localiser position RMSE" in names
        and "bootstrap mean relative translational error (1 m)" in names
    )
    assert figure_value(res, "localiser position RMSE") < 0.08
    assert figure_value(res, "bootstrap mean relative translational error (1 m)") < 0.15
    assert all({"name", "value", "unit", "target"} <= set(f) for f in res["figures"])
