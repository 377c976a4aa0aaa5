"""The vector envs of training (``cbf_gym.rl.vec_env``): envs stepped here and in workers give the
transitions of SB3's ``SubprocVecEnv`` and ``DummyVecEnv``, and a worker's failure reaches the caller."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv  # noqa: E402

import cbf_gym  # noqa: E402,F401  (registers MobileCBF-v0)
from cbf_gym.config import WorldConfig  # noqa: E402
from cbf_gym.rl.vec_env import HybridVecEnv, SharedPolicyVecEnv  # noqa: E402

STEPS = 30
#: Short episodes, so that the run crosses the auto-resets.
WORLD = WorldConfig(max_steps=12)


def shielded_env() -> gym.Env:
    from shields import SafetyShield

    env = gym.make("MobileCBF-v0", scenario="random", scenario_seeds=range(5), world_config=WORLD,
                   disable_env_checker=True)
    return SafetyShield(env)


def parallel(seeds=range(5)):
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    return ParallelSafetyShield(parallel_env(scenario="random", scenario_seeds=seeds, world_config=WORLD))


class Failing(gym.Env):
    """Raises on its third step."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        if self.t == 3:
            raise ValueError("step three is out of bounds")
        return np.zeros(2, np.float32), 0.0, False, False, {}


def _run(venv, steps: int = STEPS) -> list:
    """``steps`` transitions of ``venv`` for fixed actions (the same for every vector env)."""
    rng = np.random.default_rng(7)
    venv.seed(11)
    record = [("reset", venv.reset(), [dict(i) for i in venv.reset_infos])]
    for _ in range(steps):
        actions = rng.uniform(-1.0, 1.0, (venv.num_envs,) + venv.action_space.shape).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        record.append((obs, rewards, dones, infos))
    venv.close()
    return record


def _assert_same(a, b) -> None:
    """Exactly equal transitions; only the shield's timings may differ."""
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b)):
        _equal(x, y, f"step {k}")


def _equal(x, y, where: str) -> None:
    if isinstance(x, dict):
        keys = set(x) - {"timing", "episode"}
        assert keys == set(y) - {"timing", "episode"}, where
        for key in keys:
            _equal(x[key], y[key], f"{where}, {key}")
    elif isinstance(x, (list, tuple)):
        assert len(x) == len(y), where
        for i, (u, v) in enumerate(zip(x, y)):
            _equal(u, v, f"{where}[{i}]")
    elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        np.testing.assert_array_equal(x, y, err_msg=where)
        assert np.asarray(x).dtype == np.asarray(y).dtype, where
    else:
        assert x == y, where


def test_hybrid_vec_env_gives_subproc_vec_env_transitions():
    """Same seeds, same actions: the same observations, rewards (and their dtype), dones, infos and
    terminal observations as SB3's SubprocVecEnv, with the first env here (the default), none here
    or all here."""
    fns = [shielded_env] * 2
    reference = _run(SubprocVecEnv(fns, start_method="spawn"))
    assert any(d.any() for _, _, d, _ in reference[1:]), "the run must cross an auto-reset"
    for in_process in (1, 0, 2):
        _assert_same(_run(HybridVecEnv(fns, in_process=in_process)), reference)


def test_hybrid_vec_env_matches_dummy_vec_env_but_for_the_reward_dtype():
    fns = [shielded_env] * 2
    ours, dummy = _run(HybridVecEnv(fns, in_process=2), 15), _run(DummyVecEnv(fns), 15)
    for (o1, r1, d1, _), (o2, r2, d2, _) in zip(ours[1:], dummy[1:]):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1.astype(np.float32), r2)
        np.testing.assert_array_equal(d1, d2)


def test_shared_policy_vec_env_is_the_same_with_envs_in_workers():
    fns = [parallel, functools.partial(parallel, range(5, 10))]
    reference = _run(SharedPolicyVecEnv(fns, in_process=2))
    assert any(d.any() for _, _, d, _ in reference[1:])
    for in_process in (1, 0):
        _assert_same(_run(SharedPolicyVecEnv(fns, in_process=in_process)), reference)


def test_attribute_access_reaches_the_workers():
    venv = HybridVecEnv([shielded_env] * 2)
    try:
        assert venv.get_attr("render_mode") == [None, None]
        venv.set_attr("some_flag", 3, indices=[1])
        assert venv.get_attr("some_flag", indices=[1]) == [3]
        assert venv.env_method("get_wrapper_attr", "render_mode") == [None, None]
        assert venv.env_is_wrapped(gym.Wrapper) == [True, True]
    finally:
        venv.close()


def test_a_worker_failure_names_the_worker_and_the_error():
    venv = HybridVecEnv([Failing, Failing], in_process=1)
    venv.reset()
    zero = np.zeros((2, 1), np.float32)
    venv.step(zero)
    venv.step(zero)
    with pytest.raises(ValueError, match="step three"):  # env 0, here, raises first
        venv.step(zero)
    venv.close()
    venv = HybridVecEnv([Failing, Failing], in_process=0)
    venv.reset()
    venv.step(zero)
    venv.step(zero)
    with pytest.raises(RuntimeError, match="worker process .* raised during a call: ValueError: step three"):
        venv.step(zero)
    venv.close()


def test_in_process_out_of_range_is_refused():
    with pytest.raises(ValueError, match="in_process"):
        HybridVecEnv([Failing], in_process=-1)



class DictObservations(Failing):
    observation_space = gym.spaces.Dict({"x": gym.spaces.Box(-1.0, 1.0, (2,), np.float32)})


def test_observations_other_than_a_box_are_refused():
    with pytest.raises(ValueError, match="Box observations"):
        HybridVecEnv([DictObservations], in_process=1)
