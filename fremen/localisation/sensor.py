"""Laser sensor models of the particle filter, behind one seam: :class:`SensorModel`.

A model weighs every particle by one scan, all particles × beams in one array operation.
Two are built in, chosen by name in :attr:`SensorModelConfig.model` (as Nav2 chooses its
plugins by name):

* ``"likelihood_field"``: Probabilistic Robotics (PR) Table 6.3,
  ``likelihood_field_range_finder_model``, scored on the precomputed distance field of
  :mod:`fremen.localisation.likelihood` through a per-distance lookup table;
* ``"beam"``: PR Table 6.1, ``beam_range_finder_model``, which ray-casts the expected
  range of every beam from every particle (slower; it models short and max-range
  readings).

A third model is one class with a ``log_likelihood`` method and a constructor taking the
:class:`SensorModelConfig`, plus one :func:`register_sensor_model` call.

Frames: particles are base_link poses (x_m, y_m, yaw_rad) in the map frame; the laser pose
in a :class:`~fremen.localisation.common.LaserScan` is the laser in base_link.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from fremen.localisation.common import FloatArray, LaserScan, evenly_thinned
from fremen.localisation.likelihood import LikelihoodField, endpoint_d2, raycast

__all__ = [
    "BeamModel",
    "Combine",
    "LikelihoodFieldModel",
    "SensorModel",
    "SensorModelConfig",
    "combine_terms",
    "laser_in_grid",
    "make_sensor_model",
    "register_sensor_model",
    "select_beams",
    "sensor_model_names",
]

Combine = Literal["nav2", "product"]


@dataclass(frozen=True)
class SensorModelConfig:
    """The laser model (nav2_amcl ``laser_*`` parameters, same defaults).

    Attributes:
        model: the registered model's name: ``"likelihood_field"`` (PR Table 6.3) or
            ``"beam"`` (PR Table 6.1) unless more are registered.
        z_hit, z_rand: mixture weights of the Gaussian hit term and the uniform term.
        z_short, z_max: beam model only: unexpected-obstacle and max-range weights.
        sigma_hit_m: standard deviation of the hit term in metres.
        lambda_short_per_m: beam model only: rate of the short-reading exponential.
        max_beams: beams used per update, evenly spaced among the usable ones.
        combine: how beams combine into a particle's likelihood. ``"nav2"`` is nav2's
            1 + Σ p³, which is robust to unmodelled obstacles but not a probability;
            ``"product"`` is PR's Π p, taken in log space and raised to
            ``product_exponent`` to soften the independence assumption between beams.
        product_exponent: exponent on the beam product (1 = textbook).
        beam_skip_distance_m, beam_skip_threshold, beam_skip_error_threshold: likelihood
            field only, nav2's beam skipping: a beam whose endpoint lies farther than the
            distance from every obstacle for all but ``beam_skip_threshold`` of the
            particles is left out (it hit something the map does not have: a door shut
            since the map was predicted, a person), unless more than
            ``beam_skip_error_threshold`` of the beams would be (then the map, not the
            world, is off, and every beam counts). A skip distance of 0 turns it off. The
            measurement quality that Augmented MCL watches counts every beam, and the
            filter turns skipping off while it recovers, so that a kidnapping is seen
            and the particles injected where the robot really is can win.
    """

    model: str = "likelihood_field"
    z_hit: float = 0.5
    z_rand: float = 0.5
    z_short: float = 0.05
    z_max: float = 0.05
    sigma_hit_m: float = 0.2
    lambda_short_per_m: float = 0.1
    max_beams: int = 60
    combine: Combine = "nav2"
    product_exponent: float = 1.0
    beam_skip_distance_m: float = 0.0
    beam_skip_threshold: float = 0.3
    beam_skip_error_threshold: float = 0.9

    def __post_init__(self) -> None:
        if self.model not in _MODELS:
            raise ValueError(
                f"unknown sensor model {self.model!r} (registered: {', '.join(sensor_model_names())})"
            )
        if self.combine not in ("nav2", "product"):
            raise ValueError(f"combine must be 'nav2' or 'product', got {self.combine}")
        if not (self.sigma_hit_m > 0 and math.isfinite(self.sigma_hit_m)):
            raise ValueError("sigma_hit_m must be > 0")
        if self.max_beams < 1:
            raise ValueError("max_beams must be >= 1")
        weights = (self.z_hit, self.z_rand, self.z_short, self.z_max)
        if any(not (math.isfinite(w) and w >= 0) for w in weights) or self.z_hit + self.z_rand <= 0:
            raise ValueError("mixture weights must be >= 0 and z_hit + z_rand > 0")
        if not (self.product_exponent > 0):
            raise ValueError("product_exponent must be > 0")


class SensorModel(Protocol):
    """p(z | x, m) for every particle x, given the map's likelihood field m."""

    def log_likelihood(
        self, field_: LikelihoodField, particles: FloatArray, scan: LaserScan,
        skip_beams: bool = True,
    ) -> tuple[FloatArray, FloatArray] | None:
        """Per particle, (N,) each: the log-likelihood of ``scan`` up to a constant, and
        the measurement's quality for Augmented MCL's w_slow / w_fast averages (PR
        Table 8.3), a positive likelihood-like number. None if the scan has no usable
        beam for this model. ``skip_beams`` allows a model's beam skipping (the filter
        turns it off while it recovers)."""
        ...


SensorModelFactory = Callable[[SensorModelConfig], SensorModel]
_MODELS: dict[str, SensorModelFactory] = {}


def register_sensor_model(name: str, factory: SensorModelFactory) -> None:
    """Make ``factory(config)`` available as ``SensorModelConfig(model=name)``."""
    if name in _MODELS and _MODELS[name] is not factory:
        raise ValueError(f"sensor model {name!r} is already registered")
    _MODELS[name] = factory


def sensor_model_names() -> tuple[str, ...]:
    return tuple(sorted(_MODELS))


def make_sensor_model(config: SensorModelConfig) -> SensorModel:
    """The registered model ``config.model``, built with ``config``."""
    return _MODELS[config.model](config)


# --------------------------------------------------------------------------- shared steps
def select_beams(scan: LaserScan, max_beams: int, keep_no_return: bool) -> tuple[FloatArray, FloatArray]:
    """Usable beams, thinned evenly to ``max_beams``: (ranges_m, bearings_rad).

    Beams with a return are usable; with ``keep_no_return`` so are max-range readings,
    clamped to range_max.
    """
    if not scan.usable() or scan.size == 0:
        return np.zeros(0), np.zeros(0)
    mask = scan.hit_mask()
    if keep_no_return:
        mask = mask | scan.no_return_mask()
    idx = np.flatnonzero(mask)
    if idx.size > max_beams:
        idx = idx[evenly_thinned(idx.size, max_beams)]
    ranges = np.minimum(scan.ranges_m[idx], scan.range_max_m)
    return ranges, scan.angles_rad()[idx]


def laser_in_grid(
    field_: LikelihoodField, particles: FloatArray, scan: LaserScan
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The laser's pose for every particle in the grid frame: x and y in cells, yaw in rad."""
    geo = field_.geometry
    g = geo.to_grid_frame(particles)
    lx, ly, lyaw = scan.laser_pose
    c, s = np.cos(g[:, 2]), np.sin(g[:, 2])
    inv = 1.0 / geo.resolution_m
    gx = g[:, 0] + (c * lx - s * ly) * inv
    gy = g[:, 1] + (s * lx + c * ly) * inv
    return gx, gy, g[:, 2] + lyaw


def beam_terms(pz: npt.ArrayLike, config: SensorModelConfig) -> npt.NDArray[np.float64]:
    """Per-beam terms of :func:`combine_terms` from per-beam likelihoods pz."""
    p = np.asarray(pz, dtype=np.float64)
    return p**3 if config.combine == "nav2" else np.log(np.maximum(p, 1e-300))


def combine_terms(
    terms: npt.NDArray[np.floating], config: SensorModelConfig
) -> tuple[FloatArray, FloatArray]:
    """(log-likelihood, measurement quality) from (N, B) per-beam terms.

    ``terms`` are pz³ for the nav2 combination and log pz for the product. The quality is
    nav2's 1 + Σ pz³, or the per-beam geometric mean of pz for the product (the product
    itself underflows and scales with the beam count).
    """
    s = np.asarray(np.sum(terms, axis=1, dtype=np.float64), dtype=np.float64)
    if config.combine == "nav2":
        total = 1.0 + s
        return np.log(total), total
    return config.product_exponent * s, np.asarray(np.exp(s / terms.shape[1]), dtype=np.float64)


# --------------------------------------------------------------------------- the models
class LikelihoodFieldModel:
    """PR Table 6.3: each beam endpoint scores by its distance d to the nearest obstacle,
    pz = z_hit·exp(−d²/2σ²) + z_rand/range_max (nav2's unnormalised Gaussian)."""

    def __init__(self, config: SensorModelConfig) -> None:
        self.config = config
        self._lut_cache: tuple[int, float, float, npt.NDArray[np.float64]] | None = None

    def _lut(self, field_: LikelihoodField, range_max_m: float) -> npt.NDArray[np.float64]:
        """The combine terms per squared cell distance 0..K², cached per field shape."""
        k = field_.max_cells
        res = field_.geometry.resolution_m
        cache = self._lut_cache
        if cache is not None and cache[:3] == (k, res, range_max_m):
            return cache[3]
        sc = self.config
        d2_m = np.arange(k * k + 1, dtype=np.float64) * res * res
        pz = sc.z_hit * np.exp(-d2_m / (2.0 * sc.sigma_hit_m**2)) + sc.z_rand / range_max_m
        lut = beam_terms(pz, sc)
        self._lut_cache = (k, res, range_max_m, lut)
        return lut

    def log_likelihood(
        self, field_: LikelihoodField, particles: FloatArray, scan: LaserScan,
        skip_beams: bool = True,
    ) -> tuple[FloatArray, FloatArray] | None:
        ranges, angles = select_beams(scan, self.config.max_beams, keep_no_return=False)
        if ranges.size == 0:
            return None
        gx, gy, gyaw = laser_in_grid(field_, particles, scan)
        r_cells = ranges / field_.geometry.resolution_m
        # cos(θ + a) = cos θ cos a − sin θ sin a: N + B trig calls instead of N·B, and
        # float32 halves the memory traffic of the N × B arrays.
        bx = (r_cells * np.cos(angles)).astype(np.float32)[None, :]
        by = (r_cells * np.sin(angles)).astype(np.float32)[None, :]
        c = np.cos(gyaw).astype(np.float32)[:, None]
        s = np.sin(gyaw).astype(np.float32)[:, None]
        ex = c * bx
        ex -= s * by
        ex += gx.astype(np.float32)[:, None]
        ey = s * bx
        ey += c * by
        ey += gy.astype(np.float32)[:, None]
        d2 = endpoint_d2(field_, ex, ey)
        terms = self._lut(field_, scan.range_max_m)[d2]
        skip = self.config.beam_skip_distance_m
        if skip > 0 and skip_beams:
            far2 = (skip / field_.geometry.resolution_m) ** 2
            agree = np.mean(d2 <= far2, axis=0)  # per beam: the share of particles it fits
            keep = agree >= self.config.beam_skip_threshold
            if 0 < keep.sum() and (1.0 - keep.mean()) <= self.config.beam_skip_error_threshold:
                # The quality still counts every beam: a kidnapping must show in it.
                logp, _ = combine_terms(terms[:, keep], self.config)
                _, quality = combine_terms(terms, self.config)
                return logp, quality
        return combine_terms(terms, self.config)


class BeamModel:
    """PR Table 6.1: each beam against the range ray-cast from the particle, a mixture of
    a Gaussian hit, an exponential short reading, a max-range spike and a uniform term.
    It keeps max-range readings, which its z_max term explains."""

    def __init__(self, config: SensorModelConfig) -> None:
        self.config = config

    def log_likelihood(
        self, field_: LikelihoodField, particles: FloatArray, scan: LaserScan,
        skip_beams: bool = True,
    ) -> tuple[FloatArray, FloatArray] | None:
        ranges, angles = select_beams(scan, self.config.max_beams, keep_no_return=True)
        if ranges.size == 0:
            return None
        gx, gy, gyaw = laser_in_grid(field_, particles, scan)
        sc = self.config
        rmax = scan.range_max_m
        origins = np.stack(
            [
                np.broadcast_to(gx[:, None], (gx.size, ranges.size)),
                np.broadcast_to(gy[:, None], (gy.size, ranges.size)),
            ],
            axis=-1,
        )
        expected = raycast(field_, origins, gyaw[:, None] + angles[None, :], rmax)
        z = ranges[None, :]
        pz = sc.z_hit * np.exp(-((z - expected) ** 2) / (2.0 * sc.sigma_hit_m**2))
        short = z < expected
        pz = pz + np.where(
            short, sc.z_short * sc.lambda_short_per_m * np.exp(-sc.lambda_short_per_m * z), 0.0
        )
        at_max = z >= rmax
        pz = pz + np.where(at_max, sc.z_max, sc.z_rand / rmax)
        return combine_terms(beam_terms(pz, sc), sc)


register_sensor_model("likelihood_field", LikelihoodFieldModel)
register_sensor_model("beam", BeamModel)
