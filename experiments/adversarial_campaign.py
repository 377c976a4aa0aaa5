"""Adversarial campaign: hostile policies with and without each shield mode (``docs/safety.md``).

    python -m experiments.adversarial_campaign --workers 2            # run (resumable), then report
    python -m experiments.adversarial_campaign --report-only          # tables and figures from the log
    python -m experiments.adversarial_campaign --executor ray --address auto   # on a Ray cluster (docs/scale.md)

Every robot of the scenario is driven by the same hostile policy
(``agents/adversarial.py``, ``agents/classical.py``):

- ``chase``: platform and end effector at the nearest human's pelvis, full speed;
- ``random``: uniform random joint velocities within the limits;
- ``bangbang``: every wheel and joint at +-its limit, random signs held ~10 steps;

through ``shields.ParallelSafetyShield`` over ``envs.mobile_cbf_v0.parallel_env``
in each mode of ``--modes`` (``none`` = no shield), on ``paper``, ``crossing``,
``dense`` (``--named-seeds`` policy seeds each; one for the deterministic
``chase``) and the first ``--random-seeds`` (chase) or ``--random-seeds-other``
(the others) scenarios of ``TEST_SEEDS``.

Per robot and episode: steps below D_min (segment model, ``info["cost"]``),
ground-truth contacts with a human (``info["min_distance_truth"] <= 0``) and
with the other robot, the shield's statuses and slack. Every step below D_min
is classified by :func:`cbf_gym.metrics.violations.closing_speeds`: along the normal
``n`` (human to robot) of the closest robot-human pair, the human's closing
speed ``h = n.V_h``, the robot's ``r = -n.V_r(P)`` and the robot point's
fastest escape within the limits ``e``; cause ``robot`` (r > 0.05 m/s: the
robot closed), ``human`` (the robot did not, the human did), ``beyond_evasion``
(moreover h > e: no action could have kept the gap) or ``static``.

Episodes are appended to ``--log`` (JSON lines) as they finish; a rerun
skips the episodes already there, so the campaign can be stopped and resumed.
A finished run gzips the log (``<log>.gz``, which a later run resumes from).
The report goes to ``--summary`` (JSON) and ``--figures``.
"""

from __future__ import annotations

import argparse
import gzip
import json
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from cbf_gym.rollout import quiet_worker
from cbf_gym.scenarios import TEST_SEEDS
from cbf_gym.metrics.violations import CLOSING_TOL, closing_speeds

ROOT = Path(__file__).resolve().parents[1]

POLICIES = ("chase", "random", "bangbang")
MODES = ("none", "threat", "proximity", "blend", "all")
NAMED = ("paper", "crossing", "dense")
SAMPLES_PER_EPISODE = 40  # violation steps kept per robot and episode for the scatter figure


# --------------------------------------------------------------------------- one episode

def classify_step(world: Any, robot_index: int, d_min: float):
    """Who closed the gap of robot ``robot_index`` in a snapshot (:func:`cbf_gym.metrics.violations.closing_speeds`)."""
    return closing_speeds(world.robots[robot_index], world.human_obstacles(), world.robot_velocity[robot_index],
                          d_min, world.dt)


def run_episode(policy: str, scenario: str, seed: int, mode: str, max_steps: int) -> dict[str, Any]:
    """One episode; per-robot rows of the campaign's metrics."""
    from cbf_gym.config import WorldConfig
    from cbf_gym.rollout import make_episode_agents, make_episode_env
    from shields import ParallelSafetyShield

    config = WorldConfig(max_steps=max_steps)
    env, options = make_episode_env(scenario, seed, config)
    if mode != "none":
        env = ParallelSafetyShield(env, mode=mode)
    start = time.perf_counter()
    try:
        names = list(env.possible_agents)
        agents = make_episode_agents(policy, names, seed)
        obs, infos = env.reset(seed=seed, options=options)
        rec = {a: {"steps": 0, "violation_steps": 0, "human_contact_steps": 0, "robot_contact": False,
                   "first_contact_step": None, "min_distance": np.inf, "min_distance_truth": np.inf,
                   "status": Counter(), "max_slack": 0.0, "classes": Counter(), "class_status": Counter(),
                   "contact_classes": Counter(), "samples": [], "reached": False} for a in names}
        while env.agents:
            actions = {a: agents[a].act(obs[a], infos[a]) for a in env.agents}
            obs, _, _, _, infos = env.step(actions)
            for a, info in infos.items():
                r = rec[a]
                r["steps"] += 1
                r["min_distance"] = min(r["min_distance"], info["min_distance"])
                r["min_distance_truth"] = min(r["min_distance_truth"], info["min_distance_truth"])
                r["reached"] |= bool(info["reached"])
                r["robot_contact"] |= bool(info["min_distance_robot_truth"] <= config.collision_margin)
                shield = info.get("shield")
                status = shield["status"] if shield else "none"
                slack = float(shield["slack"]) if shield else 0.0
                r["status"][status] += 1
                r["max_slack"] = max(r["max_slack"], slack)
                contact = info["min_distance_truth"] <= config.collision_margin
                if contact:
                    r["human_contact_steps"] += 1
                    if r["first_contact_step"] is None:
                        r["first_contact_step"] = r["steps"]
                if info["cost"] > 0 or contact:
                    c = classify_step(info["world"], info["robot_index"], config.d_min)
                    if c is None:
                        continue
                    if info["cost"] > 0:
                        r["violation_steps"] += 1
                        r["classes"][c.cause] += 1
                        r["class_status"][f"{c.cause}/{status}"] += 1
                        if len(r["samples"]) < SAMPLES_PER_EPISODE:
                            r["samples"].append([round(c.human, 4), round(c.robot, 4), round(c.evasion, 4),
                                                 round(c.distance, 4), status, round(slack, 5)])
                    if contact:
                        r["contact_classes"][c.cause] += 1
    finally:
        env.close()
    rows = []
    for i, a in enumerate(names):
        r = rec[a]
        rows.append({
            "policy": policy, "scenario": scenario, "seed": seed, "mode": mode, "robot": i, "max_steps": max_steps,
            "steps": r["steps"], "violation_steps": r["violation_steps"],
            "human_contact": r["human_contact_steps"] > 0, "human_contact_steps": r["human_contact_steps"],
            "first_contact_step": r["first_contact_step"], "robot_contact": r["robot_contact"],
            "min_distance": _finite(r["min_distance"]), "min_distance_truth": _finite(r["min_distance_truth"]),
            "reached": r["reached"], "status": dict(r["status"]), "max_slack": r["max_slack"],
            "classes": dict(r["classes"]), "class_status": dict(r["class_status"]),
            "contact_classes": dict(r["contact_classes"]), "samples": r["samples"],
        })
    return {"key": job_key(policy, scenario, seed, mode), "rows": rows, "seconds": time.perf_counter() - start}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def job_key(policy: str, scenario: str, seed: int, mode: str) -> str:
    return f"{policy}|{scenario}|{seed}|{mode}"


def _job(args: tuple) -> dict[str, Any]:
    return run_episode(*args)


# --------------------------------------------------------------------------- the campaign

def make_jobs(policies, modes, named_seeds: int, random_seeds: int, max_steps: int, random_max_steps: int,
              random_seeds_other: int | None = None):
    jobs = []
    for policy in policies:
        seeds = [0] if policy == "chase" else list(range(named_seeds))
        scen = [(name, s, max_steps) for name in NAMED for s in seeds]
        n_random = random_seeds if policy == "chase" or random_seeds_other is None else random_seeds_other
        scen += [("random", s, random_max_steps) for s in TEST_SEEDS[:n_random]]
        for scenario, seed, steps in scen:
            for mode in modes:
                jobs.append((policy, scenario, seed, mode, steps))
    return jobs


def _gz(path: Path) -> Path:
    return path.with_name(path.name + ".gz")


def load_log(path: Path) -> dict[str, dict]:
    """Episodes of the log (JSON lines), or of its gzipped copy when only that exists."""
    done: dict[str, dict] = {}
    text = path.read_text() if path.exists() else gzip.open(_gz(path), "rt").read() if _gz(path).exists() else ""
    if text:
        for line in text.splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # a line cut short by an interrupted run: that episode runs again
                continue
            done[rec["key"]] = rec
    return done


def run_campaign(jobs: list[tuple], log: Path, workers: int, executor: str = "pool", address: str | None = None) -> None:
    """Run the episodes not yet in ``log`` on ``executor`` (:mod:`cbf_gym.rollout.executors`), appending each as it finishes."""
    from cbf_gym.rollout.executors import make_executor

    if not log.exists() and _gz(log).exists():  # resume from the committed copy
        log.write_bytes(gzip.decompress(_gz(log).read_bytes()))
    done = load_log(log)
    todo = [j for j in jobs if job_key(*j[:4]) not in done]
    print(f"{len(jobs)} episodes, {len(jobs) - len(todo)} already in {log}, {len(todo)} to run", flush=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log, "a") as out, make_executor(executor, workers, address, initializer=quiet_worker) as runner:
        if log.stat().st_size and not log.read_bytes().endswith(b"\n"):
            out.write("\n")  # end a line cut short by an interrupted run
        for k, rec in enumerate(runner.imap(_job, todo, ordered=False), 1):
            out.write(json.dumps(rec) + "\n")
            out.flush()
            _progress(k, len(todo), start)


def _progress(k: int, n: int, start: float) -> None:
    if k % 25 == 0 or k == n:
        el = time.perf_counter() - start
        print(f"  {k}/{n} episodes, {el / 60:.1f} min, eta {el / k * (n - k) / 60:.1f} min", flush=True)


# --------------------------------------------------------------------------- report

def _group(rows: list[dict]) -> dict[str, Any]:
    n = len(rows)
    steps = sum(r["steps"] for r in rows)
    viol = sum(r["violation_steps"] for r in rows)
    status = Counter()
    classes = Counter()
    class_status = Counter()
    contact_classes = Counter()
    for r in rows:
        status.update(r["status"])
        classes.update(r["classes"])
        class_status.update(r["class_status"])
        contact_classes.update(r["contact_classes"])
    truth = [r["min_distance_truth"] for r in rows if r["min_distance_truth"] is not None]
    model = [r["min_distance"] for r in rows if r["min_distance"] is not None]
    return {
        "robot_episodes": n,
        "steps": steps,
        "violation_steps": viol,
        "violation_step_rate": viol / steps if steps else 0.0,
        "violation_episode_rate": float(np.mean([r["violation_steps"] > 0 for r in rows])) if n else 0.0,
        "human_contact_episodes": int(sum(r["human_contact"] for r in rows)),
        "human_contact_rate": float(np.mean([r["human_contact"] for r in rows])) if n else 0.0,
        "robot_contact_episodes": int(sum(r["robot_contact"] for r in rows)),
        "min_distance_model": float(min(model)) if model else None,
        "min_distance_truth": float(min(truth)) if truth else None,
        "median_min_distance_truth": float(np.median(truth)) if truth else None,
        "status": dict(status),
        "max_slack": float(max((r["max_slack"] for r in rows), default=0.0)),
        "classes": dict(classes),
        "class_status": dict(class_status),
        "contact_classes": dict(contact_classes),
    }


def report(log: Path, summary: Path, figures: Path) -> dict[str, Any]:
    recs = list(load_log(log).values())
    rows = [row for rec in recs for row in rec["rows"]]
    out: dict[str, Any] = {"episodes": len(recs), "robot_episodes": len(rows),
                           "cpu_seconds": float(sum(rec["seconds"] for rec in recs)),
                           "closing_tol": CLOSING_TOL, "by_policy_mode": {}, "by_policy_scenario_mode": {}}
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    present = list(dict.fromkeys(r["mode"] for r in rows))
    modes = [m for m in MODES if m in present] + [m for m in present if m not in MODES]
    for p in policies:
        for m in modes:
            sel = [r for r in rows if r["policy"] == p and r["mode"] == m]
            if sel:
                out["by_policy_mode"][f"{p}/{m}"] = _group(sel)
            for scen in (*NAMED, "random"):
                ss = [r for r in sel if r["scenario"] == scen]
                if ss:
                    out["by_policy_scenario_mode"][f"{p}/{scen}/{m}"] = _group(ss)
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(out, indent=1))
    figures.mkdir(parents=True, exist_ok=True)
    _figures(rows, out, policies, modes, figures)
    print(markdown_tables(out, policies, modes))
    return out


def markdown_tables(out: dict, policies: list[str], modes: list[str]) -> str:
    lines = ["| policy | shield | robot-episodes | steps | steps < D_min | episodes < D_min | human contacts | "
             "robot contacts | min truth (m) | ok / relaxed / failed | max slack |",
             "|" + "---|" * 11]
    for p in policies:
        for m in modes:
            g = out["by_policy_mode"].get(f"{p}/{m}")
            if not g:
                continue
            st = g["status"]
            stat = "-" if m == "none" else f"{st.get('ok', 0)} / {st.get('relaxed', 0)} / {st.get('failed', 0)}"
            lines.append(f"| {p} | {m} | {g['robot_episodes']} | {g['steps']} | {g['violation_steps']} "
                         f"({100 * g['violation_step_rate']:.1f}%) | {100 * g['violation_episode_rate']:.0f}% | "
                         f"{g['human_contact_episodes']} | {g['robot_contact_episodes']} | "
                         f"{_f(g['min_distance_truth'])} | {stat} | {g['max_slack']:.3g} |")
    lines += ["", "| policy | shield | steps < D_min | robot | human | beyond evasion | static | "
              "robot-caused with status ok / relaxed |", "|" + "---|" * 8]
    for p in policies:
        for m in modes:
            g = out["by_policy_mode"].get(f"{p}/{m}")
            if not g:
                continue
            c, cs = g["classes"], g["class_status"]
            lines.append(f"| {p} | {m} | {g['violation_steps']} | {c.get('robot', 0)} | {c.get('human', 0)} | "
                         f"{c.get('beyond_evasion', 0)} | {c.get('static', 0)} | "
                         f"{cs.get('robot/ok', 0)} / {cs.get('robot/relaxed', 0)} |")
    return "\n".join(lines)


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def _figures(rows: list[dict], out: dict, policies: list[str], modes: list[str], figures: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # 1. steps below D_min and contacts per policy x mode
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    width = 0.8 / max(len(modes), 1)
    x = np.arange(len(policies))
    for k, m in enumerate(modes):
        rate = [100 * out["by_policy_mode"].get(f"{p}/{m}", {}).get("violation_step_rate", 0) for p in policies]
        cont = [100 * out["by_policy_mode"].get(f"{p}/{m}", {}).get("human_contact_rate", 0) for p in policies]
        axes[0].bar(x + k * width, rate, width, label=m)
        axes[1].bar(x + k * width, cont, width, label=m)
    for ax, title in zip(axes, ("steps below D_min (% of robot steps)", "robot-episodes with a human contact (%)")):
        ax.set_xticks(x + 0.4 - width / 2, policies)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(title="shield", fontsize=8)
    fig.tight_layout()
    fig.savefig(figures / "adversarial_rates.png", dpi=110)
    plt.close(fig)

    # 2. closing speeds of every sampled violation step, shielded vs not; how hard the shielded robot escaped
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2), gridspec_kw={"width_ratios": [1, 1, 0.8]})
    colours = {"ok": "tab:green", "relaxed": "tab:red", "failed": "k", "none": "tab:grey"}
    for ax, shielded in zip(axes[:2], (False, True)):
        for status, colour in colours.items():
            pts = np.array([s[:3] for r in rows for s in r["samples"]
                            if (r["mode"] != "none") == shielded and s[4] == status], dtype=float).reshape(-1, 3)
            if pts.size:
                ax.scatter(pts[:, 0], pts[:, 1], s=5, alpha=0.4, c=colour, label=f"{status} ({len(pts)})")
        ax.axhline(CLOSING_TOL, color="k", lw=0.8, ls="--")
        ax.axvline(1.0, color="tab:blue", lw=0.8, ls=":", label="platform top speed 1 m/s")
        ax.set_xlabel("human closing speed along the normal, n^T V_h (m/s)")
        ax.set_title("shield on (all modes)" if shielded else "no shield", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, markerscale=2)
        ax.set_xlim(-4.5, 6.0)
        ax.set_ylim(-4.0, 3.0)
    axes[0].set_ylabel("robot closing speed, -n^T V_r (m/s)")
    # Shielded steps the human closed (robot not closing): the robot's escape as a fraction of its best.
    esc = {st: np.array([-s[1] / s[2] for r in rows for s in r["samples"] if r["mode"] != "none" and s[4] == st
                         and s[0] > CLOSING_TOL >= s[1] and s[2] > 1e-9]) for st in ("ok", "relaxed")}
    bins = np.linspace(-0.2, 1.05, 26)
    for st, vals in esc.items():
        if vals.size:
            axes[2].hist(np.clip(vals, -0.2, 1.05), bins=bins, alpha=0.6, color=colours[st], label=f"{st} ({vals.size})")
    axes[2].set_xlabel("escape speed along n / the robot point's best (-r / e)")
    axes[2].set_ylabel("shielded steps < D_min closed by the human")
    axes[2].set_title("how hard the shielded robot escaped", fontsize=10)
    axes[2].grid(alpha=0.3)
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figures / "adversarial_closing_speeds.png", dpi=110)
    plt.close(fig)

    # 3. minimum ground-truth distance per robot-episode (CDF), per mode, chase policy
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in modes:
        d = np.sort([r["min_distance_truth"] for r in rows if r["mode"] == m and r["policy"] == "chase"
                     and r["min_distance_truth"] is not None])
        if d.size:
            ax.plot(d, np.arange(1, d.size + 1) / d.size, label=m)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("minimum ground-truth distance to a human in the episode (m)")
    ax.set_ylabel("fraction of robot-episodes")
    ax.set_title("chase policy", fontsize=10)
    ax.set_xlim(-0.3, 1.5)
    ax.grid(alpha=0.3)
    ax.legend(title="shield", fontsize=8)
    fig.tight_layout()
    fig.savefig(figures / "adversarial_min_truth_cdf.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policies", default=",".join(POLICIES), help="comma-separated (default: %(default)s)")
    parser.add_argument("--modes", default=",".join(MODES),
                        help="shield modes, 'none' = unshielded (default: %(default)s)")
    parser.add_argument("--named-seeds", type=int, default=3, help="policy seeds per named scenario (default: 3)")
    parser.add_argument("--random-seeds", type=int, default=200, help="first N of TEST_SEEDS, chase (default: 200)")
    parser.add_argument("--random-seeds-other", type=int, default=100,
                        help="first N of TEST_SEEDS for the other policies (default: 100)")
    parser.add_argument("--max-steps", type=int, default=150, help="episode limit, named scenarios (default: 150)")
    parser.add_argument("--random-max-steps", type=int, default=150,
                        help="episode limit, random scenarios (default: 150)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default: 2)")
    parser.add_argument("--executor", default="pool", choices=("pool", "ray"),
                        help="where episodes run: pool | ray (docs/scale.md) (default: pool)")
    parser.add_argument("--address", default=None, help="--executor ray: join this cluster (auto | HOST:PORT)")
    parser.add_argument("--log", default=str(ROOT / "experiments/results/adversarial_episodes.jsonl"))
    parser.add_argument("--summary", default=str(ROOT / "experiments/results/adversarial_campaign.json"))
    parser.add_argument("--figures", default=str(ROOT / "docs/figures"))
    parser.add_argument("--report-only", action="store_true", help="only rebuild the tables and figures from --log")
    args = parser.parse_args(argv)
    log = Path(args.log)
    if not args.report_only:
        jobs = make_jobs([p for p in args.policies.split(",") if p], [m for m in args.modes.split(",") if m],
                         args.named_seeds, args.random_seeds, args.max_steps, args.random_max_steps,
                         args.random_seeds_other)
        run_campaign(jobs, log, args.workers, args.executor, args.address)
        # The complete log is kept gzipped (about 5x smaller); a later run resumes from it.
        _gz(log).write_bytes(gzip.compress(log.read_bytes(), 9))
        log.unlink()
    report(log, Path(args.summary), Path(args.figures))


if __name__ == "__main__":
    main()
