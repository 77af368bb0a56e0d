"""Per-message latency distributions of the asynchronous channel (docs/reading.md 4).

The seed (Section IV) only says agents "can send each other structured messages"; it
names no delay model.  A message's delay is drawn independently per message (and per
duplicate copy) from a :class:`LatencyConfig`, so reordering between two messages on the
same link follows from the draws rather than being injected separately.

The channel does not call the generator once per message: it draws blocks of uniforms and
standard normals and maps them through :func:`latency_sampler` (inverse CDF for the
uniform-based kinds, ``exp`` of a normal for the lognormal).  The same transform is
exposed vectorised as :func:`sample_latency` for analysis code.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["MAX_DELAY", "MAX_SIGMA", "LatencyConfig", "latency_sampler", "sample_latency"]

#: Largest ``base``, ``jitter`` and ``mean`` (s): about 11.6 days, far beyond any run's
#: duration (a message slower than the run simply stays ``in_flight``), and small enough
#: that ``mean * exp(sigma * z)`` below stays a float.
MAX_DELAY = 1e6
#: Largest lognormal shape: the channel maps a standard normal ``z`` through
#: ``math.exp(sigma * z)``, which raises OverflowError above 709; at sigma <= 10 that
#: needs z > 70 (never drawn), and a delay stays under 1e6 * e^90 s.
MAX_SIGMA = 10.0

LatencyKind = Literal["constant_jitter", "uniform", "exponential", "lognormal"]


class LatencyConfig(BaseModel):
    """Distribution of a one-way message delay, in simulated seconds.

    Parameters
    ----------
    kind
        ``constant_jitter``: ``base + U(-jitter, +jitter)`` (``jitter`` is the half-width;
        it must not exceed ``base`` so no delay is negative).
        ``uniform``: ``U(base, base + jitter)``.
        ``exponential``: ``base + Exp(mean)`` (``mean`` is the mean above the shift).
        ``lognormal``: ``base + LogNormal(log(mean), sigma)``, i.e. ``mean`` is the
        *median* above the shift and ``sigma`` the shape.
    base
        Constant part / shift / uniform low bound (s, >= 0).
    jitter
        Half-width (constant_jitter) or width (uniform) in s, >= 0.
    mean
        Exponential mean / lognormal median above ``base`` (s, > 0).
    sigma
        Lognormal shape (>= 0).

    Notes
    -----
    The default has jitter on purpose: with a constant delay every message of a round
    arrives in the same order it was sent, which hides starvation and ordering bugs.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    kind: LatencyKind = "constant_jitter"
    base: float = Field(0.01, strict=True, ge=0, le=MAX_DELAY)
    jitter: float = Field(0.002, strict=True, ge=0, le=MAX_DELAY)
    mean: float = Field(0.01, strict=True, gt=0, le=MAX_DELAY)
    sigma: float = Field(0.5, strict=True, ge=0, le=MAX_SIGMA)

    @model_validator(mode="after")
    def _non_negative_delays(self) -> LatencyConfig:
        if self.kind == "constant_jitter" and self.jitter > self.base:
            raise ValueError(
                f"constant_jitter needs jitter <= base (delays would go negative), "
                f"got jitter={self.jitter!r} > base={self.base!r}"
            )
        return self


def latency_sampler(config: LatencyConfig) -> Callable[[float, float], float]:
    """Scalar map ``(u, z) -> delay`` for one configured distribution.

    Parameters
    ----------
    config
        The distribution.
    u
        A uniform draw in ``[0, 1)`` (used by every kind but ``lognormal``).
    z
        A standard normal draw (used by ``lognormal`` only).

    Returns
    -------
    Callable[[float, float], float]
        A closure; Python floats in and out, because the channel calls it once per
        message and numpy scalars would cost more than the arithmetic.
    """
    base = float(config.base)
    if config.kind == "constant_jitter":
        width = 2.0 * float(config.jitter)
        low = base - float(config.jitter)
        return lambda u, z: low + width * u
    if config.kind == "uniform":
        jitter = float(config.jitter)
        return lambda u, z: base + jitter * u
    if config.kind == "exponential":
        mean = float(config.mean)
        # 1 - u lies in (0, 1], so the logarithm is finite.
        return lambda u, z: base - mean * math.log(1.0 - u)
    median, sigma = float(config.mean), float(config.sigma)
    return lambda u, z: base + median * math.exp(sigma * z)


def sample_latency(config: LatencyConfig, rng: np.random.Generator, size: int) -> np.ndarray:
    """Draw ``size`` delays with the same transform the channel uses.

    Parameters
    ----------
    config
        The distribution.
    rng
        Source of randomness (never the global state).
    size
        Number of samples (>= 0).

    Returns
    -------
    numpy.ndarray, shape (size,)
        Delays in seconds, all >= 0.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if int(size) != size or size < 0:
        raise ValueError(f"size must be a non-negative integer, got {size!r}")
    u = rng.random(int(size))
    z = rng.standard_normal(int(size))
    f = latency_sampler(config)
    return np.fromiter((f(a, b) for a, b in zip(u.tolist(), z.tolist(), strict=True)), float)
