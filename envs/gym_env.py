"""``MobileCBF-v0``: the single-agent Gymnasium view of ``mobile_cbf_v0``.

The learner drives ``robot_0``; every other robot is driven by a co-agent.
The env never imports an agent: the co-agent is handed in (the registered
factory in :mod:`cbf_gym.registration` builds the paper controller by
default). A co-agent is any object with ``reset(seed)`` and
``act(observation, info) -> action``; ``co_agent`` may be such an object's
factory ``f(robot_index)``, or ``None`` for co-robots that stand still.

Spaces, reward and ``info`` are those of ``robot_0`` in the parallel env;
``info["co_agents"]`` holds the co-robots' infos. With ``render_overlays=True``
the frames show the shield steps of shielded co-agents (and of the learner
under :class:`shields.SafetyShield`).
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np

from envs.mobile_cbf_v0 import MobileCBFParallelEnv

__all__ = ["MobileCBFEnv"]


class MobileCBFEnv(gym.Env):
    """Gymnasium env: ``robot_0`` learns, the other robots follow their co-agents."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, co_agent: Callable[[int], Any] | None = None, render_mode: str | None = None,
                 **kwargs: Any) -> None:
        self.parallel = MobileCBFParallelEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.agent = self.parallel.possible_agents[0]
        self.co_names = self.parallel.possible_agents[1:]
        self.co_agents = [co_agent(i + 1) if co_agent is not None else None for i in range(len(self.co_names))]
        self.observation_space = self.parallel.observation_space(self.agent)
        self.action_space = self.parallel.action_space(self.agent)
        self._obs: dict[str, np.ndarray] = {}
        self._infos: dict[str, dict] = {}

    @property
    def world(self):
        return self.parallel.world

    @property
    def unwrapped_parallel(self) -> MobileCBFParallelEnv:
        return self.parallel

    def set_human_cap(self, cap: int | None) -> None:
        """See :meth:`MobileCBFParallelEnv.set_human_cap` (reached through a VecEnv's ``env_method``)."""
        self.parallel.set_human_cap(cap)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        self._obs, self._infos = self.parallel.reset(seed=seed, options=options)
        for k, agent in enumerate(self.co_agents):
            if agent is not None:
                agent.reset(seed=seed + k + 1)
        return self._obs[self.agent], self._with_co(self._infos[self.agent])

    def step(self, action):
        actions = {self.agent: action}
        for name, agent in zip(self.co_names, self.co_agents):
            if name in self.parallel.agents:
                actions[name] = (agent.act(self._obs[name], self._infos[name]) if agent is not None
                                 else np.zeros(self.action_space.shape))
                if hasattr(getattr(agent, "last", None), "qp"):  # a shielded co-agent: its step on the frames
                    self.parallel.show_shield(name, agent.last)
        obs, rewards, terms, truncs, infos = self.parallel.step(actions)
        self._obs.update(obs)
        self._infos.update(infos)
        return (obs[self.agent], rewards[self.agent], terms[self.agent], truncs[self.agent],
                self._with_co(infos[self.agent]))

    def _with_co(self, info: dict) -> dict:
        info = dict(info)
        info["co_agents"] = {name: self._infos[name] for name in self.co_names}
        return info

    def render(self, **kwargs: Any):
        """The parallel env's frame (:meth:`MobileCBFParallelEnv.render`: ``overlays=``, ``camera=``)."""
        return self.parallel.render(**kwargs)

    def show_shield(self, agent: str, result: Any) -> None:
        """See :meth:`MobileCBFParallelEnv.show_shield`."""
        self.parallel.show_shield(agent, result)

    def set_overlay(self, name: str, overlay: Any) -> None:
        """See :meth:`MobileCBFParallelEnv.set_overlay`."""
        self.parallel.set_overlay(name, overlay)

    def close(self) -> None:
        self.parallel.close()
