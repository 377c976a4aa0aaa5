r"""The shield's row families: each a function of one robot's step that returns its rows.

A row family is a :class:`RowFamily`: a name, a function ``rows(step) -> LinearConstraint | None`` of the
step's :class:`StepRows` (the state, the obstacles, the pairs' geometry, the reference, the target and the
settings) and how the QP (:func:`cbf_gym.core.qp.solve_safety_qp`) treats its rows when they cannot all
hold. :data:`ROW_FAMILIES` is the list every step stacks, in this order:

``dcbf`` (:func:`dcbf_rows`)
    The mode's DCBF rows (eqs. 36-37; blended, eqs. 32, 35; or tightened per row), for the pairs the
    mode selects (:mod:`cbf_gym.shield.selection`). Relaxed with a heavy per-row slack when infeasible.
``passive`` (:func:`passive_rows`)
    ``ShieldConfig.passive``: a robot point within D_min of a human never moves towards it. Never relaxed.
``dclf`` (:func:`dclf_row`)
    ``ShieldConfig.use_dclf``: the goal row near the target (eqs. 38-40), with its own slack :math:`\delta`.

The box bounds (speed limits, position limits one step ahead, :func:`cbf_gym.core.limits.action_bounds`)
are the fourth family of the QP; they are bounds, not rows. Adding a family is one function here and one
entry of :data:`ROW_FAMILIES`, plus its tests.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from cbf_gym.config import ShieldConfig
from cbf_gym.core.barriers import BlendedBarrier, DistanceBarrier, GoalLyapunov, LinearConstraint, TightenedBarrier
from cbf_gym.core.kinematics import OBJECT_SEGMENTS, SEGMENT_ENDPOINTS, RobotState, segment_point_jacobian
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.core.pairs import N_OBJECTS, PairGeometry, compiled_kernels
from cbf_gym.core.threat import select_pairs
from cbf_gym.modes import ShieldMode
from cbf_gym.shield.selection import row_tightening

__all__ = ["StepRows", "RowFamily", "ROW_FAMILIES", "RELAX", "dcbf_rows", "passive_rows", "dclf_row"]

#: How the QP treats a family's rows when they cannot all hold: ``slack`` (a heavy per-row slack, the relaxed
#: QP), ``never`` (hard: the QP ends in the safe stop rather than break them), ``goal`` (the DCLF slack delta).
RELAX = ("slack", "never", "goal")

_PLATFORM = 0  # object 0, the platform outline (cbf_gym.core.kinematics.OBJECT_NAMES)
# Keypoints spanning each object (the platform's 4 corners; a link's 2 ends, repeated): the passive rows' vertices.
_OBJECT_KEYPOINTS = np.array([np.resize(np.unique(SEGMENT_ENDPOINTS[OBJECT_SEGMENTS[o]]), 4) for o in range(N_OBJECTS)])


class StepRows(NamedTuple):
    """What the row families of one robot's step read (a named tuple: built at every step, read-only).

    ``pairs`` is the step's :class:`~cbf_gym.core.pairs.PairGeometry` as the rows see it (lost-track margins
    applied), ``None`` without obstacles; ``rows`` (R, 2) the (object, obstacle segment) pairs the mode
    selected; ``reference`` the action the rows are linearised for (the robot velocity of the threat index);
    ``target`` the end-effector target (4x4) or None; ``nearest`` the smallest distance of the pairs as the
    rows see them (m; ``inf`` without pairs; a lower bound of it will do, the default ``-inf`` among them).
    """

    state: RobotState
    obstacles: ObstacleSet
    pairs: PairGeometry | None
    rows: np.ndarray
    reference: np.ndarray
    target: np.ndarray | None
    config: ShieldConfig
    mode: ShieldMode
    d_min: float
    dt: float
    compiled: bool
    nearest: float = -np.inf


class RowFamily(NamedTuple):
    """One family of rows: its ``name``, its function of the step, and how the QP relaxes it (:data:`RELAX`)."""

    name: str
    rows: Callable[[StepRows], LinearConstraint | None]
    relax: str


def _row_velocity(step: StepRows, i: np.ndarray, n: np.ndarray) -> np.ndarray:
    r"""The obstacle velocity :math:`V_h` the rows of pairs (i, n) see, shape (R, 3) (m/s).

    The pairs' own, unless the mode takes humans as static
    (:attr:`~cbf_gym.modes.ShieldMode.human_velocity` false, the paper's "DCBF (D)"): a human's point then
    moves only by its lost-track margin growth, :math:`\dot m_n n` (:func:`cbf_gym.core.pairs.with_margin`),
    so its drift :math:`n^T V_h` is 0 for a tracked human. Other robots keep theirs.
    """
    pairs, obstacles = step.pairs, step.obstacles
    v = pairs.v_obstacle[i, n]
    if step.mode.human_velocity:
        return v
    if not np.isfinite(v).all():
        raise ValueError("obstacle_velocity contains NaN or inf")
    static = obstacles.margin_rate[n][:, None] * pairs.normal[i, n]
    return np.where((obstacles.kind[n] == BODY_HUMAN)[:, None], static, v)


def dcbf_rows(step: StepRows) -> LinearConstraint | None:
    """The mode's DCBF rows of the selected pairs (eqs. 36-37; blended, eqs. 32, 35; or tightened per row).

    Compiled (:func:`cbf_gym.kernels.rows.dcbf_rows`) or the numpy reference (the barriers of
    :mod:`cbf_gym.core.barriers`), the same numbers (``tests/kernels/test_kernels.py``).
    """
    rows, pairs = step.rows, step.pairs
    if pairs is None or rows.size == 0:
        return None
    cfg, mode, state, obstacles = step.config, step.mode, step.state, step.obstacles
    if step.compiled:
        G, h = compiled_kernels().dcbf_rows(rows, pairs.distance, pairs.normal, pairs.v_obstacle, pairs.segment, pairs.s,
                                         pairs.k, np.asarray(state.keypoint_jacobians, np.float64), step.d_min,
                                         step.dt, cfg.gamma, mode.barrier_code, mode.margin_code,
                                         cfg.threat_gamma_gain, cfg.threat_margin_gain, cfg.threat_margin_cap,
                                         int(mode.human_velocity), np.asarray(obstacles.kind, np.int64),
                                         np.asarray(obstacles.margin_rate, np.float64))
        return LinearConstraint.trusted(G, h)  # built from this step's checked arrays: no re-validation
    i, n = rows[:, 0], rows[:, 1]
    jac = segment_point_jacobian(state, pairs.segment[i, n], pairs.s[i, n])
    args = (pairs.distance[i, n], pairs.normal[i, n], jac, _row_velocity(step, i, n), step.d_min)
    tightening = row_tightening(pairs.k[i, n], pairs.distance[i, n], cfg)  # per-row threat margin/decay
    barrier = DistanceBarrier(*args) if tightening is None else TightenedBarrier(*args, *tightening)
    if mode.barrier != "blended":
        return barrier.constraint(step.dt, cfg.gamma)
    sel = select_pairs(pairs.distance, pairs.k)
    objects = np.arange(pairs.distance.shape[0])
    tn = sel.threatened
    jac_t = segment_point_jacobian(state, pairs.segment[objects, tn], pairs.s[objects, tn])
    threat_rows = DistanceBarrier(pairs.distance[objects, tn], pairs.normal[objects, tn], jac_t,
                                  _row_velocity(step, objects, tn), step.d_min)
    return BlendedBarrier(barrier, threat_rows, sel.k_bar).constraint(step.dt, cfg.gamma)


def passive_rows(step: StepRows) -> LinearConstraint | None:
    r"""Passive-safety rows (``ShieldConfig.passive``), never relaxed: for every (object, human segment) pair
    closer than :math:`D_{min}`, with :math:`n` its unit normal (human to robot),

    .. math:: -n^T J_k \nu \le 0 \quad \text{for every keypoint } k \text{ of the object}

    (the platform's 4 corners, with :math:`n` in the floor plane; a link's 2 ends). A rigid body's velocity
    is affine in the point, so its component along a fixed :math:`n` is largest at a vertex of the body's
    hull: no point of the object (the platform box at any height, the arm's base on it, any point of a
    link's segment) then moves towards the human, not only the closest point of the segment model. The
    platform also gets the rows of every side face such a human can reach within the step
    (:func:`_platform_faces`). The safe stop meets these rows, so even a relaxed answer only lets a faster
    human close the gap. Small (pairs within :math:`D_{min}`), built with numpy on both paths.
    """
    pairs = step.pairs
    if pairs is None or not step.config.passive or step.nearest >= step.d_min:
        return None
    close = (pairs.distance < step.d_min) & (step.obstacles.kind == BODY_HUMAN)[None, :]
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
    faces = _platform_faces(step, n[flat])
    if faces.shape[0]:  # each face's outward normal n_f at the 4 corners: -(-n_f)^T J_k nu <= 0
        keypoints = np.concatenate([keypoints, np.tile(_OBJECT_KEYPOINTS[_PLATFORM], (faces.shape[0], 1))])
        normal = np.concatenate([normal, -faces])
    if not normal.shape[0]:
        return None
    jac = step.state.keypoint_jacobians[keypoints]  # (R, 4, 3, 11)
    G = -np.einsum("ri,rkij->rkj", normal, jac).reshape(-1, jac.shape[-1])
    return LinearConstraint.trusted(G, np.zeros(G.shape[0]))


def _platform_faces(step: StepRows, segments: np.ndarray) -> np.ndarray:
    r"""Outward unit normals (F, 3), in the floor plane, of the platform's side faces that the human
    ``segments`` (indices of obstacle segments within :math:`D_{min}` of the platform) can reach in one step.

    A face is reached when an endpoint of one of them lies in the face's outward half-plane or within its
    one-step reach :math:`\|v\| \Delta t` of it: :math:`(x - a_f) \cdot n_f > -\|v\| \Delta t` for the
    endpoint :math:`x` with velocity :math:`v` and a corner :math:`a_f` of face :math:`f`. The pair's normal
    is the closest points' at the decision; a foot or shin swinging at 2-5 m/s sweeps round a corner onto the
    next face within one 0.1 s step, where motion tangent to the pair's normal closes on it (the four
    robot-caused contacts of ``docs/safety.md``, "Passive rows"). No platform point then moves out through a
    face a close human can reach; the safe stop meets these rows too.
    """
    if not segments.size:
        return np.zeros((0, 3))
    obstacles = step.obstacles
    corners = step.state.keypoints[_OBJECT_KEYPOINTS[_PLATFORM], :2]  # (4, 2), in order round the outline
    points = np.concatenate([obstacles.c[segments, :2], obstacles.d[segments, :2]])
    reach = step.dt * np.concatenate([np.linalg.norm(obstacles.vc[segments], axis=1),
                                      np.linalg.norm(obstacles.vd[segments], axis=1)])
    edge = np.roll(corners, -1, axis=0) - corners  # face f from corner f to corner f + 1
    outward = np.column_stack([edge[:, 1], -edge[:, 0]]) / np.linalg.norm(edge, axis=1)[:, None]
    outward *= np.where(np.einsum("fi,fi->f", outward, corners.mean(axis=0) - corners) > 0, -1.0, 1.0)[:, None]
    reached = ((points[None] - corners[:, None]) @ outward[:, :, None])[..., 0] > -reach[None]  # (4, P)
    faces = outward[reached.any(axis=1)]
    return np.column_stack([faces, np.zeros(faces.shape[0])])


def dclf_row(step: StepRows) -> LinearConstraint | None:
    """The DCLF row (eqs. 38-40, the spec's :math:`V = d_g`) within ``dclf_radius`` of the target, when
    ``ShieldConfig.use_dclf`` and the step has a target (a shield over a learned policy has no target model)."""
    cfg = step.config
    if step.target is None or not cfg.use_dclf:
        return None
    state = step.state
    error = state.ee_pose[:3, 3] - np.asarray(step.target)[:3, 3]
    d_g = float(np.linalg.norm(error))
    if d_g >= cfg.dclf_radius or d_g < 1e-9:
        return None
    return GoalLyapunov(d_g, error / d_g, state.ee_position_jacobian, cfg.alpha).constraint(step.dt)


#: The row families of every step, in the order the QP stacks them.
ROW_FAMILIES: tuple[RowFamily, ...] = (
    RowFamily("dcbf", dcbf_rows, "slack"),
    RowFamily("passive", passive_rows, "never"),
    RowFamily("dclf", dclf_row, "goal"),
)
