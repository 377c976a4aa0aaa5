r"""Rigid-body transforms: SO(3)/SE(3) exponential and logarithm maps.

Conventions (``docs/design.md``): a twist is :math:`\xi = (v, \omega)`,
linear part first; a pose is a 4x4 homogeneous matrix
:math:`T = \begin{bmatrix} R & p \\ 0 & 1 \end{bmatrix}`. The nominal
controller's error (eq. 5) is :math:`\log(a^{-1} a_d)^\vee` computed by
:func:`se3_log`.

Every function accepts a leading batch shape (``(..., 3)``, ``(..., 4, 4)``)
and is exact to machine precision near the identity and near a half turn
(small-angle series below :data:`SMALL_ANGLE`, quaternion extraction of the
axis near :math:`\pi`). Units: metres and radians.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "SMALL_ANGLE",
    "hat",
    "vee",
    "se3_hat",
    "se3_vee",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "se3_exp",
    "se3_log",
    "se3_inverse",
    "pose_from_rotvec_position",
    "adjoint",
]

#: Below this rotation angle (rad) the closed forms switch to Taylor series.
SMALL_ANGLE = 1e-4

# hat(w).reshape(9) = w @ _HAT_BASIS: (hat w)_{ij} = -eps_{ijk} w_k.
_HAT_BASIS = np.zeros((3, 9))
for _i, _j, _k, _sign in ((1, 2, 0, -1), (2, 1, 0, 1), (0, 2, 1, 1), (2, 0, 1, -1), (0, 1, 2, -1), (1, 0, 2, 1)):
    _HAT_BASIS[_k, 3 * _i + _j] = _sign


def _as_array(name: str, value: object, tail: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float array whose trailing shape is ``tail``, else ``ValueError``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim < len(tail) or arr.shape[arr.ndim - len(tail):] != tail:
        raise ValueError(f"{name} must have trailing shape {tail}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def hat(w: np.ndarray) -> np.ndarray:
    r"""Skew matrix of a 3-vector, :math:`\hat w x = w \times x`.

    Args:
        w: Vector(s), shape (..., 3).

    Returns:
        Skew-symmetric matrices, shape (..., 3, 3).
    """
    w = _as_array("w", w, (3,))
    return (w @ _HAT_BASIS).reshape(w.shape[:-1] + (3, 3))


def vee(W: np.ndarray) -> np.ndarray:
    r"""Inverse of :func:`hat`: the axial vector of (the skew part of) ``W``.

    .. math:: W^\vee = \tfrac12 (W_{21} - W_{12}, W_{02} - W_{20}, W_{10} - W_{01})

    Args:
        W: Matrices, shape (..., 3, 3).

    Returns:
        Vectors, shape (..., 3).
    """
    W = _as_array("W", W, (3, 3))
    return 0.5 * np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0],
                           W[..., 1, 0] - W[..., 0, 1]], axis=-1)


def se3_hat(xi: np.ndarray) -> np.ndarray:
    r"""The 4x4 matrix of a twist :math:`\xi = (v, \omega)`: :math:`[\hat\omega, v; 0, 0]`.

    Args:
        xi: Twist(s), shape (..., 6).

    Returns:
        se(3) matrices, shape (..., 4, 4).
    """
    xi = _as_array("xi", xi, (6,))
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = hat(xi[..., 3:])
    out[..., :3, 3] = xi[..., :3]
    return out


def se3_vee(X: np.ndarray) -> np.ndarray:
    """Inverse of :func:`se3_hat`: (v, omega) of an se(3) matrix, shape (..., 4, 4) -> (..., 6)."""
    X = _as_array("X", X, (4, 4))
    return np.concatenate([X[..., :3, 3], vee(X[..., :3, :3])], axis=-1)


def _exp_coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r""":math:`a = \sin\theta/\theta`, :math:`b = (1-\cos\theta)/\theta^2`, :math:`c = (\theta-\sin\theta)/\theta^3`."""
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, 2.0 * (np.sin(0.5 * t) / t) ** 2)  # 1 - cos = 2 sin^2(t/2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / (t * t * t))
    return a, b, c


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    r"""Rodrigues' formula, the SO(3) exponential.

    .. math:: R = I + \frac{\sin\theta}{\theta} \hat r + \frac{1-\cos\theta}{\theta^2} \hat r^2,
              \quad \theta = \|r\|

    Args:
        rotvec: Rotation vector(s) :math:`r = \theta n` (rad), shape (..., 3).

    Returns:
        Rotation matrices, shape (..., 3, 3).
    """
    r = _as_array("rotvec", rotvec, (3,))
    a, b, _ = _exp_coefficients(np.linalg.norm(r, axis=-1))
    K = hat(r)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    r"""The SO(3) logarithm: rotation vector with angle in :math:`[0, \pi]`.

    Goes through the unit quaternion by Shepperd's method (largest of the four
    squared components first), so the axis is accurate at any angle,
    including a half turn; then :math:`r = 2\,\mathrm{atan2}(\|v\|, w)\, v/\|v\|`
    with :math:`w \ge 0`.

    Args:
        R: Rotation matrices, shape (..., 3, 3) (orthonormality is assumed, not checked).

    Returns:
        Rotation vectors (rad), shape (..., 3).
    """
    R = _as_array("R", R, (3, 3))
    if R.ndim == 2:
        return _matrix_to_rotvec_one(R)
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Four times the squares of (w, x, y, z); pick the largest to divide by.
    cand = np.stack([1.0 + r00 + r11 + r22, 1.0 + r00 - r11 - r22, 1.0 - r00 + r11 - r22,
                     1.0 - r00 - r11 + r22], axis=-1)
    best = np.argmax(cand, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(cand, best[..., None], axis=-1)[..., 0], 1e-300))
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s01, s02, s12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    quats = np.stack([
        np.stack([s * s / 4.0, d21, d02, d10], axis=-1),
        np.stack([d21, s * s / 4.0, s01, s02], axis=-1),
        np.stack([d02, s01, s * s / 4.0, s12], axis=-1),
        np.stack([d10, s02, s12, s * s / 4.0], axis=-1),
    ], axis=-2)  # (..., 4 choices, 4 components), each row = s * (w, x, y, z)
    quat = np.take_along_axis(quats, best[..., None, None], axis=-2)[..., 0, :] / s[..., None]
    quat = np.where(quat[..., :1] < 0.0, -quat, quat)  # w >= 0: angle in [0, pi]
    w, xyz = quat[..., 0], quat[..., 1:]
    norm_v = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(norm_v, w)
    # angle / |v| = 2 atan(|v| / w) / |v| -> (2 / w) (1 - |v|^2 / (3 w^2)) near the identity (w ~ 1).
    small = norm_v < 0.5 * SMALL_ANGLE
    w_s = np.where(small, w, 1.0)  # w ~ 1 wherever the series is used
    scale = np.where(small, 2.0 / w_s * (1.0 - norm_v ** 2 / (3.0 * w_s * w_s)),
                     angle / np.where(small, 1.0, norm_v))
    return scale[..., None] * xyz


def _matrix_to_rotvec_one(R: np.ndarray) -> np.ndarray:
    """:func:`matrix_to_rotvec` of one matrix in scalar arithmetic: the same operations, so the same bits,
    without the cost of numpy calls on 0-d arrays (the env and the nominal controller call it every step;
    timing: ``docs/benchmarks.md``, "Figures moved from docstrings")."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    cand = (1.0 + r00 + r11 + r22, 1.0 + r00 - r11 - r22, 1.0 - r00 + r11 - r22, 1.0 - r00 - r11 + r22)
    best = max(range(4), key=cand.__getitem__)  # the first largest, as np.argmax
    s = 2.0 * math.sqrt(max(cand[best], 1e-300))
    d21, d02, d10 = r21 - r12, r02 - r20, r10 - r01
    s01, s02, s12 = r01 + r10, r02 + r20, r12 + r21
    ss = s * s / 4.0
    row = ((ss, d21, d02, d10), (d21, ss, s01, s02), (d02, s01, ss, s12), (d10, s02, s12, ss))[best]
    w, x, y, z = (c / s for c in row)
    if w < 0.0:  # w >= 0: angle in [0, pi]
        w, x, y, z = -w, -x, -y, -z
    norm_v = math.sqrt(x * x + y * y + z * z)
    if norm_v < 0.5 * SMALL_ANGLE:
        scale = 2.0 / w * (1.0 - norm_v * norm_v / (3.0 * w * w))
    else:
        scale = 2.0 * float(np.arctan2(norm_v, w)) / norm_v  # numpy's arctan2, as in the batched path
    return np.array([scale * x, scale * y, scale * z])


def se3_exp(xi: np.ndarray) -> np.ndarray:
    r"""The SE(3) exponential of a twist :math:`\xi = (v, \omega)`.

    .. math:: \exp(\hat\xi) = \begin{bmatrix} R(\omega) & V v \\ 0 & 1 \end{bmatrix}, \quad
              V = I + \frac{1-\cos\theta}{\theta^2}\hat\omega + \frac{\theta-\sin\theta}{\theta^3}\hat\omega^2

    Args:
        xi: Twist(s) (m, rad), shape (..., 6).

    Returns:
        Poses, shape (..., 4, 4).
    """
    xi = _as_array("xi", xi, (6,))
    v, w = xi[..., :3], xi[..., 3:]
    a, b, c = _exp_coefficients(np.linalg.norm(w, axis=-1))
    K = hat(w)
    K2 = K @ K
    eye = np.eye(3)
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = eye + a[..., None, None] * K + b[..., None, None] * K2
    V = eye + b[..., None, None] * K + c[..., None, None] * K2
    out[..., :3, 3] = (V @ v[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def se3_log(T: np.ndarray) -> np.ndarray:
    r"""The SE(3) logarithm, :math:`\log(T)^\vee = (v, \omega)`, inverse of :func:`se3_exp`.

    .. math:: \omega = \log(R)^\vee, \quad v = V^{-1} p, \quad
              V^{-1} = I - \tfrac12 \hat\omega
              + \frac{1}{\theta^2}\Bigl(1 - \frac{\theta \sin\theta}{2 (1 - \cos\theta)}\Bigr) \hat\omega^2

    The last coefficient equals :math:`(1 - x\cot x)/\theta^2` with
    :math:`x = \theta/2` (no cancellation in :math:`1 - \cos\theta`); it tends to
    1/12 at :math:`\theta = 0` (series used there) and to :math:`1/\pi^2` at
    :math:`\theta = \pi`.

    Args:
        T: Poses, shape (..., 4, 4).

    Returns:
        Twists (m, rad), shape (..., 6).
    """
    T = _as_array("T", T, (4, 4))
    w = matrix_to_rotvec(T[..., :3, :3])
    theta = np.linalg.norm(w, axis=-1)
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    coef = np.where(small, 1.0 / 12.0 + theta ** 2 / 720.0,
                    (1.0 - 0.5 * t / np.tan(0.5 * t)) / (t * t))
    K = hat(w)
    V_inv = np.eye(3) - 0.5 * K + coef[..., None, None] * (K @ K)
    v = (V_inv @ T[..., :3, 3, None])[..., 0]
    return np.concatenate([v, w], axis=-1)


def se3_inverse(T: np.ndarray) -> np.ndarray:
    """:math:`T^{-1} = [R^T, -R^T p; 0, 1]`, shape (..., 4, 4)."""
    T = _as_array("T", T, (4, 4))
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def pose_from_rotvec_position(rotvec: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Pose :math:`[R(r), p; 0, 1]` from a rotation vector (rad) and a position (m).

    Args:
        rotvec: Rotation vector(s), shape (..., 3).
        position: Position(s), shape (..., 3), broadcast against ``rotvec``.

    Returns:
        Poses, shape (..., 4, 4).
    """
    R = rotvec_to_matrix(rotvec)
    p = _as_array("position", position, (3,))
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def adjoint(T: np.ndarray) -> np.ndarray:
    r"""Adjoint of a pose for twists ordered (v, omega): :math:`\xi_a = \mathrm{Ad}_{T_{ab}} \xi_b`.

    .. math:: \mathrm{Ad}_T = \begin{bmatrix} R & \hat p R \\ 0 & R \end{bmatrix}

    Args:
        T: Poses, shape (..., 4, 4).

    Returns:
        Adjoint matrices, shape (..., 6, 6).
    """
    T = _as_array("T", T, (4, 4))
    R, p = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., :3, 3:] = hat(p) @ R
    return out
