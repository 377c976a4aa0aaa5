r"""Compiled forward kinematics of the mobile manipulator (numba): the per-step path of
:meth:`cbf_gym.core.kinematics.MobileManipulator.forward`.

:meth:`~cbf_gym.core.kinematics.MobileManipulator.forward` with ``compiled=False``
is the readable numpy reference (about 30 numpy calls on 4 x 4 matrices, ~85
us a robot); :func:`forward_kinematics` does the same arithmetic in one
compiled call (a few us):

- joint frames :math:`F_j = F_{j-1} O_j M_j(q_j)` with
  :math:`O_j M_j(q_j) = O_j + \sin q_j\, O_j K_j + (1 - \cos q_j)\, O_j K_j^2 + q_j\, O_j P_j`
  (Rodrigues for revolute joints, a translation along the axis for prismatic
  ones), then the flange :math:`F_{10} = F_9 T_{tip}`;
- keypoints: the platform corners (in the yaw joint's frame), the origins of
  arm joints 2, 4, 6 and the flange;
- keypoint Jacobians in :math:`q`: column :math:`j` of keypoint :math:`k` is
  :math:`a_j \times (p_k - o_j)` (revolute), :math:`a_j` (prismatic), or 0 when
  joint :math:`j` comes after the keypoint in the chain; then in :math:`\nu`
  through :math:`\dot q = G(\theta)\nu`, :math:`G = \mathrm{diag}(M(\theta), I_7)`;
- the flange body Jacobian :math:`J_e = \mathrm{diag}(R^T, R^T) J^{world}` (eq. 6).

The bottom row of every frame is exactly (0, 0, 0, 1) (it is in every
:math:`O_j`, and :math:`K_j`, :math:`P_j` have zero bottom rows), so only the
top three rows are multiplied; the structure of :math:`G` (its arm block is the
identity, its rows 0-2 the only ones in the wheel columns) is used instead of a
dense product. The terms dropped are exact zeros, so the sums are those of a
dense product evaluated left to right; the reference's BLAS products may sum
in another order, so the two agree to rounding (``tests/kernels/test_robot_kernels.py``
checks 1e-12), not bit for bit.

:func:`object_distances` is the env's segment-model measurement (each robot
object's distance to the nearest human segment, ``envs.mobile_cbf_v0``): the
operations of :func:`cbf_gym.core.geometry.segment_distance` in its order
(:func:`cbf_gym.kernels.segment.segment_closest`), so it agrees with it bit
for bit where numpy's 3-vector dot fuses multiply-adds
(``tests/envs/test_env_kernels.py``), to rounding elsewhere.

Each kernel is compiled for one signature (float64 arrays of any layout,
read-only accepted) and cached on disk (``cache=True``), like
:mod:`cbf_gym.kernels.rows`; :func:`object_distances` calls the shared segment
distance (:mod:`cbf_gym.kernels.segment`) and its cache is keyed on that file
too (:mod:`cbf_gym.kernels.cache`). The constants repeat those of the
reference modules (numba freezes globals into its cache; the tests check
that they agree).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from cbf_gym.kernels import segment as _segment_kernel
from cbf_gym.kernels.cache import njit_cached
from cbf_gym.kernels.segment import _dot3, segment_closest

__all__ = ["forward_kinematics", "forward_kinematics_many", "integrate_robots", "object_distances", "gather_segments",
           "N_Q", "N_NU",
           "N_KEYPOINTS", "KEYPOINT_DEPENDS_ON",
           "KEYPOINT_FRAMES"]

# Constants of cbf_gym.core.kinematics (checked equal in tests/kernels/test_robot_kernels.py).
N_Q = 10
N_NU = 11
N_KEYPOINTS = 8
#: Last q index that moves each keypoint (corners: the yaw; joint k origin: q index k + 2; flange: q7).
KEYPOINT_DEPENDS_ON = np.array([2, 2, 2, 2, 4, 6, 8, 9], dtype=np.int64)
#: Frame whose origin is each of keypoints 4-7 (arm joints 2, 4, 6, flange).
KEYPOINT_FRAMES = np.array([4, 6, 8, 10], dtype=np.int64)
_YAW = 2  # q index of the platform heading; the corners live in its frame


def _array(ndim: int) -> types.Array:
    return types.Array(types.float64, ndim, "A", readonly=True)


_F1, _F2, _F3 = _array(1), _array(2), _array(3)
_I1 = types.Array(types.int64, 1, "A", readonly=True)
_OUT = types.Tuple((types.float64[:, ::1], types.float64[:, :, ::1], types.float64[:, ::1], types.float64[:, ::1]))


@njit(inline="always")
def _compose_into(out, parent, child):
    """``out = parent @ child`` on the top three rows of homogeneous transforms (their row 3 is (0, 0, 0, 1))."""
    for r in range(3):
        for k in range(4):
            acc = parent[r, 0] * child[0, k] + parent[r, 1] * child[1, k] + parent[r, 2] * child[2, k]
            if k == 3:
                acc += parent[r, 3]
            out[r, k] = acc


@njit(_OUT(_F1, _F3, _F3, _F3, _F3, _F2, _F2, _F1, _F2, _F2), cache=True)
def forward_kinematics(q, origins, ok, ok2, op, tip, axes, revolute, corners, jc):
    r"""Keypoints, keypoint Jacobians, flange pose and flange body Jacobian at ``q``.

    Args:
        q: Generalised coordinates, shape (10,).
        origins, ok, ok2, op: :math:`O_j`, :math:`O_j K_j`, :math:`O_j K_j^2`,
            :math:`O_j P_j` of every joint, each (10, 4, 4).
        tip: Last joint frame -> flange, (4, 4).
        axes: Joint axes in their joint frames, (10, 3) (unit).
        revolute: 1.0 for a revolute joint, 0.0 for a prismatic one, (10,).
        corners: Platform corners FL, FR, RR, RL, homogeneous columns in the platform frame, (4, 4).
        jc: Mecanum Jacobian :math:`J_c` (eq. 2), (3, 4).

    Returns:
        ``(keypoints (8, 3), keypoint_jacobians (8, 3, 11), ee_pose (4, 4), ee_jacobian (6, 11))``.
    """
    # Frames, top three rows (row 3 is (0, 0, 0, 1)): frames[10] is the flange.
    frames = np.empty((N_Q + 1, 3, 4))
    local = np.empty((3, 4))
    for j in range(N_Q):
        s, c, t = math.sin(q[j]), math.cos(q[j]), q[j]
        for r in range(3):
            for k in range(4):
                local[r, k] = origins[j, r, k] + s * ok[j, r, k] + (1.0 - c) * ok2[j, r, k] + t * op[j, r, k]
        if j == 0:
            frames[0] = local
            continue
        _compose_into(frames[j], frames[j - 1], local)
    _compose_into(frames[N_Q], frames[N_Q - 1], tip)

    keypoints = np.empty((N_KEYPOINTS, 3))
    for i in range(4):
        for r in range(3):
            keypoints[i, r] = frames[_YAW, r, 0] * corners[0, i] + frames[_YAW, r, 1] * corners[1, i] \
                + frames[_YAW, r, 2] * corners[2, i] + frames[_YAW, r, 3] * corners[3, i]
    for i in range(4):
        for r in range(3):
            keypoints[4 + i, r] = frames[KEYPOINT_FRAMES[i], r, 3]

    # World axes a_j = R_j axis_j, and the Jacobians in q, (8, 3, 10).
    world_axes = np.empty((N_Q, 3))
    for j in range(N_Q):
        for r in range(3):
            world_axes[j, r] = frames[j, r, 0] * axes[j, 0] + frames[j, r, 1] * axes[j, 1] \
                + frames[j, r, 2] * axes[j, 2]
    jq = np.zeros((N_KEYPOINTS, 3, N_Q))
    for i in range(N_KEYPOINTS):
        for j in range(KEYPOINT_DEPENDS_ON[i] + 1):
            ax, ay, az = world_axes[j, 0], world_axes[j, 1], world_axes[j, 2]
            if revolute[j] != 0.0:
                vx = keypoints[i, 0] - frames[j, 0, 3]
                vy = keypoints[i, 1] - frames[j, 1, 3]
                vz = keypoints[i, 2] - frames[j, 2, 3]
                jq[i, 0, j] = ay * vz - az * vy
                jq[i, 1, j] = az * vx - ax * vz
                jq[i, 2, j] = ax * vy - ay * vx
            else:
                jq[i, 0, j] = ax
                jq[i, 1, j] = ay
                jq[i, 2, j] = az

    # G(theta): rows 0-2 of the wheel columns (M(theta) of eqs. 1-2), identity on the arm.
    ct, st = math.cos(q[_YAW]), math.sin(q[_YAW])
    g = np.empty((3, 4))
    for k in range(4):
        g[0, k] = ct * jc[0, k] - st * jc[1, k]
        g[1, k] = st * jc[0, k] + ct * jc[1, k]
        g[2, k] = jc[2, k]
    kp_jac = np.empty((N_KEYPOINTS, 3, N_NU))
    for i in range(N_KEYPOINTS):
        for r in range(3):
            for k in range(4):
                kp_jac[i, r, k] = jq[i, r, 0] * g[0, k] + jq[i, r, 1] * g[1, k] + jq[i, r, 2] * g[2, k]
            for k in range(N_NU - 4):
                kp_jac[i, r, 4 + k] = jq[i, r, 3 + k]

    ee = np.zeros((4, 4))
    for r in range(3):
        for k in range(4):
            ee[r, k] = frames[N_Q, r, k]
    ee[3, 3] = 1.0

    # Flange body Jacobian: R^T (linear rows of the flange keypoint), R^T (angular world rows in nu).
    w_nu = np.zeros((3, N_NU))  # angular world Jacobian: sum_j rev_j a_j G[j, :]
    for r in range(3):
        for k in range(4):
            acc = 0.0
            for j in range(3):
                acc += revolute[j] * world_axes[j, r] * g[j, k]
            w_nu[r, k] = acc
        for k in range(N_NU - 4):
            w_nu[r, 4 + k] = revolute[3 + k] * world_axes[3 + k, r]
    ee_jac = np.empty((6, N_NU))
    for r in range(3):
        for k in range(N_NU):
            ee_jac[r, k] = ee[0, r] * kp_jac[7, 0, k] + ee[1, r] * kp_jac[7, 1, k] + ee[2, r] * kp_jac[7, 2, k]
            ee_jac[3 + r, k] = ee[0, r] * w_nu[0, k] + ee[1, r] * w_nu[1, k] + ee[2, r] * w_nu[2, k]
    return keypoints, kp_jac, ee, ee_jac


_OUT_MANY = types.Tuple((types.float64[:, :, ::1], types.float64[:, :, :, ::1], types.float64[:, :, ::1],
                         types.float64[:, :, ::1]))


@njit(_OUT_MANY(_F2, _F3, _F3, _F3, _F3, _F2, _F2, _F1, _F2, _F2), cache=True)
def forward_kinematics_many(q, origins, ok, ok2, op, tip, axes, revolute, corners, jc):
    """:func:`forward_kinematics` of every row of ``q`` (R, 10), stacked in one call (the world's step).

    Returns:
        ``(keypoints (R, 8, 3), keypoint_jacobians (R, 8, 3, 11), ee_pose (R, 4, 4), ee_jacobian (R, 6, 11))``.
    """
    n = q.shape[0]
    keypoints = np.empty((n, N_KEYPOINTS, 3))
    kp_jac = np.empty((n, N_KEYPOINTS, 3, N_NU))
    ee = np.empty((n, 4, 4))
    ee_jac = np.empty((n, 6, N_NU))
    for i in range(n):
        keypoints[i], kp_jac[i], ee[i], ee_jac[i] = forward_kinematics(q[i], origins, ok, ok2, op, tip, axes,
                                                                       revolute, corners, jc)
    return keypoints, kp_jac, ee, ee_jac


# -- time stepping (the world's step) ------------------------------------------------------------------
@njit(types.float64[:, ::1](_F2, _F2, types.float64, _F2, _F1), cache=True)
def integrate_robots(q, nu, dt, jc, limit):
    r"""One control period of every robot's kinematics (eqs. 1, 3), ``nu`` held: the next q, shape (R, 10).

    The arithmetic of :func:`cbf_gym.core.kinematics.integrate` (``method="exact"``, the reference it is
    tested against) for R robots in one call: the platform moves along the SE(2) arc of its body twist
    :math:`J_c u` (the straight-line limit when :math:`|\omega \delta_t| \le 10^{-9}`), the heading wraps
    to :math:`[-\pi, \pi)`, the arm joints are clipped to :math:`\pm` ``limit``. No validation: the world
    passes finite actions within the limits.

    Args:
        q: Generalised coordinates, (R, 10).
        nu: Actions (u, w), (R, 11) (rad/s).
        dt: Period (s).
        jc: Mecanum Jacobian :math:`J_c` (eq. 2), (3, 4).
        limit: Arm joint position limits, (7,) (rad).
    """
    n_robots = q.shape[0]
    out = np.empty((n_robots, N_Q))
    for i in range(n_robots):
        vx = jc[0, 0] * nu[i, 0] + jc[0, 1] * nu[i, 1] + jc[0, 2] * nu[i, 2] + jc[0, 3] * nu[i, 3]
        vy = jc[1, 0] * nu[i, 0] + jc[1, 1] * nu[i, 1] + jc[1, 2] * nu[i, 2] + jc[1, 3] * nu[i, 3]
        w = jc[2, 0] * nu[i, 0] + jc[2, 1] * nu[i, 1] + jc[2, 2] * nu[i, 2] + jc[2, 3] * nu[i, 3]
        phi = w * dt
        if abs(phi) > 1e-9:
            a, b = math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi
        else:  # the arc's limit (a, b) -> (1, phi / 2)
            a, b = 1.0, 0.5 * phi
        bx, by = (a * vx - b * vy) * dt, (b * vx + a * vy) * dt  # body-frame displacement
        c, s = math.cos(q[i, 2]), math.sin(q[i, 2])
        out[i, 0] = q[i, 0] + (c * bx - s * by)
        out[i, 1] = q[i, 1] + (s * bx + c * by)
        # Python's float %: the sign of the divisor (numba follows it), so the heading lands in [-pi, pi).
        out[i, 2] = (q[i, 2] + phi + math.pi) % (2.0 * math.pi) - math.pi
        for k in range(N_Q - 3):
            out[i, 3 + k] = min(max(q[i, 3 + k] + nu[i, 4 + k] * dt, -limit[k]), limit[k])
    return out


# -- segment model distances (the env's measurement) ---------------------------------------------------
ZERO_LENGTH_SQ = _segment_kernel.ZERO_LENGTH_SQ  # the segment distance's (eqs. 14-24), for the tests
PARALLEL_SIN_SQ = _segment_kernel.PARALLEL_SIN_SQ
#: cbf_gym.core.kinematics.SEGMENT_ENDPOINTS and OBJECT_SEGMENTS (checked equal in the tests).
SEGMENT_ENDPOINTS = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7]], dtype=np.int64)
OBJECT_SEGMENTS = np.array([[0, 1, 2, 3], [4, 4, 4, 4], [5, 5, 5, 5], [6, 6, 6, 6]], dtype=np.int64)


@njit_cached(types.float64[:, ::1](_F3, _F2, _F2), depends=(_segment_kernel,))
def object_distances(keypoints, c, d):
    r"""Segment-model distance of every robot object to the nearest obstacle segment, shape (R, 4) (m).

    For each robot's 7 segments (:data:`SEGMENT_ENDPOINTS` of its keypoints)
    and the M obstacle segments ``c[n] -> d[n]``, the closest-point distance of
    eqs. 14-24 (:func:`cbf_gym.kernels.segment.segment_closest`), then the
    minimum over the obstacle segments and the object's members
    (:data:`OBJECT_SEGMENTS`). No obstacle: ``inf``; a NaN distance propagates
    (as ``np.min``).

    A pair that cannot lower a robot segment's minimum so far is skipped: every point of a segment lies
    within half its length of its midpoint, so two segments are at least the distance of their midpoints
    less both half-lengths apart; a pair whose bound exceeds the minimum by more than a slack of
    :math:`10^{-9}(1 + \text{bound})` m (far above the rounding of either computation) would not have won
    it. So the minima are those of every pair, bit for bit, and a far obstacle costs a bound, not the
    segment formulas (``tests/envs/test_env_kernels.py``). A NaN or infinite coordinate skips nothing (its
    bound is NaN or infinite), so it reaches the minimum as before.

    Args:
        keypoints: Keypoints of R robots, (R, 8, 3) (m).
        c, d: Obstacle segments' endpoints, (M, 3) each (m).
    """
    n_robots, m = keypoints.shape[0], c.shape[0]
    n_seg = SEGMENT_ENDPOINTS.shape[0]
    n_obj, width = OBJECT_SEGMENTS.shape
    out = np.empty((n_robots, n_obj))
    seg_min = np.empty(n_seg)
    mid, half = np.empty((m, 3)), np.empty(m)  # each obstacle segment's midpoint and half-length
    for n in range(m):
        for x in range(3):
            mid[n, x] = 0.5 * (c[n, x] + d[n, x])
        vx, vy, vz = d[n, 0] - c[n, 0], d[n, 1] - c[n, 1], d[n, 2] - c[n, 2]
        half[n] = 0.5 * math.sqrt(_dot3(vx, vy, vz, vx, vy, vz))
    for r in range(n_robots):
        for j in range(n_seg):
            seg_min[j] = np.inf
        for j in range(n_seg):
            a, b = SEGMENT_ENDPOINTS[j, 0], SEGMENT_ENDPOINTS[j, 1]
            ax, ay, az = keypoints[r, a, 0], keypoints[r, a, 1], keypoints[r, a, 2]
            ux, uy, uz = keypoints[r, b, 0] - ax, keypoints[r, b, 1] - ay, keypoints[r, b, 2] - az
            al = _dot3(ux, uy, uz, ux, uy, uz)
            mx, my, mz, h = ax + 0.5 * ux, ay + 0.5 * uy, az + 0.5 * uz, 0.5 * math.sqrt(al)
            best = seg_min[j]
            for n in range(m):
                if best < np.inf:  # skip a pair whose bound exceeds the minimum (see above)
                    ex, ey, ez = mid[n, 0] - mx, mid[n, 1] - my, mid[n, 2] - mz
                    limit = best + h + half[n]
                    limit += 1e-9 * (1.0 + limit)
                    gap = ex * ex + ey * ey + ez * ez
                    if limit * limit < gap < np.inf:
                        continue
                cx, cy, cz = c[n, 0], c[n, 1], c[n, 2]
                vx, vy, vz = d[n, 0] - cx, d[n, 1] - cy, d[n, 2] - cz
                _, _, dist = segment_closest(ax, ay, az, ux, uy, uz, al, cx, cy, cz, vx, vy, vz,
                                             _dot3(vx, vy, vz, vx, vy, vz))
                if dist < best or math.isnan(dist):
                    best = dist
                    if math.isnan(dist):
                        break
            seg_min[j] = best
        for i in range(n_obj):
            best = seg_min[OBJECT_SEGMENTS[i, 0]]
            for w in range(1, width):
                v = seg_min[OBJECT_SEGMENTS[i, w]]
                if v < best or math.isnan(v):
                    best = v
                    if math.isnan(v):
                        break
            out[r, i] = best  # NaN wins every minimum, as in np.min
    return out


@njit_cached(types.UniTuple(types.float64[:, ::1], 4)(_F2, _F2, _F2, _F2, _I1, _I1), depends=())
def gather_segments(human_points, human_velocity, robot_points, robot_velocity, a, b):
    """Obstacle segments' ends and their ends' velocities, (M, 3) each: rows ``a`` and ``b`` of the humans'
    points (and velocities) stacked on the robots' (a row below ``len(human_points)`` is a human keypoint,
    the others a robot's). ``np.concatenate`` then four ``take`` calls, without the stacked copies
    (``envs.world.WorldSnapshot``'s obstacle sets); the rows must be in range."""
    n_h, m = human_points.shape[0], a.shape[0]
    c, d, vc, vd = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    for n in range(m):
        for rows, points, velocities in ((a, c, vc), (b, d, vd)):
            row = rows[n]
            for x in range(3):
                if row < n_h:
                    points[n, x], velocities[n, x] = human_points[row, x], human_velocity[row, x]
                else:
                    points[n, x], velocities[n, x] = robot_points[row - n_h, x], robot_velocity[row - n_h, x]
    return c, d, vc, vd

