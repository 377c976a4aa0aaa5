"""The shielded two-robot env's step against the number of humans (3, 8, 16, 32), and where the time goes.

The scenes are :func:`benchmarks.bench_scaling.scaling_scenario`'s (two robots on a 4 m circle reaching
across it, H humans shuttling at 1 m/s between seeded random points of the 10 m arena; contacts do not end
episodes), with ``max_humans_obs`` left at its default: a scene with more humans shows each robot its nearest
8. Per H, the bare env's step (``parallel_env``) and the shielded one's
(``ParallelSafetyShield(parallel_env())``, the default shield on both robots), random actions at 30 % of the
limits, timed in interleaved blocks (the order rotates, so a slow spell of the shared machine hits every
configuration alike). Then the cost of a human beyond every robot's detection distance (:func:`far_humans`:
3 humans against 3 + 32 far ones, scripted, then reactive ones who see the robots, :data:`REACTIVE`, then with
the crowd's level of detail, :data:`REACTIVE_LOD2` and :data:`REACTIVE_LOD`). Then one
profiled pass per H splits the shielded step into its parts: the world's step (robots and humans), ground
truth, observations, the shield's prediction, search, rows and QP.

Prints median us per step, the ratios to 3 humans and the parts; writes
``benchmarks/results/bench_crowd_scale.json``. Run: ``python -m benchmarks.bench_crowd_scale`` (about 2 min;
``--quick``: fewer steps).
"""

from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import time

import numpy as np

from benchmarks.bench_scaling import scaling_scenario
from benchmarks.common import interleaved_env_steps, machine, native_output_silenced, summary, write_json
from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.scenarios import HumanSpec, Scenario

HUMANS = (3, 8, 16, 32)
#: Humans beyond every robot's detection distance in :func:`far_humans`.
FAR = 32
#: Reactive humans at their costliest: navground's HL pedestrians who all see the robots (every human has the
#: robots' discs among its neighbours).
REACTIVE = {"human_motion": "reactive", "robot_visibility": 1.0}
#: The same with the crowd's level of detail: a far human runs its behaviour once per 5 steps (``docs/crowds.md``),
#: and once per 2.
REACTIVE_LOD = {**REACTIVE, "far_human_period": 5}
REACTIVE_LOD2 = {**REACTIVE, "far_human_period": 2}
#: The parts of a shielded step: (label, file suffix, function name) of the functions whose cumulative time is it.
PARTS = (
    ("world step (robots, humans)", "envs/world.py", "step"),
    ("ground truth", "envs/world.py", "ground_truths"),
    ("measurements (distances, goal, ground truth)", "envs/mobile_cbf_v0.py", "_measure"),
    ("observations", "envs/mobile_cbf_v0.py", "_observe"),
    ("shield: prediction", "cbf_gym/lookahead/prediction.py", "update"),
    ("shield: search", "cbf_gym/lookahead/search.py", "search_reference"),
    ("shield: rows", "cbf_gym/shield/filter.py", "constraints"),
    ("shield: QP", "cbf_gym/core/qp.py", "solve_safety_qp"),
    ("shield: whole step", "cbf_gym/shield/step.py", "step"),
)


def _env(n_humans: int, shielded: bool, steps: int, far: int = 0, **world_fields):
    """The scaling scene with ``n_humans``, bare or through the default shield; ``world_fields`` over the world;
    ``far`` more humans 15-25 m from the arena's centre (beyond every robot's detection distance), each on a
    60 m line away from the arena (a reactive one walks it, away, for the whole run: its first target is the
    line's end)."""
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    world = WorldConfig(collision_margin=-math.inf, max_steps=10 * steps + 100, **world_fields)
    scenario = scaling_scenario(2, n_humans)
    if far:
        rng = np.random.default_rng(1)
        away = tuple(HumanSpec(waypoints=(tuple(a), tuple(a + (0.0, 60.0))), speed=1.0,
                               phase=float(rng.uniform(0.0, 5.0)))
                     for a in np.column_stack([rng.uniform(15.0, 25.0, far), rng.uniform(-5.0, 5.0, far)]))
        scenario = Scenario(f"{scenario.name}_far{far}", scenario.robots, scenario.humans + away)
    with native_output_silenced():
        env = parallel_env(scenario=scenario, world_config=world)
    return ParallelSafetyShield(env) if shielded else env


def _actions(steps: int) -> np.ndarray:
    return np.random.default_rng(1).uniform(-0.3, 0.3, (steps, 2, 11)) * RobotConfig().action_limits


def timed(blocks: int, block: int) -> dict[str, dict]:
    """Median us per env step of every (H, bare/shielded), interleaved blocks of ``block`` steps."""
    configs = [(h, s) for h in HUMANS for s in (False, True)]
    envs = {c: _env(*c, steps=blocks * block) for c in configs}
    times = interleaved_env_steps(envs, _actions(blocks * block + 10), blocks, block)
    return {f"{h} humans, {'shielded' if s else 'bare'}": summary(times[(h, s)]) for h, s in configs}


def far_humans(blocks: int, block: int, far: int = FAR, **world_fields) -> dict[str, float]:
    """us per far human per step: the shielded step with 3 humans, and with ``far`` more beyond every robot's
    detection distance (scripted, or as ``world_fields`` say), interleaved blocks; the difference over ``far``."""
    configs = (0, far)
    envs = {f: _env(3, True, blocks * block, far=f, **world_fields) for f in configs}
    times = interleaved_env_steps(envs, _actions(blocks * block + 10), blocks, block)
    near, with_far = (summary(times[f])["median_us"] for f in configs)
    return {"3 humans, shielded (us)": near, f"3 + {far} far humans, shielded (us)": with_far,
            "us per far human per step": (with_far - near) / far}


def parts(n_humans: int, steps: int) -> dict[str, float]:
    """us per step of each part of :data:`PARTS` (cumulative, one profiled pass of the shielded env)."""
    env = _env(n_humans, True, steps)
    actions = _actions(steps)
    env.reset(seed=0)
    profile = cProfile.Profile()
    profile.enable()
    for k in range(steps):
        env.step({a: actions[k, j] for j, a in enumerate(env.possible_agents)})
    profile.disable()
    env.close()
    stats = pstats.Stats(profile).stats
    out = {}
    for label, path, name in PARTS:
        out[label] = sum(v[3] for (file, _, func), v in stats.items() if func == name and file.endswith(path)) \
            / steps * 1e6
    total = sum(v[3] for (file, _, func), v in stats.items() if func == "step" and file.endswith("safety_shield.py"))
    out["whole env step (profiled)"] = total / steps * 1e6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    blocks, block, steps = (4, 25, 100) if args.quick else (8, 50, 300)
    started = time.time()
    rows = timed(blocks, block)
    base = {s: rows[f"3 humans, {s}"]["median_us"] for s in ("bare", "shielded")}
    print(f"{'configuration':24s} {'median us':>10s} {'x 3 humans':>11s}")
    for name, row in rows.items():
        kind = name.split(", ")[1]
        row["ratio_to_3_humans"] = row["median_us"] / base[kind]
        print(f"{name:24s} {row['median_us']:10.0f} {row['ratio_to_3_humans']:11.2f}")
    far = far_humans(blocks, block)
    far_reactive = far_humans(blocks, block, **REACTIVE)
    far_lod2 = far_humans(blocks, block, **REACTIVE_LOD2)
    far_lod = far_humans(blocks, block, **REACTIVE_LOD)
    for kind, figures in (("scripted", far), ("reactive, seeing the robots", far_reactive),
                          ("reactive, seeing the robots, far_human_period 2", far_lod2),
                          ("reactive, seeing the robots, far_human_period 5", far_lod)):
        print(f"\nhumans beyond every robot's detection distance ({kind}; target at most 20 us each per step):")
        for name, value in figures.items():
            print(f"  {name:40s} {value:10.1f}")
    breakdown = {h: parts(h, steps // 2) for h in HUMANS}
    print("\nwhere the shielded step's time goes (us per env step, profiled, so inflated):")
    print(f"{'part':46s}" + "".join(f"{h:>9d}h" for h in HUMANS))
    for label in breakdown[HUMANS[0]]:
        print(f"{label:46s}" + "".join(f"{breakdown[h][label]:10.0f}" for h in HUMANS))
    path = write_json("bench_crowd_scale", {"machine": machine(), "blocks": blocks, "block": block, "steps": rows,
                                            "far_humans": far, "far_humans_reactive": far_reactive,
                                            "far_humans_reactive_period_2": far_lod2,
                                            "far_humans_reactive_period_5": far_lod,
                                            "parts_us_per_step": {str(h): v for h, v in breakdown.items()},
                                            "seconds": time.time() - started})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
