"""Model-based agents: the paper's controller, proximity-only DCBF, nominal, random.

- ``paper``: nominal eq. 7 through the ``threat`` QP with the DCLF row near
  the target: the paper's "DCBF (D&V)".
- ``proximity``: the same with only the closest pair per object: "DCBF (D)".
- any other shield mode by name (``blend``, ``all``, ...): the same pipeline.
- ``nominal``: eq. 7 alone, no safety.
- ``random``: uniform actions within the limits.

The DCBF agents project the nominal action with the one shield step,
:meth:`cbf_gym.shield.Shield.step`, exactly as the shield wrappers project a
policy's action. Each names its shield settings (:func:`agents.make_agent`);
:class:`DCBFAgent` alone gives the paper's: the mode's rows without passive
rows, with the DCLF row.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import NominalConfig, RobotConfig, ShieldConfig, world_parameter
from cbf_gym.core.nominal import nominal_action
from cbf_gym.shield import Shield

__all__ = ["NominalAgent", "DCBFAgent", "RandomAgent"]


class NominalAgent(Agent):
    """Eqs. 5-7: damped pseudo-inverse end-effector tracking, saturated to the limits."""

    name = "nominal"

    def __init__(self, robot_index: int = 0, robot: RobotConfig | None = None,
                 nominal: NominalConfig | None = None) -> None:
        super().__init__(robot_index)
        self.robot = robot  # None: the world's
        self.nominal = nominal or NominalConfig()

    def reference(self, info: dict[str, Any]) -> np.ndarray:
        world = info["world"]
        i = info.get("robot_index", self.robot_index)
        robot = world_parameter("robot", self.robot, getattr(world, "robot_config", None)) or RobotConfig()
        return nominal_action(world.robots[i], world.targets[i], robot, self.nominal)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.reference(info)


class DCBFAgent(NominalAgent):
    """Nominal controller projected through the DCBF/DCLF QP (eq. 11) in a given mode.

    Args:
        robot_index: The robot it drives.
        mode: The shield mode (:data:`cbf_gym.modes.SHIELD_MODES`); ``None``: ``shield``'s (or ``threat``).
        shield: The QP's settings; ``None``: the paper's pipeline for ``mode``, named here so that it does
            not follow :class:`ShieldConfig`'s defaults (the product's shield): the mode's rows without
            passive rows, with the DCLF row. Given with ``mode``: ``shield`` in that mode.
        robot, nominal: The robot's limits (``None``: the world's) and the nominal controller's gains.
        predictor: The humans' predictor the shield uses instead of building its own (passed to
            :class:`~cbf_gym.shield.Shield` only when given).
        name: Its name (default ``paper`` for ``threat``, else the mode's).
    """

    def __init__(self, robot_index: int = 0, mode: str | None = None, shield: ShieldConfig | None = None,
                 robot: RobotConfig | None = None, nominal: NominalConfig | None = None, *,
                 predictor: Any = None, name: str | None = None) -> None:
        super().__init__(robot_index, robot, nominal)
        if shield is None:
            config = ShieldConfig(mode=mode or "threat", passive=False, use_dclf=True)
        else:
            config = replace(shield, mode=mode) if mode is not None else shield
        extra = {"predictor": predictor} if predictor is not None else {}  # (a Shield without it: its own)
        self.shield = Shield(config, robot, **extra)
        self.name = name or (config.mode if config.mode != "threat" else "paper")
        self.report: dict[str, Any] | None = None

    def reset(self, seed: int | None = None) -> None:
        self.shield.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        step = self.shield.step(info["world"], info.get("robot_index", self.robot_index), self.reference(info),
                                who=self.name)
        self.last, self.report = step.result, step.report
        return step.action


class RandomAgent(Agent):
    """Uniform random joint velocities within the limits."""

    name = "random"

    def __init__(self, robot_index: int = 0, robot: RobotConfig | None = None) -> None:
        super().__init__(robot_index)
        self.robot = robot  # None: the world's
        self.rng = np.random.default_rng(robot_index)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        world = info.get("world")
        robot = world_parameter("robot", self.robot, getattr(world, "robot_config", None)) or RobotConfig()
        limits = robot.action_limits
        return self.rng.uniform(-limits, limits)
