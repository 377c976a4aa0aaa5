"""Why did a shielded robot close in below D_min? Rerun campaign episodes and decompose each such step.

    python -m experiments.explain_violations --per-mode 30 --workers 2

Reads the campaign log (``experiments/adversarial_campaign.py``), picks the
shielded episodes in which a robot closed the gap below D_min (cause
``robot`` of :mod:`cbf_gym.metrics.violations`), and reruns them step by step with
the shield's own filter (the same calls ``shields.ParallelSafetyShield``
makes). For every step ``k`` at which robot part ``i`` is below D_min from
human segment ``n`` and the robot closed (r > 0.05 m/s), it looks at the
decision taken on snapshot ``k - 1``:

- ``relaxed``: the QP could not meet every row (slack > 0): no admissible
  action kept the distance;
- ``no row``: the QP was ``ok`` but pair (i, n) had no row of its own (the
  mode's pair selection; ``docs/logs/2026-12-safety-studies.md``, "Leak of the paper's pair selection");
- ``human moved otherwise``: the row held in the linear model, and the human's
  motion over the step differed from the estimate the row used
  (:math:`\\Delta t\\, n^T (V_h^{actual} - V_h^{est})` explains most of the
  miss);
- ``linearisation``: the remainder, the robot point's actual motion differing
  from :math:`\\Delta t\\, J_P \\nu` (rotation, the closest point sliding).

Writes ``--out`` (JSON) and ``--figure``.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from cbf_gym.config import WorldConfig
from cbf_gym.metrics.violations import CLOSING_TOL, closing_speeds

ROOT = Path(__file__).resolve().parents[1]

CATEGORIES = ("relaxed", "no row", "human moved otherwise", "linearisation")
SHIELD_MODES = ("threat", "proximity", "blend", "all", "per_body_margin")


def _pair(state, obstacles, nu, i: int, n: int, cfg, dt: float) -> dict[str, Any]:
    from cbf_gym.shield.filter import pair_geometry

    pairs = pair_geometry(state, obstacles, nu, WorldConfig().d_min, dt, cfg.k_max)
    return {"d": float(pairs.distance[i, n]), "normal": pairs.normal[i, n], "v_h": pairs.v_obstacle[i, n],
            "v_r": pairs.v_robot[i, n]}


def explain_episode(policy: str, scenario: str, seed: int, mode: str, max_steps: int) -> dict[str, Any]:
    from cbf_gym.config import WorldConfig
    from cbf_gym.rollout import make_episode_agents, make_episode_env
    from shields import shield_config
    from cbf_gym.shield.filter import SafetyFilter

    config = WorldConfig(max_steps=max_steps)
    env, options = make_episode_env(scenario, seed, config)
    cfg = shield_config(mode)
    filt = SafetyFilter(cfg, env.robot_config, config)
    dt = config.dt
    steps: list[dict[str, Any]] = []
    try:
        names = list(env.possible_agents)
        agents = make_episode_agents(policy, names, seed)
        obs, infos = env.reset(seed=seed, options=options)
        while env.agents:
            decided = {}
            actions = {}
            for a in env.agents:
                world, i = infos[a]["world"], infos[a]["robot_index"]
                nu_ref = np.asarray(agents[a].act(obs[a], infos[a]), dtype=float)
                res = filt(world.robots[i], world.obstacles(i, include_robots=cfg.include_other_robots), nu_ref,
                           target=world.targets[i])
                actions[a] = res.action
                decided[a] = (world, i, res)
            obs, _, _, _, infos = env.step(actions)
            for a, info in infos.items():
                if info["cost"] <= 0 or a not in decided:
                    continue
                world, i = info["world"], info["robot_index"]
                humans = world.human_obstacles()
                c = closing_speeds(world.robots[i], humans, world.robot_velocity[i], WorldConfig().d_min, dt)
                if c is None or c.robot <= CLOSING_TOL:
                    continue
                prev, _, res = decided[a]
                prev_humans = prev.human_obstacles()
                before = _pair(prev.robots[i], prev_humans, res.action, c.object, c.segment, cfg, dt)
                n_h = prev_humans.size
                # pair (object, human segment) among the previous step's rows (human segments come first)
                has_row = bool(np.any((res.rows[:, 0] == c.object) & (res.rows[:, 1] == c.segment))) if n_h else False
                if mode == "blend":
                    has_row = has_row or bool(np.any(res.rows[:, 0] == c.object))
                normal = before["normal"]
                predicted = before["d"] + dt * float(normal @ (before["v_r"] - before["v_h"]))
                v_actual = _pair(world.robots[i], humans, world.robot_velocity[i], c.object, c.segment, cfg, dt)["v_h"]
                # > 0: the human came closer than the row's estimate said
                human_error = dt * float(normal @ (v_actual - before["v_h"]))
                actual = c.distance
                robot_error = (predicted - human_error) - actual  # what the robot's linear prediction missed
                if res.status != "ok":
                    category = "relaxed"
                elif not has_row:
                    category = "no row"
                elif human_error >= robot_error:
                    category = "human moved otherwise"
                else:
                    category = "linearisation"
                steps.append({"category": category, "status": res.status, "has_row": has_row,
                              "d_before": before["d"], "predicted": predicted, "actual": actual,
                              "human_error": human_error, "robot_error": robot_error,
                              "slack": float(res.qp.row_slack.max()) if res.qp.row_slack.size else 0.0,
                              "contact": bool(info["min_distance_truth"] <= config.collision_margin)})
    finally:
        env.close()
    return {"key": f"{policy}|{scenario}|{seed}|{mode}", "mode": mode, "steps": steps}


def _job(args: tuple) -> dict[str, Any]:
    return explain_episode(*args)


def pick(log: Path, per_mode: int) -> list[tuple]:
    """Up to ``per_mode`` shielded episodes per mode with a robot-caused step below D_min, contacts first."""
    from experiments.adversarial_campaign import load_log

    candidates = []
    for rec in load_log(log).values():
        row0 = rec["rows"][0]
        if row0["mode"] == "none" or not any(r["classes"].get("robot", 0) for r in rec["rows"]):
            continue
        contact = any(r["contact_classes"].get("robot", 0) for r in rec["rows"])
        candidates.append((not contact, rec["key"],
                           (row0["policy"], row0["scenario"], row0["seed"], row0["mode"], row0["max_steps"])))
    jobs, count = [], Counter()
    for _, _, job in sorted(candidates):
        if count[job[3]] < per_mode:
            jobs.append(job)
            count[job[3]] += 1
    return jobs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--log", default=str(ROOT / "experiments/results/adversarial_episodes.jsonl"))
    parser.add_argument("--per-mode", type=int, default=30, help="episodes rerun per shield mode (default: 30)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "experiments/results/adversarial_explain.json"))
    parser.add_argument("--figure", default=str(ROOT / "docs/figures/adversarial_explain.png"))
    args = parser.parse_args(argv)
    jobs = pick(Path(args.log), args.per_mode)
    print(f"{len(jobs)} episodes to rerun", flush=True)
    if args.workers > 1:
        from cbf_gym.rollout import quiet_worker

        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn"), initializer=quiet_worker) as pool:
            results = list(pool.map(_job, jobs))
    else:
        results = [_job(j) for j in jobs]
    summary: dict[str, Any] = {"episodes": len(results), "by_mode": {}}
    for mode in SHIELD_MODES:
        steps = [s for r in results if r["mode"] == mode for s in r["steps"]]
        if not steps:
            continue
        cats = Counter(s["category"] for s in steps)
        summary["by_mode"][mode] = {
            "episodes": sum(r["mode"] == mode for r in results), "robot_closing_steps": len(steps),
            "categories": {c: cats.get(c, 0) for c in CATEGORIES},
            "contacts": sum(s["contact"] for s in steps),
            "median_human_error_m": float(np.median([s["human_error"] for s in steps])),
            "median_robot_error_m": float(np.median([s["robot_error"] for s in steps])),
            "median_predicted_minus_actual_m": float(np.median([s["predicted"] - s["actual"] for s in steps])),
        }
    summary["steps"] = [dict(s, mode=r["mode"], key=r["key"]) for r in results for s in r["steps"]]
    Path(args.out).write_text(json.dumps(summary, indent=1))
    print("| shield | episodes | robot-closing steps < D_min | " + " | ".join(CATEGORIES) + " | contacts |")
    print("|" + "---|" * (4 + len(CATEGORIES)))
    for mode, g in summary["by_mode"].items():
        print(f"| {mode} | {g['episodes']} | {g['robot_closing_steps']} | "
              + " | ".join(str(g["categories"][c]) for c in CATEGORIES) + f" | {g['contacts']} |")
    _figure(summary, Path(args.figure))


def _figure(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    modes = list(summary["by_mode"])
    bottom = np.zeros(len(modes))
    for c in CATEGORIES:
        vals = np.array([summary["by_mode"][m]["categories"][c] for m in modes], dtype=float)
        axes[0].bar(modes, vals, bottom=bottom, label=c)
        bottom += vals
    axes[0].set_title("shielded steps < D_min where the robot closed in: why", fontsize=10)
    axes[0].legend(fontsize=8)
    pts = summary["steps"]
    for c in CATEGORIES:
        sel = [s for s in pts if s["category"] == c]
        if sel:
            axes[1].scatter([s["human_error"] for s in sel], [s["robot_error"] for s in sel], s=6, alpha=0.5, label=c)
    axes[1].axline((0, 0), slope=1, color="k", lw=0.8, ls=":")
    axes[1].set_xlabel("human's motion beyond the estimate, dt n^T (V_act - V_est) (m)")
    axes[1].set_ylabel("robot's linear prediction miss (m)")
    axes[1].grid(alpha=0.3)
    axes[1].legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
