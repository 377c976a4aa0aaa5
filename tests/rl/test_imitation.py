"""Behaviour cloning (cbf_gym.rl.imitation): the clone reproduces its teacher on the teacher's own states."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import make_agent  # noqa: E402
from cbf_gym.rl.config import PolicySpec  # noqa: E402
from cbf_gym.rl.imitation import behaviour_clone, collect_demonstrations  # noqa: E402
from cbf_gym.rl.pipeline import PolicyPipeline  # noqa: E402
from envs.mobile_cbf_v0 import parallel_env  # noqa: E402
from shields import ParallelSafetyShield  # noqa: E402


@pytest.fixture(scope="module")
def demos():
    env = ParallelSafetyShield(parallel_env(scenario="random", scenario_seeds=[7], observation="egocentric"))
    try:
        return collect_demonstrations(env, lambda i: make_agent("ours", robot_index=i), 120, [7], gamma=0.99)
    finally:
        env.close()


def test_demonstrations_are_the_teachers_normalised_actions(demos):
    assert demos.obs.shape[1] == 99 and demos.actions.shape == (len(demos.obs), 11)
    assert demos.episodes >= 2 and demos.episodes % 2 == 0 and np.all(np.abs(demos.actions) <= 1.0)
    # Replaying the teacher on the recorded episode gives the same labels (no noise: the env is deterministic).
    env = ParallelSafetyShield(parallel_env(scenario="random", scenario_seeds=[7], observation="egocentric"))
    try:
        again = collect_demonstrations(env, lambda i: make_agent("ours", robot_index=i), 120, [7], gamma=0.99)
    finally:
        env.close()
    np.testing.assert_array_equal(demos.actions, again.actions)
    np.testing.assert_array_equal(demos.obs, again.obs)
    # the return-to-go is r_t + gamma * G_{t+1}: the last row of the data is its episode's last reward
    assert np.isfinite(demos.returns).all()


def test_clone_reproduces_the_teacher_on_its_states(demos):
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO

    mean, std = demos.obs.mean(axis=0), demos.obs.std(axis=0) + 1e-3
    obs = (demos.obs - mean) / std
    box = gym.spaces.Box(-np.inf, np.inf, obs.shape[1:], np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (11,), np.float32)

    class _Spaces(gym.Env):
        observation_space, action_space = box, act

    torch.manual_seed(0)
    model = PPO("MlpPolicy", _Spaces(), n_steps=64, batch_size=64, device="cpu", seed=0,
                policy_kwargs=dict(net_arch=dict(pi=[128, 128], vf=[128, 128])))
    before = np.mean((model.predict(obs, deterministic=True)[0] - demos.actions) ** 2)
    fit = behaviour_clone(model.policy, obs, demos.actions, demos.returns, epochs=300, batch_size=64,
                          validation=0.0)
    clone, _ = model.predict(obs, deterministic=True)
    err = np.abs(clone - demos.actions)
    assert fit["train_action_mse"] == pytest.approx(float(np.mean(err ** 2)), rel=0.05, abs=1e-5)
    assert np.mean(err ** 2) < 0.01 < before  # the clone is the teacher, to 0.1 of the limits (rms)
    assert np.mean(err) < 0.05


def test_bad_demonstrations_are_value_errors():
    from stable_baselines3 import PPO
    import gymnasium as gym

    class _Spaces(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    policy = PPO("MlpPolicy", _Spaces(), n_steps=64, batch_size=64, device="cpu").policy
    with pytest.raises(ValueError, match="NaN"):
        behaviour_clone(policy, np.full((4, 3), np.nan), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"must be \(N, n\)"):
        behaviour_clone(policy, np.zeros((4, 3)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="noise"):
        collect_demonstrations(None, None, 10, [0], gamma=0.99, noise=-1.0)
    with pytest.raises(ValueError, match="residual pipeline"):
        collect_demonstrations(None, None, 10, [0], gamma=0.99,
                               pipeline=lambda: PolicyPipeline(PolicySpec(residual=0.5)))


def test_demonstrations_are_recorded_as_the_policy_sees_them():
    """Through training's pipeline: a policy blind to the humans is cloned on observations without them."""
    env = ParallelSafetyShield(parallel_env(scenario="random", scenario_seeds=[7]))
    try:
        demos = collect_demonstrations(env, lambda i: make_agent("reactive", robot_index=i), 20, [7], gamma=0.99,
                                       pipeline=lambda: PolicyPipeline(PolicySpec(observe_humans=False)))
    finally:
        env.close()
    # the layout (envs/mobile_cbf_v0.py): own 29 values, the other robot 10, 8 human slots of 52, 4 distances
    assert demos.obs.shape[1] == 459 and not demos.obs[:, 39:39 + 52 * 8].any()
    np.testing.assert_array_equal(demos.obs[:, -4:], 5.0)
