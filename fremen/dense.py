"""A naive dense FreMEn store: every cell keeps its full spectrum sums.

This is the baseline of ``fremen-nav bench fremen``: the straightforward vectorised
port of one ``CFrelement`` per cell, with the same Ω and the same maths as
:class:`fremen.grid.FremenGrid`, so that time and memory can be compared as ratios in
one run. It is not used by the stack.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from fremen.grid import DEFAULT_PERIODS_S, MAX_PERIOD_SPAN_RATIO


class DenseFremenStore:
    """Per-cell n, Σs, Σ s·e^{−jωt}, Σ e^{−jωt}, persistence sums, last state/time/first time."""

    def __init__(self, n_cells: int, periods_s: Sequence[float] = DEFAULT_PERIODS_S) -> None:
        k = len(periods_s)
        self.periods_s = np.asarray(periods_s, dtype=np.float64)
        self._omega = 2 * np.pi / self.periods_s
        self.n = np.zeros(n_cells)
        self.sum_s = np.zeros(n_cells)
        self.spec_s = np.zeros((n_cells, k), dtype=np.complex128)
        self.spec_1 = np.zeros((n_cells, k), dtype=np.complex128)
        self.lam_sum = np.zeros(n_cells)
        self.last_s = np.zeros(n_cells)
        self.last_t = np.full(n_cells, np.nan)
        self.first_t = np.full(n_cells, np.nan)

    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in (self.n, self.sum_s, self.spec_s, self.spec_1,
                                           self.lam_sum, self.last_s, self.last_t, self.first_t)))

    @staticmethod
    def nbytes_for(n_cells: int, n_periods: int) -> int:
        """What :meth:`nbytes` would be, without allocating: six float64 and two
        complex128 spectra per cell."""
        return int(n_cells) * (6 * 8 + 2 * n_periods * 16)

    def integrate(self, grid: npt.ArrayLike, t_s: float) -> None:
        flat = np.asarray(grid).reshape(-1)
        obs = np.flatnonzero(flat >= 0)
        s = flat[obs] / 100.0
        e = np.exp(-1j * self._omega * t_s)
        seen = np.isfinite(self.last_t[obs])
        so, ob = s[seen], obs[seen]
        self.lam_sum[ob] += np.abs(so - self.last_s[ob]) / (t_s - self.last_t[ob])
        self.first_t[obs[~seen]] = t_s
        self.n[obs] += 1
        self.sum_s[obs] += s
        self.spec_s[obs] += s[:, None] * e[None, :]
        self.spec_1[obs] += e[None, :]
        self.last_s[obs] = s
        self.last_t[obs] = t_s

    def predict(self, t_s: float, order: int = 2) -> np.ndarray:
        n = np.maximum(self.n, 1)
        mu = self.sum_s / n
        alpha = (self.spec_s - mu[:, None] * self.spec_1) / n[:, None]
        amp = np.abs(alpha)
        span = np.nan_to_num(self.last_t - self.first_t)
        amp[self.periods_s[None, :] > MAX_PERIOD_SPAN_RATIO * span[:, None]] = 0.0
        k = amp.shape[1]
        top = np.argpartition(amp, k - order, axis=1)[:, k - order:]
        a = np.take_along_axis(alpha, top, axis=1)
        p = mu + (2 * np.abs(a) * np.cos(self._omega[top] * t_s + np.angle(a))).sum(axis=1)
        p = np.clip(p, 0, 1)
        p[self.n == 0] = np.nan
        return p
