"""A saved Stable-Baselines3 policy behind the agent interface: the policy pipeline and the model.

``train.py`` saves ``model.zip`` beside ``config.json`` (:mod:`cbf_gym.rl.config`, read here
through :class:`cbf_gym.rl.config.PolicySpec`); the config says which
algorithm trained it, what it saw and which shield it was trained through. The agent runs the
observation through the policy pipeline it was trained with (:class:`cbf_gym.rl.pipeline.PolicyPipeline`:
hidden humans, egocentric layout, residual), normalises it with the saved running statistics
(``obs_norm.npz``, when the model was trained with ``--normalize-obs``) and maps the policy's
normalised action in [-1, 1] back to joint velocities, through the same pipeline. A residual model
(``train.py --residual``) sees the nominal action in its observation and corrects it
(:mod:`cbf_gym.rl.residual`).

An ``SB3Agent`` is the policy alone, unshielded. :func:`agents.make_agent` puts it through the
shield it was trained with (:attr:`SB3Agent.trained_shield`), or the one ``<model>@<shield>``
names (:class:`agents.shielded.ShieldedAgent`), so a policy is judged as it was trained.

Models committed under ``models/<name>/`` are known by name (``ppo_reach``,
``ppo_reach_shielded``, ...): see :data:`MODEL_NAMES`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Callable

import numpy as np

from agents.base import Agent
from cbf_gym.config import RobotConfig
from cbf_gym.rl.config import PolicySpec
from cbf_gym.rl.io import load_model, load_obs_norm
from cbf_gym.rl.pipeline import PolicyPipeline

__all__ = ["SB3Agent", "MODEL_NAMES", "MODELS_DIR", "load_model", "load_obs_norm"]

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


def _discover() -> dict[str, Path]:
    if not MODELS_DIR.is_dir():
        return {}
    return {d.name: d / "model.zip" for d in sorted(MODELS_DIR.iterdir()) if (d / "model.zip").is_file()}


#: Committed models by name.
MODEL_NAMES: dict[str, Path] = _discover()


class SB3Agent(Agent):
    """Deterministic SB3 policy: the pipeline it was trained with, then the model; no shield of its own.

    Args:
        path: ``model.zip``, or the run folder holding it.
        robot_index: The robot it drives.
        algo: The algorithm, if the run config does not say (default PPO).
        deterministic: The policy's mean action (default) or a sample.
        robot: The robot's limits; ``None``: the world's.
        make_base: ``make_base(name, robot_index, robot=...)`` builds the controller a residual model corrects
            when it is an agent (its config's ``residual_base``, e.g. ``ours``): :func:`agents.make_agent`
            hands itself in.
    """

    def __init__(self, path: str | Path, robot_index: int = 0, algo: str | None = None,
                 deterministic: bool = True, robot: RobotConfig | None = None,
                 make_base: Callable[..., Agent] | None = None) -> None:
        super().__init__(robot_index)
        self.model, self.config, self.path = load_model(path, algo)
        self.name = f"sb3:{self.path}"
        self.deterministic = deterministic
        self._obs_shape = self.model.observation_space.shape
        n_actions = (robot or RobotConfig()).action_limits.shape
        if self.model.action_space.shape != n_actions:
            raise ValueError(f"{self.path}: the model's actions have shape {self.model.action_space.shape}, "
                             f"the robot's {n_actions}")
        self.normalise = load_obs_norm(self.path, self.config)
        try:
            self.spec = PolicySpec.from_record(self.config)
        except ValueError as exc:
            raise ValueError(f"{self.path}: its config.json: {exc}") from None
        base = None
        if self.spec.residual and self.spec.residual_base != "nominal":  # the controller it corrects, as trained
            if make_base is None:
                raise ValueError(f"{self.path}: a residual on {self.spec.residual_base!r} needs make_base (the "
                                 "agents' factory; agents.make_agent hands it in)")
            base = functools.partial(make_base, self.spec.residual_base, robot=robot)
        self.pipeline = PolicyPipeline(self.spec, robot, base=base)

    @property
    def trained_shield(self) -> str:
        """The shield it was trained through (a name of :data:`cbf_gym.shield.SHIELD_NAMES`; ``none``: unshielded)."""
        return self.spec.shield

    @property
    def residual(self):
        """The residual controller of its pipeline (:class:`cbf_gym.rl.residual.ResidualController`), or None."""
        return self.pipeline.residual

    def reset(self, seed: int | None = None) -> None:
        self.pipeline.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        obs = self.pipeline.observe(observation, info.get("world"), info.get("robot_index", self.robot_index))
        if obs.shape != self._obs_shape:
            raise ValueError(f"{self.path}: the model expects observations of shape {self._obs_shape}, "
                             f"got {obs.shape} (a model trained on another env layout)")
        action, _ = self.model.predict(self.normalise(obs), deterministic=self.deterministic)
        return self.pipeline.action(action)
