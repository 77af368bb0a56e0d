"""Self-monitoring by the vehicle's own motion: achieved against commanded displacement.

The seed's sign test (Section V, :mod:`desim.detector`) watches the distance to a goal
that the *others* move: a stopped vehicle whose centroid comes towards it sees that
distance fall and reads "I approach my goal" (docs/reading.md 3.5).  This test watches
only the vehicle's own motion, so the goal's motion cannot fool it.

What the vehicle is assumed to know (and nothing else):

* its own plan at each sample (the -∇η flow path it hands its controller, seed V.B) and
  its speed limit v_max, hence the displacement it *commands* over the next sampling
  period T: ``c_j`` = the point at arc length ``min(v_max T, S_i)`` along the plan,
  minus the plan's start;
* its own position as it measures it, with the same noise model as every position it
  measures (``sensing.noise_sigma``); the *achieved* displacement is the difference of
  two such measurements, ``a_j = p̂_{j+1} - p̂_j`` (noise standard deviation √2 σ per
  axis).  It has no odometry and no knowledge of the truth.

Pair j is *short* (evidence of a blockage) when the command was larger than the
dead-band δ and the vehicle achieved less than half of it along the commanded direction:

    short_j  <=>  |c_j| > δ  and  a_j · c_j / |c_j| < |c_j| / 2

Commands within the dead-band are no evidence either way (a vehicle told to stay where
it is that stays there is healthy).  The window keeps N pairs like the sign test and
counts k = #{not short}; the decision reuses the sign test's calibration, p = Pr(K <= k)
with K ~ B(N, 1/2), a fault while p < α and the distance to goal exceeds the threshold,
a recovery when that stops holding, so ``window``, ``alpha``, ``deadband`` and
``threshold`` mean the same for both tests (at N = 20, α = 0.05: a fault when at least
15 of the last 20 commands fell short).

Limits: the half-command midpoint needs ``v_max T`` to exceed a few noise σ (at the
seed's 0.1 m/s and 0.2 s, 0.02 against σ <= 0.002); a unicycle turning in place, or a
vehicle pushed off its path by obstacle avoidance, falls short while healthy.
"""

from __future__ import annotations

import math

import numpy as np

from desim.detector import DetectorConfig, DetectorSample, SignTestDetector, lower_tail_table

__all__ = ["MotionTestDetector", "commanded_displacement", "is_short", "make_detector"]


def commanded_displacement(
    points: np.ndarray, reach: float, rest: float = 0.0
) -> tuple[float, float]:
    """Displacement from the plan's start to the point at arc length ``reach`` along it.

    Zero for a plan the controller treats as "at the goal" (:meth:`desim.vehicles.Plans.set`:
    one point, or two within ``rest`` of each other in both coordinates).

    Parameters
    ----------
    points : ndarray, shape (s, 2)
        The plan (first row: where the vehicle measures itself), s >= 1.
    reach : float
        ``v_max * T`` >= 0; a plan shorter than that ends at its last point.
    rest : float
        The controller's rest distance (``navigation.goal_tolerance``).

    Returns
    -------
    (dx, dy) : tuple of float
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1:
        raise ValueError(f"points must have shape (s, 2) with s >= 1, got {pts.shape}")
    if not (reach >= 0 and math.isfinite(reach)):
        raise ValueError(f"reach must be finite and >= 0, got {reach!r}")
    x0, y0 = float(pts[0, 0]), float(pts[0, 1])
    if len(pts) < 2 or (len(pts) == 2 and max(abs(pts[1, 0] - x0), abs(pts[1, 1] - y0)) < rest):
        return 0.0, 0.0
    left = float(reach)
    px, py = x0, y0
    for qx, qy in pts[1:].tolist():
        seg = math.hypot(qx - px, qy - py)
        if seg >= left:
            f = left / seg if seg > 0 else 0.0
            return px + f * (qx - px) - x0, py + f * (qy - py) - y0
        left -= seg
        px, py = qx, qy
    return px - x0, py - y0


def is_short(ax: float, ay: float, cx: float, cy: float, deadband: float) -> bool:
    """Whether the achieved displacement (ax, ay) fell short of the command (cx, cy)."""
    c = math.hypot(cx, cy)
    if not c > deadband:
        return False
    return (ax * cx + ay * cy) / c < 0.5 * c


class MotionTestDetector:
    """Sliding-window motion test of one vehicle (module docstring), O(1) per sample.

    The same interface as :class:`desim.detector.SignTestDetector`, with the measured
    position and the command issued at each sample added; pure (no SimPy).
    """

    def __init__(self, config: DetectorConfig) -> None:
        if not isinstance(config, DetectorConfig):
            raise ValueError(f"config must be a DetectorConfig, got {type(config).__name__}")
        self.config = config
        n = config.window
        self._table: list[float] = lower_tail_table(n)  # the sign test's own table
        self._ring = [True] * n
        self.reset()

    def reset(self) -> None:
        """Forget all samples and the decision without emitting an event (a new goal)."""
        self._filled = 0
        self._head = 0
        self._k = 0  # pairs that were not short
        self._last_t: float | None = None
        self._last = (0.0, 0.0, 0.0, 0.0)  # x, y, cx, cy of the previous sample
        self._faulty = False

    @property
    def faulty(self) -> bool:
        """The current decision."""
        return self._faulty

    @property
    def min_p_value(self) -> float:
        """Smallest p the window can produce, 2^-N."""
        return self._table[0]

    def update(
        self,
        t: float,
        distance: float,
        position: tuple[float, float] = (0.0, 0.0),
        command: tuple[float, float] = (0.0, 0.0),
    ) -> DetectorSample:
        """Push one sample: time, distance to goal, measured position, next command.

        Raises ValueError (one line naming the argument) on a non-finite or negative
        distance, non-finite position or command, or a time going backwards.
        """
        t, distance = float(t), float(distance)
        if not (distance >= 0.0 and distance < math.inf):
            raise ValueError(f"distance must be finite and >= 0, got {distance!r}")
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        if self._last_t is not None and t < self._last_t:
            raise ValueError(f"t must be non-decreasing, got {t!r} after {self._last_t!r}")
        x, y = (float(v) for v in position)
        cx, cy = (float(v) for v in command)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"position must be finite, got {position!r}")
        if not (math.isfinite(cx) and math.isfinite(cy)):
            raise ValueError(f"command must be finite, got {command!r}")
        cfg = self.config
        if self._last_t is not None:
            lx, ly, lcx, lcy = self._last
            ok = not is_short(x - lx, y - ly, lcx, lcy, cfg.deadband)
            ring = self._ring
            if self._filled == cfg.window:
                self._k -= ring[self._head]
            else:
                self._filled += 1
            ring[self._head] = ok
            self._k += ok
            self._head = (self._head + 1) % cfg.window
        self._last_t, self._last = t, (x, y, cx, cy)

        if self._filled < cfg.window:
            k = p = None
            now = False
        else:
            k = self._k
            p = self._table[k]
            now = p < cfg.alpha and distance > cfg.threshold
        changed = None
        if now != self._faulty:
            changed = "fault_detected" if now else "recovery_detected"
            self._faulty = now
        return DetectorSample(t, distance, k, p, now, changed)  # type: ignore[arg-type]


def make_detector(config: DetectorConfig) -> SignTestDetector | MotionTestDetector:
    """The detector ``config.kind`` names, for one vehicle."""
    if not isinstance(config, DetectorConfig):
        raise ValueError(f"config must be a DetectorConfig, got {type(config).__name__}")
    if config.kind == "motion":
        return MotionTestDetector(config)
    return SignTestDetector(config)
