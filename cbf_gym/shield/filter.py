"""The per-robot safety filter: distances -> threat index -> DCBF rows -> QP.

This is the paper's Fig. 5 for one robot and one control step, on arrays:

1. distances between the robot's 7 segments and every obstacle segment
   (eqs. 14-24, :func:`cbf_gym.core.geometry.segment_distance`), reduced to the
   paper's 4 robot objects (platform outline, links 1-3);
2. the threat index of every (object, obstacle segment) pair from their
   relative velocity (eqs. 25-31, :mod:`cbf_gym.core.threat`);
3. the pairs that get a DCBF row, their barrier and margin, as the mode's
   entry of the one table :data:`cbf_gym.modes.MODES` says (``threat``, the
   paper's "DCBF (D&V)": per object the closest pair, eq. 36, and the most
   threatening pair, eq. 37; ``per_body_margin``, the shield's default: the
   same per nearby obstacle body, each row's safe distance widened by its
   threat index; :mod:`cbf_gym.shield.selection`, :mod:`cbf_gym.core.barriers`);

4. the QP of eq. 11 with those rows, the DCLF row near the target
   (eqs. 38-40) and the velocity and one-step position bounds.

The robot velocity in the threat index is the velocity the reference action
would give (``J_P nu_ref``), so a policy that means to drive into a human is
seen as a threat before it moves.

Steps 1-3 and the DCBF rows run as compiled kernels (:mod:`cbf_gym.kernels.rows`,
numba) unless ``SafetyFilter(..., compiled=False)``; the numpy functions here
and in :mod:`cbf_gym.core.threat`, :mod:`cbf_gym.shield.selection` and
:mod:`cbf_gym.core.barriers` are the readable reference they are tested against
(the same numbers, ``tests/test_kernels.py``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from cbf_gym.core.barriers import BlendedBarrier, DistanceBarrier, GoalLyapunov, LinearConstraint, TightenedBarrier
from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import OBJECT_SEGMENTS, SEGMENT_ENDPOINTS, SEGMENT_OBJECT, RobotState, segment_point_jacobian
from cbf_gym.core.limits import action_bounds
from cbf_gym.modes import shield_mode
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.core.qp import QPResult, solve_safety_qp
from cbf_gym.shield.selection import row_tightening, select_rows
from cbf_gym.core.threat import select_pairs, threat_index

__all__ = ["PairGeometry", "FilterResult", "SafetyFilter", "pair_geometry", "with_margin", "resolve_d_min"]

N_OBJECTS = int(SEGMENT_OBJECT.max()) + 1
_SEG_A = SEGMENT_ENDPOINTS[:, 0]
_SEG_B = SEGMENT_ENDPOINTS[:, 1]
_SEG_A3, _SEG_B3 = _SEG_A[:, None], _SEG_B[:, None]  # keypoints[_SEG_A3] is (7, 1, 3)
_OBJECT_MEMBERS = OBJECT_SEGMENTS  # (4, 4) robot segments of each object, padded with the first
_OBJECT_ROWS = np.arange(N_OBJECTS)[:, None]
# Keypoints spanning each object (the platform's 4 corners; a link's 2 ends, repeated): the passive rows' vertices.
_PLATFORM = 0  # object 0, the platform outline (cbf_gym.core.kinematics.OBJECT_NAMES)
_OBJECT_KEYPOINTS = np.array([np.resize(np.unique(SEGMENT_ENDPOINTS[OBJECT_SEGMENTS[o]]), 4) for o in range(N_OBJECTS)])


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
                  k_max: float, *, compiled: bool = False) -> PairGeometry:
    """Distances and threat indices of all (object, obstacle segment) pairs, batched.

    The numpy reference: one call of the segment kernel for all 7 x M segment
    pairs, the reduction to the 4 objects by one gather and argmin
    (:data:`~cbf_gym.core.kinematics.OBJECT_SEGMENTS`; the same choice as
    :func:`~cbf_gym.core.threat.reduce_to_objects`), flat ``take`` gathers, and the
    threat index without re-validating arrays built here. ``compiled=True``
    computes the same in one call of :func:`cbf_gym.kernels.rows.pair_geometry`.
    Raises ``ValueError`` if an obstacle coordinate is not finite.
    """
    keypoint_velocity = state.keypoint_jacobians @ nu_ref  # (8, 3)
    if compiled:
        f64 = np.float64  # the kernels' one signature: float64 arrays (no copy when they already are)
        return PairGeometry(*_compiled().pair_geometry(
            np.asarray(state.keypoints, f64), keypoint_velocity, np.asarray(obstacles.c, f64),
            np.asarray(obstacles.d, f64), np.asarray(obstacles.vc, f64), np.asarray(obstacles.vd, f64),
            float(d_min), float(dt), float(k_max)))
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
    return PairGeometry(distance, best, s, t, p, q, normal, v_robot, v_obstacle, k)


@dataclass(frozen=True)
class FilterResult:
    """What one safety-filter step decided.

    ``rows`` (R, 2) holds the (object, obstacle segment) pair of every DCBF
    row (for ``blend``, the closest pair of the object), ``object_distance``
    (4,) the segment-model distance of each robot object to the nearest
    obstacle, ``k_bar`` (4,) the largest threat index per object.
    ``correction`` is :math:`\\|W(\\nu - \\nu_{ref})\\|`.
    ``pairs`` is the step's :class:`PairGeometry` as the rows saw it (after
    any lost-track margin), so ``pairs.p[i, n]``, ``pairs.q[i, n]`` and
    ``pairs.k[i, n]`` of a row ``(i, n)`` are its points and threat index
    (what the video overlays draw); ``None`` when there were no obstacles.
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
    pairs: PairGeometry | None = None

    @property
    def status(self) -> str:
        return self.qp.status

    @property
    def min_distance(self) -> float:
        return float(self.object_distance.min()) if self.object_distance.size else float("inf")


def resolve_d_min(config: ShieldConfig, world: WorldConfig) -> float:
    """D_min of a shield in ``world``: the world's, the one source (``config.d_min`` may only repeat it)."""
    if config.d_min is not None and config.d_min != world.d_min:
        raise ValueError(f"ShieldConfig.d_min={config.d_min!r} differs from the world's WorldConfig.d_min="
                         f"{world.d_min!r}: set D_min once, in the world (WorldConfig(d_min=...)), and leave "
                         "ShieldConfig.d_min at None")
    return float(world.d_min)


class StepConstraints(NamedTuple):
    """The rows of one step (:meth:`SafetyFilter.constraints`): ``pairs`` (None without obstacles), the DCBF
    ``rows`` (R, 2) and their ``barrier``, the never-relaxed passive rows ``hard``, ``object_distance`` (4,)
    and ``k_bar`` (4,)."""

    pairs: PairGeometry | None
    rows: np.ndarray
    barrier: LinearConstraint | None
    hard: LinearConstraint | None
    object_distance: np.ndarray
    k_bar: np.ndarray


class SafetyFilter:
    """Project a reference action through the DCBF QP of one robot (eq. 11).

    ``world`` gives the control period ``dt`` and ``d_min`` (the world the
    filter runs in: :class:`~cbf_gym.config.WorldConfig`, its one source;
    ``config.d_min`` may only repeat it), ``robot`` the limits. The mode's
    entry of :data:`cbf_gym.modes.MODES` decides the rows.

    ``compiled`` (default) runs pair geometry, selection and rows as the
    kernels of :mod:`cbf_gym.kernels.rows`; ``False`` runs the numpy reference
    (the same numbers, slower; ``benchmarks/bench_shield.py``). The first
    compiled step of a process loads the kernels from numba's disk cache, or
    compiles them once when the cache is empty (times: ``docs/benchmarks.md``).
    """

    def __init__(self, config: ShieldConfig | None = None, robot: RobotConfig | None = None,
                 world: WorldConfig | None = None, *, compiled: bool = True) -> None:
        if world is not None and not isinstance(world, WorldConfig):
            raise ValueError(f"world must be a WorldConfig (its dt and d_min), got {world!r}")
        self.config = config or ShieldConfig()
        self.robot = robot or RobotConfig()
        self.world = world or WorldConfig()
        self.mode = shield_mode(self.config.mode)
        self.dt = float(self.world.dt)
        self.d_min = resolve_d_min(self.config, self.world)
        self.limits = self.robot.action_limits
        self.weights = 1.0 / self.limits
        #: The speed limits a reference may reach before it counts as clipped (the env's float32 Box rounding aside).
        self.speed_bound = np.maximum(self.limits, self.limits.astype(np.float32))
        self.compiled = bool(compiled)

    def _row_velocity(self, pairs: PairGeometry, obstacles: ObstacleSet, i: np.ndarray, n: np.ndarray) -> np.ndarray:
        r"""The obstacle velocity :math:`V_h` the rows of pairs (i, n) see, shape (R, 3) (m/s).

        The pairs' own, unless the mode takes humans as static
        (:attr:`~cbf_gym.modes.ShieldMode.human_velocity` false, the paper's
        "DCBF (D)"): a human's point then moves only by its lost-track margin
        growth, :math:`\dot m_n n` (:func:`with_margin`), so its drift
        :math:`n^T V_h` is 0 for a tracked human. Other robots keep theirs.
        """
        v = pairs.v_obstacle[i, n]
        if self.mode.human_velocity:
            return v
        if not np.isfinite(v).all():
            raise ValueError("obstacle_velocity contains NaN or inf")
        static = obstacles.margin_rate[n][:, None] * pairs.normal[i, n]
        return np.where((obstacles.kind[n] == BODY_HUMAN)[:, None], static, v)

    def _barrier(self, pairs: PairGeometry, rows: np.ndarray, state: RobotState,
                 obstacles: ObstacleSet | None = None) -> LinearConstraint | None:
        """The DCBF rows (eqs. 36-37; blended, eqs. 32, 35; or tightened per row) of the selected pairs.

        ``obstacles`` (the set ``pairs`` was built from) says which columns are
        humans; a mode that takes humans as static needs it.
        """
        if rows.size == 0:
            return None
        cfg, mode = self.config, self.mode
        if obstacles is None:
            if not mode.human_velocity:
                raise ValueError(f"shield mode {mode.name!r} takes humans as static: its rows need the obstacles")
            m = pairs.distance.shape[1]
            obstacles = ObstacleSet.trusted(*(np.zeros((m, 3)),) * 4, np.zeros(m, np.int64), np.zeros(m, np.int64))
        if self.compiled:
            G, h = _compiled().dcbf_rows(rows, pairs.distance, pairs.normal, pairs.v_obstacle, pairs.segment, pairs.s,
                                         pairs.k, np.asarray(state.keypoint_jacobians, np.float64), self.d_min,
                                         self.dt, cfg.gamma, mode.barrier_code, mode.margin_code,
                                         cfg.threat_gamma_gain, cfg.threat_margin_gain, cfg.threat_margin_cap,
                                         int(mode.human_velocity), np.asarray(obstacles.kind, np.int64),
                                         np.asarray(obstacles.margin_rate, np.float64))
            return LinearConstraint.trusted(G, h)  # built from this step's checked arrays: no re-validation
        i, n = rows[:, 0], rows[:, 1]
        jac = segment_point_jacobian(state, pairs.segment[i, n], pairs.s[i, n])
        args = (pairs.distance[i, n], pairs.normal[i, n], jac, self._row_velocity(pairs, obstacles, i, n), self.d_min)
        tightening = row_tightening(pairs.k[i, n], pairs.distance[i, n], cfg)  # per-row threat margin/decay
        barrier = DistanceBarrier(*args) if tightening is None else TightenedBarrier(*args, *tightening)
        if mode.barrier != "blended":
            return barrier.constraint(self.dt, cfg.gamma)
        sel = select_pairs(pairs.distance, pairs.k)
        objects = np.arange(pairs.distance.shape[0])
        tn = sel.threatened
        jac_t = segment_point_jacobian(state, pairs.segment[objects, tn], pairs.s[objects, tn])
        threat_rows = DistanceBarrier(pairs.distance[objects, tn], pairs.normal[objects, tn], jac_t,
                                      self._row_velocity(pairs, obstacles, objects, tn), self.d_min)
        return BlendedBarrier(barrier, threat_rows, sel.k_bar).constraint(self.dt, cfg.gamma)

    def _passive(self, pairs: PairGeometry, obstacles: ObstacleSet, state: RobotState) -> LinearConstraint | None:
        r"""Passive-safety rows (``ShieldConfig.passive``), never relaxed: for every (object, human segment) pair
        closer than :math:`D_{min}`, with :math:`n` its unit normal (human to robot),

        .. math:: -n^T J_k \nu \le 0 \quad \text{for every keypoint } k \text{ of the object}

        (the platform's 4 corners, with :math:`n` in the floor plane; a link's 2 ends). A rigid body's
        velocity is affine in the point, so its
        component along a fixed :math:`n` is largest at a vertex of the body's hull: no point of the object
        (the platform box at any height, the arm's base on it, any point of a link's segment) then moves
        towards the human, not only the closest point of the segment model. The safe stop meets these rows,
        so even a relaxed answer only lets a faster human close the gap. Small (pairs within :math:`D_{min}`),
        built with numpy on both paths.
        """
        close = (pairs.distance < self.d_min) & (obstacles.kind == BODY_HUMAN)[None, :]
        if not close.any():
            return None
        i, n = np.nonzero(close)
        keypoints = _OBJECT_KEYPOINTS[i]  # (R, 4) keypoints of each pair's object (links padded with an end)
        normal = pairs.normal[i, n].copy()
        # The platform is a box from the floor to its top (and the arm's base above it), moving in the plane,
        # while its segments sit at half height: a hand above an edge gives a nearly vertical normal that no
        # planar motion can violate. Its rows take the normal's direction in the floor plane instead.
        flat = i == _PLATFORM
        horizontal = np.hypot(normal[flat, 0], normal[flat, 1])
        keep = ~flat
        keep[flat] = horizontal > 1e-6  # straight above the segment: no horizontal direction to keep
        normal[flat, 2] = 0.0
        normal[flat, :2] /= np.maximum(horizontal, 1e-12)[:, None]
        keypoints, normal = keypoints[keep], normal[keep]
        if not normal.shape[0]:
            return None
        jac = state.keypoint_jacobians[keypoints]  # (R, 4, 3, 11)
        G = -np.einsum("ri,rkij->rkj", normal, jac).reshape(-1, jac.shape[-1])
        return LinearConstraint.trusted(G, np.zeros(G.shape[0]))

    def _dclf(self, state: RobotState, target: np.ndarray | None) -> LinearConstraint | None:
        if target is None or not self.config.use_dclf:
            return None
        error = state.ee_pose[:3, 3] - np.asarray(target)[:3, 3]
        d_g = float(np.linalg.norm(error))
        if d_g >= self.config.dclf_radius or d_g < 1e-9:
            return None
        return GoalLyapunov(d_g, error / d_g, state.ee_position_jacobian, self.config.alpha).constraint(self.dt)

    def constraints(self, state: RobotState, obstacles: ObstacleSet, nu_ref: np.ndarray) -> StepConstraints:
        """The rows of one step: pair geometry, the mode's DCBF rows and the passive rows (:class:`StepConstraints`).

        The one place they are built: :meth:`__call__` solves with them, and the predictive shield
        (:class:`cbf_gym.shield.predictive.PredictiveFilter`) puts them on its applied step.
        """
        cfg = self.config
        if not obstacles.size:
            return StepConstraints(None, np.zeros((0, 2), dtype=int), None, None, np.full(N_OBJECTS, np.inf),
                                   np.zeros(N_OBJECTS))
        compiled = self.compiled
        pairs = pair_geometry(state, obstacles, nu_ref, self.d_min, self.dt, cfg.k_max, compiled=compiled)
        object_distance = pairs.distance.min(axis=1)  # the segment model, before any lost-track margin
        if obstacles.has_margin:
            pairs = with_margin(pairs, obstacles, self.d_min, self.dt, cfg.k_max, compiled=compiled)
        rows = select_rows(pairs.distance, pairs.k, obstacles.body, cfg, compiled=compiled)
        barrier = self._barrier(pairs, rows, state, obstacles)
        hard = self._passive(pairs, obstacles, state) if cfg.passive else None
        return StepConstraints(pairs, rows, barrier, hard, object_distance, pairs.k.max(axis=1))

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
        if not np.isfinite(nu_ref).all():
            raise ValueError(f"nu_ref contains NaN or inf: {nu_ref}")
        cfg = self.config
        pairs, rows, barrier, hard, object_distance, k_bar = self.constraints(state, obstacles, nu_ref)
        lower, upper = action_bounds(state.q[3:], self.dt, self.robot)
        result = solve_safety_qp(nu_ref, self.weights, lower, upper, barrier, self._dclf(state, target),
                                 beta=cfg.beta, relax_weight=cfg.relax_weight, solver=cfg.solver,
                                 active_tol=cfg.active_tol, check=False,  # every argument was built or checked here
                                 hard=hard)
        weighted = self.weights * (result.action - nu_ref)
        correction = math.sqrt(weighted.dot(weighted))  # np.linalg.norm's own formula, without its overhead
        return FilterResult(result.action, nu_ref, result, rows, object_distance, k_bar, correction,
                            intervened=correction > 1e-6, time=time.perf_counter() - start, pairs=pairs)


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
        distance, q, v_obstacle, k = _compiled().with_margin(
            pairs.p, pairs.q, pairs.normal, pairs.v_robot, pairs.v_obstacle, pairs.distance, obstacles.margin,
            obstacles.margin_rate, float(d_min), float(dt), float(k_max))
        return replace(pairs, distance=distance, q=q, v_obstacle=v_obstacle, k=k)
    m = np.minimum(obstacles.margin[None, :], pairs.distance)
    q = pairs.q + m[..., None] * pairs.normal
    v_obstacle = pairs.v_obstacle + obstacles.margin_rate[None, :, None] * pairs.normal
    k = threat_index(pairs.p, q, pairs.v_robot, v_obstacle, d_min, dt, k_max=k_max, check=False).k
    return replace(pairs, distance=pairs.distance - m, q=q, v_obstacle=v_obstacle, k=k)


_KERNELS = None


def _compiled():
    """:mod:`cbf_gym.kernels.rows`, imported on first use (loading numba and the kernels' disk cache takes a while)."""
    global _KERNELS
    if _KERNELS is None:
        from cbf_gym.kernels import rows as _kernels

        _KERNELS = _kernels
    return _KERNELS
