"""Leak of the paper's pair selection, and the shield modes compared on it (``docs/logs/2026-12-safety-studies.md``).

    # the campaign -> experiments/results/leak.json
    python -m experiments.leak --seeds test:50 --chase-steps 120 --workers 2
    # per-step time of the modes on the same dense inputs -> --out
    python -m experiments.leak --timing --modes threat,proximity,all,per_body,per_body_gamma,per_body_margin
        --out experiments/results/leak_timing.json

The paper keeps two DCBF rows per robot object (eqs. 36, 37): the closest
pair over all obstacles and the most threatening one. When two humans
converge on one robot object both rows can belong to one of them, and the
other walks in with no row. This script measures how often that happens and,
for every robot-step below D_min, what let it happen.

For each policy x shield mode x scenario x seed it runs one episode (every
robot driven by the same policy through its own filter) and, for every live
robot and step k, compares the rows the filter chose at k
(``FilterResult.rows``) with the segment-model distances at k + 1. The unit
is the (robot object, obstacle body) pair ("unit"); the (object, obstacle
segment) pair is reported too. A unit below D_min at k + 1 is classified as

- ``leak``: the unit had no DCBF row at k (no row on any segment of that body);
- ``relaxed``: it had a row but the QP at k was infeasible and the relaxed
  problem was applied (the obstacles approached faster than the robot can evade);
- ``recovering``: it had a row, the QP was feasible, and the unit was already
  below D_min at k (the DCBF lets d rise back at rate gamma; not a new entry);
- ``model``: it had a row, the QP was feasible and the unit entered from
  above D_min: the linearised prediction was wrong. Its error is split into
  the human-motion part (true next obstacle position vs. the constant-velocity
  extrapolation of the finite-difference velocity) and the linearisation part
  (exact distance to the extrapolated obstacle vs. the first-order prediction).

A robot-step below D_min is classified by its worst (closest) unit.

Policies: ``paper`` (the nominal controller, eq. 7, through the QP with the
DCLF row: the paper's controller in each mode) and ``chase`` (the safety
campaign's adversary, :class:`agents.adversarial.ChaseAgent`: platform and
end effector at full speed at the nearest human's pelvis, through the shield
as ``SafetyShield`` runs it, no DCLF).

Scenarios: ``paper``, ``crossing``, ``dense`` and ``random`` with seeds from
``cbf_gym.scenarios.TEST_SEEDS``. Writes one JSON file (``--out``): per
episode and robot the counts, and the aggregates per policy x mode x
scenario group; prints the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from agents.adversarial import ChaseAgent
from agents.base import Agent
from agents.classical import DCBFAgent
from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import SEGMENT_ENDPOINTS, SEGMENT_OBJECT, RobotState
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.shield.filter import SafetyFilter, pair_geometry
from cbf_gym.scenarios import TEST_SEEDS

ROOT = Path(__file__).resolve().parents[1]

CLASSES = ("leak", "relaxed", "recovering", "model")
_OBJECT_STARTS = np.flatnonzero(np.r_[True, SEGMENT_OBJECT[1:] != SEGMENT_OBJECT[:-1]])


class ShieldedChase(Agent):
    """The adversary of the safety campaign (:class:`agents.adversarial.ChaseAgent`: platform and end
    effector at full speed at the nearest human's pelvis) through the shield in ``mode``, as
    ``SafetyShield`` runs it (no DCLF)."""

    def __init__(self, robot_index: int = 0, mode: str = "threat", robot: RobotConfig | None = None,
                 dt: float = 0.1) -> None:
        super().__init__(robot_index)
        self.policy = ChaseAgent(robot_index, robot)
        self.shield = ShieldConfig(mode=mode)
        self.filter = SafetyFilter(self.shield, robot or RobotConfig(), WorldConfig(dt=dt))
        self.name = f"chase/{mode}"

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        world = info["world"]
        i = info.get("robot_index", self.robot_index)
        nu_ref = self.policy.act(observation, info)
        obstacles = world.obstacles(i, include_robots=self.shield.include_other_robots)
        self.last = self.filter(world.robots[i], obstacles, nu_ref)
        return self.last.action


def make_policy(policy: str, mode: str, robot_index: int) -> Agent:
    if policy == "paper":
        return DCBFAgent(robot_index, mode=mode)
    if policy == "chase":
        return ShieldedChase(robot_index, mode=mode)
    raise ValueError(f"unknown policy {policy!r}; known: paper, chase")


def object_distances(state: RobotState, obstacles: ObstacleSet) -> np.ndarray:
    """Segment-model distance of every (robot object, obstacle segment), shape (4, M) (m)."""
    a, b = state.keypoints[SEGMENT_ENDPOINTS[:, 0]], state.keypoints[SEGMENT_ENDPOINTS[:, 1]]
    seg = segment_distance(a[:, None], b[:, None], obstacles.c[None], obstacles.d[None], check=False).distance
    return np.minimum.reduceat(seg, _OBJECT_STARTS, axis=0)


def _by_body(values: np.ndarray, body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(bodies (B,), per-body minimum of ``values`` (4, M) -> (4, B)); grouped with reduceat."""
    order = np.argsort(body, kind="stable")
    sb = body[order]
    starts = np.flatnonzero(np.r_[True, sb[1:] != sb[:-1]])
    return sb[starts], np.minimum.reduceat(values[:, order], starts, axis=1)


def _extrapolated(obstacles: ObstacleSet, dt: float) -> ObstacleSet:
    """The obstacles moved on for one period at their (finite-difference) velocities."""
    return replace(obstacles, c=obstacles.c + dt * obstacles.vc, d=obstacles.d + dt * obstacles.vd)


class StepAnalysis:
    """Accumulates the classification of one robot's steps below D_min."""

    def __init__(self, d_min: float, dt: float) -> None:
        self.d_min, self.dt = d_min, dt
        self.counts = {f"{unit}_{c}": 0 for unit in ("step", "unit") for c in CLASSES}
        self.counts.update(steps=0, steps_below=0, steps_below_human=0, units_below=0, segment_pairs_below=0,
                           segment_pairs_no_row=0, step_worst_segment_no_row=0, entries=0,
                           entries_no_row=0)
        self.model_error_human: list[float] = []
        self.model_error_linear: list[float] = []
        self.min_distance = np.inf
        self.rows: list[int] = []
        self.time: list[float] = []
        self.relaxed_steps = 0

    def add(self, state_k: RobotState, obstacles_k: ObstacleSet, result: Any, action: np.ndarray,
            state_next: RobotState, obstacles_next: ObstacleSet) -> None:
        c = self.counts
        c["steps"] += 1
        self.rows.append(int(result.rows.shape[0]))
        if c["steps"] > 1:  # the first solve of a process warms the solver up
            self.time.append(float(result.time))
        relaxed = result.qp.status != "ok"
        self.relaxed_steps += int(relaxed)
        if obstacles_next.size == 0:
            return
        body, kind = obstacles_next.body, obstacles_next.kind
        d_next = object_distances(state_next, obstacles_next)  # (4, M)
        self.min_distance = min(self.min_distance, float(d_next.min()))
        below = d_next < self.d_min
        if not below.any():
            return
        c["steps_below"] += 1
        c["steps_below_human"] += int(below[:, kind == BODY_HUMAN].any())
        row_seg = np.zeros(d_next.shape, dtype=bool)
        if result.rows.size:
            row_seg[result.rows[:, 0], result.rows[:, 1]] = True
        bodies, d_unit_next = _by_body(d_next, body)
        _, row_unit = _by_body(-row_seg.astype(float), body)
        row_unit = row_unit < 0  # any row on a segment of the body
        d_k = object_distances(state_k, obstacles_k)
        _, d_unit_k = _by_body(d_k, body)
        unit_below = d_unit_next < self.d_min
        c["units_below"] += int(unit_below.sum())
        c["segment_pairs_below"] += int(below.sum())
        c["segment_pairs_no_row"] += int((below & ~row_seg).sum())
        entry = unit_below & (d_unit_k >= self.d_min)
        c["entries"] += int(entry.sum())
        c["entries_no_row"] += int((entry & ~row_unit).sum())
        cls = np.where(~row_unit, 0, np.where(relaxed, 1, np.where(d_unit_k < self.d_min, 2, 3)))
        for j, name in enumerate(CLASSES):
            c[f"unit_{name}"] += int((unit_below & (cls == j)).sum())
        worst = np.unravel_index(np.argmin(np.where(unit_below, d_unit_next, np.inf)), d_unit_next.shape)
        c[f"step_{CLASSES[cls[worst]]}"] += 1
        i, n = np.unravel_index(np.argmin(d_next), d_next.shape)
        c["step_worst_segment_no_row"] += int(not row_seg[i, n])
        model = unit_below & (cls == 3)
        if model.any():
            # Error split of the model entries: true next obstacles vs. their constant-velocity extrapolation
            # (human motion), and the exact distance to the extrapolation vs. the first-order prediction.
            _, d_ext = _by_body(object_distances(state_next, _extrapolated(obstacles_k, self.dt)), body)
            geo = pair_geometry(state_k, obstacles_k, action, self.d_min, self.dt, 1e6)
            d_lin = geo.distance + self.dt * np.einsum("imk,imk->im", geo.normal, geo.v_robot - geo.v_obstacle)
            _, d_lin_unit = _by_body(d_lin, body)
            self.model_error_human.extend((d_unit_next - d_ext)[model].tolist())
            self.model_error_linear.extend((d_ext - d_lin_unit)[model].tolist())


def run(policy: str, mode: str, scenario: str, seed: int, max_steps: int | None = None) -> list[dict]:
    """One episode; a dict per robot with the counts and episode metrics."""
    from envs.mobile_cbf_v0 import parallel_env

    config = WorldConfig(max_steps=max_steps) if max_steps else WorldConfig()
    kwargs, options = {}, None
    if scenario == "random":
        kwargs["scenario_seeds"] = [seed]
        options = {"scenario_seed": seed}
    env = parallel_env(scenario=scenario, world_config=config, **kwargs)
    try:
        names = list(env.possible_agents)
        agents = {a: make_policy(policy, mode, i) for i, a in enumerate(names)}
        for i, a in enumerate(names):
            agents[a].reset(seed=seed * 100 + i)
        obs, infos = env.reset(seed=seed, options=options)
        shield = agents[names[0]].shield
        stats = {a: StepAnalysis(config.d_min, config.dt) for a in names}
        outcome = {a: {"reached": False, "steps_to_goal": None, "collision": False, "min_distance_truth": np.inf}
                   for a in names}
        while env.agents:
            actions, before = {}, {}
            for a in env.agents:
                world, i = infos[a]["world"], infos[a]["robot_index"]
                actions[a] = agents[a].act(obs[a], infos[a])
                before[a] = (world.robots[i], world.obstacles(i, include_robots=shield.include_other_robots),
                             agents[a].last, np.clip(actions[a], -env.limits, env.limits))
            obs, _, _, _, infos = env.step(actions)
            for a, (state_k, obstacles_k, result, action) in before.items():
                info = infos[a]
                world, i = info["world"], info["robot_index"]
                stats[a].add(state_k, obstacles_k, result, action, world.robots[i],
                             world.obstacles(i, include_robots=shield.include_other_robots))
                out = outcome[a]
                out["min_distance_truth"] = min(out["min_distance_truth"], float(info["min_distance_truth"]))
                out["collision"] |= bool(info["collision"])
                if info["reached"] and not out["reached"]:
                    out["reached"], out["steps_to_goal"] = True, int(world.step)
        rows = []
        for i, a in enumerate(names):
            s = stats[a]
            t = np.asarray(s.time) * 1e3
            rows.append({"policy": policy, "mode": mode, "scenario": scenario, "seed": seed, "robot": i,
                         **s.counts, **outcome[a], "min_distance": s.min_distance, "relaxed_steps": s.relaxed_steps,
                         "rows_mean": float(np.mean(s.rows)) if s.rows else 0.0,
                         "rows_max": int(max(s.rows)) if s.rows else 0,
                         "time_ms_sum": float(t.sum()), "time_ms_median": float(np.median(t)) if t.size else 0.0,
                         "time_ms_p99": float(np.percentile(t, 99)) if t.size else 0.0,
                         "model_entries": len(s.model_error_human),
                         "model_error_human_sum": float(np.sum(s.model_error_human)),
                         "model_error_linear_sum": float(np.sum(s.model_error_linear))})
        return rows
    finally:
        env.close()


def _job(args: tuple) -> list[dict]:
    return run(*args)


def aggregate(rows: list[dict]) -> dict:
    """Sums and rates over episodes x robots."""
    n = len(rows)
    total = {key: int(sum(r[key] for r in rows)) for key in rows[0]
             if isinstance(rows[0][key], (int, np.integer)) and not isinstance(rows[0][key], bool)
             and key not in ("seed", "robot", "rows_max", "steps_to_goal")}
    reached = [r for r in rows if r["reached"]]
    below = max(total["steps_below"], 1)
    units = max(total["units_below"], 1)
    return {
        "episodes": n, **total,
        "leak_rate_steps": total["step_leak"] / below,
        "leak_rate_units": total["unit_leak"] / units,
        "leak_rate_segments": total["segment_pairs_no_row"] / max(total["segment_pairs_below"], 1),
        "collisions": int(sum(r["collision"] for r in rows)),
        "episodes_below_d_min": int(sum(r["steps_below"] > 0 for r in rows)),
        "success_rate": len(reached) / n,
        "mean_steps_to_goal": float(np.mean([r["steps_to_goal"] for r in reached])) if reached else None,
        "min_distance": float(min(r["min_distance"] for r in rows)),
        "min_distance_truth": float(min(r["min_distance_truth"] for r in rows)),
        "rows_mean": float(np.mean([r["rows_mean"] for r in rows])),
        "rows_max": int(max(r["rows_max"] for r in rows)),
        "time_ms_mean": float(sum(r["time_ms_sum"] for r in rows) / max(total["steps"], 1)),
        "time_ms_median": float(np.median([r["time_ms_median"] for r in rows])),
        "time_ms_p99": float(np.percentile([r["time_ms_p99"] for r in rows], 99)),
        "model_error_human_mean": (sum(r["model_error_human_sum"] for r in rows) / total["model_entries"]
                                   if total["model_entries"] else None),
        "model_error_linear_mean": (sum(r["model_error_linear_sum"] for r in rows) / total["model_entries"]
                                    if total["model_entries"] else None),
    }


def time_modes(modes: list[str], scenario: str = "dense", repeats: int = 5) -> dict:
    """Per-step filter time of each mode on the same inputs, side by side.

    Records every (state, obstacles, reference) of one episode of the paper
    controller (``threat``) on ``scenario``, then times every mode's filter on
    exactly those inputs, the modes interleaved step by step so that machine
    load hits them alike. Returns the median and p99 time (ms) and the mean
    and largest row count per mode.
    """
    from envs.mobile_cbf_v0 import parallel_env

    env = parallel_env(scenario=scenario)
    inputs = []
    try:
        names = list(env.possible_agents)
        agents = {a: DCBFAgent(i, mode="threat") for i, a in enumerate(names)}
        obs, infos = env.reset(seed=0)
        while env.agents:
            actions = {}
            for a in env.agents:
                world, i = infos[a]["world"], infos[a]["robot_index"]
                actions[a] = agents[a].act(obs[a], infos[a])
                inputs.append((world.robots[i], world.obstacles(i), agents[a].last.nu_ref, world.targets[i]))
            obs, _, _, _, infos = env.step(actions)
    finally:
        env.close()
    filters = {m: SafetyFilter(ShieldConfig(mode=m, use_dclf=True)) for m in modes}
    times = {m: [] for m in modes}
    rows = {m: [] for m in modes}
    solved = {m: [] for m in modes}  # steps on which the QP needed a solver (not the clip fast path)
    for m in modes:  # warm up
        filters[m](*inputs[0][:3], target=inputs[0][3])
    for rep in range(repeats):
        for state, obstacles, nu_ref, target in inputs:
            for m in modes:
                start = time.perf_counter()
                res = filters[m](state, obstacles, nu_ref, target=target)
                times[m].append(time.perf_counter() - start)
                solved[m].append(res.qp.solver != "none")
                if rep == 0:
                    rows[m].append(res.rows.shape[0])
    out = {}
    for m in modes:
        t, sv = 1e3 * np.asarray(times[m]), np.asarray(solved[m])
        out[m] = {"steps": len(inputs), "time_ms_mean": float(t.mean()), "time_ms_median": float(np.median(t)),
                  "time_ms_p99": float(np.percentile(t, 99)), "solver_fraction": float(sv.mean()),
                  "time_ms_median_solved": float(np.median(t[sv])) if sv.any() else None,
                  "rows_mean": float(np.mean(rows[m])), "rows_max": int(np.max(rows[m]))}
    return out


def _rounded(value: Any, digits: int = 5) -> Any:
    """``value`` with every float rounded to ``digits`` significant digits (smaller JSON)."""
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_rounded(v, digits) for v in value]
    if isinstance(value, (float, np.floating)) and np.isfinite(value):
        return float(f"{value:.{digits}g}")
    return value


def parse_seeds(text: str) -> list[int]:
    if text.startswith("test:"):
        return list(TEST_SEEDS[: int(text[5:])])
    return [int(s) for s in text.split(",") if s.strip()]


def table(summary: dict, policies: list[str], modes: list[str], groups: list[str]) -> str:
    head = ("| policy | group | mode | steps below D_min | worst unit: leak / relaxed / recovering / model | "
            "leak % (steps, units, segments) | new entries (no row) | collisions | success | steps to goal | "
            "relaxed steps | rows mean/max | ms/step mean (p99) |")
    lines = [head, "|" + "---|" * 13]
    for policy in policies:
        for group in groups:
            for mode in modes:
                g = summary.get(f"{policy}/{group}/{mode}")
                if g is None:
                    continue
                stg = g["mean_steps_to_goal"]
                lines.append(
                    f"| {policy} | {group} | {mode} | {g['steps_below']} | {g['step_leak']} / {g['step_relaxed']} / "
                    f"{g['step_recovering']} / {g['step_model']} | {100 * g['leak_rate_steps']:.0f}, "
                    f"{100 * g['leak_rate_units']:.0f}, {100 * g['leak_rate_segments']:.0f} | "
                    f"{g['entries']} ({g['entries_no_row']}) | {g['collisions']} | {g['success_rate']:.2f} | "
                    f"{'-' if stg is None else f'{stg:.1f}'} | {g['relaxed_steps']} | "
                    f"{g['rows_mean']:.1f}/{g['rows_max']} | {g['time_ms_mean']:.2f} ({g['time_ms_p99']:.2f}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modes", default="proximity,threat,blend,all,per_body,per_body_gamma,per_body_margin")
    parser.add_argument("--policies", default="paper,chase")
    parser.add_argument("--scenarios", default="paper,crossing,dense,random")
    parser.add_argument("--seeds", default="test:50", help="random-scenario seeds: test:N or a list (default test:50)")
    parser.add_argument("--chase-steps", type=int, default=150, help="episode limit of the chase policy")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "leak.json"))
    parser.add_argument("--timing", action="store_true",
                        help="only time the modes side by side on the same dense inputs (--out gets the timings)")
    args = parser.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    if args.timing:
        timing = time_modes(modes)
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"scenario": "dense", "timing": timing}, indent=1))
        print("| mode | DCBF rows mean/max | ms/step mean | median | p99 | steps with a solver call | "
              "median of those |\n|---|---|---|---|---|---|---|")
        for m, t in timing.items():
            print(f"| {m} | {t['rows_mean']:.1f}/{t['rows_max']} | {t['time_ms_mean']:.2f} | "
                  f"{t['time_ms_median']:.2f} | {t['time_ms_p99']:.2f} | {100 * t['solver_fraction']:.0f}% | "
                  f"{t['time_ms_median_solved']:.2f} |")
        return
    policies = [p for p in args.policies.split(",") if p]
    scenarios = [s for s in args.scenarios.split(",") if s]
    seeds = parse_seeds(args.seeds)
    jobs = [(p, m, sc, seed, args.chase_steps if p == "chase" else None)
            for p in policies for m in modes for sc in scenarios for seed in (seeds if sc == "random" else [0])]
    start = time.time()
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("spawn")) as pool:
        for n, res in enumerate(pool.map(_job, jobs), 1):
            rows.extend(res)
            if n % 25 == 0 or n == len(jobs):
                print(f"{n}/{len(jobs)} episodes, {time.time() - start:.0f} s", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"episodes": rows}, default=float))  # raw, in case aggregating fails
    groups = [s for s in scenarios if s != "random"] + (["random"] if "random" in scenarios else []) + ["all"]
    summary = {}
    for policy in policies:
        for mode in modes:
            for group in groups:
                sel = [r for r in rows if r["policy"] == policy and r["mode"] == mode
                       and (group == "all" or r["scenario"] == group)]
                if sel:
                    summary[f"{policy}/{group}/{mode}"] = aggregate(sel)
    meta = {"modes": modes, "policies": policies, "scenarios": scenarios, "random_seeds": seeds,
            "chase_steps": args.chase_steps, "wall_time_s": time.time() - start, "workers": args.workers}
    out.write_text(json.dumps(_rounded({"meta": meta, "summary": summary}), indent=1, default=float)[:-2]
                   + ',\n "episodes": [\n' + ",\n".join(json.dumps(_rounded(r), default=float) for r in rows)
                   + "\n ]\n}\n")
    print(table(summary, policies, modes, groups))
    print(f"{len(jobs)} episodes in {time.time() - start:.0f} s; {out}{os.sep if out.is_dir() else ''}")


if __name__ == "__main__":
    main()
