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
def neighbours_in_reach(position, velocity, others, other_velocity, speed, margin, horizon):
    """Which neighbours may be met within ``horizon`` by each of the N humans walking at ``speed``.

    Args:
        position: (N, 2) m, the humans.
        velocity: (N, 2) m/s, theirs.
        others: (M, 2) m, the other neighbours (the robots' discs).
        other_velocity: (M, 2) m/s, theirs.
        speed: (N,) m/s, each human's target speed.
        margin: (N + M,) m, what the gap to each neighbour (the humans, then the others) leaves off the centres'
            distance (the radii, HL's margins).
        horizon: m, HL's horizon with the float slack.

    Returns:
        ``reach`` (N, N + M) bool, neighbour j of human i when ``speed[i] * gap <= horizon * (speed[i] + |v_j|)``
        (never itself); ``humans`` (N,) int, how many humans each keeps; ``kept`` (N,) int, how many in all;
        ``cut``, whether any human leaves any neighbour out.
    """
    n, m = position.shape[0], others.shape[0]
    points = np.empty((n + m, 2))
    moving = np.empty(n + m)
    for j in range(n + m):
        if j < n:
            points[j, 0], points[j, 1] = position[j, 0], position[j, 1]
            moving[j] = math.hypot(velocity[j, 0], velocity[j, 1])
        else:
            points[j, 0], points[j, 1] = others[j - n, 0], others[j - n, 1]
            moving[j] = math.hypot(other_velocity[j - n, 0], other_velocity[j - n, 1])
    reach = np.zeros((n, n + m), dtype=np.bool_)
    humans = np.zeros(n, dtype=np.int64)
    kept = np.zeros(n, dtype=np.int64)
    cut = False
    for i in range(n):
        s = speed[i]
        for j in range(n + m):
            if j == i:
                continue
            gap = math.hypot(points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]) - margin[j]
            if s * gap <= horizon * (s + moving[j]):
                reach[i, j] = True
                kept[i] += 1
                if j < n:
                    humans[i] += 1
            else:
                cut = True
    return reach, humans, kept, cut
