r"""The nominal end-effector controller of the paper (eqs. 5-7), without safety.

The body-frame pose error of the flange, scaled by the gain,

.. math:: s_k = K_s \log\bigl(a_k^{-1} a_{d,k}\bigr)^\vee \qquad \text{(eq. 5)}

is turned into joint-space velocities through the coupled Jacobian of eq. 6,
:math:`s = J_e \nu`, by a damped, weighted pseudo-inverse (eq. 7):

.. math:: \nu_{ref} = L\, (S J_e L)^\top \bigl((S J_e L)(S J_e L)^\top + \lambda^2 I\bigr)^{-1} S s_k,
          \qquad L = \mathrm{diag}(\bar\nu), \quad S = \mathrm{diag}(1, 1, 1, w_o, w_o, w_o)

:math:`L` (the action limits) makes the least-norm solution minimise
:math:`\|L^{-1}\nu\|`, so wheels and arm joints are used in proportion to
their limits (the same weighting as the QP of eq. 11); :math:`S` weighs the
rotational error (``orientation_weight``; 1 is the paper). Finally the whole
vector is scaled down uniformly, keeping its direction, until every component
is within its limit:

.. math:: \nu = \nu_{ref} / \max\bigl(1, \max_i |\nu_{ref,i}| / \bar\nu_i\bigr)

Damping. :math:`\lambda` (``damping``) is in the units of the normalised
Jacobian :math:`S J_e L` (m/s or rad/s at full action), whose singular values
are of order 1 away from singularities, so :math:`\lambda = 0.1` changes the
solution there by about 1 %. It matters at the start of the paper's scenario:
with the arm straight up :math:`J_e` has two zero singular values (no vertical
velocity, one tilt axis), and just off that pose the smallest one passes
near zero again and again. With :math:`\lambda = 10^{-3}` the component along
it is huge and changes sign from step to step; after the uniform scaling the
platform chatters back and forth and robot 0 never reaches its target. With
:math:`\lambda = 0.1` both paper robots reach theirs (tests/core/test_nominal.py).
"""

from __future__ import annotations

import numpy as np

from cbf_gym.config import NominalConfig, RobotConfig
from cbf_gym.core.kinematics import RobotState
from cbf_gym.core.limits import action_bounds, bound_arrays
from cbf_gym.core.se3 import pose_from_rotvec_position, se3_inverse, se3_log
from cbf_gym.kernels.nominal import nominal_step

__all__ = ["target_pose", "pose_error", "goal_distance", "nominal_action", "BOUND_SLACK"]

#: How far (a share of a joint's speed limit) a joint may pass its bound by rounding before it is clamped.
BOUND_SLACK = 1e-12


def _pose(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 pose, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def target_pose(target6: np.ndarray) -> np.ndarray:
    """The spec's 6-vector target ``[rotation vector (rad); position (m)]`` as a 4x4 pose.

    Example: robot 0's target ``[0, 0.97, 0, 3.68, 3, 1]`` (spec section 2).
    """
    t = np.asarray(target6, dtype=float)
    if t.shape != (6,):
        raise ValueError(f"target6 must have shape (6,) = [rotvec; position], got {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError(f"target6 contains NaN or inf: {t}")
    return pose_from_rotvec_position(t[:3], t[3:])


def pose_error(state: RobotState, target: np.ndarray) -> np.ndarray:
    r"""Body-frame twist :math:`\log(a^{-1} a_d)^\vee = (v, \omega)` from the flange to the target.

    This is eq. 5 with :math:`K_s = 1` (m, rad), shape (6,).
    """
    return se3_log(se3_inverse(state.ee_pose) @ _pose("target", target))


def goal_distance(state: RobotState, target: np.ndarray) -> float:
    """Distance :math:`d_g` (m) from the flange position to the target position (eq. 39)."""
    return float(np.linalg.norm(_pose("target", target)[:3, 3] - state.ee_pose[:3, 3]))


def nominal_action(state: RobotState, target: np.ndarray, robot_cfg: RobotConfig,
                   cfg: NominalConfig = NominalConfig(), dt: float | None = None, *,
                   compiled: bool = True) -> np.ndarray:
    r"""Reference action :math:`\nu_{ref}` (eqs. 5-7) driving the flange to ``target``.

    Without ``dt`` this is eq. 7 as written: the damped weighted
    pseudo-inverse, then uniform scaling to the speed limits. With the
    control period ``dt`` the action also respects the arm position limits
    one step ahead (:func:`cbf_gym.core.limits.action_bounds`, the same
    bounds as the QP): a joint whose velocity would leave its bounds is
    clamped to the bound and the task is re-solved with the remaining joints
    (the clamping loop of Baerlocher & Boulic 2004, a simple form of
    saturation in the null space, Flacco et al. 2012), so the other joints
    take over the clamped joint's share in the same step instead of the QP
    or the integrator just cutting it off. Like any local Jacobian
    controller it can still stall where the target lies beyond what
    feasible local motions reach (e.g. a wrist joint at its limit at the
    target orientation).

    Args:
        state: Robot state (its ``ee_pose`` and body Jacobian ``ee_jacobian``).
        target: Desired flange pose :math:`a_d`, shape (4, 4).
        robot_cfg: Supplies the action limits :math:`\bar\nu` and the arm position limits.
        cfg: Gain, damping and orientation weight.
        dt: Control period (s); ``None`` ignores the position limits.
        compiled: One compiled call (:func:`cbf_gym.kernels.nominal.nominal_step`, the same formulas,
            equal to rounding; with a positive damping); False: the numpy code below, its reference.

    A joint is clamped when it leaves its bounds by more than rounding (:data:`BOUND_SLACK` of its
    limit): the uniform scaling puts the fastest joint at its limit to within an ulp either way, and
    whether that ulp counts as leaving the bound must not decide which joints the task is re-solved
    with.

    Returns:
        :math:`\nu = (u, w)`, shape (11,) (rad/s), within the speed limits
        and, given ``dt``, within the one-step position bounds.
    """
    if compiled and cfg.damping > 0:  # the kernel's Cholesky needs the damping's lambda^2 I (SPD)
        speed = bound_arrays(robot_cfg)[0]
        # the one-step bounds numpy's way (unread without a period)
        lower, upper = action_bounds(state.q[3:], dt, robot_cfg) if dt is not None else (speed, speed)
        return nominal_step(state.ee_pose, _pose("target", target), state.ee_jacobian, speed, lower, upper,
                            float(cfg.k_s), float(cfg.damping), float(cfg.orientation_weight), dt is not None,
                            BOUND_SLACK)
    twist = cfg.k_s * pose_error(state, target)
    weight = np.array([1.0, 1.0, 1.0] + [cfg.orientation_weight] * 3)
    limits = robot_cfg.action_limits
    J = weight[:, None] * state.ee_jacobian * limits[None, :]  # S J_e L, (6, 11)
    task = weight * twist
    damping = cfg.damping ** 2 * np.eye(6)
    if dt is not None:
        lower, upper = action_bounds(state.q[3:], dt, robot_cfg)
    free = np.ones(limits.size, dtype=bool)
    clamped = np.zeros(limits.size)  # velocities of the clamped joints (zero where free)
    for _ in range(limits.size):
        Jf = J * free[None, :]
        y = Jf.T @ np.linalg.solve(Jf @ Jf.T + damping, task - J @ (clamped / limits))
        nu = clamped + limits * y
        nu = nu / max(1.0, float(np.max(np.abs(nu) / limits)))  # eq. 7 saturation, direction kept
        if dt is None:
            return nu
        slack = BOUND_SLACK * limits
        violated = free & ((nu < lower - slack) | (nu > upper + slack))
        if not violated.any():
            return nu
        # Uniform scaling shrinks towards 0, which is inside the bounds: clamped joints stay feasible.
        clamped = np.where(violated, np.clip(nu, lower, upper), clamped)
        free &= ~violated
    return np.clip(nu, lower, upper)
