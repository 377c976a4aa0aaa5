"""A policy put through a shield: ``<agent>@<shield>``, and every learned model as it was trained.

:class:`ShieldedAgent` runs any agent that has no QP of its own (a scripted one,
``nominal``, ``chase``, ``dwa_apf``, ...; a learned one, ``sb3:<path>``,
``rllib:<path>``, a committed model) and projects its action with the one
shield step, :meth:`cbf_gym.shield.Shield.step`, exactly as the shield
wrappers project a policy's action in training (``shields.SafetyShield``):
lost tracks, the NaN guard, the unknown-human stop, the mode's QP, the report.
:func:`through_shield` builds it from a shield's name (one of
:data:`cbf_gym.shield.SHIELD_NAMES`: ``none``, ``default`` or a mode);
:func:`agents.make_agent` calls it for ``<agent>@<shield>`` and for a learned
model without ``@`` (the shield it was trained with).

``last`` is the step's :class:`~cbf_gym.shield.filter.FilterResult` (what
``cbf_gym.rollout`` traces: ``qp``, ``intervened``, ``correction``) and
``report`` its ``info["shield"]``; without a shield (``@none``) both are the
policy's own.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import RobotConfig, ShieldConfig
from cbf_gym.overrides import Overrides
from cbf_gym.shield import SHIELD_NAMES, Shield, shield_config

__all__ = ["ShieldedAgent", "through_shield"]


class ShieldedAgent(Agent):
    """``policy``'s action projected through ``shield`` (``None``: passed on as it is).

    Args:
        policy: Any agent without a QP of its own; it sees the observation and the info unchanged.
        shield: The shield that projects its action, one per robot stream (reset with the agent).
        name: The agent's name (errors and traces); default ``<policy name>@<shield mode>``.
    """

    def __init__(self, policy: Agent, shield: Shield | None, name: str | None = None) -> None:
        super().__init__(policy.robot_index)
        self.policy = policy
        self.shield = shield
        self.name = name or f"{policy.name}@{shield.mode if shield is not None else 'none'}"
        self.report: dict[str, Any] | None = None

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)
        if self.shield is not None:
            self.shield.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        nu = self.policy.act(observation, info)
        if self.shield is None:
            self.last, self.report = self.policy.last, getattr(self.policy, "report", None)
            return nu
        step = self.shield.step(info["world"], info.get("robot_index", self.robot_index), nu, who=self.name)
        self.last, self.report = step.result, step.report
        return step.action


def shield_settings(shield: str, overrides: Overrides | None = None) -> ShieldConfig | None:
    """The :class:`ShieldConfig` shield ``shield`` names (:func:`cbf_gym.shield.shield_config`), with the
    ``shield`` section of ``overrides`` (``--set shield.X=...``) on top; ``None`` for ``none``."""
    if shield not in SHIELD_NAMES:
        raise ValueError(f"unknown shield {shield!r}; known: {', '.join(SHIELD_NAMES)}")
    if shield == "none":
        return None
    config = shield_config(shield)
    return overrides.apply("shield", config) if overrides else config


def through_shield(policy: Agent, shield: str, *, name: str | None = None, overrides: Overrides | None = None,
                   robot: RobotConfig | None = None, predictor: Any = None) -> ShieldedAgent:
    """``policy`` through the shield named ``shield`` (``none``, ``default`` or a mode).

    ``robot``: the robot's limits (``None``: the world's); ``predictor``: the humans' predictor the shield
    uses instead of building its own (``Shield(..., predictor=)``; ``None``: its own).
    """
    config = shield_settings(shield, overrides)
    if config is None:
        return ShieldedAgent(policy, None, name)
    extra = {"predictor": predictor} if predictor is not None else {}
    return ShieldedAgent(policy, Shield(config, robot, **extra), name)
