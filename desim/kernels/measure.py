"""Noisy position measurements clamped into Q, compiled (docs/reading.md 3.6).

A vehicle measures every position with Gaussian noise, ``p + σ z``, and a measurement
outside the convex region Q is projected back (:func:`desim.vehicles.clamp_list`: up to
four passes over the violated half-planes, then the exact nearest point of Q for a
point still outside, which only an acute corner needs).  The passes are compiled here
with the same arithmetic in the same order; the rare last step stays in Python.
"""

from __future__ import annotations

import numpy as np

from desim.kernels import jit

__all__ = ["noisy_clamped"]


@jit
def noisy_clamped(pos, z, sig, hp):
    """``pos + sig z`` clamped by four passes of :func:`desim.vehicles.clamp_list`.

    ``hp (m, 3)`` holds the half-planes ``(nx, ny, offset)``.  Returns the measurements
    ``(n, 2)`` and the number of them still outside Q (for ``nearest_in_region``).
    """
    n, m = pos.shape[0], hp.shape[0]
    P = np.empty((n, 2))
    for r in range(n):
        P[r, 0] = pos[r, 0] + sig * z[r, 0]
        P[r, 1] = pos[r, 1] + sig * z[r, 1]
    bad_r = np.empty(n * m, np.int64)
    bad_k = np.empty(n * m, np.int64)
    for _ in range(4):
        nb = 0
        for r in range(n):
            x, y = P[r, 0], P[r, 1]
            for k in range(m):
                if hp[k, 0] * x + hp[k, 1] * y - hp[k, 2] > 0:
                    bad_r[nb], bad_k[nb] = r, k
                    nb += 1
        if nb == 0:
            return P, 0
        for b in range(nb):
            r, k = bad_r[b], bad_k[b]
            x, y = P[r, 0], P[r, 1]
            nx, ny = hp[k, 0], hp[k, 1]
            excess = nx * x + ny * y - hp[k, 2]
            if excess > 0:
                P[r, 0], P[r, 1] = x - excess * nx, y - excess * ny
    out = 0
    for r in range(n):
        for k in range(m):
            if hp[k, 0] * P[r, 0] + hp[k, 1] * P[r, 1] - hp[k, 2] > 0:
                out += 1
                break
    return P, out
