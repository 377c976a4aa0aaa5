r"""Every (robot object, obstacle segment) pair of one step: distances, points, normals, velocities, threat.

The paper's Fig. 5, steps 1-2, for one robot and one control step, on arrays:

1. distances between the robot's 7 segments and every obstacle segment
   (eqs. 14-24, :func:`cbf_gym.core.geometry.segment_distance`), reduced to the
   paper's 4 robot objects (platform outline, links 1-3);
2. the threat index of every (object, obstacle segment) pair from their
   relative velocity (eqs. 25-31, :mod:`cbf_gym.core.threat`).

:func:`with_margin` moves the pairs of lost tracks to their worst case (a human may be up to its margin
closer than last seen). Both run as compiled kernels (:mod:`cbf_gym.kernels.rows`) with ``compiled=True``;
the numpy code here is the readable reference they are tested against (``tests/kernels/test_kernels.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import OBJECT_SEGMENTS, SEGMENT_ENDPOINTS, SEGMENT_OBJECT, RobotState
from cbf_gym.core.obstacles import ObstacleSet
from cbf_gym.core.threat import threat_index

__all__ = ["PairGeometry", "pair_geometry", "with_margin", "compiled_kernels", "N_OBJECTS"]

#: The paper's 4 robot objects: the platform outline and arm links 1-3 (:data:`cbf_gym.core.kinematics.OBJECT_NAMES`).
N_OBJECTS = int(SEGMENT_OBJECT.max()) + 1
_SEG_A = SEGMENT_ENDPOINTS[:, 0]
_SEG_B = SEGMENT_ENDPOINTS[:, 1]
_SEG_A3, _SEG_B3 = _SEG_A[:, None], _SEG_B[:, None]  # keypoints[_SEG_A3] is (7, 1, 3)
_OBJECT_MEMBERS = OBJECT_SEGMENTS  # (4, 4) robot segments of each object, padded with the first
_OBJECT_ROWS = np.arange(N_OBJECTS)[:, None]


@dataclass(frozen=True)
class PairGeometry:
    """Every (robot object i, obstacle segment n) pair of one step, shape (4, M) unless noted.

    ``segment`` is the robot segment realising the object's distance to ``n``;
    ``p`` and ``q`` (4, M, 3) the closest points; ``normal`` the unit vector
    from ``q`` to ``p``; ``v_robot``/``v_obstacle`` (4, M, 3) the velocities of
    ``p`` and ``q``; ``k`` the threat index.
    """

    distance: np.ndarray
    segment: np.ndarray
    s: np.ndarray
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    normal: np.ndarray
    v_robot: np.ndarray
    v_obstacle: np.ndarray
    k: np.ndarray


def pair_geometry(state: RobotState, obstacles: ObstacleSet, nu_ref: np.ndarray, d_min: float, dt: float,
                  k_max: float, *, compiled: bool = False, reach: float = np.inf) -> PairGeometry:
    """Distances and threat indices of all (object, obstacle segment) pairs, batched.

    The numpy reference: one call of the segment kernel for all 7 x M segment
    pairs, the reduction to the 4 objects by one gather and argmin
    (:data:`~cbf_gym.core.kinematics.OBJECT_SEGMENTS`; the same choice as
    :func:`~cbf_gym.core.threat.reduce_to_objects`), flat ``take`` gathers, and the
    threat index without re-validating arrays built here. ``compiled=True``
    computes the same in one call of :func:`cbf_gym.kernels.rows.pair_geometry`.
    Raises ``ValueError`` if an obstacle coordinate is not finite.

    ``reach`` (m; default ``inf``, every pair) leaves out the bodies that are provably at least that far,
    margin included: a body whose lower bound (:func:`cbf_gym.kernels.rows.body_bounds`: its segments'
    distance to a ball round the robot's keypoints, less their lost-track margins) is at least ``reach``
    and at least an upper bound of the smallest distance gets distance ``inf`` and zeros (no threat). So the
    smallest distance over all pairs stays exact, and a pair selection that keeps only bodies closer than
    ``reach`` (``near``, ``per_body``: the detection distance) selects the same rows.
    """
    keypoint_velocity = state.keypoint_jacobians @ nu_ref  # (8, 3)
    if compiled:
        f64 = np.float64  # the kernels' one signature: float64 arrays (no copy when they already are)
        return PairGeometry(*compiled_kernels().pair_geometry(
            np.asarray(state.keypoints, f64), keypoint_velocity, np.asarray(obstacles.c, f64),
            np.asarray(obstacles.d, f64), np.asarray(obstacles.vc, f64), np.asarray(obstacles.vd, f64),
            np.asarray(obstacles.body, np.int64), np.asarray(obstacles.margin, f64), float(d_min), float(dt),
            float(k_max), float(reach)))
    m = obstacles.size
    kp = state.keypoints
    seg = segment_distance(kp[_SEG_A3], kp[_SEG_B3], obstacles.c[None], obstacles.d[None], check=False)
    # Robot segment realising each object's distance: argmin over the object's members, ties to the first.
    best = _OBJECT_MEMBERS[_OBJECT_ROWS, seg.distance[_OBJECT_MEMBERS].argmin(axis=1)]  # (4, M)
    cols = np.arange(m)
    flat = best * m + cols
    distance = seg.distance.take(flat)
    if not np.isfinite(distance).all():
        raise ValueError("pair_geometry: an obstacle segment contains NaN or inf")
    s, t = seg.s.take(flat), seg.t.take(flat)
    p, q = seg.p.reshape(-1, 3).take(flat, axis=0), seg.q.reshape(-1, 3).take(flat, axis=0)
    diff = p - q
    normal = diff / np.maximum(distance, 1e-12)[..., None]
    va, vb = keypoint_velocity[_SEG_A].take(best, axis=0), keypoint_velocity[_SEG_B].take(best, axis=0)
    v_robot = (1.0 - s)[..., None] * va + s[..., None] * vb
    v_obstacle = obstacles.velocity_at(slice(None), t)  # every segment, broadcast against t (4, M)
    k = threat_index(p, q, v_robot, v_obstacle, d_min, dt, k_max=k_max, check=False).k
    pairs = PairGeometry(distance, best, s, t, p, q, normal, v_robot, v_obstacle, k)
    return _out_of_reach(pairs, state, obstacles, reach) if reach < np.inf and m else pairs


def _out_of_reach(pairs: PairGeometry, state: RobotState, obstacles: ObstacleSet, reach: float) -> PairGeometry:
    """The numpy reference of ``reach`` (:func:`pair_geometry`): every pair computed, then the bodies the
    kernel leaves out (:func:`cbf_gym.kernels.rows._within_reach`'s rule) set to distance ``inf`` and zeros."""
    kp = np.asarray(state.keypoints, dtype=float)
    centre = kp.mean(axis=0)
    radius = np.linalg.norm(kp - centre, axis=1).max()
    to_centre = segment_distance(centre[None], centre[None], obstacles.c, obstacles.d, check=False).distance
    lower = to_centre - radius - obstacles.margin - compiled_kernels().REACH_SLACK
    gap = obstacles.c[:, None, :] - kp[None]  # each segment's first point to each keypoint (a robot point)
    upper = math.sqrt(((gap[..., 0] ** 2 + gap[..., 1] ** 2) + gap[..., 2] ** 2).min())  # >= the smallest distance
    out = np.zeros(obstacles.body.size, dtype=bool)
    for body in np.unique(obstacles.body):
        cols = obstacles.body == body
        bound = lower[cols].min()
        out[cols] = bound >= reach and bound >= upper
    if not out.any():
        return pairs
    fields = {}
    for name in PairGeometry.__dataclass_fields__:
        value = getattr(pairs, name).copy()
        value[:, out] = np.inf if name == "distance" else 0
        fields[name] = value
    return PairGeometry(**fields)


def with_margin(pairs: PairGeometry, obstacles: ObstacleSet, d_min: float, dt: float, k_max: float, *,
                compiled: bool = False) -> PairGeometry:
    r"""The pairs as the DCBF rows see obstacles with a margin (lost tracks, :mod:`cbf_gym.shield.tracking`).

    Obstacle segment n may be up to :math:`m_n` closer than observed, and that
    margin grows at :math:`\dot m_n` (``obstacles.margin``, ``margin_rate``). The
    worst case puts the obstacle point :math:`\min(m_n, d)` closer along the
    normal and moving at :math:`\dot m_n` straight at the robot, on top of its
    observed velocity:

    .. math::

        d' = \max(d - m_n, 0), \qquad q' = q + \min(m_n, d)\, n, \qquad
        V_h' = V_h + \dot m_n\, n,

    so the row of eq. 36 becomes
    :math:`\Delta t\, n^T J_P \nu \ge -\gamma (d' - D_{min}) + \Delta t (n^T V_h + \dot m_n)`.
    The threat index is recomputed for the worst case; the normal is unchanged.
    ``compiled=True`` computes the same with :func:`cbf_gym.kernels.rows.with_margin`.
    """
    if compiled:
        distance, q, v_obstacle, k = compiled_kernels().with_margin(
            pairs.p, pairs.q, pairs.normal, pairs.v_robot, pairs.v_obstacle, pairs.distance, obstacles.margin,
            obstacles.margin_rate, float(d_min), float(dt), float(k_max))
        return replace(pairs, distance=distance, q=q, v_obstacle=v_obstacle, k=k)
    m = np.minimum(obstacles.margin[None, :], pairs.distance)
    q = pairs.q + m[..., None] * pairs.normal
    v_obstacle = pairs.v_obstacle + obstacles.margin_rate[None, :, None] * pairs.normal
    k = threat_index(pairs.p, q, pairs.v_robot, v_obstacle, d_min, dt, k_max=k_max, check=False).k
    return replace(pairs, distance=pairs.distance - m, q=q, v_obstacle=v_obstacle, k=k)


_KERNELS = None


def compiled_kernels():
    """:mod:`cbf_gym.kernels.rows`, imported on first use (loading numba and the kernels' disk cache takes a
    while, so importing the shield does not pay for it)."""
    global _KERNELS
    if _KERNELS is None:
        from cbf_gym.kernels import rows as _kernels

        _KERNELS = _kernels
    return _KERNELS
