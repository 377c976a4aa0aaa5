r"""The compiled segment distance (eqs. 14-24, numba): the one closed form every kernel calls.

:func:`segment_closest` is :func:`cbf_gym.core.geometry.segment_distance` for one
pair, with the reference's floating-point operations in the reference's
order: with :math:`u = B - A`, :math:`v = D - C`, :math:`r = A - C`,
:math:`\alpha = u \cdot u`, :math:`\beta = u \cdot v`, :math:`\gamma = u \cdot r`,
:math:`\epsilon = v \cdot v`, :math:`\phi = v \cdot r`,

.. math::

    s_0 = \mathrm{clip}\Big(\frac{\beta\phi - \gamma\epsilon}
          {\max(\alpha\epsilon - \beta^2,\ \text{PARALLEL\_SIN\_SQ}\,\alpha\epsilon + \text{tiny})}\Big), \quad
    t = \mathrm{clip}\Big(\frac{\beta s_0 + \phi}{\epsilon}\Big), \quad
    s = \mathrm{clip}\Big(\frac{\beta t - \gamma}{\alpha}\Big)

(Ericson, *Real-Time Collision Detection*, 5.1.9), a zero-length segment
(squared length at most :data:`ZERO_LENGTH_SQ`) getting parameter 0. Where
numpy's 3-vector ``vecdot`` fuses multiply-adds (OpenBLAS's ``ddot`` here),
:func:`_dot3` does the same, and the kernel agrees with the reference bit for
bit; elsewhere to rounding. ``tests/kernels/test_segment_kernel.py`` checks it against
exact rational arithmetic, ``scipy.optimize`` and a brute-force grid.

Its callers are :func:`cbf_gym.kernels.rows.pair_geometry` (the shield),
:func:`cbf_gym.kernels.robot.object_distances` (the env's measurement) and
:func:`envs.shape_bounds.link_pair_bounds` (the ground-truth gate); numba
inlines it into each. Their disk caches are keyed on this file's source too
(:mod:`cbf_gym.kernels.cache`), so an edit here recompiles them.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["ZERO_LENGTH_SQ", "PARALLEL_SIN_SQ", "bounding_ball", "segment_closest", "segment_distance",
           "segment_distances"]

# The constants of cbf_gym.core.geometry (checked equal in tests/kernels/test_segment_kernel.py); numba freezes
# globals into its cache, so they are repeated here rather than read from the numpy module.
ZERO_LENGTH_SQ = 1e-30  # cbf_gym.core.geometry.ZERO_LENGTH_SQ
PARALLEL_SIN_SQ = 1e-13  # cbf_gym.core.geometry.PARALLEL_SIN_SQ
_TINY = float(np.finfo(np.float64).tiny)


@intrinsic
def _fma(typingctx, x, y, z):
    """:math:`x y + z` with a single rounding (``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        double = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [double], ir.FunctionType(double, [double] * 3))
        return builder.call(fn, args)

    return sig, codegen


@njit(inline="always")
def _dot3(x0, x1, x2, y0, y1, y2):
    """numpy's ``vecdot`` of two 3-vectors, as its BLAS ``ddot`` computes it here (fused, left to right)."""
    return _fma(x2, y2, _fma(x1, y1, x0 * y0))


@njit(inline="always")
def _clip01(x):
    """``np.minimum(np.maximum(x, 0.0), 1.0)``, NaN passing through as in numpy."""
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@njit(inline="always")
def bounding_ball(kp):
    """Centroid ``(x, y, z)`` of points ``kp`` (K, 3) and the largest distance ``r`` of a point from it (m): every
    convex combination of the points (a segment between two keypoints) lies in this ball."""
    cx = cy = cz = 0.0
    for k in range(kp.shape[0]):
        cx += kp[k, 0]
        cy += kp[k, 1]
        cz += kp[k, 2]
    cx, cy, cz = cx / kp.shape[0], cy / kp.shape[0], cz / kp.shape[0]
    r = 0.0
    for k in range(kp.shape[0]):
        dx, dy, dz = kp[k, 0] - cx, kp[k, 1] - cy, kp[k, 2] - cz
        r = max(r, math.sqrt(dx * dx + dy * dy + dz * dz))
    return cx, cy, cz, r


@njit(inline="always")
def segment_closest(ax, ay, az, ux, uy, uz, alpha, cx, cy, cz, vx, vy, vz, eps):
    r"""``(s, t, distance)`` of segments :math:`A + s u` and :math:`C + t v` (eqs. 14-24).

    Takes the directions :math:`u = B - A`, :math:`v = D - C` and their squared
    lengths :math:`\alpha = u \cdot u`, :math:`\epsilon = v \cdot v`
    (:func:`_dot3`), so a caller looping over many pairs forms each once.
    The closest points are :math:`P = s u + A`, :math:`Q = t v + C` (m);
    ``distance`` is :math:`\|P - Q\|`. A NaN input gives a NaN distance.
    """
    rx, ry, rz = ax - cx, ay - cy, az - cz
    beta = _dot3(ux, uy, uz, vx, vy, vz)
    gamma = _dot3(ux, uy, uz, rx, ry, rz)
    phi = _dot3(vx, vy, vz, rx, ry, rz)
    alpha_div = alpha if alpha > ZERO_LENGTH_SQ else np.inf  # dividing by inf: parameter 0 for a point
    eps_div = eps if eps > ZERO_LENGTH_SQ else np.inf
    alpha_eps = alpha * eps
    denom = alpha_eps - beta * beta
    floor = PARALLEL_SIN_SQ * alpha_eps + _TINY
    if not denom > floor and not math.isnan(denom):  # np.maximum, NaN passing through
        denom = floor
    s = _clip01((beta * phi - gamma * eps) / denom)  # lines' stationary point, clamped
    t = _clip01((beta * s + phi) / eps_div)  # best t for it
    s = _clip01((beta * t - gamma) / alpha_div)  # re-projection onto the first segment
    dx = (s * ux + ax) - (t * vx + cx)
    dy = (s * uy + ay) - (t * vy + cy)
    dz = (s * uz + az) - (t * vz + cz)
    return s, t, math.sqrt(_dot3(dx, dy, dz, dx, dy, dz))


@njit(inline="always")
def segment_distance(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """``(s, t, distance)`` of segments A-B and C-D given by their endpoints (:func:`segment_closest`)."""
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = dx - cx, dy - cy, dz - cz
    return segment_closest(ax, ay, az, ux, uy, uz, _dot3(ux, uy, uz, ux, uy, uz),
                           cx, cy, cz, vx, vy, vz, _dot3(vx, vy, vz, vx, vy, vz))


@njit(cache=True)
def segment_distances(a, b, c, d):
    """``(distance, s, t)`` of the pairs ``a[i] -> b[i]``, ``c[i] -> d[i]``, each (N, 3) (m); for tests and benchmarks.

    Compiled at its first call (no kernel of the step path calls it).
    """
    n = a.shape[0]
    distance, s_out, t_out = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        s_out[i], t_out[i], distance[i] = segment_distance(a[i, 0], a[i, 1], a[i, 2], b[i, 0], b[i, 1], b[i, 2],
                                                           c[i, 0], c[i, 1], c[i, 2], d[i, 0], d[i, 1], d[i, 2])
    return distance, s_out, t_out
