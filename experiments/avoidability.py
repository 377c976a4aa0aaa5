"""Which human contacts could any controller have avoided? Bounds from the humans' known future.

    python -m experiments.avoidability --seeds test:50 --workers 2
    python -m experiments.avoidability --seeds test:200 --workers 2 \
        --compare experiments/results/evaluate_random_test200.json

The scripted humans ignore the robots, so a random scenario's future is a
function of its seed. This study computes, per robot-episode, by a
time-expanded reachable set of the platform on a grid in the robot's start
frame, two sound answers:

- **certain contact** (a lower bound for every controller): even an
  *optimistic* robot cannot keep clear: one that knows the humans' whole
  future, moves at 1 m/s in any direction from the first step (the platform's
  top speed, reached along its axes; no acceleration limit; the grid's
  over-approximation adds up to ``sqrt(2) h`` per step, 1.28 m/s at h = 2 cm),
  counts as done as soon as its platform centre is within the arm's reach
  (0.946 m, flange to shoulder, plus the goal tolerance) of the target, and is
  only its platform's inscribed disc (radius W/2 = 0.3 m, inside the 0.8 x 0.6
  x 0.3 m box in every heading). Its contact is counted only where a human's
  collision shape certainly overlaps that disc at the same height (a
  sphere's or capsule's inner disc at the slab height 0-0.3 m, points inside
  the feet's boxes). If every such robot meets a human before it could reach,
  the contact was unavoidable.
- **avoidable** (an upper bound of the best achievable rate): a *pessimistic*
  robot still keeps clear: it never turns, moves only within the mecanum
  diamond ``|vx| + |vy| <= r u_max`` in its own frame (0.1 m per step),
  exactly from cell centre to cell centre, holds its arm at rest (inside the
  0.8 x 0.6 m footprint) and is the whole footprint at every height; a contact
  is every overlap of that footprint with the horizontal projection of any
  human shape (all heights, grown by the sampling and the grid). It has only
  to survive the whole 30 s (reaching the target is not needed; reaching a
  cell no human's reach ever comes near also counts).

Contacts are checked at the control steps, like the metric (``collision_human``
is the ground truth at each step). The other robot is left out: the question
is about the humans. With ``--compare``, the rows of an ``evaluate.py`` run
on the same seeds are split by these classes. The result goes to
``experiments/results/avoidability_<seeds>.json``; ``docs/safety.md`` reads it.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from cbf_gym.rollout.executors import PoolExecutor
from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.core.kinematics import MobileManipulator
from cbf_gym.rollout import parse_seeds, quiet_worker
from cbf_gym.scenarios import ARENA_HALF_SIZE, HUMAN_REACH, make_random_scenario

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"

#: Grid cell edge (m).
CELL = 0.02
#: Spacing (m) of the points sampled along a capsule's axis and inside a box.
SAMPLE = 0.02
#: Half-size (m) of the square window around the start, in the robot's frame. Leaving it counts as escaped
#: for the optimistic robot; it is a wall for the pessimistic one (both sound).
WINDOW = 7.0


@dataclass(frozen=True)
class HumanSamples:
    """A human's collision shapes at one step as points with radii: world (n, 3), outer (n,), inner (n,).

    Every shape point is within ``outer`` of a sample (the union of the outer discs covers the shape's
    projection); every point within ``inner`` of a sample, in any direction, is inside the shape.
    """

    points: np.ndarray
    outer: np.ndarray
    inner: np.ndarray


def _local_samples(core: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample points of one convex core + radius (link frame), with outer and inner radii."""
    if len(core) == 1:  # sphere
        return core, np.array([radius]), np.array([radius])
    if len(core) == 2:  # capsule: points along the axis
        n = max(2, int(math.ceil(np.linalg.norm(core[1] - core[0]) / SAMPLE)) + 1)
        s = np.linspace(0.0, 1.0, n)[:, None]
        points = core[0] + s * (core[1] - core[0])
        gap = np.linalg.norm(core[1] - core[0]) / (n - 1)
        return points, np.full(n, radius + 0.5 * gap), np.full(n, radius)
    # box: 8 corners, x outermost then y then z (envs.shape_bounds._shape_cores): a grid inside it
    edges = [core[4] - core[0], core[2] - core[0], core[1] - core[0]]
    counts = [max(2, int(math.ceil(np.linalg.norm(e) / SAMPLE)) + 1) for e in edges]
    a, b, c = np.meshgrid(*(np.linspace(0.0, 1.0, m) for m in counts), indexing="ij")
    grid = core[0] + a.reshape(-1, 1) * edges[0] + b.reshape(-1, 1) * edges[1] + c.reshape(-1, 1) * edges[2]
    gap = math.sqrt(sum((np.linalg.norm(e) / (m - 1)) ** 2 for e, m in zip(edges, counts)))
    return grid, np.full(len(grid), radius + 0.5 * gap), np.full(len(grid), radius)


def human_samples(world, max_steps: int, dt: float) -> list[list[HumanSamples]]:
    """Per step 0..max_steps, per human of ``world`` (an :class:`envs.world.World`), its shape samples."""
    from envs.shape_bounds import _inertial_frame, _shape_cores

    client = world.client
    per_link = []
    for human in world.humans:
        human.update(0.0)
        body = human.body
        links = []
        for link in human.collision_links:
            parts = [_local_samples(core, r) for core, r in _shape_cores(client, body, link)]
            links.append((link, np.concatenate([a for a, _, _ in parts]), np.concatenate([b for _, b, _ in parts]),
                          np.concatenate([c for _, _, c in parts])))
        per_link.append(links)
    steps = []
    for k in range(max_steps + 1):
        now = []
        for human, links in zip(world.humans, per_link):
            human.update(k * dt)
            body = human.body
            pts, outer, inner = [], [], []
            for link, local, o, i in links:
                position, rotation = _inertial_frame(client, body, link)
                pts.append(local @ rotation.T + position)
                outer.append(o)
                inner.append(i)
            now.append(HumanSamples(np.concatenate(pts), np.concatenate(outer), np.concatenate(inner)))
        steps.append(now)
    return steps


def _stamp(shape: tuple[int, int], centres: np.ndarray, radii: np.ndarray, sign: float) -> np.ndarray:
    """Boolean grid, True at cells whose centre is within ``radii`` of ``centres`` (both in cell units).

    Samples are first moved to the centre of their cell and merged per cell (largest radius); ``sign``
    +1 grows every radius by that move (half a cell diagonal: a superset), -1 shrinks it (a subset).
    """
    grid = np.zeros(shape, dtype=bool)
    cells = np.floor(centres).astype(int)
    keep = (cells[:, 0] >= 0) & (cells[:, 0] < shape[0]) & (cells[:, 1] >= 0) & (cells[:, 1] < shape[1])
    cells, radii = cells[keep], radii[keep] + sign * math.sqrt(0.5)
    if len(cells) == 0:
        return grid
    flat = cells[:, 0] * shape[1] + cells[:, 1]
    order = np.lexsort((-radii, flat))
    first = np.ones(len(order), dtype=bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    cells, radii = cells[order][first], radii[order][first]
    reach = int(math.ceil(max(radii.max(), 0.0)))
    offsets = np.arange(-reach, reach + 1)
    ox, oy = np.meshgrid(offsets, offsets, indexing="ij")
    inside = (ox ** 2 + oy ** 2)[None] < radii[:, None, None] ** 2  # centre to centre: whole cells
    ix = cells[:, 0, None, None] + ox
    iy = cells[:, 1, None, None] + oy
    inside &= (ix >= 0) & (ix < shape[0]) & (iy >= 0) & (iy < shape[1])
    grid[ix[inside], iy[inside]] = True
    return grid


def cross_max(values: np.ndarray) -> np.ndarray:
    """Per cell of a 2-D array, the largest value of the cell and its four neighbours (bool: the cross dilation)."""
    out = values.copy()
    np.maximum(out[1:], values[:-1], out=out[1:])
    np.maximum(out[:-1], values[1:], out=out[:-1])
    np.maximum(out[:, 1:], values[:, :-1], out=out[:, 1:])
    np.maximum(out[:, :-1], values[:, 1:], out=out[:, :-1])
    return out


def cross_grow(mask: np.ndarray, times: int = 1) -> np.ndarray:
    """``mask`` (2-D, bool) dilated ``times`` times by the 4-neighbour cross (the L1 ball of radius ``times``)."""
    out = np.asarray(mask, dtype=bool)
    for _ in range(int(times)):
        out = cross_max(out)
    return out.copy()


def _square_grow(mask: np.ndarray) -> np.ndarray:
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    row = out.copy()
    out[:, 1:] |= row[:, :-1]
    out[:, :-1] |= row[:, 1:]
    return out


def _disc_grow(mask: np.ndarray, radius: float) -> np.ndarray:
    """``mask`` dilated by an octagon that contains the disc of ``radius`` cells (a superset)."""
    m = int(math.ceil(radius * (math.sqrt(2.0) - 1.0)))  # 3 x 3 squares
    k = int(math.ceil(max(radius - m, radius * math.sqrt(2.0) - 2 * m)))  # crosses
    out = cross_grow(mask, k)
    for _ in range(m):
        out = _square_grow(out)
    return out


def classify(samples: list[list[HumanSamples]], start: np.ndarray, target_xy: np.ndarray,
             world: WorldConfig, robot: RobotConfig, n_humans_reach: float) -> dict:
    """The two answers for one robot: ``certain_contact`` (step or None) and ``avoidable`` (bool)."""
    x0, y0, theta = (float(v) for v in start)
    c, s = math.cos(theta), math.sin(theta)
    n = int(round(2 * WINDOW / CELL)) + 1
    mid = (n - 1) // 2  # the start is the centre of cell (mid, mid)
    shape = (n, n)

    def to_cells(xy: np.ndarray) -> np.ndarray:
        d = xy - (x0, y0)
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        return local / CELL + mid + 0.5  # cell (i, j) spans [i, i + 1): its centre is at i + 0.5

    step = robot.wheel_speed_limit * robot.wheel_radius * world.dt  # 0.1 m: the platform's top step
    # Optimistic robot: its inscribed disc (in the slab 0..height), 1 m/s any direction, grid over-approximation.
    disc_r = 0.5 * min(robot.platform_length, robot.platform_width)
    grow = (step + math.sqrt(2.0) * CELL) / CELL  # cells, a superset of every next position
    rest = MobileManipulator(robot).forward(np.zeros(10)).keypoints  # arm straight up: flange above shoulder
    reach = rest[7, 2] - rest[4, 2] + world.goal_tolerance
    target = to_cells(np.asarray(target_xy, dtype=float)[None])[0]
    ii, jj = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5, indexing="ij")
    goal = (ii - target[0]) ** 2 + (jj - target[1]) ** 2 <= ((reach + math.sqrt(0.5) * CELL) / CELL) ** 2
    border = np.zeros(shape, dtype=bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    # Pessimistic robot: the footprint (arm at rest), the mecanum diamond, exact cell centres.
    diamond = int(math.floor(step / CELL + 1e-9))  # L1 radius in cells
    half = (int(math.ceil((0.5 * robot.platform_length + 0.5 * CELL) / CELL)),
            int(math.ceil((0.5 * robot.platform_width + 0.5 * CELL) / CELL)))
    # A cell no human ever comes near: beyond the arena by the clips' reach plus the footprint's half-diagonal.
    safe_far = (n_humans_reach + math.hypot(0.5 * robot.platform_length, 0.5 * robot.platform_width)) / CELL
    # Cells whose centre is outside the arena square grown by safe_far (in world coordinates).
    wx = x0 + CELL * ((ii - mid - 0.5) * c - (jj - mid - 0.5) * s)
    wy = y0 + CELL * ((ii - mid - 0.5) * s + (jj - mid - 0.5) * c)
    far = np.maximum(np.abs(wx), np.abs(wy)) > ARENA_HALF_SIZE + safe_far * CELL
    outside = np.maximum(np.abs(wx), np.abs(wy)) > ARENA_HALF_SIZE  # the centre leaves the arena

    optimistic = np.zeros(shape, dtype=bool)
    optimistic[mid, mid] = True
    pessimistic = optimistic.copy()
    in_arena = optimistic.copy()
    certain, avoidable, survived, arena_survived = None, None, 0, 0
    height = robot.platform_height
    for k in range(1, len(samples)):
        humans = samples[k]
        pts = np.concatenate([h.points for h in humans]) if humans else np.zeros((0, 3))
        if certain is None:
            inner = np.concatenate([h.inner for h in humans]) if humans else np.zeros(0)
            dz = np.maximum(0.0, np.maximum(pts[:, 2] - height, -pts[:, 2]))
            inside = dz < inner
            rho = np.sqrt(np.maximum(inner[inside] ** 2 - dz[inside] ** 2, 0.0))
            # cells every point of which collides: half a diagonal off the radius (and _stamp's own)
            blocked = _stamp(shape, to_cells(pts[inside, :2]), (rho + disc_r) / CELL - math.sqrt(0.5), -1.0)
            optimistic = _disc_grow(optimistic, grow) & ~blocked
            if not optimistic.any():
                certain = k
            elif (optimistic & (goal | border)).any():
                certain = -1  # done (or escaped) before any certain contact: not certain
        if avoidable is None or arena_survived == k - 1:
            outer = np.concatenate([h.outer for h in humans]) if humans else np.zeros(0)
            occupied = _stamp(shape, to_cells(pts[:, :2]), (outer + 0.005) / CELL + math.sqrt(0.5), 1.0)
            hit = ndimage.maximum_filter(occupied, size=(2 * half[0] + 1, 2 * half[1] + 1))
        if avoidable is None:
            pessimistic = cross_grow(pessimistic, diamond) & ~hit & ~border
            if not pessimistic.any():
                avoidable = False
            elif (pessimistic & far).any():
                avoidable = True
            survived = k
        if arena_survived == k - 1:
            in_arena = cross_grow(in_arena, diamond) & ~hit & ~outside
            arena_survived = k if in_arena.any() else arena_survived
        if certain is not None and avoidable is not None and arena_survived < k:
            break
    return {"certain_contact_step": certain if certain is not None and certain > 0 else None,
            "avoidable": True if avoidable is None else avoidable, "pessimistic_survived_steps": survived,
            "avoidable_in_arena": arena_survived == len(samples) - 1, "in_arena_survived_steps": arena_survived}


def run_seed(seed: int) -> list[dict]:
    """Both robots of random scenario ``seed``."""
    from envs.world import World

    world_cfg, robot_cfg = WorldConfig(), RobotConfig()
    scenario = make_random_scenario(seed)
    world = World(scenario, world_cfg, robot_cfg)
    try:
        samples = human_samples(world, world_cfg.max_steps, world_cfg.dt)
    finally:
        world.close()
    reach = max((HUMAN_REACH[h.clip] for h in scenario.humans), default=0.0)
    rows = []
    for j, spec in enumerate(scenario.robots):
        out = classify(samples, np.asarray(spec.start), np.asarray(spec.target[3:5]), world_cfg, robot_cfg, reach)
        rows.append({"seed": int(seed), "robot": j, "n_humans": len(scenario.humans), **out})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="test:50")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--compare", nargs="*", default=[], help="evaluate.py rows (JSON list) on the same seeds")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    seeds = parse_seeds(args.seeds)
    with PoolExecutor(args.workers, initializer=quiet_worker) as executor:
        rows = [row for part in executor.imap(run_seed, seeds) for row in part]
    n = len(rows)
    certain = sum(r["certain_contact_step"] is not None for r in rows)
    avoidable = sum(r["avoidable"] for r in rows)
    summary = {"seeds": args.seeds, "robot_episodes": n, "certain_contact": certain, "avoidable": avoidable,
               "best_rate_bounds": [certain / n, 1.0 - avoidable / n], "rows": rows, "agents": {}}
    print(f"{n} robot-episodes: certain contact {certain} ({certain / n:.3f}), provably avoidable {avoidable} "
          f"({avoidable / n:.3f}); best achievable contact rate in [{certain / n:.3f}, {1 - avoidable / n:.3f}]")
    classes = {(r["seed"], r["robot"]): ("certain" if r["certain_contact_step"] is not None
                                         else "avoidable" if r["avoidable"] else "open") for r in rows}
    for path in args.compare:
        for row in json.loads(Path(path).read_text()):
            key = (row["seed"], row["robot"])
            if key not in classes:
                continue
            agent = summary["agents"].setdefault(row["agent"], {c: [0, 0] for c in ("certain", "open", "avoidable")})
            agent[classes[key]][0] += bool(row.get("collision_human", row["collision"]))
            agent[classes[key]][1] += 1
    for agent, split in summary["agents"].items():
        print(f"  {agent}: contacts " + ", ".join(f"{c} {a}/{b}" for c, (a, b) in split.items()))
    out = Path(args.out) if args.out else RESULTS / f"avoidability_{args.seeds.replace(':', '')}.json"
    out.write_text(json.dumps(summary, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
