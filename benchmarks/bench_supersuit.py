"""Parameter sharing for SB3: SuperSuit's VecEnv path against ours (:class:`cbf_gym.rl.vec_env.SharedPolicyVecEnv`).

The PettingZoo docs train SB3 with one shared policy through SuperSuit:
``black_death_v3`` -> ``pettingzoo_env_to_vec_env_v1`` -> ``concat_vec_envs_v1(..., base_class="stable_baselines3")``.
Side by side in one run, on the same parallel env (shield ``threat`` in front, 2 envs x 2 robots):

1. **Semantics**: the paper scenario with robot 0's target where its end effector starts (it succeeds
   at step 1) and a 5-step limit; zero actions. Per step, each slot's ``done``, whether its episode's
   success is reported, and whether a terminal observation comes with the done. SB3 needs: robot 0's
   slot done at step 1 (a terminal episode, not bootstrapped), robot 1's at step 5 (truncated).
2. **Throughput**: random actions, within one episode (SuperSuit's path cannot end one here), both VecEnvs stepped in interleaved blocks.

Prints both and writes ``benchmarks/results/bench_supersuit.json``. Run: ``python -m benchmarks.bench_supersuit``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import machine, native_output_silenced, write_json


def _robot_0_done_scenario():
    """The paper scenario, robot 0's target moved to where its end effector starts."""
    from cbf_gym.scenarios import RobotSpec, Scenario, paper_scenario
    from envs.mobile_cbf_v0 import parallel_env

    scenario = paper_scenario()
    env = parallel_env(scenario=scenario)
    _, infos = env.reset(seed=0)
    ee = infos["robot_0"]["world"].robots[0].ee_pose[:3, 3]
    env.close()
    return Scenario("robot-0-done", (RobotSpec(scenario.robots[0].start, (0.0, 0.0, 0.0, *ee)), scenario.robots[1]),
                    scenario.humans)


def _parallel(scenario, max_steps: int, shield: str):
    from cbf_gym.config import WorldConfig
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    env = parallel_env(scenario=scenario, scenario_seeds=list(range(40)), world_config=WorldConfig(max_steps=max_steps))
    return ParallelSafetyShield(env, mode=shield) if shield != "none" else env


def supersuit_vec_env(scenario, n: int, max_steps: int, shield: str):
    """The PettingZoo docs' SB3 path; ``concat_vec_envs_v1`` copies the env by pickling it, so each
    copy is built by a factory instead (``MarkovVectorEnv`` per env, then ``ConcatVecEnv``)."""
    import supersuit as ss
    from supersuit.vector import ConcatVecEnv
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    def one():
        return ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(_parallel(scenario, max_steps, shield)))

    return SB3VecEnvWrapper(ConcatVecEnv([one for _ in range(n)]))


def ours_vec_env(scenario, n: int, max_steps: int, shield: str):
    from cbf_gym.rl.vec_env import SharedPolicyVecEnv

    # every env in this process, as SuperSuit's concat_vec_envs_v1 steps them
    return SharedPolicyVecEnv([lambda: _parallel(scenario, max_steps, shield) for _ in range(n)], in_process=n)


def semantics(make, steps: int = 6) -> list[dict]:
    """Per step: dones, which slots report success, which carry a terminal observation (or an error)."""
    scenario = _robot_0_done_scenario()
    venv = make(scenario, 2, 5, "threat")
    out = []
    try:
        venv.reset()
        limits = None
        for _ in range(steps):
            try:
                _, _, dones, infos = venv.step(np.zeros((venv.num_envs, 11), np.float32))
            except Exception as exc:  # noqa: BLE001 - recorded, part of the comparison
                out.append({"error": f"{type(exc).__name__}: {exc}"})
                break
            out.append({"done": [bool(d) for d in dones],
                        "success_reported": [("is_success" in i) or bool(i.get("reached") and d)
                                             for i, d in zip(infos, dones)],
                        "terminal_observation": ["terminal_observation" in i for i in infos]})
        del limits
    finally:
        venv.close()
    return out


def throughput(blocks: int, block: int, max_steps: int) -> dict[str, float]:
    from envs.mobile_cbf_v0 import parallel_env

    limits = parallel_env().unwrapped.limits
    makers = {"supersuit": (supersuit_vec_env, limits), "ours": (ours_vec_env, np.ones_like(limits))}
    envs, rng, elapsed = {}, np.random.default_rng(0), {k: 0.0 for k in makers}
    seed_error = {k: False for k in makers}
    for name, (make, scale) in makers.items():
        envs[name] = make("random", 2, max_steps, "threat")
        try:
            envs[name].seed(0)  # what SB3's set_random_seed calls
        except AttributeError:  # SuperSuit's SB3VecEnvWrapper: ConcatVecEnv has no seed()
            seed_error[name] = True
        envs[name].reset()
    names = list(makers)
    for b in range(blocks):
        for name in names[b % 2:] + names[:b % 2]:
            venv, scale = envs[name], makers[name][1]
            start = time.perf_counter()
            for _ in range(block):
                venv.step((rng.uniform(-1, 1, (venv.num_envs, 11)) * scale).astype(np.float32))
            elapsed[name] += time.perf_counter() - start
    for venv in envs.values():
        venv.close()
    # robot steps per second: every slot is a robot step
    return {name: blocks * block * 4 / t for name, t in elapsed.items()}, seed_error


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--blocks", type=int, default=6)
    p.add_argument("--block", type=int, default=50, help="VecEnv steps per block")
    p.add_argument("--max-steps", type=int, default=400,
                   help="episode limit of the throughput envs: above blocks x block, as SuperSuit's black "
                        "death never ends an episode (see the semantics)")
    args = p.parse_args()
    with native_output_silenced():
        sem = {"supersuit": semantics(supersuit_vec_env), "ours": semantics(ours_vec_env)}
        rate, seed_error = throughput(args.blocks, args.block, args.max_steps)
    for name, rows in sem.items():
        print(f"{name}: semantics, slots (env 0 robot 0, env 0 robot 1, env 1 robot 0, env 1 robot 1)")
        for t, row in enumerate(rows, 1):
            print(f"  step {t}: {row}")
    print(f"robot steps/s: supersuit {rate['supersuit']:.0f}, ours {rate['ours']:.0f}, "
          f"ratio ours/supersuit {rate['ours'] / rate['supersuit']:.2f}")
    print("VecEnv.seed() raises (SB3 calls it when a model is built with a seed):", seed_error)
    print("wrote", write_json("bench_supersuit", {"machine": machine(), "semantics": sem, "robot_steps_per_s": rate, "seed_raises": seed_error,
                                                 "settings": vars(args)}))


if __name__ == "__main__":
    main()
