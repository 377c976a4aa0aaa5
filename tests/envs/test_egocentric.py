"""The egocentric observation (envs.egocentric) against a pair-by-pair computation, and the env option."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import SEGMENT_ENDPOINTS, SEGMENT_OBJECT
from cbf_gym.core.threat import threat_index
from envs.egocentric import FEATURES, SLOTS, THREAT_CAP, egocentric_observation, human_features
from envs.humans import skeleton_segments
from envs.mobile_cbf_v0 import DISTANCE_CAP, parallel_env
from tests.oracles import exact_distance_sq


def _walk(env, steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    for _ in range(steps):
        limits = env.unwrapped.limits
        obs, _, _, _, infos = env.step({a: rng.uniform(-0.5, 0.5, 11) * limits for a in env.agents})
    return obs, infos


def _snapshot(seed: int, steps: int):
    """The world snapshot after ``steps`` random steps of random scenario ``seed`` (the env closed)."""
    env = parallel_env(scenario="random", scenario_seeds=[seed])
    try:
        _, infos = _walk(env, steps, seed)
        return infos["robot_0"]["world"]
    finally:
        env.close()


def _pair_by_pair(snap, i: int) -> np.ndarray:
    """Every (robot segment, human segment) pair in Python loops: the numpy geometry, the exact distance,
    the numpy threat index; the nearest pair per human, humans sorted by distance."""
    state = snap.robots[i]
    kv = state.keypoint_jacobians @ snap.robot_velocity[i]
    cfg = snap.config
    th = state.q[2]
    rot = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th), np.cos(th), 0], [0, 0, 1]])
    rows = []
    for h in range(snap.n_humans):
        best = None
        for j, (a, b) in enumerate(SEGMENT_ENDPOINTS):
            for c, d in skeleton_segments(snap.human_keypoints.shape[1]):
                A, B = state.keypoints[a], state.keypoints[b]
                C, D = snap.human_keypoints[h, c], snap.human_keypoints[h, d]
                exact = float(exact_distance_sq(A, B, C, D)) ** 0.5
                if best is None or exact < best[0] - 1e-12:
                    g = segment_distance(A, B, C, D)
                    p, q = A + g.s * (B - A), C + g.t * (D - C)
                    vr = (1 - g.s) * kv[a] + g.s * kv[b]
                    vh = (1 - g.t) * snap.human_velocity[h, c] + g.t * snap.human_velocity[h, d]
                    best = (exact, j, p, q, vr, vh)
        exact, j, p, q, vr, vh = best
        k = threat_index(p, q, vr, vh, cfg.d_min, cfg.dt).k
        row = np.zeros(FEATURES)
        row[0], row[1] = 1.0, min(exact, DISTANCE_CAP)
        row[2] = np.dot((p - q) / exact, vr - vh)
        row[3] = min(float(k), THREAT_CAP)
        row[4:7], row[7:10] = rot @ (q - p), rot @ vh
        row[10 + SEGMENT_OBJECT[j]] = 1.0
        rows.append((exact, h, row))
    rows.sort(key=lambda r: r[:2])  # by the uncapped distance, ties by human
    out = np.zeros((SLOTS, FEATURES))
    out[:, 1] = DISTANCE_CAP
    for s, (_, _, row) in enumerate(rows[:SLOTS]):
        out[s] = row
    return out


@pytest.mark.parametrize("seed", [3, 11])
def test_human_features_match_a_pair_by_pair_computation(seed):
    snap = _snapshot(seed, 15)
    assert snap.n_humans >= 1
    for i in range(snap.n_robots):
        got, want = human_features(snap, i, DISTANCE_CAP), _pair_by_pair(snap, i)
        np.testing.assert_allclose(got[:, :2], want[:, :2], atol=1e-9)  # flag and exact distance
        np.testing.assert_allclose(got[:, 10:], want[:, 10:])  # the object of the pair
        np.testing.assert_allclose(got, want, atol=1e-6)


def test_features_do_not_depend_on_the_order_of_the_humans():
    snap = _snapshot(5, 10)
    perm = np.random.default_rng(0).permutation(snap.n_humans)
    shuffled = replace(snap, human_keypoints=snap.human_keypoints[perm], human_velocity=snap.human_velocity[perm],
                       valid=snap.valid[perm], age=snap.age[perm])
    np.testing.assert_array_equal(human_features(snap, 1), human_features(shuffled, 1))


def test_lost_tracks_are_left_out_and_empty_slots_are_far():
    snap = _snapshot(5, 3)
    kp = snap.human_keypoints.copy()
    kp[:] = np.nan
    lost = replace(snap, human_keypoints=kp)
    f = human_features(lost, 0)
    assert np.all(f[:, 0] == 0) and np.all(f[:, 1] == DISTANCE_CAP) and np.all(f[:, 2:] == 0)


def test_env_option_builds_the_layout_from_the_default_one():
    ego, key = parallel_env(scenario="random", observation="egocentric"), parallel_env(scenario="random")
    try:
        a, _ = ego.reset(seed=2)
        b, infos = key.reset(seed=2)
        assert ego.observation_space("robot_0").shape == (ego.obs_size,) == a["robot_0"].shape
        assert ego.obs_size == 29 + 10 + SLOTS * FEATURES + 4
        for i, name in enumerate(ego.possible_agents):
            np.testing.assert_array_equal(a[name], egocentric_observation(b[name], infos[name]["world"], i))
    finally:
        ego.close()
        key.close()


def test_env_option_passes_the_checkers():
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test

    import gymnasium as gym

    import cbf_gym  # noqa: F401

    env = parallel_env(scenario="random", observation="egocentric")
    parallel_api_test(env, num_cycles=20)
    single = gym.make("MobileCBF-v0", scenario="random", observation="egocentric")
    check_env(single.unwrapped, skip_render_check=True)
    single.close()


def test_unknown_observation_layout_is_a_value_error():
    with pytest.raises(ValueError, match="observation='pixels'"):
        parallel_env(observation="pixels")
    env = parallel_env(scenario="random", scenario_seeds=[1])
    try:
        _, infos = env.reset(seed=1)
        with pytest.raises(ValueError, match="not the keypoints layout"):
            egocentric_observation(np.zeros(50), infos["robot_0"]["world"], 0)
    finally:
        env.close()
