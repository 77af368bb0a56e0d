"""Self-monitoring by the sign test on the distance to goal (seed Section V, docs/reading.md 3.5).

Every sampling period a vehicle pushes its distance to goal d_i (the flow path length
S_i of Section V.B, or the Euclidean distance) into a window of N + 1 samples and counts

    k = #{i : d_{i+1} < d_i - δ},   i = 1..N          (δ >= 0 a dead-band; δ = 0 is the seed)

Under H0 (no trend) K ~ B(N, 1/2).  The seed prints p = Pr(K > k) but says that a *low*
p-value flags a failed vehicle (one whose distance stops decreasing, so k is small); that
reading needs p = Pr(K <= k) = I_{1/2}(N - k, k + 1), which we use.  A fault is declared
while p < α and the distance exceeds a threshold (a vehicle resting at its goal also
has k ≈ 0, seed Section VI.A.1); recovery is declared when that stops holding.

Two facts worth knowing (both shown by tests/desim/test_detector.py):

* p never goes below 2^-N, so with N <= log2(1/α) (N <= 4 at α = 0.05) no fault can
  ever be declared;
* on a stopped vehicle, i.i.d. measurement noise makes the decreases of consecutive
  differences dependent (k is the number of descents of a random sequence, whose
  variance (N + 2)/12 is far below the binomial N/4), so at δ = 0 p < α almost never
  happens: the stopped vehicle goes undetected.  A dead-band of a few noise σ restores
  detection, as long as a healthy vehicle still moves more than δ per period.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "MAX_WINDOW",
    "DetectorConfig",
    "DetectorSample",
    "SignTestDetector",
    "count_decreases",
    "lower_tail_table",
    "sign_test_pvalue",
]


#: Largest window N.  Each vehicle keeps an (N + 1)-entry p-value table and an N-entry
#: ring (10^3 vehicles x 10^4 floats: 80 MB); p >= 2^-N underflows to 0 beyond N ~ 1074
#: already, and 10^4 samples at the seed's 0.2 s period are 33 minutes of run.
MAX_WINDOW = 10_000


class DetectorConfig(BaseModel):
    """Parameters of the sign-test detector (seed Section V; defaults from Section VI)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    window: int = Field(
        20, strict=True, ge=1, le=MAX_WINDOW, description="N: number of consecutive pairs tested"
    )
    alpha: float = Field(0.05, strict=True, gt=0, lt=1, description="significance level α")
    deadband: float = Field(0.0, strict=True, ge=0, allow_inf_nan=False, description="dead-band δ")
    threshold: float = Field(
        0.05, strict=True, ge=0, allow_inf_nan=False,
        description="no fault while distance <= threshold",
    )  # fmt: skip
    period: float = Field(
        0.5, strict=True, gt=0, allow_inf_nan=False, description="sampling period, s"
    )
    distance: Literal["path", "euclidean"] = "path"
    #: "sign": the seed's sign test on the distance to goal (Section V); "motion":
    #: achieved against commanded displacement (desim.selfmotion), blind to a goal
    #: that moves.  The other fields mean the same for both.
    kind: Literal["sign", "motion"] = "sign"


def sign_test_pvalue(k, n: int):
    """One-sided sign-test p-value p = Pr(K <= k), K ~ B(n, 1/2) (docs/reading.md 3.5).

    Equals the regularized incomplete beta I_{1/2}(n - k, k + 1) for k < n, and 1 at k = n.

    Parameters
    ----------
    k : int or array_like of int, any shape
        Number of decreases, 0 <= k <= n.
    n : int
        Number of pairs, n >= 1.

    Returns
    -------
    float or ndarray (shape of ``k``)
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    ka = np.asarray(k)
    if ka.dtype.kind not in "iu" or (ka < 0).any() or (ka > n).any():
        raise ValueError(f"k must be integers in [0, {n}], got {k!r}")
    p = np.asarray(lower_tail_table(n))[ka]
    return float(p) if ka.ndim == 0 else np.asarray(p, dtype=float)


def lower_tail_table(n: int) -> list[float]:
    """P(K <= k) for K ~ Binomial(n, 1/2), k = 0..n: exact integer sums of C(n, j) over
    2^n, each correctly rounded once (Python's int / int).  scipy's ``binom.cdf`` agrees
    to 3e-14 (n <= 300) and costs a second of imports per process."""
    out: list[float] = []
    acc, c, den = 0, 1, 2**n
    for j in range(n + 1):
        acc += c
        out.append(acc / den)
        c = c * (n - j) // (j + 1)
    return out


def count_decreases(d, deadband: float = 0.0) -> int:
    """k = #{i : d_{i+1} < d_i - δ} over a window of samples (seed Section V.B).

    Parameters
    ----------
    d : array_like, shape (N + 1,)
        Distances in sampling order.
    deadband : float
        δ >= 0: a decrease smaller than δ does not count.

    Returns
    -------
    int
    """
    a = np.asarray(d, dtype=float)
    if a.ndim != 1 or a.size < 2 or not np.isfinite(a).all():
        raise ValueError(f"d must be a finite 1-D array of >= 2 samples, got shape {a.shape}")
    if not (np.isfinite(deadband) and deadband >= 0):
        raise ValueError(f"deadband must be finite and >= 0, got {deadband!r}")
    return int(np.count_nonzero(a[1:] < a[:-1] - deadband))


@dataclass(frozen=True)
class DetectorSample:
    """What the detector concluded after one sample.

    Attributes
    ----------
    t, distance : float
        The sample pushed.
    k : int or None
        Decreases in the window; None until the window holds N + 1 samples.
    p_value : float or None
        Pr(K <= k); None until the window is full.
    faulty : bool
        Decision after this sample.
    changed : {None, "fault_detected", "recovery_detected"}
        Set on the sample where ``faulty`` flipped.
    """

    t: float
    distance: float
    k: int | None
    p_value: float | None
    faulty: bool
    changed: Literal["fault_detected", "recovery_detected"] | None


class SignTestDetector:
    """Sliding-window sign test of one vehicle (seed Section V), O(1) per sample.

    The window keeps the last N decrease indicators in a ring, so an update adds the new
    pair, drops the oldest and reads p from a table of the B(N, 1/2) CDF.  No SimPy: the
    caller samples every ``config.period`` and pushes.

    The window is *not* cleared when the goal moves: the seed compares distances to
    possibly different centroids (Section V.B).  :meth:`reset` is there for callers that
    want a fresh start (e.g. after a help episode hands the vehicle a far-away goal).
    """

    def __init__(self, config: DetectorConfig) -> None:
        if not isinstance(config, DetectorConfig):
            raise ValueError(f"config must be a DetectorConfig, got {type(config).__name__}")
        self.config = config
        n = config.window
        # p for each k: a table lookup per sample.
        self._table: list[float] = lower_tail_table(n)
        self._ring = [False] * n
        self.reset()

    def reset(self) -> None:
        """Forget all samples and the decision (faulty -> False) without emitting an event.

        The next N + 1 samples refill the window; until then ``k`` and ``p_value`` are None
        and no fault is declared.  A caller that resets a faulty vehicle records the
        recovery itself if it needs one.
        """
        self._filled = 0  # pairs in the ring
        self._head = 0
        self._k = 0
        self._last_t: float | None = None
        self._last_d = 0.0
        self._faulty = False

    @property
    def faulty(self) -> bool:
        """The current decision."""
        return self._faulty

    @property
    def min_p_value(self) -> float:
        """Smallest p the window can produce, 2^-N; no fault is possible if it is >= α."""
        return self._table[0]

    def update(
        self, t: float, distance: float, position: object = None, command: object = None
    ) -> DetectorSample:
        """Push one sample and decide (docs/reading.md 3.5).

        Parameters
        ----------
        t : float
            Sample time, non-decreasing across calls.
        distance : float
            Distance to goal, finite and >= 0.
        position, command
            Ignored: the motion test's inputs (:mod:`desim.selfmotion`), accepted so
            that callers feed either detector alike.

        Returns
        -------
        DetectorSample
        """
        t = float(t)
        distance = float(distance)
        if not (distance >= 0.0 and distance < float("inf")):
            raise ValueError(f"distance must be finite and >= 0, got {distance!r}")
        if not (t > float("-inf") and t < float("inf")):
            raise ValueError(f"t must be finite, got {t!r}")
        if self._last_t is not None and t < self._last_t:
            raise ValueError(f"t must be non-decreasing, got {t!r} after {self._last_t!r}")
        cfg = self.config
        if self._last_t is not None:
            dec = distance < self._last_d - cfg.deadband
            ring = self._ring
            if self._filled == cfg.window:
                self._k -= ring[self._head]  # drop the oldest pair
            else:
                self._filled += 1
            ring[self._head] = dec
            self._k += dec
            self._head = (self._head + 1) % cfg.window
        self._last_t, self._last_d = t, distance

        if self._filled < cfg.window:
            k = p = None
            now = False
        else:
            k = self._k
            p = self._table[k]
            now = p < cfg.alpha and distance > cfg.threshold
        changed: Literal["fault_detected", "recovery_detected"] | None = None
        if now != self._faulty:
            changed = "fault_detected" if now else "recovery_detected"
            self._faulty = now
        return DetectorSample(t, distance, k, p, now, changed)
