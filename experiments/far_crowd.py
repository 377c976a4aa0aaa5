"""How far reactive humans walk at each level of detail (``world.far_human_period``), every human far.

    python -m experiments.far_crowd                    # both scenes, P = 1, 2, 3, 5 (about 3 min)
    python -m experiments.far_crowd --periods 1,2 --seeds 32 --first-seed 100   # fresh seeds

One robot stands 100 m away, so every human is beyond ``world.far_human_distance`` and the level of detail
applies to all of them. Scene ``arena``: 16 HL humans in the 10 m arena (``docs/crowds.md``'s setting); scene
``square``: 32 in a 20 m square. Each human walks to targets drawn in its scene, seeing the others (and the
robot, far away). Per seed and period, over the run (:func:`walk_metrics`): overlapping pairs per step (discs
closer than two radii), the share of steps with a pair deeper than 0.2 m into each other, the closest centres,
the mean walking speed, targets reached per human and the mean |acceleration|. The printed table gives each
period's mean over seeds and its paired difference to P = 1 with a 95 % interval (normal, over seeds);
``--out`` writes every row as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from cbf_gym.config import WorldConfig

__all__ = ["SCENES", "walk_metrics", "run", "main"]

#: Scene name -> (humans, half size of the square (m)).
SCENES = {"arena": (16, 5.0), "square": (32, 10.0)}
_FAR_ROBOT = np.array([[100.0, 100.0, 0.0]])
METRICS = ("overlapping pairs / step", "steps deeper than 0.2 m", "closest centres (m)", "speed (m/s)",
           "targets reached / human", "|acceleration| (m/s^2)")


def walk_metrics(positions: np.ndarray, velocities: np.ndarray, reached: int, radius: float, dt: float) -> dict:
    """The metrics of one run: ``positions`` and ``velocities`` (T, N, 2) after each step (the start at rest
    before them), ``reached`` the targets reached in all."""
    t, n = positions.shape[:2]
    rows, cols = np.triu_indices(n, 1)
    gaps = np.hypot(*(positions[:, rows] - positions[:, cols]).transpose(2, 0, 1))  # (T, pairs) centre distances
    closest = gaps.min(axis=1) if gaps.size else np.full(t, math.inf)
    speed = np.hypot(velocities[..., 0], velocities[..., 1])
    change = np.diff(np.concatenate([np.zeros((1, n, 2)), velocities]), axis=0)
    return {"overlapping pairs / step": float(np.sum(gaps < 2 * radius) / t),
            "steps deeper than 0.2 m": float(np.mean(closest < 2 * radius - 0.2)),
            "closest centres (m)": float(closest.min()),
            "speed (m/s)": float(speed.mean()),
            "targets reached / human": reached / n,
            "|acceleration| (m/s^2)": float(np.hypot(change[..., 0], change[..., 1]).mean() / dt)}


def run(scene: str, period: int, seed: int, steps: int) -> dict:
    """One scene's crowd for ``steps`` at ``far_human_period=period``: :func:`walk_metrics`."""
    from envs.crowd import ReactiveCrowd

    n, half = SCENES[scene]
    world = WorldConfig(human_motion="reactive", robot_visibility=1.0, far_human_period=period)
    starts = np.random.default_rng(100 + seed).uniform(-half + 0.5, half - 0.5, (n, 2))
    crowd = ReactiveCrowd(world, starts, seed, bounds=((-half, -half), (half, half)))
    positions, velocities, reached, goal = [], [], 0, crowd.targets
    for _ in range(steps):
        state = crowd.step(_FAR_ROBOT, np.zeros((1, 2)))
        positions.append(state.position)
        velocities.append(state.velocity)
        targets = crowd.targets
        reached += int(np.sum(np.any(targets != goal, axis=1)))
        goal = targets
    return walk_metrics(np.array(positions), np.array(velocities), reached, world.human_radius, world.dt)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--periods", default="1,2,3,5", help="comma-separated far_human_period values")
    parser.add_argument("--scenes", default="arena,square", help=f"comma-separated, of {', '.join(SCENES)}")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per scene (default: arena 16, square 8)")
    parser.add_argument("--first-seed", type=int, default=0, help="the seeds are first-seed, first-seed + 1, ...")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--out", type=Path, default=None, help="write every row here (JSON)")
    args = parser.parse_args(argv)
    periods = [int(p) for p in args.periods.split(",")]
    scenes = args.scenes.split(",")
    unknown = [s for s in scenes if s not in SCENES]
    if unknown or 1 not in periods:
        parser.error(f"unknown scenes {unknown} (known: {', '.join(SCENES)})" if unknown
                     else "--periods must include 1 (the reference)")
    results = {}
    for scene in scenes:
        seeds = args.seeds or (16 if scene == "arena" else 8)
        results[scene] = {p: [run(scene, p, s, args.steps) for s in range(args.first_seed, args.first_seed + seeds)]
                          for p in periods}
        print(f"\n{scene}: {SCENES[scene][0]} humans, seeds {args.first_seed}-{args.first_seed + seeds - 1} x "
              f"{args.steps} steps "
              "(mean; the paired difference to P = 1 and its 95 % interval)")
        print(f"{'P':>3s} " + "".join(f"{m[:26]:>30s}" for m in METRICS))
        for p in periods:
            cells = []
            for m in METRICS:
                x = np.array([r[m] for r in results[scene][p]])
                d = x - np.array([r[m] for r in results[scene][1]])
                half = 1.96 * d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else math.nan
                cells.append(f"{x.mean():.4f}" if p == 1 else f"{x.mean():.4f} {d.mean():+.4f}+-{half:.4f}")
            print(f"{p:3d} " + "".join(f"{c:>30s}" for c in cells))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"steps": args.steps, "first_seed": args.first_seed, "results": results},
                                       indent=1))
        print(f"wrote {args.out}")
    return results


if __name__ == "__main__":
    main()
