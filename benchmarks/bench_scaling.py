"""Shield step and env step against the number of humans and robots: the cost is linear in segment pairs.

Scenarios are built programmatically (:class:`~cbf_gym.scenarios.Scenario`,
``RobotSpec``, ``HumanSpec``): R robots on a circle of radius 4 m, each
reaching for the point opposite its start, and H humans shuttling at 1 m/s
between seeded random points of the 10 m x 10 m arena.
``WorldConfig.max_humans_obs`` is raised to H, and collisions do not end
episodes (``collision_margin=-inf``), so every configuration runs the same
number of steps.

Grid: H = 1, 3, 8, 16, 32, 64 humans with 2 robots, and R = 2, 4, 8 robots
with 3 humans. Per configuration: the env step of ``parallel_env`` (all robots
act; actions uniform random at 30 % of the limits, sampled before timing) and
the shield step per robot (``SafetyFilter``, the ``threat`` shield's config)
on the robot steps recorded from that run. A robot sees M = 13 H + 7 (R - 1)
obstacle segments, i.e. 7 M segment pairs; an env step handles R x 7 M.
Least-squares lines of time against pairs give the slopes (us per pair); the
plot ``benchmarks/results/bench_scaling.png`` shows both. Writes
``benchmarks/results/bench_scaling.json``.

Run: ``python -m benchmarks.bench_scaling`` (about 1 min; ``--quick``: about 15 s).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from benchmarks.common import RESULTS, RobotStep, machine, native_output_silenced, summary, write_json

from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.shield.filter import SafetyFilter
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario

HUMAN_COUNTS = (1, 3, 8, 16, 32, 64)
ROBOT_COUNTS = (2, 4, 8)
SKELETON_SEGMENTS = 13
ROBOT_SEGMENTS = 7


def scaling_scenario(n_robots: int, n_humans: int, seed: int = 0) -> Scenario:
    """R robots on a circle of radius 4 m reaching across it; H humans shuttling between random points."""
    rng = np.random.default_rng(seed)
    robots = []
    for k in range(n_robots):
        angle = 2.0 * math.pi * k / n_robots + math.pi / 4
        x, y = 4.0 * math.cos(angle), 4.0 * math.sin(angle)
        robots.append(RobotSpec(start=(x, y, angle + math.pi), target=(0.0, 0.97, 0.0, -0.6 * x, -0.6 * y, 1.0)))
    humans = []
    for _ in range(n_humans):
        a, b = rng.uniform(-5.0, 5.0, size=(2, 2))
        while np.hypot(*(a - b)) < 2.0:
            b = rng.uniform(-5.0, 5.0, size=2)
        humans.append(HumanSpec(waypoints=(tuple(a), tuple(b)), speed=1.0, phase=float(rng.uniform(0.0, 5.0))))
    return Scenario(f"scaling_{n_robots}r_{n_humans}h", tuple(robots), tuple(humans))


def run_config(n_robots: int, n_humans: int, steps: int, passes: int) -> dict:
    from envs.mobile_cbf_v0 import parallel_env

    scenario = scaling_scenario(n_robots, n_humans)
    config = WorldConfig(max_humans_obs=max(8, n_humans), collision_margin=-math.inf, max_steps=10 * steps)
    with native_output_silenced():
        env = parallel_env(scenario=scenario, world_config=config)
    limits = RobotConfig().action_limits
    actions = np.random.default_rng(1).uniform(-0.3, 0.3, size=(steps, n_robots, limits.size)) * limits
    recorded: list[RobotStep] = []
    try:
        obs, infos = env.reset(seed=0)
        for k in range(5):  # warm-up
            obs, _, _, _, infos = env.step({a: actions[k, j] for j, a in enumerate(env.agents)})
        env_times = []
        for k in range(steps):
            for j, agent in enumerate(env.agents):
                world = infos[agent]["world"]
                if k % 2 == 0:
                    recorded.append(RobotStep(world.robots[j], world.obstacles(j), actions[k, j], world.targets[j],
                                              j, k))
            step_actions = {a: actions[k, j] for j, a in enumerate(env.agents)}
            start = time.perf_counter()
            obs, _, _, _, infos = env.step(step_actions)
            env_times.append(time.perf_counter() - start)
    finally:
        env.close()
    filt = SafetyFilter(ShieldConfig(mode="threat", passive=False))  # the paper's one-step rows
    shield_times = []
    for _ in range(passes):
        for st in recorded:
            start = time.perf_counter()
            filt(st.state, st.obstacles, st.nu_ref, st.target)
            shield_times.append(time.perf_counter() - start)
    m = SKELETON_SEGMENTS * n_humans + ROBOT_SEGMENTS * (n_robots - 1)
    return {"robots": n_robots, "humans": n_humans, "obstacle_segments": m,
            "pairs_per_robot": ROBOT_SEGMENTS * m, "pairs_per_env_step": n_robots * ROBOT_SEGMENTS * m,
            "env_step": summary(env_times), "shield_step_per_robot": summary(shield_times)}


def fit(x: list[float], y: list[float]) -> dict[str, float]:
    """Least-squares line y = a + b x and its R^2."""
    x_, y_ = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    b, a = np.polyfit(x_, y_, 1)
    residual = y_ - (a + b * x_)
    r2 = 1.0 - float(residual @ residual) / float(((y_ - y_.mean()) ** 2).sum())
    return {"intercept": float(a), "slope": float(b), "r2": r2}


def plot(rows: list[dict], fits: dict[str, dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, xkey, unit, scale, title in (
            (axes[0], "shield_step_per_robot", "pairs_per_robot", "us", 1.0, "shield step per robot"),
            (axes[1], "env_step", "pairs_per_env_step", "ms", 1e-3, "env step (parallel_env, all robots)")):
        for sweep, marker, label in (("humans", "o", "2 robots, H humans"), ("robots", "s", "R robots, 3 humans")):
            pts = [r for r in rows if sweep in r["sweeps"]]
            xs = [r[xkey] for r in pts]
            ys = [r[key]["median_us"] * scale for r in pts]
            ax.plot(xs, ys, marker, label=label)
            for r, xv, yv in zip(pts, xs, ys):
                ax.annotate(f"{r['robots']}r/{r['humans']}h", (xv, yv), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
        f = fits[key]
        xs = np.linspace(0, max(r[xkey] for r in rows), 50)
        ax.plot(xs, (f["intercept"] + f["slope"] * xs) * scale, "k--", lw=1,
                label=f"fit: {f['intercept'] * scale:.3g} + {f['slope'] * scale:.3g} {unit}/pair "
                      f"(R$^2$ {f['r2']:.3f})")
        ax.set_xlabel("segment pairs" + (" per robot step (7 M)" if key.startswith("shield") else
                                         " per env step (R x 7 M)"))
        ax.set_ylabel(f"median time ({unit})")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps per configuration (about 15 s)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    steps, passes = (30, 2) if args.quick else (150, 5)
    started = time.time()
    configs: dict[tuple[int, int], set[str]] = {}
    for h in HUMAN_COUNTS:
        configs.setdefault((2, h), set()).add("humans")
    for r in ROBOT_COUNTS:
        configs.setdefault((r, 3), set()).add("robots")
    rows = []
    print(f"{'robots':>6s} {'humans':>6s} {'pairs/robot':>11s} {'shield us/robot':>16s} {'p99':>8s} "
          f"{'env ms/step':>12s} {'p99':>8s}")
    for (r, h), sweeps in configs.items():
        row = run_config(r, h, steps, passes)
        row["sweeps"] = sorted(sweeps)
        rows.append(row)
        print(f"{r:6d} {h:6d} {row['pairs_per_robot']:11d} {row['shield_step_per_robot']['median_us']:16.0f} "
              f"{row['shield_step_per_robot']['p99_us']:8.0f} {row['env_step']['median_us'] / 1e3:12.2f} "
              f"{row['env_step']['p99_us'] / 1e3:8.2f}", flush=True)
    fits = {"shield_step_per_robot": fit([r["pairs_per_robot"] for r in rows],
                                         [r["shield_step_per_robot"]["median_us"] for r in rows]),
            "env_step": fit([r["pairs_per_env_step"] for r in rows], [r["env_step"]["median_us"] for r in rows])}
    humans_only = [r for r in rows if "humans" in r["sweeps"]]
    fits["env_step_per_human_2_robots"] = fit([r["humans"] for r in humans_only],
                                              [r["env_step"]["median_us"] for r in humans_only])
    for name, f in fits.items():
        unit = "us per human" if name.endswith("robots") else "us per pair"
        print(f"{name}: {f['intercept']:.1f} us + {f['slope']:.3f} {unit} (R^2 {f['r2']:.3f})")
    path = os.path.join(RESULTS, "bench_scaling.png")
    os.makedirs(RESULTS, exist_ok=True)
    plot(rows, fits, path)
    report = {"machine_start": machine(), "quick": args.quick, "steps": steps, "passes": passes, "rows": rows,
              "fits": fits, "machine_end": {"load_average_1_5_15": list(os.getloadavg())},
              "seconds": time.time() - started}
    print(f"wrote {path} and {write_json('bench_scaling', report, args.out)} ({report['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
