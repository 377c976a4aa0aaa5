"""Compiled state of many scripted humans' paths at one time (numba), the one implementation of
:meth:`cbf_gym.scenarios.HumanPath.state` at a scalar time and of :meth:`cbf_gym.scenarios.PathSet.states`.

The paths are packed end to end (:func:`cbf_gym.scenarios.scripted.pack_paths`): path ``p``'s vertices, arc
lengths and edge directions are rows ``v0[p]:v0[p + 1]`` (its last direction row is padding), its legs (the walk
over one period, pingpong paths walked back too) rows ``l0[p]:l0[p + 1]`` (the last leg row is the period, the
others padding). ``tests/kernels/test_path_kernel.py`` checks the kernel against the numpy evaluation of
:meth:`HumanPath.state` at an array of times (the oracle) and against points walked off by hand.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["path_states"]


@njit(cache=True)
def path_states(t, rows, turn_distance, phase, speed, period, length, pingpong, v0, cumulative, vertices, directions,
                l0, leg_start, leg_heading, leg_turn, leg_half):
    """(position (H, 2) m, heading (H,) rad in (-pi, pi], distance walked (H,) m) of paths ``rows`` at time ``t`` (s).

    Path ``rows[h]`` has walked ``phase + speed t`` (m); its position lies on the polyline (pingpong: walked back
    over the second half of its period), its heading is the walking direction, turned gradually over
    ``turn_distance[h]`` m round each corner when that is positive (:meth:`HumanPath.heading`).
    """
    n = rows.shape[0]
    position = np.empty((n, 2))
    heading = np.empty(n)
    distance = np.empty(n)
    for h in range(n):
        p = rows[h]
        walked = phase[p] + speed[p] * t
        s = walked % period[p]
        along_path, sign = s, 1.0
        if pingpong[p] and s >= length[p]:
            along_path, sign = period[p] - s, -1.0
        a, b = v0[p], v0[p + 1]
        edge = np.searchsorted(cumulative[a:b], along_path, side="right") - 1
        k = a + min(max(edge, 0), b - a - 2)
        along = along_path - cumulative[k]
        dx, dy = directions[k, 0], directions[k, 1]
        position[h, 0] = vertices[k, 0] + along * dx
        position[h, 1] = vertices[k, 1] + along * dy
        distance[h] = walked
        turn = turn_distance[h]
        if turn <= 0.0:
            heading[h] = math.atan2(sign * dy, sign * dx)
            continue
        c, e = l0[p], l0[p + 1]
        legs = e - c - 1
        leg = min(max(np.searchsorted(leg_start[c:e], s, side="right") - 1, 0), legs - 1)
        following = (leg + 1) % legs
        angle = leg_heading[c + leg]
        half = min(0.5 * turn, leg_half[c + leg])
        half_next = min(0.5 * turn, leg_half[c + following])
        after = s - leg_start[c + leg]  # since the corner at the start of this leg
        before = leg_start[c + leg + 1] - s  # to the corner at its end
        if after < half:
            angle -= (0.5 - after / (2.0 * half)) * leg_turn[c + leg]
        elif before < half_next:
            angle += (0.5 - before / (2.0 * half_next)) * leg_turn[c + following]
        heading[h] = math.pi - (math.pi - angle) % (2.0 * math.pi)
    return position, heading, distance
