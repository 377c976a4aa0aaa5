"""Scale-out side by side in one run: evaluation episodes/s on the pool and on Ray, RLlib sampling against SB3.

1. Evaluation: the same ``--episodes`` episodes (agent ``ours``, ``random``
   scenario, ``TEST_SEEDS``, ``--max-steps`` steps) through
   :func:`cbf_gym.rollout.run_jobs` with ``--executor pool`` and ``ray`` at 1 and 2
   workers. Starting the workers (spawned processes, or a local Ray, each
   loading the imports and compiled kernels: one 1-step episode per worker)
   is timed apart from the episodes; episodes/s are given without and with
   it. The configurations run in a rotating order over the passes; medians.
2. Sampling (the policy's forward pass and the env step through the shield,
   no learning): RLlib's PPO with 2 env runners on the two-robot env through
   ``ParallelSafetyShield`` (:mod:`train_rllib`'s pipeline; both robots
   shielded, one shared policy) against SB3's PPO policy on ``SubprocVecEnv``
   of 2 single-robot envs through ``SafetyShield`` (``train.py``'s pipeline;
   the other robot stands still, unshielded). Env steps/s, and shielded robot
   steps/s (2 per env step on RLlib, 1 on SB3).

Writes ``benchmarks/results/bench_scale.json``. Run:
``python -m benchmarks.bench_scale`` (about 5 min on 2 cores; ``--quick`` about 2).
Needs the ``ray`` and ``rl`` extras.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from benchmarks.common import machine, write_json


def evaluation(episodes: int, max_steps: int, passes: int) -> dict[str, Any]:
    from cbf_gym.rollout.executors import make_executor
    from cbf_gym.scenarios import TEST_SEEDS
    from cbf_gym.rollout import run_job, run_jobs

    jobs = [("ours", "random", int(s), max_steps, None, None) for s in TEST_SEEDS[:episodes]]
    configs = [(b, w) for b in ("pool", "ray") for w in (1, 2)]
    starts: dict[str, list[float]] = {f"{b}/{w}": [] for b, w in configs}
    walls: dict[str, list[float]] = {f"{b}/{w}": [] for b, w in configs}
    run_jobs(jobs[:1], 1, False)  # compile and cache the kernels once, outside the timings
    for p in range(passes):
        for executor, workers in configs[p % len(configs):] + configs[: p % len(configs)]:
            key = f"{executor}/{workers}"
            start = time.perf_counter()
            with make_executor(executor, workers) as runner:
                # Start every worker and load its imports and kernels: one 1-step episode each.
                list(runner.imap(run_job, [("ours", "random", int(TEST_SEEDS[0]), 1, None, None)] * workers))
                started = time.perf_counter()
                list(runner.imap(run_job, jobs))
                end = time.perf_counter()
            starts[key].append(started - start)
            walls[key].append(end - started)
    rows = {}
    for key in walls:
        wall, start = float(np.median(walls[key])), float(np.median(starts[key]))
        rows[key] = {"start_s": start, "wall_s": wall, "episodes_per_s": episodes / wall,
                     "episodes_per_s_with_start": episodes / (wall + start), "walls": walls[key]}
    base = rows["pool/1"]["episodes_per_s"]
    for r in rows.values():
        r["speedup_vs_pool_1"] = r["episodes_per_s"] / base
    return {"episodes": episodes, "max_steps": max_steps, "passes": passes, "configs": rows}


def rllib_sampling(steps: int) -> dict[str, Any]:
    import ray

    import train_rllib

    args = train_rllib.parse_args(["--env-runners", "2", "--max-steps", "150", "--policies", "shared"])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        config, _ = train_rllib.build_config(args)
        algo = config.build_algo()
        per_runner = steps // 2

        def sample(runner):
            episodes = runner.sample(num_timesteps=per_runner, random_actions=False)
            return sum(e.env_steps() for e in episodes)

        algo.env_runner_group.foreach_env_runner(sample, local_env_runner=False)  # warm up
        start = time.perf_counter()
        counts = algo.env_runner_group.foreach_env_runner(sample, local_env_runner=False)
        wall = time.perf_counter() - start
        algo.stop()
    finally:
        ray.shutdown()
    env_steps = int(sum(counts))
    return {"env_steps": env_steps, "wall_s": wall, "env_steps_per_s": env_steps / wall,
            "shielded_robot_steps_per_s": 2 * env_steps / wall, "processes": 2}


def sb3_sampling(steps: int) -> dict[str, Any]:
    from stable_baselines3 import PPO

    import train

    args = train.parse_args(["--n-envs", "2", "--co-agent", "none", "--max-steps", "150", "--no-progress"])
    from cbf_gym.scenarios import TRAIN_SEEDS

    venv = train.make_vec_env(args, 2, list(TRAIN_SEEDS), None)
    try:
        model = PPO("MlpPolicy", venv, device="cpu", policy_kwargs={"net_arch": [128, 128]}, seed=0)
        obs = venv.reset()

        def run(n: int) -> None:
            nonlocal obs
            for _ in range(n):
                action, _ = model.predict(obs, deterministic=False)
                obs, _, _, _ = venv.step(action)

        run(50)  # warm up
        start = time.perf_counter()
        per_env = steps // 2
        run(per_env)
        wall = time.perf_counter() - start
    finally:
        venv.close()
    env_steps = per_env * 2
    return {"env_steps": env_steps, "wall_s": wall, "env_steps_per_s": env_steps / wall,
            "shielded_robot_steps_per_s": env_steps / wall, "processes": 2}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer episodes and steps")
    parser.add_argument("--out", default=None)
    a = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    episodes, max_steps, passes, steps = (4, 40, 1, 600) if a.quick else (12, 100, 1, 3000)
    result: dict[str, Any] = {"machine": machine()}
    result["evaluation"] = evaluation(episodes, max_steps, passes)
    for name, row in result["evaluation"]["configs"].items():
        print(f"evaluation {name:7s}: {row['episodes_per_s']:.3f} episodes/s once started "
              f"({row['speedup_vs_pool_1']:.2f}x pool/1), start {row['start_s']:.1f} s, "
              f"{row['episodes_per_s_with_start']:.3f} episodes/s with it", flush=True)
    result["sampling"] = {"rllib": rllib_sampling(steps), "sb3_subproc": sb3_sampling(steps)}
    rl, sb = result["sampling"]["rllib"], result["sampling"]["sb3_subproc"]
    result["sampling"]["rllib_over_sb3_env_steps"] = rl["env_steps_per_s"] / sb["env_steps_per_s"]
    result["sampling"]["rllib_over_sb3_shielded_steps"] = rl["shielded_robot_steps_per_s"] / sb["shielded_robot_steps_per_s"]
    for name, row in (("RLlib, 2 env runners", rl), ("SB3 SubprocVecEnv(2)", sb)):
        print(f"sampling {name}: {row['env_steps_per_s']:.1f} env steps/s, "
              f"{row['shielded_robot_steps_per_s']:.1f} shielded robot steps/s", flush=True)
    print(f"RLlib / SB3: {result['sampling']['rllib_over_sb3_env_steps']:.2f}x env steps, "
          f"{result['sampling']['rllib_over_sb3_shielded_steps']:.2f}x shielded robot steps")
    print("wrote", write_json("bench_scale", result, a.out))


if __name__ == "__main__":
    main()
