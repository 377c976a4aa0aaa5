"""Recorded pedestrians in the world: they follow their tracks, come and go with stable identities, stand when
they stand, and never appear in a robot's face; the env with them passes the ecosystem's checkers."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from cbf_gym.config import WorldConfig
from cbf_gym.scenarios import ReplayHuman, RobotSpec, Scenario, read_tracks

DT = WorldConfig().dt


def _recording(tmp_path):
    """Three pedestrians (0.4 s steps): 1 walks across from t = 0.8 s to 4.4 s at 1 m/s, 2 stands at (2, 2)
    from t = 0 to 6 s, 3 walks in from t = 2 s past the robot's start (it begins 0.4 m from the platform)."""
    rows = []
    for k in range(10):  # pedestrian 1: frames 20..110
        rows.append((20 + 10 * k, 1, -2.0 + 0.4 * k, -1.5))
    for k in range(16):
        rows.append((10 * k, 2, 2.0, 2.0))
    for k in range(6):
        rows.append((50 + 10 * k, 3, 0.85 + 0.4 * k, 0.0))
    path = tmp_path / "tiny.txt"
    path.write_text("\n".join(f"{f}\t{i}\t{x}\t{y}" for f, i, x, y in rows) + "\n")
    return read_tracks(path)


def _scenario(recording, humans=(1, 2, 3)) -> Scenario:
    robot = RobotSpec(start=(0.0, 0.0, 0.0), target=(0, 0.97, 0, 3.0, 0.0, 1.0))
    return Scenario("tiny-replay", [robot], [ReplayHuman(recording.pedestrian(i)) for i in humans])


def _pelvis(world, row: int) -> np.ndarray:
    body = world.humans[row].body
    return np.asarray(p.getBasePositionAndOrientation(body, physicsClientId=world.client)[0])


def test_a_replayed_pedestrian_follows_its_track_comes_and_goes_and_a_close_entry_is_left_out(tmp_path):
    from envs.world import World

    recording = _recording(tmp_path)
    world = World(_scenario(recording), WorldConfig(max_steps=70))
    try:
        snap = world.reset()
        assert list(snap.human_ids) == [2]  # 1 enters at 0.8 s, 3 at 2 s
        seen = {}
        for step in range(1, 66):
            snap = world.step(np.zeros((1, 11)))
            t = step * DT
            for row, i in enumerate(snap.human_ids.tolist()):
                seen.setdefault(i, []).append(t)
                track = recording.pedestrian(i)
                xy = track.position(t)
                # the pelvis (the humanoid's base, PyBullet's pose) within 6 cm of the track: the clip's sway,
                # surge and the base's offset from the pelvis keypoint
                assert np.linalg.norm(_pelvis(world, row)[:2] - xy) < 0.06
                assert np.linalg.norm(snap.human_keypoints[row, 0, :2] - xy) < 0.06
            assert np.isfinite(snap.human_velocity).all()
        assert min(seen[1]) == pytest.approx(0.8) and max(seen[1]) == pytest.approx(4.4)
        assert 3 not in seen and world.suppressed_entries == 1  # began 0.4 m from the platform: left out
        assert max(seen[2]) == pytest.approx(6.0)
    finally:
        world.close()


def test_a_standing_pedestrian_stands(tmp_path):
    from envs.world import World

    world = World(_scenario(_recording(tmp_path), humans=(2,)), WorldConfig())
    try:
        world.reset()
        frames = [world.step(np.zeros((1, 11))).human_keypoints[0].copy() for _ in range(20)]
    finally:
        world.close()
    motion = np.abs(np.diff(np.array(frames), axis=0)).max()
    assert motion < 1e-9  # not walking on the spot: every keypoint still
    feet = np.array(frames)[0, [12, 15], 2]  # ankles (KEYPOINT_NAMES) near the floor, the body upright
    head = np.array(frames)[0, 3, 2]
    assert feet.max() < 0.15 and head > 1.4


def test_the_env_with_pedestrians_coming_and_going_passes_the_checkers(tmp_path):
    from pettingzoo.test import parallel_api_test

    from envs.mobile_cbf_v0 import parallel_env

    scenario = _scenario(_recording(tmp_path))
    parallel_api_test(parallel_env(scenario=scenario, world_config=WorldConfig(max_steps=60)), num_cycles=60)


def test_the_same_seed_gives_the_same_episode(tmp_path):
    from envs.mobile_cbf_v0 import parallel_env

    scenario = _scenario(_recording(tmp_path))
    runs = []
    for _ in range(2):
        env = parallel_env(scenario=scenario, world_config=WorldConfig(max_steps=50))
        obs, infos = env.reset(seed=3)
        trace = []
        while env.agents:
            obs, *_ , infos = env.step({a: np.full(11, 0.5) for a in env.agents})
            trace.append((obs["robot_0"].copy(), infos["robot_0"]["world"].human_ids.copy()))
        env.close()
        runs.append(trace)
    for (oa, ia), (ob, ib) in zip(*runs):
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ia, ib)


def _lanes(tmp_path):
    """20 s of 12 pedestrians crossing a 12 m scene on lanes 0.5 m apart, both ways, 1.6 s apart."""
    rows = []
    for k in range(12):
        y, sign, first = 0.5 * (k - 5.5), (1 if k % 2 else -1), 4 * k
        rows += [(10 * (first + n), k, sign * (-6.0 + 0.4 * n), y) for n in range(31)]
    path = tmp_path / "lanes.txt"
    path.write_text("".join(f"{f}\t{i}\t{x:.2f}\t{y:.2f}\n" for f, i, x, y in rows))
    return str(path)


def test_scenario_replay_by_name_through_gymnasium_passes_check_env(tmp_path):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import cbf_gym  # noqa: F401  (registers MobileCBF-v0)

    env = gym.make("MobileCBF-v0", scenario="replay", tracks=[_lanes(tmp_path)], world_config=WorldConfig(max_steps=40))
    check_env(env.unwrapped, skip_render_check=True)
    env.close()
    with pytest.raises(ValueError, match="tracks"):
        gym.make("MobileCBF-v0", scenario="replay")


def test_a_scene_with_more_humans_than_the_observation_shows_each_robot_its_nearest():
    from envs.mobile_cbf_v0 import parallel_env
    from envs.observation import HUMAN

    world = WorldConfig(n_humans=12, max_humans_obs=5, max_steps=10)
    fast = parallel_env(scenario="random", world_config=world, scenario_seeds=[10_004])
    slow = parallel_env(scenario="random", world_config=world, scenario_seeds=[10_004], compiled=False)
    obs, infos = fast.reset(seed=0)
    obs_ref, _ = slow.reset(seed=0)
    for _ in range(3):
        actions = {a: np.full(11, 0.3) for a in fast.agents}
        obs, _, _, _, infos = fast.step(actions)
        obs_ref, *_ = slow.step(actions)
        for i, a in enumerate(fast.possible_agents):
            np.testing.assert_allclose(obs[a], obs_ref[a], rtol=1e-6, atol=1e-6)
            snap = infos[a]["world"]
            assert snap.n_humans == 12
            start = obs[a].size - 4 - 5 * HUMAN  # the human block: 5 slots, all present
            block = obs[a][start:start + 5 * HUMAN].reshape(5, HUMAN)
            assert np.all(block[:, 0] == 1.0)
            seen = np.hypot(block[:, 1], block[:, 2])  # each slot's pelvis in the platform frame
            gaps = np.sort(np.hypot(*(snap.human_keypoints[:, 0, :2] - snap.robots[i].q[:2]).T))
            np.testing.assert_allclose(seen, gaps[:5], atol=1e-5)  # the nearest five, nearest first
    fast.close()
    slow.close()
