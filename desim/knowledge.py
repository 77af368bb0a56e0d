"""What each vehicle knows of the others' positions (seed Section II.C, docs/reading.md 3.6).

Two sources, chosen by ``sensing.knowledge``:

- ``oracle``: the seed's camera system: every live vehicle's true position (peers ignore a
  dead vehicle), plus Gaussian measurement noise from the measuring vehicle's own stream;
- ``beacons``: the last position heard from each peer over the channel, valid for
  ``beacon_timeout`` seconds; a vehicle measures its own position directly.

Measurements are clamped into Q (noise must not put a vehicle outside the region).  The
world holds the true state and passes it in; this module keeps only what was heard.
"""

from __future__ import annotations

import numpy as np

from desim.kernels.measure import noisy_clamped
from desim.rng import Streams
from desim.scenario import Scenario
from desim.sizes import BEACON_TABLE_MAX
from desim.vehicles import clamp_list, clamp_to_region, nearest_in_region

__all__ = ["Knowledge"]


class Knowledge:
    """The positions each vehicle of one run knows (see module docstring).

    Parameters
    ----------
    scenario, streams
        The run's scenario and random streams (noise comes from ``"vehicle", i``).
    pos
        Initial true positions ``(n, 2)``: what every vehicle has "heard" at t = 0.
    normals, offsets
        The region's half-planes (``n·p <= offset``), for clamping.
    """

    def __init__(
        self,
        scenario: Scenario,
        streams: Streams,
        pos: np.ndarray,
        normals: np.ndarray,
        offsets: np.ndarray,
    ) -> None:
        self.sensing = scenario.sensing
        self.streams = streams
        n = len(pos)
        self.normals, self.offsets = normals, offsets
        self.halfplanes = list(
            zip(normals[:, 0].tolist(), normals[:, 1].tolist(), offsets.tolist(), strict=True)
        )
        self.hp = np.ascontiguousarray(np.column_stack([normals, offsets]), dtype=float)
        # Beacon knowledge: last heard position and time of each peer, per vehicle.
        small = n <= BEACON_TABLE_MAX
        self.heard_pos = np.repeat(pos[None, :, :], n, axis=0) if small else None
        self.heard_t = np.full((n, n), -np.inf) if small else None

    def hear(self, i: int, src: int, x: float, y: float, now: float) -> None:
        """Vehicle ``i`` received ``src``'s position beacon at time ``now``."""
        if self.heard_t is not None and self.heard_pos is not None:
            self.heard_t[i, src] = now
            self.heard_pos[i, src] = (x, y)

    def measure(
        self, i: int, pos: np.ndarray, alive: np.ndarray, now: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(n, 2)`` as vehicle ``i`` knows them and the mask ``(n,)`` of known
        peers, given the true positions ``pos`` and the live mask ``alive`` at ``now``."""
        sensing = self.sensing
        if sensing.knowledge == "oracle":
            known = alive.copy()
            P = pos
            if sensing.noise_sigma > 0:
                rng = self.streams.get("vehicle", i)
                P = P + sensing.noise_sigma * rng.standard_normal(P.shape)
                clamp_to_region(P, self.normals, self.offsets)
        else:
            if self.heard_t is None or self.heard_pos is None:
                raise ValueError(
                    f"sensing.knowledge = 'beacons' keeps (n, n) tables: at most "
                    f"{BEACON_TABLE_MAX} vehicles, got {len(pos)}"
                )
            known = now - self.heard_t[i] <= sensing.beacon_timeout
            P = self.heard_pos[i].copy()
            P[i] = pos[i]
            if sensing.noise_sigma > 0:
                rng = self.streams.get("vehicle", i)
                P[i] = P[i] + sensing.noise_sigma * rng.standard_normal(2)
                clamp_to_region(P[i : i + 1], self.normals, self.offsets)
        known[i] = True
        return P, known

    def measure_lists(
        self, i: int, pos: np.ndarray, alive: np.ndarray, now: float
    ) -> tuple[list, list, bool]:
        """:meth:`measure` as Python lists (small fleets), and whether P is the truth."""
        sensing = self.sensing
        if sensing.knowledge != "oracle":
            P_arr, known_arr = self.measure(i, pos, alive, now)
            return P_arr.tolist(), known_arr.tolist(), False
        known = alive.tolist()
        known[i] = True
        if sensing.noise_sigma > 0:
            z = self.streams.get("vehicle", i).standard_normal(pos.shape).tolist()
            sig = sensing.noise_sigma
            P = [[x + sig * a, y + sig * b] for (x, y), (a, b) in zip(pos.tolist(), z, strict=True)]
            clamp_list(P, self.halfplanes)
            return P, known, False
        return pos.tolist(), known, True

    def measure_small(
        self, i: int, pos: np.ndarray, alive: np.ndarray, now: float
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """:meth:`measure_lists` as arrays, for the compiled small-fleet tick.

        The same values: the noise ``p + σ z`` and the clamping passes of
        :func:`desim.vehicles.clamp_list` run compiled
        (:func:`desim.kernels.measure.noisy_clamped`).  With exact knowledge the true
        ``pos`` itself is returned (not a copy: the tick reads it before anything moves).
        """
        sensing = self.sensing
        if sensing.knowledge != "oracle":
            P, known = self.measure(i, pos, alive, now)
            return P, known, False
        known = alive.copy()
        known[i] = True
        if sensing.noise_sigma > 0:
            z = self.streams.get("vehicle", i).standard_normal(pos.shape)
            P, out = noisy_clamped(pos, z, sensing.noise_sigma, self.hp)
            if out:  # an acute corner: the exact nearest point, as clamp_list
                hp = self.halfplanes
                for r in range(len(P)):
                    x, y = P[r].tolist()
                    if any(nx * x + ny * y - off > 0 for nx, ny, off in hp):
                        P[r] = nearest_in_region(x, y, hp)
            return P, known, False
        return pos, known, True
