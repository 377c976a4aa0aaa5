"""Multi-agent PPO on RLlib: both robots of ``mobile_cbf_v0`` learn, every action through the safety shield.

    python train_rllib.py --iterations 50 --out runs/rllib_shared                   # one policy for both robots
    python train_rllib.py --policies separate --env-runners 2 --out runs/rllib_sep  # one policy per robot
    python train_rllib.py --address auto ...                                         # on a Ray cluster (docs/scale.md)
    python evaluate.py --agents rllib:runs/rllib_shared --seeds test:20              # evaluate the checkpoint

Reads top to bottom: ``Args`` (every hyper-parameter a flag, ``--help`` shows
its default), ``make_env`` (the env pipeline of one env runner), ``main``.

Pipeline of one env (innermost first): ``envs.mobile_cbf_v0.parallel_env``
-> ``shields.ParallelSafetyShield`` (``--shield``: ``default``, the product's shield, ``none`` or a mode) ->
:class:`cbf_gym.rl.rllib_env.RLlibMultiAgentEnv`, the project's adapter to
RLlib's multi-agent API (it ends an episode where one robot terminates and
the other is truncated on the same step, which RLlib's
``ParallelPettingZooEnv`` does not). RLlib normalises actions: the policy acts
in [-1, 1], mapped to the joint limits (``rllib:<run>`` agents map it with the policy pipeline's action,
:class:`cbf_gym.rl.pipeline.PolicyPipeline`).

The shield audit (:class:`cbf_gym.rl.rllib_env.ShieldAudit`) checks at every
env step of every env runner that the action the world applied is the
shield's; every iteration prints ``unsafe_applied`` (must be 0).

Writes to ``--out``: ``checkpoint/`` (RLlib's), ``config.json`` (the flags,
the shield, the policy mapping, the audit, throughput), ``progress.jsonl``
(one line per iteration).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cbf_gym.shield import SHIELD_NAMES

ENV_NAME = "mobile_cbf_v0_shielded"


@dataclass
class Args:
    scenario: str = "random"  # training scenario (random: TRAIN_SEEDS)
    shield: str = "default"  # ParallelSafetyShield's: default (the product's), none, or a mode (SHIELD_NAMES)
    policies: str = "shared"  # shared: one policy for both robots; separate: one per robot
    max_steps: int = 150  # episode limit (steps)
    iterations: int = 20  # PPO iterations
    train_batch_size: int = 4000  # env steps per iteration, over all env runners
    minibatch_size: int = 256  # SGD minibatch
    num_epochs: int = 10  # SGD epochs per iteration
    lr: float = 3e-4  # Adam step size
    gamma: float = 0.99  # discount
    lambda_: float = 0.95  # GAE lambda
    clip_param: float = 0.2  # PPO clip
    entropy_coeff: float = 0.0  # entropy bonus
    net: str = "128,128"  # hidden layer sizes of the policy and value nets
    env_runners: int = 2  # RLlib env runner processes (0: sample in the driver)
    num_cpus: int = 2  # CPUs of a local Ray (the machine is shared: 2 at most)
    address: str = ""  # join this Ray cluster (auto | HOST:PORT) instead of a local Ray
    seed: int = 0  # seed of RLlib and the envs
    out: str = "runs/rllib"  # output folder


def parse_args(argv: list[str] | None = None) -> Args:
    """``Args`` from the command line: one ``--flag`` per field, its default the field's."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for field in dataclasses.fields(Args):
        flag = "--" + field.name.rstrip("_").replace("_", "-")
        parser.add_argument(flag, dest=field.name, type=type(field.default), default=field.default,
                            help=f"(default: {field.default!r})")
    args = Args(**vars(parser.parse_args(argv)))
    if args.policies not in ("shared", "separate"):
        parser.error(f"--policies {args.policies!r}: use shared or separate")
    if args.shield not in SHIELD_NAMES:
        parser.error(f"--shield {args.shield!r}: unknown; known: {', '.join(SHIELD_NAMES)}")
    return args


def make_env(config: dict[str, Any]):
    """One env runner's env: ``parallel_env`` -> ``ParallelSafetyShield`` -> the RLlib adapter."""
    from cbf_gym.config import WorldConfig
    from cbf_gym.rl.rllib_env import RLlibMultiAgentEnv
    from cbf_gym.scenarios import TRAIN_SEEDS
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    seeds = list(TRAIN_SEEDS) if config["scenario"] == "random" else None
    env = parallel_env(scenario=config["scenario"], scenario_seeds=seeds,
                       world_config=WorldConfig(max_steps=config["max_steps"]))
    if config["shield"] != "none":
        env = ParallelSafetyShield(env, mode=config["shield"])
    return RLlibMultiAgentEnv(env)


def module_id(agent_id: str, policies: str) -> str:
    """The RL module that drives ``agent_id`` (``robot_<i>``): ``shared``, or the agent's own."""
    return "shared" if policies == "shared" else agent_id


def build_config(args: Args):
    """RLlib's PPO config of ``args`` (new API stack: RL modules, env runners, learners)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    from cbf_gym.rl.rllib_env import ShieldAudit

    register_env(ENV_NAME, make_env)
    env_config = {"scenario": args.scenario, "shield": args.shield, "max_steps": args.max_steps}
    agents = make_env(env_config).possible_agents  # (spaces and names; closed by the GC)
    modules = sorted({module_id(a, args.policies) for a in agents})
    hidden = [int(n) for n in args.net.split(",") if n]
    policies = args.policies
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .multi_agent(policies=set(modules), policy_mapping_fn=lambda agent_id, *a, **k: module_id(agent_id, policies))
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={
            m: RLModuleSpec(model_config=DefaultModelConfig(fcnet_hiddens=hidden, fcnet_activation="tanh"))
            for m in modules}))
        .env_runners(num_env_runners=args.env_runners, num_cpus_per_env_runner=1, num_envs_per_env_runner=1,
                     rollout_fragment_length="auto")
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=args.train_batch_size, minibatch_size=args.minibatch_size,
                  num_epochs=args.num_epochs, lr=args.lr, gamma=args.gamma, lambda_=args.lambda_,
                  clip_param=args.clip_param, entropy_coeff=args.entropy_coeff)
        .callbacks(ShieldAudit)
        .debugging(seed=args.seed, log_level="ERROR")
    ), modules


def add_audit(audit: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
    """``audit`` plus the shield counts of one iteration's result (summed over the env runners)."""
    runners = result.get("env_runners", {})
    total = {"steps": audit.get("steps", 0), "intervened": audit.get("intervened", 0),
             "unsafe_applied": audit.get("unsafe_applied", 0), "status": dict(audit.get("status", {}))}
    for key in ("steps", "intervened", "unsafe_applied"):
        total[key] += int(runners.get(f"shield_{key}", 0))
    for k, v in runners.items():
        if k.startswith("shield_status_"):
            name = k[len("shield_status_"):]
            total["status"][name] = total["status"].get(name, 0) + int(v)
    total["intervention_rate"] = total["intervened"] / max(total["steps"], 1)
    total["agent_steps_sampled"] = int(sum(runners.get("num_agent_steps_sampled_lifetime", {}).values()))
    return total


def main(argv: list[str] | None = None) -> dict[str, Any]:
    import ray

    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.address:
        from cbf_gym.rollout.executors import check_address

        if args.address != "auto":
            check_address(args.address)
        ray.init(address=args.address, log_to_driver=False)
    else:
        ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
    config, modules = build_config(args)
    algo = config.build_algo()
    start, history, audit = time.time(), [], {}
    try:
        with open(out / "progress.jsonl", "w") as log:
            for it in range(1, args.iterations + 1):
                result = algo.train()
                runners = result.get("env_runners", {})
                audit = add_audit(audit, result)
                line = {"iteration": it, "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
                        "episode_return_mean": runners.get("episode_return_mean"),
                        "episode_len_mean": runners.get("episode_len_mean"),
                        "agent_steps": audit["agent_steps_sampled"], "shield_steps": audit["steps"],
                        "unsafe_applied": audit["unsafe_applied"],
                        "intervention_rate": round(audit["intervention_rate"], 4), "wall_s": round(time.time() - start, 1)}
                history.append(line)
                log.write(json.dumps(line) + "\n")
                log.flush()
                print(" ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in line.items()),
                      flush=True)
        checkpoint = algo.save_to_path(str((out / "checkpoint").resolve()))
    finally:
        algo.stop()
        ray.shutdown()
    wall = time.time() - start
    summary = {"algo": "ppo", "library": "rllib", "shield": args.shield, "policies": args.policies,
               "modules": modules, "args": dataclasses.asdict(args), "checkpoint": str(checkpoint),
               "shield_audit": audit, "wall_s": round(wall, 1),
               "env_steps_per_s": round(history[-1]["env_steps"] / wall, 1) if history else None}
    (out / "config.json").write_text(json.dumps(summary, indent=1))
    print(f"shield audit: {audit['steps']} agent steps, unsafe_applied={audit['unsafe_applied']}, "
          f"statuses {audit['status']}; checkpoint in {checkpoint}")
    return summary


if __name__ == "__main__":
    main()
