r"""Behaviour cloning: warm-start a policy from a controller's actions (``train.py --bc-teacher``).

A policy trained from scratch among the humans never learned the task on
this machine (``docs/rl.md``). Cloning a controller that already does it
(``ours``) gives PPO a start at the controller's level, from which it can
only have to improve.

:func:`collect_demonstrations` drives every robot of the training env (the
PettingZoo env behind its shield, as ``train.py`` builds it) with the teacher
and records, per robot and step, the observation the policy will see (through
the policy pipeline of training, :class:`cbf_gym.rl.pipeline.PolicyPipeline`)
and the teacher's action normalised to [-1, 1] by the limits (the policy's
action space). The executed action is the teacher's plus Gaussian noise of
``noise`` x the limits (DART, Laskey et al. 2017): the recorded states then
include the small departures a clone makes, each labelled with the teacher's
correction. It also records the discounted return-to-go of each robot's
episode, so that the critic starts fitted too (:func:`behaviour_clone`): a
PPO update with a random critic's advantages would undo the clone first.

:func:`behaviour_clone` fits the mean of an SB3 Gaussian policy to the actions
by mean squared error and the value net to the returns, on observations
already normalised as the policy sees them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from cbf_gym.rl.pipeline import PolicyPipeline

__all__ = ["Demonstrations", "collect_demonstrations", "behaviour_clone"]


@dataclass(frozen=True)
class Demonstrations:
    """Teacher data, one row per robot and step.

    Attributes:
        obs: Observations (N, n), float32, as the policy sees them (the pipeline's; not normalised).
        actions: The teacher's actions over the limits, clipped to [-1, 1], (N, 11).
        returns: Discounted return-to-go of the row's robot-episode (N,), ``gamma`` of the collection.
        episodes: Robot-episodes recorded (complete ones only).
        reached: Fraction of those that reached their target.
        collided: Fraction of those that ended in a contact.
    """

    obs: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    episodes: int
    reached: float
    collided: float


def collect_demonstrations(env, teacher: Callable[[int], Any], steps: int, seeds: list[int], *, gamma: float,
                           noise: float = 0.0, seed: int = 0, intervention_penalty: float = 0.0,
                           pipeline: Callable[[], PolicyPipeline] = PolicyPipeline,
                           progress: bool = False) -> Demonstrations:
    """Run ``teacher`` on every robot of ``env`` for at least ``steps`` env steps (whole episodes).

    Args:
        env: A PettingZoo parallel env of :mod:`envs.mobile_cbf_v0` (usually behind
            :class:`shields.ParallelSafetyShield`); its infos carry ``world`` and ``robot_index``.
        teacher: ``teacher(robot_index)`` builds the agent of one robot (:func:`agents.make_agent`).
        steps: Env steps to record at least; the episode under way at that count is finished.
        seeds: Scenario seeds, visited in a shuffled order (``options={"scenario_seed": ...}``).
        gamma: Discount of the returns.
        noise: Executed action = teacher's + N(0, noise^2) x the limits, clipped to the limits.
        seed: Seed of the order of the scenarios, the env resets and the noise.
        intervention_penalty: Subtracted x the shield's correction from the reward, as in training.
        pipeline: ``() -> PolicyPipeline`` of training, one per robot: the observation recorded is its
            :meth:`~PolicyPipeline.observe` (hidden humans, egocentric layout) of the env's. Its residual is
            not supported (the labels are the teacher's whole action).
    """
    if steps < 1:
        raise ValueError(f"collect_demonstrations: steps={steps} must be >= 1")
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"collect_demonstrations: noise={noise!r} must be a finite number >= 0")
    if not seeds:
        raise ValueError("collect_demonstrations: seeds must not be empty")
    if pipeline().residual is not None:
        raise ValueError("collect_demonstrations: a residual pipeline is not supported (the labels are the "
                         "teacher's whole action)")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(seeds))
    base = env.unwrapped
    limits = base.limits.astype(float)
    names = list(base.possible_agents)
    agents = [teacher(i) for i in range(len(names))]
    pipelines = [pipeline() for _ in names]
    obs_rows, act_rows, ret_rows = [], [], []
    episodes = reached = collided = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc="demonstrations", unit="step")
    done_steps, k = 0, 0
    while done_steps < steps:
        scenario = seeds[int(order[k % len(order)])]
        obs, infos = env.reset(seed=int(rng.integers(2**31)), options={"scenario_seed": int(scenario)})
        k += 1
        for agent in agents:
            agent.reset(seed=int(rng.integers(2**31)))
        for p in pipelines:
            p.reset()
        trace: dict[str, list] = {a: [] for a in names}  # (obs, action, reward) per step
        while env.agents:
            actions, labels = {}, {}
            seen = {}
            for a in env.agents:
                i = names.index(a)
                seen[a] = pipelines[i].observe(obs[a], infos[a]["world"], infos[a]["robot_index"])
                act = np.asarray(agents[i].act(obs[a], infos[a]), dtype=float)
                labels[a] = np.clip(act / limits, -1.0, 1.0)
                if noise:
                    act = act + noise * limits * rng.standard_normal(act.shape)
                actions[a] = np.clip(act, -limits, limits)
            obs, rewards, terms, truncs, infos = env.step(actions)
            for a in actions:
                reward = float(rewards[a])
                if intervention_penalty and "shield" in infos[a]:
                    reward -= intervention_penalty * float(infos[a]["shield"]["correction"])
                trace[a].append((seen[a], labels[a], reward))
                if terms[a] or truncs[a]:
                    episodes += 1
                    reached += bool(infos[a]["reached"])
                    collided += bool(infos[a]["collision"])
            done_steps += 1
            if bar is not None:
                bar.update(1)
        for rows in trace.values():
            ret, returns = 0.0, []
            for _, _, r in reversed(rows):
                ret = r + gamma * ret
                returns.append(ret)
            obs_rows.extend(o for o, _, _ in rows)
            act_rows.extend(a for _, a, _ in rows)
            ret_rows.extend(reversed(returns))
    if bar is not None:
        bar.close()
    return Demonstrations(np.asarray(obs_rows, np.float32), np.asarray(act_rows, np.float32),
                          np.asarray(ret_rows, np.float32), episodes, reached / max(episodes, 1),
                          collided / max(episodes, 1))


def behaviour_clone(policy, obs: np.ndarray, actions: np.ndarray, returns: np.ndarray | None = None, *,
                    epochs: int = 20, batch_size: int = 256, learning_rate: float = 1e-3, seed: int = 0,
                    validation: float = 0.1) -> dict[str, float]:
    """Fit an SB3 ``ActorCriticPolicy``: its action mean to ``actions`` and, given ``returns``, its value.

    ``obs`` must be normalised as the policy sees them (``VecNormalize.normalize_obs``). A held-out
    ``validation`` fraction of the rows measures the fit. Returns the final training and validation
    action MSE (in normalised units, per action component) and the value MSE.
    """
    import torch

    obs, actions = np.asarray(obs, np.float32), np.asarray(actions, np.float32)
    if obs.ndim != 2 or actions.ndim != 2 or len(obs) != len(actions) or len(obs) < 2:
        raise ValueError(f"behaviour_clone: obs {obs.shape} and actions {actions.shape} must be (N, n), (N, m)")
    if not (np.isfinite(obs).all() and np.isfinite(actions).all()):
        raise ValueError("behaviour_clone: the demonstrations contain NaN or inf")
    if epochs < 1 or batch_size < 1:
        raise ValueError(f"behaviour_clone: epochs={epochs} and batch_size={batch_size} must be >= 1")
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(obs))
    n_val = int(round(validation * len(obs)))
    val, train = perm[:n_val], perm[n_val:]
    device = policy.device
    o = torch.as_tensor(obs, device=device)
    a = torch.as_tensor(actions, device=device)
    r = None if returns is None else torch.as_tensor(np.asarray(returns, np.float32), device=device)
    # the value loss in units of the returns' variance, so that neither fit swamps the other
    value_weight = 1.0 / (float(np.var(returns)) + 1e-6) if returns is not None else 0.0
    params = [p for name, p in policy.named_parameters() if name != "log_std"]
    optim = torch.optim.Adam(params, lr=learning_rate)
    torch.manual_seed(seed)

    def losses(idx):
        features = policy.extract_features(o[idx])
        latent_pi, latent_vf = policy.mlp_extractor(features)
        act_loss = torch.mean((policy.action_net(latent_pi) - a[idx]) ** 2)
        value_loss = (torch.mean((policy.value_net(latent_vf).squeeze(-1) - r[idx]) ** 2) if r is not None
                      else torch.zeros((), device=device))
        return act_loss, value_loss

    policy.set_training_mode(True)
    for _ in range(epochs):
        for start in range(0, len(train), batch_size):
            act_loss, value_loss = losses(torch.as_tensor(train[start:start + batch_size], device=device))
            optim.zero_grad()
            (act_loss + value_weight * value_loss).backward()
            optim.step()
        train = train[rng.permutation(len(train))]
    policy.set_training_mode(False)
    with torch.no_grad():
        result = {}
        for name, idx in (("train", train), ("validation", val)):
            if len(idx):
                act_loss, value_loss = losses(torch.as_tensor(idx, device=device))
                result[f"{name}_action_mse"] = float(act_loss)
                result[f"{name}_value_mse"] = float(value_loss)
    return result
