"""One policy shared by all robots of PettingZoo envs, as one SB3 VecEnv (parameter sharing).

Why not SuperSuit's ``black_death_v3`` + ``pettingzoo_env_to_vec_env_v1``: ``docs/design.md``
("Parameter sharing") and ``benchmarks/bench_supersuit.py``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from cbf_gym.rl.pipeline import PolicyPipeline
from cbf_gym.rl.wrappers import INFO_KEYWORDS, intervention_penalty, light_info

__all__ = ["SharedPolicyVecEnv"]


class SharedPolicyVecEnv(VecEnv):
    """Parameter sharing: robot ``j`` of PettingZoo env ``e`` is slot ``e * R + j`` of one SB3 VecEnv.

    SB3 steps every slot every time. A robot that finishes before the others
    ("black death", as in SuperSuit) reports ``done`` with its terminal
    observation, then sees zero observations and zero rewards while the
    others go on (its robot stands still, still an obstacle). When the env's
    episode ends, the slot reports ``done`` a second time, without
    ``is_success`` or ``episode``: the black-death steps form a zero-return
    pseudo-episode that neither bootstraps into nor leaks into the next real
    one. Then every slot of the env restarts. Episode statistics are reported
    Monitor-style (``info["episode"]``) and written to ``monitor_dir``.

    Args:
        env_fns: one factory per PettingZoo env (shielded or not: a ``shields.ParallelSafetyShield``
            puts its report in ``info["shield"]``).
        intervention_penalty: reward -= this x the shield's correction.
        pipeline: ``() -> PolicyPipeline``, called once per slot: each robot's observation -> policy input
            and action in [-1, 1] -> joint velocities (:mod:`cbf_gym.rl.pipeline`, as the single-agent
            :class:`cbf_gym.rl.wrappers.PolicyWrapper` and ``SB3Agent``); default: the env's observation
            as it is and the actions mapped to the joint limits.
        cycle_seeds: evaluation: every reset plays the next of these scenario seeds.
        monitor_dir: episode rows go to ``<monitor_dir>/0.monitor.csv``.
    """

    def __init__(self, env_fns: Sequence[Callable[[], Any]], *, intervention_penalty: float = 0.0,
                 pipeline: Callable[[], PolicyPipeline] = PolicyPipeline,
                 cycle_seeds: Sequence[int] | None = None, monitor_dir: str | None = None) -> None:
        from stable_baselines3.common.monitor import ResultsWriter

        self.envs = [fn() for fn in env_fns]
        base = self.envs[0].unwrapped
        self.names = list(base.possible_agents)
        self.r = len(self.names)
        self.coef = intervention_penalty
        self.cycle = list(cycle_seeds) if cycle_seeds else None
        self.k = 0
        # One pipeline per slot (robot j of env e): with a residual's threat features it tracks that env's humans.
        self.pipelines = [pipeline() for _ in range(len(self.envs) * self.r)]
        obs_space = self.pipelines[0].observation_space(base.observation_space(self.names[0]))
        n_actions = base.action_space(self.names[0]).shape
        super().__init__(len(self.envs) * self.r, obs_space, spaces.Box(-1.0, 1.0, n_actions, np.float32))
        self._obs = np.zeros((self.num_envs,) + obs_space.shape, np.float32)
        self._alive = np.zeros(self.num_envs, dtype=bool)
        self._ret = np.zeros(self.num_envs)
        self._len = np.zeros(self.num_envs, dtype=int)
        self._cost = np.zeros(self.num_envs)
        self._start = time.time()
        self.writer = (ResultsWriter(f"{monitor_dir}/0", header={"t_start": self._start}, extra_keys=INFO_KEYWORDS)
                       if monitor_dir else None)

    def _reset_env(self, e: int, seed: int | None = None) -> None:
        options = None
        if self.cycle is not None:
            options = {"scenario_seed": self.cycle[self.k % len(self.cycle)]}
            self.k += 1
        obs, infos = self.envs[e].reset(seed=seed, options=options)
        for j, a in enumerate(self.names):
            slot = e * self.r + j
            self.pipelines[slot].reset()
            self._obs[slot] = self._observe(slot, obs[a], infos[a])
            self._alive[slot] = True
            self.reset_infos[slot] = light_info(infos[a])
            self._ret[slot] = self._len[slot] = self._cost[slot] = 0

    def _observe(self, slot: int, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.pipelines[slot].observe(obs, info["world"], info["robot_index"])

    def _action(self, slot: int) -> np.ndarray:
        return self.pipelines[slot].action(self._actions[slot])

    def reset(self) -> np.ndarray:
        for e in range(len(self.envs)):
            self._reset_env(e, self._seeds[e * self.r])
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, dtype=np.float32), -1.0, 1.0)

    def step_wait(self):
        rewards = np.zeros(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for e, env in enumerate(self.envs):
            slots = range(e * self.r, (e + 1) * self.r)
            actions = {a: self._action(s) for a, s in zip(self.names, slots) if self._alive[s]}
            obs, rew, term, trunc, inf = env.step(actions)
            for a, s in zip(self.names, slots):
                if a not in obs:  # black death
                    continue
                reward = intervention_penalty(rew[a], inf[a], self.coef)
                rewards[s] = reward
                self._ret[s] += reward
                self._len[s] += 1
                self._cost[s] += inf[a]["cost"]
                infos[s] = light_info(inf[a])
                self._obs[s] = self._observe(s, obs[a], inf[a])
                if term[a] or trunc[a]:
                    dones[s] = True
                    self._alive[s] = False
                    episode = {"r": round(float(self._ret[s]), 6), "l": int(self._len[s]),
                               "t": round(time.time() - self._start, 6)}
                    stats = {"is_success": bool(inf[a]["reached"]), "episode_cost": float(self._cost[s]),
                             "final_goal_distance": float(inf[a]["goal_distance"])}
                    infos[s].update(stats, episode=episode, terminal_observation=self._obs[s].copy())
                    infos[s]["TimeLimit.truncated"] = bool(trunc[a] and not term[a])
                    if self.writer is not None:
                        self.writer.write_row({**episode, **stats})
                    self._obs[s] = 0.0
            if not env.agents:  # the env's episode is over: close the black-death pseudo-episodes, restart
                for s in slots:
                    if not dones[s]:
                        dones[s] = True
                        infos[s] = {"terminal_observation": np.zeros_like(self._obs[s]),
                                    "TimeLimit.truncated": False}
                self._reset_env(e)
        return self._obs.copy(), rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()
        if self.writer is not None:
            self.writer.close()

    # VecEnv's attribute access, by slot (a slot's env is slot // R)
    def _envs_of(self, indices) -> list:
        return [self.envs[s // self.r] for s in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(env.unwrapped, attr_name) for env in self._envs_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for env in self._envs_of(indices):
            setattr(env.unwrapped, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        # the wrapper's method if it has one (like SB3's get_wrapper_attr), else the env's
        return [getattr(env if hasattr(env, method_name) else env.unwrapped, method_name)(*method_args, **method_kwargs)
                for env in self._envs_of(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        # Episode statistics are Monitor-style (info["episode"] at real episode ends only), so SB3's
        # evaluate_policy must count episodes by them, as it does for Monitor-wrapped envs.
        from stable_baselines3.common.monitor import Monitor

        return [wrapper_class is Monitor] * len(self._get_indices(indices))
