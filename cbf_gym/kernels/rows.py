r"""Compiled twins of the shield's per-step numpy code (numba): the path :class:`~cbf_gym.shield.filter.SafetyFilter` runs.

A shield step is a few hundred scalar operations per segment pair, and
numpy spends most of it in the overhead of ~150 calls on arrays of a few
hundred elements (``docs/benchmarks.md``). These kernels do the same
arithmetic in compiled loops, one call per stage:

- :func:`pair_geometry`: the segment distances of the robot's 7 segments
  against the M obstacle segments (eqs. 14-24,
  :func:`cbf_gym.core.geometry.segment_distance`), the reduction to the 4 robot
  objects (:data:`cbf_gym.core.kinematics.OBJECT_SEGMENTS`), the closest points,
  normals and point velocities, and the threat index of every pair (eqs.
  25-27, :func:`cbf_gym.core.threat.threat_index`), leaving out the bodies
  provably out of reach (:func:`body_bounds`);
- :func:`with_margin`: the worst case of lost tracks
  (:func:`cbf_gym.shield.filter.with_margin`);
- :func:`select_rows`: the pairs that get a DCBF row in each shield mode
  (eqs. 24, 28-31 and their per-body form, :mod:`cbf_gym.shield.selection`);
- :func:`step_pairs`: the three above in one call, as the safety filter runs them;
- :func:`dcbf_rows`: the rows :math:`G \nu \le h` of eqs. 36-37, blended
  (eqs. 32, 35) or tightened per row (:class:`cbf_gym.core.barriers.TightenedBarrier`).

The numpy modules stay the readable reference, and ``tests/kernels/test_kernels.py``
checks these against them on random and degenerate scenes. Every
floating-point operation is the reference's, in the reference's order, so
the results agree bit for bit on a machine whose BLAS ``ddot`` fuses
multiply-adds (numpy's ``vecdot`` of 3-vectors is
:math:`\mathrm{fma}(x_2, y_2, \mathrm{fma}(x_1, y_1, x_0 y_0))` here; :func:`_dot3`
does the same with ``llvm.fma``). Elsewhere they agree to rounding.

The segment distance itself (eqs. 14-24) and the helpers :func:`_dot3`
(``_fma``, ``_clip01``) live in :mod:`cbf_gym.kernels.segment`, shared with
the robot kernels and the shape bounds.

Each kernel is compiled for one signature only (float64 and int64 arrays of
any layout, read-only accepted; float64 and int64 scalars) when this module
is imported (the safety filter imports it at its first compiled step), and
cached on disk (in ``__pycache__`` or ``NUMBA_CACHE_DIR``), keyed on this
file and, for the kernels that call it, on :mod:`cbf_gym.kernels.segment`
(:func:`cbf_gym.kernels.cache.njit_cached`): the first import after an
install or an edit of either file compiles, later imports load the cache
(times: ``docs/benchmarks.md``, "Figures moved from docstrings").
The constants below repeat those of the reference modules (numba freezes
globals into its cache, so they live in this file; the tests check that
they agree).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from cbf_gym.kernels import segment as _segment_kernel
from cbf_gym.kernels.cache import njit_cached
from cbf_gym.kernels.segment import _dot3, bounding_ball, segment_closest

from cbf_gym import modes as _modes
from cbf_gym.modes import BARRIER_CODES, MARGIN_CODES, PAIR_CODES

__all__ = ["pair_geometry", "body_bounds", "with_margin", "select_rows", "step_pairs", "dcbf_rows"]

# The codes of a mode's entry (cbf_gym.modes.MODES): its pair selection, barrier and margin. The kernels
# branch on these, never on a mode's name, so the numpy reference and this path read the same entry.
_CLOSEST, _CLOSEST_THREATENED, _NEAR, _PER_BODY = (PAIR_CODES[k] for k in ("closest", "closest_threatened", "near",
                                                                        "per_body"))
_BLENDED = BARRIER_CODES["blended"]
_THREAT_DECAY, _THREAT_MARGIN = MARGIN_CODES["threat_decay"], MARGIN_CODES["threat_margin"]
_BODY_HUMAN = 0  # cbf_gym.core.obstacles.BODY_HUMAN: the columns a mode without human velocity takes as static

# Constants of the reference modules (checked equal in tests/kernels/test_kernels.py).
ZERO_LENGTH_SQ = _segment_kernel.ZERO_LENGTH_SQ  # the segment distance's (eqs. 14-24), for the tests
PARALLEL_SIN_SQ = _segment_kernel.PARALLEL_SIN_SQ
TOUCH_DISTANCE = 1e-12  # cbf_gym.core.threat.TOUCH_DISTANCE
V_TOL = 1e-9  # cbf_gym.core.threat.threat_index's default v_tol (m/s)
NORMAL_FLOOR = 1e-12  # cbf_gym.shield.filter.pair_geometry: normal = (p - q) / max(d, 1e-12)
#: Slack (m) of :func:`body_bounds`, far above the rounding of the bound's few operations.
REACH_SLACK = 1e-9
SEGMENT_ENDPOINTS = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7]], dtype=np.int64)
OBJECT_SEGMENTS = np.array([[0, 1, 2, 3], [4, 4, 4, 4], [5, 5, 5, 5], [6, 6, 6, 6]], dtype=np.int64)
_TINY = float(np.finfo(np.float64).tiny)
_SEG_A = SEGMENT_ENDPOINTS[:, 0].copy()
_SEG_B = SEGMENT_ENDPOINTS[:, 1].copy()
_N_OBJECTS = OBJECT_SEGMENTS.shape[0]


def _array(dtype: types.Type, ndim: int) -> types.Array:
    return types.Array(dtype, ndim, "A", readonly=True)


_F1, _F2, _F3 = _array(types.float64, 1), _array(types.float64, 2), _array(types.float64, 3)
_I1, _I2 = _array(types.int64, 1), _array(types.int64, 2)
_f, _i = types.float64, types.int64


#: The kernels that call :mod:`cbf_gym.kernels.segment` (the segment distance, :func:`_dot3`) are cached
#: on its source too (:mod:`cbf_gym.kernels.cache`).
_DEPENDS = (_segment_kernel, _modes)  # the mode codes are frozen into the compiled code too


@njit(inline="always")
def _threat(px, py, pz, qx, qy, qz, vrx, vry, vrz, vhx, vhy, vhz, d_min, dt, k_max):
    r"""Threat index :math:`k` of one pair (eqs. 25-27), the operations of :func:`cbf_gym.core.threat.threat_index`."""
    wx, wy, wz = qx - px, qy - py, qz - pz
    vx, vy, vz = vrx - vhx, vry - vhy, vrz - vhz
    vv = _dot3(vx, vy, vz, vx, vy, vz)
    vw = _dot3(vx, vy, vz, wx, wy, wz)
    d = math.sqrt(_dot3(wx, wy, wz, wx, wy, wz))
    moving = vv > V_TOL * V_TOL
    touching = d <= TOUCH_DISTANCE
    approaching = moving and vw > 0.0 and not touching
    proj = vw / vv if approaching else 0.0
    ex, ey, ez = wx - proj * vx, wy - proj * vy, wz - proj * vz  # miss vector: d sin(theta) long
    miss = math.sqrt(_dot3(ex, ey, ez, ex, ey, ez))
    if d_min >= _TINY:
        k_a = 1.0 - miss / d_min
    else:
        k_a = -np.inf if miss > 0.0 else 1.0
    k_i = 0.0
    if approaching:  # k_I = |v|^2 dt / (v.w), the denominator floored so the cap applies without overflow
        floor = vv * (dt / k_max)
        k_i = (vv * dt) / (vw if not vw < floor else floor)
    if k_i > k_max:
        k_i = k_max
    if touching and moving:
        k_i = k_max
    k = k_i * (k_a + 1.0) if k_a >= 0.0 else 0.0  # eq. 27
    return k_max if k > k_max else k


@njit(inline="always")
def _body_groups(body):
    """The obstacle segments grouped by body: ``columns`` (M,) sorted by body (stable: increasing within each),
    and ``starts`` (B + 1,), group g being ``columns[starts[g]:starts[g + 1]]``, bodies in increasing order."""
    m = body.shape[0]
    columns = np.argsort(body, kind="mergesort")
    starts = np.empty(m + 1, np.int64)
    g = 0
    for w in range(m):
        if w == 0 or body[columns[w]] != body[columns[w - 1]]:
            starts[g] = w
            g += 1
    starts[g] = m
    return columns, starts[:g + 1]


@njit(inline="always")
def _body_bounds(c, d, body, margin, ox, oy, oz, radius):
    """:func:`body_bounds` round the ball of centre ``(ox, oy, oz)`` and ``radius``."""
    n_body = 0
    for n in range(body.shape[0]):
        n_body = max(n_body, body[n] + 1)
    bound = np.full(n_body, np.inf)
    for n in range(c.shape[0]):
        cx, cy, cz = c[n, 0], c[n, 1], c[n, 2]
        vx, vy, vz = d[n, 0] - cx, d[n, 1] - cy, d[n, 2] - cz
        eps = _dot3(vx, vy, vz, vx, vy, vz)
        t = _dot3(vx, vy, vz, ox - cx, oy - cy, oz - cz) / eps if eps > 0.0 else 0.0
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        dx, dy, dz = cx + t * vx - ox, cy + t * vy - oy, cz + t * vz - oz
        lower = math.sqrt(dx * dx + dy * dy + dz * dz) - radius - margin[n] - REACH_SLACK
        b = body[n]
        if math.isnan(lower) or lower < bound[b]:  # NaN sticks: no later segment replaces it
            if not math.isnan(bound[b]):
                bound[b] = lower
    return bound


@njit_cached((_F2, _F2, _F2, _I1, _F1), depends=_DEPENDS)
def body_bounds(keypoints, c, d, body, margin):
    r"""A lower bound of each obstacle body's distance to the robot's segments, less its margin (m), shape
    (max(body) + 1,) (``inf`` for a number without segments, NaN for a body with a non-finite point).

    Segment :math:`n`'s bound is its distance to the centroid of the robot's keypoints, less the largest
    keypoint distance from the centroid (every robot segment lies in that ball,
    :func:`cbf_gym.kernels.segment.bounding_ball`), less its margin :math:`m_n` and :data:`REACH_SLACK`; a
    body's is the smallest of its segments'.
    """
    ox, oy, oz, radius = bounding_ball(keypoints)
    return _body_bounds(c, d, body, margin, ox, oy, oz, radius)


@njit(inline="always")
def _within_reach(keypoints, c, d, body, margin, reach):
    r"""Per body number: whether :func:`pair_geometry` computes its pairs (``reach`` finite).

    A body is left out when its bound (:func:`body_bounds`) is at least ``reach`` and at least an upper bound
    of the smallest distance of all pairs: :math:`\min_{n, k} \|C_n - K_k\|`, the nearest of the obstacle
    segments' first points to the robot's keypoints (a keypoint is a point of a robot segment, :math:`C_n` of
    segment :math:`n`). A body's bound is below its distance (by :data:`REACH_SLACK` at least), so the body of
    the closest pair is always computed: no pair left out is closer than the closest pair, and none is within
    ``reach``. A NaN bound is computed.
    """
    ox, oy, oz, radius = bounding_ball(keypoints)
    bound = _body_bounds(c, d, body, margin, ox, oy, oz, radius)
    compute = np.ones(bound.size, dtype=np.bool_)
    nearest = np.inf  # the smallest squared distance of a segment's first point to a keypoint
    for n in range(c.shape[0]):
        for k in range(keypoints.shape[0]):
            d2 = (c[n, 0] - keypoints[k, 0]) ** 2 + (c[n, 1] - keypoints[k, 1]) ** 2 + (c[n, 2] - keypoints[k, 2]) ** 2
            if d2 < nearest:
                nearest = d2
    upper = math.sqrt(nearest)
    for b in range(bound.size):
        compute[b] = not (bound[b] >= reach and bound[b] >= upper)
    return compute


@njit
def _pair_geometry(keypoints, keypoint_velocity, c, d, vc, vd, body, margin, d_min, dt, k_max, reach):
    """:func:`pair_geometry`'s body, for it and :func:`step_pairs`."""
    m = c.shape[0]
    n_obj, width = OBJECT_SEGMENTS.shape
    limited = reach < np.inf
    # With a reach, the pairs left out keep these fills: distance inf, everything else 0 (no threat, no row).
    distance = np.full((n_obj, m), np.inf) if limited else np.empty((n_obj, m))
    segment = np.zeros((n_obj, m), dtype=np.int64)
    s_out, t_out = np.zeros((n_obj, m)), np.zeros((n_obj, m))
    p_out, q_out, normal = np.zeros((n_obj, m, 3)), np.zeros((n_obj, m, 3)), np.zeros((n_obj, m, 3))
    v_robot, v_obstacle, k = np.zeros((n_obj, m, 3)), np.zeros((n_obj, m, 3)), np.zeros((n_obj, m))
    n_seg = _SEG_A.shape[0]
    u = np.empty((n_seg, 3))  # u = B - A of the robot segments, and alpha = u.u
    alpha = np.empty(n_seg)
    for j in range(n_seg):
        for x in range(3):
            u[j, x] = keypoints[_SEG_B[j], x] - keypoints[_SEG_A[j], x]
        alpha[j] = _dot3(u[j, 0], u[j, 1], u[j, 2], u[j, 0], u[j, 1], u[j, 2])
    seg_d, seg_s, seg_t = np.empty(n_seg), np.empty(n_seg), np.empty(n_seg)
    finite = True
    compute = _within_reach(keypoints, c, d, body, margin, reach) if limited else np.ones(1, dtype=np.bool_)
    for n in range(m):
        if limited and not compute[body[n]]:
            continue  # out of reach: the fills
        cx, cy, cz = c[n, 0], c[n, 1], c[n, 2]
        vx, vy, vz = d[n, 0] - cx, d[n, 1] - cy, d[n, 2] - cz
        eps = _dot3(vx, vy, vz, vx, vy, vz)
        for j in range(n_seg):  # eqs. 14-24 for robot segment j
            a = _SEG_A[j]
            seg_s[j], seg_t[j], seg_d[j] = segment_closest(
                keypoints[a, 0], keypoints[a, 1], keypoints[a, 2], u[j, 0], u[j, 1], u[j, 2], alpha[j],
                cx, cy, cz, vx, vy, vz, eps)
        for i in range(n_obj):  # the object's member of the smallest distance (np.argmin: first NaN, else first min)
            best = OBJECT_SEGMENTS[i, 0]
            if not math.isnan(seg_d[best]):
                for w in range(1, width):
                    j = OBJECT_SEGMENTS[i, w]
                    if math.isnan(seg_d[j]):
                        best = j
                        break
                    if seg_d[j] < seg_d[best]:
                        best = j
            dist, s, t = seg_d[best], seg_s[best], seg_t[best]
            if not math.isfinite(dist):
                finite = False
            a, b = _SEG_A[best], _SEG_B[best]
            distance[i, n], segment[i, n], s_out[i, n], t_out[i, n] = dist, best, s, t
            for x in range(3):
                p_out[i, n, x] = s * u[best, x] + keypoints[a, x]
                q_out[i, n, x] = t * (d[n, x] - c[n, x]) + c[n, x]
            floor = dist if dist > NORMAL_FLOOR or math.isnan(dist) else NORMAL_FLOOR
            for x in range(3):
                normal[i, n, x] = (p_out[i, n, x] - q_out[i, n, x]) / floor
                v_robot[i, n, x] = (1.0 - s) * keypoint_velocity[a, x] + s * keypoint_velocity[b, x]
                v_obstacle[i, n, x] = (1.0 - t) * vc[n, x] + t * vd[n, x]
            k[i, n] = _threat(p_out[i, n, 0], p_out[i, n, 1], p_out[i, n, 2],
                              q_out[i, n, 0], q_out[i, n, 1], q_out[i, n, 2],
                              v_robot[i, n, 0], v_robot[i, n, 1], v_robot[i, n, 2],
                              v_obstacle[i, n, 0], v_obstacle[i, n, 1], v_obstacle[i, n, 2], d_min, dt, k_max)
    if not finite:
        raise ValueError("pair_geometry: an obstacle segment contains NaN or inf")
    return distance, segment, s_out, t_out, p_out, q_out, normal, v_robot, v_obstacle, k


@njit_cached((_F2, _F2, _F2, _F2, _F2, _F2, _I1, _F1, _f, _f, _f, _f), depends=_DEPENDS)
def pair_geometry(keypoints, keypoint_velocity, c, d, vc, vd, body, margin, d_min, dt, k_max, reach):
    r"""All (robot object, obstacle segment) pairs of one step: distances, closest points, velocities, threat.

    For every obstacle segment :math:`n` and robot segment :math:`j`, the
    closest points of eqs. 14-24 (:func:`cbf_gym.kernels.segment.segment_closest`,
    the formulas of :func:`cbf_gym.core.geometry.segment_distance`); per robot object the member
    segment of the smallest distance (ties to the first, as ``argmin``); then
    the normal :math:`(P - Q)/\max(d, 10^{-12})`, the velocities
    :math:`V_r(P) = (1 - s) V_A + s V_B` and :math:`V_h(Q) = (1 - t) V_C + t V_D`,
    and the threat index (eqs. 25-27).

    A body out of reach is left out (:func:`_within_reach`, ``reach``): its pairs get distance ``inf`` and
    zeros; it is no closer than the closest pair, so the smallest distance is exact.

    Args:
        keypoints: Robot keypoints (8, 3) (m).
        keypoint_velocity: Their velocities under the reference action (8, 3) (m/s).
        c, d: Obstacle segments' endpoints (M, 3) (m).
        vc, vd: Their velocities (M, 3) (m/s).
        body: Body number of every obstacle segment (M,), ints >= 0.
        margin: Lost-track margin of every obstacle segment (M,) (m).
        d_min, dt, k_max: :math:`D_{min}` (m), the control period (s), the cap of :math:`k`.
        reach: Bodies whose bound is at least this far are out of reach (m); ``inf``: every pair.

    Returns:
        ``(distance, segment, s, t, p, q, normal, v_robot, v_obstacle, k)``, the
        fields of :class:`~cbf_gym.shield.filter.PairGeometry`, shapes (4, M) and (4, M, 3).

    Raises:
        ValueError: an object's distance is NaN or inf (a non-finite obstacle coordinate).
    """
    return _pair_geometry(keypoints, keypoint_velocity, c, d, vc, vd, body, margin, d_min, dt, k_max, reach)


@njit
def _with_margin(p, q, normal, v_robot, v_obstacle, distance, margin, margin_rate, d_min, dt, k_max):
    """:func:`with_margin`'s body, for it and :func:`step_pairs`."""
    n_obj, m = distance.shape
    d_out, k_out = np.empty((n_obj, m)), np.empty((n_obj, m))
    q_out, v_out = np.empty((n_obj, m, 3)), np.empty((n_obj, m, 3))
    for i in range(n_obj):
        for n in range(m):
            dist = distance[i, n]
            mm = margin[n] if margin[n] < dist or math.isnan(margin[n]) else dist  # np.minimum
            d_out[i, n] = dist - mm
            for x in range(3):
                q_out[i, n, x] = q[i, n, x] + mm * normal[i, n, x]
                v_out[i, n, x] = v_obstacle[i, n, x] + margin_rate[n] * normal[i, n, x]
            k_out[i, n] = _threat(p[i, n, 0], p[i, n, 1], p[i, n, 2], q_out[i, n, 0], q_out[i, n, 1], q_out[i, n, 2],
                                  v_robot[i, n, 0], v_robot[i, n, 1], v_robot[i, n, 2],
                                  v_out[i, n, 0], v_out[i, n, 1], v_out[i, n, 2], d_min, dt, k_max)
    return d_out, q_out, v_out, k_out


@njit_cached((_F3, _F3, _F3, _F3, _F3, _F2, _F1, _F1, _f, _f, _f), depends=_DEPENDS)
def with_margin(p, q, normal, v_robot, v_obstacle, distance, margin, margin_rate, d_min, dt, k_max):
    r"""The worst case of obstacles with a lost-track margin (:func:`cbf_gym.shield.filter.with_margin`).

    :math:`m = \min(m_n, d)`, :math:`d' = d - m`, :math:`q' = q + m\,n`,
    :math:`V_h' = V_h + \dot m_n\, n`, and the threat index of the worst case.

    Returns:
        ``(distance, q, v_obstacle, k)`` of the worst case, shapes (4, M) and (4, M, 3).
    """
    return _with_margin(p, q, normal, v_robot, v_obstacle, distance, margin, margin_rate, d_min, dt, k_max)


@njit(inline="always")
def _closest_and_threatened(distance, k, i, columns, count):
    r"""Closest pair (eq. 24; ties to the larger :math:`k`, eqs. 30-31) and most threatening pair
    (eq. 28; ties to the smaller distance, eq. 29) of object ``i`` among ``columns[:count]``, ties then
    to the first column (:func:`cbf_gym.core.threat.select_pairs`, :func:`cbf_gym.shield.selection.body_pairs`)."""
    closest = threatened = columns[0]
    for w in range(1, count):
        n = columns[w]
        d, kk = distance[i, n], k[i, n]
        dc, kc = distance[i, closest], k[i, closest]
        if d < dc or (d == dc and kk > kc):
            closest = n
        dt_, kt = distance[i, threatened], k[i, threatened]
        if kk > kt or (kk == kt and d < dt_):
            threatened = n
    return closest, threatened


@njit
def _select_rows(distance, k, body, pairs, detection_distance):
    """:func:`select_rows`' body, for it and :func:`step_pairs`."""
    n_obj, m = distance.shape
    if pairs == _NEAR:
        rows = np.empty((n_obj * m, 2), dtype=np.int64)
        r = 0
        for i in range(n_obj):
            for n in range(m):
                if distance[i, n] < detection_distance:
                    rows[r, 0], rows[r, 1] = i, n
                    r += 1
        return rows[:r].copy()
    if pairs == _PER_BODY:
        columns, starts = _body_groups(body)
        n_bodies = starts.size - 1
        rows = np.empty((2 * n_obj * n_bodies, 2), dtype=np.int64)
        closest, threatened = np.empty(n_bodies, np.int64), np.empty(n_bodies, np.int64)
        near = np.empty(n_bodies, np.bool_)
        r = 0
        for i in range(n_obj):
            for g in range(n_bodies):
                closest[g], threatened[g] = _closest_and_threatened(distance, k, i, columns[starts[g]:],
                                                                    starts[g + 1] - starts[g])
                near[g] = distance[i, closest[g]] < detection_distance
            for g in range(n_bodies):
                if near[g]:
                    rows[r, 0], rows[r, 1] = i, closest[g]
                    r += 1
            for g in range(n_bodies):
                if near[g] and threatened[g] != closest[g]:
                    rows[r, 0], rows[r, 1] = i, threatened[g]
                    r += 1
        return rows[:r].copy()
    # closest, closest_threatened: eqs. 24, 28-31 over all obstacle segments
    rows = np.empty((2 * n_obj, 2), dtype=np.int64)
    threatened = np.empty(n_obj, np.int64)
    columns = np.arange(m)
    for i in range(n_obj):
        if m:
            rows[i, 1], threatened[i] = _closest_and_threatened(distance, k, i, columns, m)
        else:
            rows[i, 1] = threatened[i] = -1
        rows[i, 0] = i
    r = n_obj
    if pairs == _CLOSEST_THREATENED:
        for i in range(n_obj):
            if threatened[i] != rows[i, 1]:
                rows[r, 0], rows[r, 1] = i, threatened[i]
                r += 1
    return rows[:r].copy()


@njit_cached((_F2, _F2, _I1, _i, _f), depends=_DEPENDS)
def select_rows(distance, k, body, pairs, detection_distance):
    """(R, 2) (object, obstacle segment) pairs that get a DCBF row (:func:`cbf_gym.shield.selection.select_rows`).

    ``pairs`` is a mode's pair-selection code (:data:`cbf_gym.modes.PAIR_CODES`);
    ``distance`` and ``k`` are (4, M) and finite, ``body`` (M,) the obstacle
    bodies. The rows come in the reference's order: ``closest_threatened``: the
    closest pair of every object, then the threatened pairs that differ;
    ``per_body``: per object, the closest pair of every body within
    ``detection_distance`` (bodies in increasing order), then the threatened
    pairs that differ; ``near``: row-major.
    """
    return _select_rows(distance, k, body, pairs, detection_distance)


@njit_cached((_F2, _F2, _F2, _F2, _F2, _F2, _I1, _F1, _F1, types.boolean, _f, _f, _f, _f, _i, _f), depends=_DEPENDS)
def step_pairs(keypoints, keypoint_velocity, c, d, vc, vd, body, margin, margin_rate, has_margin, d_min, dt, k_max,
               reach, pairs, detection_distance):
    """One robot step's pairs in one call: :func:`pair_geometry`, then (``has_margin``) :func:`with_margin`,
    then :func:`select_rows` (``SafetyFilter.constraints``' compiled path), the same arithmetic.

    Returns:
        The 10 fields of :class:`~cbf_gym.core.pairs.PairGeometry` as the rows see them (after the margins),
        the selected ``rows`` (R, 2), each object's smallest distance before the margins (4,) (``inf``
        without obstacle segments), its largest threat index after them (4,) (0 without segments), and the
        smallest distance of all pairs after the margins (``inf`` without segments).
    """
    distance, segment, s, t, p, q, normal, v_robot, v_obstacle, k = _pair_geometry(
        keypoints, keypoint_velocity, c, d, vc, vd, body, margin, d_min, dt, k_max, reach)
    n_obj, m = distance.shape
    object_distance, k_bar = np.full(n_obj, np.inf), np.zeros(n_obj)
    for i in range(n_obj):  # ndarray.min(axis=1) of finite distances (inf where left out)
        for n in range(m):
            if distance[i, n] < object_distance[i]:
                object_distance[i] = distance[i, n]
    if has_margin:
        distance, q, v_obstacle, k = _with_margin(p, q, normal, v_robot, v_obstacle, distance, margin, margin_rate,
                                                  d_min, dt, k_max)
    nearest = np.inf
    for i in range(n_obj):
        if m:
            k_bar[i] = k[i, 0]
        for n in range(m):
            if k[i, n] > k_bar[i]:
                k_bar[i] = k[i, n]
            if distance[i, n] < nearest:
                nearest = distance[i, n]
    rows = _select_rows(distance, k, body, pairs, detection_distance)
    return distance, segment, s, t, p, q, normal, v_robot, v_obstacle, k, rows, object_distance, k_bar, nearest


@njit(inline="always")
def _row(out, r, i, n, distance, normal, v_obstacle, segment, s, keypoint_jacobians):
    r"""Write :math:`J_B = n^T J_P` of pair (i, n) into ``out[r]`` and return :math:`(d, n^T V_h)`.

    :math:`J_P = (1 - s) J_A + s J_B` (``safety_filter._point_jacobians``);
    the sum over the 3 coordinates runs left to right without fusing, as
    ``np.einsum("mi,mij->mj")``; :math:`n^T V_h` is a ``vecdot``. Also returns
    whether :math:`J_P` and :math:`V_h` are finite.
    """
    sj, a, b = s[i, n], _SEG_A[segment[i, n]], _SEG_B[segment[i, n]]
    jac_ok = True
    for col in range(out.shape[1]):
        acc = 0.0
        for x in range(3):
            jp = (1.0 - sj) * keypoint_jacobians[a, x, col] + sj * keypoint_jacobians[b, x, col]
            if not math.isfinite(jp):
                jac_ok = False
            acc = acc + normal[i, n, x] * jp
        out[r, col] = acc
    vh0, vh1, vh2 = v_obstacle[i, n, 0], v_obstacle[i, n, 1], v_obstacle[i, n, 2]
    v_ok = math.isfinite(vh0) and math.isfinite(vh1) and math.isfinite(vh2)
    drift = _dot3(normal[i, n, 0], normal[i, n, 1], normal[i, n, 2], vh0, vh1, vh2)
    return distance[i, n], drift, jac_ok, v_ok


@njit(inline="always")
def _raise_if_not_finite(jac_ok, v_ok):
    if not jac_ok:
        raise ValueError("jacobian contains NaN or inf")
    if not v_ok:
        raise ValueError("obstacle_velocity contains NaN or inf")


@njit(inline="always")
def _static_drift(normal, i, n, rate):
    r""":math:`n^T (\dot m_n n)`: the drift of a static human's pair, its lost-track margin growth only.

    ``safety_filter.SafetyFilter._row_velocity``: a static human's velocity is
    :math:`\dot m_n n` (``with_margin``'s worst case without the observed velocity).
    """
    n0, n1, n2 = normal[i, n, 0], normal[i, n, 1], normal[i, n, 2]
    return _dot3(n0, n1, n2, rate * n0, rate * n1, rate * n2)


@njit_cached((_I2, _F2, _F3, _F3, _I2, _F2, _F2, _F3, _f, _f, _f, _i, _i, _f, _f, _f, _i, _I1, _F1),
             depends=_DEPENDS)
def dcbf_rows(rows, distance, normal, v_obstacle, segment, s, k, keypoint_jacobians, d_min, dt, gamma, barrier,
              margin_kind, gamma_gain, margin_gain, margin_cap, human_velocity, kind, margin_rate):
    r"""The DCBF rows :math:`G \nu \le h` of the selected pairs (eqs. 36-37; 32, 35; tightened).

    Per row :math:`r` = pair (i, n), with :math:`J_B = n^T J_P` and the drift
    :math:`b = n^T V_h` (:class:`~cbf_gym.core.barriers.DistanceBarrier`):

    .. math::

        G_r = -\Delta t\, J_B, \qquad h_r = \gamma s_r (d - D_{min} - m_r) - \Delta t\, b,

    with :math:`s_r = 1, m_r = 0` except for the margins (``margin_kind``,
    :data:`cbf_gym.modes.MARGIN_CODES`) ``threat_decay``
    (:math:`s_r = 1/(1 + g_\gamma k)`) and ``threat_margin``
    (:math:`m_r = \min(g_m k d, m_{max})`), :func:`cbf_gym.shield.selection.row_tightening`.
    With the ``blended`` barrier (``rows`` the closest pair of every object, in object order)
    row :math:`r` is :math:`\lambda_D` times it plus :math:`1 - \lambda_D` times
    the row of the object's most threatening pair, :math:`\lambda_D = 1/(\bar k + 1)`
    (:class:`~cbf_gym.core.barriers.BlendedBarrier`). With ``human_velocity`` 0 (the
    mode's :attr:`~cbf_gym.modes.ShieldMode.human_velocity`) the pairs of human
    columns (``kind`` :data:`~cbf_gym.core.obstacles.BODY_HUMAN`) take humans as static: :math:`V_h = \dot m_n n`,
    their lost-track margin growth ``margin_rate`` only.

    Returns:
        ``(G, h)``, shapes (R, n_nu) and (R,).

    Raises:
        ValueError: a Jacobian or an obstacle velocity of a row is not finite
            (the messages of :class:`~cbf_gym.core.barriers.DistanceBarrier`).
    """
    n_rows, n_nu = rows.shape[0], keypoint_jacobians.shape[2]
    G, h = np.empty((n_rows, n_nu)), np.empty(n_rows)
    value = np.empty(n_rows)
    jac_ok = v_ok = True
    for r in range(n_rows):
        i, n = rows[r, 0], rows[r, 1]
        dist, drift, j_ok, vh_ok = _row(G, r, i, n, distance, normal, v_obstacle, segment, s, keypoint_jacobians)
        jac_ok, v_ok = jac_ok and j_ok, v_ok and vh_ok
        if human_velocity == 0 and kind[n] == _BODY_HUMAN:
            drift = _static_drift(normal, i, n, margin_rate[n])
        value[r] = dist - d_min
        h[r] = drift
    _raise_if_not_finite(jac_ok, v_ok)
    if barrier == _BLENDED:  # eqs. 32, 35: mix with the threatened pair's row
        m = distance.shape[1]
        columns = np.arange(m)
        threat_jac = np.empty((n_rows, n_nu))
        threat_value, threat_drift, lam = np.empty(n_rows), np.empty(n_rows), np.empty(n_rows)
        for r in range(n_rows):
            i = rows[r, 0]
            _, tn = _closest_and_threatened(distance, k, i, columns, m)
            dist, drift, j_ok, vh_ok = _row(threat_jac, r, i, tn, distance, normal, v_obstacle, segment, s,
                                            keypoint_jacobians)
            jac_ok, v_ok = jac_ok and j_ok, v_ok and vh_ok
            if human_velocity == 0 and kind[tn] == _BODY_HUMAN:
                drift = _static_drift(normal, i, tn, margin_rate[tn])
            threat_value[r], threat_drift[r] = dist - d_min, drift
            lam[r] = 1.0 / (k[i, tn] + 1.0)
        _raise_if_not_finite(jac_ok, v_ok)
        for r in range(n_rows):
            lr = lam[r]
            for col in range(n_nu):
                G[r, col] = lr * G[r, col] + (1.0 - lr) * threat_jac[r, col]
            value[r] = lr * value[r] + (1.0 - lr) * threat_value[r]
            h[r] = lr * h[r] + (1.0 - lr) * threat_drift[r]
    for r in range(n_rows):
        for col in range(n_nu):
            G[r, col] = -dt * G[r, col]
        if margin_kind == _THREAT_DECAY:  # gamma s_r B - dt b with s_r = 1 / (1 + g k), m_r = 0
            kk = k[rows[r, 0], rows[r, 1]]
            h[r] = gamma * (1.0 / (1.0 + gamma_gain * kk)) * (value[r] - 0.0) - dt * h[r]
        elif margin_kind == _THREAT_MARGIN:  # m_r = min(g k d, cap), s_r = 1
            kk, dist = k[rows[r, 0], rows[r, 1]], distance[rows[r, 0], rows[r, 1]]
            margin = margin_gain * kk * dist
            if not margin < margin_cap and not math.isnan(margin):
                margin = margin_cap
            h[r] = gamma * 1.0 * (value[r] - margin) - dt * h[r]
        else:
            h[r] = gamma * value[r] - dt * h[r]
    return G, h
