"""Reactive humans in the world (``WorldConfig.human_motion="reactive"``, :mod:`envs.crowd` on navground): a human
who sees a standing robot passes it at a distance, one who does not walks into it (ground truth); the same seed
gives the same crowd; a replayed scene refuses reactive humans."""

from __future__ import annotations

import numpy as np
import pytest

from cbf_gym.config import WorldConfig
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario

pytest.importorskip("navground")


def _head_on(offset: float = 0.0) -> Scenario:
    """One robot standing at the origin, facing +x; one human 5 m ahead walking straight at it."""
    robot = RobotSpec(start=(0.0, 0.0, 0.0), target=(0, 0.97, 0, -3.0, 0.0, 1.0))
    human = HumanSpec(waypoints=((5.0, offset), (-5.0, offset)), speed=1.3)
    return Scenario("head-on", [robot], [human])


def _closest(world_config: WorldConfig, seed: int = 0, steps: int = 80) -> tuple[float, np.ndarray]:
    """The smallest ground-truth gap (m) between the standing robot and the human, and the pelvis track."""
    from envs.world import World

    world = World(_head_on(), world_config)
    try:
        world.reset(seed=seed)
        gap, track = np.inf, []
        for _ in range(steps):
            snap = world.step(np.zeros((1, 11)))
            gap = min(gap, world.ground_truth(0)[0])
            track.append(snap.human_keypoints[0, 0, :2].copy())
        return gap, np.array(track)
    finally:
        world.close()


def test_a_human_who_sees_the_robot_passes_it_and_one_who_does_not_walks_into_it():
    seen, track = _closest(WorldConfig(human_motion="reactive", robot_visibility=1.0, human_speed=1.3))
    hidden, _ = _closest(WorldConfig(human_motion="reactive", robot_visibility=0.0, human_speed=1.3))
    assert hidden <= 0.0  # the invisible robot: walked into
    assert seen > 0.1  # made room
    assert np.abs(track[:, 1]).max() > 0.5 and track[-1, 0] < -1.0  # went round it and on


def test_the_same_seed_gives_the_same_crowd_and_another_seed_another():
    config = WorldConfig(human_motion="reactive", robot_visibility=1.0)
    _, a = _closest(config, seed=4, steps=30)
    _, b = _closest(config, seed=4, steps=30)
    _, c = _closest(config, seed=5, steps=30)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)  # another desired speed is drawn


def test_a_replayed_scene_refuses_reactive_humans(tmp_path):
    from cbf_gym.scenarios import ReplayHuman, read_tracks
    from envs.world import World

    path = tmp_path / "one.txt"
    path.write_text("".join(f"{10 * k}\t1\t{k * 0.4}\t3.0\n" for k in range(5)))
    track = read_tracks(path).pedestrian(1)
    scenario = Scenario("replay", [RobotSpec(start=(0, 0, 0), target=(0, 0.97, 0, 3, 0, 1))], [ReplayHuman(track)])
    with pytest.raises(ValueError, match="human_motion"):
        World(scenario, WorldConfig(human_motion="reactive"))
