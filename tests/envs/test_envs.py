"""The world and the envs: Gymnasium's and SB3's checkers, determinism, ground truth, leaks.

PettingZoo's own battery (API, seeding, max_cycles, rendering) is in ``tests/envs/test_pettingzoo_battery.py``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from envs.mobile_cbf_v0 import parallel_env

SHORT = WorldConfig(max_steps=25)


def test_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("MobileCBF-v0", co_agent=None, world_config=SHORT)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_sb3_check_env():
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make("MobileCBF-v0", world_config=SHORT)
    sb3.check_env(env.unwrapped, warn=False)
    env.close()


def _rollout(seed: int, scenario: str = "paper", steps: int = 15) -> np.ndarray:
    env = parallel_env(scenario=scenario, world_config=SHORT)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [np.concatenate([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        acts = {a: rng.uniform(-1, 1, 11) * env.limits for a in env.agents}
        obs, *_ = env.step(acts)
        out.append(np.concatenate([obs[a] for a in env.possible_agents if a in obs]))
    env.close()
    return np.concatenate(out)


def test_same_seed_same_episode():
    np.testing.assert_array_equal(_rollout(3), _rollout(3))
    np.testing.assert_array_equal(_rollout(11, "random"), _rollout(11, "random"))


def test_random_scenario_changes_with_seed():
    a = parallel_env(scenario="random", world_config=SHORT)
    a.reset(seed=1)
    s1 = a.scenario
    a.reset(seed=2)
    s2 = a.scenario
    a.close()
    assert s1 != s2


def test_bad_actions_name_the_agent():
    env = parallel_env(world_config=SHORT)
    env.reset(seed=0)
    good = {a: np.zeros(11) for a in env.agents}
    with pytest.raises(ValueError, match="robot_1"):
        env.step({**good, "robot_1": np.zeros(10)})
    with pytest.raises(ValueError, match="robot_0"):
        env.step({**good, "robot_0": np.full(11, np.nan)})
    with pytest.raises(ValueError, match="robot_0"):
        env.step({**good, "robot_0": np.array(["a"] * 11)})
    with pytest.raises(ValueError, match="robot_1"):
        env.step({**good, "robot_1": np.full(11, np.inf)})
    _, _, _, _, infos = env.step({**good, "robot_0": np.full(11, 1e3)})
    assert infos["robot_0"]["action_clipped"] and not infos["robot_1"]["action_clipped"]
    env.close()


def test_unknown_scenario_lists_names():
    with pytest.raises(ValueError, match="paper"):
        parallel_env(scenario="nope")


def test_invalid_scenario_rejected():
    with pytest.raises(ValueError):
        Scenario(name="bad", robots=[RobotSpec(start=(0, 0, 0), target=(0, 0, 0, 1, 1, 1)),
                                     RobotSpec(start=(0.2, 0, 0), target=(0, 0, 0, 2, 2, 1))], humans=[])
    with pytest.raises(ValueError):
        HumanSpec(waypoints=[(0, 0)])
    with pytest.raises(ValueError):
        HumanSpec(waypoints=[(0, 0), (1, 1)], speed=-1.0)


def test_segment_model_agrees_with_ground_truth():
    """Segment-model distance minus the link radii vs PyBullet's closest points between collision shapes."""
    env = parallel_env(world_config=WorldConfig(max_steps=300))
    env.reset(seed=0)
    robot = RobotConfig()
    gaps = []
    for _ in range(60):
        _, _, _, _, infos = env.step({a: np.zeros(11) for a in env.agents})
        for info in infos.values():
            truth, model = info["min_distance_truth"], info["min_distance"]
            if np.isfinite(truth) and model < 2.5:
                gaps.append(model - truth)
    env.close()
    gaps = np.asarray(gaps)
    assert gaps.size > 10
    # The segment model runs along link axes and skeleton bones: the collision shapes are at most
    # one arm-link radius plus one human limb radius (~0.15 m at 0.25 scale) wider, never narrower
    # by more than the platform's half height above the outline plane.
    assert np.all(gaps > -0.2), gaps.min()
    assert np.all(gaps < robot.arm_link_radius + 0.25), gaps.max()


def test_many_envs_leak_no_clients():
    before = _connected_clients()
    for _ in range(100):
        env = parallel_env(world_config=SHORT)
        env.reset(seed=0)
        env.step({a: np.zeros(11) for a in env.agents})
        env.close()
        env.close()  # idempotent
    assert _connected_clients() == before


def _connected_clients() -> int:
    return sum(p.isConnected(physicsClientId=i) for i in range(256))


def test_rgb_render_frames_the_scene():
    env = parallel_env(world_config=SHORT, render_mode="rgb_array", render_size=(96, 72))
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (72, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image


def test_gym_env_co_agent_moves_robot_1():
    env = gym.make("MobileCBF-v0", world_config=SHORT)
    obs, info = env.reset(seed=0)
    start = info["world"].robots[1].q.copy()
    for _ in range(5):
        obs, r, term, trunc, info = env.step(np.zeros(11, dtype=np.float32))
    moved = np.linalg.norm(info["world"].robots[1].q[:2] - start[:2])
    env.close()
    assert moved > 0.05
    assert "cost" in info and "co_agents" in info


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_write_video(tmp_path, suffix):
    import imageio.v2 as imageio

    from envs.rendering import write_video

    env = parallel_env(world_config=SHORT, render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    frames = [env.render()]
    for _ in range(3):
        env.step({a: np.zeros(11) for a in env.agents})
        frames.append(env.render())
    env.close()
    path = write_video(frames, tmp_path / f"episode{suffix}")
    assert path.stat().st_size > 0
    if suffix == ".gif":
        assert len(imageio.mimread(path)) == 4
    else:
        assert path.read_bytes()[4:8] == b"ftyp"  # an MP4 container
    with pytest.raises(ValueError, match="format"):
        write_video(frames, tmp_path / "episode.avi")


def test_ground_truth_equals_the_whole_body_query():
    """World.ground_truth (branch and bound over link boxes) against getClosestPoints between whole bodies."""
    robots = (RobotSpec(start=(0.0, 0.0, 0.0), target=(0.0, 0.97, 0.0, 2.0, 1.0, 1.0)),
              RobotSpec(start=(0.0, 2.5, 0.0), target=(0.0, 0.97, 0.0, -2.0, 3.0, 1.0)))
    humans = (HumanSpec(waypoints=((-2.5, 0.0), (2.5, 0.0))),  # walks through robot 0
              HumanSpec(waypoints=((2.0, 2.2), (-2.0, 2.2)), speed=1.3))
    env = parallel_env(scenario=Scenario("through", robots, humans),
                       world_config=WorldConfig(max_steps=100, collision_margin=-np.inf))
    env.reset(seed=0)
    world = env.world

    def whole_body(a: int, b: int) -> float:
        return min((pt[8] for pt in p.getClosestPoints(a, b, 3.0, physicsClientId=world.client)), default=np.inf)

    penetrations = 0
    for _ in range(50):
        env.step({a: np.zeros(11) for a in env.agents})
        for i, body in enumerate(world.robot_bodies):
            expected = (min(whole_body(body, h.body) for h in world.humans),
                        min(whole_body(body, other) for j, other in enumerate(world.robot_bodies) if j != i))
            assert world.ground_truth(i) == expected
            penetrations += expected[0] < 0
    env.close()
    assert penetrations > 0  # the overlapping-box branch was exercised


@pytest.mark.parametrize("seed", [3, 11, 10_004])
def test_hidden_humans_look_like_a_world_without_them(seed):
    from envs.mobile_cbf_v0 import hide_humans

    with_humans = parallel_env(scenario="random", scenario_seeds=[seed])
    without = parallel_env(scenario="random", scenario_seeds=[seed])
    without.set_human_cap(0)
    try:
        obs, _ = with_humans.reset(seed=0)
        empty, _ = without.reset(seed=0)
        assert len(with_humans.scenario.humans) > 0 and len(without.scenario.humans) == 0
        for agent in obs:
            assert not np.array_equal(obs[agent], empty[agent])
            np.testing.assert_array_equal(hide_humans(obs[agent], 2), empty[agent])
        batch = np.stack([obs[a] for a in obs])
        np.testing.assert_array_equal(hide_humans(batch, 2), np.stack([empty[a] for a in obs]))
        assert obs["robot_0"][40] != 0  # hide_humans copies: the input is untouched
    finally:
        with_humans.close()
        without.close()
    with pytest.raises(ValueError, match="layout of 3 robots"):
        hide_humans(obs["robot_0"], 3)


def test_human_feet_option_shows_the_shields_the_feet_and_leaves_the_observation():
    """WorldConfig.human_feet: 18 keypoints and 15 segments per human for the controllers, the same observation
    layout, and the default shield runs on it; an invalid value is a ValueError."""
    from shields import ParallelSafetyShield

    envs = {feet: ParallelSafetyShield(parallel_env(scenario="paper", world_config=WorldConfig(max_steps=3,
                                                                                               human_feet=feet)))
            for feet in (False, True)}
    seen = {}
    for feet, env in envs.items():
        obs, infos = env.reset(seed=0)
        obs, _, _, _, infos = env.step({a: np.zeros(11) for a in env.agents})
        world = infos["robot_0"]["world"]
        seen[feet] = (obs["robot_0"].shape, world.human_keypoints.shape[1], world.human_obstacles().c.shape[0],
                      world.n_humans)
        assert infos["robot_0"]["shield"]["status"] in ("ok", "relaxed")
        env.close()
    assert seen[False][0] == seen[True][0]
    assert seen[False][1:3] == (16, 13 * seen[False][3]) and seen[True][1:3] == (18, 15 * seen[True][3])
    with pytest.raises(ValueError, match="human_feet"):
        WorldConfig(human_feet=1)


@pytest.mark.parametrize("fields", [{"truth_range": 0.0}, {"truth_range": float("inf")},
                                    {"truth_range": 0.1, "collision_margin": 0.2}])
def test_invalid_truth_range_names_the_field(fields):
    with pytest.raises(ValueError, match="truth_range"):
        WorldConfig(**fields)
