r"""Box bounds on the action of one robot for one control step (paper Sec. 5.1, spec section 3).

The action is :math:`\nu = (u, w)`: 4 wheel speeds (rad/s) then 7 arm joint
speeds (rad/s). Its bounds are the intersection of

- the wheel speed limits :math:`|u_i| \le \bar u`,
- the arm speed limits :math:`|w_j| \le \bar w_j`,
- the arm position limits one step ahead, :math:`|q_j + \Delta t\, w_j| \le \bar q_j`:

.. math::

    \max\Big(-\bar w_j, \frac{-\bar q_j - q_j}{\Delta t}\Big) \le w_j
    \le \min\Big(\bar w_j, \frac{\bar q_j - q_j}{\Delta t}\Big).

Within the position limits this interval contains 0. A joint already past a
limit (numerical drift) may only move back inside or stay: the bound on the
outward side is set to 0 rather than demanding an inward speed, so the
bounds always contain :math:`\nu = 0` (the safe stop, and a feasible point
of the relaxed QP).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from cbf_gym.config import RobotConfig

__all__ = ["ActionBounds", "action_bounds", "action_weights", "bound_arrays"]


class ActionBounds(NamedTuple):
    """Lower and upper bounds of the action, each shape (11,), with ``lower <= 0 <= upper``.

    Unpacks as ``lower, upper = action_bounds(...)``.
    """

    lower: np.ndarray
    upper: np.ndarray

    def clip(self, nu: np.ndarray) -> np.ndarray:
        """``nu`` clipped into the box (the closest point in any diagonal weighting)."""
        return np.minimum(np.maximum(nu, self.lower), self.upper)

    def contains(self, nu: np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``lower - tol <= nu <= upper + tol`` holds componentwise."""
        return bool(np.all(nu >= self.lower - tol) and np.all(nu <= self.upper + tol))

    def safe_stop(self) -> np.ndarray:
        """The action closest to 0 within the bounds (0 itself for bounds from :func:`action_bounds`)."""
        return self.clip(np.zeros_like(self.lower))


_DEFAULT_ROBOT = RobotConfig()


@functools.lru_cache(maxsize=64)
def bound_arrays(cfg: RobotConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(speed, -speed, q_lim, -q_lim)`` of the 11 action components, computed once per config (read-only).

    ``speed`` is ``cfg.action_limits``; ``q_lim`` is ``cfg.arm_position_limits``
    with ``inf`` for the 4 wheels, which have no position limit.
    """
    speed = cfg.action_limits
    q_lim = np.concatenate([np.full(speed.size - 7, np.inf), cfg.arm_position_limits])
    arrays = (speed, -speed, q_lim, -q_lim)
    for a in arrays:
        a.flags.writeable = False
    return arrays


@functools.lru_cache(maxsize=64)
def _bound_lists(cfg: RobotConfig) -> tuple[list[float], list[float]]:
    """The 11 speed limits and the 7 arm position limits of ``cfg``, as Python floats (once per config)."""
    return bound_arrays(cfg)[0].tolist(), cfg.arm_position_limits.tolist()


def action_bounds(q_arm: np.ndarray, dt: float, robot_cfg: RobotConfig | None = None) -> ActionBounds:
    r"""Bounds on :math:`\nu = (u, w)` for one step of ``dt`` seconds from arm angles ``q_arm``.

    Args:
        q_arm: Arm joint angles :math:`q_1..q_7` (rad), shape (7,).
        dt: Control period :math:`\Delta t` > 0 (s).
        robot_cfg: Limits (default :class:`~cbf_gym.config.RobotConfig`).

    Returns:
        ``ActionBounds(lower, upper)``, each shape (11,) (rad/s), ``lower <= 0 <= upper``.
    """
    q = np.asarray(q_arm, dtype=float)
    if q.shape != (7,):
        raise ValueError(f"q_arm must have shape (7,), got {q.shape}")
    q_arm = q.tolist()
    if not all(map(math.isfinite, q_arm)):
        raise ValueError("q_arm contains NaN or inf")
    if not (isinstance(dt, (int, float, np.floating, np.integer)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r}: must be a positive finite number (s)")
    dt = float(dt)
    speed, q_lim = _bound_lists(robot_cfg if robot_cfg is not None else _DEFAULT_ROBOT)
    # 11 numbers, in Python floats (a numpy call costs more than the arithmetic): the same IEEE operations as
    # np.maximum / np.minimum (the first argument on a tie). The wheels have no position limit.
    wheels = len(speed) - len(q_lim)
    lower, upper = [-s for s in speed[:wheels]], speed[:wheels]
    for s, lim, angle in zip(speed[wheels:], q_lim, q_arm):
        low, high = (-lim - angle) / dt, (lim - angle) / dt
        low = low if low > -s else -s
        high = high if high < s else s
        lower.append(0.0 if 0.0 < low else low)
        upper.append(0.0 if 0.0 > high else high)
    return ActionBounds(np.array(lower), np.array(upper))


def action_weights(robot_cfg: RobotConfig | None = None) -> np.ndarray:
    r"""QP weights :math:`W = \mathrm{diag}(1/\text{limit})` (eq. 11, spec), shape (11,).

    With these weights one unit of weighted correction is a full-range change
    of any wheel or joint, so wheels and joints weigh alike.
    """
    cfg = robot_cfg if robot_cfg is not None else RobotConfig()
    return 1.0 / cfg.action_limits
