"""Scenario ``replay`` (cbf_gym/scenarios/replay.py) on track files built here: determinism, encounters against a
brute-force count, clear starts (by the footprint rule and by PyBullet's ground truth), the nearest humans
within the cap, the placement in the arena and across the flow, and bad input."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from cbf_gym.config import WorldConfig
from cbf_gym.scenarios import (ARENA_HALF_SIZE, HUMAN_REACH, SCENARIO_NAMES, ReplayHuman, ReplayInfo,
                               cached_recording, footprint_distance, get_scenario, make_replay_scenario,
                               read_tracks)

DT = WorldConfig().dt
DURATION = 30.0
TIMES = [k * DT for k in range(301)]  # the control times of a 30 s episode, written out


def _write(path, rows) -> None:
    path.write_text("".join(f"{f}\t{i}\t{x:.4f}\t{y:.4f}\n" for f, i, x, y in rows))


def _flow(tmp_path, name="flow.txt"):
    """60 s (frames 0..1500, 0.4 s apart). Pedestrians 1-10 walk 30 s along x at 1 m/s on lanes y = -2.25..2.25
    (odd ids towards -x, even towards +x), starting 3.2 s apart; 99 stands 40 m off, at (0, 40), all along."""
    rows = []
    for k in range(1, 11):
        y, sign, first = 0.5 * (k - 5.5), (1 if k % 2 == 0 else -1), 8 * (k - 1)
        rows += [(10 * (first + n), k, sign * (-15.0 + 0.4 * n), y) for n in range(76)]  # 75 steps: 30 s
    rows += [(10 * n, 99, 0.0, 40.0) for n in range(151)]
    path = tmp_path / name
    _write(path, rows)
    return path


def _pair(tmp_path):
    """Two pedestrians for 40 s: 1 walks across the scene through (0, 0) at 1 m/s, 2 stands 30 m away."""
    rows = [(10 * n, 1, -20.0 + 0.4 * n, 0.3 * math.sin(0.1 * n)) for n in range(101)]
    rows += [(10 * n, 2, 0.0, 30.0) for n in range(101)]
    path = tmp_path / "pair.txt"
    _write(path, rows)
    return path


# --------------------------------------------------------------------------- independent references

def _arena(human: ReplayHuman, t: float) -> np.ndarray | None:
    """The pedestrian's position in the arena at episode time t by its own path, None when absent."""
    path = human.path()
    return path.state(t)[0] if path.present(t) else None


def _segment(point, a, b) -> float:
    """Distance of a point to the segment [a, b]: to the nearer end, or perpendicular where its foot is on it."""
    (px, py), (ax, ay), (bx, by) = point, a, b
    dx, dy = bx - ax, by - ay
    ends = min(math.hypot(px - ax, py - ay), math.hypot(px - bx, py - by))
    length2 = dx * dx + dy * dy
    if length2 == 0.0:
        return ends
    foot = ((px - ax) * dx + (py - ay) * dy) / length2
    if 0.0 < foot < 1.0:
        return abs((px - ax) * dy - (py - ay) * dx) / math.sqrt(length2)
    return ends


def _brute_encounters(scenario) -> list[int]:
    """Per robot, the humans of the scene within 2 m of the part of its way within 1 m/s x t of its start, at some
    control time at which they are present."""
    counts = []
    for robot in scenario.robots:
        start, goal = robot.start[:2], robot.target[3:5]
        length = math.dist(start, goal)
        count = 0
        for human in scenario.humans:
            for t in TIMES:
                p = _arena(human, t)
                if p is None:
                    continue
                s = min(1.0 * t, length) / length
                reach = (start[0] + s * (goal[0] - start[0]), start[1] + s * (goal[1] - start[1]))
                if _segment(p, start, reach) <= 2.0:
                    count += 1
                    break
        counts.append(count)
    return counts


def _nearness(scenario, recording) -> dict[int, float]:
    """Every pedestrian's least distance over the window to any robot's whole way (inf: never present)."""
    info = scenario.info
    out = {}
    for track in recording.pedestrians:
        human = ReplayHuman(track, t0=info.t0, origin=info.origin, rotation=info.rotation)
        best = math.inf
        for t in TIMES:
            p = _arena(human, t)
            if p is not None:
                best = min(best, min(_segment(p, r.start[:2], r.target[3:5]) for r in scenario.robots))
        out[track.id] = best
    return out


# --------------------------------------------------------------------------- tests

def test_the_same_seed_gives_the_same_scenario_and_seeds_differ(tmp_path):
    recording = read_tracks(_flow(tmp_path))
    a, b = make_replay_scenario(4, [recording]), make_replay_scenario(4, [recording])
    assert a == b and hash(a) == hash(b) and a.name == b.name and a.info == b.info
    assert len({make_replay_scenario(seed, [recording]).robots for seed in range(8)}) == 8
    assert make_replay_scenario(4, [recording]) != make_replay_scenario(5, [recording])
    path = _flow(tmp_path, "again.txt")
    assert get_scenario("replay", seed=4, tracks=[path]) == get_scenario("replay", seed=4, tracks=str(path))
    info = a.info
    assert isinstance(info, ReplayInfo) and info.recording == "flow.txt" and info.seed == 4
    assert a.name == f"replay-flow-t{info.t0:.1f}-seed4" and info.window == (info.t0, info.t0 + DURATION)
    assert 0.0 <= info.t0 <= 60.0 - DURATION and info.t0 / 0.4 == pytest.approx(round(info.t0 / 0.4))


@pytest.mark.parametrize("build", [_pair, _flow])
def test_every_scenario_has_an_encounter_and_the_count_is_the_brute_force_one(tmp_path, build):
    recording = read_tracks(build(tmp_path))
    totals = []
    for seed in range(12):
        scenario = make_replay_scenario(seed, [recording])
        counts = _brute_encounters(scenario)
        assert list(scenario.info.robot_encounters) == counts, seed
        assert scenario.info.encounters == sum(counts) >= 1
        totals.append(sum(counts))
    if build is _pair:  # the standing pedestrian 30 m off is never in the scene: one walker, each robot met once
        assert all(h.id == 1 for s in range(12) for h in make_replay_scenario(s, [recording]).humans)
        assert set(totals) <= {1, 2}
    else:
        assert max(totals) > 2


def test_the_humans_are_the_nearest_to_the_ways_within_the_cap(tmp_path):
    recording = read_tracks(_flow(tmp_path))
    capped = 0
    for seed in range(10):
        scenario = make_replay_scenario(seed, [recording], max_humans=4)
        near = _nearness(scenario, recording)
        ranked = sorted((d, i) for i, d in near.items() if d <= 5.0)
        expected = sorted(i for _, i in ranked[:4])
        ids = [h.id for h in scenario.humans]
        assert ids == expected, seed
        assert scenario.info.nearby == len(ranked) and 99 not in ids
        capped += len(ranked) > 4
        for human in scenario.humans:
            assert (human.t0, human.origin, human.rotation) == (scenario.info.t0, scenario.info.origin,
                                                                 scenario.info.rotation)
    assert capped  # the cap binds


def test_no_pedestrian_starts_within_d_min_plus_the_margin(tmp_path):
    """By the footprint rule, on a dense flow (lanes 0.5 m apart) where it binds."""
    recording = read_tracks(_flow(tmp_path))
    d_min, margin = 0.5, 0.5
    retried = 0
    for seed in range(30):
        scenario = make_replay_scenario(seed, [recording], d_min=d_min, start_margin=margin)
        retried += scenario.info.tries > 1
        for human in scenario.humans:
            p = _arena(human, 0.0)
            if p is not None:
                for robot in scenario.robots:
                    assert footprint_distance(p, robot.start) - HUMAN_REACH["walk"] >= d_min + margin
    assert retried  # some seeds had a pedestrian at a start and were drawn again


def test_the_world_sees_clear_starts_and_leaves_nobody_out_at_reset(tmp_path):
    """PyBullet's ground truth at reset, whole bodies: every robot at least D_min + entry_margin from every
    pedestrian present, none of them suppressed."""
    from envs.world import World

    config = WorldConfig()
    recording = read_tracks(_flow(tmp_path))
    scenarios = [make_replay_scenario(seed, [recording]) for seed in range(6)]
    world = World(scenarios[0], config)
    try:
        for scenario in scenarios:
            world.rebuild(scenario)
            world.reset()
            assert world.suppressed_entries == 0
            present = [h.id for h in scenario.humans if h.path().present(0.0)]
            assert sorted(world.human_ids.tolist()) == present
            for i in range(world.n_robots):
                assert world.ground_truth(i)[0] >= config.d_min + config.entry_margin
    finally:
        world.close()


def test_the_placement_stays_in_the_arena_and_crosses_the_flow(tmp_path):
    recording = read_tracks(_flow(tmp_path))
    for seed in range(40):
        scenario = make_replay_scenario(seed, [recording], n_robots=2 + seed % 2)
        info = scenario.info
        # the lanes run along the recording's x; in the arena, x turned by the rotation
        flow = np.array([math.cos(info.rotation), math.sin(info.rotation)])
        assert abs(abs(flow @ np.array(info.flow_axis)) - 1.0) < 1e-6
        starts = np.array([r.start[:2] for r in scenario.robots])
        for robot in scenario.robots:
            start, goal = np.array(robot.start[:2]), np.array(robot.target[3:5])
            assert np.all(np.abs(start) <= ARENA_HALF_SIZE - 0.5) and np.all(np.abs(goal) <= ARENA_HALF_SIZE - 0.5)
            way = goal - start
            assert 3.0 <= np.linalg.norm(way) <= 8.0 and 0.6 <= robot.target[5] <= 1.3
            angle = math.degrees(math.acos(abs(way @ flow) / np.linalg.norm(way)))
            assert angle >= 60.0 - 1e-9  # 90 +- 30 degrees to the flow
            # it meets the flow's axis through the arena origin 0.25-0.75 of the way along, 2.5 m from the origin
            normal = np.array([-flow[1], flow[0]])
            share = -(start @ normal) / (way @ normal)
            assert 0.25 - 1e-9 <= share <= 0.75 + 1e-9
            assert abs((start + share * way) @ flow) <= 2.5 + 1e-9
        gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(len(starts), 1)]
        assert gaps.min() >= 1.5


def test_bad_input_raises_naming_it(tmp_path):
    recording = read_tracks(_flow(tmp_path))
    with pytest.raises(ValueError, match="recordings"):
        make_replay_scenario(0, [])
    with pytest.raises(ValueError, match="recordings"):
        get_scenario("replay", seed=0, tracks=[])
    missing = tmp_path / "nowhere.txt"
    with pytest.raises(ValueError, match="nowhere.txt"):
        get_scenario("replay", seed=0, tracks=[missing])
    with pytest.raises(ValueError, match="flow.txt.*60.0 s.*90.0 s"):
        make_replay_scenario(0, [recording], duration=90.0)
    with pytest.raises(ValueError, match="seed"):
        get_scenario("replay", tracks=[tmp_path / "flow.txt"])
    with pytest.raises(ValueError, match="both"):
        get_scenario("replay", seed=0, recordings=[recording], tracks=[tmp_path / "flow.txt"])
    with pytest.raises(ValueError, match="neither"):
        get_scenario("replay", seed=0)
    for bad in (dict(seed=-1), dict(max_humans=0), dict(n_robots=0), dict(d_min=-0.1), dict(duration=0.0)):
        options = dict(seed=0, recordings=[recording]) | bad
        with pytest.raises(ValueError, match=next(iter(bad))):
            make_replay_scenario(**options)
    assert "replay" in SCENARIO_NAMES


def test_no_clear_start_in_the_tries_raises_naming_the_recording(tmp_path):
    """A pedestrian who stands at the crossing point all along is in every scene at t = 0; no start lies 20 m
    beyond D_min from it inside the arena."""
    path = tmp_path / "stand.txt"
    _write(path, [(10 * n, 1, 3.0, 4.0) for n in range(101)])
    with pytest.raises(ValueError, match="stand.txt.*in 5 tries"):
        get_scenario("replay", seed=0, tracks=[path], start_margin=20.0, max_tries=5)
    assert get_scenario("replay", seed=0, tracks=[path]).info.encounters >= 1  # the margin alone stood in the way


def test_a_track_file_is_read_once_while_unchanged(tmp_path):
    path = _flow(tmp_path)
    first = cached_recording(path)
    assert cached_recording(tmp_path / "." / "flow.txt") is first
    _write(path, [(0, 1, 0.0, 0.0), (10, 1, 0.4, 0.0)])
    os.utime(path, ns=(1, 1))
    again = cached_recording(path)
    assert again is not first and [p.id for p in again.pedestrians] == [1]
