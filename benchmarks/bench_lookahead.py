"""The predictive shield's step per robot against the one-step shield, side by side (issue 14).

One episode each of the ``paper`` scenario and of random train scenarios is
run with the ``paper`` agent; every robot step is recorded with the tracked
humans (keypoints, velocities, ages). On those steps, in interleaved passes
(``common.interleaved``; every pass replays the episode in order, the
predictors reset at its first step):

- ``one_step``: :class:`~cbf_gym.shield.filter.SafetyFilter` in
  ``per_body_margin`` mode with the DCLF row, without passive rows;
- ``one_step_passive``: the same with passive rows (``ShieldConfig.passive``:
  the ``ours`` agent's filter and the product's default);
- ``horizon``, ``evasive``, ``search``: :class:`~cbf_gym.shield.predictive.PredictiveFilter`
  with each ``PredictiveConfig.formulation`` (the horizon QP, the evasive
  reference, the space-time search of :mod:`cbf_gym.lookahead.search`);
- ``search_passive``: the search with passive rows (agent ``ours``, the
  product's default, with the route memory);
- ``search_passive_no_memory``: the same without the route memory.

Prints median and p99 per call (us) and the ratios to ``one_step``; writes
``benchmarks/results/bench_predictive.json``.

Run: ``python -m benchmarks.bench_predictive`` (about 1 min; ``--quick``: shorter episodes, fewer passes).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np

from benchmarks.common import interleaved, machine, native_output_silenced, summary, write_json

from dataclasses import replace

from cbf_gym.config import PredictiveConfig, ShieldConfig
from cbf_gym.shield.predictive import PredictiveFilter
from cbf_gym.shield.filter import SafetyFilter


@dataclass
class Step:
    state: Any
    obstacles: Any
    nu_ref: np.ndarray
    target: np.ndarray
    humans: tuple
    first: bool
    robot_index: int


def record(scenario: str, seed: int, max_steps: int) -> list[Step]:
    """Every robot step of one ``paper``-agent episode, with the humans as the shields see them."""
    from agents import make_agent
    from cbf_gym.config import WorldConfig
    from cbf_gym.rollout import make_episode_env

    with native_output_silenced():
        env, options = make_episode_env(scenario, seed, WorldConfig(max_steps=max_steps))
    try:
        obs, infos = env.reset(seed=seed, options=options)
        agents = {a: make_agent("paper", robot_index=i) for i, a in enumerate(env.possible_agents)}
        steps: dict[str, list[Step]] = {a: [] for a in env.possible_agents}
        while env.agents:
            for a in env.agents:
                info = infos[a]
                world, i = info["world"], info["robot_index"]
                steps[a].append(Step(world.robots[i], world.obstacles(i), agents[a].reference(info), world.targets[i],
                                     (world.time, world.human_keypoints, world.human_velocity, world.age),
                                     not steps[a], i))
            actions = {a: agents[a].act(obs[a], infos[a]) for a in env.agents}
            obs, _, _, _, infos = env.step(actions)
        return [s for a in steps for s in steps[a]]  # robot by robot: each robot's sequence in order
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    max_steps, passes = (100, 2) if args.quick else (300, 3)
    items: list[Step] = record("paper", 0, max_steps)
    for seed in (1, 3) if not args.quick else (3,):
        items += record("random", seed, max_steps)
    shield = ShieldConfig(mode="per_body_margin", use_dclf=True)
    one = SafetyFilter(shield)
    horizon = replace(shield, mode="predictive")
    filters = {name: PredictiveFilter(replace(horizon, predictive=PredictiveConfig(formulation=name)))
               for name in ("horizon", "evasive", "search")}
    # the search with passive rows: the agent ours, SafetyShield and train.py's default (shield_config)
    filters["search_passive"] = PredictiveFilter(replace(horizon, passive=True,
                                                         predictive=PredictiveConfig(formulation="search")))
    # the same without the route memory (the search predicting from the filtered velocity only)
    filters["search_passive_no_memory"] = PredictiveFilter(replace(
        horizon, passive=True, predictive=PredictiveConfig(formulation="search", route_memory=False)))

    def predictive_call(filt: PredictiveFilter):
        def call(s: Step):
            if s.first:
                filt.reset()
            return filt(s.state, s.obstacles, s.nu_ref, s.target, s.humans, s.robot_index)
        return call

    passive = SafetyFilter(replace(shield, passive=True))  # the product's default (shield_config)
    methods = {"one_step": lambda s: one(s.state, s.obstacles, s.nu_ref, s.target),
               "one_step_passive": lambda s: passive(s.state, s.obstacles, s.nu_ref, s.target)}
    methods.update({name: predictive_call(f) for name, f in filters.items()})
    times = interleaved(methods, items, passes)
    stats = {name: summary(t) for name, t in times.items()}
    base = stats["one_step"]["median_us"]
    print(f"{len(items)} robot steps x {passes} passes")
    for name, s in stats.items():
        print(f"{name:24s} median {s['median_us']:8.1f} us  p99 {s['p99_us']:8.1f} us  "
              f"median / one_step {s['median_us'] / base:5.2f}")
    write_json("bench_predictive", {"machine": machine(), "steps": len(items), "passes": passes, "stats": stats,
                                    "ratio_to_one_step": {n: s["median_us"] / base for n, s in stats.items()}})


if __name__ == "__main__":
    main()
