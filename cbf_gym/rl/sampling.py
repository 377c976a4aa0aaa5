"""PPO's rollouts sampled where the envs are: every env host of a :class:`~cbf_gym.rl.vec_env.HybridVecEnv`
or a :class:`~cbf_gym.rl.vec_env.SharedPolicyVecEnv` (this process for the first env, a worker for each
other) runs SB3's ``collect_rollouts`` on its env (its robots' slots, with parameter sharing), written out
(:meth:`Sampler._rollout`, the same arithmetic bit for bit), with a copy of the policy and of
``VecNormalize``'s statistics, and sends back its columns of the rollout.

Why: in SB3's loop the policy's forward pass, ``VecNormalize`` and the buffer run in this process
between two vector steps, while every worker waits; and each vector step waits for the slowest env.
Here every host runs that loop for its own env at once, and the transport is one message each way per
rollout (``docs/benchmarks.md``, "Training").

What differs from SB3's loop, and why (``docs/design.md``, "Rollouts in the env hosts"):

- each host draws its actions' noise from a torch generator of its own (seeded from the model's seed and
  the env's index), not one generator for the batch: the hosts sample at the same time;
- the hosts' policy runs in numpy (:func:`numpy_policy`): torch's small operations, run cold between
  two env steps, cost more than the rest of SB3's loop; the numbers agree with torch's to float32 rounding;
- within a rollout, a host normalises with the statistics of the rollout's start updated with its own
  env's observations and returns; at the rollout's end this process merges what every host saw into
  ``VecNormalize``'s statistics, so that after each rollout they are SB3's, to rounding;
- callbacks see every step with SB3's locals (``infos``, ``dones``, ``actions``, ``rewards``, ``new_obs``),
  in step order, after the rollout: one that stops training stops it at the rollout's end, one that reads
  the env reads it as the rollout left it, and :class:`~cbf_gym.rl.callbacks.HumanCurriculum` changes the
  cap at rollout boundaries.

Otherwise the learning problem is SB3's: the same policy, values, log-probabilities, timeout bootstrap,
GAE and PPO update; ``tests/rl/test_sampling.py`` checks a rollout against SB3's loop on the same env
(``SubprocVecEnv`` for the training env).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
from collections import deque
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from cbf_gym.kernels.statistics import update_and_normalize

__all__ = ["SampledPPO", "SamplerSpec", "Rollout", "host_seed", "numpy_policy"]


def host_seed(seed: int | None, k: int) -> int:
    """The seed of env ``k``'s torch generator, from the model's ``seed`` (None: fresh entropy)."""
    return int(np.random.SeedSequence(None if seed is None else [seed, k]).generate_state(1)[0])


@dataclasses.dataclass(frozen=True)
class SamplerSpec:
    """What a host needs to run the model's rollout loop on its env (picklable)."""

    policy_class: type
    policy_kwargs: dict
    n_steps: int
    gamma: float
    gae_lambda: float
    seed: int
    normalize: dict | None  # VecNormalize's settings, or None without it
    torch_threads: int
    validate_args: bool
    monitor_file: str | None = None  # where a host's vector env writes its episodes (parameter sharing's)
    start: float = 0.0  # the episodes' times count from this


@dataclasses.dataclass
class Rollout:
    """One env's column of a rollout, as SB3's ``RolloutBuffer`` holds it (arrays ``(n_steps, 1, ...)``)."""

    buffer: dict[str, np.ndarray]
    steps: list[tuple[list[dict], np.ndarray, np.ndarray]]  # per step: infos, dones, rewards (SB3's locals)
    last_obs: np.ndarray
    last_episode_starts: np.ndarray
    seen_obs: np.ndarray | None  # raw observations that updated the statistics
    seen_returns: np.ndarray | None


def _update_by_rows(rms: RunningMeanStd, arr: np.ndarray) -> None:
    """``RunningMeanStd.update`` with a one-row batch's moments taken as they are: the row and zeros, which
    is what ``np.mean`` and ``np.var`` return for it (no reductions: a tenth of a host's loop)."""
    if len(arr) == 1:
        rms.update_from_moments(arr[0], np.zeros_like(arr[0]), 1)
    else:
        RunningMeanStd.update(rms, arr)


class _RecordingNormalize(VecNormalize):
    """``VecNormalize`` that keeps what updated its statistics, for the learner's process to merge."""

    def start(self) -> None:
        self.seen_obs: list[np.ndarray] = []
        self.seen_returns: list[np.ndarray] = []
        for rms in (getattr(self, "obs_rms", None), self.ret_rms):
            if type(rms) is RunningMeanStd:  # not a fixed one (cbf_gym.rl.io.FixedRunningMeanStd)
                rms.update = functools.partial(_update_by_rows, rms)

    def step_wait(self):
        out = super().step_wait()
        if self.training and self.norm_obs:
            self.seen_obs.append(self.old_obs)
        return out

    def _update_reward(self, reward: np.ndarray) -> None:
        super()._update_reward(reward)
        self.seen_returns.append(self.returns.copy())


class _StepRecorder(BaseCallback):
    """Keeps each step's locals that the learner's callbacks read."""

    def _on_rollout_start(self) -> None:
        self.steps: list[tuple[list[dict], np.ndarray, np.ndarray]] = []

    def _on_step(self) -> bool:
        self.steps.append((self.locals["infos"], self.locals["dones"].copy(), self.locals["rewards"].copy()))
        return True


_ACTIVATIONS = {torch.nn.Tanh: np.tanh, torch.nn.ReLU: lambda z: np.maximum(z, np.float32(0.0))}


def _layers(net: torch.nn.Module) -> list | None:
    """``net`` (a ``Sequential`` of ``Linear`` and known activations) as numpy functions on views of its
    parameters (a ``load_state_dict`` copies into them, so the views follow)."""
    out = []
    for module in net.children() if isinstance(net, torch.nn.Sequential) else [net]:
        if type(module) is torch.nn.Linear:
            weight_t, bias = module.weight.detach().numpy().T, module.bias.detach().numpy()
            out.append(lambda x, w=weight_t, b=bias: x @ w + b)
        elif type(module) in _ACTIVATIONS:
            out.append(_ACTIVATIONS[type(module)])
        else:
            return None
    return out


def draw_noise(shape: tuple[int, ...]) -> np.ndarray:
    """One draw of SB3's Gaussian noise for actions of ``shape``, from torch's generator (what
    ``Normal.rsample`` draws: ``torch.empty(shape).normal_()``)."""
    return torch.empty(shape).normal_().numpy()


def numpy_policy(policy) -> Any | None:
    """``policy.forward`` in float32 numpy, for an MLP ``ActorCriticPolicy`` with a diagonal Gaussian (SB3's
    ``MlpPolicy`` on a Box), or None for any other: ``f(obs, deterministic, noise)`` takes the observations
    ``(n, ...)`` as an array and returns ``(actions (n, A), values (n, 1), log-probabilities (n,))``;
    ``noise`` (n, A) is the step's standard normal draw if drawn beforehand (:func:`draw_noise`), else the
    forward draws it.

    The same draws from torch's generator as SB3's; the arithmetic agrees with torch's to float32
    rounding, not bit for bit (``docs/design.md``, "Rollouts in the env hosts"). Why numpy: between two env
    steps torch's twenty-odd small operations run cold, at 0.4 ms a step, numpy's at about a quarter of it
    (``docs/benchmarks.md``, "Training")."""
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if (type(policy) is not ActorCriticPolicy or type(policy.features_extractor) is not FlattenExtractor
            or not policy.share_features_extractor or policy.squash_output
            or type(policy.action_dist) is not DiagGaussianDistribution or len(policy.action_space.shape) != 1):
        return None
    pi, vf = _layers(policy.mlp_extractor.policy_net), _layers(policy.mlp_extractor.value_net)
    head, value = _layers(policy.action_net), _layers(policy.value_net)
    if None in (pi, vf, head, value):
        return None
    log_std = policy.log_std.detach().numpy()
    half_log_2pi = math.log(math.sqrt(2 * math.pi))

    def forward(obs: np.ndarray, deterministic: bool = False, noise: np.ndarray | None = None):
        x = obs.reshape(len(obs), -1).astype(np.float32, copy=False)
        latent_pi, latent_vf = x, x
        for f in pi:
            latent_pi = f(latent_pi)
        for f in (*vf, *value):
            latent_vf = f(latent_vf)
        mean = latent_pi
        for f in head:
            mean = f(mean)
        std = np.exp(log_std)
        if deterministic:
            actions = mean
        else:
            actions = mean + (draw_noise(mean.shape) if noise is None else noise) * std
        log_prob = (-((actions - mean) ** 2) / (2 * std**2) - np.log(std) - half_log_2pi).sum(axis=1)
        return actions, latent_vf, log_prob

    return forward


class Sampler:
    """The model's rollout loop on one slot's env, in the slot's process: a policy of the model's class,
    ``VecNormalize`` with the learner's settings, a torch generator of its own."""

    def __init__(self, slot, spec: SamplerSpec) -> None:
        torch.set_num_threads(spec.torch_threads)
        torch.distributions.Distribution.set_default_validate_args(spec.validate_args)
        venv: VecEnv = slot.vec_env(spec.monitor_file, spec.start)
        self.slots = venv
        if spec.normalize is not None:
            venv = _RecordingNormalize(venv, **spec.normalize)
        with torch.random.fork_rng():  # this process's generator stays as it was (the learner's, here)
            self.model = PPO(spec.policy_class, venv, n_steps=spec.n_steps, batch_size=spec.n_steps,
                             gamma=spec.gamma, gae_lambda=spec.gae_lambda, policy_kwargs=spec.policy_kwargs,
                             device="cpu")
            torch.manual_seed(spec.seed)
            self.rng = torch.get_rng_state()
        self.policy = numpy_policy(self.model.policy)  # None: SB3's loop with torch's forward
        self.model.ep_info_buffer, self.model.ep_success_buffer = deque(maxlen=1), deque(maxlen=1)
        self.recorder = _StepRecorder()
        self.recorder.init_callback(self.model)
        self.spec = spec

    def collect(self, params: dict[str, np.ndarray], stats: tuple | None, start: tuple | None) -> Rollout:
        """One rollout with the learner's ``params`` and statistics ``(obs_rms, ret_rms)``; ``start``:
        ``(obs, episode_starts)`` of a fresh reset, else the rollout goes on from this host's last one."""
        model, venv = self.model, self.model.env
        model.policy.load_state_dict({k: torch.from_numpy(v) for k, v in params.items()})
        normalizing = isinstance(venv, _RecordingNormalize)
        if normalizing:  # a copy: in this process, ``stats`` are the learner's own
            obs_rms, venv.ret_rms = copy.deepcopy(stats)
            if venv.norm_obs:
                venv.obs_rms = obs_rms
            venv.start()
        if start is not None:
            model._last_obs, model._last_episode_starts = start
            if hasattr(self.slots, "restart"):
                self.slots.restart()
            if normalizing:
                venv.returns[:] = 0.0
        learner_rng = torch.get_rng_state()
        torch.set_rng_state(self.rng)
        try:
            if self.policy is None:
                model.collect_rollouts(venv, self.recorder, model.rollout_buffer, self.spec.n_steps)
                steps = self.recorder.steps
            else:
                steps = self._rollout()
        finally:
            self.rng = torch.get_rng_state()
            torch.set_rng_state(learner_rng)
        b = model.rollout_buffer
        buffer = {k: getattr(b, k).copy() for k in _BUFFER}
        seen = (np.concatenate(venv.seen_obs) if normalizing and venv.seen_obs else None,
                np.concatenate(venv.seen_returns) if normalizing and venv.seen_returns else None)
        return Rollout(buffer, steps, model._last_obs, model._last_episode_starts, *seen)

    def _rollout(self) -> list[tuple[list[dict], np.ndarray, np.ndarray]]:
        """SB3's ``collect_rollouts`` through ``VecNormalize`` on this host's env (SB3 2.x, written out): the
        same operations on the same arrays in the same order, so the same buffer, statistics and locals bit
        for bit (``tests/rl/test_sampling.py``), with the numpy policy, and without the tensors, copies,
        callbacks and checks between two env steps (a quarter of a host's time in SB3's loop). Returns
        each step's ``(infos, dones, rewards)`` as the callbacks see them."""
        model, policy, venv, env = self.model, self.model.policy, self.model.env, self.slots
        buffer, n_steps, gamma = model.rollout_buffer, self.spec.n_steps, model.gamma
        normalize = venv if isinstance(venv, _RecordingNormalize) else None
        low, high = model.action_space.low, model.action_space.high
        policy.set_training_mode(False)
        buffer.reset()
        steps = []
        obs, starts = model._last_obs, model._last_episode_starts
        # The rollout's action noise, drawn first: the same draws from torch's generator in the same order (its
        # only user in this loop), each a few us in a tight loop against about 0.1 ms after an env step
        noise = [draw_noise((len(obs), model.action_space.shape[0])) for _ in range(n_steps)]
        for t in range(n_steps):
            actions, values, log_probs = self.policy(obs, False, noise[t])
            env.step_async(np.clip(actions, low, high))
            new_obs, rewards, dones, infos = env.step_wait()
            if normalize is not None:  # VecNormalize.step_wait, with _RecordingNormalize's records
                new_obs, rewards = self._normalized(normalize, new_obs, rewards, dones, infos)
            steps.append((infos, dones.copy(), rewards.copy()))
            for idx, done in enumerate(dones):  # the timeout bootstrap, as SB3's loop (torch's value net)
                if (done and infos[idx].get("terminal_observation") is not None
                        and infos[idx].get("TimeLimit.truncated", False)):
                    terminal_obs = policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with torch.no_grad():
                        terminal_value = policy.predict_values(terminal_obs)[0]
                    rewards[idx] += gamma * terminal_value
            # RolloutBuffer.add (the assignments copy)
            buffer.observations[t] = obs
            buffer.actions[t] = actions.reshape((buffer.n_envs, buffer.action_dim))
            buffer.rewards[t] = rewards
            buffer.episode_starts[t] = starts
            buffer.values[t] = values.flatten()
            buffer.log_probs[t] = log_probs
            obs, starts = new_obs, dones
        buffer.pos, buffer.full = n_steps, True
        model._last_obs, model._last_episode_starts = obs, starts
        with torch.no_grad():
            values = policy.predict_values(torch.as_tensor(obs))
        buffer.compute_returns_and_advantage(last_values=values, dones=starts)
        return steps

    @staticmethod
    def _normalized_rewards(venv: _RecordingNormalize, ret: RunningMeanStd, rewards: np.ndarray) -> np.ndarray:
        """``VecNormalize._update_reward`` then ``normalize_reward`` for one or two rewards (a host's slots;
        float64, or float32 from parameter sharing, which numpy widens exactly against the float64 returns and
        statistics), in Python floats: the same IEEE double operations in numpy's order (numpy adds two
        numbers as ``a + b``; from three on its sums start from zero), so the same returns, statistics and
        rewards bit for bit, without a dozen array calls."""
        gamma, n = venv.gamma, len(rewards)
        returns = [g * gamma + r for g, r in zip(venv.returns.tolist(), rewards.tolist())]
        venv.returns = np.array(returns)
        venv.seen_returns.append(venv.returns.copy())
        if n == 1:  # the hosts' one-row update: the row and a zero variance
            batch_mean, batch_var = returns[0], 0.0
        else:  # RunningMeanStd.update: np.mean, np.var of two
            a, b = returns
            batch_mean = (a + b) / 2
            batch_var = ((a - batch_mean) * (a - batch_mean) + (b - batch_mean) * (b - batch_mean)) / 2
        mean, var, count = float(ret.mean), float(ret.var), ret.count
        delta = batch_mean - mean
        tot = count + n
        ret.mean = np.float64(mean + delta * n / tot)
        ret.var = np.float64((var * count + batch_var * n + delta * delta * count * n / tot) / tot)
        ret.count = n + count
        if not venv.norm_reward:
            return rewards.astype(np.float32)
        scale, clip = math.sqrt(float(ret.var) + venv.epsilon), venv.clip_reward
        return np.array([min(max(r / scale, -clip), clip) for r in rewards.tolist()], dtype=np.float32)

    @staticmethod
    def _normalized(venv: _RecordingNormalize, obs: np.ndarray, rewards: np.ndarray, dones: np.ndarray,
                    infos: list[dict]) -> tuple[np.ndarray, np.ndarray]:
        """``VecNormalize.step_wait`` after the vector env's step (SB3 2.x), and ``_RecordingNormalize``'s
        records: the normalised observations and rewards; the statistics and returns updated in place."""
        venv.old_obs, venv.old_reward = obs, rewards
        rms = venv.obs_rms if venv.norm_obs else None
        if (venv.training and type(rms) is RunningMeanStd and obs.ndim == 2 and obs.dtype == np.float32
                and obs.flags.c_contiguous and rms.mean.ndim == 1 and rms.mean.dtype == rms.var.dtype == np.float64):
            # the update and the normalisation in one compiled pass, bit for bit numpy's
            rms.mean, rms.var, normalized = update_and_normalize(rms.mean, rms.var, float(rms.count), obs,
                                                                 float(venv.epsilon), float(venv.clip_obs))
            rms.count = len(obs) + rms.count
            venv.seen_obs.append(obs)
        else:
            if venv.training and venv.norm_obs:
                rms.update(obs)
                venv.seen_obs.append(obs)
            normalized = venv._normalize_obs(obs, rms).astype(np.float32) if venv.norm_obs else obs
        ret = venv.ret_rms
        if (venv.training and type(ret) is RunningMeanStd and np.ndim(ret.mean) == 0 and len(rewards) <= 2
                and rewards.dtype in (np.float64, np.float32) and venv.returns.dtype == np.float64):
            rewards = Sampler._normalized_rewards(venv, ret, rewards)
        else:
            if venv.training:
                venv._update_reward(rewards)
            rewards = venv.normalize_reward(rewards)
        for idx, done in enumerate(dones):
            if done and "terminal_observation" in infos[idx]:
                infos[idx]["terminal_observation"] = venv.normalize_obs(infos[idx]["terminal_observation"])
        venv.returns[dones] = 0
        return normalized, rewards


_BUFFER = ("observations", "actions", "rewards", "returns", "episode_starts", "values", "log_probs", "advantages")


def _configure(slot, spec: SamplerSpec) -> None:
    slot.sampler = Sampler(slot, spec)


def _collect(slot, params, stats, start) -> Rollout:
    return slot.sampler.collect(params, stats, start)


def _sampling_env(env: VecEnv):
    """The :class:`HybridVecEnv` or :class:`SharedPolicyVecEnv` under ``env`` (through ``VecNormalize``
    only), else None."""
    from cbf_gym.rl.vec_env import HybridVecEnv, SharedPolicyVecEnv

    inner = env.venv if isinstance(env, VecNormalize) else env
    return inner if isinstance(inner, (HybridVecEnv, SharedPolicyVecEnv)) else None


class SampledPPO(PPO):
    """SB3's PPO, its rollouts sampled by the env hosts (the module's doc says what differs). On an env
    that is neither a :class:`~cbf_gym.rl.vec_env.HybridVecEnv` nor a
    :class:`~cbf_gym.rl.vec_env.SharedPolicyVecEnv` (under ``VecNormalize`` or not), or with gSDE, it is
    SB3's PPO."""

    _sampling = None  # the vector env whose hosts have this model's samplers
    _fresh = True

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_sampling", "_fresh"]

    def _setup_learn(self, total_timesteps, callback=None, reset_num_timesteps=True, tb_log_name="run",
                     progress_bar=False):
        last = self._last_obs
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._fresh = self._fresh or self._last_obs is not last  # the env was reset: the hosts start anew
        return out

    def _sampler_spec(self, env: VecEnv, vec: VecEnv, k: int) -> SamplerSpec:
        monitor = getattr(vec, "monitor_file", None)  # parameter sharing's: one file per host
        monitor = monitor and os.path.join(os.path.dirname(monitor), f"env{k}")
        normalize = None
        if isinstance(env, VecNormalize):
            normalize = dict(norm_obs=env.norm_obs, norm_reward=env.norm_reward, clip_obs=env.clip_obs,
                             clip_reward=env.clip_reward, gamma=env.gamma, epsilon=env.epsilon)
        return SamplerSpec(self.policy_class, dict(self.policy_kwargs), self.n_steps, self.gamma, self.gae_lambda,
                           host_seed(self.seed, k), normalize, torch.get_num_threads(),
                           bool(torch.distributions.Distribution._validate_args), monitor, getattr(vec, "_start", 0.0))

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, rollout_buffer, n_rollout_steps: int) -> bool:
        vec = _sampling_env(env)
        if vec is None or self.use_sde or n_rollout_steps != self.n_steps:
            return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        n = env.num_envs
        if self._sampling is not vec:  # the hosts get their samplers once
            vec.run_each(_configure, [(self._sampler_spec(env, vec, e),) for e in range(len(vec.hosts))])
            self._sampling = vec
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()
        params = {k: v.detach().numpy().copy() for k, v in self.policy.state_dict().items()}
        normalizing = isinstance(env, VecNormalize)
        stats = (getattr(env, "obs_rms", None), env.ret_rms) if normalizing else None
        per = n // len(vec.hosts)  # slots per host (robots per env with parameter sharing)
        starts = [((self._last_obs[e * per:(e + 1) * per], self._last_episode_starts[e * per:(e + 1) * per])
                   if self._fresh else None) for e in range(len(vec.hosts))]
        rollouts: list[Rollout] = vec.run_each(_collect, [(params, stats, s) for s in starts])
        self._fresh = False
        for name in _BUFFER:
            getattr(rollout_buffer, name)[:] = np.concatenate([r.buffer[name] for r in rollouts], axis=1)
        rollout_buffer.pos, rollout_buffer.full = rollout_buffer.buffer_size, True
        if normalizing:  # every host's share in one update, in float64 (SB3 adds each step's in float64)
            if env.norm_obs and rollouts[0].seen_obs is not None:
                env.obs_rms.update(np.concatenate([r.seen_obs for r in rollouts], dtype=np.float64))
            if rollouts[0].seen_returns is not None:
                env.ret_rms.update(np.concatenate([r.seen_returns for r in rollouts], dtype=np.float64))
        self._last_obs = np.concatenate([r.last_obs for r in rollouts])
        self._last_episode_starts = np.concatenate([r.last_episode_starts for r in rollouts])
        go_on = True
        for t in range(n_rollout_steps):
            infos = [info for r in rollouts for info in r.steps[t][0]]
            dones = np.concatenate([r.steps[t][1] for r in rollouts])
            rewards = np.concatenate([r.steps[t][2] for r in rollouts])
            new_obs = rollout_buffer.observations[t + 1] if t + 1 < n_rollout_steps else self._last_obs
            self.num_timesteps += n
            callback.update_locals({"infos": infos, "dones": dones, "rewards": rewards, "new_obs": new_obs,
                                    "actions": rollout_buffer.actions[t], "n_steps": t, "env": env,
                                    "rollout_buffer": rollout_buffer})
            if not callback.on_step():
                go_on = False
                break
            self._update_info_buffer(infos, dones)
        if not go_on:
            return False
        callback.update_locals({"rollout_buffer": rollout_buffer, "env": env})
        callback.on_rollout_end()
        return True
