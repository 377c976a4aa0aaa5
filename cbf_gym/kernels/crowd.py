"""Compiled reach of a reactive crowd's HL humans (numba), the one implementation of
:meth:`envs.crowd.ReactiveCrowd._reachable`'s cut (its docstring derives it).

``tests/envs/test_crowd.py`` checks it against navground itself: HL's command and its free distances along the
headings it tries are the same bit for bit with every neighbour and with the kept ones (placed about the reach),
and so is a crowd stepped with and without the cut.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["neighbours_in_reach"]


@njit(cache=True)
def _may_touch(dx, dy, vx, vy, radius, speed, duration):
    r"""Whether a walker at ``speed`` (any heading) can come within ``radius`` of a point at ``(dx, dy)`` moving at
    ``(vx, vy)`` within ``duration``: :math:`\lVert d + v t\rVert \le R + s t` for some :math:`t \in [0, T]`,
    i.e. :math:`f(t) = (\lVert v\rVert^2 - s^2) t^2 + 2 (d \cdot v - R s) t + \lVert d\rVert^2 - R^2 \le 0` there
    (a necessary condition for every heading: the walker is within :math:`s t` of its start)."""
    a = vx * vx + vy * vy - speed * speed
    b = 2.0 * (dx * vx + dy * vy - radius * speed)
    c = dx * dx + dy * dy - radius * radius
    lowest = min(c, (a * duration + b) * duration + c)
    if a > 0.0 and 0.0 < -b < 2.0 * a * duration:  # the vertex inside (0, T)
        lowest = min(lowest, c - b * b / (4.0 * a))
    return lowest <= 0.0


@njit(cache=True)
def neighbours_in_reach(position, velocity, goal, others, other_velocity, speed, margin, touching, horizon,
                        stopping, cone):
    """Which neighbours each of the N humans walking at ``speed`` towards ``goal`` may meet within ``horizon``.

    Args:
        position: (N, 2) m, the humans.
        velocity: (N, 2) m/s, theirs.
        goal: (N, 2) m, the point each walks to.
        others: (M, 2) m, the other neighbours (the robots' discs).
        other_velocity: (M, 2) m/s, theirs.
        speed: (N,) m/s, each human's target speed.
        margin: (N + M,) m, what the gap to each neighbour (the humans, then the others) leaves off the centres'
            distance (the radii, HL's margins).
        touching: (N + M,) m, the centres' distance the discs touch at, with the float slack.
        horizon: m, HL's horizon with the float slack.
        stopping: (N,) m, a neighbour this near (gap) is kept whatever its motion (HL's speed rule, with slack).
        cone: rad, the headings tried lie within this of the direction to the goal (with slack).

    Returns:
        ``reach`` (N, N + M) bool: neighbour j of human i unless its gap g exceeds ``stopping[i]`` and either
        ``s g > horizon * c``, c the fastest the gap can close, ``s max(u . e) - u . v_j`` over headings e in the
        cone (u the unit vector to j), or the discs cannot touch within ``horizon / s`` whichever way the human
        walks (:func:`_may_touch`, at ``touching``); never itself; ``humans`` (N,) int, how many
        humans each keeps; ``kept`` (N,) int, how many in all; ``cut``, whether any human leaves any neighbour
        out.
    """
    n, m = position.shape[0], others.shape[0]
    points = np.empty((n + m, 2))
    moving = np.empty((n + m, 2))
    for j in range(n + m):
        if j < n:
            points[j, 0], points[j, 1] = position[j, 0], position[j, 1]
            moving[j, 0], moving[j, 1] = velocity[j, 0], velocity[j, 1]
        else:
            points[j, 0], points[j, 1] = others[j - n, 0], others[j - n, 1]
            moving[j, 0], moving[j, 1] = other_velocity[j - n, 0], other_velocity[j - n, 1]
    cos_cone, sin_cone = math.cos(cone), math.sin(cone)
    reach = np.zeros((n, n + m), dtype=np.bool_)
    humans = np.zeros(n, dtype=np.int64)
    kept = np.zeros(n, dtype=np.int64)
    cut = False
    for i in range(n):
        s = speed[i]
        duration = horizon / s if s > 0.0 else 0.0
        gx, gy = goal[i, 0] - points[i, 0], goal[i, 1] - points[i, 1]
        to_goal = math.hypot(gx, gy)
        aimed = to_goal > 1e-6  # else keep every neighbour (HL stands at its target anyway)
        if aimed:
            gx, gy = gx / to_goal, gy / to_goal
        for j in range(n + m):
            if j == i:
                continue
            dx, dy = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]
            distance = math.hypot(dx, dy)
            gap = distance - margin[j]
            keep = True
            if aimed and gap > stopping[i]:
                ux, uy = dx / distance, dy / distance
                c = ux * gx + uy * gy  # cos of the angle between u and the way to the goal
                if c >= cos_cone:
                    nearest = 1.0  # a heading in the cone points at j
                else:
                    nearest = c * cos_cone + math.sqrt(max(1.0 - c * c, 0.0)) * sin_cone
                closing = s * nearest - (ux * moving[j, 0] + uy * moving[j, 1])
                keep = s * gap <= horizon * closing
                if keep and s > 0.0:  # and the discs can touch within the horizon, walking any way at s
                    keep = _may_touch(dx, dy, moving[j, 0], moving[j, 1], touching[j], s, duration)
            if keep:
                reach[i, j] = True
                kept[i] += 1
                if j < n:
                    humans[i] += 1
            else:
                cut = True
    return reach, humans, kept, cut
