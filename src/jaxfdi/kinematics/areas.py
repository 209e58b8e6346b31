"""Zone areas: exact by Green's theorem over the border arcs, and by a grid count as a check."""

from __future__ import annotations

import math

import numpy as np

from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import Lock
from jaxfdi.kinematics.geometry import TWO_PI
from jaxfdi.kinematics.reach import reachable_chunked
from jaxfdi.kinematics.zones import zone_arcs


def _arc_pieces(center, radius, start, span, tol=1e-9):
    """Splits valid arcs where they cross each other (or where a coincident arc ends).

    Args:
      center: (A, 2), radius, start, span: (A,) of the arcs with radius > 0.
    Returns:
      list of ``(arc, t1, t2)`` absolute angle intervals in rad (``t1 < t2``), pieces
      duplicated by coincident arcs kept once.
    """
    A = len(radius)
    pieces, seen = [], set()
    for a in range(A):
        c1, r1, s1, w1 = center[a], radius[a], start[a], span[a]
        cuts = [0.0, w1]
        for b in range(A):
            if b == a:
                continue
            c2, r2, s2, w2 = center[b], radius[b], start[b], span[b]
            dvec = c2 - c1
            d = float(np.hypot(*dvec))
            if d < tol and abs(r1 - r2) < tol:  # same circle: the other arc's ends cut this one
                pts = [s2, s2 + w2]
                cuts += [float((t - s1) % TWO_PI) for t in pts]
                continue
            if d < tol or d > r1 + r2 + tol or d < abs(r1 - r2) - tol:
                continue
            x = (r1 * r1 - r2 * r2 + d * d) / (2 * d)
            h = math.sqrt(max(r1 * r1 - x * x, 0.0))
            ex = dvec / d
            perp = np.array([-ex[1], ex[0]])
            for sgn in (1.0, -1.0):
                p = c1 + x * ex + sgn * h * perp
                t_on_b = (math.atan2(p[1] - c2[1], p[0] - c2[0]) - s2) % TWO_PI
                if t_on_b > w2 + 1e-9 and t_on_b < TWO_PI - 1e-9:
                    continue
                cuts.append(float((math.atan2(p[1] - c1[1], p[0] - c1[0]) - s1) % TWO_PI))
        cuts = np.unique(np.clip([c for c in cuts if c <= w1 + 1e-12], 0.0, w1))
        for u1, u2 in zip(cuts[:-1], cuts[1:]):
            if u2 - u1 < 1e-10:
                continue
            mid = (s1 + 0.5 * (u1 + u2)) % TWO_PI
            key = (round(c1[0], 8), round(c1[1], 8), round(r1, 8), round(mid, 6), round(u2 - u1, 6))
            if key in seen:
                continue
            seen.add(key)
            pieces.append((a, s1 + u1, s1 + u2))
    return pieces


def zone_areas(arm: Arm, lock_mask, lock_theta0, *, offset: float = 1e-7):
    """Exact area of the tip's reachable set (fault zone) of each lock, by Green's theorem
    over the border pieces of the arcs of :func:`jaxfdi.zone_arcs`.

    The arcs are cut where they cross; a piece lies on the border when exactly one of the
    two points ``offset`` m off its midpoint (along the normal) is reachable
    (:func:`jaxfdi.is_reachable`, exact); it contributes
    ``+-(r^2 dt + r (c_x d sin t - c_y d cos t)) / 2``, signed so the zone lies on the left.
    Needs ``jax_enable_x64`` for the offset test to be meaningful (float32 headroom is
    5e-5 m).

    Args:
      arm: the arm.
      lock_mask: (L, J) bool, blocked joints; lock_theta0: (L, J) blocking angles in rad.
    Returns:
      (L,) areas in m^2 (0 for a zone that is an arc or a point).
    """

    mask = np.asarray(lock_mask, bool)
    th0 = np.asarray(lock_theta0, np.float64)
    arcs = zone_arcs(arm, Lock(mask, th0))
    c, r, s, w, v = (np.asarray(x, np.float64) if x is not arcs.valid else np.asarray(x) for x in (arcs.center, arcs.radius, arcs.start, arcs.span, arcs.valid))
    rows = []  # (lock, cx, cy, r, t1, t2)
    for L in range(mask.shape[0]):
        keep = v[L] & (r[L] > 1e-12)
        cc, rr, ss, ww = c[L][keep], r[L][keep], s[L][keep], w[L][keep]
        for a, t1, t2 in _arc_pieces(cc, rr, ss, ww):
            rows.append((L, cc[a][0], cc[a][1], rr[a], t1, t2))
    if not rows:
        return np.zeros(mask.shape[0])
    R = np.asarray(rows)
    lk = R[:, 0].astype(int)
    cx, cy, rad, t1, t2 = R[:, 1], R[:, 2], R[:, 3], R[:, 4], R[:, 5]
    tm = 0.5 * (t1 + t2)
    n = np.stack([np.cos(tm), np.sin(tm)], -1)
    mid = np.stack([cx, cy], -1) + rad[:, None] * n
    inner = reachable_chunked(arm, mask[lk], th0[lk], mid - offset * n)
    outer = reachable_chunked(arm, mask[lk], th0[lk], mid + offset * n)
    sign = np.where(inner & ~outer, 1.0, np.where(outer & ~inner, -1.0, 0.0))
    contrib = 0.5 * (rad**2 * (t2 - t1) + rad * (cx * (np.sin(t2) - np.sin(t1)) - cy * (np.cos(t2) - np.cos(t1))))
    return np.bincount(lk, weights=sign * contrib, minlength=mask.shape[0])


def grid_area(arm: Arm, lock_mask, lock_theta0, n: int = 300) -> np.ndarray:
    """Area of each lock's reachable set by counting an ``n x n`` grid of cell centres over
    the base's reach disc bounding box (a check of :func:`zone_areas`; error ~ perimeter x
    cell size). Returns (L,) m^2."""
    R = float(np.sum(np.asarray(arm.lengths)))
    h = 2 * R / n
    g = -R + h * (np.arange(n) + 0.5)
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    out = []
    for m, t in zip(np.asarray(lock_mask, bool), np.asarray(lock_theta0, np.float64)):
        count = np.sum(reachable_chunked(arm, np.broadcast_to(m, (len(pts), len(m))), np.broadcast_to(t, (len(pts), len(t))), pts))
        out.append(float(count) * h * h)
    return np.asarray(out)
