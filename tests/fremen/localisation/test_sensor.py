"""The sensor-model seam: models chosen by name, a third one registered, the field model
against a direct reading of PR Table 6.3."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fremen.localisation import (
    LaserScan,
    MclConfig,
    MonteCarloLocaliser,
    SensorModelConfig,
    build_likelihood_field,
    compose,
    make_sensor_model,
    register_sensor_model,
    sensor_model_names,
)
from fremen.localisation.common import FloatArray
from fremen.localisation.likelihood import LikelihoodField
from fremen.localisation.sensor import BeamModel, LikelihoodFieldModel

from .conftest import room_geometry, room_grid, room_scan

FIELD = build_likelihood_field(room_grid(), room_geometry())
TRUE = np.array([3.1, 3.2, 0.4])


def test_built_in_models_are_chosen_by_name() -> None:
    assert {"likelihood_field", "beam"} <= set(sensor_model_names())
    assert isinstance(make_sensor_model(SensorModelConfig()), LikelihoodFieldModel)
    assert isinstance(make_sensor_model(SensorModelConfig(model="beam")), BeamModel)


def test_an_unknown_model_is_refused_naming_the_registered_ones() -> None:
    with pytest.raises(ValueError, match="unknown sensor model 'sonar'.*beam, likelihood_field"):
        SensorModelConfig(model="sonar")


class _NearPoint:
    """A toy third model: the likelihood falls with the distance from one point."""

    def __init__(self, config: SensorModelConfig) -> None:
        self.sigma_m = config.sigma_hit_m

    def log_likelihood(
        self, field_: LikelihoodField, particles: FloatArray, scan: LaserScan,
        skip_beams: bool = True,
    ) -> tuple[FloatArray, FloatArray] | None:
        d2 = np.sum((particles[:, :2] - TRUE[:2]) ** 2, axis=1)
        logp = -d2 / (2 * self.sigma_m**2)
        return logp, np.exp(logp)


def test_a_third_model_is_one_class_and_one_registration() -> None:
    register_sensor_model("test_near_point", _NearPoint)
    register_sensor_model("test_near_point", _NearPoint)  # the same again is harmless
    with pytest.raises(ValueError, match="already registered"):
        register_sensor_model("test_near_point", LikelihoodFieldModel)
    mcl = MonteCarloLocaliser(
        FIELD, MclConfig(sensor=SensorModelConfig(model="test_near_point", sigma_hit_m=0.1)),
        np.random.default_rng(0))
    mcl.set_particles(TRUE + np.array([[1.0, 0, 0], [0, 0, 0], [0, 0.5, 0]]))
    assert mcl.correct(room_scan(TRUE))
    assert int(np.argmax(mcl.weights)) == 1


def _table_6_3(field_: LikelihoodField, particles: FloatArray, scan: LaserScan,
               cfg: SensorModelConfig, beams: np.ndarray) -> FloatArray:
    """PR Table 6.3 beam by beam and particle by particle, in float64."""
    geo = field_.geometry
    d2_cells = field_.d2_cells.astype(np.float64)
    k2 = float(field_.max_cells**2)
    out = np.zeros(particles.shape[0])
    for i, p in enumerate(particles):
        laser = compose(p, np.asarray(scan.laser_pose))
        total = 0.0
        for b in beams:
            r, a = float(scan.ranges_m[b]), float(scan.angles_rad()[b])
            end = compose(laser, np.array([r * math.cos(a), r * math.sin(a), 0.0]))
            g = geo.to_grid_frame(end)
            col, row = math.floor(g[0]), math.floor(g[1])
            inside = 0 <= row < geo.height and 0 <= col < geo.width
            d2 = d2_cells[row, col] if inside else k2
            pz = cfg.z_hit * math.exp(-d2 * geo.resolution_m**2 / (2 * cfg.sigma_hit_m**2)) \
                + cfg.z_rand / scan.range_max_m
            total += pz**3 if cfg.combine == "nav2" else math.log(pz)
        out[i] = math.log(1.0 + total) if cfg.combine == "nav2" else cfg.product_exponent * total
    return out


@pytest.mark.parametrize("combine", ["nav2", "product"])
def test_field_model_is_table_6_3(combine: str) -> None:
    base = room_scan(TRUE, n_beams=40)
    scan = LaserScan(base.ranges_m, base.angle_min_rad, base.angle_increment_rad,
                     base.range_min_m, base.range_max_m, (0.15, 0.05, 0.1))
    cfg = SensorModelConfig(combine=combine, product_exponent=0.3, max_beams=1000)  # type: ignore[arg-type]
    rng = np.random.default_rng(4)
    particles = TRUE + rng.normal(0.0, [0.5, 0.5, 0.2], (12, 3))
    scored = LikelihoodFieldModel(cfg).log_likelihood(FIELD, particles, scan)
    assert scored is not None
    beams = np.flatnonzero(scan.hit_mask())
    np.testing.assert_allclose(scored[0], _table_6_3(FIELD, particles, scan, cfg, beams),
                               rtol=1e-5, atol=1e-6)


def test_only_the_beam_model_uses_max_range_readings() -> None:
    angles = np.linspace(-1.0, 1.0, 30)
    blind = LaserScan.from_ranges(np.full(30, np.inf), angles[0], angles[1] - angles[0], 0.05, 8.0)
    particles = TRUE[None, :]
    assert LikelihoodFieldModel(SensorModelConfig()).log_likelihood(FIELD, particles, blind) is None
    scored = BeamModel(SensorModelConfig(model="beam")).log_likelihood(FIELD, particles, blind)
    assert scored is not None and np.all(np.isfinite(scored[0]))


def test_beam_skipping_leaves_out_beams_that_fit_no_particle() -> None:
    """A wall the map lacks 0.5 m in front of the laser: with beam skipping its beams
    drop out, and the particles are scored on the rest alone."""
    import numpy as np

    from fremen.localisation.common import LaserScan, MapGeometry
    from fremen.localisation.likelihood import build_likelihood_field
    from fremen.localisation.sensor import SensorModelConfig, make_sensor_model

    grid = np.zeros((80, 80), np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    geo = MapGeometry(grid.shape, 0.05)
    field = build_likelihood_field(grid, geo)
    angles = np.linspace(-np.pi, np.pi, 72, endpoint=False)
    ranges = np.full(angles.size, 1.95)  # the robot at the centre of a 4 m box: ~walls
    ranges[np.abs(angles) < 0.3] = 0.5  # ... and a shut door straight ahead
    scan = LaserScan.from_ranges(ranges, angles[0], angles[1] - angles[0], 0.05, 10.0)
    particles = np.array([[2.0, 2.0, 0.0], [2.05, 2.0, 0.0], [2.0, 2.05, 0.0]])
    cfg = dict(sigma_hit_m=0.2, max_beams=72, combine="product", product_exponent=1.0)
    plain = make_sensor_model(SensorModelConfig(**cfg)).log_likelihood(field, particles, scan)
    skip = make_sensor_model(SensorModelConfig(**cfg, beam_skip_distance_m=0.3)
                             ).log_likelihood(field, particles, scan)
    assert plain is not None and skip is not None
    # The unexplained beams weigh on every particle without skipping; skipped, less so.
    assert np.all(skip[0] > plain[0])
