"""Reactive humans' cost per step (envs/crowd.py): ReactiveCrowd.step beside bare navground and the
scripted paths, per model, with 3 and 16 humans among 2 moving robots.

For every human model (``hl``, ``orca``, ``hrvo``, ``social_force``) and crowd size, timed side by side in
interleaved passes (``benchmarks.common.interleaved``), one call being one control step of all the humans:

- ``crowd``: :meth:`envs.crowd.ReactiveCrowd.step`, every human seeing both robots (``robot_visibility=1``,
  the most neighbours: three humans with two robot neighbours), regular behaviours;
- ``crowd_mix``: the same with ``human_behaviour="threatening:1,scared:1,regular"`` (reactions on; HL only);
- ``navground``: the floor: the same navground behaviours stepped by the shortest loop (state, neighbours,
  ``compute_cmd``, integrate), each human shuttling between its start and its mirror image (so it keeps
  walking, as the crowd's humans do), no behaviours, no headings;
- ``scripted``: today's scripted humans' path state (:meth:`cbf_gym.scenarios.HumanPath.state`, what a
  scripted human costs before its pose is applied), the same number of humans.

The robots drive straight across the scene at 0.5 m/s. Reported: median and mean microseconds per step
(wall and thread CPU time: the machine is shared) and each method's ratio to ``navground`` and ``scripted``
of the same run. Results: ``benchmarks/results/bench_crowd.json``.

Run: ``python -m benchmarks.bench_crowd`` (about a minute; ``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from benchmarks.common import interleaved, machine, summary, write_json
from cbf_gym.config import WorldConfig
from cbf_gym.scenarios import HumanPath, HumanSpec
from envs.crowd import NAVGROUND_BEHAVIOURS, ReactiveCrowd

N_ROBOTS = 2


def _starts(n: int, seed: int = 0) -> np.ndarray:
    """``n`` humans on a jittered grid in the 10 x 10 m arena (none overlapping)."""
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(n))
    grid = np.array([(x, y) for x in np.linspace(-4, 4, side) for y in np.linspace(-4, 4, side)])[:n]
    return grid + rng.uniform(-0.3, 0.3, grid.shape)


def _robots(steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses (steps, R, 3) and velocities (steps, R, 2) of two robots crossing the scene at 0.5 m/s."""
    velocity = np.array([[0.5, 0.0], [0.0, -0.5]])
    start = np.array([[-4.0, 0.5, 0.0], [0.5, 4.0, -math.pi / 2]])
    t = np.arange(steps)[:, None, None] * dt
    poses = np.broadcast_to(start, (steps, N_ROBOTS, 3)).copy()
    poses[..., :2] += t * velocity
    return poses, np.broadcast_to(velocity, (steps, N_ROBOTS, 2)).copy()


class BareNavground:
    """The floor: navground behaviours stepped with nothing around them (neighbours updated in place)."""

    def __init__(self, model: str, starts: np.ndarray, world: WorldConfig) -> None:
        from navground import core

        self.core = core
        n = len(starts)
        self.position, self.velocity = starts.copy(), np.zeros((n, 2))
        self.behaviours = []
        for k in range(n):
            b = core.Behavior.make_type(NAVGROUND_BEHAVIOURS[model])
            b.kinematics = core.Kinematics.make_type("Omni")
            b.kinematics.max_speed = 2.0
            b.radius, b.optimal_speed = world.human_radius, world.human_speed_mean
            b.target = core.Target.Point(-starts[k], 0.3)
            self.behaviours.append(b)
        self.goals = -starts
        self.humans = [core.Neighbor(starts[k], world.human_radius, (0.0, 0.0), 0) for k in range(n)]
        self.robots = [core.Neighbor((0.0, 0.0), 0.5, (0.0, 0.0), 1) for _ in range(N_ROBOTS)]
        self.lists = [[h for j, h in enumerate(self.humans) if j != k] + self.robots for k in range(n)]
        self.dt = world.dt

    def step(self, poses: np.ndarray, velocities: np.ndarray) -> None:
        for r, nb in enumerate(self.robots):
            nb.position, nb.velocity = poses[r, :2], velocities[r]
        for k, nb in enumerate(self.humans):
            nb.position, nb.velocity = self.position[k], self.velocity[k]
        new = np.empty_like(self.velocity)
        absolute = self.core.Frame.absolute
        for k, b in enumerate(self.behaviours):
            b.position, b.velocity = self.position[k], self.velocity[k]
            b.environment_state.neighbors = self.lists[k]
            new[k] = b.compute_cmd(self.dt, absolute).velocity
        self.velocity[:] = new
        self.position += new * self.dt
        for k in (np.hypot(*(self.goals - self.position).T) <= 0.3).nonzero()[0]:  # turn back
            self.goals[k] = -self.goals[k]
            self.behaviours[k].target = self.core.Target.Point(self.goals[k], 0.3)


def _scripted(n: int, dt: float):
    """Today's cost of n scripted humans' path state per step (shuttles across the arena)."""
    paths = [HumanPath(HumanSpec(waypoints=((-4.0, -4.0 + 0.5 * k), (4.0, 4.0 - 0.5 * k)), speed=1.3))
             for k in range(n)]
    from envs.humans import TURN_DISTANCE

    def step(i: int) -> None:
        t = i * dt
        for path in paths:
            path.state(t, TURN_DISTANCE)

    return step


def run(steps: int, passes: int, sizes: tuple[int, ...], models: tuple[str, ...]) -> dict:
    rows = []
    for model in models:
        for n in sizes:
            world = WorldConfig(human_motion="reactive", human_model=model, robot_visibility=1.0)
            poses, velocities = _robots(steps, world.dt)
            starts = _starts(n)
            crowd = ReactiveCrowd(world, starts, seed=0)
            bare = BareNavground(model, starts, world)
            methods = {
                "crowd": lambda i, c=crowd: c.step(poses[i], velocities[i]),
                "navground": lambda i, b=bare: b.step(poses[i], velocities[i]),
                "scripted": _scripted(n, world.dt),
            }
            if model == "hl":
                mix = ReactiveCrowd(WorldConfig(human_motion="reactive", human_model=model, robot_visibility=1.0,
                                                human_behaviour="threatening:1,scared:1,regular"), starts, seed=0)
                methods["crowd_mix"] = lambda i, c=mix: c.step(poses[i], velocities[i])
            cpu: dict[str, list[float]] = {}
            times = interleaved(methods, list(range(steps)), passes, cpu=cpu)
            wall = {name: summary(t) for name, t in times.items()}
            thread = {name: summary(t) for name, t in cpu.items()}
            row = {"model": model, "humans": n, "robots": N_ROBOTS, "steps": steps, "passes": passes,
                   "wall": wall, "cpu": thread,
                   "ratio_to_navground_median_cpu": {name: thread[name]["median_us"] / thread["navground"]["median_us"]
                                                     for name in thread},
                   "ratio_to_scripted_median_cpu": {name: thread[name]["median_us"] / thread["scripted"]["median_us"]
                                                    for name in thread}}
            rows.append(row)
            line = ", ".join(f"{name} {thread[name]['median_us']:.0f} us" for name in thread)
            print(f"{model:>12} {n:>2} humans: {line} (median thread CPU per step; crowd / navground "
                  f"{row['ratio_to_navground_median_cpu']['crowd']:.2f})", flush=True)
    return {"benchmark": "crowd_step", "unit": "microseconds per control step (all humans)", "rows": rows,
            "machine": machine()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=150, help="control steps per pass")
    parser.add_argument("--passes", type=int, default=5, help="interleaved passes")
    parser.add_argument("--quick", action="store_true", help="a smoke run: 20 steps, 2 passes, not written")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/bench_crowd.json)")
    args = parser.parse_args(argv)
    steps, passes = (20, 2) if args.quick else (args.steps, args.passes)
    result = run(steps, passes, (3, 16), tuple(NAVGROUND_BEHAVIOURS))
    if not args.quick:
        print(write_json("bench_crowd", result, args.out))


if __name__ == "__main__":
    main()
