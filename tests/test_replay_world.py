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
