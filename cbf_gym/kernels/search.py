r"""Compiled core of :func:`cbf_gym.lookahead.search.search_reference` (numba), the one implementation, run every
step: the humans' predicted axes (:func:`predict_axes`, also :meth:`cbf_gym.lookahead.prediction.HumanPrediction.at`),
the check of the reference's own path, the max-min layers, the choice of the end and the back-tracking
(:func:`search`). ``tests/lookahead/test_spacetime.py`` checks the layers against an enumeration of every lattice path
with clearances from a sampled footprint, and the search's choices against their definitions. Compiled for
one signature each at import, cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

__all__ = ["predict_axes", "maximin", "backtrack", "search_axes", "search"]

_F1 = types.Array(types.float64, 1, "A", readonly=True)
_F2 = types.Array(types.float64, 2, "A", readonly=True)
_f = types.float64


@njit(types.Tuple((types.float64[:, :, ::1], types.float64[:, ::1]))(_F2, _F2, _F1, _F1, _f, _F1), cache=True)
def predict_axes(centre, velocity, turn, radius, growth, times):
    r"""Axes :math:`c(t)` (T, H, 2) and radii :math:`r(t) = r + g t` (T, H) at look-ahead ``times`` (T,).

    Each axis moves along the arc of its velocity turning at ``turn`` (rad/s; a straight line at 0):
    :math:`c(t) = c + \frac{1}{\omega}\begin{pmatrix}\sin\omega t & \cos\omega t - 1\\
    1 - \cos\omega t & \sin\omega t\end{pmatrix} v`, with its limit :math:`t v` (to second order) for
    :math:`|\omega| < 10^{-6}`.
    """
    n_t, n_h = times.shape[0], centre.shape[0]
    axes = np.empty((n_t, n_h, 2))
    radii = np.empty((n_t, n_h))
    for j in range(n_t):
        t = times[j]
        for h in range(n_h):
            w = turn[h]
            if abs(w) < 1e-6:
                a = t
                b = 0.5 * t * t * w
            else:
                a = math.sin(t * w) / w
                b = (1.0 - math.cos(t * w)) / w
            vx, vy = velocity[h, 0], velocity[h, 1]
            axes[j, h, 0] = centre[h, 0] + (a * vx - b * vy)
            axes[j, h, 1] = centre[h, 1] + (b * vx + a * vy)
            radii[j, h] = radius[h] + growth * t
    return axes, radii


@njit(types.float64[:, :, ::1](_F2, _F2, _F2, _f, types.int64, _f, _f, _f), cache=True)
def maximin(lx, ly, radii, cell, steps, hx, hy, cap):
    r""":math:`V_0..V_T` on the ``(2 steps + 1)^2`` lattice: the best worst clearance of a path to each cell.

    Args:
        lx, ly: Predicted human axes in the platform frame at steps 1..T (T, H) (m).
        radii: Their cylinder radii (T, H) (m).
        cell: Lattice edge (m); the centre cell is the platform now.
        steps: T.
        hx, hy: Footprint half-length and half-width (m).
        cap: Clearances are capped here (m): humans farther than it from a cell are not computed.

    Returns:
        (T + 1, n, n): ``-inf`` where no path reaches (outside the L1 ball of radius j at layer j).
    """
    n = 2 * steps + 1
    mid = steps
    n_h = lx.shape[1]
    values = np.full((steps + 1, n, n), -np.inf)
    values[0, mid, mid] = np.inf
    clear = np.empty((n, n))
    for j in range(1, steps + 1):
        prev = values[j - 1]
        # The clearance of every cell of the layer's L1 ball: each human lowers it only on the cells within its
        # reach (radius + cap) of the footprint, a box of cells about its axis (elsewhere its gap is >= cap).
        for i in range(mid - j, mid + j + 1):
            span = j - abs(i - mid)
            for k in range(mid - span, mid + span + 1):
                clear[i, k] = cap
        for h in range(n_h):
            px, py, r = lx[j - 1, h], ly[j - 1, h], radii[j - 1, h]
            reach = r + cap
            i0 = max(mid - j, int(math.floor((px - hx - reach) / cell)) + mid)
            i1 = min(mid + j, int(math.ceil((px + hx + reach) / cell)) + mid)
            for i in range(i0, i1 + 1):
                span = j - abs(i - mid)
                k0 = max(mid - span, int(math.floor((py - hy - reach) / cell)) + mid)
                k1 = min(mid + span, int(math.ceil((py + hy + reach) / cell)) + mid)
                x = (i - mid) * cell
                dx = abs(x - px) - hx
                dx = dx if dx > 0.0 else 0.0
                for k in range(k0, k1 + 1):
                    y = (k - mid) * cell
                    dy = abs(y - py) - hy
                    dy = dy if dy > 0.0 else 0.0
                    d2 = dx * dx + dy * dy
                    if d2 < reach * reach:
                        gap = math.sqrt(d2) - r
                        if gap < clear[i, k]:
                            clear[i, k] = gap
        for i in range(mid - j, mid + j + 1):
            span = j - abs(i - mid)
            for k in range(mid - span, mid + span + 1):
                best = prev[i, k]
                if i > 0 and prev[i - 1, k] > best:
                    best = prev[i - 1, k]
                if i < n - 1 and prev[i + 1, k] > best:
                    best = prev[i + 1, k]
                if k > 0 and prev[i, k - 1] > best:
                    best = prev[i, k - 1]
                if k < n - 1 and prev[i, k + 1] > best:
                    best = prev[i, k + 1]
                if best == -np.inf:
                    continue
                c = clear[i, k]
                values[j, i, k] = c if c < best else best
    return values


@njit(types.int64[:, ::1](types.Array(types.float64, 3, "C", readonly=False), types.int64, types.int64,
                          types.float64), cache=True)
def backtrack(values, end_i, end_k, level):
    """A lattice path (T + 1, 2) from the centre to ``(end_i, end_k)`` whose cells all hold ``level``
    (``values[j] >= level``), each step the neighbour nearest to the straight line from the centre to the end."""
    steps = values.shape[0] - 1
    n = values.shape[1]
    mid = n // 2
    path = np.empty((steps + 1, 2), dtype=np.int64)
    path[steps, 0], path[steps, 1] = end_i, end_k
    for j in range(steps - 1, -1, -1):
        i, k = path[j + 1, 0], path[j + 1, 1]
        want_i = mid + (end_i - mid) * j / steps
        want_k = mid + (end_k - mid) * j / steps
        best_i, best_k, best_cost = i, k, np.inf
        for m in range(5):
            a = i + (1 if m == 1 else -1 if m == 2 else 0)
            b = k + (1 if m == 3 else -1 if m == 4 else 0)
            if 0 <= a < n and 0 <= b < n and values[j, a, b] >= level:
                cost = (a - want_i) ** 2 + (b - want_k) ** 2
                if cost < best_cost:
                    best_i, best_k, best_cost = a, b, cost
        path[j, 0], path[j, 1] = best_i, best_k
    return path



_F3 = types.Array(types.float64, 3, "A", readonly=True)


@njit(types.Tuple((types.boolean, types.float64, types.int64[:, ::1]))(
    _F3, _F2, _f, _f, _f, _f, _f, _f, _f, types.int64, _f, _f, _f, _f), cache=True)
def search_axes(axes, radii, x, y, theta, vx, vy, dt, cell, steps, hx, hy, separation, tolerance):
    r""":func:`search` given the humans' axes (T, H, 2) and radii (T, H) at steps 1..T in the world frame.

    The humans are put in the frame of the platform at ``(x, y, theta)``. When the reference's own path
    (body velocity ``(vx, vy)`` held, footprint half sizes ``hx``, ``hy``) keeps ``separation`` from every
    cylinder at every step: ``(False, separation, [[0, 0]])``. Otherwise the layers of :func:`maximin` on
    the lattice of edge ``cell``, the end of the last layer within ``tolerance`` of the best that is nearest
    (first in row-major order) to where the reference was going, and its :func:`backtrack`:
    ``(True, the end's clearance, path)``.
    """
    n_h = axes.shape[1]
    c, s = math.cos(theta), math.sin(theta)
    lx = np.empty((steps, n_h))
    ly = np.empty((steps, n_h))
    clear = True
    for j in range(steps):
        t = dt * (j + 1)
        ax, ay = t * vx, t * vy
        for h in range(n_h):
            dx, dy = axes[j, h, 0] - x, axes[j, h, 1] - y
            lx[j, h] = c * dx + s * dy
            ly[j, h] = -s * dx + c * dy
            gx = abs(lx[j, h] - ax) - hx
            gy = abs(ly[j, h] - ay) - hy
            gx = gx if gx > 0.0 else 0.0
            gy = gy if gy > 0.0 else 0.0
            reach = radii[j, h] + separation
            if gx * gx + gy * gy < reach * reach:
                clear = False
    if clear:
        return False, separation, np.zeros((1, 2), dtype=np.int64)
    values = maximin(lx, ly, radii, cell, steps, hx, hy, separation)
    last = values[steps]
    n = last.shape[0]
    level = -np.inf
    for i in range(n):
        for k in range(n):
            if last[i, k] > level:
                level = last[i, k]
    goal_i = dt * steps * vx / cell + steps
    goal_k = dt * steps * vy / cell + steps
    end_i, end_k, best = 0, 0, np.inf
    for i in range(n):
        for k in range(n):
            if last[i, k] >= level - tolerance:
                cost = (i - goal_i) ** 2 + (k - goal_k) ** 2
                if cost < best:
                    end_i, end_k, best = i, k, cost
    return True, last[end_i, end_k], backtrack(values, end_i, end_k, last[end_i, end_k])


@njit(types.Tuple((types.boolean, types.float64, types.int64[:, ::1]))(
    _F2, _F2, _F1, _F1, _f, _f, _f, _f, _f, _f, _f, _f, types.int64, _f, _f, _f, _f), cache=True)
def search(centre, velocity, turn, radius, growth, x, y, theta, vx, vy, dt, cell, steps, hx, hy, separation,
           tolerance):
    r"""One search of :func:`cbf_gym.lookahead.search.search_reference`: ``(active, clearance, path)``.

    The humans (``centre``, ``velocity``, ``turn``, ``radius``, ``growth`` of a
    :class:`~cbf_gym.lookahead.prediction.HumanPrediction`) are predicted at steps 1..T (:func:`predict_axes`), then
    :func:`search_axes`.
    """
    times = np.empty(steps)
    for j in range(steps):
        times[j] = dt * (j + 1)
    axes, radii = predict_axes(centre, velocity, turn, radius, growth, times)
    return search_axes(axes, radii, x, y, theta, vx, vy, dt, cell, steps, hx, hy, separation, tolerance)
