"""The per-robot safety filter: distances -> threat index -> DCBF rows -> QP.

This is the paper's Fig. 5 for one robot and one control step, on arrays:

1. distances between the robot's 7 segments and every obstacle segment
   (eqs. 14-24, :func:`cbf_gym.geometry.segment_distance`), reduced to the
   paper's 4 robot objects (platform outline, links 1-3);
2. the threat index of every (object, obstacle segment) pair from their
   relative velocity (eqs. 25-31, :mod:`cbf_gym.threat`);
3. the pairs that get a DCBF row, chosen by the mode (spec section 3):

   - ``threat`` (the paper's "DCBF (D&V)"): per object the closest pair
     (eq. 36) and the most threatening pair (eq. 37);
   - ``proximity`` ("DCBF (D)"): only the closest pair;
   - ``blend``: one row per object, the two rows weighted by
     :math:`\\lambda_D = 1/(\\bar k + 1)` (eqs. 32, 35);
   - ``all``: every pair closer than the detection distance;

4. the QP of eq. 11 with those rows, the DCLF row near the target
   (eqs. 38-40) and the velocity and one-step position bounds.

The robot velocity in the threat index is the velocity the reference action
would give (``J_P nu_ref``), so a policy that means to drive into a human is
seen as a threat before it moves.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from cbf_gym.barriers import BlendedBarrier, DistanceBarrier, GoalLyapunov, LinearConstraint
from cbf_gym.config import RobotConfig, ShieldConfig
from cbf_gym.geometry import segment_distance
from cbf_gym.kinematics import SEGMENT_ENDPOINTS, SEGMENT_OBJECT, RobotState
from cbf_gym.limits import action_bounds
from cbf_gym.obstacles import ObstacleSet
from cbf_gym.qp import QPResult, solve_safety_qp
from cbf_gym.selection import select_rows
from cbf_gym.threat import reduce_to_objects, select_pairs, threat_index

__all__ = ["PairGeometry", "FilterResult", "SafetyFilter", "pair_geometry"]

N_OBJECTS = int(SEGMENT_OBJECT.max()) + 1
_SEG_A = SEGMENT_ENDPOINTS[:, 0]
_SEG_B = SEGMENT_ENDPOINTS[:, 1]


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
                  k_max: float) -> PairGeometry:
    """Distances and threat indices of all (object, obstacle segment) pairs, batched."""
    a, b = state.keypoints[_SEG_A], state.keypoints[_SEG_B]
    seg = segment_distance(a[:, None, :], b[:, None, :], obstacles.c[None], obstacles.d[None], check=False)
    best = reduce_to_objects(seg.distance, SEGMENT_OBJECT, N_OBJECTS)  # (4, M) robot segment index
    cols = np.arange(obstacles.size)[None, :]
    distance = seg.distance[best, cols]
    s, t = seg.s[best, cols], seg.t[best, cols]
    p, q = seg.p[best, cols], seg.q[best, cols]
    diff = p - q
    normal = diff / np.maximum(distance, 1e-12)[..., None]
    keypoint_velocity = state.keypoint_jacobians @ nu_ref  # (8, 3)
    va, vb = keypoint_velocity[_SEG_A][best], keypoint_velocity[_SEG_B][best]
    v_robot = (1.0 - s)[..., None] * va + s[..., None] * vb
    v_obstacle = obstacles.velocity_at(np.broadcast_to(cols, distance.shape), t)
    k = threat_index(p, q, v_robot, v_obstacle, d_min, dt, k_max=k_max).k
    return PairGeometry(distance, best, s, t, p, q, normal, v_robot, v_obstacle, k)


@dataclass(frozen=True)
class FilterResult:
    """What one safety-filter step decided.

    ``rows`` (R, 2) holds the (object, obstacle segment) pair of every DCBF
    row (for ``blend``, the closest pair of the object), ``object_distance``
    (4,) the segment-model distance of each robot object to the nearest
    obstacle, ``k_bar`` (4,) the largest threat index per object.
    ``correction`` is :math:`\\|W(\\nu - \\nu_{ref})\\|`.
    """

    action: np.ndarray
    nu_ref: np.ndarray
    qp: QPResult
    rows: np.ndarray
    object_distance: np.ndarray
    k_bar: np.ndarray
    correction: float
    intervened: bool
    time: float

    @property
    def status(self) -> str:
        return self.qp.status

    @property
    def min_distance(self) -> float:
        return float(self.object_distance.min()) if self.object_distance.size else float("inf")


class SafetyFilter:
    """Project a reference action through the DCBF QP of one robot (eq. 11)."""

    def __init__(self, config: ShieldConfig | None = None, robot: RobotConfig | None = None,
                 dt: float = 0.1) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r}: must be a positive finite number")
        self.config = config or ShieldConfig()
        self.robot = robot or RobotConfig()
        self.dt = float(dt)
        self.limits = self.robot.action_limits
        self.weights = 1.0 / self.limits

    def _barrier(self, pairs: PairGeometry, rows: np.ndarray, state: RobotState) -> LinearConstraint | None:
        if rows.size == 0:
            return None
        i, n = rows[:, 0], rows[:, 1]
        jac = _point_jacobians(state, pairs.segment[i, n], pairs.s[i, n])
        barrier = DistanceBarrier(pairs.distance[i, n], pairs.normal[i, n], jac, pairs.v_obstacle[i, n],
                                  self.config.d_min)
        if self.config.mode != "blend":
            return barrier.constraint(self.dt, self.config.gamma)
        sel = select_pairs(pairs.distance, pairs.k)
        objects = np.arange(pairs.distance.shape[0])
        tn = sel.threatened
        jac_t = _point_jacobians(state, pairs.segment[objects, tn], pairs.s[objects, tn])
        threat_rows = DistanceBarrier(pairs.distance[objects, tn], pairs.normal[objects, tn], jac_t,
                                      pairs.v_obstacle[objects, tn], self.config.d_min)
        return BlendedBarrier(barrier, threat_rows, sel.k_bar).constraint(self.dt, self.config.gamma)

    def _dclf(self, state: RobotState, target: np.ndarray | None) -> LinearConstraint | None:
        if target is None or not self.config.use_dclf:
            return None
        error = state.ee_pose[:3, 3] - np.asarray(target)[:3, 3]
        d_g = float(np.linalg.norm(error))
        if d_g >= self.config.dclf_radius or d_g < 1e-9:
            return None
        return GoalLyapunov(d_g, error / d_g, state.ee_position_jacobian, self.config.alpha).constraint(self.dt)

    # -- the step ---------------------------------------------------------
    def __call__(self, state: RobotState, obstacles: ObstacleSet, nu_ref: np.ndarray,
                 target: np.ndarray | None = None) -> FilterResult:
        """Safe action for ``state`` among ``obstacles`` closest to ``nu_ref``.

        ``target`` (4x4 pose) enables the DCLF row when ``config.use_dclf``.
        ``nu_ref`` must be finite (the shield wrappers replace a non-finite
        policy action by the safe stop before calling this).
        """
        start = time.perf_counter()
        nu_ref = np.asarray(nu_ref, dtype=float)
        if nu_ref.shape != (self.limits.size,):
            raise ValueError(f"nu_ref must have shape ({self.limits.size},), got {nu_ref.shape}")
        if not np.all(np.isfinite(nu_ref)):
            raise ValueError(f"nu_ref contains NaN or inf: {nu_ref}")
        cfg = self.config
        if obstacles.size:
            pairs = pair_geometry(state, obstacles, nu_ref, cfg.d_min, self.dt, cfg.k_max)
            rows = select_rows(pairs.distance, pairs.k, obstacles.body, cfg)
            barrier = self._barrier(pairs, rows, state)
            object_distance = pairs.distance.min(axis=1)
            k_bar = pairs.k.max(axis=1)
        else:
            rows, barrier = np.zeros((0, 2), dtype=int), None
            object_distance = np.full(N_OBJECTS, np.inf)
            k_bar = np.zeros(N_OBJECTS)
        lower, upper = action_bounds(state.q[3:], self.dt, self.robot)
        result = solve_safety_qp(nu_ref, self.weights, lower, upper, barrier, self._dclf(state, target),
                                 beta=cfg.beta, relax_weight=cfg.relax_weight, solver=cfg.solver,
                                 active_tol=cfg.active_tol)
        correction = float(np.linalg.norm(self.weights * (result.action - nu_ref)))
        return FilterResult(result.action, nu_ref, result, rows, object_distance, k_bar, correction,
                            intervened=correction > 1e-6, time=time.perf_counter() - start)


def _point_jacobians(state: RobotState, segment: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Linear Jacobians (m, 3, 11) of points ``s`` along robot segments (``(1-s) J_A + s J_B``)."""
    ja = state.keypoint_jacobians[_SEG_A[segment]]
    jb = state.keypoint_jacobians[_SEG_B[segment]]
    return (1.0 - s)[:, None, None] * ja + s[:, None, None] * jb
