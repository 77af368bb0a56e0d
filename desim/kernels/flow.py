"""The -∇η flow path, compiled: field, projection onto Q, first entry (seed Section V.B).

:mod:`desim.flow` states the method (Heun steps on the unit direction with step-size
control inside obstacle zones, exact straight jumps where β ≡ 1, radial escape from a
start in collision) and its accuracy; :mod:`desim.navigation` the navigation function
η and the bracket ``G = β∇γ - (γ/k)∇β`` whose direction the flow follows.  This is
their one implementation: the same steps in the same order as the Python kernels it
replaced (``tests/desim/flow_reference.py``), so paths agree to rounding: the C
library's ``hypot`` here and CPython's own in ``math.hypot`` differ in the last bit
for ~0.5 % of arguments (CPython's is correctly rounded more often; a bit-exact port
measured 2-3x slower per call), and above ``MANY_OBSTACLES`` the reference's numpy
first-entry test rounds differently, so a path may differ from the reference's by a
few ulps.

Obstacles are arrays ``c (o, 2)``, ``rho (o,)``; Q is ``edges (m, 8)`` (the rows of
:func:`desim.flow.region_edges`, none for no region).  Every obstacle is visited at
every field evaluation, and one outside its zone (``||q - c_j|| >= ρ_j + d``) costs a
comparison: the Python code's nearby-obstacle subsets only ever dropped such
obstacles, so visiting all of them gives the same sums in the same order.  Above
``MANY_OBSTACLES`` the obstacles the flow cannot reach are dropped first
(:func:`_reachable`), which keeps large fleets linear in the obstacles near the path.
"""

from __future__ import annotations

import math

import numpy as np

from desim.kernels import jit

__all__ = ["CUT", "ENDED", "STALLED", "field", "fleet_obstacles", "flow"]

#: Status codes of :func:`flow`: ended (goal or step budget), stalled, cut at the horizon.
ENDED, STALLED, CUT = 0, 1, 2

_COS_TURN = math.cos(math.radians(20.0))  # reject a step turning more than 20°
_END = 1.0 - 1e-9  # a segment touching a disc only at its end (goal on a boundary) is clear
_CRIT_EPS2 = 1e-24  # ||G||² below this fraction of its parts' scale: a critical point


@jit
def _project(edges, x, y):
    """Nearest point of the convex polygon to (x, y) (identity inside)."""
    m = edges.shape[0]
    inside = True
    for i in range(m):
        if edges[i, 5] * x + edges[i, 6] * y > edges[i, 7]:
            inside = False
            break
    if inside:
        return x, y
    best, px, py = math.inf, x, y
    for i in range(m):
        ax, ay, ex, ey, inv = edges[i, 0], edges[i, 1], edges[i, 2], edges[i, 3], edges[i, 4]
        t = ((x - ax) * ex + (y - ay) * ey) * inv
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        cx, cy = ax + t * ex, ay + t * ey
        dd = (cx - x) ** 2 + (cy - y) ** 2
        if dd < best:
            best, px, py = dd, cx, cy
    return px, py


@jit
def _first_entry(qx, qy, gx, gy, ox, oy, orho, o, pad):
    """Smallest t in [0, 1] where q + t (goal - q) enters a disc of radius ρ_j + pad."""
    vx, vy = gx - qx, gy - qy
    a = vx * vx + vy * vy
    t_min = math.inf
    for j in range(o):
        wx, wy = qx - ox[j], qy - oy[j]
        big = orho[j] + pad
        c0 = wx * wx + wy * wy - big * big
        b = wx * vx + wy * vy
        if c0 <= 0.0:  # already inside (or on) the disc
            if b < 0.0 or c0 < 0.0:
                return 0.0
            continue
        disc = b * b - a * c0
        if disc <= 0.0 or b >= 0.0:  # misses, or heads away from the disc
            continue
        t = (-b - math.sqrt(disc)) / a
        if t < t_min:
            t_min = t
    return t_min if t_min <= 1.0 else math.inf


@jit
def field(qx, qy, gx, gy, ox, oy, orho, ozone, o, kinv, d2, lam):
    """Bracket G at q: (Gx, Gy, critical, in_zone, colliding, level), level = β / γ^k
    (orders points like -η without the fractional power; desim.navigation)."""
    ex = qx - gx
    ey = qy - gy
    beta = 1.0
    bx = by = 0.0
    in_zone = colliding = False
    for j in range(o):
        dx = qx - ox[j]
        dy = qy - oy[j]
        dist2 = dx * dx + dy * dy
        if dist2 >= ozone[j]:  # r >= d: β_j = 1, skip the square root
            continue
        in_zone = True
        dist = math.sqrt(dist2)
        r = dist - orho[j]
        if r <= 0.0:
            colliding = True
            beta = bx = by = 0.0
            continue
        s = r * r - d2
        s2 = s * s
        den = s2 + 1.0
        bj = 1.0 - lam * s2 / den
        w = -4.0 * lam * r * s / (den * den * dist)  # (dβ_j/dr) / dist
        # running product rule: ∇(β_1..β_j) = ∇(β_1..β_{j-1}) β_j + (β_1..β_{j-1}) ∇β_j
        bx = bx * bj + beta * w * dx
        by = by * bj + beta * w * dy
        beta *= bj
    gamma = ex * ex + ey * ey
    ax = 2.0 * beta * ex
    ay = 2.0 * beta * ey
    cxv = gamma * kinv * bx
    cyv = gamma * kinv * by
    gxv = ax - cxv
    gyv = ay - cyv
    g2 = gxv * gxv + gyv * gyv
    critical = g2 <= _CRIT_EPS2 * (ax * ax + ay * ay + cxv * cxv + cyv * cyv) or g2 == 0.0
    gk = gamma ** (1.0 / kinv)
    level = beta / gk if gk > 0.0 else math.inf  # gk may underflow next to the goal
    return gxv, gyv, critical, in_zone, colliding, level


@jit
def _reachable(sx, sy, gx, gy, c, rho, k, d, lam, margin):
    """Indices of the obstacles whose zone the flow from ``start`` can reach.

    η never increases along the flow and η >= f(γ) = γ/(γ^k+1)^(1/k) (β <= 1), so the
    path stays in the disc about the goal of radius R, R^(2k) = η_s^k / (1 - η_s^k);
    an obstacle whose zone misses it (plus ``margin``) has β_j ≡ 1 on the path.
    """
    o = rho.shape[0]
    beta = 1.0
    touching = False
    for j in range(o):
        r = math.hypot(c[j, 0] - sx, c[j, 1] - sy) - rho[j]
        if r <= 0.0:
            touching = True
        if r < d:
            s2 = (r * r - d * d) ** 2
            beta *= 1.0 - lam * s2 / (s2 + 1.0)
    gk = ((sx - gx) ** 2 + (sy - gy) ** 2) ** k
    ek = gk / (gk + beta) if gk + beta > 0 else 1.0  # η(start)^k
    if not ek < 1.0 - 1e-12 or touching:
        return np.arange(o)
    radius = (ek / (1.0 - ek)) ** (1.0 / (2.0 * k))
    keep = np.empty(o, np.int64)
    n = 0
    for j in range(o):
        if math.hypot(c[j, 0] - gx, c[j, 1] - gy) - rho[j] - d < radius + margin:
            keep[n] = j
            n += 1
    return keep[:n]


@jit
def _push(pts, n, x, y):
    """Append (x, y) to the polyline buffer ``pts[:n]`` (doubling it when full)."""
    if n == pts.shape[0]:
        grown = np.empty((2 * n, 2))
        grown[:n] = pts
        pts = grown
    pts[n, 0] = x
    pts[n, 1] = y
    return pts, n + 1


@jit
def flow(sx, sy, gx, gy, c, rho, k, d, lam, h_max, tol, max_steps, edges, many, hz2):
    """The flow path from (sx, sy) towards (gx, gy) (:func:`desim.flow.flow_core`).

    ``lam``: λ = (1 + d⁴) / d⁴ as Python computes it (numba's ``d**4`` multiplies, the
    C library's ``pow`` rounds once); ``many``: prune unreachable obstacles first
    (``len(rho) > MANY_OBSTACLES``);
    ``edges`` with no rows: no region; ``hz2``: squared horizon (``inf``: none).

    Returns ``(points (s, 2), length, status, steps, gx, gy)``: the polyline from the
    start, its length, ``ENDED``/``STALLED``/``CUT``, the accepted Heun steps and the
    goal after projection onto Q.
    """
    if many:
        idx = _reachable(sx, sy, gx, gy, c, rho, k, d, lam, 4.0 * h_max)
    else:
        idx = np.arange(rho.shape[0])
    o = idx.shape[0]
    ox, oy, orho, ozone = np.empty(o), np.empty(o), np.empty(o), np.empty(o)
    for n in range(o):
        j = idx[n]
        ox[n], oy[n], orho[n] = c[j, 0], c[j, 1], rho[j]
        ozone[n] = (rho[j] + d) ** 2
    region = edges.shape[0] > 0
    pts = np.empty((64, 2))
    pts[0, 0], pts[0, 1] = sx, sy
    n = 1
    length = 0.0
    if region:
        gx, gy = _project(edges, gx, gy)
        px, py = _project(edges, sx, sy)
        if px != sx or py != sy:
            length += math.hypot(px - sx, py - sy)
            pts, n = _push(pts, n, px, py)
    # -- escape: a start in collision steps radially out of the deepest obstacle
    clear = 0.5 * min(h_max, d)
    qx, qy = pts[n - 1, 0], pts[n - 1, 1]
    free = False
    for _try in range(o + 1):
        worst, jw = 0.0, -1
        for j in range(o):
            r = math.hypot(qx - ox[j], qy - oy[j]) - orho[j]
            if r <= worst:
                worst, jw = r, j
        if jw < 0:
            free = True
            break
        cx, cy, p = ox[jw], oy[jw], orho[jw]
        ux, uy = qx - cx, qy - cy
        nu = math.hypot(ux, uy)
        if nu == 0.0:
            ux, uy = gx - cx, gy - cy
            nu = math.hypot(ux, uy)
            if nu == 0.0:
                ux, uy, nu = 1.0, 0.0, 1.0
        nx, ny = cx + ux / nu * (p + clear), cy + uy / nu * (p + clear)
        if region:
            nx, ny = _project(edges, nx, ny)
        length += math.hypot(nx - qx, ny - qy)
        qx, qy = nx, ny
        pts, n = _push(pts, n, qx, qy)
    if not free:
        return pts[:n], length, STALLED, 0, gx, gy
    # -- integrate
    kinv, d2 = 1.0 / k, d * d
    h_min = min(h_max, tol) * 1e-2
    h = h_max
    steps = 0
    budget = 2 * max_steps + 64  # rejections are bounded by accepts + log2 halvings
    fx, fy, crit, in_zone, _c, lvl = field(qx, qy, gx, gy, ox, oy, orho, ozone, o, kinv, d2, lam)
    while budget > 0:
        budget -= 1
        dg = math.hypot(gx - qx, gy - qy)
        if dg <= h and (dg <= tol or _first_entry(qx, qy, gx, gy, ox, oy, orho, o, 0.0) >= _END):
            if dg > 0.0:
                length += math.hypot(gx - qx, gy - qy)
                pts, n = _push(pts, n, gx, gy)
            return pts[:n], length, ENDED, steps, gx, gy
        if not in_zone:
            # β ≡ 1 around q: the flow is the straight line until it meets a zone.
            t = _first_entry(qx, qy, gx, gy, ox, oy, orho, o, d)
            if t == math.inf:
                length += math.hypot(gx - qx, gy - qy)
                pts, n = _push(pts, n, gx, gy)
                return pts[:n], length, ENDED, steps, gx, gy
            if t * dg > h_min:
                nx, ny = qx + t * (gx - qx), qy + t * (gy - qy)
                length += math.hypot(nx - qx, ny - qy)
                qx, qy = nx, ny
                pts, n = _push(pts, n, qx, qy)
                if (qx - sx) ** 2 + (qy - sy) ** 2 >= hz2:
                    return pts[:n], length, CUT, steps, gx, gy
                fx, fy, crit, in_zone, _c, lvl = field(
                    qx, qy, gx, gy, ox, oy, orho, ozone, o, kinv, d2, lam
                )
                continue
        if crit:
            return pts[:n], length, STALLED, steps, gx, gy
        if steps >= max_steps:
            return pts[:n], length, ENDED, steps, gx, gy
        # Heun: Euler trial point, then the trapezoid average of the two unit directions.
        n1 = math.hypot(fx, fy)
        u1x, u1y = -fx / n1, -fy / n1
        ax, ay = qx + h * u1x, qy + h * u1y
        if region:  # keeps the projected step a descent step along an edge
            ax, ay = _project(edges, ax, ay)
        f2x, f2y, crit2, _z, col2, _l = field(ax, ay, gx, gy, ox, oy, orho, ozone, o, kinv, d2, lam)
        if not (crit2 or col2) and f2x * fx + f2y * fy > 0.0:  # no critical point within h
            n2 = math.hypot(f2x, f2y)
            bx, by = qx + 0.5 * h * (u1x - f2x / n2), qy + 0.5 * h * (u1y - f2y / n2)
            if region:
                bx, by = _project(edges, bx, by)
            fbx, fby, critb, zone_b, colb, lvl_b = field(
                bx, by, gx, gy, ox, oy, orho, ozone, o, kinv, d2, lam
            )
            if (
                not colb
                and lvl_b > lvl  # η decreased: progress (fails when pinned on the boundary)
                and fbx * fx + fby * fy > _COS_TURN * n1 * math.hypot(fbx, fby)
            ):
                step_len = math.hypot(bx - qx, by - qy)
                if step_len < 0.5 * h_min:  # pinned against the region boundary
                    return pts[:n], length, STALLED, steps, gx, gy
                length += step_len
                pts, n = _push(pts, n, bx, by)
                qx, qy = bx, by
                fx, fy, crit, in_zone, lvl = fbx, fby, critb, zone_b, lvl_b
                steps += 1
                if (qx - sx) ** 2 + (qy - sy) ** 2 >= hz2:
                    return pts[:n], length, CUT, steps, gx, gy
                if h < h_max:
                    h = min(h_max, 2.0 * h)
                continue
        # Rejected: a critical point (or a collision) lies within h; look closer.
        h *= 0.5
        if h < h_min:
            return pts[:n], length, STALLED, steps, gx, gy
    return pts[:n], length, ENDED, steps, gx, gy


@jit
def fleet_obstacles(P, known, i, rv, sc, sr):
    """Obstacle discs of vehicle i's planner: the known peers ``P[j]`` (radius ``rv``)
    in index order, then the static discs ``sc (s, 2)``, ``sr (s,)``."""
    n = P.shape[0]
    m = 0
    for j in range(n):
        if known[j] and j != i:
            m += 1
    s = sr.shape[0]
    c = np.empty((m + s, 2))
    rho = np.empty(m + s)
    m = 0
    for j in range(n):
        if known[j] and j != i:
            c[m, 0], c[m, 1], rho[m] = P[j, 0], P[j, 1], rv
            m += 1
    for j in range(s):
        c[m + j, 0], c[m + j, 1], rho[m + j] = sc[j, 0], sc[j, 1], sr[j]
    return c, rho
