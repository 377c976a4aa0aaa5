"""Model-based agents: the paper's controller, proximity-only DCBF, nominal, random.

- ``paper``: nominal eq. 7 through the ``threat`` QP with the DCLF row near
  the target: the paper's "DCBF (D&V)".
- ``proximity``: the same with only the closest pair per object: "DCBF (D)".
- any other shield mode by name (``blend``, ``all``, ...): the same pipeline.
- ``nominal``: eq. 7 alone, no safety.
- ``random``: uniform actions within the limits.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import NominalConfig, RobotConfig, ShieldConfig
from cbf_gym.nominal import nominal_action
from cbf_gym.safety_filter import SafetyFilter
from cbf_gym.tracking import TrackedWorld

__all__ = ["NominalAgent", "DCBFAgent", "RandomAgent"]


class NominalAgent(Agent):
    """Eqs. 5-7: damped pseudo-inverse end-effector tracking, saturated to the limits."""

    name = "nominal"

    def __init__(self, robot_index: int = 0, robot: RobotConfig | None = None,
                 nominal: NominalConfig | None = None) -> None:
        super().__init__(robot_index)
        self.robot = robot or RobotConfig()
        self.nominal = nominal or NominalConfig()

    def reference(self, info: dict[str, Any]) -> np.ndarray:
        world = info["world"]
        i = info.get("robot_index", self.robot_index)
        return nominal_action(world.robots[i], world.targets[i], self.robot, self.nominal)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.reference(info)


class DCBFAgent(NominalAgent):
    """Nominal controller projected through the DCBF/DCLF QP (eq. 11) in a given mode."""

    def __init__(self, robot_index: int = 0, mode: str = "threat", shield: ShieldConfig | None = None,
                 robot: RobotConfig | None = None, nominal: NominalConfig | None = None, dt: float = 0.1) -> None:
        super().__init__(robot_index, robot, nominal)
        base = shield or ShieldConfig(use_dclf=True)
        self.shield = replace(base, mode=mode)
        self.name = mode if mode != "threat" else "paper"
        self.filter = SafetyFilter(self.shield, self.robot, dt)
        self.tracked = TrackedWorld(self.shield.lost_track_speed, self.shield.lost_track_reach)

    def reset(self, seed: int | None = None) -> None:
        self.tracked.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        # Lost human tracks are held and aged as in the shields (cbf_gym.tracking, docs/safety.md).
        world, tracks = self.tracked(info["world"])
        i = info.get("robot_index", self.robot_index)
        nu_ref = np.zeros(self.robot.action_limits.size) if tracks["unknown_humans"] else self.reference(info)
        obstacles = world.obstacles(i, include_robots=self.shield.include_other_robots,
                                    lost_track_speed=self.shield.lost_track_speed)
        self.last = self.filter(world.robots[i], obstacles, nu_ref, target=world.targets[i])
        return self.last.action


class RandomAgent(Agent):
    """Uniform random joint velocities within the limits."""

    name = "random"

    def __init__(self, robot_index: int = 0, robot: RobotConfig | None = None) -> None:
        super().__init__(robot_index)
        self.limits = (robot or RobotConfig()).action_limits
        self.rng = np.random.default_rng(robot_index)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.rng.uniform(-self.limits, self.limits)
