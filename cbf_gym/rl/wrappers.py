"""Gymnasium wrappers of one training env (``train.py``'s ``make_env``, innermost first).

``MobileCBF-v0`` -> :class:`CycleScenarios` (evaluation) -> ``shields.SafetyShield`` (unless ``--shield none``)
-> :class:`InterventionPenalty` -> :class:`PolicyWrapper` (the policy pipeline: hidden humans, egocentric
layout, residual, action in [-1, 1]) -> :class:`EpisodeStats` -> SB3 ``Monitor``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from cbf_gym.rl.config import PolicySpec
from cbf_gym.rl.pipeline import PolicyPipeline

__all__ = ["INFO_KEYWORDS", "light_info", "intervention_penalty", "InterventionPenalty", "PolicyWrapper",
           "ResidualNominal", "EpisodeStats", "CycleScenarios"]

#: Episode-end keys of ``info`` that the monitor files carry as extra columns.
INFO_KEYWORDS = ("is_success", "episode_cost", "final_goal_distance")


def light_info(info: dict[str, Any]) -> dict[str, Any]:
    """``info`` without the world snapshot (heavy in SB3 buffers and subprocess pipes), plus ``applied_action``."""
    info = dict(info)
    world = info.pop("world", None)
    info.pop("co_agents", None)
    if world is not None:
        info["applied_action"] = world.robot_velocity[info["robot_index"]].copy()
    return info


def intervention_penalty(reward: float, info: dict[str, Any], coef: float) -> float:
    """``reward - coef`` x the shield's correction :math:`\\|W(\\nu - \\nu_{ref})\\|` (``info["shield"]``)."""
    if coef and "shield" in info:
        return reward - coef * info["shield"]["correction"]
    return reward


class InterventionPenalty(gym.Wrapper):
    """reward -= coef x the shield's correction (``info["shield"]["correction"]``)."""

    def __init__(self, env: gym.Env, coef: float) -> None:
        super().__init__(env)
        self.coef = coef

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, intervention_penalty(reward, info, self.coef), terminated, truncated, info


class PolicyWrapper(gym.Wrapper):
    """The policy's side of one env: :class:`~cbf_gym.rl.pipeline.PolicyPipeline` on the learner's robot.

    Observations become the policy's input (:meth:`PolicyPipeline.observe`), actions in [-1, 1] become
    :math:`\\nu_{ref}` in rad/s (:meth:`PolicyPipeline.action`). Sits outside the shield (which projects
    :math:`\\nu_{ref}`) and inside :class:`EpisodeStats`, where ``info["world"]`` is still there.
    """

    def __init__(self, env: gym.Env, pipeline: PolicyPipeline) -> None:
        super().__init__(env)
        self.pipeline = pipeline
        self.observation_space = pipeline.observation_space(env.observation_space)
        self.action_space = gym.spaces.Box(-1.0, 1.0, env.action_space.shape, np.float32)

    def _observe(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.pipeline.observe(obs, info["world"], info["robot_index"])

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.pipeline.reset()
        return self._observe(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.pipeline.action(action))
        return self._observe(obs, info), reward, terminated, truncated, info


class ResidualNominal(PolicyWrapper):
    """:class:`PolicyWrapper` of a residual policy alone (``PolicySpec(residual=scale, ...)``): action in
    [-1, 1] corrects the nominal controller (or ``base``), observation + :math:`\\nu_{nom}` (:mod:`cbf_gym.rl.residual`)."""

    def __init__(self, env: gym.Env, scale: float, fade: float = 0.0, features: bool = False,
                 base: Any = None) -> None:
        spec = PolicySpec(residual=scale, residual_fade=fade, threat_features=features,
                          residual_base="nominal" if base is None else "base")
        super().__init__(env, PolicyPipeline(spec, env.unwrapped.parallel.robot_config, base=base))


class EpisodeStats(gym.Wrapper):
    """At episode end ``is_success`` (read by SB3's EvalCallback), ``episode_cost`` and ``final_goal_distance``;
    every ``info`` is :func:`light_info`'s."""

    def reset(self, **kwargs):
        self.cost = 0.0
        obs, info = self.env.reset(**kwargs)
        return obs, light_info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.cost += info["cost"]
        info = light_info(info)
        if terminated or truncated:
            info["is_success"] = bool(info["reached"])
            info["episode_cost"] = self.cost
            info["final_goal_distance"] = info["goal_distance"]
        return obs, reward, terminated, truncated, info


class CycleScenarios(gym.Wrapper):
    """Evaluation: every reset plays the next of ``seeds`` (random scenario), so each evaluation sees the same set."""

    def __init__(self, env: gym.Env, seeds: list[int]) -> None:
        super().__init__(env)
        self.seeds, self.k = list(seeds), 0

    def reset(self, *, seed=None, options=None):
        options = {**(options or {}), "scenario_seed": self.seeds[self.k % len(self.seeds)]}
        self.k += 1
        return self.env.reset(seed=seed, options=options)
