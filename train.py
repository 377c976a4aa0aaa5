"""Train a Stable-Baselines3 agent on MobileCBF-v0, with or without the safety shield.

    python train.py --algo ppo --timesteps 300000 --out runs/ppo_shielded      # shield: shields.DEFAULT_MODE
    python train.py --algo sac --shield none --multi-agent --out runs/sac_shared

The reference runs behind ``models/`` (settings, throughput, results): ``docs/rl.md``.

Reads top to bottom: flags, env pipeline, multi-agent VecEnv, callbacks, model,
outputs, ``main``. Every hyper-parameter is a flag; ``--help`` shows its default.

Pipeline of one training env (innermost first):

1. ``MobileCBF-v0``: the learner drives ``robot_0``; the other robot follows
   ``--co-agent`` (``none``: it stands still);
2. ``SafetyShield`` (``--shield``, default :data:`shields.DEFAULT_MODE`): the
   policy's action is projected through the DCBF QP before it reaches the world;
3. ``InterventionPenalty``: reward -= ``--intervention-penalty`` x the shield's correction
   :math:`\\|W(\\nu - \\nu_{ref})\\|`;
4. with ``--residual RHO``, ``ResidualNominal``: the policy's action in [-1, 1] is a
   correction of RHO x the limits added to the nominal controller's action
   (eqs. 5-7), and the observation carries the nominal action and, with
   ``--threat-features``, the shield's view of the closest obstacle per robot
   object (:mod:`cbf_gym.residual`);
5. ``EpisodeStats``: ``is_success``, ``episode_cost``, ``final_goal_distance``; drops the heavy
   ``info["world"]`` and keeps ``applied_action`` (what the world applied); then, without
   ``--residual``, ``RescaleAction``: the policy acts in [-1, 1], mapped to the joint limits;
6. SB3 ``Monitor`` (episode return, length, success, cost to ``monitor/*.csv``);

then the VecEnv (``DummyVecEnv``, or ``SubprocVecEnv`` for ``--n-envs`` > 1)
and ``VecNormalize`` (observations, ``--normalize-obs``; training rewards,
``--normalize-reward``).

``--multi-agent`` trains one policy shared by all robots on the PettingZoo
env instead (parameter sharing, :class:`SharedPolicyVecEnv`).

``--human-curriculum START,END`` (:class:`HumanCurriculum`): the training
scenarios have no humans until step START, then one more every (END - START) / 8
steps, all from END on. The observation statistics are then fitted once on the
uncapped scenarios and fixed (:func:`fit_observation_statistics`).

Writes to ``--out``: ``model.zip``, ``obs_norm.npz`` (observation mean and
variance; :class:`agents.sb3_agent.SB3Agent` applies them), ``config.json``
(the flags, throughput, wall time, the shield audit), ``monitor/*.monitor.csv``,
``progress.csv`` (SB3's logger; TensorBoard files too when it is installed),
``evaluations.npz`` and ``evaluations_safety.npz`` (EvalCallback on held-out
``TEST_SEEDS``) and ``learning_curve.png`` (return, success rate, cost rate and
final goal distance against steps).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from cbf_gym.config import SHIELD_MODES, RewardConfig, WorldConfig
from cbf_gym.residual import ResidualController
from cbf_gym.scenarios import MAX_RANDOM_HUMANS, SCENARIO_NAMES, TEST_SEEDS, TRAIN_SEEDS
from envs.mobile_cbf_v0 import hide_humans

ALGOS = ("ppo", "sac")
SHIELDS = ("none",) + SHIELD_MODES
INFO_KEYWORDS = ("is_success", "episode_cost", "final_goal_distance")  # extra Monitor columns


# ---------------------------------------------------------------------------------------------- flags
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from shields import DEFAULT_MODE

    reward, world = RewardConfig(), WorldConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--algo", default="ppo", help=f"one of {', '.join(ALGOS)}")
    p.add_argument("--shield", default=DEFAULT_MODE, help=f"one of {', '.join(SHIELDS)}")
    p.add_argument("--timesteps", type=int, default=300_000,
                   help="env steps of training (robot steps with --multi-agent)")
    p.add_argument("--n-envs", type=int, default=1, help="parallel training envs")
    p.add_argument("--vec-env", default="subproc", choices=("subproc", "dummy"),
                   help="VecEnv class when --n-envs > 1")
    p.add_argument("--seed", type=int, default=0, help="seed of the model and the envs")
    p.add_argument("--scenario", default="random",
                   help=f"one of {', '.join(SCENARIO_NAMES)}; 'random' trains on TRAIN_SEEDS "
                        f"{TRAIN_SEEDS.start}-{TRAIN_SEEDS.stop - 1}")
    p.add_argument("--co-agent", default="paper", help="agent driving the other robots ('none': they stand still)")
    p.add_argument("--multi-agent", action="store_true",
                   help="one policy shared by all robots (PettingZoo env; --co-agent and --vec-env do not apply)")
    # the task (WorldConfig / RewardConfig fields)
    p.add_argument("--max-steps", type=int, default=world.max_steps, help="episode limit (steps)")
    p.add_argument("--goal-tolerance", type=float, default=world.goal_tolerance, help="success radius (m)")
    p.add_argument("--reward-progress", type=float, default=reward.progress, help="per metre of goal distance gained")
    p.add_argument("--reward-precision", type=float, default=reward.precision,
                   help="per unit of log(goal distance + goal tolerance) gained (0: off)")
    p.add_argument("--reward-success", type=float, default=reward.success, help="once, on reaching the target")
    p.add_argument("--reward-collision", type=float, default=reward.collision, help="on a ground-truth contact")
    p.add_argument("--reward-cost", type=float, default=reward.cost, help="per step closer than D_min to a human")
    p.add_argument("--reward-time", type=float, default=reward.time, help="per step")
    p.add_argument("--intervention-penalty", type=float, default=0.0, help="reward -= this x shield correction")
    p.add_argument("--residual", type=float, default=0.0,
                   help="residual policy: action = nominal controller (eq. 7) + this x policy action x limits "
                        "(0: the policy's action is the whole action)")
    p.add_argument("--threat-features", action="store_true",
                   help="with --residual: the observation also carries, per robot object, the closest obstacle "
                        "as the shield sees it (distance, normal, distance rate, threat index; cbf_gym.residual)")
    p.add_argument("--residual-fade", type=float, default=0.5,
                   help="with --residual: the correction fades linearly to 0 within this distance (m) of the "
                        "target, so the nominal controller settles the last centimetres (0: no fade)")
    # the humans in training
    p.add_argument("--observe-humans", action=argparse.BooleanOptionalAction, default=True,
                   help="the policy sees the humans; --no-observe-humans hides them (leaving them to the shield)")
    p.add_argument("--human-cap", type=int, default=None,
                   help="random training scenarios keep at most this many humans (0: none, the reaching task "
                        "alone; default: all)")
    p.add_argument("--human-curriculum", default="",
                   help="START,END: no humans until step START, then one more every (END-START)/8 steps, "
                        "all from END ('': off)")
    p.add_argument("--obs-stats-steps", type=int, default=20_000,
                   help="with --human-curriculum or --human-cap: robot steps of random actions on uncapped "
                        "scenarios that fit the observation statistics, which then stay fixed")
    # the learner
    p.add_argument("--normalize-obs", action=argparse.BooleanOptionalAction, default=True,
                   help="running mean/variance normalisation of observations (VecNormalize)")
    p.add_argument("--normalize-reward", action=argparse.BooleanOptionalAction, default=True,
                   help="training rewards scaled by the running std of the return (VecNormalize)")
    p.add_argument("--net", default="128,128", help="hidden layer sizes of the policy and value nets")
    p.add_argument("--learning-rate", type=float, default=3e-4, help="Adam step size")
    p.add_argument("--gamma", type=float, default=0.99, help="discount")
    p.add_argument("--batch-size", type=int, default=256, help="minibatch size")
    p.add_argument("--n-steps", type=int, default=2048, help="PPO: rollout length per env")
    p.add_argument("--n-epochs", type=int, default=10, help="PPO: epochs per update")
    p.add_argument("--gae-lambda", type=float, default=0.95, help="PPO: GAE lambda")
    p.add_argument("--clip-range", type=float, default=0.2, help="PPO: policy clip range")
    p.add_argument("--ent-coef", type=float, default=0.0, help="PPO: entropy coefficient")
    p.add_argument("--log-std-init", type=float, default=-1.0,
                   help="initial log std of the Gaussian policy (PPO; SAC with --use-sde)")
    p.add_argument("--target-kl", type=float, default=0.03, help="PPO: stop an update's epochs past this KL (0: never)")
    p.add_argument("--max-grad-norm", type=float, default=0.5, help="gradient clipping (PPO)")
    p.add_argument("--buffer-size", type=int, default=100_000, help="SAC: replay buffer (transitions)")
    p.add_argument("--learning-starts", type=int, default=5_000, help="SAC: random steps before learning")
    p.add_argument("--train-freq", type=int, default=1, help="SAC: env steps between updates")
    p.add_argument("--gradient-steps", type=int, default=1, help="SAC: gradient steps per update")
    p.add_argument("--tau", type=float, default=0.005, help="SAC: target network update rate")
    p.add_argument("--sac-ent-coef", default="auto",
                   help="SAC: entropy coefficient, a number or 'auto' / 'auto_<initial value>' (learned)")
    p.add_argument("--use-sde", action="store_true",
                   help="SAC: state-dependent exploration, starting at --log-std-init (a residual policy then "
                        "starts near the nominal controller instead of at std 1)")
    # evaluation, output, machine
    p.add_argument("--eval-freq", type=int, default=20_000, help="env steps between evaluations (0: none)")
    p.add_argument("--eval-episodes", type=int, default=10,
                   help="episodes per evaluation, on the last TEST_SEEDS (disjoint from evaluate.py's test:N)")
    p.add_argument("--init-model", default="",
                   help="start from this model's weights (a model.zip of the same algorithm, net and spaces) and "
                        "its observation statistics; '': a new model")
    p.add_argument("--checkpoint-freq", type=int, default=100_000,
                   help="env steps between saves of model, statistics and config (0: only at the end)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="progress bar")
    p.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads (the machine is shared)")
    p.add_argument("--verbose", type=int, default=0, help="SB3 verbosity (1: training stats on stdout)")
    p.add_argument("--out", default=None, help="output folder (default: runs/<algo>_<shield>_<seed>)")
    args = p.parse_args(argv)

    if args.algo not in ALGOS:
        p.error(f"unknown algorithm {args.algo!r}; known: {', '.join(ALGOS)}")
    if args.shield not in SHIELDS:
        p.error(f"unknown shield {args.shield!r}; known: {', '.join(SHIELDS)}")
    if args.scenario not in SCENARIO_NAMES:
        p.error(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIO_NAMES)}")
    if args.co_agent != "none":
        from agents import make_agent

        try:
            make_agent(args.co_agent)
        except ValueError as exc:
            p.error(f"--co-agent: {exc}")
    if args.checkpoint_freq < 0:
        p.error("--checkpoint-freq must be >= 0 (0: save only at the end)")
    if args.init_model:
        path = Path(args.init_model)
        path = path / "model.zip" if path.is_dir() else path
        if not path.is_file():
            p.error(f"--init-model: model file not found: {path}")
        args.init_model = str(path)
    if args.human_cap is not None:
        if args.human_cap < 0:
            p.error(f"--human-cap {args.human_cap}: must be >= 0")
        if args.human_curriculum:
            p.error("--human-cap and --human-curriculum both set the training humans; give one")
        if args.scenario != "random":
            p.error(f"--human-cap needs --scenario random (scenario {args.scenario!r} is fixed)")
    if args.human_curriculum:
        try:
            start, end = (int(v) for v in args.human_curriculum.split(","))
        except ValueError:
            start = end = -1
        if not 0 <= start < end:
            p.error(f"--human-curriculum {args.human_curriculum!r}: START,END with 0 <= START < END, "
                    "e.g. 300000,900000")
        args.human_curriculum = (start, end)
        if args.scenario != "random":
            p.error(f"--human-curriculum needs --scenario random (scenario {args.scenario!r} is fixed)")
    if fixed_observation_statistics(args) and args.obs_stats_steps < 1:
        p.error("--obs-stats-steps must be >= 1 with --human-curriculum or --human-cap and --normalize-obs")
    for name in ("timesteps", "n_envs", "max_steps", "batch_size", "n_steps", "eval_episodes", "torch_threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if not (math.isfinite(args.residual) and args.residual >= 0):
        p.error(f"--residual {args.residual!r} must be a finite number >= 0 (0: no residual)")
    if args.threat_features and not args.residual:
        p.error("--threat-features needs --residual (the features come with the residual's observation)")
    if args.threat_features and not args.observe_humans:
        p.error("--threat-features shows the humans to the policy; it contradicts --no-observe-humans")
    if not (math.isfinite(args.residual_fade) and args.residual_fade >= 0):
        p.error(f"--residual-fade {args.residual_fade!r} must be a finite number >= 0 (m; 0: no fade)")
    ent = args.sac_ent_coef
    if not (ent == "auto" or (ent.startswith("auto_") and _is_positive(ent[5:])) or _is_positive(ent)):
        p.error(f"--sac-ent-coef {ent!r}: a number > 0, 'auto' or 'auto_<initial value > 0>'")
    if not all(x.strip().isdigit() for x in args.net.split(",")):
        p.error(f"--net {args.net!r}: comma-separated layer sizes, e.g. 128,128")
    if args.out is None:
        args.out = f"runs/{args.algo}_{args.shield}_{args.seed}"
    return args


def _is_positive(text: str) -> bool:
    try:
        return math.isfinite(float(text)) and float(text) > 0
    except ValueError:
        return False


def world_config(args: argparse.Namespace) -> WorldConfig:
    reward = RewardConfig(progress=args.reward_progress, success=args.reward_success,
                          collision=args.reward_collision, cost=args.reward_cost, time=args.reward_time,
                          precision=args.reward_precision)
    return WorldConfig(max_steps=args.max_steps, goal_tolerance=args.goal_tolerance, reward=reward)


def train_seeds(args: argparse.Namespace) -> list[int]:
    return list(TRAIN_SEEDS) if args.scenario == "random" else [0]


def eval_seeds(args: argparse.Namespace) -> list[int]:
    """The last ``--eval-episodes`` test seeds: held out from training, disjoint from ``evaluate.py --seeds test:N``."""
    return list(TEST_SEEDS[-args.eval_episodes:]) if args.scenario == "random" else [0]


# ---------------------------------------------------------------------------------------------- env pipeline
def light_info(info: dict[str, Any]) -> dict[str, Any]:
    """``info`` without the world snapshot (heavy in SB3 buffers and subprocess pipes), plus ``applied_action``."""
    info = dict(info)
    world = info.pop("world", None)
    info.pop("co_agents", None)
    if world is not None:
        info["applied_action"] = world.robot_velocity[info["robot_index"]].copy()
    return info


class InterventionPenalty(gym.Wrapper):
    """reward -= coef x the shield's correction (``info["shield"]["correction"]``)."""

    def __init__(self, env: gym.Env, coef: float) -> None:
        super().__init__(env)
        self.coef = coef

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.coef and "shield" in info:
            reward -= self.coef * info["shield"]["correction"]
        return obs, reward, terminated, truncated, info


class ResidualNominal(gym.Wrapper):
    """The policy corrects the nominal controller (:mod:`cbf_gym.residual`): action in [-1, 1], obs + nu_nom.

    Sits between the shield (or the env) and the policy, where ``info["world"]`` is still there.
    """

    def __init__(self, env: gym.Env, scale: float, fade: float = 0.0, features: bool = False) -> None:
        super().__init__(env)
        self.controller = ResidualController(scale, env.unwrapped.parallel.robot_config, fade=fade,
                                             features=features)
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
    """``--no-observe-humans``: the policy's observation as if there were no humans (:func:`hide_humans`);
    the world, the shield and the reward still have them."""

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return hide_humans(observation, self.env.unwrapped.parallel.n_robots)


class EpisodeStats(gym.Wrapper):
    """At episode end ``is_success`` (read by SB3's EvalCallback), ``episode_cost`` and ``final_goal_distance``."""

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


def make_env(args: argparse.Namespace, seeds: list[int], monitor_file: str | None, cycle: bool = False):
    """Factory of one single-agent training (or, with ``cycle``, evaluation) env."""

    def _init() -> gym.Env:
        from gymnasium.wrappers import RescaleAction
        from stable_baselines3.common.monitor import Monitor

        from shields import SafetyShield

        co_agent = None if args.co_agent == "none" else args.co_agent
        env = gym.make("MobileCBF-v0", co_agent=co_agent, scenario=args.scenario, scenario_seeds=seeds,
                       world_config=world_config(args), disable_env_checker=True)
        if cycle and args.scenario == "random":
            env = CycleScenarios(env, seeds)
        if not args.observe_humans:
            env = HideHumans(env)
        if args.shield != "none":
            env = SafetyShield(env, mode=args.shield)
            env = InterventionPenalty(env, args.intervention_penalty)
        if args.residual:
            env = ResidualNominal(env, args.residual, args.residual_fade, args.threat_features)
        env = EpisodeStats(env)
        if not args.residual:
            env = RescaleAction(env, np.float32(-1.0), np.float32(1.0))
        return Monitor(env, monitor_file, info_keywords=INFO_KEYWORDS)

    return _init


def make_vec_env(args: argparse.Namespace, n: int, seeds: list[int], monitor_dir: str | None,
                 evaluation: bool = False) -> VecEnv:
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if args.multi_agent:
        return SharedPolicyVecEnv(args, n, seeds, monitor_dir, cycle=evaluation)
    fns = [make_env(args, seeds, f"{monitor_dir}/{k}" if monitor_dir else None, cycle=evaluation) for k in range(n)]
    if args.vec_env == "subproc" and n > 1:
        return SubprocVecEnv(fns, start_method="spawn")
    return DummyVecEnv(fns)


# ---------------------------------------------------------------------------------------------- multi-agent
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

    Actions are normalised to [-1, 1] and mapped to the joint limits (with
    ``--residual``, added to each robot's nominal action as in
    :class:`ResidualNominal`, whose observation layout the slots then share); with a
    shield, every robot's action goes through :class:`shields.ParallelSafetyShield`.
    """

    def __init__(self, args: argparse.Namespace, n: int, seeds: list[int], monitor_dir: str | None = None,
                 cycle: bool = False) -> None:
        from gymnasium import spaces
        from stable_baselines3.common.monitor import ResultsWriter

        from envs.mobile_cbf_v0 import parallel_env
        from shields import ParallelSafetyShield

        self.envs = []
        for _ in range(n):
            env = parallel_env(scenario=args.scenario, scenario_seeds=seeds, world_config=world_config(args))
            if args.shield != "none":
                env = ParallelSafetyShield(env, mode=args.shield)
            self.envs.append(env)
        base = self.envs[0].unwrapped
        self.names = list(base.possible_agents)
        self.r = len(self.names)
        self.limits = base.limits.astype(np.float32)
        self.coef = args.intervention_penalty
        self.cycle = list(seeds) if cycle and args.scenario == "random" else None
        self.k = 0
        self.hide = not getattr(args, "observe_humans", True)
        # One residual controller per env: with threat features it tracks that env's humans.
        self.residuals = ([ResidualController(args.residual, base.robot_config, fade=args.residual_fade,
                                              features=getattr(args, "threat_features", False)) for _ in self.envs]
                          if args.residual else None)
        obs_space = base.observation_space(self.names[0])
        if self.residuals is not None:
            extra = self.residuals[0].extra_size
            obs_space = spaces.Box(-np.inf, np.inf, (obs_space.shape[0] + extra,), np.float32)
        super().__init__(n * self.r, obs_space, spaces.Box(-1.0, 1.0, self.limits.shape, np.float32))
        self._nominal = np.zeros((self.num_envs, self.limits.size))
        self._goal_distance = np.zeros(self.num_envs)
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
        if self.residuals is not None:
            self.residuals[e].reset()
        for j, a in enumerate(self.names):
            slot = e * self.r + j
            self._obs[slot] = self._observe(slot, obs[a], infos[a])
            self._alive[slot] = True
            self.reset_infos[slot] = light_info(infos[a])
            self._ret[slot] = self._len[slot] = self._cost[slot] = 0

    def _observe(self, slot: int, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        if self.hide:
            obs = hide_humans(obs, self.r)
        if self.residuals is None:
            return obs
        residual = self.residuals[slot // self.r]
        self._nominal[slot] = residual.nominal(info["world"], info["robot_index"])
        self._goal_distance[slot] = residual.goal_distance
        return residual.observation(obs, self._nominal[slot])

    def _action(self, slot: int) -> np.ndarray:
        if self.residuals is None:
            return self._actions[slot] * self.limits
        return self.residuals[slot // self.r].action(self._nominal[slot], self._actions[slot],
                                                     self._goal_distance[slot])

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
                reward = rew[a]
                if self.coef and "shield" in inf[a]:
                    reward -= self.coef * inf[a]["shield"]["correction"]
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


# ---------------------------------------------------------------------------------------------- callbacks
class ShieldAudit(BaseCallback):
    """Counts the shield's QP statuses during training and checks every applied action is the shield's.

    ``applied_action`` (what the world applied, :func:`light_info`) must equal
    ``info["safe_action"]`` at every step; ``unsafe_applied`` counts the steps
    where it did not.
    """

    def __init__(self) -> None:
        super().__init__()
        self.status: dict[str, int] = {}
        self.steps = self.intervened = self.unsafe_applied = 0
        self.correction = 0.0

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            report = info.get("shield")
            if report is None:  # a black-death slot
                continue
            self.steps += 1
            self.status[report["status"]] = self.status.get(report["status"], 0) + 1
            self.intervened += bool(report["intervened"])
            self.correction += report["correction"]
            self.unsafe_applied += not np.allclose(info["applied_action"], info["safe_action"], atol=1e-6)
        return True

    def summary(self) -> dict[str, Any]:
        return {"steps": self.steps, "status": self.status, "unsafe_applied": self.unsafe_applied,
                "intervention_rate": self.intervened / max(self.steps, 1),
                "mean_correction": self.correction / max(self.steps, 1)}


class SafetyEvalCallback(EvalCallback):
    """SB3's EvalCallback, also recording each evaluation's cost rate and final goal distance (episode means).

    They go to ``evaluations_safety.npz`` (``timesteps``, ``cost_rate``, ``final_goal_distance``) and to the
    logger as ``eval/cost_rate`` and ``eval/final_goal_distance``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.safety: dict[str, list[float]] = {"cost_rate": [], "final_goal_distance": []}
        self._episodes: dict[str, list[float]] = {}

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info = locals_["info"]
        if locals_["done"] and "episode" in info:  # a real episode end (not a black-death one)
            self._episodes["cost_rate"].append(info["episode_cost"] / max(info["episode"]["l"], 1))
            self._episodes["final_goal_distance"].append(info["final_goal_distance"])

    def _on_step(self) -> bool:
        n = len(self.evaluations_timesteps)
        self._episodes = {k: [] for k in self.safety}
        keep_going = super()._on_step()
        if len(self.evaluations_timesteps) > n:
            for key, values in self._episodes.items():
                self.safety[key].append(float(np.mean(values)) if values else float("nan"))
                self.logger.record(f"eval/{key}", self.safety[key][-1])
            np.savez(Path(self.log_path).parent / "evaluations_safety.npz", timesteps=self.evaluations_timesteps,
                     **{k: np.asarray(v) for k, v in self.safety.items()})
        return keep_going


class TqdmProgress(BaseCallback):
    """Plain-tqdm progress bar, used when SB3's own (tqdm + rich) cannot be, because rich is missing."""

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.locals["total_timesteps"] - self.model.num_timesteps, unit="step",
                        mininterval=5.0)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


# ---------------------------------------------------------------------------------------------- model
def build_model(args: argparse.Namespace, env: VecEnv):
    from stable_baselines3 import PPO, SAC

    net = [int(x) for x in args.net.split(",")]
    common = dict(learning_rate=args.learning_rate, gamma=args.gamma, batch_size=args.batch_size,
                  seed=args.seed, verbose=args.verbose, device="cpu")
    if args.algo == "ppo":
        return PPO("MlpPolicy", env, n_steps=args.n_steps, n_epochs=args.n_epochs, gae_lambda=args.gae_lambda,
                   clip_range=args.clip_range, ent_coef=args.ent_coef, target_kl=args.target_kl or None,
                   max_grad_norm=args.max_grad_norm,
                   policy_kwargs=dict(net_arch=dict(pi=net, vf=net), log_std_init=args.log_std_init), **common)
    ent_coef = args.sac_ent_coef if args.sac_ent_coef.startswith("auto") else float(args.sac_ent_coef)
    policy_kwargs = dict(net_arch=net, **({"log_std_init": args.log_std_init} if args.use_sde else {}))
    return SAC("MlpPolicy", env, buffer_size=args.buffer_size, learning_starts=args.learning_starts,
               train_freq=args.train_freq, gradient_steps=args.gradient_steps, tau=args.tau, ent_coef=ent_coef,
               use_sde=args.use_sde, policy_kwargs=policy_kwargs, **common)


def init_from(model, env: VecEnv, path: Path) -> None:
    """``--init-model``: ``model`` takes the weights (and optimiser state) of ``path``, and a ``VecNormalize``
    ``env`` its observation statistics (``obs_norm.npz`` beside it), which training then keeps updating."""
    try:
        model.set_parameters(str(path), exact_match=True, device="cpu")
    except Exception as exc:
        raise ValueError(f"--init-model {path}: cannot start a {type(model).__name__} of this net and these "
                         f"spaces from it: {exc}") from exc
    stats = path.parent / "obs_norm.npz"
    if getattr(env, "norm_obs", False) and stats.is_file():
        with np.load(stats) as data:
            if data["mean"].shape != env.obs_rms.mean.shape:
                raise ValueError(f"--init-model {path}: {stats} has {data['mean'].shape[0]} observation values, "
                                 f"this env {env.obs_rms.mean.shape[0]}")
            env.obs_rms.mean, env.obs_rms.var = data["mean"].astype(float), data["var"].astype(float)
            env.obs_rms.count = 1e6  # a fitted estimate, not the 1e-4 prior: new samples refine it slowly


# ---------------------------------------------------------------------------------------------- outputs
def read_monitor(folder: Path) -> dict[str, np.ndarray]:
    """Episodes of every ``*.monitor.csv`` in ``folder``, in wall-clock order (columns r, l, t, ...)."""
    rows: list[dict[str, str]] = []
    for path in sorted(folder.glob("*.monitor.csv")):
        with path.open() as f:
            f.readline()  # the JSON header
            rows.extend(csv.DictReader(f))
    rows.sort(key=lambda row: float(row["t"]))
    columns = ("r", "l", "t", *INFO_KEYWORDS)
    parse = {"is_success": lambda v: float(v == "True"), "l": int}
    return {c: np.array([parse.get(c, float)(row[c]) for row in rows]) for c in columns}


def episode_end_steps(out: Path, ep: dict[str, np.ndarray]) -> np.ndarray:
    """Training steps at each episode's end: its wall-clock time mapped through SB3's ``progress.csv``.

    (The sum of episode lengths would miss the black-death steps of ``--multi-agent``.) Falls back to the
    cumulative episode lengths when ``progress.csv`` has fewer than two rows.
    """
    times, steps = [0.0], [0.0]
    if (out / "progress.csv").is_file():
        with (out / "progress.csv").open() as f:
            for row in csv.DictReader(f):
                if row.get("time/time_elapsed") and row.get("time/total_timesteps"):
                    times.append(float(row["time/time_elapsed"]))
                    steps.append(float(row["time/total_timesteps"]))
    if len(times) < 3:
        return np.cumsum(ep["l"]).astype(float)
    order = np.argsort(times)
    return np.interp(ep["t"], np.asarray(times)[order], np.asarray(steps)[order])


def plot_learning_curve(out: Path, title: str = "") -> Path:
    """Return, success rate, cost rate and final goal distance against steps: training (smoothed), evaluations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = read_monitor(out / "monitor")
    steps = episode_end_steps(out, ep)
    window = max(1, len(steps) // 25)
    smooth = lambda x: np.convolve(x, np.ones(window) / window, mode="valid")  # noqa: E731
    train = {"episode return": ep["r"], "success rate": ep["is_success"],
             "cost rate (steps below D_min / steps)": ep["episode_cost"] / np.maximum(ep["l"], 1),
             "final goal distance (m)": ep["final_goal_distance"]}
    evals: dict[str, np.ndarray] = {}
    if (out / "evaluations.npz").is_file():
        data = np.load(out / "evaluations.npz")
        evals = {"t": data["timesteps"], "episode return": data["results"].mean(axis=1)}
        if data["successes"].size:
            evals["success rate"] = data["successes"].mean(axis=1)
        if (out / "evaluations_safety.npz").is_file():
            safety = np.load(out / "evaluations_safety.npz")
            evals["cost rate (steps below D_min / steps)"] = safety["cost_rate"]
            evals["final goal distance (m)"] = safety["final_goal_distance"]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for ax, (name, values) in zip(axes, train.items()):
        if len(values) >= window:
            ax.plot(steps[window - 1:], smooth(values), label=f"training (mean of {window} episodes)")
        if name in evals and len(evals[name]) == len(evals["t"]):
            ax.plot(evals["t"], evals[name], "o-", markersize=3, label="evaluation (held-out seeds)")
        ax.set_title(name)
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = out / "learning_curve.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_outputs(out: Path, args: argparse.Namespace, model, env: VecEnv, wall: float,
                 audit: ShieldAudit | None, evaluation: SafetyEvalCallback | None,
                 checkpoint: bool = False) -> dict[str, Any]:
    """``model.zip``, ``obs_norm.npz`` and ``config.json``: what :class:`agents.sb3_agent.SB3Agent` loads."""
    import stable_baselines3
    import torch

    model.save(str(out / "model.zip"))
    if args.normalize_obs:
        rms = env.obs_rms
        np.savez(out / "obs_norm.npz", mean=rms.mean, var=rms.var, clip=env.clip_obs, epsilon=env.epsilon)
    steps = int(model.num_timesteps)
    action = (f"residual: nominal + {args.residual} x min(1, d_goal / {args.residual_fade} m) x [-1, 1] x limits"
              if args.residual else "normalised to [-1, 1]")
    config = {**vars(args), "env_steps": steps, "wall_time_s": round(wall, 1),
              "steps_per_second": round(steps / max(wall, 1e-9), 1), "checkpoint": checkpoint,
              "observation_shape": list(env.observation_space.shape), "action": action,
              "obs_norm": "obs_norm.npz" if args.normalize_obs else None,
              "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}}
    if audit is not None:
        config["shield_audit"] = audit.summary()
    if evaluation is not None and evaluation.evaluations_results:
        config["final_eval"] = {"timesteps": int(evaluation.evaluations_timesteps[-1]),
                                "mean_return": float(np.mean(evaluation.evaluations_results[-1])),
                                "success_rate": (float(np.mean(evaluation.evaluations_successes[-1]))
                                                 if evaluation.evaluations_successes else None),
                                **{k: v[-1] for k, v in evaluation.safety.items()}, "seeds": eval_seeds(args)}
    (out / "config.json").write_text(json.dumps(config, indent=1))
    return config


class Checkpoint(BaseCallback):
    """Every ``--checkpoint-freq`` steps, the outputs of :func:`save_outputs` (``"checkpoint": true`` in the
    config), so that a run stopped early leaves a model that loads and evaluates like a finished one."""

    def __init__(self, freq: int, out: Path, args: argparse.Namespace, audit: ShieldAudit | None,
                 evaluation: SafetyEvalCallback | None) -> None:
        super().__init__()
        self.freq, self.out, self.args, self.audit, self.evaluation = freq, out, args, audit, evaluation
        self.next = freq

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.next:
            self.next += self.freq
            save_outputs(self.out, self.args, self.model, self.model.get_env(), time.perf_counter() - self.start,
                         self.audit, self.evaluation, checkpoint=True)
        return True


class HumanCurriculum(BaseCallback):
    """``--human-curriculum START,END``: random training scenarios have no humans until step START; then
    they keep at most 1, 2, ... 8 of their humans, one more every (END - START) / 8 steps; from step END
    on, all of them. The evaluation env is never capped."""

    def __init__(self, start: int, end: int) -> None:
        super().__init__()
        self.start, self.end, self.cap = start, end, -1

    def cap_at(self, t: int) -> int | None:
        if t >= self.end:
            return None
        if t < self.start:
            return 0
        return 1 + MAX_RANDOM_HUMANS * (t - self.start) // (self.end - self.start)

    def apply(self, env: VecEnv, t: int) -> None:
        """Set the cap for step ``t`` (``main`` calls it before SB3's first reset, at step 0)."""
        cap = self.cap_at(t)
        if cap != self.cap:
            env.env_method("set_human_cap", cap)
            self.cap = cap

    def _on_step(self) -> bool:
        self.apply(self.training_env, self.model.num_timesteps)
        self.logger.record("train/human_cap", MAX_RANDOM_HUMANS if self.cap is None else self.cap)
        return True


class FixedRunningMeanStd(RunningMeanStd):
    """Observation statistics that training does not update (VecNormalize calls ``update`` on them)."""

    def __init__(self, fitted: RunningMeanStd) -> None:
        super().__init__(shape=fitted.mean.shape)
        self.mean, self.var, self.count = fitted.mean.copy(), fitted.var.copy(), fitted.count

    def update(self, arr: np.ndarray) -> None:
        pass


def fixed_observation_statistics(args: argparse.Namespace) -> bool:
    """Whether training fits the observation statistics once (:func:`fit_observation_statistics`): when
    the policy sees the humans but training hides some of them (``--human-cap``, ``--human-curriculum``)."""
    return bool((args.human_curriculum or args.human_cap is not None) and args.observe_humans
                and args.normalize_obs)


def fit_observation_statistics(args: argparse.Namespace, steps: int) -> FixedRunningMeanStd:
    """Mean and variance of the observations over ``steps`` robot steps of uniformly random actions on the
    uncapped training scenarios (a separate env: nothing reaches the training monitor).

    With ``--human-curriculum`` the running statistics would be fitted to the curriculum's early stages:
    a human slot that is always padding there gets variance 0, and the first human seen in it is clipped
    to +-``clip_obs``. Fitted on the whole distribution and fixed, the inputs keep one scale throughout.
    """
    env = make_vec_env(args, 1, train_seeds(args), None)
    rms, rng = RunningMeanStd(shape=env.observation_space.shape), np.random.default_rng(args.seed)
    env.seed(args.seed)
    obs, seen = env.reset(), 0
    low, high = env.action_space.low, env.action_space.high
    while seen < steps:
        rms.update(obs)
        seen += len(obs)
        obs, _, _, _ = env.step(rng.uniform(low, high, size=(env.num_envs, *low.shape)).astype(np.float32))
    env.close()
    return FixedRunningMeanStd(rms)


# ---------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None, callbacks: list[BaseCallback] | None = None) -> dict[str, Any]:
    """Train, save and plot; returns the saved config. ``callbacks``: extra SB3 callbacks (tests use them)."""
    args = parse_args(argv)
    import torch
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(args.torch_threads)
    out = Path(args.out)
    (out / "monitor").mkdir(parents=True, exist_ok=True)
    for stale in out.glob("monitor/*.monitor.csv"):
        stale.unlink()

    # envs: training, and evaluation on held-out test seeds
    env = make_vec_env(args, args.n_envs, train_seeds(args), str(out / "monitor"))
    if args.normalize_obs or args.normalize_reward:
        env = VecNormalize(env, norm_obs=args.normalize_obs, norm_reward=args.normalize_reward, gamma=args.gamma)
        if fixed_observation_statistics(args):
            env.obs_rms = fit_observation_statistics(args, args.obs_stats_steps)
    callbacks = list(callbacks or [])
    evaluation = None
    if args.eval_freq > 0:
        eval_env = make_vec_env(args, 1, eval_seeds(args), None, evaluation=True)
        if isinstance(env, VecNormalize):  # statistics are synced from the training env at every evaluation
            eval_env = VecNormalize(eval_env, norm_obs=args.normalize_obs, norm_reward=False, training=False)
        evaluation = SafetyEvalCallback(eval_env, n_eval_episodes=args.eval_episodes,
                                         eval_freq=max(1, args.eval_freq // env.num_envs), log_path=str(out),
                                         deterministic=True, verbose=0)
        callbacks.append(evaluation)
    audit = ShieldAudit() if args.shield != "none" else None
    if audit is not None:
        callbacks.append(audit)
    if args.human_cap is not None:
        env.env_method("set_human_cap", args.human_cap)
    if args.human_curriculum:  # first, so that every other callback sees this step's cap
        callbacks.insert(0, HumanCurriculum(*args.human_curriculum))
        callbacks[0].apply(env, 0)
    if args.checkpoint_freq > 0:
        callbacks.append(Checkpoint(args.checkpoint_freq, out, args, audit, evaluation))
    sb3_bar = args.progress and importlib.util.find_spec("rich") is not None
    if args.progress and not sb3_bar:
        print("rich is not installed: plain tqdm progress bar instead of SB3's (pip install rich)")
        callbacks.append(TqdmProgress())

    # model, logger (CSV; TensorBoard when installed)
    model = build_model(args, env)
    if args.init_model:
        init_from(model, env, Path(args.init_model))
    formats = ["csv"] + (["stdout"] if args.verbose else [])
    if importlib.util.find_spec("tensorboard") is not None:
        formats.append("tensorboard")
    model.set_logger(configure(str(out), formats))

    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=callbacks, progress_bar=sb3_bar)
    wall = time.perf_counter() - start

    # outputs
    config = save_outputs(out, args, model, env, wall, audit, evaluation)
    env.close()
    if evaluation is not None:
        evaluation.eval_env.close()
    if len(read_monitor(out / "monitor")["r"]):
        shared = ", shared policy (--multi-agent)" if args.multi_agent else ""
        plot_learning_curve(out, f"{args.algo.upper()}, shield {args.shield}{shared}")
    steps = config["env_steps"]
    print(f"saved {out / 'model.zip'}: {steps} steps in {wall:.0f} s ({steps / wall:.0f} steps/s)")
    return config


if __name__ == "__main__":
    main()
