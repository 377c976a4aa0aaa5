"""Independent oracles for the tests of the compiled kernels: the segment distance (eqs. 14-24) and a walker's
closest approach to a moving point over a fan of headings (HL's reach).

- :func:`exact_distance_sq`: the minimum of program (16) in exact rational
  arithmetic. A convex quadratic on the box :math:`[0, 1]^2` takes its
  minimum at the stationary point of the lines (if that lies in the box) or
  on an edge, where it is a 1-D quadratic minimised in closed form; all
  candidates are rational in the (exactly converted) float inputs, so the
  minimum over them is exact. No tolerance, no case analysis shared with the
  kernel (which is a fixed three-step projection).
- :func:`grid_distance_sq`: brute force, :math:`f` on a grid of
  :math:`(s, t)` with a few zooms around the best point (an upper bound of
  the minimum, within the grid's resolution).
- :func:`fan_approach`: brute force over a fan's sampled headings, each one's closest approach in closed form.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np


def _clip(x: Fraction) -> Fraction:
    return min(max(x, Fraction(0)), Fraction(1))


def exact_distance_sq(a, b, c, d) -> Fraction:
    """Exact :math:`\\min_{s, t \\in [0, 1]} \\|A + s(B - A) - C - t(D - C)\\|^2` of one pair of float 3-vectors."""
    A, B, C, D = ([Fraction(float(x)) for x in p] for p in (a, b, c, d))
    u = [y - x for x, y in zip(A, B)]
    v = [y - x for x, y in zip(C, D)]
    r = [x - y for x, y in zip(A, C)]
    dot = lambda x, y: sum(p * q for p, q in zip(x, y))  # noqa: E731
    uu, uv, vv, ur, vr, rr = dot(u, u), dot(u, v), dot(v, v), dot(u, r), dot(v, r), dot(r, r)

    def f(s: Fraction, t: Fraction) -> Fraction:  # eq. 17 expanded
        return uu * s * s - 2 * uv * s * t + vv * t * t + 2 * ur * s - 2 * vr * t + rr

    candidates = []
    for s in (Fraction(0), Fraction(1)):  # edges s = 0, 1: best t
        candidates.append((s, _clip((uv * s + vr) / vv) if vv else Fraction(0)))
    for t in (Fraction(0), Fraction(1)):  # edges t = 0, 1: best s
        candidates.append((_clip((uv * t - ur) / uu) if uu else Fraction(0), t))
    det = uu * vv - uv * uv
    if det:  # the lines' stationary point, if inside the box
        s, t = (uv * vr - ur * vv) / det, (uu * vr - uv * ur) / det
        if 0 <= s <= 1 and 0 <= t <= 1:
            candidates.append((s, t))
    return min(f(s, t) for s, t in candidates)


def exact_distances(a, b, c, d) -> np.ndarray:
    """:func:`exact_distance_sq` of every pair of (N, 3) arrays, as float distances (m)."""
    return np.array([float(exact_distance_sq(*x)) ** 0.5 for x in zip(a, b, c, d)])


def grid_distance_sq(a, b, c, d, n: int = 101, refine: int = 4) -> np.ndarray:
    """Brute force for (N, 3) arrays: :math:`f` on an n x n grid of (s, t), then ``refine`` 21 x 21 zooms."""
    out = np.empty(a.shape[0])
    for k in range(0, a.shape[0], 64):
        sl = slice(k, k + 64)
        aa, bb, cc, dd = a[sl], b[sl], c[sl], d[sl]
        m = aa.shape[0]
        lo_s, lo_t, width, best = np.zeros(m), np.zeros(m), np.ones(m), np.full(m, np.inf)
        pts = n
        for _ in range(refine + 1):
            grid = np.linspace(0.0, 1.0, pts)
            s = np.clip(lo_s[:, None] + width[:, None] * grid, 0.0, 1.0)
            t = np.clip(lo_t[:, None] + width[:, None] * grid, 0.0, 1.0)
            P = aa[:, None] + s[..., None] * (bb - aa)[:, None]
            Q = cc[:, None] + t[..., None] * (dd - cc)[:, None]
            f = np.sum((P[:, :, None] - Q[:, None]) ** 2, axis=-1).reshape(m, -1)
            flat = f.argmin(axis=1)
            i, j = np.unravel_index(flat, (pts, pts))
            best = np.minimum(best, f[np.arange(m), flat])
            cell = width / (pts - 1)
            lo_s, lo_t = s[np.arange(m), i] - cell, t[np.arange(m), j] - cell
            width = 2.0 * cell
            pts = 21
        out[sl] = best
    return out


def scipy_distance_sq(a, b, c, d, target: float, tol: float) -> float:
    """Program (16) solved by L-BFGS-B on [0, 1]^2 (a general solver): the smallest squared distance found.

    Starts from the centre, then the corners, stopping once within ``tol`` of ``target`` (more starts only
    if one stalls on a flat, near-parallel valley).
    """
    from scipy.optimize import minimize

    u, v, r = b - a, d - c, a - c

    def f(x):
        g = r + x[0] * u - x[1] * v
        return g @ g, np.array([2.0 * u @ g, -2.0 * v @ g])

    best = np.inf
    for x0 in ((0.5, 0.5), (0.0, 1.0), (1.0, 0.0), (0.0, 0.0), (1.0, 1.0)):
        best = min(best, minimize(f, x0, jac=True, method="L-BFGS-B", bounds=[(0, 1), (0, 1)],
                                  options={"ftol": 1e-15, "gtol": 1e-13, "maxiter": 500}).fun)
        if best - target <= tol:
            break
    return float(best)


def fan_approach(d, v, speed: float, duration: float, headings) -> float:
    """The smallest distance (m) between a point at ``d + v t`` and a walker from the origin at ``speed`` along any
    of ``headings`` (rad, absolute) for t in [0, ``duration``]: each heading's closest approach of a point to a
    segment, in closed form. Every value it returns is a distance the two reach; the fan's true minimum lies at
    most ``speed * duration`` times half the headings' spacing below it."""
    d, v, headings = np.asarray(d, dtype=float), np.asarray(v, dtype=float), np.asarray(headings, dtype=float)
    w = speed * np.stack([np.cos(headings), np.sin(headings)], axis=1) - v  # the walker relative to the point
    t = np.clip((w @ d) / np.maximum(np.einsum("hk,hk->h", w, w), 1e-300), 0.0, duration)
    return float(np.hypot(*(d[None] - w * t[:, None]).T).min())
