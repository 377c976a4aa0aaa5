"""The world's shortcuts (the env-throughput work, ``docs/benchmarks.md``) give what the direct computations give.

The world poses PyBullet bodies only when something reads them, poses its
humans together (one compiled call per clip), builds a snapshot's
obstacle sets once, and the shields' tracker skips its bookkeeping when
everything was observed. Each test compares a shortcut with the direct route
it replaces: PyBullet queried afresh, the checked ``ObstacleSet`` constructor,
the tracker's general update.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from cbf_gym.config import WorldConfig
from cbf_gym.core.obstacles import ObstacleSet
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from cbf_gym.shield.tracking import HumanTracker, TrackedWorld
from envs.humans import KEYPOINT_NAMES
from envs.mobile_cbf_v0 import parallel_env
from envs.world import WorldSnapshot

K = len(KEYPOINT_NAMES)

def _random_actions(env, rng):
    limits = env.limits
    return {a: rng.uniform(-1.0, 1.0, limits.size) * limits for a in env.agents}


@pytest.fixture()
def env():
    e = parallel_env(scenario="paper", world_config=WorldConfig(max_steps=40))
    yield e
    e.close()


def _fresh_keypoints(human) -> np.ndarray:
    """Keypoints read from PyBullet afresh (the humanoid posed at its last update)."""
    body = human.body
    states = p.getLinkStates(body, human._keypoint_links, computeForwardKinematics=1, physicsClientId=human.client)
    points = np.array([s[4] for s in states])
    neck = states[3]
    points[3] = p.multiplyTransforms(neck[4], neck[5], human._head_offset, (0.0, 0.0, 0.0, 1.0))[0]
    for toe, offset in zip((16, 17), human._toe_offset):  # with feet=True
        points[toe] = p.multiplyTransforms(states[toe][4], states[toe][5], offset, (0.0, 0.0, 0.0, 1.0))[0]
    return points


def test_keypoints_equal_pybullet_read_afresh(env):
    """Two episodes: the keypoints (the humanoid's own forward kinematics, float64) equal PyBullet's link frames
    read afresh (float32 internals) to 1e-6 m."""
    rng = np.random.default_rng(0)
    for episode in range(2):
        env.reset(seed=episode)
        for _ in range(15):
            env.step(_random_actions(env, rng))
            for human in env.world.humans:
                kept = human.keypoints()
                np.testing.assert_allclose(kept, _fresh_keypoints(human), rtol=0, atol=1e-6)
                assert not kept.flags.writeable
            if not env.agents:
                break


def test_robot_bodies_are_posed_when_read(env):
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        env.step(_random_actions(env, rng))
    world = env.world
    for body, q in zip(world.robot_bodies, world.q):
        joints = [s[0] for s in p.getJointStates(body, list(world.robot_joints), physicsClientId=world.client)]
        assert np.array_equal(joints, q)


def test_lazy_ground_truth_equals_the_whole_body_query():
    """Ground truth computed before anything is posed, against whole-body queries on the posed bodies."""
    robots = (RobotSpec(start=(0.0, 0.0, 0.0), target=(0.0, 0.97, 0.0, 2.0, 1.0, 1.0)),
              RobotSpec(start=(0.0, 2.5, 0.0), target=(0.0, 0.97, 0.0, -2.0, 3.0, 1.0)))
    humans = (HumanSpec(waypoints=((-2.5, 0.0), (2.5, 0.0))),
              HumanSpec(waypoints=((2.0, 2.2), (-2.0, 2.2)), speed=1.3))
    env = parallel_env(scenario=Scenario("through", robots, humans),
                       world_config=WorldConfig(max_steps=100, collision_margin=-np.inf))
    world = env.world

    def whole_body(a: int, b: int) -> float:
        return min((pt[8] for pt in p.getClosestPoints(a, b, 3.0, physicsClientId=world.client)), default=np.inf)

    try:
        for episode in range(2):  # the second replays kept human poses
            env.reset(seed=episode)
            for _ in range(30):
                env.step({a: np.zeros(11) for a in env.agents})
                truth = [world.ground_truth(i) for i in range(world.n_robots)]  # before anything reads the bodies
                bodies = world.robot_bodies
                for i, body in enumerate(bodies):
                    expected = (min(whole_body(body, h.body) for h in world.humans),
                                min(whole_body(body, o) for j, o in enumerate(bodies) if j != i))
                    assert truth[i] == expected
    finally:
        env.close()


def test_humans_posed_together_equal_each_posed_alone():
    """The world poses its humans together (:class:`envs.humans.HumanPoses`, walk and run clips in one world);
    each human's keypoints equal its pose computed alone: its path's state from numpy (:meth:`HumanPath.state` at
    an array of times, the oracle of the compiled one), its clip's pose and the humanoid's forward kinematics."""
    from envs.humans import STRIDE_SPEED, humanoid_keypoints

    env = parallel_env(scenario="random", scenario_seeds=[3], world_config=WorldConfig(max_steps=30))
    try:
        env.reset(seed=0)
        world = env.world
        assert len({h.clip.name for h in world.humans}) == 2  # both clips, posed in two groups
        rng = np.random.default_rng(4)
        for _ in range(25):
            env.step(_random_actions(env, rng))
            for human, got in zip(world.humans, env.world._human_now):
                position, heading, distance = human.path.state(np.array([world.time]), human.turn_distance)
                poses = human.clip.poses(distance / human.distance_per_cycle, heading, position[:, 0], position[:, 1],
                                         np.array([human.spec.speed / STRIDE_SPEED]), human._length_scale)
                alone = humanoid_keypoints(*human.kinematics.arrays, *(a[0] for a in poses))
                np.testing.assert_allclose(got, alone, rtol=0, atol=1e-12)
                np.testing.assert_array_equal(got, human.keypoints())
    finally:
        env.close()


def test_snapshot_obstacles_equal_the_checked_construction(env):
    env.reset(seed=0)
    snap = env.step(_random_actions(env, np.random.default_rng(2)))[4]["robot_0"]["world"]
    for i in range(snap.n_robots):
        got = snap.obstacles(i)
        assert snap.obstacles(i) is got  # built once per snapshot
        assert not got.c.flags.writeable
        # The direct construction: every human segment, then the other robot's, checked by ObstacleSet.
        kp, vel = snap.human_keypoints, snap.human_velocity
        from envs.humans import skeleton_segments
        from envs.world import _R_A, _R_B

        _H_A, _H_B = skeleton_segments(kp.shape[1]).T
        h = snap.n_humans
        parts = [ObstacleSet(kp[:, _H_A].reshape(-1, 3), kp[:, _H_B].reshape(-1, 3), vel[:, _H_A].reshape(-1, 3),
                             vel[:, _H_B].reshape(-1, 3), np.repeat(np.arange(h), _H_A.size), np.zeros(_H_A.size * h, dtype=int))]
        for j, state in enumerate(snap.robots):
            if j != i:
                kv = state.keypoint_jacobians @ snap.robot_velocity[j]
                parts.append(ObstacleSet(state.keypoints[_R_A], state.keypoints[_R_B], kv[_R_A], kv[_R_B],
                                         np.full(7, h), np.ones(7, dtype=int)))
        for name in ("c", "d", "vc", "vd", "body", "kind", "margin", "margin_rate"):
            expected = np.concatenate([getattr(s, name) for s in parts])
            assert np.array_equal(getattr(got, name), expected) and getattr(got, name).dtype == expected.dtype


def test_concatenate_of_one_set_is_the_set():
    z = np.zeros((2, 3))
    one = ObstacleSet(z, z + 1.0, z, z, np.array([0, 0]), np.array([0, 0]))
    assert ObstacleSet.concatenate([one]) is one
    assert ObstacleSet.concatenate([ObstacleSet.empty(), one]) is one


def test_stale_snapshot_margins_are_still_checked():
    snap = WorldSnapshot(0, 0.0, 0.1, (), np.zeros((0, 4, 4)), np.zeros((0, 11)), np.zeros((1, K, 3)),
                         np.zeros((1, K, 3)), age=np.full((1, K), -1.0))
    with pytest.raises(ValueError, match="margin"):
        snap.human_obstacles(lost_track_speed=2.0)


def test_tracker_fast_path_matches_the_general_update():
    """TrackedWorld's all-observed shortcut leaves the tracker where HumanTracker.update would."""
    rng = np.random.default_rng(4)
    fast, general = TrackedWorld(2.0, 1.0), HumanTracker(2.0, 1.0)

    def snapshot(t: float, kp: np.ndarray, valid: np.ndarray) -> WorldSnapshot:
        return WorldSnapshot(int(round(t / 0.1)), t, 0.1, (), np.zeros((0, 4, 4)), np.zeros((0, 11)), kp,
                             np.zeros_like(kp), valid)

    for step in range(12):
        t = 0.1 * step
        kp = rng.normal(size=(2, K, 3))
        valid = np.ones((2, K), dtype=bool)
        if step in (5, 6, 9):  # a dropout: the general path on both
            valid[1, 3:7] = False
        view, report = fast(snapshot(t, kp, valid))
        tracks = general.update(t, kp, np.zeros_like(kp), valid)
        assert report == {"lost_tracks": tracks.n_stale, "unknown_humans": int(np.count_nonzero(~tracks.known)),
                          "max_track_age": tracks.max_age}
        np.testing.assert_array_equal(view.human_keypoints, tracks.keypoints)
        np.testing.assert_array_equal(view.age, tracks.age)
        np.testing.assert_array_equal(fast.tracker._keypoints, general._keypoints)
        np.testing.assert_array_equal(fast.tracker._last_seen, general._last_seen)


def _episode(env, seed: int, steps: int = 25) -> list:
    """Observations, rewards and ground truth of ``steps`` steps of a fixed action sequence."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed, options={"scenario_seed": seed})
    record = [np.concatenate([obs[a] for a in sorted(obs)])]
    for _ in range(steps):
        if not env.agents:
            break
        obs, rewards, _, _, infos = env.step({a: 0.5 * rng.uniform(-1, 1, 11) * env.limits for a in env.agents})
        record.append(np.concatenate([obs[a] for a in sorted(obs)]))
        record.append(np.array([[rewards[a], infos[a]["min_distance_truth"], infos[a]["min_distance_robot_truth"]]
                                for a in sorted(rewards)]))
    return record


def test_rebuilt_worlds_keep_their_robot_bodies_and_equal_fresh_ones():
    """A new random scenario re-poses the robot bodies instead of reloading them (PyBullet keeps ~1.5 MB of
    every removed robot) and hands the humanoids on to its humans, and the episode is bit for bit that of a
    world built for the scenario."""
    reused = parallel_env(scenario="random", scenario_seeds=[0])
    try:
        reused.reset(seed=0, options={"scenario_seed": 0})
        robots = list(reused.world.robot_bodies)
        most = len(reused.scenario.humans)
        humanoids = {h._body for h in reused.world.all_humans}
        for seed in (5, 17, 10_002, 3):
            episode = _episode(reused, seed)
            assert reused.world.robot_bodies == robots  # the same bodies, re-posed
            now = {h._body for h in reused.world.all_humans}
            assert len(now) == len(reused.scenario.humans)
            assert now <= humanoids or humanoids <= now  # the earlier humanoids reused, only the missing loaded
            humanoids |= now
            most = max(most, len(now))
            assert p.getNumBodies(physicsClientId=reused.world.client) == 2 + most + 1
            fresh = parallel_env(scenario="random", scenario_seeds=[seed])
            try:
                expected = _episode(fresh, seed)
            finally:
                fresh.close()
            assert len(episode) == len(expected)
            for got, want in zip(episode, expected):
                np.testing.assert_array_equal(got, want)
    finally:
        reused.close()
