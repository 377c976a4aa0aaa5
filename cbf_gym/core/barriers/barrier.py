r"""Linear constraints on the action and the abstract discrete-time barrier (paper eqs. 8, 9, 12).

A barrier is a function :math:`B(\chi)` whose zero super-level set is the
safe set (eq. 8). The discrete-time condition (eq. 9)

.. math::

    B_{k+1} - B_k \ge -\gamma B_k, \qquad \gamma \in (0, 1],

becomes a row that is linear in the action :math:`\nu` once :math:`B_{k+1}`
is replaced by its first-order prediction one control period ahead,

.. math::

    B_{k+1} \approx B_k + \Delta t \, (J_B \nu - b),

where :math:`J_B = \partial \dot B / \partial \nu` (per unit time) and
:math:`b` is the drift: the rate at which :math:`B` decreases when the robot
stands still (a moving obstacle). Substituting gives

.. math::

    -\Delta t \, J_B \nu \le \gamma B_k - \Delta t \, b,

a :class:`LinearConstraint` :math:`G \nu \le h`. Only this last step is
generic, so it lives here; every concrete barrier says what its value, its
Jacobian and its drift are, and the QP (:mod:`cbf_gym.core.qp`) only sees rows.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["LinearConstraint", "Barrier", "check_finite_array", "check_step"]


def check_finite_array(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` (``None`` = any size), finite, else ``ValueError`` naming it."""
    array = np.asarray(value, dtype=float)
    if array.ndim != len(shape) or not all(s is None or s == a for s, a in zip(shape, array.shape)):
        want = "(" + ", ".join("m" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {want}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or inf")
    return array


def check_step(dt: float, rate: float, rate_name: str) -> tuple[float, float]:
    """Validate a control period ``dt > 0`` and a decay rate in :math:`(0, 1]`."""
    if not (isinstance(dt, (int, float, np.floating, np.integer)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r}: must be a positive finite number (s)")
    if not (isinstance(rate, (int, float, np.floating, np.integer)) and 0 < rate <= 1):
        raise ValueError(f"{rate_name}={rate!r}: must lie in (0, 1]")
    return float(dt), float(rate)


@dataclass(frozen=True)
class LinearConstraint:
    r"""Rows :math:`G \nu \le h` on the action :math:`\nu` of one robot.

    Attributes:
        G: Row matrix, shape (m, n_nu); units of ``h`` per unit of ``nu``.
        h: Right-hand side, shape (m,) (metres for distance barriers).
        labels: Optional name of every row (e.g. ``"link2/human0.pelvis-chest"``).
        metadata: Free-form extras for logging (not used by the QP).

    A DCLF constraint (:class:`cbf_gym.core.barriers.GoalLyapunov`) uses the same
    type; the QP reads its rows as :math:`G \nu - \delta \le h`, the slack
    column :math:`-1` being implicit.
    """

    G: np.ndarray
    h: np.ndarray
    labels: tuple[str, ...] | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        G = np.asarray(self.G, dtype=float)
        h = np.asarray(self.h, dtype=float)
        if G.ndim != 2:
            raise ValueError(f"G must have shape (m, n_nu), got {G.shape}")
        if h.shape != (G.shape[0],):
            raise ValueError(f"h must have shape ({G.shape[0]},) to match G {G.shape}, got {h.shape}")
        if not (np.isfinite(G).all() and np.isfinite(h).all()):
            raise ValueError("G and h must be finite (NaN or inf found)")
        if self.labels is not None and len(self.labels) != G.shape[0]:
            raise ValueError(f"labels has {len(self.labels)} entries for {G.shape[0]} rows")
        object.__setattr__(self, "G", G)
        object.__setattr__(self, "h", h)
        if self.labels is not None:
            object.__setattr__(self, "labels", tuple(self.labels))

    @classmethod
    def trusted(cls, G: np.ndarray, h: np.ndarray) -> LinearConstraint:
        """Rows that their builder already made finite float64 arrays of shapes (m, n_nu) and (m,), unchecked.

        For the safety filter's compiled rows (:func:`cbf_gym.kernels.rows.dcbf_rows`),
        which are built from validated arrays every step; anything else should
        use the checking constructor.
        """
        rows = object.__new__(cls)
        object.__setattr__(rows, "G", G)
        object.__setattr__(rows, "h", h)
        object.__setattr__(rows, "labels", None)
        object.__setattr__(rows, "metadata", {})
        return rows

    @property
    def n_rows(self) -> int:
        """Number of rows m."""
        return int(self.G.shape[0])

    @property
    def n_vars(self) -> int:
        """Number of action components n_nu."""
        return int(self.G.shape[1])

    def residual(self, nu: np.ndarray) -> np.ndarray:
        r"""Slack of every row at ``nu``: :math:`h - G \nu` (>= 0 where the row holds), shape (m,)."""
        return self.h - self.G @ np.asarray(nu, dtype=float)

    def violation(self, nu: np.ndarray) -> float:
        r"""Largest violation :math:`\max(0, \max_i (G \nu - h)_i)` at ``nu`` (0 for no rows)."""
        if self.n_rows == 0:
            return 0.0
        return max(0.0, float(-self.residual(nu).min()))

    @staticmethod
    def stack(constraints: Iterable[LinearConstraint | None], n_vars: int | None = None) -> LinearConstraint:
        """All rows of ``constraints`` (``None`` entries skipped) in one constraint.

        ``n_vars`` fixes the column count when every entry is empty or ``None``.
        Labels are kept only if every part has them.
        """
        parts = [c for c in constraints if c is not None]
        if not parts:
            if n_vars is None:
                raise ValueError("n_vars is needed to stack no constraints")
            return LinearConstraint(np.zeros((0, n_vars)), np.zeros(0))
        widths = {c.n_vars for c in parts}
        if len(widths) != 1 or (n_vars is not None and widths != {n_vars}):
            raise ValueError(f"constraints have different column counts: {sorted(widths)}")
        labels: tuple[str, ...] | None = None
        if all(c.labels is not None for c in parts):
            labels = tuple(label for c in parts for label in c.labels)  # type: ignore[union-attr]
        return LinearConstraint(np.concatenate([c.G for c in parts], axis=0),
                                np.concatenate([c.h for c in parts]), labels)


class Barrier(abc.ABC):
    r"""A discrete-time control barrier function with m rows (eqs. 8, 9, 12).

    Every implementation computes, at the current state :math:`\chi_k`:

    - :meth:`value`: :math:`B_k`, shape (m,), in the barrier's unit (metres
      for distances); the safe set is :math:`B \ge 0`;
    - :meth:`jacobian`: :math:`J_B`, the rate of change of :math:`B` per
      unit action, shape (m, n_nu) (n_nu = 11: 4 wheel speeds then 7 arm
      joint speeds), so that :math:`\dot B = J_B \nu - b`;
    - :meth:`drift`: :math:`b`, shape (m,), the rate at which :math:`B`
      decreases at :math:`\nu = 0` (obstacle motion); zero by default.

    :meth:`constraint` then linearises eq. 9 one period :math:`\Delta t` ahead,

    .. math::

        B_k + \Delta t (J_B \nu - b) - B_k \ge -\gamma B_k
        \iff -\Delta t J_B \nu \le \gamma B_k - \Delta t\, b,

    and returns :math:`G = -\Delta t J_B`, :math:`h = \gamma B_k - \Delta t\, b`.
    """

    @abc.abstractmethod
    def value(self) -> np.ndarray:
        """Barrier value :math:`B_k`, shape (m,)."""

    @abc.abstractmethod
    def jacobian(self) -> np.ndarray:
        r"""Rate of :math:`B` per unit action, :math:`\partial \dot B / \partial \nu`, shape (m, n_nu)."""

    def drift(self) -> np.ndarray:
        r"""Decrease rate of :math:`B` at :math:`\nu = 0`, shape (m,) (default: zero, static obstacles)."""
        return np.zeros_like(self.value())

    @property
    def labels(self) -> Sequence[str] | None:
        """Optional row names passed on to the :class:`LinearConstraint`."""
        return None

    def constraint(self, dt: float, gamma: float) -> LinearConstraint:
        r"""The linearised discrete-time rows :math:`G \nu \le h` (eq. 12) for period ``dt`` (s).

        Args:
            dt: Control period :math:`\Delta t` > 0 (s).
            gamma: Decay rate :math:`\gamma \in (0, 1]` of eq. 9.
        """
        dt, gamma = check_step(dt, gamma, "gamma")
        labels = self.labels
        return LinearConstraint(-dt * self.jacobian(), gamma * self.value() - dt * self.drift(),
                                None if labels is None else tuple(labels))
