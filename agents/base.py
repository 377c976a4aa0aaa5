"""The one agent interface every controller and policy implements."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

__all__ = ["Agent"]


class Agent(ABC):
    """Drives one robot.

    Every agent implements ``act(observation, info) -> action``: the action is
    the robot's 11 joint velocities ``(u, w)`` in physical units (rad/s). A
    classical agent reads ``info["world"]`` (a
    :class:`~envs.world.WorldSnapshot`: robot states, Jacobians, humans'
    keypoints observed so far and their finite-difference velocities) and
    ``info["robot_index"]``; none reads a human's future path. ``reset`` is
    called at the start of every episode. ``dt`` and the robot's limits are
    the world's (the snapshot's ``config`` and ``robot_config``), never a
    literal; an agent built for other values raises
    (:func:`cbf_gym.config.world_parameter`).
    """

    name: str = "agent"

    def __init__(self, robot_index: int = 0) -> None:
        self.robot_index = robot_index
        self.last: Any = None  # the last step's diagnostics (e.g. a FilterResult), if any

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` seeds any randomness of the agent."""

    @abstractmethod
    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The action for this step, shape (11,)."""
