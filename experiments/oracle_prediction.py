"""How much of the default shield's contacts is the prediction's fault? The search given the humans' true future.

    python -m experiments.oracle_prediction --seeds train:90 --workers 2
    python -m experiments.oracle_prediction --seeds test:50 --workers 2 --variants model,path
    python -m experiments.oracle_prediction --seeds test:200 --workers 2 --variants path,path@default

The scripted humans ignore the robots, so where each of them will be is a
function of the scenario's seed (:class:`cbf_gym.scenarios.HumanPath`). This
study runs ``ours`` (the default shield: the space-time search, then the
one-step rows) with the search's prediction replaced, every step, by the
humans' true future, and nothing else changed: the tracker, the one-step
rows, the passive rows and the nominal controller are the default's. Variants
(``--variants``):

- ``model``: the filtered velocity and turn rate, the envelope growing with
  look-ahead (the prediction without the route memory), for the same seeds in
  the same run;
- ``memory``: the model with the route memory
  (``LookaheadConfig.route_memory``, :mod:`cbf_gym.lookahead.route_memory`):
  a walker who walked here before is predicted to do as it did then, from
  what the tracker saw this episode only;
- ``velocity``: each human's axis goes straight on at its path's true
  velocity now (no filter lag, no turn), the radii as the model's;
- ``velocity_tight``: the same, the radii held at the model's radius now;
- ``path``: each human's axis moves by its path's true displacement over the
  look-ahead, the radii as the model's (growing with look-ahead);
- ``path_tight``: the same axes, the radii held at the model's radius now (the
  look-ahead's growth was for the prediction's error, which is gone).

``<variant>@default`` (e.g. ``path@default``) asks what a learned policy could buy
with that knowledge (``docs/rl.md``): the oracle's action projected through the
default shield, with its own prediction (the model and the route memory). A policy
that imitated the oracle perfectly, run the way every policy is evaluated, does
exactly that.

The oracles (``velocity``, ``path``...) replace the model's prediction (without
the route memory): each robot's shield is handed an :class:`OraclePredictor` (the product's predictor,
subclassed here; nothing of the product is patched). The gap between ``model`` and ``path`` bounds what any
better prediction of the walkers' paths could buy this shield; what ``path``
still leaves is the search's and the one-step rows' own. Results in
``experiments/results/oracle_prediction_<seeds>.json``; ``docs/safety.md``
and the design log read them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from agents.shielded import through_shield
from cbf_gym.config import LookaheadConfig
from cbf_gym.lookahead.prediction import HumanPredictor
from cbf_gym.rollout import parse_seeds, quiet_worker
from cbf_gym.rollout.executors import PoolExecutor

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
VARIANTS = ("model", "memory", "velocity", "velocity_tight", "path", "path_tight")
THROUGH = "@default"  # suffix: the variant's action through the default shield

class OraclePredictor(HumanPredictor):
    """The shield's predictor, its every prediction's ``future`` replaced by the humans' true one (``variant``).

    Handed to the shield of agent ``ours`` (``make_agent("ours", predictor=...)``): the product is not patched.
    ``model`` and ``memory`` keep the predictor's own future.
    """

    def __init__(self, dt: float, config: LookaheadConfig, lost_track_speed: float, paths: list, variant: str) -> None:
        super().__init__(dt, config, lost_track_speed)
        self.paths, self.variant = paths, variant

    def update(self, time, keypoints, velocity, age=None, ids=None):
        prediction = super().update(time, keypoints, velocity, age, ids)
        if self.variant in ("model", "memory") or prediction.size == 0:
            return prediction
        return _future(prediction, float(time), self.paths, self.variant, self.config.steps, self.dt)


def _future(prediction, time: float, paths: list, variant: str, steps: int, dt: float):
    """``prediction`` with ``future`` set from the humans' true paths (``variant``)."""
    if prediction.size != len(paths):
        raise RuntimeError(f"the prediction has {prediction.size} humans, the scenario {len(paths)}")
    times = time + dt * np.arange(1, steps + 1)
    now = np.array([path.state(time)[0] for path in paths])  # (H, 2)
    ahead = np.stack([path.state(times)[0] for path in paths], axis=1)  # (T, H, 2)
    if np.abs(now - prediction.centre).max() > 0.6:
        raise RuntimeError("the scenario's humans are not the tracked humans in the same order")
    if variant.startswith("velocity"):  # straight on at the path's true velocity now
        eps = 1e-3
        velocity = np.array([(path.state(time + eps)[0] - path.state(time - eps)[0]) / (2 * eps) for path in paths])
        axes = prediction.centre[None] + (times - time)[:, None, None] * velocity[None]
    else:
        axes = prediction.centre[None] + (ahead - now[None])
    growth = 0.0 if variant.endswith("_tight") else prediction.growth
    radii = prediction.radius[None] + growth * (times - time)[:, None]
    return dataclasses.replace(prediction, future=(axes, radii))


def run(job: tuple[int, str]) -> list[dict]:
    """One episode of ``ours`` on random scenario ``seed`` with the search's prediction of ``variant``."""
    from agents import make_agent
    from cbf_gym.config import WorldConfig
    from cbf_gym.overrides import parse_overrides
    from cbf_gym.rollout import run_episode
    from cbf_gym.scenarios import HumanPath, get_scenario

    seed, name = job
    variant = name.removesuffix(THROUGH)
    world = WorldConfig()
    scenario = get_scenario("random", seed=seed, n_robots=2, d_min=world.d_min)
    paths = [HumanPath(spec) for spec in scenario.humans]
    memory = "true" if variant == "memory" else "false"  # the oracles replace the model's prediction
    overrides = parse_overrides([f"shield.lookahead.route_memory={memory}"])
    shield = overrides.apply("shield")
    agents = {}
    for i, robot in enumerate(("robot_0", "robot_1")):
        oracle = OraclePredictor(world.dt, shield.lookahead, shield.lost_track_speed, paths, variant)
        agent = make_agent("ours", robot_index=i, overrides=overrides, predictor=oracle)
        # the oracle's action through the default shield, with its own prediction: the product's ShieldedAgent
        agents[robot] = through_shield(agent, "default", name="oracle@default") if variant != name else agent
        agents[robot].reset(seed=seed * 100 + i)
    rows = run_episode("ours", "random", seed, agents=agents, overrides=overrides)["rows"]
    for row in rows:
        row["variant"] = name
    return rows


def summarise(rows: list[dict]) -> dict[str, dict]:
    out = {}
    for variant in dict.fromkeys(r["variant"] for r in rows):
        sel = [r for r in rows if r["variant"] == variant]
        out[variant] = {"robot_episodes": len(sel),
                        "success": float(np.mean([r["reached"] for r in sel])),
                        "human_contact": float(np.mean([r["collision_human"] for r in sel])),
                        "robot_caused": int(sum(bool(r["contact_robot_caused"]) for r in sel))}
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="train:90")
    parser.add_argument("--variants", default="model,memory,velocity,path,path_tight")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = sorted(v for v in variants if v.removesuffix(THROUGH) not in VARIANTS)
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; choose from {list(VARIANTS)}, each also with {THROUGH}")
    seeds = parse_seeds(args.seeds)
    jobs = [(s, v) for v in variants for s in seeds]
    with PoolExecutor(args.workers, initializer=quiet_worker) as pool:
        rows = [row for result in pool.imap(run, jobs) for row in result]
    summary = summarise(rows)
    for variant, s in summary.items():
        print(f"{variant:16s} success {s['success']:.3f}  human contact {s['human_contact']:.3f}  "
              f"robot-caused {s['robot_caused']}  ({s['robot_episodes']} robot-episodes)")
    out = args.out or RESULTS / f"oracle_prediction_{args.seeds.replace(':', '')}.json"
    keep = ("variant", "seed", "robot", "reached", "collision_human", "contact_robot_caused", "contact_robot_speed",
            "min_distance_truth")
    out.write_text(json.dumps({"seeds": args.seeds, "summary": summary,
                               "rows": [{k: r.get(k) for k in keep} for r in rows]}, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
