"""Gymnasium wrappers of one training env (``train.py``'s pipeline, innermost first).

``MobileCBF-v0`` -> :class:`CycleScenarios` (evaluation) -> :class:`HideHumans` (``--no-observe-humans``)
-> ``shields.SafetyShield`` -> :class:`InterventionPenalty` -> :class:`ResidualNominal` (``--residual``)
-> :class:`EpisodeStats` -> ``RescaleAction`` (without ``--residual``) -> SB3 ``Monitor``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from cbf_gym.rl.residual import ResidualController

__all__ = ["INFO_KEYWORDS", "light_info", "InterventionPenalty", "ResidualNominal", "HideHumans", "EpisodeStats",
           "CycleScenarios"]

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


class ResidualNominal(gym.Wrapper):
    """The policy corrects the nominal controller (:mod:`cbf_gym.rl.residual`): action in [-1, 1], obs + nu_nom.

    Sits between the shield (or the env) and the policy, where ``info["world"]`` is still there.
    """

    def __init__(self, env: gym.Env, scale: float, fade: float = 0.0, features: bool = False,
                 base: Any = None) -> None:
        super().__init__(env)
        self.controller = ResidualController(scale, env.unwrapped.parallel.robot_config, fade=fade,
                                             features=features, base=base)
        size = self.controller.limits.size
        n = env.observation_space.shape[0] + self.controller.extra_size
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (size,), np.float32)

    def _observe(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        self._nominal = self.controller.nominal(info["world"], info["robot_index"])
        return self.controller.observation(obs, self._nominal)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.controller.reset()
        return self._observe(obs, info), info

    def step(self, action):
        nu_ref = self.controller.action(self._nominal, action, self.controller.goal_distance)
        obs, reward, terminated, truncated, info = self.env.step(nu_ref)
        return self._observe(obs, info), reward, terminated, truncated, info


class HideHumans(gym.ObservationWrapper):
    """The policy's observation as if there were no humans (:func:`envs.mobile_cbf_v0.hide_humans`);
    the world, the shield and the reward still have them."""

    def observation(self, observation: np.ndarray) -> np.ndarray:
        from envs.mobile_cbf_v0 import hide_humans

        return hide_humans(observation, self.env.unwrapped.parallel.n_robots)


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
