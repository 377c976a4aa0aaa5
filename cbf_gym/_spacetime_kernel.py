r"""Compiled core of :func:`cbf_gym.spacetime.search_reference` (numba): the max-min layers and the
back-tracking, the one implementation, run every step the search is active. ``tests/test_spacetime.py``
checks it against an enumeration of every lattice path with clearances from a sampled footprint.
Compiled for one signature at import, cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

__all__ = ["maximin", "backtrack"]

_F2 = types.Array(types.float64, 2, "A", readonly=True)
_f = types.float64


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
    for j in range(1, steps + 1):
        prev = values[j - 1]
        for i in range(mid - j, mid + j + 1):
            span = j - abs(i - mid)
            x = (i - mid) * cell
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
                y = (k - mid) * cell
                clear = cap
                for h in range(n_h):
                    dx = abs(x - lx[j - 1, h]) - hx
                    dy = abs(y - ly[j - 1, h]) - hy
                    dx = dx if dx > 0.0 else 0.0
                    dy = dy if dy > 0.0 else 0.0
                    reach = radii[j - 1, h] + cap
                    d2 = dx * dx + dy * dy
                    if d2 < reach * reach:
                        gap = math.sqrt(d2) - radii[j - 1, h]
                        if gap < clear:
                            clear = gap
                values[j, i, k] = clear if clear < best else best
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
