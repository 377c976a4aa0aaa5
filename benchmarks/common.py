"""Shared pieces of the benchmark scripts: the machine, interleaved timing, recorded states, JSON.

Every script measures its alternatives side by side in one run: the methods
are timed in interleaved passes (the order rotates every pass), so a slow
spell of a shared machine hits all of them alike, and the ratios are taken
between medians of the same run.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from typing import Any

# One BLAS thread, set before numpy loads: on this shared 2-core machine OpenBLAS's threads make
# scipy's L-BFGS-B (the paper-style baseline) 10-25x slower, which would flatter our ratios. The
# shield's own arrays are far below OpenBLAS's threading thresholds either way.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

RESULTS = os.path.join(ROOT, "benchmarks", "results")


def machine() -> dict[str, Any]:
    """CPU, core count, load and the versions that matter for the timings."""
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "nproc": os.cpu_count(),
        "load_average_1_5_15": list(os.getloadavg()),
    }
    for package in ("numpy", "scipy", "pybullet", "piqp", "daqp", "qpsolvers", "quadprog", "osqp", "gymnasium",
                    "pettingzoo", "stable_baselines3"):
        try:
            info[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            info[package] = None
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout.splitlines()
        info["lscpu"] = [line for line in lscpu if line.split(":")[0].strip() in
                         ("Architecture", "CPU(s)", "Model name", "Thread(s) per core", "Core(s) per socket",
                          "CPU max MHz", "L2 cache", "L3 cache", "Hypervisor vendor")]
    except (OSError, subprocess.SubprocessError):
        info["lscpu"] = []
    return info


def cpu_times() -> list[int]:
    """The machine's CPU time counters (``/proc/stat``: user nice system idle iowait irq softirq steal), or []."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return []


def steal_share(before: list[int], after: list[int]) -> float | None:
    """Share of the CPU time between two :func:`cpu_times` that the hypervisor gave to other guests (steal).

    On a shared VM it moves every wall-clock figure: read the ratios measured side by side, not the figures.
    """
    if not before or not after:
        return None
    delta = [b - a for a, b in zip(before, after)]
    return delta[7] / max(sum(delta), 1)


def summary(seconds: Sequence[float]) -> dict[str, float]:
    """Median, p99, mean and min of per-call times, in microseconds."""
    us = np.asarray(seconds, dtype=float) * 1e6
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "mean_us": float(us.mean()), "min_us": float(us.min()), "calls": int(us.size)}


def interleaved(methods: dict[str, Callable[[Any], Any]], items: Sequence[Any], passes: int,
                warmup: int = 1, cpu: dict[str, list[float]] | None = None) -> dict[str, list[float]]:
    """Per-call wall times (s) of every method on every item, over ``passes`` interleaved passes.

    A pass runs each method over all items; the order of the methods rotates
    from pass to pass. With ``cpu`` (a dict), the thread's CPU time of every
    call is appended there too: on a shared machine it leaves out the time the
    process waited for a core (but not the slowdown of sharing caches).
    """
    names = list(methods)
    for _ in range(warmup):
        for name in names:
            for item in items[: max(1, len(items) // 10)]:
                methods[name](item)
    times: dict[str, list[float]] = {name: [] for name in names}
    if cpu is not None:
        for name in names:
            cpu.setdefault(name, [])
    clock, cpu_clock = time.perf_counter, time.thread_time
    for r in range(passes):
        for name in names[r % len(names):] + names[: r % len(names)]:
            fn, out = methods[name], times[name]
            if cpu is None:
                for item in items:
                    start = clock()
                    fn(item)
                    out.append(clock() - start)
            else:
                cpu_out = cpu[name]
                for item in items:
                    start, start_cpu = clock(), cpu_clock()
                    fn(item)
                    out.append(clock() - start)
                    cpu_out.append(cpu_clock() - start_cpu)
    return times


@dataclass
class RobotStep:
    """What the shield of one robot sees at one step of a recorded episode."""

    state: Any  # cbf_gym.core.kinematics.RobotState
    obstacles: Any  # cbf_gym.core.obstacles.ObstacleSet
    nu_ref: np.ndarray  # the paper controller's nominal action (agents.classical.DCBFAgent.reference)
    target: np.ndarray  # (4, 4)
    robot_index: int
    step: int


def interleaved_env_steps(envs: dict[Any, Any], actions: np.ndarray, blocks: int, block: int) -> dict[Any, list[float]]:
    """Wall time (s) of every step of every env in ``envs``, over ``blocks`` rounds of ``block`` steps each.

    The order of the envs rotates from round to round, so a slow spell of the shared machine hits every one
    alike. Each env is reset with seed 0 first and closed after; its step k takes ``actions[k]`` (one row per
    robot, in ``possible_agents``' order).
    """
    keys = list(envs)
    times: dict[Any, list[float]] = {key: [] for key in keys}
    for env in envs.values():
        env.reset(seed=0)
    for b in range(blocks):
        for key in keys[b % len(keys):] + keys[:b % len(keys)]:
            env, out = envs[key], times[key]
            for _ in range(block):
                act = {a: actions[len(out), j] for j, a in enumerate(env.possible_agents)}
                start = time.perf_counter()
                env.step(act)
                out.append(time.perf_counter() - start)
    for env in envs.values():
        env.close()
    return times


def record_paper_episode(max_steps: int | None = None,
                         on_step: Callable[[Any, RobotStep], None] | None = None,
                         scenario: Any = "paper") -> list[RobotStep]:
    """Run the ``paper`` agent on every robot of ``scenario`` for one episode and record every robot step.

    ``on_step(world, robot_step)`` is called with the PyBullet world
    (:class:`envs.world.World`) posed at the recorded state.
    """
    from agents import make_agent
    from cbf_gym.config import WorldConfig
    from envs.mobile_cbf_v0 import parallel_env

    config = WorldConfig(max_steps=max_steps) if max_steps else WorldConfig()
    with native_output_silenced():
        env = parallel_env(scenario=scenario, world_config=config)
    try:
        obs, infos = env.reset(seed=0)
        agents = {a: make_agent("paper", robot_index=i) for i, a in enumerate(env.possible_agents)}
        steps: list[RobotStep] = []
        step = 0
        while env.agents:
            for agent in env.agents:
                info = infos[agent]
                world, i = info["world"], info["robot_index"]
                steps.append(RobotStep(world.robots[i], world.obstacles(i), agents[agent].reference(info),
                                       world.targets[i], i, step))
                if on_step is not None:
                    on_step(env.world, steps[-1])
            actions = {agent: agents[agent].act(obs[agent], infos[agent]) for agent in env.agents}
            obs, _, _, _, infos = env.step(actions)
            step += 1
        return steps
    finally:
        env.close()


def write_json(name: str, result: dict[str, Any], out: str | None = None) -> str:
    path = out or os.path.join(RESULTS, f"{name}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(result, f, indent=2)
    return path


@contextlib.contextmanager
def native_output_silenced():
    """Send the C-level stdout/stderr to /dev/null (PyBullet's URDF importer warns about every humanoid)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [devnull]:
            os.close(fd)
