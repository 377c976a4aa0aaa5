"""Gymnasium registration: the edge where the env meets the agents.

The env (``envs/``) never imports an agent; the single-agent view needs one to
drive the other robots, so the factory registered here builds the co-agent by
name and hands it to the env.
"""

from __future__ import annotations

from typing import Any

import gymnasium

ENV_ID = "MobileCBF-v0"

__all__ = ["ENV_ID", "register_envs", "make_mobile_cbf"]


def make_mobile_cbf(co_agent: Any = "paper", **kwargs: Any) -> gymnasium.Env:
    """Build the single-agent env; ``co_agent`` is an agent name, an agent, or ``None`` (co-robots stand still)."""
    from envs.gym_env import MobileCBFEnv

    if isinstance(co_agent, str):
        from agents import make_agent

        name = co_agent
        co_agent = lambda robot_index: make_agent(name, robot_index=robot_index)  # noqa: E731
    return MobileCBFEnv(co_agent=co_agent, **kwargs)


def register_envs() -> None:
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="cbf_gym.registration:make_mobile_cbf",
                           max_episode_steps=None, disable_env_checker=False)
