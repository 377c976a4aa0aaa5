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
def _roots(a, b, c):
    """The real roots ``(low, high)`` of :math:`a t^2 + b t + c` (``a != 0``), found without cancellation; NaNs
    if it has none."""
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return math.nan, math.nan
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    if q == 0.0:
        return 0.0, 0.0
    first, second = q / a, c / q
    return (first, second) if first <= second else (second, first)


@njit(cache=True)
def _passes(dx, dy, wx, wy, radius, duration):
    r"""Whether :math:`\lVert d - w t\rVert \le R` for some :math:`t \in [0, T]` (a point moving at ``w`` from
    ``d`` against a disc at the origin)."""
    ww = wx * wx + wy * wy
    t = 0.0 if ww == 0.0 else min(max((dx * wx + dy * wy) / ww, 0.0), duration)
    qx, qy = dx - wx * t, dy - wy * t
    return qx * qx + qy * qy <= radius * radius


@njit(cache=True)
def _in_cone(dx, dy, vx, vy, t, gx, gy, cos_cone):
    """Whether ``d + v t`` lies within the cone round the unit ``(gx, gy)`` (its half-angle's cosine ``cos_cone``)."""
    px, py = dx + vx * t, dy + vy * t
    return px * gx + py * gy >= cos_cone * math.sqrt(px * px + py * py)


@njit(cache=True)
def _may_meet(dx, dy, vx, vy, radius, speed, duration, gx, gy, cos_cone, sin_cone):
    r"""Whether a walker at the origin, walking at ``speed`` along a heading :math:`e` within the cone (half-angle
    :math:`\alpha` with cosine ``cos_cone`` and sine ``sin_cone``, round the unit ``(gx, gy)``), can come within
    ``radius`` :math:`R` of a point at :math:`d` = ``(dx, dy)`` moving at :math:`v` = ``(vx, vy)`` within
    ``duration`` :math:`T`: :math:`\lVert p(t) - s t e\rVert \le R` for some :math:`e` and
    :math:`t \in [0, T]`, :math:`p(t) = d + v t`. Needs :math:`\lVert d\rVert > R`.

    At time :math:`t` the walker is somewhere on the arc of radius :math:`s t` over the cone, and the point's
    distance to that arc is :math:`\lvert \lVert p\rVert - s t\rvert` where :math:`p` lies in the cone, else its
    distance to the nearer end (the arc spans more than half a turn). So it is met either along an end heading
    (:func:`_passes`, twice) or at a time when :math:`p` lies in the cone and
    :math:`\phi(t) = \lVert p\rVert - s t \in [-R, R]`. :math:`\phi` is convex with :math:`\phi(0) > R`:
    :math:`\phi \le R` on one interval :math:`[t_1, t_2]`, the roots of
    :math:`f(t) = (\lVert v\rVert^2 - s^2) t^2 + 2 (d \cdot v - R s) t + \lVert d\rVert^2 - R^2` (none in
    :math:`[0, T]`: never met), and :math:`\phi < -R` (the arc gone past the point) on one open interval
    :math:`J` after :math:`R / s`, those of :math:`h` (:math:`f` with :math:`+ R s`). The points outside the cone
    form a convex cone (:math:`\alpha \ge \pi / 2`), so :math:`p` enters the cone on a piece of
    :math:`[t_1, t_2] \setminus J` exactly when it is in the cone at one of the piece's ends. With
    :math:`\alpha < \pi / 2` the pieces count as met.
    """
    a = vx * vx + vy * vy - speed * speed
    b = 2.0 * (dx * vx + dy * vy - radius * speed)
    c = dx * dx + dy * dy - radius * radius
    if a == 0.0:
        if b >= 0.0:
            return False
        first, last = -c / b, duration
    else:
        low, high = _roots(a, b, c)
        if math.isnan(low) or (a > 0.0 and low < 0.0):  # f > 0 everywhere, or only before 0 (f(0) = c > 0)
            return False
        first, last = (low, min(high, duration)) if a > 0.0 else (high, duration)
    if first > duration:
        return False
    for side in (1.0, -1.0):  # the arc's ends
        ex = speed * (gx * cos_cone - side * gy * sin_cone) - vx
        ey = speed * (side * gx * sin_cone + gy * cos_cone) - vy
        if _passes(dx, dy, ex, ey, radius, duration):
            return True
    if cos_cone > 0.0:
        return True
    # J = (inside, outside) within (max(first, R / s), last)
    inside, outside = math.inf, -math.inf
    after = max(first, radius / speed)
    if last > after:
        bh = 2.0 * (dx * vx + dy * vy + radius * speed)  # h's
        if a == 0.0:
            if bh < 0.0:
                inside, outside = -c / bh, math.inf
        else:
            low, high = _roots(a, bh, c)
            if not math.isnan(low):
                inside, outside = (low, high) if a > 0.0 else (high, math.inf)
        inside, outside = max(inside, after), min(outside, last)
    if inside >= outside:  # J empty: one piece, [first, last]
        inside = outside = last
    if _in_cone(dx, dy, vx, vy, first, gx, gy, cos_cone) or _in_cone(dx, dy, vx, vy, inside, gx, gy, cos_cone):
        return True
    return outside < last and (_in_cone(dx, dy, vx, vy, outside, gx, gy, cos_cone)  # the piece after J
                               or _in_cone(dx, dy, vx, vy, last, gx, gy, cos_cone))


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
        cone (u the unit vector to j), or the discs cannot touch within ``horizon / s`` along any heading in the
        cone (:func:`_may_meet`, at ``touching``); never itself; ``humans`` (N,) int, how many humans each keeps;
        ``kept`` (N,) int, how many in all; ``cut``, whether any human leaves any neighbour out.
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
        to_goal = math.sqrt(gx * gx + gy * gy)
        aimed = to_goal > 1e-6  # else keep every neighbour (HL stands at its target anyway)
        if aimed:
            gx, gy = gx / to_goal, gy / to_goal
        for j in range(n + m):
            if j == i:
                continue
            dx, dy = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]
            distance = math.sqrt(dx * dx + dy * dy)
            gap = distance - margin[j]
            keep = True
            if aimed and gap > stopping[i]:
                inverse = 1.0 / distance
                ux, uy = dx * inverse, dy * inverse
                c = ux * gx + uy * gy  # cos of the angle between u and the way to the goal
                if c >= cos_cone:
                    nearest = 1.0  # a heading in the cone points at j
                else:
                    nearest = c * cos_cone + math.sqrt(max(1.0 - c * c, 0.0)) * sin_cone
                closing = s * nearest - (ux * moving[j, 0] + uy * moving[j, 1])
                keep = s * gap <= horizon * closing
                if keep and s > 0.0:  # and the discs can touch within the horizon along a heading in the cone
                    keep = _may_meet(dx, dy, moving[j, 0], moving[j, 1], touching[j], s, duration, gx, gy,
                                     cos_cone, sin_cone)
            if keep:
                reach[i, j] = True
                kept[i] += 1
                if j < n:
                    humans[i] += 1
            else:
                cut = True
    return reach, humans, kept, cut
