"""Train a Stable-Baselines3 agent on MobileCBF-v0, with or without the safety shield.

    python train.py --algo ppo --timesteps 300000 --out runs/ppo_shielded      # through the default shield
    python train.py --algo sac --shield none --multi-agent --out runs/sac_shared

Reads top to bottom: flags (``--help`` shows every default), ``make_env``, ``main``. The reusable pieces
(wrappers, the shared-policy VecEnv, callbacks, the run-config format, model and statistics I/O) live in
:mod:`cbf_gym.rl`. The reference runs behind ``models/``: ``docs/rl.md``.

One training env: ``MobileCBF-v0`` (the learner drives ``robot_0``; the other follows ``--co-agent``),
then the shield and the wrappers of :mod:`cbf_gym.rl.wrappers` (``make_env``), ``VecNormalize`` on top.
``--multi-agent``: one policy shared by all robots (:class:`cbf_gym.rl.vec_env.SharedPolicyVecEnv`).
Either way the policy sees the env through the policy pipeline (:mod:`cbf_gym.rl.pipeline`: hidden humans,
egocentric layout, residual, action in [-1, 1]) that ``SB3Agent`` runs at evaluation.

Writes to ``--out``: ``model.zip``, ``obs_norm.npz``, ``config.json`` (:mod:`cbf_gym.rl.config`),
``monitor/*.monitor.csv``, ``progress.csv``, ``tensorboard/`` (SB3's ``tensorboard_log``, with the
shield's ``shield/intervention_rate``, ``shield/relaxed_rate`` and ``shield/cost_rate``),
``evaluations.npz``, ``evaluations_safety.npz`` (on held-out ``TEST_SEEDS``) and ``learning_curve.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from agents import make_agent
from cbf_gym.config import RewardConfig, WorldConfig
from cbf_gym.overrides import PRESETS, valid_keys
from cbf_gym.rl import callbacks as cb
from cbf_gym.rl import config as rc
from cbf_gym.rl import io, wrappers
from cbf_gym.rl.pipeline import PolicyPipeline
from cbf_gym.rl.vec_env import IN_PROCESS, HybridVecEnv, SharedPolicyVecEnv
from cbf_gym.scenarios import SCENARIO_NAMES, SEEDED, TRAIN_SEEDS
from envs.egocentric import OBSERVATIONS


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    reward, world = RewardConfig(), WorldConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    g = p.add_argument_group("run")
    g.add_argument("--algo", default="ppo", help=f"one of {', '.join(rc.ALGOS)}")
    g.add_argument("--shield", default="default", help=f"the shield the policy trains through, one of "
                   f"{', '.join(rc.SHIELDS)} ('default': the product's, 'none': unshielded)")
    g.add_argument("--timesteps", type=int, default=300_000, help="env steps (robot steps with --multi-agent)")
    g.add_argument("--n-envs", type=int, default=1, help="parallel training envs")
    g.add_argument("--vec-env", default="hybrid", choices=tuple(IN_PROCESS), help="with --n-envs > 1: 'hybrid' "
                   "steps the first env in this process and each other in a worker, side by side; 'subproc' every env "
                   "in a worker; 'dummy' all here, one after the other (cbf_gym.rl.vec_env)")
    g.add_argument("--sampling", default="hosts", choices=("hosts", "sb3"), help="PPO (with --multi-agent too): "
                   "'hosts' samples each env's rollout where it steps, with a copy of the policy "
                   "(cbf_gym.rl.sampling); 'sb3' runs SB3's loop here, the envs stepping between its forward passes")
    g.add_argument("--seed", type=int, default=0, help="seed of the model and the envs")
    g.add_argument("--scenario", default="random", help=f"one of {', '.join(SCENARIO_NAMES)}; the seeded families "
                   f"({', '.join(SEEDED)}) train on TRAIN_SEEDS {TRAIN_SEEDS.start}-{TRAIN_SEEDS.stop - 1}")
    g.add_argument("--tracks", action="append", default=[], metavar="FILE",
                   help="--scenario replay: a recording in the four-column format (frame id x y; repeatable)")
    g.add_argument("--co-agent", default="paper", help="agent driving the other robots ('none': they stand still)")
    g.add_argument("--multi-agent", action="store_true", help="one policy shared by all robots (PettingZoo env; "
                   "--co-agent does not apply)")
    g = p.add_argument_group("task (WorldConfig, RewardConfig)")
    g.add_argument("--max-steps", type=int, default=world.max_steps, help="episode limit (steps)")
    g.add_argument("--goal-tolerance", type=float, default=world.goal_tolerance, help="success radius (m)")
    g.add_argument("--reward-progress", type=float, default=reward.progress, help="per metre of goal distance gained")
    g.add_argument("--reward-precision", type=float, default=reward.precision,
                   help="per unit of log(goal distance + goal tolerance) gained (0: off)")
    g.add_argument("--reward-success", type=float, default=reward.success, help="once, on reaching the target")
    g.add_argument("--reward-collision", type=float, default=reward.collision, help="on a ground-truth contact")
    g.add_argument("--reward-cost", type=float, default=reward.cost, help="per step closer than D_min to a human")
    g.add_argument("--reward-time", type=float, default=reward.time, help="per step")
    g.add_argument("--intervention-penalty", type=float, default=0.0, help="reward -= this x shield correction")
    g.add_argument("--residual", type=float, default=0.0, help="residual policy: action = nominal (eq. 7) + this "
                   "x policy action x limits (0: the policy's action is the whole action)")
    g.add_argument("--residual-base", default="nominal", help="with --residual: the controller corrected, eq. 7 "
                   "('nominal') or an agent's name (e.g. ours: a = 0 is that agent)")
    g.add_argument("--threat-features", action="store_true", help="with --residual: the observation also carries, "
                   "per robot object, the closest obstacle as the shield sees it (cbf_gym.rl.residual)")
    g.add_argument("--residual-fade", type=float, default=0.5, help="with --residual: the correction fades to 0 "
                   "within this distance (m) of the target (0: no fade)")
    g = p.add_argument_group("humans in training")
    g.add_argument("--observe-humans", action=argparse.BooleanOptionalAction, default=True,
                   help="the policy sees the humans; --no-observe-humans hides them (leaving them to the shield)")
    g.add_argument("--observation", default="keypoints", choices=OBSERVATIONS, help="observation layout: every "
                   "keypoint, or the humans' closest pairs, egocentric and sorted (envs.egocentric)")
    g.add_argument("--human-cap", type=int, default=None, help="random training scenarios keep at most this many "
                   "humans (0: none; default: all)")
    g.add_argument("--human-curriculum", default="", help="START,END: no humans until step START, then one more "
                   "every (END-START)/8 steps, all from END ('': off)")
    g.add_argument("--obs-stats-steps", type=int, default=20_000, help="with --human-curriculum or --human-cap: "
                   "robot steps of random actions on uncapped scenarios that fit the fixed observation statistics")
    g = p.add_argument_group("behaviour-cloning warm start (cbf_gym.rl.imitation)")
    g.add_argument("--bc-teacher", default="", help="clone this agent (e.g. ours) before RL ('': none)")
    g.add_argument("--bc-steps", type=int, default=100_000, help="env steps of the teacher's demonstrations")
    g.add_argument("--bc-epochs", type=int, default=20, help="passes over the demonstrations")
    g.add_argument("--bc-noise", type=float, default=0.1, help="executed action = teacher's + N(0, this^2) x limits "
                   "(DART)")
    g.add_argument("--bc-learning-rate", type=float, default=1e-3, help="Adam step size of the clone")
    g = p.add_argument_group("learner")
    g.add_argument("--normalize-obs", action=argparse.BooleanOptionalAction, default=True,
                   help="running mean/variance normalisation of observations (VecNormalize)")
    g.add_argument("--normalize-reward", action=argparse.BooleanOptionalAction, default=True,
                   help="training rewards scaled by the running std of the return (VecNormalize)")
    g.add_argument("--net", default="128,128", help="hidden layer sizes of the policy and value nets")
    g.add_argument("--learning-rate", type=float, default=3e-4, help="Adam step size")
    g.add_argument("--gamma", type=float, default=0.99, help="discount")
    g.add_argument("--batch-size", type=int, default=256, help="minibatch size")
    g.add_argument("--n-steps", type=int, default=2048, help="PPO: rollout length per env")
    g.add_argument("--n-epochs", type=int, default=10, help="PPO: epochs per update")
    g.add_argument("--gae-lambda", type=float, default=0.95, help="PPO: GAE lambda")
    g.add_argument("--clip-range", type=float, default=0.2, help="PPO: policy clip range")
    g.add_argument("--ent-coef", type=float, default=0.0, help="PPO: entropy coefficient")
    g.add_argument("--log-std-init", type=float, default=-1.0, help="initial log std (PPO; SAC with --use-sde)")
    g.add_argument("--target-kl", type=float, default=0.03, help="PPO: stop an update's epochs past this KL (0: never)")
    g.add_argument("--max-grad-norm", type=float, default=0.5, help="gradient clipping (PPO)")
    g.add_argument("--buffer-size", type=int, default=100_000, help="SAC: replay buffer (transitions)")
    g.add_argument("--learning-starts", type=int, default=5_000, help="SAC: random steps before learning")
    g.add_argument("--train-freq", type=int, default=1, help="SAC: env steps between updates")
    g.add_argument("--gradient-steps", type=int, default=1, help="SAC: gradient steps per update")
    g.add_argument("--tau", type=float, default=0.005, help="SAC: target network update rate")
    g.add_argument("--sac-ent-coef", default="auto", help="SAC: entropy coefficient, a number or 'auto' / "
                   "'auto_<initial value>' (learned)")
    g.add_argument("--use-sde", action="store_true", help="SAC: state-dependent exploration from --log-std-init")
    g = p.add_argument_group("evaluation, output, machine")
    g.add_argument("--eval-freq", type=int, default=20_000, help="env steps between evaluations (0: none)")
    g.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation, on the last TEST_SEEDS "
                   "(disjoint from evaluate.py's test:N)")
    g.add_argument("--init-model", default="", help="start from this model.zip (same algorithm, net and spaces) "
                   "and its observation statistics; '': a new model")
    g.add_argument("--checkpoint-freq", type=int, default=100_000,
                   help="env steps between saves of model, statistics and config (0: only at the end)")
    g.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="progress bar")
    g.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads (the machine is shared)")
    g.add_argument("--verbose", type=int, default=0, help="SB3 verbosity (1: training stats on stdout)")
    g.add_argument("--out", default=None, help="output folder (default: runs/<algo>_<shield>_<seed>)")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", dest="overrides",
                   help="override a config field (repeatable; wins over the flags), e.g. world.dt=0.2; keys: "
                   + ", ".join(valid_keys()))
    g.add_argument("--preset", default=None, choices=sorted(PRESETS), help="a named set of --set overrides")
    args = p.parse_args(argv)
    try:
        return rc.check_args(args, check_agent=make_agent)  # the agent names: the RL edge does not import agents
    except ValueError as exc:
        p.error(str(exc))


def _co_agent(name: str, configs, robot_index: int):
    """Co-agent ``name`` for ``robot_index`` (a module function: it pickles into SubprocVecEnv)."""
    return make_agent(name, robot_index=robot_index, overrides=configs)


def residual_base(args: argparse.Namespace):
    """``--residual-base``: ``robot_index -> agent`` (picklable), or None for eq. 7."""
    if args.residual_base == "nominal":
        return None
    return functools.partial(_co_agent, args.residual_base, rc.overrides(args))


def policy_pipeline(args: argparse.Namespace):
    """``() -> PolicyPipeline`` of the flags (picklable): what the policy sees and how its action is read,
    as :class:`agents.sb3_agent.SB3Agent` will run it from the saved config."""
    return functools.partial(PolicyPipeline, rc.PolicySpec.from_record(vars(args)), base=residual_base(args))


def make_env(args: argparse.Namespace, seeds: list[int], monitor_file: str | None, cycle: bool = False):
    """Factory of one single-agent training (or, with ``cycle``, evaluation) env."""

    def _init() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        from shields import SafetyShield

        ov = rc.overrides(args)
        co_agent = None if args.co_agent == "none" else functools.partial(_co_agent, args.co_agent, ov)
        env = gym.make("MobileCBF-v0", co_agent=co_agent, scenario=args.scenario, scenario_seeds=seeds,
                       disable_env_checker=True, **rc.env_kwargs(args))
        if cycle and args.scenario in SEEDED:
            env = wrappers.CycleScenarios(env, seeds)
        if args.shield != "none":
            env = SafetyShield(env, mode=args.shield, **ov.section("shield"))
            env = wrappers.InterventionPenalty(env, args.intervention_penalty)
        env = wrappers.PolicyWrapper(env, policy_pipeline(args)())
        env = wrappers.EpisodeStats(env)
        return Monitor(env, monitor_file, info_keywords=wrappers.INFO_KEYWORDS)

    return _init


def make_parallel_env(args: argparse.Namespace, seeds: list[int]):
    """One PettingZoo env of ``--multi-agent`` training, shielded unless ``--shield none``."""
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    env = parallel_env(scenario=args.scenario, scenario_seeds=seeds, **rc.env_kwargs(args))
    if args.shield != "none":
        env = ParallelSafetyShield(env, mode=args.shield, **rc.overrides(args).section("shield"))
    return env


def make_vec_env(args: argparse.Namespace, n: int, seeds: list[int], monitor_dir: str | None,
                 evaluation: bool = False) -> VecEnv:
    in_process = IN_PROCESS[args.vec_env](n) if n > 1 else 1
    if args.multi_agent:
        return SharedPolicyVecEnv([functools.partial(make_parallel_env, args, seeds) for _ in range(n)],
                                  intervention_penalty=args.intervention_penalty, pipeline=policy_pipeline(args),
                                  cycle_seeds=seeds if evaluation and args.scenario in SEEDED else None,
                                  monitor_dir=monitor_dir, in_process=in_process)
    fns = [make_env(args, seeds, f"{monitor_dir}/{k}" if monitor_dir else None, cycle=evaluation) for k in range(n)]
    return HybridVecEnv(fns, in_process=in_process)


def fit_observation_statistics(args: argparse.Namespace, steps: int) -> io.FixedRunningMeanStd:
    """Fixed observation statistics of the uncapped training scenarios (``--human-curriculum``, ``--human-cap``)."""
    return io.fit_observation_statistics(make_vec_env(args, 1, rc.train_seeds(args), None), steps, args.seed)


def build_model(args: argparse.Namespace, env: VecEnv, tensorboard_log: str | None = None):
    from stable_baselines3 import PPO, SAC

    from cbf_gym.rl.sampling import SampledPPO

    net = [int(x) for x in args.net.split(",")]
    common = dict(learning_rate=args.learning_rate, gamma=args.gamma, batch_size=args.batch_size, seed=args.seed,
                  verbose=args.verbose, device="cpu", tensorboard_log=tensorboard_log)
    if args.algo == "ppo":
        algo = SampledPPO if args.sampling == "hosts" else PPO
        return algo("MlpPolicy", env, n_steps=args.n_steps, n_epochs=args.n_epochs, gae_lambda=args.gae_lambda,
                    clip_range=args.clip_range, ent_coef=args.ent_coef, target_kl=args.target_kl or None,
                    max_grad_norm=args.max_grad_norm,
                    policy_kwargs=dict(net_arch=dict(pi=net, vf=net), log_std_init=args.log_std_init), **common)
    ent_coef = args.sac_ent_coef if args.sac_ent_coef.startswith("auto") else float(args.sac_ent_coef)
    policy_kwargs = dict(net_arch=net, **({"log_std_init": args.log_std_init} if args.use_sde else {}))
    return SAC("MlpPolicy", env, buffer_size=args.buffer_size, learning_starts=args.learning_starts,
               train_freq=args.train_freq, gradient_steps=args.gradient_steps, tau=args.tau, ent_coef=ent_coef,
               use_sde=args.use_sde, policy_kwargs=policy_kwargs, **common)


def warm_start(args: argparse.Namespace, model, env: VecEnv) -> dict[str, Any]:
    """``--bc-teacher``: the teacher's demonstrations in the training pipeline (env, shield, seeds), the
    observation statistics fitted on them, the policy and critic fitted to them. Returns the record."""
    from cbf_gym.rl.imitation import behaviour_clone, collect_demonstrations

    start = time.perf_counter()
    demo_env = make_parallel_env(args, rc.train_seeds(args))
    teacher = functools.partial(_co_agent, args.bc_teacher, rc.overrides(args))
    demos = collect_demonstrations(demo_env, teacher, args.bc_steps, rc.train_seeds(args), gamma=args.gamma,
                                   noise=args.bc_noise, seed=args.seed,
                                   intervention_penalty=args.intervention_penalty, pipeline=policy_pipeline(args),
                                   progress=args.progress)
    demo_env.close()
    collected = time.perf_counter() - start
    obs = demos.obs
    if getattr(env, "norm_obs", False):
        io.set_obs_statistics(env, obs.mean(axis=0), obs.var(axis=0))
        obs = env.normalize_obs(obs)
    fit = behaviour_clone(model.policy, obs, demos.actions, demos.returns, epochs=args.bc_epochs,
                          batch_size=args.batch_size, learning_rate=args.bc_learning_rate, seed=args.seed)
    record = {"teacher": args.bc_teacher, "rows": int(len(obs)), "episodes": demos.episodes,
              "teacher_reached": round(demos.reached, 4), "teacher_collided": round(demos.collided, 4),
              "collect_s": round(collected, 1), "fit_s": round(time.perf_counter() - start - collected, 1),
              **{k: round(v, 6) for k, v in fit.items()}}
    print(f"behaviour cloning of {args.bc_teacher}: {record}")
    return record


@contextlib.contextmanager
def unchecked_distributions():
    """torch's check of every distribution's parameters and samples off (about a sixth of SB3's rollout loop
    here); :class:`cbf_gym.rl.callbacks.FiniteActions` says it instead, and more plainly, when a diverged
    policy sends NaN. The setting is torch's, process-wide: restored on the way out."""
    import torch

    previous = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        torch.distributions.Distribution.set_default_validate_args(previous)


def main(argv: list[str] | None = None, callbacks: list[BaseCallback] | None = None) -> dict[str, Any]:
    """Train, save and plot; returns the saved config. ``callbacks``: extra SB3 callbacks (tests use them)."""
    args = parse_args(argv)
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(args.torch_threads)
    out = Path(args.out)
    (out / "monitor").mkdir(parents=True, exist_ok=True)
    for stale in out.glob("monitor/*.monitor.csv"):
        stale.unlink()

    # envs: training, and evaluation on held-out test seeds
    env = make_vec_env(args, args.n_envs, rc.train_seeds(args), str(out / "monitor"))
    if args.normalize_obs or args.normalize_reward:
        env = VecNormalize(env, norm_obs=args.normalize_obs, norm_reward=args.normalize_reward, gamma=args.gamma)
        if rc.fixed_observation_statistics(args):
            env.obs_rms = fit_observation_statistics(args, args.obs_stats_steps)
    callbacks = [cb.ProgressCSV(out), cb.FiniteActions(), *(callbacks or [])]
    evaluation = None
    if args.eval_freq > 0:
        eval_env = make_vec_env(args, 1, rc.eval_seeds(args), None, evaluation=True)
        if isinstance(env, VecNormalize):  # statistics are synced from the training env at every evaluation
            eval_env = VecNormalize(eval_env, norm_obs=args.normalize_obs, norm_reward=False, training=False)
        evaluation = cb.SafetyEvalCallback(eval_env, n_eval_episodes=args.eval_episodes, log_path=str(out),
                                           eval_freq=max(1, args.eval_freq // env.num_envs), deterministic=True)
        callbacks.append(evaluation)
    audit = cb.ShieldAudit() if args.shield != "none" else None
    callbacks += [audit] if audit is not None else []
    if args.human_cap is not None:
        env.env_method("set_human_cap", args.human_cap)
    if args.human_curriculum:  # first, so that every other callback sees this step's cap
        callbacks.insert(0, cb.HumanCurriculum(*args.human_curriculum))
        callbacks[0].apply(env, 0)

    def save(model, checkpoint: bool = False, folder: Path = out) -> dict[str, Any]:
        """``model.zip``, ``obs_norm.npz`` and ``config.json``: what :class:`agents.sb3_agent.SB3Agent` loads."""
        folder.mkdir(parents=True, exist_ok=True)
        model.save(str(folder / "model.zip"))
        record = rc.run_record(args, env_steps=model.num_timesteps, wall=time.perf_counter() - start,
                               observation_shape=env.observation_space.shape, checkpoint=checkpoint,
                               obs_norm=io.save_obs_norm(folder, env) if args.normalize_obs else None,
                               behaviour_cloning=cloning,
                               shield_audit=audit.summary() if audit else None,
                               final_eval=evaluation.final() if evaluation else None)
        rc.write_run_config(folder, record)
        return record

    if args.checkpoint_freq > 0:
        callbacks.append(cb.Checkpoint(args.checkpoint_freq, save))
    sb3_bar = args.progress and importlib.util.find_spec("rich") is not None
    if args.progress and not sb3_bar:
        print("rich is not installed: plain tqdm progress bar instead of SB3's (pip install rich)")
        callbacks.append(cb.TqdmProgress())

    tensorboard = str(out / "tensorboard") if importlib.util.find_spec("tensorboard") else None
    model = build_model(args, env, tensorboard)
    if args.init_model:
        io.init_from(model, env if args.normalize_obs else None, Path(args.init_model))
    start, cloning = time.perf_counter(), None
    if args.bc_teacher:  # the clone alone is saved too, in out/bc
        cloning = warm_start(args, model, env)
        save(model, folder=out / "bc")
    with unchecked_distributions():
        model.learn(total_timesteps=args.timesteps, callback=callbacks, progress_bar=sb3_bar, tb_log_name=args.algo)
    wall = time.perf_counter() - start

    config = save(model)
    env.close()
    if evaluation is not None:
        evaluation.eval_env.close()
    if len(io.read_monitor(out / "monitor")["r"]):
        shared = ", shared policy (--multi-agent)" if args.multi_agent else ""
        io.plot_learning_curve(out, f"{args.algo.upper()}, shield {args.shield}{shared}")
    steps = config["env_steps"]
    print(f"saved {out / 'model.zip'}: {steps} steps in {wall:.0f} s ({steps / wall:.0f} steps/s)")
    return config


if __name__ == "__main__":
    main()
