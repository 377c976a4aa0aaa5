"""The default shield's step per robot against the one-step shield, side by side.

One episode each of the ``paper`` scenario and of random train scenarios is
run with the ``paper`` agent; every robot step is recorded with the tracked
humans (keypoints, velocities, ages). On those steps, in interleaved passes
(``common.interleaved``; every pass replays each robot's steps in order, its
predictor reset at its first step):

- ``one_step``: :class:`~cbf_gym.shield.filter.SafetyFilter` in
  ``per_body_margin`` mode with the DCLF row, without passive rows;
- ``one_step_passive``: the same with passive rows (agent ``reactive``);
- ``default``: the default shield with the DCLF row (agent ``ours``): the
  humans' predictor (:class:`~cbf_gym.lookahead.prediction.HumanPredictor`,
  with the route memory), the search, then the one-step rows with passive rows;
- ``default_no_memory``: the same without the route memory.

Prints median and p99 per call (us) and the ratios to ``one_step``; writes
``benchmarks/results/bench_lookahead.json``.

Run: ``python -m benchmarks.bench_lookahead`` (about 1 min; ``--quick``: shorter episodes, fewer passes).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np

from dataclasses import replace

from benchmarks.common import interleaved, machine, native_output_silenced, summary, write_json
from cbf_gym.config import LookaheadConfig, ShieldConfig
from cbf_gym.lookahead.prediction import HumanPredictor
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
    shield = ShieldConfig(mode="per_body_margin", passive=False, use_dclf=True)
    one, passive = SafetyFilter(shield), SafetyFilter(replace(shield, passive=True))
    default = replace(ShieldConfig(), use_dclf=True)  # agent ours
    no_memory = replace(default, lookahead=LookaheadConfig(route_memory=False))

    def lookahead_call(config: ShieldConfig):
        filt = SafetyFilter(config)
        predictor = HumanPredictor(filt.dt, config.lookahead, config.lost_track_speed)

        def call(s: Step):
            if s.first:
                predictor.reset()
            return filt(s.state, s.obstacles, s.nu_ref, s.target, predictor.update(*s.humans))
        return call

    methods = {"one_step": lambda s: one(s.state, s.obstacles, s.nu_ref, s.target),
               "one_step_passive": lambda s: passive(s.state, s.obstacles, s.nu_ref, s.target),
               "default": lookahead_call(default), "default_no_memory": lookahead_call(no_memory)}
    times = interleaved(methods, items, passes)
    stats = {name: summary(t) for name, t in times.items()}
    base = stats["one_step"]["median_us"]
    print(f"{len(items)} robot steps x {passes} passes")
    for name, s in stats.items():
        print(f"{name:24s} median {s['median_us']:8.1f} us  p99 {s['p99_us']:8.1f} us  "
              f"median / one_step {s['median_us'] / base:5.2f}")
    write_json("bench_lookahead", {"machine": machine(), "steps": len(items), "passes": passes, "stats": stats,
                                    "ratio_to_one_step": {n: s["median_us"] / base for n, s in stats.items()}})


if __name__ == "__main__":
    main()
