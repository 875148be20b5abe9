"""Temporal models of one binary state s(t) ∈ [0, 1] that compete with FreMEn.

Both project time onto circles, one per chosen period T, x(t) = (cos 2πt/T, sin 2πt/T)
for each T (the *hypertime* of Krajník et al., "Warped Hypertime Representations for
Long-Term Autonomy of Mobile Robots", RA-L 2019), and model where in that space the
state was 1 and where it was 0; the prediction is the share of 1s there:

* :class:`HyperTimeGmm` is that paper's model: the periods are picked one at a time as
  the strongest component of the current model's residual (the FreMEn spectrum of
  s − p over Ω), and the two classes are each modelled by a Gaussian mixture, so that
  p(t) = n₁ f₁(x) / (n₁ f₁(x) + n₀ f₀(x)).
* :class:`PeriodicKde` replaces the mixtures by kernel densities on the circles of the day
  and the week (von Mises kernels), which makes p(t) a kernel-weighted average of the
  training states at similar times of day and week (Nadaraya-Watson); older samples
  can be down-weighted with a forgetting time, and a pseudo-count pulls sparse phases
  towards the overall mean.

Times are Unix seconds; both models are fitted once, in batch, and are deterministic
(the mixture's initialisation takes a ``numpy.random.Generator``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

DAY_S = 86400.0
WEEK_S = 7 * DAY_S

FloatArray = npt.NDArray[np.float64]


def _as_series(times_s: npt.ArrayLike, states: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    s = np.asarray(states, dtype=np.float64).reshape(-1)
    if t.size != s.size:
        raise ValueError(f"{t.size} times but {s.size} states")
    if t.size == 0:
        raise ValueError("no samples to fit")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(s))):
        raise ValueError("times and states must be finite")
    return t, np.clip(s, 0.0, 1.0)


def hypertime(times_s: npt.ArrayLike, periods_s: Sequence[float]) -> FloatArray:
    """(N, 2·len(periods)) projection of times onto one unit circle per period."""
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if not periods_s:
        return np.zeros((t.size, 0))
    w = 2.0 * np.pi / np.asarray(periods_s, dtype=np.float64)
    # Phases are taken modulo each period in float64 before the cosine, so that Unix
    # times of 1.5e9 s lose no precision at short periods.
    ph = np.mod(t[:, None], np.asarray(periods_s)[None, :]) * w[None, :]
    out = np.empty((t.size, 2 * len(periods_s)))
    out[:, 0::2] = np.cos(ph)
    out[:, 1::2] = np.sin(ph)
    return out


def strongest_period(times_s: FloatArray, residual: FloatArray,
                     candidates_s: Sequence[float], exclude: Sequence[float] = ()) -> float:
    """The candidate period with the largest |Σ r·e^{−jωt}| / n (FreMEn's spectrum, §IV)."""
    cand = np.asarray([p for p in candidates_s if p not in set(exclude)], dtype=np.float64)
    if cand.size == 0:
        raise ValueError("no candidate period left")
    r = residual - residual.mean()
    spec = np.zeros(cand.size, dtype=np.complex128)
    # In chunks of samples: months of minute samples × 168 periods would be gigabytes.
    for lo in range(0, times_s.size, 8192):
        t, rc = times_s[lo:lo + 8192], r[lo:lo + 8192]
        ph = np.mod(t[:, None], cand[None, :]) * (2.0 * np.pi / cand)[None, :]
        spec += rc @ np.cos(ph) - 1j * (rc @ np.sin(ph))
    return float(cand[int(np.argmax(np.abs(spec)))])


# ---------------------------------------------------------------------- mixtures
@dataclass(frozen=True, eq=False)
class GaussianMixture:
    """A fitted Gaussian mixture: weights (K,), means (K, D), covariances (K, D, D)."""

    weights: FloatArray
    means: FloatArray
    covariances: FloatArray

    def log_density(self, x: FloatArray) -> FloatArray:
        """log f(x) for points (N, D)."""
        return _logsumexp(self._log_components(x), axis=1)

    def _log_components(self, x: FloatArray) -> FloatArray:
        k, d = self.means.shape
        chol = np.linalg.cholesky(self.covariances)
        out = np.empty((x.shape[0], k))
        for j in range(k):  # K is a handful; each term is vectorised over the points.
            z = np.linalg.solve(chol[j], (x - self.means[j]).T)
            logdet = 2.0 * np.sum(np.log(np.diag(chol[j])))
            out[:, j] = (math.log(self.weights[j]) - 0.5 * np.sum(z * z, axis=0)
                         - 0.5 * (logdet + d * math.log(2 * math.pi)))
        return out


def _logsumexp(a: FloatArray, axis: int) -> FloatArray:
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    return np.asarray(np.log(np.sum(np.exp(a - top), axis=axis)) + np.squeeze(top, axis),
                      dtype=np.float64)


def fit_gmm(x: FloatArray, k: int, rng: np.random.Generator, *, iterations: int = 60,
            reg: float = 1e-3, tol: float = 1e-5) -> GaussianMixture:
    """Expectation-maximisation for a K-component full-covariance mixture.

    Initialised by k-means++ seeding; ``reg`` is added to every covariance's diagonal,
    which matters on hypertime, where the points lie on circles and a cluster on a short
    arc has almost no radial spread.
    """
    n, d = x.shape
    k = max(1, min(int(k), n))
    centres = [x[int(rng.integers(n))]]
    for _ in range(1, k):
        d2 = np.min([np.sum((x - c) ** 2, axis=1) for c in centres], axis=0)
        total = float(d2.sum())
        idx = int(rng.integers(n)) if total <= 0 else int(rng.choice(n, p=d2 / total))
        centres.append(x[idx])
    means = np.array(centres)
    d2 = np.stack([np.sum((x - c) ** 2, axis=1) for c in means], axis=1)
    resp = np.zeros((n, k))
    resp[np.arange(n), np.argmin(d2, axis=1)] = 1.0
    eye = np.eye(d)
    prev = -np.inf
    gmm = None
    for _ in range(iterations):
        nk = resp.sum(axis=0) + 1e-10
        weights = nk / n
        means = (resp.T @ x) / nk[:, None]
        covs = np.empty((k, d, d))
        for j in range(k):
            dev = x - means[j]
            covs[j] = (resp[:, j, None] * dev).T @ dev / nk[j] + reg * eye
        gmm = GaussianMixture(weights, means, covs)
        logc = gmm._log_components(x)
        ll = _logsumexp(logc, axis=1)
        resp = np.exp(logc - ll[:, None])
        mean_ll = float(ll.mean())
        if mean_ll - prev < tol:
            break
        prev = mean_ll
    assert gmm is not None
    return gmm


@dataclass(frozen=True)
class HyperTimeGmmConfig:
    """Warped hypertime (Krajník et al. 2019).

    Attributes:
        n_periods: circles of hypertime (periods picked greedily from ``candidates_s``).
        clusters: Gaussian components per class.
        reg: added to each covariance's diagonal (hypertime points lie on circles, so a
            cluster on a short arc has almost no radial spread without it); larger
            values give smoother, less confident predictions.
        candidates_s: the periods to pick from (default: the week and its 168 hourly
            harmonics, the FreMEn reference's Ω).
        max_points: per class, at most this many samples fit the mixture (an even
            thinning; minute samples of a door are strongly correlated).
    """

    n_periods: int = 2
    clusters: int = 3
    reg: float = 1e-2
    candidates_s: tuple[float, ...] = tuple(WEEK_S / k for k in range(1, 169))
    max_points: int = 4000

    def __post_init__(self) -> None:
        if self.n_periods < 1 or self.clusters < 1 or self.max_points < 10:
            raise ValueError("n_periods, clusters >= 1 and max_points >= 10 required")
        if not self.reg > 0:
            raise ValueError("reg must be > 0")


@dataclass(frozen=True, eq=False)
class _Stage:
    periods_s: tuple[float, ...]
    free: GaussianMixture | None
    occupied: GaussianMixture | None
    log_prior_free: float
    log_prior_occupied: float


class HyperTimeGmm:
    """Fit with :meth:`fit`; :meth:`predict` gives p(s = 1 | t) in [0, 1].

    The fit keeps the model after each added circle, so ``predict(t, n_periods=k)``
    gives the k-circle model for every k ≤ ``config.n_periods`` from one fit.
    """

    def __init__(self, config: HyperTimeGmmConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._stages: list[_Stage] = []

    @property
    def periods_s(self) -> tuple[float, ...]:
        """The chosen periods, in the order they were picked."""
        return self._stages[-1].periods_s if self._stages else ()

    def fit(self, times_s: npt.ArrayLike, states: npt.ArrayLike) -> HyperTimeGmm:
        t, s = _as_series(times_s, states)
        self._stages = []
        periods: list[float] = []
        pred = np.full(t.size, s.mean())
        for _ in range(self.config.n_periods):
            periods.append(strongest_period(t, s - pred, self.config.candidates_s, periods))
            self._stages.append(self._fit_classes(t, s, tuple(periods)))
            pred = self.predict(t)
        return self

    def _fit_classes(self, t: FloatArray, s: FloatArray, periods: tuple[float, ...]) -> _Stage:
        x = hypertime(t, periods)
        cfg = self.config
        mixes: list[GaussianMixture | None] = []
        priors = []
        # A fractional state counts towards both classes by its weight in the priors;
        # the mixtures take the samples nearer each class.
        for cls_w, members in ((1.0 - s, s < 0.5), (s, s >= 0.5)):
            mass = float(cls_w.sum())
            priors.append(math.log(mass) if mass > 0 else -math.inf)
            idx = np.flatnonzero(members)
            if idx.size < 2:
                mixes.append(None)
                continue
            if idx.size > cfg.max_points:
                idx = idx[np.round(np.linspace(0, idx.size - 1, cfg.max_points)).astype(np.intp)]
            mixes.append(fit_gmm(x[idx], cfg.clusters, self._rng, reg=cfg.reg))
        return _Stage(periods, mixes[0], mixes[1], priors[0], priors[1])

    def predict(self, times_s: npt.ArrayLike, n_periods: int | None = None) -> FloatArray:
        if not self._stages:
            raise ValueError("fit the model first")
        k = len(self._stages) if n_periods is None else int(n_periods)
        if not 1 <= k <= len(self._stages):
            raise ValueError(f"n_periods must lie in 1..{len(self._stages)}, got {n_periods}")
        st = self._stages[k - 1]
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        if st.occupied is None or st.free is None:
            return np.full(t.size, 0.0 if st.occupied is None else 1.0)
        x = hypertime(t, st.periods_s)
        l1 = st.log_prior_occupied + st.occupied.log_density(x)
        l0 = st.log_prior_free + st.free.log_density(x)
        return np.asarray(1.0 / (1.0 + np.exp(np.clip(l0 - l1, -700, 700))), dtype=np.float64)


# ---------------------------------------------------------------------- kernel density
@dataclass(frozen=True)
class PeriodicKdeConfig:
    """Kernel density of the states on the circles of the day and the week.

    Attributes:
        kappa_day: von Mises concentration on the day's circle (σ ≈ 1 d / (2π √κ)).
        kappa_week: concentration on the week's circle; 0 pools all days alike, large
            values keep to the same weekday.
        forget_s: samples older than the newest by Δ weigh exp(−Δ / forget_s)
            (``math.inf``: all alike).
        prior_count: pseudo-samples at the overall mean added to every phase.
        bin_s: phase resolution; the week's circle is cut into ``WEEK_S / bin_s`` bins.
    """

    kappa_day: float = 100.0
    kappa_week: float = 5.0
    forget_s: float = math.inf
    prior_count: float = 1.0
    bin_s: float = 300.0

    def __post_init__(self) -> None:
        if self.kappa_day < 0 or self.kappa_week < 0 or self.prior_count < 0:
            raise ValueError("concentrations and prior_count must be >= 0")
        if not self.forget_s > 0:
            raise ValueError("forget_s must be > 0")
        if not (self.bin_s > 0 and (WEEK_S / self.bin_s).is_integer()):
            raise ValueError("bin_s must divide the week")


class PeriodicKde:
    """p(t) = Σ K(t, tᵢ) wᵢ sᵢ / Σ K(t, tᵢ) wᵢ with K the product of the day's and week's
    von Mises kernels, as a circular convolution over the week's phase bins."""

    def __init__(self, config: PeriodicKdeConfig) -> None:
        self.config = config
        self._profile: FloatArray | None = None

    def fit(self, times_s: npt.ArrayLike, states: npt.ArrayLike) -> PeriodicKde:
        t, s = _as_series(times_s, states)
        cfg = self.config
        nb = round(WEEK_S / cfg.bin_s)
        w = np.ones(t.size) if math.isinf(cfg.forget_s) else np.exp(-(t.max() - t) / cfg.forget_s)
        b = self._bins(t)
        num = np.bincount(b, weights=w * s, minlength=nb)
        den = np.bincount(b, weights=w, minlength=nb)
        lag = np.arange(nb) * cfg.bin_s
        kern = np.exp(cfg.kappa_day * (np.cos(2 * np.pi * lag / DAY_S) - 1.0)
                      + cfg.kappa_week * (np.cos(2 * np.pi * lag / WEEK_S) - 1.0))
        fk = np.fft.rfft(kern)
        snum = np.fft.irfft(np.fft.rfft(num) * fk, nb)
        sden = np.fft.irfft(np.fft.rfft(den) * fk, nb)
        mean = float(np.sum(w * s) / np.sum(w))
        # The kernel peaks at 1, so the pseudo-count is in samples at the same phase.
        a = cfg.prior_count
        self._profile = np.clip((np.maximum(snum, 0.0) + a * mean)
                                / (np.maximum(sden, 0.0) + a), 0.0, 1.0)
        return self

    def _bins(self, t: FloatArray) -> npt.NDArray[np.intp]:
        nb = round(WEEK_S / self.config.bin_s)
        return np.minimum((np.mod(t, WEEK_S) / self.config.bin_s).astype(np.intp), nb - 1)

    def predict(self, times_s: npt.ArrayLike) -> FloatArray:
        if self._profile is None:
            raise ValueError("fit the model first")
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        return np.asarray(self._profile[self._bins(t)], dtype=np.float64)


__all__ = [
    "GaussianMixture",
    "HyperTimeGmm",
    "HyperTimeGmmConfig",
    "PeriodicKde",
    "PeriodicKdeConfig",
    "fit_gmm",
    "hypertime",
    "strongest_period",
]
