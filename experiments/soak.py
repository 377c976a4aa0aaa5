"""Soak test: many short episodes in one process, no memory growth, no leaked PyBullet clients.

    python -m experiments.soak                       # 1000 episodes x 30 steps (docs/safety.md)
    python -m experiments.soak --episodes 100 --steps 10 --out /tmp/soak.json   # a quick look

Episodes rotate through scenarios (``paper``, ``crossing``, ``dense``, ``random``
with test seeds), agents (adversarial, classical, random), shield modes
(``none`` and each mode) and sensor faults (none, random dropouts). Every
``--new-env-every``-th episode closes the env and makes a new one of another
kind (PettingZoo, shielded, shielded over sensor faults, Gymnasium +
``SafetyShield``); the others reuse it with ``reset`` (for ``random`` a new
seed, so the world rebuilds its bodies in the same client).

Every ``--sample-every`` episodes: the traced Python heap (``tracemalloc``,
current and peak), the resident set size (``VmRSS`` of ``/proc/self/status``),
the PyBullet clients still connected among every id ever handed out
(``pybullet.isConnected``), and the bodies in the live env's client. The
summary fits a line to RSS and to the traced heap after the warm-up and
reports the growth per 1000 episodes. Writes ``--out`` (JSON) and
``--figure``.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SCENARIOS = ("paper", "crossing", "dense", "random")
AGENTS = ("chase", "random", "bangbang", "paper", "proximity", "nominal", "dwa_apf")
MODES = ("none", "threat", "proximity", "blend", "all")
ENV_KINDS = ("parallel", "shield", "faults", "gym")


def rss_kib() -> int:
    """Resident set size of this process (KiB), from /proc/self/status."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("VmRSS not found in /proc/self/status")


def _quiet() -> None:
    # PyBullet prints URDF warnings for every humanoid it loads (C level): keep stdout to our lines.
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # (errors still go to stderr)
    global _STDOUT
    _STDOUT = os.fdopen(saved, "w", buffering=1)


_STDOUT = sys.stdout


def say(text: str) -> None:
    _STDOUT.write(text + "\n")
    _STDOUT.flush()


class Rotation:
    """The env, agents and settings of episode ``k`` (deterministic in ``k``)."""

    def __init__(self, steps: int) -> None:
        from cbf_gym.config import WorldConfig
        from cbf_gym.scenarios import TEST_SEEDS

        self.config = WorldConfig(max_steps=steps)
        self.seeds = list(TEST_SEEDS[:50])
        self.env: Any = None
        self.kind = ""
        self.scenario = ""
        self.clients: set[int] = set()
        self.envs_made = 0

    def make(self, k: int) -> None:
        import gymnasium as gym

        import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
        from envs.faults import SensorFaults
        from envs.mobile_cbf_v0 import parallel_env
        from shields import ParallelSafetyShield, SafetyShield

        if self.env is not None:
            self.env.close()
        self.kind = ENV_KINDS[(k // 7) % len(ENV_KINDS)]
        self.scenario = SCENARIOS[(k // 3) % len(SCENARIOS)]
        kwargs: dict[str, Any] = {"scenario": self.scenario, "world_config": self.config}
        if self.scenario == "random":
            kwargs["scenario_seeds"] = self.seeds
        mode = MODES[1 + k % (len(MODES) - 1)]
        if self.kind == "gym":
            self.env = SafetyShield(gym.make("MobileCBF-v0", co_agent=None, **kwargs), mode=mode)
            base = self.env.unwrapped.parallel
        else:
            base = parallel_env(**kwargs)
            self.env = base
            if self.kind == "faults":
                self.env = ParallelSafetyShield(SensorFaults(base, dropout_prob=0.1, keypoint_prob=0.05, seed=k),
                                                mode=mode)
            elif self.kind == "shield":
                self.env = ParallelSafetyShield(base, mode=mode)
        self.base = base
        self.clients.add(base.world.client)  # PyBullet reuses the ids of disconnected clients
        self.envs_made += 1

    def episode(self, k: int) -> int:
        """Run episode ``k``; the number of steps taken."""
        from agents import make_agent

        name = AGENTS[k % len(AGENTS)]
        seed = self.seeds[k % len(self.seeds)]
        if isinstance(self.env, __import__("gymnasium").Env):
            obs, info = self.env.reset(seed=seed)
            agent = make_agent(name, 0)
            agent.reset(seed=k)
            steps = 0
            for _ in range(self.config.max_steps):
                obs, _, term, trunc, info = self.env.step(np.asarray(agent.act(obs, info), dtype=np.float32))
                steps += 1
                if term or trunc:
                    break
            return steps
        obs, infos = self.env.reset(seed=seed)
        agents = {a: make_agent(name, i) for i, a in enumerate(self.env.possible_agents)}
        for i, a in enumerate(agents.values()):
            a.reset(seed=k * 10 + i)
        steps = 0
        while self.env.agents:
            obs, _, _, _, infos = self.env.step({a: agents[a].act(obs[a], infos[a]) for a in self.env.agents})
            steps += 1
        return steps

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


def connected(clients: set[int]) -> int:
    import pybullet as p

    top = max(clients, default=0) + 8  # ids beyond those handed out, in case one leaked unrecorded
    return sum(p.isConnected(physicsClientId=i) for i in range(top))


def soak(episodes: int, steps: int, new_env_every: int, sample_every: int, warmup: int) -> dict[str, Any]:
    import pybullet as p

    rot = Rotation(steps)
    tracemalloc.start(1)
    samples = []
    start = time.perf_counter()
    total_steps = 0
    for k in range(episodes):
        if k % new_env_every == 0:
            rot.make(k)
        total_steps += rot.episode(k)
        if (k + 1) % sample_every == 0 or k == 0:
            gc.collect()
            current, peak = tracemalloc.get_traced_memory()
            sample = {"episode": k + 1, "rss_kib": rss_kib(), "traced_kib": current / 1024, "peak_kib": peak / 1024,
                      "clients_connected": connected(rot.clients), "envs_made": rot.envs_made,
                      "client_ids_seen": len(rot.clients),
                      "bodies_in_live_client": p.getNumBodies(physicsClientId=rot.base.world.client),
                      "gc_objects": len(gc.get_objects()), "seconds": time.perf_counter() - start,
                      "env_kind": rot.kind, "scenario": rot.scenario}
            samples.append(sample)
            say(f"  episode {k + 1:5d}: RSS {sample['rss_kib'] / 1024:7.1f} MiB, traced "
                f"{sample['traced_kib'] / 1024:6.1f} MiB, clients connected {sample['clients_connected']}, "
                f"envs made {sample['envs_made']}, bodies {sample['bodies_in_live_client']}, "
                f"{sample['seconds'] / 60:.1f} min")
    rot.close()
    gc.collect()
    after_close = connected(rot.clients)
    tracemalloc.stop()
    steady = [s for s in samples if s["episode"] >= warmup]
    ep = np.array([s["episode"] for s in steady], dtype=float)

    def per_1000(key: str) -> float:
        if ep.size < 2:
            return float("nan")
        return float(np.polyfit(ep, [s[key] for s in steady], 1)[0] * 1000.0)

    return {
        "episodes": episodes, "steps_per_episode": steps, "total_steps": total_steps,
        "new_env_every": new_env_every, "warmup": warmup, "seconds": time.perf_counter() - start,
        "envs_made": rot.envs_made, "client_ids_seen": len(rot.clients), "clients_connected_after_close": after_close,
        "rss_growth_kib_per_1000_episodes": per_1000("rss_kib"),
        "traced_growth_kib_per_1000_episodes": per_1000("traced_kib"),
        "gc_objects_growth_per_1000_episodes": per_1000("gc_objects"),
        "rss_first_last_mib": [samples[0]["rss_kib"] / 1024, samples[-1]["rss_kib"] / 1024],
        "traced_steady_min_max_mib": [min(s["traced_kib"] for s in steady) / 1024 if steady else None,
                                      max(s["traced_kib"] for s in steady) / 1024 if steady else None],
        "max_bodies_in_live_client": max(s["bodies_in_live_client"] for s in samples),
        "samples": samples,
    }


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["samples"]
    ep = [x["episode"] for x in s]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(ep, [x["rss_kib"] / 1024 for x in s], "o-", ms=3)
    axes[0].set_title("resident set size (MiB)", fontsize=10)
    axes[1].plot(ep, [x["traced_kib"] / 1024 for x in s], "o-", ms=3, label="current")
    axes[1].set_title("traced Python heap, tracemalloc (MiB)", fontsize=10)
    axes[2].plot(ep, [x["clients_connected"] for x in s], "o-", ms=3, label="connected")
    axes[2].plot(ep, [x["envs_made"] for x in s], "--", label="envs made so far")
    axes[2].set_title("PyBullet clients", fontsize=10)
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    for ax in axes[:2]:
        ax.axvline(result["warmup"], color="k", lw=0.8, ls=":")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1000, help="episodes (default: 1000)")
    parser.add_argument("--steps", type=int, default=30, help="steps per episode (default: 30)")
    parser.add_argument("--new-env-every", type=int, default=5, help="make a new env every N episodes (default: 5)")
    parser.add_argument("--sample-every", type=int, default=50, help="measure every N episodes (default: 50)")
    parser.add_argument("--warmup", type=int, default=200, help="episodes before the growth fit (default: 200)")
    parser.add_argument("--out", default=str(ROOT / "experiments/results/soak.json"))
    parser.add_argument("--figure", default=str(ROOT / "docs/figures/soak_memory.png"))
    parser.add_argument("--verbose", action="store_true", help="keep PyBullet's own output")
    args = parser.parse_args(argv)
    if not args.verbose:
        _quiet()
    say(f"soak: {args.episodes} episodes x {args.steps} steps, a new env every {args.new_env_every}")
    result = soak(args.episodes, args.steps, args.new_env_every, args.sample_every, args.warmup)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    plot(result, Path(args.figure))
    say(f"{result['total_steps']} steps in {result['seconds'] / 60:.1f} min; envs made {result['envs_made']}, "
        f"connected after close {result['clients_connected_after_close']}; growth per 1000 episodes after "
        f"{args.warmup}: RSS {result['rss_growth_kib_per_1000_episodes']:.0f} KiB, traced "
        f"{result['traced_growth_kib_per_1000_episodes']:.0f} KiB, gc objects "
        f"{result['gc_objects_growth_per_1000_episodes']:.0f}")


if __name__ == "__main__":
    main()
