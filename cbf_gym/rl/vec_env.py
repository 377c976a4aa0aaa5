"""SB3 VecEnvs that use every core: :class:`HybridVecEnv` (single-agent envs) and
:class:`SharedPolicyVecEnv` (one policy shared by all robots of PettingZoo envs, parameter sharing).

Both step their first ``in_process`` envs in this process and each other env in a worker process of its
own (:mod:`cbf_gym.rl.workers`), all at once: ``in_process=1`` (the default) keeps this process's core
busy during the step, ``0`` is SB3's ``SubprocVecEnv``, ``len(env_fns)`` its ``DummyVecEnv``. The
transitions do not depend on it. Why not SuperSuit's ``black_death_v3`` + ``pettingzoo_env_to_vec_env_v1``
for parameter sharing: ``docs/design.md`` ("Parameter sharing") and ``benchmarks/bench_supersuit.py``.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from cbf_gym.rl.pipeline import PolicyPipeline
from cbf_gym.rl.workers import InProcess, hosts
from cbf_gym.rl.wrappers import INFO_KEYWORDS, intervention_penalty, light_info

__all__ = ["IN_PROCESS", "HybridVecEnv", "SharedPolicyVecEnv"]

#: ``train.py --vec-env``: how many of ``n`` envs a vector env steps in this process.
IN_PROCESS: dict[str, Callable[[int], int]] = {"hybrid": lambda n: 1, "subproc": lambda n: 0, "dummy": lambda n: n}


class _GymSlot:
    """One Gymnasium env as a VecEnv slot, with SB3's step semantics: a finished episode's last
    observation goes to ``info["terminal_observation"]`` and the env restarts at once."""

    def __init__(self, env_fn: Callable[[], gym.Env]) -> None:
        self.env = env_fn()

    def spaces(self) -> tuple[spaces.Space, spaces.Space]:
        return self.env.observation_space, self.env.action_space

    def reset(self, seed: int | None, options: dict | None):
        return self.env.reset(seed=seed, **({"options": options} if options else {}))

    def step(self, action: np.ndarray):
        obs, reward, terminated, truncated, info = self.env.step(action)
        done = terminated or truncated
        info["TimeLimit.truncated"] = truncated and not terminated
        reset_info = None
        if done:
            info["terminal_observation"] = obs
            obs, reset_info = self.env.reset()
        return obs, reward, done, info, reset_info

    def get_attr(self, name: str) -> Any:
        return self.env.get_wrapper_attr(name)

    def set_attr(self, name: str, value: Any) -> None:
        setattr(self.env, name, value)

    def env_method(self, name: str, args: tuple, kwargs: dict) -> Any:
        return self.env.get_wrapper_attr(name)(*args, **kwargs)

    def is_wrapped(self, wrapper_class: type) -> bool:
        from stable_baselines3.common.env_util import is_wrapped

        return is_wrapped(self.env, wrapper_class)

    def render(self) -> Any:
        return self.env.render()

    def run(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(self, *args)`` where this slot lives (``fn`` importable: it goes by name to a worker)."""
        return fn(self, *args)

    def vec_env(self, monitor_file: str | None, start: float) -> VecEnv:
        """This env as a one-env VecEnv of the same step semantics, where it lives (a sampler's; the env's
        own Monitor writes its episodes)."""
        return _OneSlot(self)

    def close(self) -> None:
        self.env.close()


class _OneSlot(VecEnv):
    """One :class:`_GymSlot` as a one-env VecEnv, stepped where the slot lives."""

    def __init__(self, slot: _GymSlot) -> None:
        self.slot = slot
        self._action = None
        super().__init__(1, *slot.spaces())

    def reset(self):
        obs, self.reset_infos[0] = self.slot.reset(None, None)
        return obs[None]

    def step_async(self, actions: np.ndarray) -> None:
        self._action = actions[0]

    def step_wait(self):
        obs, reward, done, info, reset_info = self.slot.step(self._action)
        if reset_info is not None:
            self.reset_infos[0] = reset_info
        return obs[None], np.array([reward]), np.array([done]), [info]

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [self.slot.get_attr(attr_name)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        self.slot.set_attr(attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [self.slot.env_method(method_name, method_args, method_kwargs)]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        return [self.slot.is_wrapped(wrapper_class)]


class _HostedEnvs:
    """VecEnv attribute access through the hosts: each call once per host, the answers per slot."""

    hosts: list

    def _host(self, slot: int):
        return self.hosts[slot]

    def _each(self, method: str, indices, *args: Any) -> list[Any]:
        chosen = [self._host(s) for s in self._get_indices(indices)]
        for h in dict.fromkeys(chosen):
            h.call_async(method, *args)
        values = {h: h.result() for h in dict.fromkeys(chosen)}
        return [values[h] for h in chosen]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return self._each("get_attr", indices, attr_name)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        self._each("set_attr", indices, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return self._each("env_method", indices, method_name, method_args, method_kwargs)

    def run_each(self, fn: Callable[..., Any], args: Sequence[tuple]) -> list[Any]:
        """``fn(host_object, *args[e])`` on every host ``e`` at once (the workers start first, this process's
        hosts run while they work); the values in host order. :mod:`cbf_gym.rl.sampling` runs its rollouts so."""
        for h, a in zip(self.hosts, args, strict=True):
            h.call_async("run", fn, *a)
        return [h.result() for h in self.hosts]


class HybridVecEnv(_HostedEnvs, VecEnv):
    """SB3's vector env semantics (auto-reset, ``terminal_observation``, ``TimeLimit.truncated``, seeds and
    options at the next reset), the first ``in_process`` envs stepped here and the others in workers.

    Args:
        env_fns: one factory per env (picklable with cloudpickle when it goes to a worker), Box observations.
        in_process: envs stepped in this process (default 1: on two cores, two envs step side by side).
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], in_process: int = 1) -> None:
        self.hosts = hosts([functools.partial(_GymSlot, fn) for fn in env_fns], in_process)
        observation_space, action_space = self.hosts[0].call("spaces")
        if not isinstance(observation_space, spaces.Box):
            self.close()
            raise ValueError(f"HybridVecEnv stacks Box observations; got {observation_space}")
        super().__init__(len(env_fns), observation_space, action_space)

    def reset(self):
        for h, seed, options in zip(self.hosts, self._seeds, self._options):
            h.call_async("reset", seed, options or None)
        obs = []
        for i, h in enumerate(self.hosts):
            o, self.reset_infos[i] = h.result()
            obs.append(o)
        self._reset_seeds()
        self._reset_options()
        return np.stack(obs)

    def step_async(self, actions: np.ndarray) -> None:
        for h, a in zip(self.hosts, actions):
            h.call_async("step", a)

    def step_wait(self):
        obs, rewards, dones, infos = [], [], [], []
        for i, h in enumerate(self.hosts):
            o, reward, done, info, reset_info = h.result()
            if reset_info is not None:
                self.reset_infos[i] = reset_info
            obs.append(o)
            rewards.append(reward)
            dones.append(done)
            infos.append(info)
        # as SubprocVecEnv returns them (DummyVecEnv casts the rewards to float32)
        return np.stack(obs), np.stack(rewards), np.stack(dones), infos

    def close(self) -> None:
        for h in self.hosts:
            h.close()

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        return self._each("is_wrapped", indices, wrapper_class)

    def get_images(self) -> list[Any]:
        return self._each("render", None)


class SharedPolicyVecEnv(_HostedEnvs, VecEnv):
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
        in_process: PettingZoo envs stepped in this process, the others in a worker each (default 1).
    """

    def __init__(self, env_fns: Sequence[Callable[[], Any]], *, intervention_penalty: float = 0.0,
                 pipeline: Callable[[], PolicyPipeline] = PolicyPipeline,
                 cycle_seeds: Sequence[int] | None = None, monitor_dir: str | None = None,
                 in_process: int = 1) -> None:
        slots = [functools.partial(_RobotSlots, fn, pipeline, intervention_penalty) for fn in env_fns]
        self._setup(hosts(slots, in_process), cycle_seeds, monitor_dir and f"{monitor_dir}/0", time.time())

    @classmethod
    def of(cls, slots: _RobotSlots, monitor_file: str | None, start: float) -> SharedPolicyVecEnv:
        """The vector env of one env's robot slots, stepped where they live (a sampler's,
        :mod:`cbf_gym.rl.sampling`): the same bookkeeping, its episodes to ``monitor_file``, times from ``start``."""
        self = cls.__new__(cls)
        self._setup([InProcess.holding(slots)], None, monitor_file, start)
        return self

    def _setup(self, hosted: list, cycle_seeds, monitor_file: str | None, start: float) -> None:
        from stable_baselines3.common.monitor import ResultsWriter

        self.hosts = hosted
        self.monitor_file = monitor_file
        self.names, obs_space, n_actions = self.hosts[0].call("spaces")
        self.r = len(self.names)
        self.cycle = list(cycle_seeds) if cycle_seeds else None
        self.k = 0
        super().__init__(len(self.hosts) * self.r, obs_space, spaces.Box(-1.0, 1.0, n_actions, np.float32))
        self._obs = np.zeros((self.num_envs,) + obs_space.shape, np.float32)
        self._alive = np.zeros(self.num_envs, dtype=bool)
        self._ret = np.zeros(self.num_envs)
        self._len = np.zeros(self.num_envs, dtype=int)
        self._cost = np.zeros(self.num_envs)
        self._start = start
        self.writer = (ResultsWriter(monitor_file, header={"t_start": self._start}, extra_keys=INFO_KEYWORDS)
                       if monitor_file else None)

    def restart(self) -> None:
        """Every slot alive at the start of its episode (its env was just reset by another vector env)."""
        self._start_episodes(slice(None), 0.0)

    def _start_episodes(self, slots: slice, obs) -> None:
        self._obs[slots] = obs
        self._alive[slots] = True
        self._ret[slots] = self._len[slots] = self._cost[slots] = 0

    @property
    def pipelines(self) -> list[PolicyPipeline]:
        """The pipelines of the slots stepped in this process (slot order)."""
        return [p for h in self.hosts if isinstance(h, InProcess) for p in h.obj.pipelines]

    def _reset_envs(self, envs: Sequence[int], seeds: Sequence[int | None]) -> None:
        for e, seed in zip(envs, seeds):
            options = None
            if self.cycle is not None:
                options = {"scenario_seed": self.cycle[self.k % len(self.cycle)]}
                self.k += 1
            self.hosts[e].call_async("reset", seed, options)
        for e in envs:
            obs, infos = self.hosts[e].result()
            slots = slice(e * self.r, (e + 1) * self.r)
            self._start_episodes(slots, obs)
            self.reset_infos[slots] = infos

    def reset(self) -> np.ndarray:
        self._reset_envs(range(len(self.hosts)), [self._seeds[e * self.r] for e in range(len(self.hosts))])
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.clip(np.asarray(actions, dtype=np.float32), -1.0, 1.0)
        for e, h in enumerate(self.hosts):
            slots = slice(e * self.r, (e + 1) * self.r)
            h.call_async("step", actions[slots], self._alive[slots].copy())

    def step_wait(self):
        rewards = np.zeros(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        over = []
        for e, h in enumerate(self.hosts):
            stepped, obs, rew, term, trunc, inf, env_over = h.result()
            for j in range(self.r):
                s = e * self.r + j
                if not stepped[j]:  # black death
                    continue
                rewards[s] = rew[j]
                self._ret[s] += rew[j]
                self._len[s] += 1
                self._cost[s] += inf[j]["cost"]
                infos[s] = inf[j]
                self._obs[s] = obs[j]
                if term[j] or trunc[j]:
                    dones[s] = True
                    self._alive[s] = False
                    episode = {"r": round(float(self._ret[s]), 6), "l": int(self._len[s]),
                               "t": round(time.time() - self._start, 6)}
                    stats = {"is_success": bool(inf[j]["reached"]), "episode_cost": float(self._cost[s]),
                             "final_goal_distance": float(inf[j]["goal_distance"])}
                    infos[s].update(stats, episode=episode, terminal_observation=self._obs[s].copy())
                    infos[s]["TimeLimit.truncated"] = bool(trunc[j] and not term[j])
                    if self.writer is not None:
                        self.writer.write_row({**episode, **stats})
                    self._obs[s] = 0.0
            if env_over:  # the env's episode is over: close the black-death pseudo-episodes, restart
                for s in range(e * self.r, (e + 1) * self.r):
                    if not dones[s]:
                        dones[s] = True
                        infos[s] = {"terminal_observation": np.zeros_like(self._obs[s]),
                                    "TimeLimit.truncated": False}
                over.append(e)
        if over:
            self._reset_envs(over, [None] * len(over))
        return self._obs.copy(), rewards, dones, infos

    def close(self) -> None:
        for h in self.hosts:
            h.close()
        if self.writer is not None:
            self.writer.close()

    def _host(self, slot: int):  # a slot's env is slot // R
        return self.hosts[slot // self.r]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        # Episode statistics are Monitor-style (info["episode"] at real episode ends only), so SB3's
        # evaluate_policy must count episodes by them, as it does for Monitor-wrapped envs.
        from stable_baselines3.common.monitor import Monitor

        return [wrapper_class is Monitor] * len(self._get_indices(indices))


class _RobotSlots:
    """One PettingZoo env and a policy pipeline per robot: the env's ``R`` slots of a :class:`SharedPolicyVecEnv`.

    It steps the robots still alive and hands back, per robot, the policy's input, the reward (with the
    intervention penalty) and a light ``info``; the episode bookkeeping stays with the vector env.
    """

    def __init__(self, env_fn: Callable[[], Any], pipeline: Callable[[], PolicyPipeline], coef: float) -> None:
        self.env = env_fn()
        self.names = list(self.env.unwrapped.possible_agents)
        # One pipeline per slot (robot j of env e): with a residual's threat features it tracks that env's humans.
        self.pipelines = [pipeline() for _ in self.names]
        self.coef = coef

    def spaces(self):
        base = self.env.unwrapped
        return (self.names, self.pipelines[0].observation_space(base.observation_space(self.names[0])),
                base.action_space(self.names[0]).shape)

    def _observe(self, j: int, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.pipelines[j].observe(obs, info["world"], info["robot_index"])

    def reset(self, seed: int | None, options: dict | None):
        obs, infos = self.env.reset(seed=seed, options=options)
        for p in self.pipelines:
            p.reset()
        return (np.stack([self._observe(j, obs[a], infos[a]) for j, a in enumerate(self.names)]),
                [light_info(infos[a]) for a in self.names])

    def step(self, actions: np.ndarray, alive: np.ndarray):
        act = {a: self.pipelines[j].action(actions[j]) for j, a in enumerate(self.names) if alive[j]}
        obs, rew, term, trunc, inf = self.env.step(act)
        stepped = [a in obs for a in self.names]
        out = [None] * len(self.names)
        rewards = [0.0] * len(self.names)
        infos: list[dict[str, Any] | None] = [None] * len(self.names)
        for j, a in enumerate(self.names):
            if stepped[j]:
                rewards[j] = intervention_penalty(rew[a], inf[a], self.coef)
                infos[j] = light_info(inf[a])
                out[j] = self._observe(j, obs[a], inf[a])
        return (stepped, out, rewards, [term.get(a, False) for a in self.names],
                [trunc.get(a, False) for a in self.names], infos, not self.env.agents)

    def get_attr(self, name: str) -> Any:
        return getattr(self.env.unwrapped, name)

    def set_attr(self, name: str, value: Any) -> None:
        setattr(self.env.unwrapped, name, value)

    def run(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(self, *args)`` where these slots live (``fn`` importable: it goes by name to a worker)."""
        return fn(self, *args)

    def vec_env(self, monitor_file: str | None, start: float) -> VecEnv:
        """These slots as a :class:`SharedPolicyVecEnv` of their own, where they live (a sampler's)."""
        return SharedPolicyVecEnv.of(self, monitor_file, start)

    def env_method(self, name: str, args: tuple, kwargs: dict) -> Any:
        # the wrapper's method if it has one (like SB3's get_wrapper_attr), else the env's
        env = self.env if hasattr(self.env, name) else self.env.unwrapped
        return getattr(env, name)(*args, **kwargs)

    def close(self) -> None:
        self.env.close()
