"""Compiled reach of a reactive crowd's HL humans (numba), the one implementation of
:meth:`envs.crowd.ReactiveCrowd._reachable`'s cut (its docstring derives it).

``tests/envs/test_crowd.py`` checks it against navground itself: the free distances HL computes with every
neighbour and with the kept ones are the same bit for bit, and a crowd stepped with and without the cut too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["neighbours_in_reach"]


@njit(cache=True)
def neighbours_in_reach(points, velocity, speed, margin, horizon):
    """Which neighbours may be met within ``horizon`` by each of the N humans walking at ``speed``.

    Args:
        points: (N + M, 2) m, the humans then the other neighbours (the robots' discs).
        velocity: (N + M, 2) m/s, theirs.
        speed: (N,) m/s, each human's target speed.
        margin: (N + M,) m, what the gap to each neighbour leaves off the centres' distance (the radii, HL's
            margins).
        horizon: m, HL's horizon with the float slack.

    Returns:
        ``reach`` (N, N + M) bool, neighbour j of human i when ``speed[i] * gap <= horizon * (speed[i] + |v_j|)``
        (never itself); ``humans`` (N,) int, how many humans each keeps; ``kept`` (N,) int, how many in all.
    """
    n, m = speed.shape[0], points.shape[0]
    moving = np.empty(m)
    for j in range(m):
        moving[j] = math.hypot(velocity[j, 0], velocity[j, 1])
    reach = np.zeros((n, m), dtype=np.bool_)
    humans = np.zeros(n, dtype=np.int64)
    kept = np.zeros(n, dtype=np.int64)
    for i in range(n):
        s = speed[i]
        for j in range(m):
            if j == i:
                continue
            gap = math.hypot(points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]) - margin[j]
            if s * gap <= horizon * (s + moving[j]):
                reach[i, j] = True
                kept[i] += 1
                if j < n:
                    humans[i] += 1
    return reach, humans, kept
