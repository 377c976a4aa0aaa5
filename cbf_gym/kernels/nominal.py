r"""The nominal end-effector controller (eqs. 5-7) of one robot in one compiled call (numba).

:func:`nominal_step` is :func:`cbf_gym.core.nominal.nominal_action` after its checks: the body-frame pose
error :math:`\log(a^{-1} a_d)^\vee` (the rotation logarithm of :mod:`cbf_gym.kernels.se3`, then
:math:`v = V^{-1} p`), the damped weighted pseudo-inverse with the uniform scaling to the speed limits,
and, given the one-step bounds (numpy's :func:`~cbf_gym.core.limits.action_bounds`), the clamping loop. The same formulas
in the same order; the small products are summed in index order and the 6 x 6 system is solved by
Cholesky (it is symmetric positive definite: :math:`\lambda^2 I` plus a Gram matrix) where numpy calls
BLAS and LAPACK's LU, so the two agree to rounding (about 1e-15 relative), not bit for bit.
``tests/kernels/test_nominal_kernel.py`` holds it to the numpy code and to an independent least-squares
solve on random states, at the identity, near a half turn and with joints at their bounds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from cbf_gym.kernels import se3 as _se3_kernel
from cbf_gym.kernels.cache import njit_cached
from cbf_gym.kernels.se3 import matrix_to_rotvec

__all__ = ["nominal_step"]

_F1 = types.Array(types.float64, 1, "A", readonly=True)  # any layout, read-only accepted
_F2 = types.Array(types.float64, 2, "A", readonly=True)
_SMALL_ANGLE = 1e-4  #: cbf_gym.core.se3.SMALL_ANGLE (the kernel test checks they agree)


@njit(inline="always")
def _pose_error(ee_pose, target):
    """The body-frame twist (v, w) (6,) from flange pose ``ee_pose`` to ``target`` (4 x 4 each)."""
    rel = np.empty((3, 4))
    for i in range(3):  # a^{-1} a_d: R^T R_d and R^T (p_d - p)
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += ee_pose[k, i] * target[k, j]
            rel[i, j] = acc
        acc = 0.0
        for k in range(3):
            acc += ee_pose[k, i] * (target[k, 3] - ee_pose[k, 3])
        rel[i, 3] = acc
    wx, wy, wz = matrix_to_rotvec(rel[:, :3])
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    if theta < _SMALL_ANGLE:
        coef = 1.0 / 12.0 + theta * theta / 720.0
    else:
        coef = (1.0 - 0.5 * theta / math.tan(0.5 * theta)) / (theta * theta)
    # V^{-1} = I - K / 2 + coef K^2, K = hat(w); K^2 = w w^T - |w|^2 I
    px, py, pz = rel[0, 3], rel[1, 3], rel[2, 3]
    kx, ky, kz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px  # K p
    wp = wx * px + wy * py + wz * pz
    ww = wx * wx + wy * wy + wz * wz
    out = np.empty(6)
    out[0] = px - 0.5 * kx + coef * (wx * wp - ww * px)
    out[1] = py - 0.5 * ky + coef * (wy * wp - ww * py)
    out[2] = pz - 0.5 * kz + coef * (wz * wp - ww * pz)
    out[3], out[4], out[5] = wx, wy, wz
    return out


@njit(inline="always")
def _damped_solve(jf, task, damping2):
    """``jf^T (jf jf^T + damping2 I)^{-1} task`` for the (6, n) ``jf``, by Cholesky."""
    m, n = jf.shape
    a = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += jf[i, k] * jf[j, k]
            a[i, j] = acc + (damping2 if i == j else 0.0)
    low = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            if i == j:
                low[i, i] = math.sqrt(acc)
            else:
                low[i, j] = acc / low[j, j]
    z = np.empty(m)
    for i in range(m):
        acc = task[i]
        for k in range(i):
            acc -= low[i, k] * z[k]
        z[i] = acc / low[i, i]
    x = np.empty(m)
    for i in range(m - 1, -1, -1):
        acc = z[i]
        for k in range(i + 1, m):
            acc -= low[k, i] * x[k]
        x[i] = acc / low[i, i]
    y = np.zeros(n)
    for k in range(n):
        acc = 0.0
        for i in range(m):
            acc += jf[i, k] * x[i]
        y[k] = acc
    return y


@njit_cached(types.float64[::1](_F2, _F2, _F2, _F1, _F1, _F1, types.float64, types.float64, types.float64,
                                types.boolean, types.float64), depends=(_se3_kernel,))
def nominal_step(ee_pose, target, jacobian, limits, lower, upper, k_s, damping, orientation_weight, bounded, slack):
    """Eqs. 5-7 for flange pose ``ee_pose`` (4, 4), ``target`` (4, 4), body Jacobian ``jacobian`` (6, n) and
    speed limits ``limits`` (n,); with ``bounded``, the clamping loop against the one-step bounds ``lower``,
    ``upper`` (n,) (:func:`cbf_gym.core.limits.action_bounds`), a joint clamped beyond its bound by more
    than ``slack`` of its limit. Returns the action (n,) (rad/s)."""
    n = limits.size
    twist = _pose_error(ee_pose, target)
    weight = np.empty(6)
    task = np.empty(6)
    for i in range(6):
        weight[i] = 1.0 if i < 3 else orientation_weight
        task[i] = weight[i] * (k_s * twist[i])
    jac = np.empty((6, n))
    for i in range(6):
        for k in range(n):
            jac[i, k] = weight[i] * jacobian[i, k] * limits[k]
    damping2 = damping * damping
    free = np.ones(n, dtype=np.bool_)
    clamped = np.zeros(n)
    nu = np.zeros(n)
    jf = np.empty((6, n))
    rhs = np.empty(6)
    for _ in range(n):
        for i in range(6):
            acc = 0.0
            for k in range(n):
                jf[i, k] = jac[i, k] if free[k] else 0.0
                acc += jac[i, k] * (clamped[k] / limits[k])
            rhs[i] = task[i] - acc
        y = _damped_solve(jf, rhs, damping2)
        top = 1.0
        for k in range(n):
            nu[k] = clamped[k] + limits[k] * y[k]
            top = max(top, abs(nu[k]) / limits[k])
        for k in range(n):
            nu[k] /= top  # eq. 7 saturation, direction kept
        if not bounded:
            return nu
        violated = False
        for k in range(n):
            if free[k] and (nu[k] < lower[k] - slack * limits[k] or nu[k] > upper[k] + slack * limits[k]):
                violated = True
                clamped[k] = min(max(nu[k], lower[k]), upper[k])
                free[k] = False
        if not violated:
            return nu
    for k in range(n):
        nu[k] = min(max(nu[k], lower[k]), upper[k])
    return nu
