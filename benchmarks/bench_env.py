"""Env throughput: steps per second with and without the ``threat`` shield, one env and N vectorised envs.

Side by side in one run (interleaved rounds, medians reported):

- **one process**: the PettingZoo env ``envs.mobile_cbf_v0.parallel_env()`` (both
  robots act) and the Gymnasium env ``gym.make("MobileCBF-v0", co_agent=None)``
  (robot 1 stands still) and ``gym.make("MobileCBF-v0")`` (robot 1 driven by
  the default co-agent, the paper controller), each bare and wrapped in the
  ``threat`` shield (``shields.ParallelSafetyShield`` / ``shields.SafetyShield``);
- **N vectorised envs**: Stable-Baselines3 ``SubprocVecEnv`` over
  ``gym.make("MobileCBF-v0", co_agent=None)``, bare and shielded, N = 1, 2, 4
  (the machine's cores and twice that); steps/s counts env steps of all
  workers;
- **where the time goes** in one step of the shielded two-robot env: the world
  step (humans from their kept poses, robot kinematics; PyBullet bodies are
  posed only when the ground truth queries them), the segment-model distances
  and ground truth, the observations, and the two shield calls.

The policy is excluded: actions are uniform random within the limits,
sampled before timing (so the robots do run into humans and episodes end and
reset, as in training; resets are counted in the time). Writes
``benchmarks/results/bench_env.json``.

Run: ``python -m benchmarks.bench_env`` (about 2 min; ``--quick``: about 40 s).
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict
from typing import Any, Callable

import numpy as np

from benchmarks.common import machine, native_output_silenced, write_json

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from cbf_gym.config import RobotConfig

LIMITS = RobotConfig().action_limits


def random_actions(count: int, robots: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(count, robots, LIMITS.size)) * LIMITS


# -- one process ---------------------------------------------------------------------------------------------
class ParallelRunner:
    """Steps a PettingZoo env (optionally shielded) with pre-sampled actions, resetting finished episodes."""

    def __init__(self, shield: bool) -> None:
        from envs.mobile_cbf_v0 import parallel_env
        from shields import ParallelSafetyShield

        with native_output_silenced():
            env = parallel_env(scenario="paper")
        self.env = ParallelSafetyShield(env, mode="threat") if shield else env
        self.actions = random_actions(1000, 2)
        self.k = 0
        self.episode = 0
        self.env.reset(seed=0)

    def run(self, steps: int) -> None:
        env, actions = self.env, self.actions
        for _ in range(steps):
            if not env.agents:
                self.episode += 1
                env.reset(seed=self.episode)
            a = actions[self.k % len(actions)]
            env.step({agent: a[j] for j, agent in enumerate(env.agents)})
            self.k += 1

    def close(self) -> None:
        self.env.close()


class GymRunner:
    """Steps ``MobileCBF-v0`` (optionally shielded) with pre-sampled actions."""

    def __init__(self, shield: bool, co_agent: str | None) -> None:
        import gymnasium as gym
        from shields import SafetyShield

        with native_output_silenced():
            env = gym.make("MobileCBF-v0", co_agent=co_agent)
        self.env = SafetyShield(env, mode="threat") if shield else env
        self.actions = random_actions(1000, 1)[:, 0].astype(np.float32)
        self.k = 0
        self.env.reset(seed=0)

    def run(self, steps: int) -> None:
        env, actions = self.env, self.actions
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[self.k % len(actions)])
            self.k += 1
            if terminated or truncated:
                env.reset(seed=self.k)

    def close(self) -> None:
        self.env.close()


def single_process(rounds: int, steps: int) -> dict[str, dict[str, float]]:
    runners: dict[str, Any] = {
        "parallel_env, 2 robots": ParallelRunner(False),
        "parallel_env, 2 robots + threat shield": ParallelRunner(True),
        "MobileCBF-v0, co_agent=None": GymRunner(False, None),
        "MobileCBF-v0, co_agent=None + threat shield": GymRunner(True, None),
        "MobileCBF-v0, co_agent=paper (default)": GymRunner(False, "paper"),
        "MobileCBF-v0, co_agent=paper + threat shield": GymRunner(True, "paper"),
    }
    wall: dict[str, list[float]] = defaultdict(list)
    cpu: dict[str, list[float]] = defaultdict(list)
    names = list(runners)
    for runner in runners.values():
        runner.run(20)  # warm-up
    for r in range(rounds):
        for name in names[r % len(names):] + names[: r % len(names)]:
            start, start_cpu = time.perf_counter(), time.thread_time()
            runners[name].run(steps)
            wall[name].append((time.perf_counter() - start) / steps)
            cpu[name].append((time.thread_time() - start_cpu) / steps)
    for runner in runners.values():
        runner.close()
    return {name: {"steps_per_s": 1.0 / float(np.median(wall[name])), "ms_per_step": 1e3 * float(np.median(wall[name])),
                   "cpu_ms_per_step": 1e3 * float(np.median(cpu[name])),
                   "steps_per_s_best_round": 1.0 / float(np.min(wall[name]))} for name in names}


# -- vectorised -------------------------------------------------------------------------------------------------
def _make_env(shield: bool) -> Callable[[], Any]:
    def make():
        import gymnasium as gym

        import cbf_gym  # noqa: F401
        from shields import SafetyShield

        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        with native_output_silenced():
            env = gym.make("MobileCBF-v0", co_agent=None)
        return SafetyShield(env, mode="threat") if shield else env
    return make


def vectorised(counts: list[int], rounds: int, steps: int) -> dict[str, dict[str, float]]:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    out: dict[str, dict[str, float]] = {}
    for shield in (False, True):
        for n in counts:
            vec = SubprocVecEnv([_make_env(shield) for _ in range(n)], start_method="forkserver")
            try:
                vec.seed(0)
                vec.reset()
                actions = random_actions(steps, n, seed=n).astype(np.float32)
                for k in range(10):  # warm-up
                    vec.step(actions[k])
                rates = []
                for _ in range(rounds):
                    start = time.perf_counter()
                    for k in range(steps):
                        vec.step(actions[k])
                    rates.append(n * steps / (time.perf_counter() - start))
            finally:
                vec.close()
            name = f"SubprocVecEnv x{n}{' + threat shield' if shield else ''}"
            out[name] = {"envs": n, "steps_per_s": float(np.median(rates)), "steps_per_s_best_round": float(max(rates))}
            print(f"  {name:38s} {out[name]['steps_per_s']:9.0f} steps/s", flush=True)
    return out


# -- where the time goes ---------------------------------------------------------------------------------------
def breakdown(steps: int) -> dict[str, float]:
    """Inclusive times (us per env step) of the parts of one shielded two-robot step (wrapped timers)."""
    from cbf_gym.shield.filter import SafetyFilter

    runner = ParallelRunner(True)
    base = runner.env.unwrapped
    world = base.world
    totals: dict[str, float] = defaultdict(float)

    def timed(name: str, fn: Callable) -> Callable:
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[name] += time.perf_counter() - start
        return wrapper

    world.step = timed("world step (humans, robot kinematics)", world.step)
    world.model.forward_many = timed("  of which robot forward kinematics (compiled)", world.model.forward_many)
    totals["shield: SafetyFilter (2 robots)"] = totals["world step (humans, robot kinematics)"] = 0.0
    world.ground_truths = timed(
        "ground truth (segment-model gate, getClosestPoints branch and bound; bodies posed here)", world.ground_truths)
    base._measure = timed("measurements (segment model distances + ground truth)", base._measure)
    base._observe = timed("observations", base._observe)
    filt = runner.env.filter
    call = SafetyFilter.__call__
    filt_calls = timed("shield: SafetyFilter (2 robots)", lambda *a, **k: call(filt, *a, **k))
    type(filt).__call__ = lambda self, *a, **k: filt_calls(*a, **k) if self is filt else call(self, *a, **k)
    try:
        runner.run(20)
        totals.clear()
        start = time.perf_counter()
        runner.run(steps)
        total = time.perf_counter() - start
    finally:
        type(filt).__call__ = call
        runner.close()
    parts = {name: 1e6 * t / steps for name, t in totals.items()}
    parts["measurements, other than ground truth"] = (
        parts.pop("measurements (segment model distances + ground truth)")
        - parts["ground truth (segment-model gate, getClosestPoints branch and bound; bodies posed here)"])
    parts["everything else (shield wrapper: tracks, obstacle sets; env: actions, rewards, infos)"] = (
        1e6 * total / steps - sum(v for k, v in parts.items() if not k.startswith("  of which")))
    parts["total"] = 1e6 * total / steps
    order = ["shield: SafetyFilter (2 robots)", "world step (humans, robot kinematics)"]
    return {k: parts[k] for k in order if k in parts} | {k: v for k, v in parts.items() if k not in order}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer and shorter rounds (about 40 s)")
    parser.add_argument("--envs", default=None, help="comma-separated SubprocVecEnv sizes (default 1,2,4)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    rounds, steps = (2, 100) if args.quick else (5, 300)
    counts = [int(x) for x in (args.envs or "1,2,4").split(",")]
    started = time.time()
    report: dict[str, Any] = {"machine_start": machine(), "quick": args.quick, "rounds": rounds,
                              "steps_per_round": steps, "policy": "uniform random actions within the limits"}

    print(f"one process, {rounds} interleaved rounds of {steps} steps (median):")
    report["single_process"] = single = single_process(rounds, steps)
    print(f"{'':48s} {'steps/s':>9s} {'ms/step':>8s} {'cpu ms':>7s}")
    for name, row in single.items():
        print(f"{name:48s} {row['steps_per_s']:9.0f} {row['ms_per_step']:8.2f} {row['cpu_ms_per_step']:7.2f}")
    pairs = [("parallel_env, 2 robots", "parallel_env, 2 robots + threat shield"),
             ("MobileCBF-v0, co_agent=None", "MobileCBF-v0, co_agent=None + threat shield"),
             ("MobileCBF-v0, co_agent=paper (default)", "MobileCBF-v0, co_agent=paper + threat shield")]
    report["shield_cost_ratio"] = {}
    for bare, shielded in pairs:
        ratio = single[bare]["steps_per_s"] / single[shielded]["steps_per_s"]
        report["shield_cost_ratio"][shielded] = ratio
        print(f"  the shield slows {bare!r} by x{ratio:.2f}")

    print(f"\nwhere the time goes in one step of the shielded two-robot env ({steps} steps):")
    report["breakdown_us"] = parts = breakdown(steps)
    for name, us in parts.items():
        print(f"  {name:86s} {us:8.0f} us ({us / parts['total']:4.0%})")

    print(f"\nSubprocVecEnv over MobileCBF-v0 (co_agent=None), {rounds} rounds of {steps // 2} steps per env:")
    report["vectorised"] = vectorised(counts, rounds, steps // 2)
    report["machine_end"] = {"load_average_1_5_15": list(os.getloadavg())}
    report["seconds"] = time.time() - started
    print(f"wrote {write_json('bench_env', report, args.out)} ({report['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
