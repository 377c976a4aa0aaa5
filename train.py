"""Train a Stable-Baselines3 agent on MobileCBF-v0, with or without the safety shield.

    python train.py --algo ppo --shield threat --timesteps 200000 --out runs/ppo_threat

Reads top to bottom: flags, env factory, model, callbacks, learn, save. Every
hyper-parameter is a flag with its default shown by ``--help``.

Pipeline of one training env (innermost first): ``MobileCBF-v0`` (the
learner drives ``robot_0``; ``robot_1`` follows ``--co-agent``) ->
``SafetyShield`` (``--shield``) -> intervention penalty (``--intervention-
penalty`` x the shield's correction) -> episode statistics (``is_success``,
episode cost) -> actions rescaled to [-1, 1] -> SB3 ``Monitor``.

``--multi-agent`` trains one policy shared by all robots on the PettingZoo
env instead (parameter sharing: every robot is one slot of a VecEnv).

Writes to ``--out``: ``model.zip``, ``config.json``, ``monitor/`` CSVs,
``evaluations.npz`` (EvalCallback on held-out test seeds) and
``learning_curve.png`` (return, success rate and cost rate against steps).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from cbf_gym.config import SHIELD_MODES, WorldConfig
from cbf_gym.scenarios import SCENARIO_NAMES, TEST_SEEDS, TRAIN_SEEDS

ALGOS = ("ppo", "sac")
SHIELDS = ("none",) + SHIELD_MODES


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from shields import DEFAULT_MODE

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--algo", default="ppo", help=f"one of {', '.join(ALGOS)}")
    p.add_argument("--shield", default=DEFAULT_MODE, help=f"one of {', '.join(SHIELDS)}")
    p.add_argument("--timesteps", type=int, default=200_000, help="environment steps of training")
    p.add_argument("--n-envs", type=int, default=2, help="parallel training envs")
    p.add_argument("--vec-env", default="subproc", choices=("subproc", "dummy"), help="SB3 VecEnv class")
    p.add_argument("--seed", type=int, default=0, help="seed of the model and the envs")
    p.add_argument("--scenario", default="random", help=f"one of {', '.join(SCENARIO_NAMES)}; 'random' trains on "
                   f"TRAIN_SEEDS {TRAIN_SEEDS.start}-{TRAIN_SEEDS.stop - 1}")
    p.add_argument("--co-agent", default="paper", help="agent driving the other robots ('none': they stand still)")
    p.add_argument("--max-steps", type=int, default=WorldConfig().max_steps, help="episode limit")
    p.add_argument("--intervention-penalty", type=float, default=0.0, help="reward -= this x shield correction")
    p.add_argument("--multi-agent", action="store_true", help="one policy shared by all robots (PettingZoo env)")
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--n-steps", type=int, default=1024, help="PPO: rollout length per env")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--n-epochs", type=int, default=10, help="PPO: epochs per update")
    p.add_argument("--ent-coef", type=float, default=0.0, help="PPO: entropy coefficient")
    p.add_argument("--buffer-size", type=int, default=200_000, help="SAC: replay buffer")
    p.add_argument("--learning-starts", type=int, default=2_000, help="SAC: random steps before learning")
    p.add_argument("--net", default="256,256", help="hidden layer sizes of policy and value nets")
    p.add_argument("--eval-freq", type=int, default=10_000, help="steps between evaluations (0: none)")
    p.add_argument("--eval-episodes", type=int, default=5, help="held-out TEST_SEEDS episodes per evaluation")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="SB3 progress bar")
    p.add_argument("--out", default=None, help="output folder (default: runs/<algo>_<shield>_<seed>)")
    args = p.parse_args(argv)
    if args.algo not in ALGOS:
        p.error(f"unknown algorithm {args.algo!r}; known: {', '.join(ALGOS)}")
    if args.shield not in SHIELDS:
        p.error(f"unknown shield {args.shield!r}; known: {', '.join(SHIELDS)}")
    if args.scenario not in SCENARIO_NAMES:
        p.error(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIO_NAMES)}")
    if args.out is None:
        args.out = f"runs/{args.algo}_{args.shield}_{args.seed}"
    return args


class InterventionPenalty(gym.Wrapper):
    """reward -= coef x the shield's correction (``info["shield"]["correction"]``)."""

    def __init__(self, env: gym.Env, coef: float) -> None:
        super().__init__(env)
        self.coef = coef

    def step(self, action):
        obs, reward, term, trunc, info = self.env.step(action)
        if self.coef and "shield" in info:
            reward -= self.coef * info["shield"]["correction"]
        return obs, reward, term, trunc, info


class EpisodeStats(gym.Wrapper):
    """Adds ``is_success`` (for SB3), ``episode_cost`` and ``episode_unsafe_actions`` at episode end."""

    def reset(self, **kwargs):
        self.cost = 0.0
        self.unsafe = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, term, trunc, info = self.env.step(action)
        self.cost += info.get("cost", 0.0)
        info = dict(info)
        info.pop("world", None)  # keep SB3's buffers and subprocess pipes light
        info.pop("co_agents", None)
        if term or trunc:
            info["is_success"] = bool(info.get("reached", False))
            info["episode_cost"] = self.cost
        return obs, reward, term, trunc, info


def make_env(args: argparse.Namespace, rank: int, seeds: range | list[int], monitor_dir: str | None):
    """Factory of one training (or evaluation) env."""

    def _init() -> gym.Env:
        from gymnasium.wrappers import RescaleAction
        from stable_baselines3.common.monitor import Monitor

        from shields import SafetyShield

        co = None if args.co_agent == "none" else args.co_agent
        env = gym.make("MobileCBF-v0", co_agent=co, scenario=args.scenario, scenario_seeds=seeds,
                       world_config=WorldConfig(max_steps=args.max_steps), disable_env_checker=True)
        if args.shield != "none":
            env = SafetyShield(env, mode=args.shield)
            env = InterventionPenalty(env, args.intervention_penalty)
        env = EpisodeStats(env)
        env = RescaleAction(env, -1.0, 1.0)
        env = Monitor(env, f"{monitor_dir}/{rank}" if monitor_dir else None,
                      info_keywords=("is_success", "episode_cost"))
        env.reset(seed=args.seed * 1000 + rank)
        return env

    return _init


def make_vec_env(args: argparse.Namespace, n: int, seeds, monitor_dir: str | None, rank0: int = 0):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [make_env(args, rank0 + k, seeds, monitor_dir) for k in range(n)]
    if args.multi_agent:
        return SharedPolicyVecEnv(args, n, seeds, rank0)
    if args.vec_env == "subproc" and n > 1:
        return SubprocVecEnv(fns, start_method="spawn")
    return DummyVecEnv(fns)


class SharedPolicyVecEnv(VecEnv):
    """Parameter sharing: every robot of ``n`` PettingZoo envs is one slot of an SB3 VecEnv.

    A robot that finishes before the others reports ``done`` once, then
    "black death" (zero observation, zero reward) until its env's episode
    ends and every slot of the env restarts.
    """

    def __init__(self, args, n, seeds, rank0):
        from gymnasium import spaces

        from envs.mobile_cbf_v0 import parallel_env
        from shields import ParallelSafetyShield

        cfg = WorldConfig(max_steps=args.max_steps)
        self.envs = []
        for k in range(n):
            env = parallel_env(scenario=args.scenario, scenario_seeds=seeds, world_config=cfg)
            if args.shield != "none":
                env = ParallelSafetyShield(env, mode=args.shield)
            self.envs.append(env)
        base = self.envs[0].unwrapped
        self.names = list(base.possible_agents)
        self.limits = base.limits
        self.seed0 = args.seed * 1000 + rank0
        self.coef = args.intervention_penalty
        self.episode = 0
        obs_space = base.observation_space(self.names[0])
        super().__init__(n * len(self.names), obs_space, spaces.Box(-1.0, 1.0, (self.limits.size,), np.float32))
        self._obs = np.zeros((self.num_envs,) + obs_space.shape, np.float32)
        self._ret = np.zeros(self.num_envs)
        self._len = np.zeros(self.num_envs, dtype=int)
        self._cost = np.zeros(self.num_envs)

    def _reset_env(self, e):
        obs, _ = self.envs[e].reset(seed=self.seed0 + self.episode)
        self.episode += 1
        for j, a in enumerate(self.names):
            self._obs[e * len(self.names) + j] = obs[a]

    def reset(self):
        for e in range(len(self.envs)):
            self._reset_env(e)
        return self._obs.copy()

    def step_async(self, actions):
        self._actions = np.asarray(actions)

    def step_wait(self):
        r_n = len(self.names)
        rewards = np.zeros(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos = [{} for _ in range(self.num_envs)]
        for e, env in enumerate(self.envs):
            acts = {a: np.clip(self._actions[e * r_n + j], -1, 1) * self.limits
                    for j, a in enumerate(self.names) if a in env.agents}
            obs, rew, term, trunc, inf = env.step(acts)
            for j, a in enumerate(self.names):
                slot = e * r_n + j
                if a not in obs:
                    self._obs[slot] = 0.0
                    continue
                reward = rew[a]
                if self.coef and "shield" in inf[a]:
                    reward -= self.coef * inf[a]["shield"]["correction"]
                rewards[slot] = reward
                self._obs[slot] = obs[a]
                self._ret[slot] += reward
                self._len[slot] += 1
                self._cost[slot] += inf[a]["cost"]
                if term[a] or trunc[a]:
                    dones[slot] = True
                    infos[slot] = {"terminal_observation": obs[a].copy(), "is_success": inf[a]["reached"],
                                   "TimeLimit.truncated": bool(trunc[a] and not term[a]),
                                   "episode": {"r": self._ret[slot], "l": int(self._len[slot]), "t": 0.0},
                                   "episode_cost": self._cost[slot]}
                    self._ret[slot] = self._len[slot] = self._cost[slot] = 0
            if not env.agents:
                self._reset_env(e)
        return self._obs.copy(), rewards, dones, infos

    def close(self):
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.envs[0].unwrapped, attr_name, None)] * len(self._idx(indices))

    def set_attr(self, attr_name, value, indices=None):
        pass

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [None] * len(self._idx(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._idx(indices))

    def _idx(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)


def build_model(args: argparse.Namespace, env):
    from stable_baselines3 import PPO, SAC

    net = [int(x) for x in args.net.split(",") if x]
    tb = None
    try:
        import tensorboard  # noqa: F401

        tb = str(Path(args.out) / "tb")
    except ImportError:
        pass
    common = dict(learning_rate=args.learning_rate, gamma=args.gamma, seed=args.seed, verbose=0,
                  tensorboard_log=tb, device="cpu")
    if args.algo == "ppo":
        return PPO("MlpPolicy", env, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs,
                   ent_coef=args.ent_coef, policy_kwargs=dict(net_arch=dict(pi=net, vf=net)), **common)
    return SAC("MlpPolicy", env, buffer_size=args.buffer_size, batch_size=args.batch_size,
               learning_starts=args.learning_starts, policy_kwargs=dict(net_arch=net), **common)


def plot_learning_curve(out: Path) -> Path:
    """Return, success rate and cost rate against steps, from the monitor CSVs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from stable_baselines3.common.monitor import load_results

    df = load_results(str(out / "monitor")).sort_values("t")
    steps = df["l"].cumsum().to_numpy()
    window = max(1, len(df) // 20)
    smooth = lambda s: s.rolling(window, min_periods=1).mean().to_numpy()  # noqa: E731
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(steps, smooth(df["r"]))
    axes[0].set_title("episode return")
    axes[1].plot(steps, smooth(df["is_success"].astype(float)))
    axes[1].set_title("success rate")
    axes[2].plot(steps, smooth(df["episode_cost"] / df["l"]))
    axes[2].set_title("cost rate (steps below D_min / steps)")
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "learning_curve.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    from stable_baselines3.common.callbacks import EvalCallback

    out = Path(args.out)
    (out / "monitor").mkdir(parents=True, exist_ok=True)
    env = make_vec_env(args, args.n_envs, TRAIN_SEEDS if args.scenario == "random" else [0], str(out / "monitor"))
    model = build_model(args, env)
    callbacks = []
    if args.eval_freq > 0:
        eval_env = make_vec_env(argparse.Namespace(**{**vars(args), "vec_env": "dummy"}), 1,
                                TEST_SEEDS if args.scenario == "random" else [0], None, rank0=10_000)
        callbacks.append(EvalCallback(eval_env, n_eval_episodes=args.eval_episodes,
                                      eval_freq=max(1, args.eval_freq // args.n_envs), log_path=str(out),
                                      best_model_save_path=None, deterministic=True, verbose=0))
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=callbacks or None, progress_bar=args.progress)
    wall = time.perf_counter() - start
    model.save(str(out / "model.zip"))
    config = {**vars(args), "wall_time_s": wall, "steps_per_second": args.timesteps / wall,
              "observation_shape": list(env.observation_space.shape), "action": "normalised to [-1, 1]"}
    (out / "config.json").write_text(json.dumps(config, indent=1))
    env.close()
    if not args.multi_agent:
        plot_learning_curve(out)
    print(f"saved {out / 'model.zip'} ({args.timesteps} steps in {wall:.0f} s, {args.timesteps / wall:.0f} steps/s)")
    return config


if __name__ == "__main__":
    main()
