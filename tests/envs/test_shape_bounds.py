"""The ground-truth gate (envs/shape_bounds.py): its bounds hold, and the gated ground truth is the whole-body one.

Eq. (gate) of :mod:`envs.shape_bounds` must never exceed the distance
``getClosestPoints`` reports for a link pair: checked on every link pair
within reach on recorded episodes (humans walking through the robots,
penetrations included) and on random poses (random joint values, bodies
placed close together). A violated bound would let the search skip the
closest pair, so these tests fail before ``info`` could change.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from cbf_gym.config import WorldConfig
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from envs.mobile_cbf_v0 import parallel_env
from envs.shape_bounds import link_pair_bounds, ordered_link_pairs

TRUTH_RANGE = WorldConfig().truth_range


def _through_env(max_steps: int = 60, **world_fields):
    """Two robots, two humans walking through them (contacts and penetrations happen)."""
    robots = (RobotSpec(start=(0.0, 0.0, 0.0), target=(0.0, 0.97, 0.0, 2.0, 1.0, 1.0)),
              RobotSpec(start=(0.0, 1.6, 0.0), target=(0.0, 0.97, 0.0, -2.0, 3.0, 1.0)))
    humans = (HumanSpec(waypoints=((-2.5, 0.0), (2.5, 0.0))),
              HumanSpec(waypoints=((2.0, 1.2), (-2.0, 1.2)), speed=1.3))
    return parallel_env(scenario=Scenario("through", robots, humans),
                        world_config=WorldConfig(max_steps=max_steps, collision_margin=-np.inf, **world_fields))


def _check_bounds(world, slack_checked: list, raised: list | None = None) -> None:
    """Every link pair within reach: reported distance >= its bound, eq. (gate) with eq. (box) of the platform
    links (cutoff inf: nothing skipped); ``raised`` counts the pairs whose bound eq. (box) raised."""
    rf, hf = world._robot_features, world._human_features
    bodies = world.robot_bodies
    for i, body in enumerate(bodies):
        kp, frame = world.states[i].keypoints, world.q[i][:3]
        others = [j for j in range(world.n_robots) if j != i]
        groups = []
        for other_kp, other_bodies, features in ((world._human_now, [h.body for h in world.humans], hf),
                                                 (np.stack([world.states[j].keypoints for j in others]),
                                                  [bodies[j] for j in others], rf)):
            bounds = link_pair_bounds(kp, rf, other_kp, features, np.inf, frame_a=frame)
            if raised is not None:
                raised.append(int(np.sum(bounds > link_pair_bounds(kp, rf, other_kp, features, np.inf))))
            groups.append((bounds, other_bodies, features))
        for bounds, other_bodies, features in groups:
            n_links = len(features.links)
            for (a, col), bound in np.ndenumerate(bounds):
                if not bound < TRUTH_RANGE:
                    continue
                other, link = divmod(col, n_links)
                points = p.getClosestPoints(body, other_bodies[other], TRUTH_RANGE + 1.0,
                                            linkIndexA=rf.links[a], linkIndexB=features.links[link],
                                            physicsClientId=world.client)
                reported = min((pt[8] for pt in points), default=np.inf)
                assert reported >= bound, (i, a, col, reported, bound)
                slack_checked.append(reported - bound)


def test_features_cover_every_link():
    env = parallel_env(scenario="paper")
    try:
        for features in (env.world._robot_features, env.world._human_features):
            assert np.all(np.isfinite(features.deviation)) and np.all(features.deviation > 0)
            assert features.radius == features.deviation.max() < 0.3  # m: a useful bound
            assert features.features.shape[1] == 2 and features.offsets[-1] == features.members.size
        # eq. (box): the platform and the arm's base are rigid in the platform frame, the arm's links are not
        # (and a humanoid has no platform)
        box = env.world._robot_features.box
        np.testing.assert_allclose(box[0], [[-0.4, -0.3, 0.0], [0.4, 0.3, 0.3]], atol=1e-3)  # the 0.8 x 0.6 platform
        assert np.all(np.isfinite(box[:2])) and np.all(np.isnan(box[2:]))
        assert np.all(np.isnan(env.world._human_features.box))
    finally:
        env.close()


def test_the_segment_box_distance_is_the_brute_force_one():
    """:func:`envs.shape_bounds._segment_box_distance` against 20,001 points along the segment (each point's
    distance to the box exactly): never above the least of them, and within 1e-6 m of the minimum (the
    points' spacing aside), for segments through, along, beside and far from the box."""
    from envs.shape_bounds import _segment_box_distance

    rng = np.random.default_rng(4)
    box = np.array([[-0.4, -0.3, 0.0], [0.4, 0.3, 0.3]])
    t = np.linspace(0.0, 1.0, 20001)[:, None]
    for k in range(300):
        a = rng.uniform(-1.2, 1.2, 3)
        b = a + rng.normal(size=3) * rng.choice([0.05, 0.5, 2.0])
        if k % 10 == 0:
            b[rng.integers(3)] = a[rng.integers(3)] if k % 20 else b[0]  # some axis-parallel ones
        points = a + t * (b - a)
        brute = np.linalg.norm(np.maximum(np.maximum(box[0] - points, points - box[1]), 0.0), axis=1).min()
        got = _segment_box_distance(*a, *b, box)
        assert brute - np.linalg.norm(b - a) / 20000 - 1e-6 <= got <= brute + 1e-12, (k, got, brute)


def test_bounds_hold_on_recorded_episodes():
    env = _through_env()
    gaps: list = []
    raised: list = []
    rng = np.random.default_rng(0)
    try:
        for episode in range(2):
            env.reset(seed=episode)
            while env.agents:
                env.step({a: rng.uniform(-1, 1, 11) * env.limits for a in env.agents})
                if env.world.step_count % 3 == 0:
                    _check_bounds(env.world, gaps, raised)
    finally:
        env.close()
    assert len(gaps) > 500 and min(gaps) < 0.3  # many pairs checked, some of them close to their bound
    assert sum(raised) > 100  # eq. (box) raised many bounds


def test_bounds_hold_on_random_poses():
    """Random joint values (arms, humanoid joints), bodies within a metre or two of each other."""
    env = _through_env()
    world = env.world
    rng = np.random.default_rng(1)
    gaps: list = []
    try:
        env.reset(seed=0)
        for _ in range(12):
            qs = [world._random_robot_pose(j, rng) for j in range(world.n_robots)]
            qs[1][:2] = qs[0][:2] + rng.uniform(-1.5, 1.5, 2)  # robots close together
            world.q = np.stack(qs)
            world.states = tuple(world.model.forward(q) for q in world.q)
            world._robot_posed = [False] * world.n_robots
            keypoints = []
            for human in world.humans:
                human._random_pose(rng)
                base = np.concatenate([world.q[0][:2] + rng.uniform(-1.2, 1.2, 2), [rng.uniform(0.2, 1.2)]])
                _, orientation = p.getBasePositionAndOrientation(human._body, physicsClientId=world.client)
                p.resetBasePositionAndOrientation(human._body, base.tolist(), orientation,
                                                  physicsClientId=world.client)
                keypoints.append(human._read_keypoints())
            world._human_now = np.stack(keypoints)
            for human in world.humans:
                human._posed = True  # stay in the random pose for the queries
            _check_bounds(world, gaps)
    finally:
        env.close()
    assert len(gaps) > 500 and min(gaps) < 0.3


@pytest.mark.parametrize("truth_range", [TRUTH_RANGE, WorldConfig().d_min])
def test_gated_ground_truth_is_the_whole_body_query(truth_range):
    """Every step of an episode driven through the humans: the branch and bound equals whole-body queries up
    to the world's truth range, the evaluation's 3 m and training's D_min (every contact and every distance
    below D_min exact, nothing farther than the range reported)."""
    env = _through_env(max_steps=80, truth_range=truth_range)
    world = env.world

    def whole_body(a: int, b: int) -> float:
        return min((pt[8] for pt in p.getClosestPoints(a, b, truth_range, physicsClientId=world.client)),
                   default=np.inf)

    rng = np.random.default_rng(2)
    seen = set()
    try:
        env.reset(seed=0)
        while env.agents:
            env.step({a: rng.uniform(-1, 1, 11) * env.limits for a in env.agents})
            truths = []
            # The gate's first pass takes each robot's last distance as its guess (World._nearest): the answer
            # is the same with the step's own guesses, with guesses too small for every pair (-inf: the
            # second pass lists them all) and with 0 (a first pass out to 0.5 m).
            for guess in (None, -np.inf, 0.0):
                if guess is not None:
                    for g in world._truth_guess:
                        g[:] = guess
                truths.append([world.ground_truth(i) for i in range(world.n_robots)])
            bodies = world.robot_bodies
            for i, body in enumerate(bodies):
                expected = (min(whole_body(body, h.body) for h in world.humans),
                            min(whole_body(body, o) for j, o in enumerate(bodies) if j != i))
                for truth in truths:
                    assert truth[i] == expected
                truth = truths[0]
                seen.update("neg" if t < 0 else "inf" if t == np.inf else "pos" for t in truth[i])
    finally:
        env.close()
    assert seen == {"neg", "pos", "inf"} or seen >= {"neg", "pos"}


@pytest.mark.parametrize("cutoff", [0.5, np.inf])
def test_far_bodies_are_cut_off(cutoff):
    env = parallel_env(scenario="paper")
    try:
        world = env.world
        env.reset(seed=0)
        kp = world.states[0].keypoints
        far = world._human_now + np.array([50.0, 0.0, 0.0])
        bounds = link_pair_bounds(kp, world._robot_features, far, world._human_features, cutoff)
        assert np.all(bounds > 45.0) if cutoff == np.inf else np.all(bounds == np.inf)
    finally:
        env.close()


def _ordered_by_numpy(bounds: np.ndarray, bodies: list[int], n_links: int, cutoff: float):
    """The reference of ordered_link_pairs for one robot: the pairs below ``cutoff``, stable-sorted by bound."""
    flat = bounds.ravel()
    keep = np.flatnonzero(flat < cutoff)
    order = keep[np.argsort(flat[keep], kind="stable")]
    link_a, column = np.divmod(order, bounds.shape[1])
    other, link_b = np.divmod(column, n_links)
    return np.stack([link_a, np.asarray(bodies, dtype=np.int64)[other], link_b], axis=1).reshape(-1, 3), flat[order]


@pytest.mark.parametrize("cutoff", [TRUTH_RANGE + 0.01, 0.3, np.inf])
def test_ordered_link_pairs_match_the_bounds_sorted_by_numpy(cutoff):
    """The compiled listing against :func:`link_pair_bounds` without a cutoff (nothing cut off), filtered and
    sorted by numpy, robot by robot, on an episode through the humans; the robots listed against three
    robots (the two and a copy of robot 0 moved by 0.4 m), each left out of its own list."""
    env = _through_env(max_steps=40)
    world = env.world
    rf, hf = world._robot_features, world._human_features
    rng = np.random.default_rng(5)
    listed = 0
    try:
        env.reset(seed=0)
        while env.agents:
            env.step({a: rng.uniform(-1, 1, 11) * env.limits for a in env.agents})
            kp = np.stack([s.keypoints for s in world.states])
            robots_kp = np.concatenate([kp, kp[:1] + np.array([0.4, 0.0, 0.0])])
            for query in (np.array([0, 1]), np.array([1]), np.array([2, 0])):
                for others, features, same in ((world._human_now, hf, False), (robots_kp, rf, True)):
                    start, pairs, bounds = ordered_link_pairs(query, robots_kp, rf, others, features, same, cutoff)
                    assert start[0] == 0 and start[-1] == len(pairs) == len(bounds)
                    for k, i in enumerate(query):
                        bodies = [j for j in range(len(others)) if not (same and j == i)]
                        want_pairs, want_bounds = _ordered_by_numpy(
                            link_pair_bounds(robots_kp[i], rf, others[bodies], features, np.inf), bodies,
                            len(features.links), cutoff)
                        np.testing.assert_array_equal(pairs[start[k]:start[k + 1]], want_pairs)
                        np.testing.assert_array_equal(bounds[start[k]:start[k + 1]], want_bounds)
                        listed += len(want_pairs)
    finally:
        env.close()
    assert listed > 100


@pytest.mark.parametrize("cutoff", [0.3, 1.0])
def test_a_cutoff_changes_no_bound_within_reach(cutoff):
    """With a cutoff, the bounds below it are those computed without one (every feature distance exact) and
    the others are inf: the far bodies and the far feature pairs skipped are out of reach."""
    env = _through_env(max_steps=40)
    world = env.world
    rf, hf = world._robot_features, world._human_features
    rng = np.random.default_rng(6)
    within = beyond = 0
    try:
        env.reset(seed=0)
        while env.agents:
            env.step({a: rng.uniform(-1, 1, 11) * env.limits for a in env.agents})
            for i in range(world.n_robots):
                kp = world.states[i].keypoints
                others = np.stack([s.keypoints for j, s in enumerate(world.states) if j != i])
                for bodies, features in ((world._human_now, hf), (others, rf)):
                    exact = link_pair_bounds(kp, rf, bodies, features, np.inf)
                    cut = link_pair_bounds(kp, rf, bodies, features, cutoff)
                    near = exact < cutoff
                    np.testing.assert_array_equal(cut[near], exact[near])
                    assert np.all(cut[~near] == np.inf)
                    within, beyond = within + near.sum(), beyond + (~near & (exact < np.inf)).sum()
    finally:
        env.close()
    assert within > 50 and beyond > 500, (within, beyond)
