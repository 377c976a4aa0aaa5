r"""Residual policies: a learned correction on top of the nominal controller.

In residual policy learning (Silver et al., 2018; Johannink et al., 2019) the
policy does not produce the whole action. It adds a bounded correction to a
hand-made controller, here the paper's nominal end-effector controller
(eqs. 5-7, :func:`cbf_gym.nominal.nominal_action`):

.. math:: \nu_{ref} = \mathrm{clip}\bigl(\nu_{nom} + \rho\, a \odot \bar\nu,\; -\bar\nu,\; \bar\nu\bigr),
          \qquad a \in [-1, 1]^{11}

with :math:`\bar\nu` the action limits and :math:`\rho` the residual scale
(``train.py --residual``). :math:`a = 0` is the nominal controller, so
learning starts from a policy that already reaches its target when nothing is
in the way, and the policy only has to learn what the nominal controller lacks:
getting out of the way of people. A shield, when there is one, projects
:math:`\nu_{ref}` like any other action.

The policy sees the nominal action too: its observation is the env's, followed
by :math:`\nu_{nom} / \bar\nu` (11 values in [-1, 1]).

``train.py`` builds the training envs with these functions and
:class:`agents.sb3_agent.SB3Agent` evaluates a residual model with them, so a
model is judged exactly as it was trained.
"""

from __future__ import annotations

import math

import numpy as np

from cbf_gym.config import NominalConfig, RobotConfig
from cbf_gym.nominal import nominal_action

__all__ = ["ResidualController", "check_scale"]


def check_scale(scale: float) -> float:
    """``scale`` as a float; a ValueError naming it unless it is finite and > 0."""
    value = float(scale)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"residual scale {scale!r}: must be a finite number > 0")
    return value


class ResidualController:
    """The nominal controller of one robot, and the residual action and observation built on it."""

    def __init__(self, scale: float, robot: RobotConfig | None = None, nominal: NominalConfig | None = None) -> None:
        self.scale = check_scale(scale)
        self.robot = robot or RobotConfig()
        self.nominal_config = nominal or NominalConfig()
        self.limits = self.robot.action_limits

    def nominal(self, world, robot_index: int) -> np.ndarray:
        """:math:`\\nu_{nom}` (eq. 7) of robot ``robot_index`` in a :class:`~envs.world.WorldSnapshot`."""
        return nominal_action(world.robots[robot_index], world.targets[robot_index], self.robot,
                              self.nominal_config)

    def observation(self, obs: np.ndarray, nominal: np.ndarray) -> np.ndarray:
        """The env's observation followed by :math:`\\nu_{nom} / \\bar\\nu` (float32)."""
        return np.concatenate([np.asarray(obs, dtype=np.float32),
                               (nominal / self.limits).astype(np.float32)])

    def action(self, nominal: np.ndarray, policy_action: np.ndarray) -> np.ndarray:
        """:math:`\\mathrm{clip}(\\nu_{nom} + \\rho a \\bar\\nu)`; ``policy_action`` is clipped to [-1, 1] first.

        A non-finite ``policy_action`` is passed on as NaN (never replaced by a
        plausible action here), so a shield downstream flags it and stops.
        """
        a = np.asarray(policy_action, dtype=float)
        if a.shape != self.limits.shape:
            raise ValueError(f"residual action: expected shape {self.limits.shape}, got {a.shape}")
        if not np.isfinite(a).all():
            return np.full(self.limits.shape, np.nan)
        nu = nominal + self.scale * np.clip(a, -1.0, 1.0) * self.limits
        return np.clip(nu, -self.limits, self.limits)
