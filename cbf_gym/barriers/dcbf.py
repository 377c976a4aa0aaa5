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
threatening pair; :class:`BlendedBarrier` mixes the two (eqs. 32, 35).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cbf_gym.barriers.barrier import Barrier, check_finite_array

__all__ = ["DistanceBarrier", "BlendedBarrier"]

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
        d = check_finite_array("distance", distance, (None,))
        m = d.shape[0]
        n = check_finite_array("normal", normal, (m, 3))
        jac = np.asarray(jacobian, dtype=float)
        if jac.ndim != 3 or jac.shape[:2] != (m, 3):
            raise ValueError(f"jacobian must have shape ({m}, 3, n_nu), got {jac.shape}")
        jac = check_finite_array("jacobian", jac, (m, 3, None))
        v_h = check_finite_array("obstacle_velocity", obstacle_velocity, (m, 3))
        if np.any(d < 0):
            raise ValueError("distance must be >= 0")
        norms = np.sqrt(np.einsum("mi,mi->m", n, n))
        touching = (d <= _TOUCH_DISTANCE) & (norms <= 1.0 + _UNIT_TOL)
        if np.any((np.abs(norms - 1.0) > _UNIT_TOL) & ~touching):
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
        self._drift = np.einsum("mi,mi->m", n, v_h)  # n^T V_h, (m,)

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
