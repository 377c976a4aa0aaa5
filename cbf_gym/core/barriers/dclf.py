r"""Goal-distance Lyapunov row of the end effector (paper eqs. 10, 13, 38-40, with the spec's fix).

The paper's :math:`V = \epsilon - d_g` (eq. 39) makes eq. 40 cap progress
towards the target instead of demanding it. The spec uses

.. math::

    V = d_g = \|\wp - \wp_d\|_2 \quad \text{(eq. 38)},

the end-effector distance to the target position (m). With :math:`e =
(\wp - \wp_d)/d_g` (the gradient of :math:`d_g` with respect to :math:`\wp`)
and :math:`J_{pos}` the world-frame linear Jacobian of the end effector,
:math:`d_{g,k+1} \approx d_{g,k} + \Delta t\, e^T J_{pos} \nu`, and the DCLF
condition :math:`V_{k+1} - V_k \le -\alpha V_k + \delta` (eq. 10) becomes

.. math::

    \Delta t\, e^T J_{pos} \nu - \delta \le -\alpha d_g, \qquad \delta \ge 0 .

The QP (:mod:`cbf_gym.core.qp`) adds the slack column :math:`-\delta` itself; the
row is returned as a :class:`LinearConstraint` on :math:`\nu` alone.
"""

from __future__ import annotations

import math

import numpy as np

from cbf_gym.core.barriers.barrier import LinearConstraint, check_finite_array, check_step

__all__ = ["GoalLyapunov"]

_UNIT_TOL = 1e-5


class GoalLyapunov:
    r"""DCLF :math:`V = d_g` on the end-effector position (eqs. 38-40, spec section 3).

    Args:
        distance: :math:`d_g` >= 0, distance of the end effector to its target (m).
        direction: Unit error direction :math:`e = (\wp - \wp_d)/d_g` (from the
            target to the end effector), shape (3,); zero when :math:`d_g = 0`.
        jacobian: World-frame linear Jacobian :math:`J_{pos}` of the end
            effector, shape (3, n_nu) (m/s per unit action).
        alpha: Decay rate :math:`\alpha \in (0, 1]` of eq. 10.
        active: Whether the row applies (the spec applies it when
            :math:`d_g` is below ``ShieldConfig.dclf_radius``); an inactive
            DCLF yields a constraint with no rows.
    """

    def __init__(self, distance: float, direction: np.ndarray, jacobian: np.ndarray, alpha: float,
                 active: bool = True) -> None:
        if not (isinstance(distance, (int, float, np.floating, np.integer)) and math.isfinite(distance)
                and distance >= 0):
            raise ValueError(f"distance={distance!r}: must be a finite number >= 0 (m)")
        if not (isinstance(alpha, (int, float, np.floating, np.integer)) and 0 < alpha <= 1):
            raise ValueError(f"alpha={alpha!r}: must lie in (0, 1]")
        e = check_finite_array("direction", direction, (3,))
        norm = float(np.linalg.norm(e))
        if abs(norm - 1.0) > _UNIT_TOL and norm > 0.0:
            raise ValueError(f"direction must be a unit vector (or zero at the target), norm {norm}")
        self.distance = float(distance)
        self.direction = e
        self.position_jacobian = check_finite_array("jacobian", jacobian, (3, None))
        self.alpha = float(alpha)
        self.active = bool(active)

    @classmethod
    def from_positions(cls, position: np.ndarray, target: np.ndarray, jacobian: np.ndarray, alpha: float,
                       radius: float = math.inf) -> GoalLyapunov:
        r"""Build from the end-effector and target positions (m); active when :math:`d_g <` ``radius``."""
        error = check_finite_array("position", position, (3,)) - check_finite_array("target", target, (3,))
        d_g = float(np.linalg.norm(error))
        direction = error / d_g if d_g > 0.0 else np.zeros(3)
        return cls(d_g, direction, jacobian, alpha, active=d_g < radius)

    def value(self) -> float:
        r""":math:`V = d_g` (m)."""
        return self.distance

    def jacobian(self) -> np.ndarray:
        r""":math:`e^T J_{pos}`, shape (n_nu,): the rate of :math:`d_g` per unit action."""
        return self.direction @ self.position_jacobian

    def constraint(self, dt: float) -> LinearConstraint:
        r"""The row :math:`\Delta t\, e^T J_{pos} \nu - \delta \le -\alpha d_g` (slack column implicit).

        Returns one row when active, none otherwise. ``dt`` is the control period (s).
        """
        dt, _ = check_step(dt, self.alpha, "alpha")
        n_nu = self.position_jacobian.shape[1]
        if not self.active:
            return LinearConstraint(np.zeros((0, n_nu)), np.zeros(0), (), {"kind": "dclf"})
        return LinearConstraint((dt * self.jacobian())[None, :], np.array([-self.alpha * self.distance]),
                                ("dclf",), {"kind": "dclf"})
