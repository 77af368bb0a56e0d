"""Confidence intervals of the metrics: percentile bootstrap, exact Poisson and binomial.

Plain samples and counts in, intervals out, with no knowledge of the dataset's tables:
:mod:`analysis.metrics` uses the bootstrap for detection-latency quantiles (seed Section
V) and mean costs (eq. 2), the Poisson interval for false-alarm rates and the binomial
one for the fraction of injected faults detected.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy import stats

__all__ = ["binomial_ci", "bootstrap_ci", "poisson_ci", "quantile_ci"]

_BOOT_CHUNK = 2_000_000  # resampled values held in memory at once


def bootstrap_ci(
    values: np.ndarray,
    statistic: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
    *,
    confidence: float = 0.95,
    n_resamples: int = 2000,
) -> tuple[float, float, float]:
    """Point estimate and percentile-bootstrap interval of ``statistic``.

    Parameters
    ----------
    values : (n,) finite sample.
    statistic : maps an (B, n) array to (B,) (vectorized along axis 1).
    rng : the resampling source.

    Returns
    -------
    (estimate, low, high); NaNs for an empty sample, the estimate thrice for n = 1.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int) or n_resamples < 1:
        raise ValueError(f"n_resamples must be an integer >= 1, got {n_resamples!r}")
    x = np.asarray(values, dtype=float).ravel()
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    est = float(statistic(x[None, :])[0])
    if len(x) == 1:
        return est, est, est
    per = max(1, _BOOT_CHUNK // len(x))
    out = []
    for start in range(0, n_resamples, per):
        b = min(per, n_resamples - start)
        out.append(statistic(x[rng.integers(0, len(x), size=(b, len(x)))]))
    boot = np.concatenate(out)
    a = (1 - confidence) / 2
    lo, hi = np.quantile(boot, [a, 1 - a])
    return est, float(lo), float(hi)


def quantile_ci(values: np.ndarray, q: float, confidence: float) -> tuple[float, float, float]:
    """Point estimate and distribution-free interval of the ``q`` quantile: the order
    statistics whose ranks bound a Binomial(n, q) count at the given confidence. Exact
    for continuous data and cheap for large samples, where a bootstrap of a quantile
    costs B sorts of the whole sample."""
    x = np.sort(np.asarray(values, dtype=float).ravel())
    n = len(x)
    if n == 0:
        return math.nan, math.nan, math.nan
    est = float(np.quantile(x, q))
    if n == 1:
        return est, est, est
    a = (1 - confidence) / 2
    lo = int(stats.binom.ppf(a, n, q))
    hi = int(stats.binom.ppf(1 - a, n, q))
    return est, float(x[max(lo - 1, 0)]), float(x[min(hi, n - 1)])


def poisson_ci(count: float, exposure: float, confidence: float) -> tuple[float, float]:
    """Exact (Garwood) interval of a Poisson rate ``count / exposure``."""
    if not exposure > 0:
        return math.nan, math.nan
    a = (1 - confidence) / 2
    lo = stats.chi2.ppf(a, 2 * count) / 2 if count > 0 else 0.0
    hi = stats.chi2.ppf(1 - a, 2 * count + 2) / 2
    return float(lo / exposure), float(hi / exposure)


def binomial_ci(k: int, n: int, confidence: float) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a proportion k / n."""
    if n == 0:
        return math.nan, math.nan
    a = (1 - confidence) / 2
    lo = float(stats.beta.ppf(a, k, n - k + 1)) if k > 0 else 0.0
    hi = float(stats.beta.ppf(1 - a, k + 1, n - k)) if k < n else 1.0
    return lo, hi
