r"""Compiled rotation logarithm (numba): :func:`cbf_gym.core.se3.matrix_to_rotvec` inside other kernels.

:func:`matrix_to_rotvec` is the scalar path of the reference
(``cbf_gym.core.se3._matrix_to_rotvec_one``), operation for operation: the
unit quaternion from the largest of :math:`4w^2, 4x^2, 4y^2, 4z^2`, its sign
chosen for :math:`w \ge 0` (an angle in :math:`[0, \pi]`), then
:math:`\theta / |v| \cdot v` with :math:`\theta = 2\,\mathrm{atan2}(|v|, w)`,
or its series :math:`(2 / w)(1 - |v|^2 / (3 w^2))` below half of
:data:`SMALL_ANGLE`. It is compiled inline into its callers (no disk cache of
its own: a caller's cache is keyed on this file, :mod:`cbf_gym.kernels.cache`);
``tests/kernels/test_se3_kernel.py`` checks it against the reference near the
identity, near a half turn and at random.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["matrix_to_rotvec", "SMALL_ANGLE"]

SMALL_ANGLE = 1e-4  #: cbf_gym.core.se3.SMALL_ANGLE (numba freezes globals; the test checks they agree)


@njit(inline="always")
def matrix_to_rotvec(m):
    """Rotation vector (x, y, z) (rad) of the rotation matrix ``m`` (3, 3), as three floats."""
    r00, r01, r02 = m[0, 0], m[0, 1], m[0, 2]
    r10, r11, r12 = m[1, 0], m[1, 1], m[1, 2]
    r20, r21, r22 = m[2, 0], m[2, 1], m[2, 2]
    c0, c1, c2, c3 = 1.0 + r00 + r11 + r22, 1.0 + r00 - r11 - r22, 1.0 - r00 + r11 - r22, 1.0 - r00 - r11 + r22
    best, top = 0, c0  # the first largest, as np.argmax
    if c1 > top:
        best, top = 1, c1
    if c2 > top:
        best, top = 2, c2
    if c3 > top:
        best, top = 3, c3
    s = 2.0 * math.sqrt(max(top, 1e-300))
    d21, d02, d10 = r21 - r12, r02 - r20, r10 - r01
    s01, s02, s12 = r01 + r10, r02 + r20, r12 + r21
    ss = s * s / 4.0
    if best == 0:
        w, x, y, z = ss, d21, d02, d10
    elif best == 1:
        w, x, y, z = d21, ss, s01, s02
    elif best == 2:
        w, x, y, z = d02, s01, ss, s12
    else:
        w, x, y, z = d10, s02, s12, ss
    w, x, y, z = w / s, x / s, y / s, z / s
    if w < 0.0:  # w >= 0: angle in [0, pi]
        w, x, y, z = -w, -x, -y, -z
    norm_v = math.sqrt(x * x + y * y + z * z)
    if norm_v < 0.5 * SMALL_ANGLE:
        scale = 2.0 / w * (1.0 - norm_v * norm_v / (3.0 * w * w))
    else:
        scale = 2.0 * math.atan2(norm_v, w) / norm_v
    return scale * x, scale * y, scale * z
