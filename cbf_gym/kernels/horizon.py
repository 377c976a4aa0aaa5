r"""Compiled twin of :func:`cbf_gym.shield.predictive.horizon_rows` (numba), the path the predictive shield runs.

The numpy reference spends most of its time in the overhead of ~100 calls on
arrays of a few hundred elements; this kernel does the same arithmetic in one
loop over (checkpoint, human, robot object). ``tests/test_predictive.py``
checks it against the reference (agreement to rounding). Compiled for one
signature when first imported and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

__all__ = ["horizon_rows"]

_ARM_A = np.array([4, 5, 6], dtype=np.int64)  # keypoints of arm links 1-3 (cbf_gym.shield.predictive._ARM_SEGMENTS)
_ARM_B = np.array([5, 6, 7], dtype=np.int64)


def _array(ndim: int) -> types.Array:
    return types.Array(types.float64, ndim, "A", readonly=True)


_F1, _F2, _F3 = _array(1), _array(2), _array(3)
_f = types.float64


@njit((_F2, _F3, _F2, _F2, _F1, _F3, _F2, _F2, _f, _f, _f, _f, _f, types.boolean), cache=True)
def horizon_rows(keypoints, jac, disp, counts, steps, centre_h, radius_h, velocity, d_min, gamma, dt, reaction_time,
                 row_distance, arm):
    """Rows of :func:`cbf_gym.shield.predictive.horizon_rows`: ``(G, h, t_index)``, rows ordered (step, human, object).

    Args:
        keypoints: Robot keypoints now (8, 3); ``jac``: their Jacobians (8, 3, 11).
        disp: :math:`D_j` along the guess at every checkpoint (T, 11); ``counts``: (T, B); ``steps``: (T,) as floats.
        centre_h: Human axes at look-ahead 0 and at every checkpoint (T+1, H, 2); ``radius_h``: (T+1, H).
        velocity: Human velocities (H, 2). Then D_min, gamma, dt, T_r, the pruning distance and the arm flag.
    """
    n_t, n_nu = disp.shape
    n_b = counts.shape[1]
    n_h = centre_h.shape[1]
    n_obj = 4 if arm else 1
    # the platform frame, from the corners now (held along the plan)
    ex0, ex1 = keypoints[0, 0] - keypoints[3, 0], keypoints[0, 1] - keypoints[3, 1]
    ey0, ey1 = keypoints[0, 0] - keypoints[1, 0], keypoints[0, 1] - keypoints[1, 1]
    hx, hy = 0.5 * math.sqrt(ex0 * ex0 + ex1 * ex1), 0.5 * math.sqrt(ey0 * ey0 + ey1 * ey1)
    ax0, ax1 = ex0 / (2 * hx), ex1 / (2 * hx)
    ay0, ay1 = ey0 / (2 * hy), ey1 / (2 * hy)
    kp = np.empty((8, 2))
    g = np.empty(n_nu)
    clear = np.empty((n_t + 1, n_h, n_obj))
    grad = np.empty((n_t + 1, n_h, n_obj, n_nu))
    for t in range(n_t + 1):
        for k in range(8):
            for x in range(2):
                v = keypoints[k, x]
                if t > 0:
                    for j in range(n_nu):
                        v += jac[k, x, j] * disp[t - 1, j]
                kp[k, x] = v
        cx0 = 0.25 * (kp[0, 0] + kp[1, 0] + kp[2, 0] + kp[3, 0])
        cx1 = 0.25 * (kp[0, 1] + kp[1, 1] + kp[2, 1] + kp[3, 1])
        for h in range(n_h):
            px, py = centre_h[t, h, 0], centre_h[t, h, 1]
            for o in range(n_obj):
                if o == 0:  # the platform box: signed distance, normal, closest point (local), its Jacobian
                    lx = (px - cx0) * ax0 + (py - cx1) * ax1
                    ly = (px - cx0) * ay0 + (py - cx1) * ay1
                    qx, qy = min(max(lx, -hx), hx), min(max(ly, -hy), hy)
                    gx, gy = lx - qx, ly - qy
                    out_d = math.sqrt(gx * gx + gy * gy)
                    if out_d <= 1e-9:  # inside: the nearest face (ties to x, as argmax)
                        exx, exy = abs(lx) - hx, abs(ly) - hy
                        if exx >= exy:
                            sign = 1.0 if lx >= 0 else -1.0
                            d = exx
                            nlx, nly = -sign, 0.0
                            qx, qy = sign * hx, ly
                        else:
                            sign = 1.0 if ly >= 0 else -1.0
                            d = exy
                            nlx, nly = 0.0, -sign
                            qx, qy = lx, sign * hy
                    else:
                        d = out_d
                        nlx, nly = -gx / max(out_d, 1e-12), -gy / max(out_d, 1e-12)
                    nx, ny = nlx * ax0 + nly * ay0, nlx * ax1 + nly * ay1
                    alpha = (hy - qy) / (2 * hy)
                    beta = (hx - qx) / (2 * hx)
                    for j in range(n_nu):
                        jx = jac[0, 0, j] + alpha * (jac[1, 0, j] - jac[0, 0, j]) + beta * (jac[3, 0, j] - jac[0, 0, j])
                        jy = jac[0, 1, j] + alpha * (jac[1, 1, j] - jac[0, 1, j]) + beta * (jac[3, 1, j] - jac[0, 1, j])
                        g[j] = nx * jx + ny * jy
                else:  # an arm link projected onto the floor: point-segment distance
                    ia, ib = _ARM_A[o - 1], _ARM_B[o - 1]
                    ux, uy = kp[ib, 0] - kp[ia, 0], kp[ib, 1] - kp[ia, 1]
                    rx, ry = px - kp[ia, 0], py - kp[ia, 1]
                    uu = ux * ux + uy * uy
                    s = (rx * ux + ry * uy) / max(uu, 1e-12) if uu > 1e-12 else 0.0
                    s = min(max(s, 0.0), 1.0)
                    dx, dy = s * ux - rx, s * uy - ry
                    d = math.sqrt(dx * dx + dy * dy)
                    if d > 1e-9:
                        nx, ny = dx / max(d, 1e-12), dy / max(d, 1e-12)
                    else:
                        nx, ny = 1.0, 0.0
                    for j in range(n_nu):
                        jx = (1.0 - s) * jac[ia, 0, j] + s * jac[ib, 0, j]
                        jy = (1.0 - s) * jac[ia, 1, j] + s * jac[ib, 1, j]
                        g[j] = nx * jx + ny * jy
                closing = max(0.0, nx * velocity[h, 0] + ny * velocity[h, 1])
                clear[t, h, o] = d - radius_h[t, h] - (d_min + reaction_time * closing)
                for j in range(n_nu):
                    grad[t, h, o, j] = g[j]
    n_rows = 0
    for t in range(1, n_t + 1):
        for h in range(n_h):
            for o in range(n_obj):
                if clear[t, h, o] < row_distance:
                    n_rows += 1
    G = np.zeros((n_rows, n_b * n_nu))
    rhs = np.empty(n_rows)
    t_index = np.empty(n_rows, dtype=np.int64)
    r = 0
    for t in range(1, n_t + 1):
        decay = (1.0 - gamma) ** steps[t - 1]
        for h in range(n_h):
            for o in range(n_obj):
                if not clear[t, h, o] < row_distance:
                    continue
                gd = 0.0
                for j in range(n_nu):
                    gd += grad[t, h, o, j] * disp[t - 1, j]
                rhs[r] = clear[t, h, o] - gd - decay * clear[0, h, o]
                for b in range(n_b):
                    c = -dt * counts[t - 1, b]
                    for j in range(n_nu):
                        G[r, b * n_nu + j] = c * grad[t, h, o, j]
                t_index[r] = t - 1
                r += 1
    return G, rhs, t_index
