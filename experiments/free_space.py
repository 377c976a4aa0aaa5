"""Free-space time of the paper scenario's robots: the nominal controller alone, no humans, one robot at a time.

    python -m experiments.free_space

Shows where the time goes (docs/reproduction.md, claim 4): the platform moves
at most ``r u_max dt`` per step (0.1 m with the spec's r = 0.1 m, 10 rad/s,
dt = 0.1 s), and the mecanum map caps ``|vx| + |vy|`` at ``r u_max`` (1 m/s),
so the paper scenario's diagonal runs take 139 / 128 steps at K_s = 1 and
still 121 / 109 at K_s = 5 or 50. Prints steps to goal, path length, the
platform's step length and ``|vx| + |vy|`` (world frame) per setting.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from cbf_gym.overrides import parse_overrides
from cbf_gym.scenarios import paper_scenario
from cbf_gym.rollout import run_episode

ROOT = Path(__file__).resolve().parents[1]



def main() -> None:
    base = paper_scenario()
    settings = ([], ["nominal.k_s=5"], ["nominal.k_s=50"], None)
    for sets in settings:
        if sets is None:  # the preset paper-fit
            ov, label = parse_overrides([], "paper-fit"), "--preset paper-fit"
        else:
            ov, label = parse_overrides(sets), " ".join(sets) or "spec defaults"
        dt = ov.apply("world").dt
        for j in range(len(base.robots)):
            scenario = dataclasses.replace(base, robots=(base.robots[j],), humans=())
            out = run_episode("nominal", scenario, 0, overrides=ov)
            row = out["rows"][0]
            xy = np.asarray(out["trace"]["robot_0"]["platform_xy"])
            step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
            l1 = np.abs(np.diff(xy, axis=0)).sum(axis=1) / dt
            print(f"{label}: robot {j} steps {row['steps_to_goal']} path {row['path_length']:.2f} m, "
                  f"step length median/max {np.median(step):.3f}/{step.max():.3f} m, "
                  f"|vx|+|vy| median/max {np.median(l1):.2f}/{l1.max():.2f} m/s")


if __name__ == "__main__":
    main()
