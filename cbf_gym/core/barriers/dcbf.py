r"""Distance barriers between robot points and moving obstacle points (paper eqs. 32-37).

For a pair with closest points :math:`P` (robot) and :math:`Q` (obstacle),
distance :math:`d = \|P - Q\|` and unit normal :math:`n = (P - Q)/d` (from
the obstacle to the robot), the distance one control period ahead is, to
first order,

.. math::

    d_{k+1} \approx d_k + \Delta t \, n^T (J_P \nu - V_h),

with :math:`J_P` the linear Jacobian of :math:`P` (m/s per unit action) and
:math:`V_h` the obstacle point's velocity (m/s). With :math:`B = d - D_{min}`
the discrete-time condition :math:`d_{k+1} - d_k \ge -\gamma (d_k - D_{min})`
(eqs. 36, 37) becomes the row

.. math::

    -\Delta t \, n^T J_P \nu \le \gamma (d_k - D_{min}) - \Delta t \, n^T V_h .

Eq. 36 applies it to the closest pair of a robot object, eq. 37 to its most
threatening pair; :class:`BlendedBarrier` mixes the two (eqs. 32, 35);
:class:`TightenedBarrier` gives every row its own margin and decay rate (the
threat-aware tightening of :func:`cbf_gym.shield.selection.row_tightening`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cbf_gym.core.barriers.barrier import Barrier, LinearConstraint, check_finite_array, check_step
from cbf_gym.core.geometry import _dot

__all__ = ["DistanceBarrier", "TightenedBarrier", "BlendedBarrier"]

_UNIT_TOL = 1e-5  # |  ||n|| - 1 | allowed for a "unit" normal (float32 inputs stay within it)
_TOUCH_DISTANCE = 1e-9  # m: below this the direction P - Q is undefined and any ||n|| <= 1 is accepted


class DistanceBarrier(Barrier):
    r"""One row per (robot point, obstacle point) pair: :math:`B = d - D_{min}` (eqs. 36, 37).

    .. math::

        B = d - D_{min}, \qquad J_B = n^T J_P, \qquad b = n^T V_h .

    Args:
        distance: Pair distances :math:`d_k` >= 0, shape (m,) (m).
        normal: Unit normals :math:`n = (P - Q)/d` from obstacle to robot,
            shape (m, 3). For a touching pair (:math:`d \le 10^{-9}` m, no
            direction) a shorter or zero normal is accepted; with a zero
            normal the row can only be met by relaxation.
        jacobian: Linear Jacobians :math:`J_P` of the robot points with respect
            to the action, shape (m, 3, n_nu) (m/s per unit action).
        obstacle_velocity: Velocities :math:`V_h` of the obstacle points,
            shape (m, 3) (m/s).
        d_min: Safe distance :math:`D_{min}` >= 0 (m).
        labels: Optional name of every row.
    """

    def __init__(self, distance: np.ndarray, normal: np.ndarray, jacobian: np.ndarray,
                 obstacle_velocity: np.ndarray, d_min: float, labels: Sequence[str] | None = None) -> None:
        if not (isinstance(d_min, (int, float, np.floating, np.integer)) and math.isfinite(d_min) and d_min >= 0):
            raise ValueError(f"d_min={d_min!r}: must be a finite number >= 0 (m)")
        d = np.asarray(distance, dtype=float)
        if d.ndim != 1:
            raise ValueError(f"distance must have shape (m,), got {d.shape}")
        m = d.shape[0]
        n = np.asarray(normal, dtype=float)
        if n.shape != (m, 3):
            raise ValueError(f"normal must have shape ({m}, 3), got {n.shape}")
        jac = np.asarray(jacobian, dtype=float)
        if jac.ndim != 3 or jac.shape[:2] != (m, 3):
            raise ValueError(f"jacobian must have shape ({m}, 3, n_nu), got {jac.shape}")
        v_h = np.asarray(obstacle_velocity, dtype=float)
        if v_h.shape != (m, 3):
            raise ValueError(f"obstacle_velocity must have shape ({m}, 3), got {v_h.shape}")
        for name, array in (("distance", d), ("normal", n), ("jacobian", jac), ("obstacle_velocity", v_h)):
            if not np.isfinite(array).all():
                raise ValueError(f"{name} contains NaN or inf")
        if (d < 0).any():
            raise ValueError("distance must be >= 0")
        norms = np.sqrt(np.einsum("mi,mi->m", n, n))
        touching = (d <= _TOUCH_DISTANCE) & (norms <= 1.0 + _UNIT_TOL)
        if ((np.abs(norms - 1.0) > _UNIT_TOL) & ~touching).any():
            raise ValueError("normal rows must be unit vectors (shorter only for a touching pair, d <= 1e-9 m)")
        if labels is not None and len(labels) != m:
            raise ValueError(f"labels has {len(labels)} entries for {m} rows")
        self.distance = d
        self.normal = n
        self.point_jacobian = jac
        self.obstacle_velocity = v_h
        self.d_min = float(d_min)
        self._labels = None if labels is None else tuple(labels)
        self._jacobian = np.einsum("mi,mij->mj", n, jac)  # n^T J_P, (m, n_nu)
        self._drift = _dot(n, v_h)  # n^T V_h, (m,) (vecdot: unlike einsum, a row's bits do not depend on m)

    @property
    def n_rows(self) -> int:
        """Number of pairs m."""
        return int(self.distance.shape[0])

    @property
    def labels(self) -> tuple[str, ...] | None:
        return self._labels

    def value(self) -> np.ndarray:
        r""":math:`B = d - D_{min}`, shape (m,) (m)."""
        return self.distance - self.d_min

    def jacobian(self) -> np.ndarray:
        r""":math:`n^T J_P`, shape (m, n_nu): the rate of :math:`d` per unit action."""
        return self._jacobian

    def drift(self) -> np.ndarray:
        r""":math:`n^T V_h`, shape (m,) (m/s): the rate at which the obstacle closes the distance."""
        return self._drift


class TightenedBarrier(DistanceBarrier):
    r"""Distance rows with a margin :math:`m_r \ge 0` and a decay factor :math:`s_r \in (0, 1]` per row.

    .. math::

        B_r = d_r - D_{min} - m_r, \qquad
        -\Delta t \, n_r^T J_{P,r} \nu \le \gamma s_r B_r - \Delta t \, n_r^T V_{h,r},

    i.e. eq. 9 with the decay rate :math:`\gamma s_r` and the safe distance
    :math:`D_{min} + m_r` for row :math:`r`. A smaller :math:`s_r` makes the
    robot give way earlier (the distance may shrink by at most
    :math:`\gamma s_r B_r` per period); a margin keeps the row that much
    farther out. :math:`m_r = 0, s_r = 1` is :class:`DistanceBarrier`.

    Args:
        distance, normal, jacobian, obstacle_velocity, d_min, labels: as
            :class:`DistanceBarrier`.
        margin: :math:`m_r` >= 0 per row, shape (m,) (m).
        decay_scale: :math:`s_r \in (0, 1]` per row, shape (m,).
    """

    def __init__(self, distance: np.ndarray, normal: np.ndarray, jacobian: np.ndarray,
                 obstacle_velocity: np.ndarray, d_min: float, margin: np.ndarray, decay_scale: np.ndarray,
                 labels: Sequence[str] | None = None) -> None:
        super().__init__(distance, normal, jacobian, obstacle_velocity, d_min, labels)
        self.margin = check_finite_array("margin", margin, (self.n_rows,))
        self.decay_scale = check_finite_array("decay_scale", decay_scale, (self.n_rows,))
        if np.any(self.margin < 0):
            raise ValueError("margin must be >= 0 (m)")
        if np.any((self.decay_scale <= 0) | (self.decay_scale > 1)):
            raise ValueError("decay_scale must lie in (0, 1]")

    def value(self) -> np.ndarray:
        r""":math:`B = d - D_{min} - m`, shape (m,) (m)."""
        return self.distance - self.d_min - self.margin

    def constraint(self, dt: float, gamma: float) -> LinearConstraint:
        r"""The rows :math:`-\Delta t J_B \nu \le \gamma s B - \Delta t b` (eq. 12 with per-row decay)."""
        dt, gamma = check_step(dt, gamma, "gamma")
        return LinearConstraint(-dt * self.jacobian(), gamma * self.decay_scale * self.value() - dt * self.drift(),
                                self.labels)


class BlendedBarrier(Barrier):
    r"""One row per robot object mixing its closest-pair and threatened-pair rows (eqs. 32, 35).

    .. math::

        \lambda_D = \frac{1}{\bar k + 1}, \qquad
        B = \lambda_D B_D + (1 - \lambda_D) B_V,

    and likewise for the Jacobian and the drift. Since the linearised row
    (:meth:`Barrier.constraint`) is linear in :math:`(B, J_B, b)`, its
    :math:`G` and :math:`h` are exactly :math:`\lambda_D` times the closest
    row plus :math:`1 - \lambda_D` times the threat row. With no threat
    (:math:`\bar k = 0`) the row is eq. 36; as :math:`\bar k \to \infty` it
    tends to eq. 37.

    Args:
        closest: Barrier of the closest pair of each object (eq. 36), m rows.
        threat: Barrier of the most threatening pair of each object (eq. 37), m rows.
        k_bar: Largest threat index :math:`\bar k` >= 0 per object, shape (m,).
    """

    def __init__(self, closest: Barrier, threat: Barrier, k_bar: np.ndarray) -> None:
        b_d, b_v = closest.value(), threat.value()
        if b_d.shape != b_v.shape:
            raise ValueError(f"closest and threat need the same rows, got {b_d.shape} and {b_v.shape}")
        k = check_finite_array("k_bar", k_bar, b_d.shape)
        if np.any(k < 0):
            raise ValueError("k_bar must be >= 0")
        j_d, j_v = closest.jacobian(), threat.jacobian()
        if j_d.shape != j_v.shape:
            raise ValueError(f"closest and threat Jacobians differ in shape: {j_d.shape} vs {j_v.shape}")
        self.closest = closest
        self.threat = threat
        self.k_bar = k
        self.lambda_d = 1.0 / (k + 1.0)
        lam = self.lambda_d
        self._value = lam * b_d + (1.0 - lam) * b_v
        self._jacobian = lam[:, None] * j_d + (1.0 - lam)[:, None] * j_v
        self._drift = lam * closest.drift() + (1.0 - lam) * threat.drift()

    @property
    def labels(self) -> Sequence[str] | None:
        return self.closest.labels

    def value(self) -> np.ndarray:
        r""":math:`\lambda_D B_D + (1 - \lambda_D) B_V`, shape (m,) (m)."""
        return self._value

    def jacobian(self) -> np.ndarray:
        r""":math:`\lambda_D J_D + (1 - \lambda_D) J_V`, shape (m, n_nu)."""
        return self._jacobian

    def drift(self) -> np.ndarray:
        r""":math:`\lambda_D b_D + (1 - \lambda_D) b_V`, shape (m,) (m/s)."""
        return self._drift
