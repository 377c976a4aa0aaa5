"""Scenarios (cbf_gym/scenarios/): validation, the named scenarios, random ones, the path model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbf_gym.scenarios import (ARENA_HALF_SIZE, SCENARIO_NAMES, TEST_SEEDS, TRAIN_SEEDS, HumanPath, HumanSpec,
                               RobotSpec, Scenario, get_scenario, make_random_scenario, orbit_waypoints)

ROBOT_A = RobotSpec(start=(0.0, 0.0, 0.0), target=(0.0, 0.0, 0.0, 3.0, 0.0, 1.0))
LINE = ((0.0, 0.0), (4.0, 0.0))


# --------------------------------------------------------------------------- validation

@pytest.mark.parametrize("kwargs, field", [
    (dict(start=(0.0, 0.0), target=(0, 0, 0, 1, 1, 1)), "RobotSpec.start"),
    (dict(start=(0.0, 0.0, 0.0, 0.0), target=(0, 0, 0, 1, 1, 1)), "RobotSpec.start"),
    (dict(start=(0.0, math.nan, 0.0), target=(0, 0, 0, 1, 1, 1)), "RobotSpec.start"),
    (dict(start=(0.0, 0.0, 0.0), target=(0, 0, 0, 1, 1)), "RobotSpec.target"),
    (dict(start=(0.0, 0.0, 0.0), target=(0, 0, 0, 1, 1, math.inf)), "RobotSpec.target"),
    (dict(start="abc", target=(0, 0, 0, 1, 1, 1)), "RobotSpec.start"),
])
def test_robot_spec_rejects(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        RobotSpec(**kwargs)


@pytest.mark.parametrize("kwargs, field", [
    (dict(waypoints=((0.0, 0.0),)), r"HumanSpec\.waypoints"),
    (dict(waypoints=()), r"HumanSpec\.waypoints"),
    (dict(waypoints=((0.0, 0.0), (1.0, 0.0), (1.0, 0.0))), r"HumanSpec\.waypoints\[2\].*duplicates"),
    (dict(waypoints=((0.0, 0.0), (1.0, 0.0), (0.0, 0.0)), loop="cycle"), r"HumanSpec\.waypoints\[2\].*first"),
    (dict(waypoints=((0.0, 0.0), (1.0, 0.0, 2.0))), r"HumanSpec\.waypoints\[1\]"),
    (dict(waypoints=((0.0, 0.0), (math.nan, 0.0))), r"HumanSpec\.waypoints\[1\]"),
    (dict(waypoints=LINE, speed=0.0), r"HumanSpec\.speed"),
    (dict(waypoints=LINE, speed=-1.0), r"HumanSpec\.speed"),
    (dict(waypoints=LINE, speed=math.nan), r"HumanSpec\.speed"),
    (dict(waypoints=LINE, speed=math.inf), r"HumanSpec\.speed"),
    (dict(waypoints=LINE, loop="bounce"), r"HumanSpec\.loop.*pingpong.*cycle"),
    (dict(waypoints=LINE, clip="dance"), r"HumanSpec\.clip.*walk.*run"),
    (dict(waypoints=LINE, phase=math.nan), r"HumanSpec\.phase"),
])
def test_human_spec_rejects(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        HumanSpec(**kwargs)


def test_specs_store_tuples_of_floats() -> None:
    human = HumanSpec(waypoints=[[0, 0], np.array([1, 2])], speed=np.float32(1.5), phase=2)
    assert human.waypoints == ((0.0, 0.0), (1.0, 2.0))
    assert all(type(v) is float for w in human.waypoints for v in w)
    assert type(human.speed) is float and type(human.phase) is float
    robot = RobotSpec(start=[1, 2, 3], target=np.arange(6))
    assert robot.start == (1.0, 2.0, 3.0) and robot.target == (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
    scenario = Scenario("s", [robot], [human])
    assert isinstance(scenario.robots, tuple) and isinstance(scenario.humans, tuple)
    assert scenario == Scenario("s", (robot,), (human,)) and hash(scenario) == hash(Scenario("s", (robot,), (human,)))


def test_scenario_needs_a_robot() -> None:
    with pytest.raises(ValueError, match=r"Scenario\.robots"):
        Scenario("empty", [], [])


def test_scenario_rejects_overlapping_robot_starts() -> None:
    near = RobotSpec(start=(0.6, 0.7, 1.0), target=(0, 0, 0, -3, 0, 1))  # 0.92 m from ROBOT_A
    with pytest.raises(ValueError, match=r"Scenario\.robots\[1\]\.start"):
        Scenario("overlap", [ROBOT_A, near])
    apart = RobotSpec(start=(0.0, 1.01, 1.0), target=(0, 0, 0, -3, 0, 1))
    assert len(Scenario("ok", [ROBOT_A, apart]).robots) == 2


def test_scenario_rejects_wrong_types() -> None:
    with pytest.raises(ValueError, match=r"Scenario\.robots\[0\]"):
        Scenario("bad", [(0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match=r"Scenario\.humans\[0\]"):
        Scenario("bad", [ROBOT_A], [LINE])
    with pytest.raises(ValueError, match=r"Scenario\.name"):
        Scenario("", [ROBOT_A])


# --------------------------------------------------------------------------- get_scenario

def test_unknown_name_lists_known_names() -> None:
    with pytest.raises(ValueError) as err:
        get_scenario("nope")
    for name in ("paper", "crossing", "dense", "random", "circle_crossing", "replay"):
        assert name in str(err.value)
    assert set(SCENARIO_NAMES) == {"paper", "crossing", "dense", "random", "circle_crossing", "replay"}


def test_get_scenario_forms() -> None:
    paper = get_scenario("paper")
    assert get_scenario(paper) is paper
    assert get_scenario("paper", seed=5) == paper  # fixed scenarios ignore the seed
    with pytest.raises(ValueError, match="seed"):
        get_scenario("random")
    with pytest.raises(ValueError, match="options"):
        get_scenario("paper", n_robots=3)
    assert get_scenario("random", seed=3, n_robots=3) == make_random_scenario(3, n_robots=3)
    for name in SCENARIO_NAMES:
        if name == "replay":  # needs track files: tests/scenarios/test_replay_scenario.py
            continue
        scenario = get_scenario(name, seed=0)
        assert len(scenario.robots) >= 1 and scenario.name.startswith(name)


# --------------------------------------------------------------------------- the paper's scenario

def test_paper_scenario_matches_the_spec() -> None:
    s = get_scenario("paper")
    assert s.robots[0] == RobotSpec((-3.0, -3.0, math.pi / 2), (0.0, 0.97, 0.0, 3.68, 3.0, 1.0))
    assert s.robots[1] == RobotSpec((3.0, 3.0, -math.pi / 2), (0.0, 0.97, 0.0, -2.32, -3.0, 1.0))
    assert len(s.humans) == 3 and all(h.speed == 1.0 and h.clip == "walk" for h in s.humans)
    h0, h1, h2 = (HumanPath(h) for h in s.humans)

    # Human 0: shuttles between the two target points, starts at (-1.3, -1.98) towards robot 1's end.
    assert s.humans[0].loop == "pingpong"
    assert {tuple(w) for w in s.humans[0].waypoints} == {(3.68, 3.0), (-2.32, -3.0)}
    position, heading, _ = h0.state(0.0)
    np.testing.assert_allclose(position, (-1.3, -1.98), atol=1e-9)
    towards_robot_1_end = np.array([3.68 + 1.3, 3.0 + 1.98])
    np.testing.assert_allclose([math.cos(heading), math.sin(heading)],
                               towards_robot_1_end / np.linalg.norm(towards_robot_1_end), atol=1e-9)
    assert abs(np.linalg.norm(position - (-3.0, -3.0)) - 2.0) < 0.05  # "about 2 m from robot 0"
    ends = h0.position(np.linspace(0, 2 * h0.period, 2001))
    assert np.allclose(ends.min(axis=0), (-2.32, -3.0)) and np.allclose(ends.max(axis=0), (3.68, 3.0))

    # Human 1: orbit of radius 2 m about the origin.
    assert s.humans[1].loop == "cycle"
    radius = np.linalg.norm(h1.position(np.linspace(0, h1.period, 1000)), axis=1)
    assert radius.max() <= 2.0 + 1e-9 and radius.min() >= 2.0 * math.cos(math.pi / len(s.humans[1].waypoints)) - 1e-9
    assert abs(h1.period - 2 * math.pi * 2.0) < 0.05

    # Human 2: back and forth between (3, -3) and (-3, 3), through the origin.
    assert s.humans[2].loop == "pingpong"
    np.testing.assert_allclose(h2.state(0.0)[0], (3.0, -3.0))
    np.testing.assert_allclose(h2.position(h2.length / 2), (0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(h2.position(h2.length), (-3.0, 3.0))


def test_crossing_humans_cross_the_robot_paths_at_right_angles() -> None:
    s = get_scenario("crossing")
    assert len(s.robots) == 2 and len(s.humans) >= 2
    for robot in s.robots:
        start, goal = np.array(robot.start[:2]), np.array(robot.target[3:5])
        direction = (goal - start) / np.linalg.norm(goal - start)
        for human in s.humans:
            a, b = np.array(human.waypoints[0]), np.array(human.waypoints[-1])
            walk = (b - a) / np.linalg.norm(b - a)
            assert abs(walk @ direction) < 0.1  # within ~6 deg of perpendicular
            # the human's segment and the robot's start-goal segment intersect
            m = np.column_stack([b - a, start - goal])
            s_t = np.linalg.solve(m, start - a)
            assert 0 <= s_t[0] <= 1 and 0 <= s_t[1] <= 1


def test_dense_has_eight_humans_and_the_paper_robots() -> None:
    s = get_scenario("dense")
    assert len(s.humans) == 8 and s.robots == get_scenario("paper").robots


# --------------------------------------------------------------------------- random scenarios

def test_seed_ranges_are_disjoint() -> None:
    assert set(TRAIN_SEEDS).isdisjoint(TEST_SEEDS)
    assert len(TRAIN_SEEDS) == 10_000 and len(TEST_SEEDS) == 500


def test_random_is_deterministic_in_the_seed() -> None:
    assert make_random_scenario(17) == make_random_scenario(17)
    assert make_random_scenario(17) != make_random_scenario(18)
    assert make_random_scenario(10_001) == get_scenario("random", seed=10_001)


@pytest.mark.parametrize("seeds", [range(0, 150), range(10_000, 10_150)])
def test_random_scenarios_are_within_ranges(seeds: range) -> None:
    kinds = {"pingpong": 0, "cycle": 0, "walk": 0, "run": 0}
    counts = set()
    for seed in seeds:
        s = make_random_scenario(seed)
        assert len(s.robots) == 2 and 1 <= len(s.humans) <= 8
        counts.add(len(s.humans))
        starts = np.array([r.start[:2] for r in s.robots])
        assert np.linalg.norm(starts[0] - starts[1]) >= 1.0
        for r in s.robots:
            target = np.array(r.target[3:])
            assert np.all(np.abs(target[:2]) <= ARENA_HALF_SIZE) and np.all(np.abs(r.start[:2]) <= ARENA_HALF_SIZE)
            assert 0.6 <= target[2] <= 1.3
            assert 3.0 <= np.linalg.norm(target[:2] - np.array(r.start[:2])) <= 8.0
        for h in s.humans:
            assert 0.5 <= h.speed <= 1.8
            assert (h.clip == "run") == (h.speed > 1.4)
            assert np.all(np.abs(np.array(h.waypoints)) <= ARENA_HALF_SIZE + 1e-9)
            kinds[h.loop] += 1
            kinds[h.clip] += 1
            start = HumanPath(h).position(h.phase)
            assert np.linalg.norm(starts - start, axis=1).min() >= 1.0  # nobody starts on a robot
    assert all(v > 0 for v in kinds.values()) and len(counts) >= 6


@pytest.mark.parametrize("seeds", [range(0, 120), range(10_000, 10_120)])
def test_random_humans_start_d_min_plus_the_margin_from_every_robot_body(seeds: range) -> None:
    """Whole bodies at t = 0, as PyBullet's getClosestPoints sees them (the world's ground truth at reset)."""
    from cbf_gym.config import WorldConfig
    from cbf_gym.scenarios import HUMAN_START_MARGIN
    from envs.world import World

    required = WorldConfig().d_min + HUMAN_START_MARGIN
    world = World(make_random_scenario(seeds[0]))
    try:
        closest = np.inf
        for seed in seeds:
            world.rebuild(make_random_scenario(seed))
            world.reset()
            for i in range(world.n_robots):
                truth = world.ground_truth(i)[0]
                assert truth >= required, f"seed {seed}: robot {i} starts {truth:.3f} m from a human"
                closest = min(closest, truth)
        assert closest < required + 0.3  # the rule binds: some human starts near the limit
    finally:
        world.close()


def test_human_reach_bounds_the_humanoid() -> None:
    """:data:`HUMAN_REACH` bounds how far the humanoid's collision shapes reach horizontally from its path
    position, over a gait cycle of each clip (measured here from PyBullet's shapes and link poses)."""
    import pybullet as p

    from cbf_gym.scenarios import HUMAN_REACH
    from envs.humans import MocapHuman
    from envs.shape_bounds import _inertial_frame, _shape_cores

    client = p.connect(p.DIRECT)
    try:
        for clip, speed in (("walk", 1.0), ("run", 1.6)):
            human = MocapHuman(client, HumanSpec(waypoints=((0.0, 0.0), (30.0, 10.0)), speed=speed, clip=clip))
            cores = {link: _shape_cores(client, human.body, link) for link in human.collision_links}
            reach = 0.0
            for t in np.arange(0.0, 1.5 * human.distance_per_cycle / speed, 0.01):
                human.update(t)
                body = human.body
                for link, shapes in cores.items():
                    position, rotation = _inertial_frame(client, body, link)
                    for vertices, radius in shapes:
                        points = vertices @ rotation.T + position
                        reach = max(reach, float((np.linalg.norm(points[:, :2] - human.position, axis=1)
                                                  + radius).max()))
            assert reach <= HUMAN_REACH[clip] and reach > HUMAN_REACH[clip] - 0.05, (clip, reach)
            human.remove()
    finally:
        p.disconnect(client)


def test_footprint_distance_by_hand() -> None:
    from cbf_gym.scenarios import footprint_distance

    start = (1.0, 2.0, math.pi / 2)  # the 0.8 m length along +y
    assert footprint_distance((1.0, 2.0), start) == 0.0
    assert footprint_distance((1.0, 3.0), start) == pytest.approx(0.6)  # 1.0 - 0.4 ahead
    assert footprint_distance((2.0, 2.0), start) == pytest.approx(0.7)  # 1.0 - 0.3 to the side
    assert footprint_distance((1.9, 3.2), start) == pytest.approx(1.0)  # off the corner (1.3, 2.4) by (0.6, 0.8)


def test_random_scenario_rejects_bad_clearances() -> None:
    for bad in (dict(d_min=-0.1), dict(d_min=math.nan), dict(start_margin=-1.0), dict(start_margin=True)):
        with pytest.raises(ValueError, match="d_min|start_margin"):
            make_random_scenario(3, **bad)
    near = make_random_scenario(3, d_min=0.0, start_margin=0.0)
    assert near.robots == make_random_scenario(3).robots


def test_random_robot_and_human_counts() -> None:
    s = make_random_scenario(5, n_robots=4, n_humans=0)
    assert len(s.robots) == 4 and s.humans == ()
    starts = np.array([r.start[:2] for r in s.robots])
    gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(4, 1)]
    assert gaps.min() >= 1.0
    assert len(make_random_scenario(5, n_humans=8).humans) == 8
    for bad in (dict(seed=-1), dict(seed=1.5), dict(seed=1, n_robots=0), dict(seed=1, n_humans=-2)):
        with pytest.raises(ValueError):
            make_random_scenario(**bad)


def test_human_cap_keeps_the_first_humans_of_the_same_scenario() -> None:
    for seed in range(30):
        full = make_random_scenario(seed)
        for cap in range(0, 10):
            capped = make_random_scenario(seed, human_cap=cap)
            assert capped.robots == full.robots
            assert capped.humans == full.humans[:cap]
            assert (capped == full) == (cap >= len(full.humans))
    assert get_scenario("random", seed=4, human_cap=None) == make_random_scenario(4)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="human_cap"):
            make_random_scenario(3, human_cap=bad)


def test_env_human_cap_applies_from_the_next_reset() -> None:
    from envs.mobile_cbf_v0 import parallel_env

    env = parallel_env(scenario="random", scenario_seeds=[7])
    try:
        env.reset(seed=0)
        full = len(env.scenario.humans)
        assert full >= 2
        env.set_human_cap(1)
        assert len(env.scenario.humans) == full  # not before the reset
        env.reset(seed=0)
        assert len(env.scenario.humans) == len(env.world.scenario.humans) == 1
        env.set_human_cap(None)
        env.reset(seed=0)
        assert len(env.world.scenario.humans) == full
        with pytest.raises(ValueError, match="cap"):
            env.set_human_cap(-3)
    finally:
        env.close()
    fixed = parallel_env(scenario="paper")
    try:
        with pytest.raises(ValueError, match="fixed"):
            fixed.set_human_cap(1)
    finally:
        fixed.close()


# --------------------------------------------------------------------------- the path model

def test_pingpong_turns_around_at_the_ends() -> None:
    path = HumanPath(HumanSpec(waypoints=((0.0, 0.0), (3.0, 0.0), (3.0, 4.0)), loop="pingpong"))
    assert path.length == pytest.approx(7.0) and path.period == pytest.approx(14.0)
    # hand-computed points: along the first leg, the corner, the far end, and back
    for d, expected in ((1.0, (1, 0)), (3.0, (3, 0)), (5.0, (3, 2)), (7.0, (3, 4)), (9.0, (3, 2)),
                        (12.0, (2, 0)), (14.0, (0, 0)), (15.0, (1, 0)), (-1.0, (1, 0))):
        np.testing.assert_allclose(path.position(d), expected, atol=1e-12)
    np.testing.assert_allclose(path.tangent(5.0), (0, 1))
    np.testing.assert_allclose(path.tangent(9.0), (0, -1))
    np.testing.assert_allclose(path.tangent(12.0), (-1, 0))
    delta = np.linspace(0.01, 2.0, 50)
    np.testing.assert_allclose(path.position(7.0 + delta), path.position(7.0 - delta), atol=1e-12)


def test_cycle_closes() -> None:
    square = ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0))
    path = HumanPath(HumanSpec(waypoints=square, loop="cycle"))
    assert path.period == pytest.approx(8.0)
    np.testing.assert_allclose(path.position(7.0), (0, 1), atol=1e-12)  # on the closing edge
    np.testing.assert_allclose(path.tangent(7.0), (0, -1))
    np.testing.assert_allclose(path.position(8.0), (0, 0), atol=1e-12)
    d = np.linspace(-5, 5, 101)
    np.testing.assert_allclose(path.position(d + 8.0), path.position(d), atol=1e-12)
    # continuous across the closing vertex
    np.testing.assert_allclose(path.position(8.0 - 1e-9), path.position(8.0 + 1e-9), atol=1e-8)
    orbit = HumanPath(HumanSpec(waypoints=orbit_waypoints((1.0, -1.0), 1.5, 64), loop="cycle"))
    np.testing.assert_allclose(orbit.position(orbit.period), (2.5, -1.0), atol=1e-12)


@pytest.mark.parametrize("loop, speed", [("pingpong", 0.7), ("cycle", 1.6)])
def test_walks_at_the_configured_speed(loop: str, speed: float) -> None:
    spec = HumanSpec(waypoints=((0.0, 0.0), (4.0, 0.0), (4.0, 3.0)), speed=speed, loop=loop, phase=0.3)
    path = HumanPath(spec)
    dt = 1e-3
    t = np.arange(0.0, 2 * path.period / speed, dt)
    position, heading, distance = path.state(t)
    assert position.shape == (len(t), 2) and heading.shape == distance.shape == t.shape
    np.testing.assert_allclose(distance, 0.3 + speed * t)
    step = np.linalg.norm(np.diff(position, axis=0), axis=1) / dt
    # exact on straight stretches; corners and turnarounds cut a few steps short
    assert np.median(step) == pytest.approx(speed, rel=1e-9)
    assert np.mean(np.abs(step - speed) < 1e-6) > 0.99
    # heading agrees with the direction of motion
    motion = np.diff(position, axis=0)
    straight = np.abs(step - speed) < 1e-6
    unit = motion[straight] / np.linalg.norm(motion[straight], axis=1, keepdims=True)
    np.testing.assert_allclose(unit, np.column_stack([np.cos(heading), np.sin(heading)])[:-1][straight], atol=1e-6)


def test_path_is_vectorised() -> None:
    path = HumanPath(HumanSpec(waypoints=LINE))
    d = np.array([[0.5, 1.0, 7.5], [4.0, 4.5, 8.0]])
    assert path.position(d).shape == (2, 3, 2) and path.tangent(d).shape == (2, 3, 2)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(path.position(d[i, j]), path.position(d)[i, j])
    assert np.allclose(np.linalg.norm(path.tangent(d), axis=-1), 1.0)


def test_heading_turns_gradually_at_corners() -> None:
    path = HumanPath(HumanSpec(waypoints=((0.0, 0.0), (4.0, 0.0), (4.0, -4.0)), loop="pingpong"))
    d = np.linspace(-3.0, 40.0, 4001)
    tangent = path.tangent(d)
    heading = path.heading(d)
    np.testing.assert_allclose(np.column_stack([np.cos(heading), np.sin(heading)]), tangent, atol=1e-12)
    assert np.all((-np.pi < heading) & (heading <= np.pi))
    # hand-derived: a right turn of 90 deg at the corner (4, 0); reversals turn left by 180 deg
    expected = {3.7: 0, 4.0: -45, 4.3: -90, 8.0: 0, 8.25: 90, 12.0: 135, 16.0: -90, 15.75: 180, 16.25: 0}
    for distance, degrees in expected.items():
        got = float(np.degrees(path.heading(distance, turn_distance=0.5)))
        assert abs((got - degrees + 180) % 360 - 180) < 1e-9, distance
    # constant turn rate: never faster than 180 deg per turn_distance
    smooth = np.unwrap(path.heading(d, turn_distance=0.5))
    assert np.abs(np.diff(smooth)).max() <= np.pi * (d[1] - d[0]) / 0.5 + 1e-9
    # away from the corners it is the tangent's direction
    corners = np.array([0.0, 4.0, 8.0, 12.0, 16.0])
    far = np.abs(np.mod(d, 16.0)[:, None] - corners).min(axis=1) > 0.25
    np.testing.assert_allclose(np.cos(path.heading(d, 0.5) - path.heading(d))[far], 1.0)


def test_turn_window_is_clipped_by_short_edges() -> None:
    zigzag = HumanPath(HumanSpec(waypoints=((0.0, 0.0), (0.2, 0.0), (0.2, 0.2), (0.4, 0.2)), loop="pingpong"))
    d = np.linspace(0.0, zigzag.period, 2001)
    heading = np.unwrap(zigzag.heading(d, turn_distance=5.0))
    step = np.abs(np.diff(heading)) / (d[1] - d[0])
    assert step.max() <= np.pi / 0.2 + 1e-6  # a reversal still spreads over its 0.2 m edges
    np.testing.assert_allclose(np.degrees(zigzag.heading(0.3, 5.0)), 90.0)  # mid-edge: the edge's direction


@pytest.mark.parametrize("name", ["paper", "dense"])
def test_scalar_and_vector_states_agree(name: str) -> None:
    rng = np.random.default_rng(1)
    for spec in get_scenario(name).humans:
        path = HumanPath(spec)
        t = rng.uniform(-30.0, 30.0, 200)
        for turn in (0.0, 0.5):
            position, heading, distance = path.state(t, turn)
            for i in range(0, len(t), 7):
                p1, h1, d1 = path.state(float(t[i]), turn)
                np.testing.assert_allclose(p1, position[i], atol=1e-12)
                assert abs(math.remainder(float(h1 - heading[i]), 2 * math.pi)) < 1e-12
                assert d1 == pytest.approx(distance[i])


def test_the_env_draws_random_scenarios_with_its_own_d_min() -> None:
    """One source for D_min: the env's WorldConfig decides how far random humans start from the robots."""
    from cbf_gym.config import WorldConfig
    from envs.mobile_cbf_v0 import parallel_env

    seed = next(s for s in TEST_SEEDS if make_random_scenario(s, d_min=1.5) != make_random_scenario(s))
    for d_min in (0.5, 1.5):
        env = parallel_env(scenario="random", scenario_seeds=[seed], world_config=WorldConfig(d_min=d_min))
        try:
            assert env.scenario == make_random_scenario(seed, d_min=d_min)
            env.reset(seed=0, options={"scenario_seed": seed})
            assert env.world.scenario == make_random_scenario(seed, d_min=d_min)
        finally:
            env.close()


# --------------------------------------------------------------------------- random scenarios, pinned and large

def _fingerprint(scenarios) -> str:
    """SHA-256 of every number and word of the scenarios' robots and humans (floats as ``float.hex``)."""
    import hashlib

    digest = hashlib.sha256()
    for s in scenarios:
        items: list = [s.name]
        for r in s.robots:
            items += [*r.start, *r.target]
        for h in s.humans:
            items += [*(v for w in h.waypoints for v in w), h.speed, h.loop, h.clip, h.phase]
        digest.update(repr([v.hex() if isinstance(v, float) else v for v in items]).encode())
    return digest.hexdigest()


def test_random_scenarios_are_pinned_bit_for_bit() -> None:
    """Seeds 0-199 and 10000-10099 as drawn, and four option sets on seeds 0-19, as the robot placement drew
    them before its rules were factored out of ``_random_robots`` (digest recorded at commit 9506e31)."""
    scenarios = [make_random_scenario(seed) for seed in (*range(200), *range(10_000, 10_100))]
    scenarios += [make_random_scenario(seed, **options) for seed in range(20)
                  for options in (dict(n_robots=3), dict(n_humans=16), dict(human_cap=2),
                                  dict(d_min=0.3, start_margin=0.2))]
    assert _fingerprint(scenarios) == "63ac9f6bc5792f44f46bd18edb3e1374ce89c4892bb05742c1e1981e907400f5"


@pytest.mark.parametrize("n_humans", [16, 32])
def test_random_scenarios_hold_16_or_32_humans(n_humans: int) -> None:
    """``get_scenario("random", n_humans=...)`` (``WorldConfig.n_humans``) places that many, every one inside the
    arena and, whole bodies at t = 0, D_min + HUMAN_START_MARGIN from every robot (footprint and reach)."""
    from cbf_gym.config import WorldConfig
    from cbf_gym.scenarios import HUMAN_REACH, HUMAN_START_MARGIN, footprint_distance

    required = WorldConfig().d_min + HUMAN_START_MARGIN
    for seed in range(40):
        s = get_scenario("random", seed=seed, n_humans=n_humans)
        assert len(s.humans) == n_humans and s.robots == make_random_scenario(seed).robots
        for h in s.humans:
            assert np.all(np.abs(np.array(h.waypoints)) <= ARENA_HALF_SIZE + 1e-9)
            position = HumanPath(h).position(h.phase)
            gap = min(footprint_distance(position, r.start) for r in s.robots) - HUMAN_REACH[h.clip]
            assert gap >= required - 1e-12
