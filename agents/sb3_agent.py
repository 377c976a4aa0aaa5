"""A saved Stable-Baselines3 policy behind the agent interface.

``train.py`` saves ``model.zip`` beside ``config.json`` (:mod:`cbf_gym.rl.config`, read here
through :class:`cbf_gym.rl.config.PolicySpec`); the config says which
algorithm trained it and which shield mode it was trained through. The agent
normalises observations with the saved running statistics (``obs_norm.npz``,
when the model was trained with ``--normalize-obs``), maps the policy's
normalised action in [-1, 1] back to joint velocities and, when the model was
trained with a shield, evaluates it through the same shield, so a policy is
always judged as it was trained. A residual model (``train.py --residual``)
sees the nominal action in its observation and corrects it
(:mod:`cbf_gym.rl.residual`).

Models committed under ``models/<name>/`` are known by name (``ppo``,
``ppo_reach_shielded``, ...): see :data:`MODEL_NAMES`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import RobotConfig, world_parameter
from cbf_gym.rl.config import PolicySpec
from cbf_gym.rl.io import load_model, load_obs_norm
from cbf_gym.shield import Shield, shield_config

__all__ = ["SB3Agent", "MODEL_NAMES", "MODELS_DIR", "load_model", "load_obs_norm"]

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


def _discover() -> dict[str, Path]:
    if not MODELS_DIR.is_dir():
        return {}
    return {d.name: d / "model.zip" for d in sorted(MODELS_DIR.iterdir()) if (d / "model.zip").is_file()}


#: Committed models by name.
MODEL_NAMES: dict[str, Path] = _discover()


class SB3Agent(Agent):
    """Deterministic SB3 policy; shielded at evaluation when it was trained shielded.

    The policy's action goes through the one shield step
    (:meth:`cbf_gym.shield.Shield.step`), as in training: lost tracks, the
    NaN guard and the unknown-human stop included. The limits are the world's.
    """

    def __init__(self, path: str | Path, robot_index: int = 0, algo: str | None = None,
                 shield: str | None = "auto", deterministic: bool = True, robot: RobotConfig | None = None) -> None:
        super().__init__(robot_index)
        self.model, self.config, self.path = load_model(path, algo)
        self.name = f"sb3:{self.path}"
        self.robot = robot  # None: the world's
        self.deterministic = deterministic
        self._obs_shape = self.model.observation_space.shape
        n_actions = (robot or RobotConfig()).action_limits.shape
        if self.model.action_space.shape != n_actions:
            raise ValueError(f"{self.path}: the model's actions have shape {self.model.action_space.shape}, "
                             f"the robot's {n_actions}")
        self.normalise = load_obs_norm(self.path, self.config)
        spec = self.spec = PolicySpec.from_record(self.config)
        self.hide_humans = None
        if not spec.observe_humans:
            from envs.mobile_cbf_v0 import hide_humans

            self.hide_humans = hide_humans
        self.egocentric = None
        if spec.observation == "egocentric":  # trained on envs.egocentric's layout: built from the env's default
            from envs.egocentric import egocentric_observation

            self.egocentric = egocentric_observation
        mode = spec.shield if shield == "auto" else (shield or "none")
        self.shield = Shield(shield_config(mode), robot) if mode and mode != "none" else None
        self.residual = None
        if spec.residual:
            from cbf_gym.rl.residual import ResidualController

            base = None
            if spec.residual_base != "nominal":  # the controller it corrects: built as in training
                from agents import make_agent

                base = functools.partial(make_agent, spec.residual_base, robot=robot)
            self.residual = ResidualController(spec.residual, robot, fade=spec.residual_fade,
                                               features=spec.threat_features, shield=self.shield, base=base)
        self.report: dict[str, Any] | None = None

    def reset(self, seed: int | None = None) -> None:
        if self.shield is not None:
            self.shield.reset()
        if self.residual is not None:
            self.residual.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        world = info.get("world")
        i = info.get("robot_index", self.robot_index)
        if self.hide_humans is not None:  # trained blind to the humans: evaluated so
            obs = self.hide_humans(obs, len(world.robots))
        if self.egocentric is not None and obs.shape != self._obs_shape:  # the env's default layout: convert
            obs = self.egocentric(obs, world, i)
        if self.residual is not None:
            nominal = self.residual.nominal(world, i)
            obs = self.residual.observation(obs, nominal)
        if obs.shape != self._obs_shape:
            raise ValueError(f"{self.path}: the model expects observations of shape {self._obs_shape}, "
                             f"got {obs.shape} (a model trained on another env layout)")
        action, _ = self.model.predict(self.normalise(obs), deterministic=self.deterministic)
        if self.residual is not None:
            nu = self.residual.action(nominal, np.asarray(action, dtype=float), self.residual.goal_distance)
        else:
            robot = world_parameter("robot", self.robot, getattr(world, "robot_config", None)) or RobotConfig()
            nu = np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * robot.action_limits
        if self.shield is None:
            return nu
        step = self.shield.step(world, i, nu, who=self.name)
        self.last, self.report = step.result, step.report
        return step.action
