"""``predictive``: the nominal controller through the predictive shield (:mod:`cbf_gym.predictive`, issue 14)."""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.classical import NominalAgent
from cbf_gym.config import NominalConfig, RobotConfig, ShieldConfig
from cbf_gym.predictive import PredictiveConfig, PredictiveFilter
from cbf_gym.tracking import TrackedWorld

__all__ = ["PredictiveAgent"]


class PredictiveAgent(NominalAgent):
    """Nominal eq. 7 projected through :class:`~cbf_gym.predictive.PredictiveFilter` (with the DCLF row)."""

    name = "predictive"

    def __init__(self, robot_index: int = 0, shield: ShieldConfig | None = None,
                 predictive: PredictiveConfig | None = None, robot: RobotConfig | None = None,
                 nominal: NominalConfig | None = None, dt: float = 0.1) -> None:
        super().__init__(robot_index, robot, nominal)
        self.shield = shield or ShieldConfig(mode="per_body_margin", use_dclf=True)
        self.filter = PredictiveFilter(self.shield, self.robot, dt, predictive)
        self.tracked = TrackedWorld(self.shield.lost_track_speed, self.shield.lost_track_reach)

    def reset(self, seed: int | None = None) -> None:
        self.tracked.reset()
        self.filter.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        world, tracks = self.tracked(info["world"])
        i = info.get("robot_index", self.robot_index)
        nu_ref = np.zeros(self.robot.action_limits.size) if tracks["unknown_humans"] else self.reference(info)
        obstacles = world.obstacles(i, include_robots=self.shield.include_other_robots,
                                    lost_track_speed=self.shield.lost_track_speed)
        humans = (world.time, world.human_keypoints, world.human_velocity, world.age)
        self.last = self.filter(world.robots[i], obstacles, nu_ref, world.targets[i], humans)
        return self.last.action
