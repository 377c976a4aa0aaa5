"""cbf_gym.rl.sampling: rollouts sampled in the env hosts are SB3's rollouts on ``SubprocVecEnv``.

The oracle is SB3 itself: plain ``PPO.collect_rollouts`` on a vector env of the same env, with the same
weights and the host's generator, must fill the same buffer (observations, actions, rewards with the
timeout bootstrap, values, log-probabilities, returns, advantages): the episode starts exactly, the
numbers to float32 rounding (the hosts' policy runs in numpy). The training env's case
runs it on SB3's ``SubprocVecEnv``; the cheap env's on ``HybridVecEnv`` in this process (itself checked
against ``SubprocVecEnv`` in ``test_vec_env.py``), to spare the worker start-ups.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import SubprocVecEnv, VecNormalize

import train
from cbf_gym.rl import config as rc
from cbf_gym.rl.sampling import SampledPPO, host_seed, numpy_policy
from cbf_gym.rl.vec_env import HybridVecEnv

BUFFER = ("observations", "actions", "rewards", "returns", "episode_starts", "values", "log_probs", "advantages")
N_STEPS = 40


class Walk(gym.Env):
    """A cheap env with episodes that end both ways (terminated at |x| > 2, truncated at 15 steps)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (5,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = self.np_random.normal(size=5).astype(np.float32), 0
        return self.x.copy(), {}

    def step(self, action):
        self.t += 1
        self.x[:2] += action
        self.x[2:] = self.np_random.normal(size=3)
        return self.x.copy(), float(-np.abs(self.x).sum()), bool(np.abs(self.x[:2]).max() > 2), self.t >= 15, {}


class Wander(Walk):
    """:class:`Walk` with a farther edge (|x| > 3.5), so that some episodes run into the time limit."""

    def step(self, action):
        obs, reward, _, truncated, info = super().step(action)
        return obs, reward, bool(np.abs(self.x[:2]).max() > 3.5), truncated, info


def _policy_kwargs(activation=torch.nn.Tanh):
    return dict(net_arch=dict(pi=[16, 8], vf=[12]), log_std_init=-0.4, activation_fn=activation)


@pytest.mark.parametrize("activation", [torch.nn.Tanh, torch.nn.ReLU])
@pytest.mark.parametrize("batch", [1, 3])
def test_numpy_policy_is_sb3s_forward(activation, batch):
    policy = PPO("MlpPolicy", Walk(), policy_kwargs=_policy_kwargs(activation), device="cpu", seed=1).policy
    forward = numpy_policy(policy)
    with torch.no_grad():  # the forward follows the weights it was built on
        for p in policy.parameters():
            p.add_(0.1 * torch.randn_like(p))
    obs = torch.as_tensor(3 * np.random.default_rng(batch).normal(size=(batch, 5)).astype(np.float32))
    for deterministic in (False, True):
        with torch.no_grad():
            torch.manual_seed(7)
            expected = policy(obs, deterministic=deterministic)
            state = torch.get_rng_state()
            torch.manual_seed(7)
            got = forward(obs.numpy(), deterministic=deterministic)
        assert torch.equal(torch.get_rng_state(), state)  # the same draws
        for e, g in zip(expected, got, strict=True):
            assert e.shape == g.shape and e.numpy().dtype == g.dtype
            np.testing.assert_allclose(g, e.numpy(), rtol=1e-5, atol=1e-6)


def test_numpy_policy_declines_other_policies():
    assert numpy_policy(PPO("MlpPolicy", Walk(), policy_kwargs=_policy_kwargs(torch.nn.ELU), device="cpu").policy) is None
    assert numpy_policy(PPO("MlpPolicy", Walk(), use_sde=True, device="cpu").policy) is None


def _numpy_forward(policy):
    """``policy.forward`` through :func:`numpy_policy` (tensors in and out), for SB3's own loop."""
    forward = numpy_policy(policy)

    def wrapped(obs, deterministic=False):
        return tuple(torch.from_numpy(a) for a in forward(obs.numpy(), deterministic))

    return wrapped


def _reference(env_fn, weights, seed: int, host: int, normalize: bool | dict, subproc: bool = False,
               numpy_forward: bool = False, callback=None) -> PPO:
    """SB3's own rollout of one env: plain PPO on a vector env of it, the host's generator; with
    ``numpy_forward``, SB3's loop with the hosts' numpy policy as its forward; ``callback`` sees its steps."""
    venv = SubprocVecEnv([env_fn]) if subproc else HybridVecEnv([env_fn], in_process=1)
    if normalize:
        venv = VecNormalize(venv, gamma=0.9, **(normalize if isinstance(normalize, dict) else {}))
    ref = PPO("MlpPolicy", venv, n_steps=N_STEPS, batch_size=N_STEPS, gamma=0.9, gae_lambda=0.8,
              policy_kwargs=_policy_kwargs(), device="cpu", seed=seed + host)  # env seed: seed + host
    ref.policy.load_state_dict(weights)
    if numpy_forward:
        ref.policy.forward = _numpy_forward(ref.policy)
    _, callback = ref._setup_learn(N_STEPS, callback)
    torch.manual_seed(host_seed(seed, host))
    ref.collect_rollouts(ref.env, callback, ref.rollout_buffer, N_STEPS)
    return ref


def _host_generator(slot) -> torch.Tensor:
    """The state of the torch generator of the sampler on ``slot``."""
    return slot.sampler.rng


def _sampled(env_fns, in_process: int, normalize: bool | dict) -> SampledPPO:
    venv = HybridVecEnv(env_fns, in_process=in_process)
    if normalize:
        venv = VecNormalize(venv, gamma=0.9, **(normalize if isinstance(normalize, dict) else {}))
    model = SampledPPO("MlpPolicy", venv, n_steps=N_STEPS, batch_size=N_STEPS, gamma=0.9, gae_lambda=0.8,
                       policy_kwargs=_policy_kwargs(), device="cpu", seed=3)
    return model


def _collect(model) -> None:
    _, callback = model._setup_learn(N_STEPS, None)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, N_STEPS)


def _assert_column(model, k: int, ref: PPO, j: int = 0) -> None:
    """Column ``k`` of ``model``'s rollout is column ``j`` of ``ref``'s."""
    for name in BUFFER:
        got, expected = getattr(model.rollout_buffer, name)[:, k], getattr(ref.rollout_buffer, name)[:, j]
        if name == "episode_starts":
            np.testing.assert_array_equal(got, expected)
        else:
            np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5, err_msg=name)
    np.testing.assert_allclose(model._last_obs[k], ref._last_obs[j], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("in_process", [0, 1])
def test_a_sampled_rollout_with_normalisation_is_sb3s(in_process):
    """One env, VecNormalize on: the buffer, and the statistics (merged once, not per step)."""
    model = _sampled([Walk], in_process, normalize=True)
    weights = model.policy.state_dict()
    _collect(model)
    ref = _reference(Walk, weights, 3, 0, normalize=True)
    try:
        assert model.rollout_buffer.episode_starts.sum() >= 3  # episodes ended inside the rollout
        _assert_column(model, 0, ref)
        for mine, theirs in ((model.env.obs_rms, ref.env.obs_rms), (model.env.ret_rms, ref.env.ret_rms)):
            assert mine.count == theirs.count
            np.testing.assert_allclose(mine.mean, theirs.mean, rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(mine.var, theirs.var, rtol=1e-6, atol=1e-9)
        assert model.num_timesteps == N_STEPS
        np.testing.assert_allclose([e["r"] for e in model.ep_info_buffer], [e["r"] for e in ref.ep_info_buffer],
                                   rtol=1e-4)
    finally:
        model.env.close()
        ref.env.close()


@pytest.mark.parametrize("normalize", [True, False, dict(norm_obs=False), dict(norm_reward=False)])
def test_the_hosts_loop_is_sb3s_loop_bit_for_bit(normalize):
    """The hosts' rollout loop written out (``Sampler._rollout``) against SB3's ``collect_rollouts`` with the
    same numpy forward: every buffer entry, the last observation and the locals the callbacks see, exactly,
    over episodes that end both ways (the timeout bootstrap)."""
    class Steps(BaseCallback):
        """Keeps each step's ``dones``, ``rewards`` and ``infos`` (copies)."""

        def __init__(self):
            super().__init__()
            self.seen = []

        def _on_step(self):
            self.seen.append((self.locals["dones"].copy(), self.locals["rewards"].copy(),
                              [dict(i) for i in self.locals["infos"]]))
            return True

    model = _sampled([Wander], 1, normalize=normalize)
    weights = model.policy.state_dict()
    steps, ref_steps = Steps(), Steps()
    _, callback = model._setup_learn(N_STEPS, steps)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, N_STEPS)
    ref = _reference(Wander, weights, 3, 0, normalize=normalize, numpy_forward=True, callback=ref_steps)
    seen, expected = steps.seen, ref_steps.seen
    try:
        # the host drew its rollout's noise before the first step: the same draws, the generator left the same
        assert torch.equal(model._sampling.run_each(_host_generator, [()])[0], torch.get_rng_state())
        assert model.rollout_buffer.episode_starts.sum() >= 3
        truncated = sum(i.get("TimeLimit.truncated", False) for _, _, infos in expected for i in infos)
        assert truncated >= 1 and model.rollout_buffer.episode_starts.sum() > truncated  # both endings
        for name in BUFFER:
            np.testing.assert_array_equal(getattr(model.rollout_buffer, name), getattr(ref.rollout_buffer, name),
                                          err_msg=name)
        np.testing.assert_array_equal(model._last_obs, ref._last_obs)
        assert len(seen) == len(expected) == N_STEPS
        for (d, r, infos), (d_ref, r_ref, infos_ref) in zip(seen, expected):
            np.testing.assert_array_equal(d, d_ref)
            np.testing.assert_array_equal(r, r_ref)
            for i, i_ref in zip(infos, infos_ref, strict=True):
                assert i.keys() == i_ref.keys()
                if "terminal_observation" in i:
                    np.testing.assert_array_equal(i["terminal_observation"], i_ref["terminal_observation"])
    finally:
        model.env.close()
        ref.env.close()


def test_each_env_samples_its_own_column():
    """Two envs (one here, one in a worker), no normalisation: env k's column is SB3's rollout of env k."""
    model = _sampled([Walk, Walk], 1, normalize=False)
    weights = model.policy.state_dict()
    _collect(model)
    try:
        for k in range(2):
            ref = _reference(Walk, weights, 3, k, normalize=False)
            try:
                _assert_column(model, k, ref)
            finally:
                ref.env.close()
    finally:
        model.env.close()


def test_the_shielded_training_env_samples_as_sb3_does():
    """train.py's env (default shield, paper co-robot, short episodes): SB3's rollout on SubprocVecEnv."""
    args = train.parse_args(["--max-steps", "12", "--seed", "0"])
    env_fn = train.make_env(args, rc.train_seeds(args), None)
    model = _sampled([env_fn], 1, normalize=True)
    weights = model.policy.state_dict()
    _collect(model)
    ref = _reference(env_fn, weights, 3, 0, normalize=True, subproc=True)
    try:
        assert model.rollout_buffer.episode_starts.sum() >= 3
        _assert_column(model, 0, ref)
    finally:
        model.env.close()
        ref.env.close()


def test_the_same_seed_learns_the_same_policy_wherever_the_envs_step():
    """Run after run, and with the second env here or in a worker (each env's generator is its own)."""
    def learn(in_process: int):
        model = _sampled([Walk, Walk], in_process, normalize=True)
        try:
            model.learn(3 * 2 * N_STEPS)
            return {k: v.clone() for k, v in model.policy.state_dict().items()}, model.env.obs_rms.mean.copy()
        finally:
            model.env.close()

    (a, mean_a), (b, mean_b), (c, mean_c) = learn(2), learn(2), learn(1)
    assert all(torch.equal(a[k], b[k]) and torch.equal(a[k], c[k]) for k in a)
    np.testing.assert_array_equal(mean_a, mean_b)
    np.testing.assert_array_equal(mean_a, mean_c)


def test_callbacks_see_every_step_in_order():
    from stable_baselines3.common.callbacks import BaseCallback

    class Steps(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen = []

        def _on_step(self):
            self.seen.append((self.num_timesteps, len(self.locals["infos"]), self.locals["new_obs"].shape,
                              self.locals["actions"].shape))
            return self.num_timesteps < 2 * N_STEPS + 10  # stops inside the second rollout

    model = _sampled([Walk, Walk], 2, normalize=True)
    steps = Steps()
    try:
        model.learn(10 * N_STEPS, callback=steps)
    finally:
        model.env.close()
    assert [s[0] for s in steps.seen] == list(range(2, 2 * N_STEPS + 12, 2))
    assert all(s[1:] == (2, (2, 5), (2, 2)) for s in steps.seen)


def test_one_row_statistics_update_is_sb3s_bit_for_bit():
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    from cbf_gym.rl.sampling import _update_by_rows

    rng = np.random.default_rng(0)
    for shape, dtype in (((7,), np.float32), ((), np.float64)):
        theirs, mine = RunningMeanStd(shape=shape), RunningMeanStd(shape=shape)
        for k in range(300):
            rows = 1 if k % 50 else 3  # and the general case
            x = (rng.normal(size=(rows, *shape)) * rng.uniform(0, 100)).astype(dtype)
            theirs.update(x)
            _update_by_rows(mine, x)
        assert theirs.count == mine.count
        np.testing.assert_array_equal(mine.mean, theirs.mean)
        np.testing.assert_array_equal(mine.var, theirs.var)


@pytest.mark.parametrize("rows", [1, 2, 3, 5])
def test_the_compiled_normalisation_is_vecnormalizes_bit_for_bit(rows):
    """``kernels.statistics.update_and_normalize`` against SB3's ``RunningMeanStd.update`` (the hosts'
    one-row update for one row) then ``VecNormalize._normalize_obs``, batch after batch: rows of every
    scale, clipped ones, a NaN."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    from cbf_gym.kernels.statistics import update_and_normalize
    from cbf_gym.rl.sampling import _update_by_rows

    rng = np.random.default_rng(rows)
    theirs = RunningMeanStd(shape=(9,))
    mean, var, count = theirs.mean.copy(), theirs.var.copy(), theirs.count
    normalize = VecNormalize._normalize_obs.__get__(VecNormalize.__new__(VecNormalize))
    normalize.__self__.epsilon, normalize.__self__.clip_obs = 1e-8, 10.0
    clipped = 0
    for k in range(300):
        x = (rng.normal(size=(rows, 9)) * 10.0 ** rng.uniform(-3, 4) + rng.normal(size=9)).astype(np.float32)
        if k == 299:
            x[0, 3] = np.nan
        if k == 150 and rows >= 3:  # a sum that float32 rounds on the way (1e8 + 1 - 1e8 is 0 in float32)
            x[:3, 0] = (1e8, 1.0, -1e8)
        _update_by_rows(theirs, x)
        expected = normalize(x, theirs).astype(np.float32)
        mean, var, got = update_and_normalize(mean, var, float(count), x, 1e-8, 10.0)
        count = rows + count
        np.testing.assert_array_equal(mean, theirs.mean)
        np.testing.assert_array_equal(var, theirs.var)
        np.testing.assert_array_equal(got, expected)
        clipped += int(np.sum(np.abs(expected) == 10.0))
    assert count == theirs.count and clipped > 0 and np.isnan(got[0, 3])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("slots", [1, 2])
def test_the_hosts_reward_step_is_vecnormalizes_bit_for_bit(slots, dtype):
    """``Sampler._normalized_rewards`` (Python floats) against ``VecNormalize._update_reward`` then
    ``normalize_reward`` (with the hosts' one-row update for one slot), step after step: the returns, the
    statistics and the rewards, with rewards of every scale, clipped ones and episode ends; the rewards in
    float64 (a Gymnasium env's) and in float32 (parameter sharing's, as SB3's DummyVecEnv casts them)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from cbf_gym.rl.sampling import Sampler, _RecordingNormalize

    def normalize():
        venv = _RecordingNormalize(DummyVecEnv([Walk] * slots), gamma=0.97)
        venv.reset()
        venv.start()
        return venv

    theirs, mine = normalize(), normalize()
    rng = np.random.default_rng(slots)
    clipped = 0
    for k in range(2000):
        rewards = (rng.normal(size=slots) * 10.0 ** rng.uniform(-4, 4) * (1e6 if k % 97 == 96 else 1.0)).astype(dtype)
        dones = rng.random(slots) < 0.05
        theirs._update_reward(rewards.copy())
        expected = theirs.normalize_reward(rewards.copy())
        got = Sampler._normalized_rewards(mine, mine.ret_rms, rewards.copy())
        theirs.returns[dones] = mine.returns[dones] = 0
        assert got.dtype == expected.dtype == np.float32
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(mine.returns, theirs.returns)
        assert (mine.ret_rms.mean, mine.ret_rms.var, mine.ret_rms.count) == (
            theirs.ret_rms.mean, theirs.ret_rms.var, theirs.ret_rms.count)
        clipped += int(np.sum(np.abs(expected) == 10.0))
    assert clipped > 0
    np.testing.assert_array_equal(np.concatenate(mine.seen_returns), np.concatenate(theirs.seen_returns))


def test_parameter_sharing_samples_as_sb3_does(tmp_path):
    """Both robots of train.py's --multi-agent env (black death, short episodes): SB3's rollout of the same
    SharedPolicyVecEnv, and each host's episodes in a monitor file of its own."""
    from cbf_gym.rl.io import read_monitor
    from cbf_gym.rl.vec_env import SharedPolicyVecEnv

    args = train.parse_args(["--max-steps", "12", "--seed", "0", "--multi-agent"])
    env_fn = functools.partial(train.make_parallel_env, args, rc.train_seeds(args))

    def venv(monitor_dir=None):
        return VecNormalize(SharedPolicyVecEnv([env_fn], pipeline=train.policy_pipeline(args), monitor_dir=monitor_dir,
                                               in_process=1), gamma=0.9)

    model = SampledPPO("MlpPolicy", venv(str(tmp_path)), n_steps=N_STEPS, batch_size=N_STEPS, gamma=0.9,
                       gae_lambda=0.8, policy_kwargs=_policy_kwargs(), device="cpu", seed=3)
    ref = PPO("MlpPolicy", venv(), n_steps=N_STEPS, batch_size=N_STEPS, gamma=0.9, gae_lambda=0.8,
              policy_kwargs=_policy_kwargs(), device="cpu", seed=3)
    ref.policy.load_state_dict(model.policy.state_dict())
    try:
        _collect(model)
        _, callback = ref._setup_learn(N_STEPS, None)
        torch.manual_seed(host_seed(3, 0))
        ref.collect_rollouts(ref.env, callback, ref.rollout_buffer, N_STEPS)
        assert model.rollout_buffer.episode_starts.sum() >= 6
        for k in range(2):
            _assert_column(model, k, ref, k)
        episodes = read_monitor(tmp_path)
        assert len(episodes["r"]) == sum(1 for e in ref.ep_info_buffer) > 0
        np.testing.assert_allclose(np.sort(episodes["r"]), np.sort([e["r"] for e in ref.ep_info_buffer]), atol=1e-5)
    finally:
        model.env.close()
        ref.env.close()

