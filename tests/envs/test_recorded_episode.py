"""The same seed gives the same episode: 300 steps of a random scene against a recording.

``tests/data/recorded_episodes.npz`` was recorded at commit f411b1c, before the training-speed work of
issue 31, by ``python -m tests.envs.test_recorded_episode``; the speed work must not change what an
episode is. Two streams, each 300 steps of the ``random`` scenario (train seed 0) under seeded uniform
random actions, episodes reset as in training:

- ``single``: ``MobileCBF-v0`` with the default co-agent (the paper controller) and the learner through
  the default shield (``SafetyShield``), as ``train.py`` builds it;
- ``multi``: the PettingZoo env with both robots through ``ParallelSafetyShield`` (``--multi-agent``).

Compared per step: observations, rewards, terminations and truncations, costs, the segment-model and
ground-truth distances, the applied (safe) actions, and the shield's status, rows, active rows and
intervention flag. Floats to 1e-9 absolute (compiled code may reorder a sum; a real change shows far
above it), the float32 observations to 1e-5 (a float64 change of 1e-12 may still flip the float32 rounding
of a value near 10); flags, counts and statuses exactly.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

RECORDING = Path(__file__).resolve().parents[1] / "data" / "recorded_episodes.npz"
STEPS = 300
ATOL = 1e-9
OBS_ATOL = 1e-5
FLOAT_KEYS = ("obs", "reward", "cost", "min_distance", "truth_human", "truth_robot", "safe_action", "correction")
EXACT_KEYS = ("terminated", "truncated", "status", "rows", "active_rows", "intervened")
STATUS = {"ok": 0, "relaxed": 1, "failed": 2}


def _record_step(out: dict, obs, reward, terminated, truncated, info) -> None:
    report = info["shield"]
    row = {"obs": np.asarray(obs, dtype=np.float32), "reward": reward, "terminated": terminated,
           "truncated": truncated, "cost": info["cost"], "min_distance": info["min_distance"],
           "truth_human": info["min_distance_truth"], "truth_robot": info["min_distance_robot_truth"],
           "safe_action": np.asarray(info["safe_action"], dtype=np.float64), "correction": report["correction"],
           "status": STATUS[report["status"]], "rows": report["rows"], "active_rows": report["active_rows"],
           "intervened": report["intervened"]}
    for key, value in row.items():
        out.setdefault(key, []).append(value)


def record_single(steps: int = STEPS) -> dict[str, np.ndarray]:
    """The ``single`` stream: ``MobileCBF-v0`` + the paper co-agent, the learner through the default shield."""
    import train
    from cbf_gym.rl import config as rc

    args = train.parse_args(["--algo", "ppo", "--scenario", "random", "--seed", "0"])
    env = train.make_env(args, rc.train_seeds(args), None)()
    rng = np.random.default_rng(7)
    out: dict = {}
    env.reset(seed=0)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape)
                                                            .astype(np.float32))
        _record_step(out, obs, reward, terminated, truncated, info)
        if terminated or truncated:
            env.reset()
    env.close()
    return {k: np.asarray(v) for k, v in out.items()}


def record_multi(steps: int = STEPS) -> dict[str, np.ndarray]:
    """The ``multi`` stream: both robots through ``ParallelSafetyShield`` (default shield), robot-major."""
    from cbf_gym.rl import config as rc
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    env = ParallelSafetyShield(parallel_env(scenario="random", scenario_seeds=rc.TRAIN_SEEDS))
    rng = np.random.default_rng(8)
    limits = env.unwrapped.robot_config.action_limits
    out: dict = {}
    env.reset(seed=0)
    for _ in range(steps):
        actions = {a: rng.uniform(-limits, limits) for a in env.possible_agents}
        live = {a: actions[a] for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(live)
        for agent in env.possible_agents:
            if agent in obs:
                _record_step(out, obs[agent], rewards[agent], terms[agent], truncs[agent], infos[agent])
        if not env.agents:
            env.reset()
    env.close()
    return {k: np.asarray(v) for k, v in out.items()}


STREAMS = {"single": record_single, "multi": record_multi}


@pytest.mark.parametrize("stream", sorted(STREAMS))
def test_same_seed_same_episode_as_recorded(stream):
    with np.load(RECORDING) as data:
        expected = {k.split("/", 1)[1]: data[k] for k in data.files if k.startswith(stream + "/")}
    got = STREAMS[stream]()
    assert set(got) == set(expected)
    for key in EXACT_KEYS:
        bad = np.flatnonzero(got[key] != expected[key])
        assert not bad.size, f"{stream}: {key} differs from the recording first at row {bad[0]}"
    for key in FLOAT_KEYS:
        g, e = got[key], expected[key]
        assert g.shape == e.shape, f"{stream}: {key} shape {g.shape} != recorded {e.shape}"
        same = np.isclose(g, e, rtol=0.0, atol=OBS_ATOL if key == "obs" else ATOL) | (np.isinf(g) & (g == e))
        if g.ndim > 1:
            same = same.all(axis=tuple(range(1, g.ndim)))
        bad = np.flatnonzero(~same)
        assert not bad.size, (f"{stream}: {key} differs from the recording first at row {bad[0]} "
                              f"(max abs diff {np.nanmax(np.abs(np.where(np.isinf(e), 0, g - e))):.3g})")


if __name__ == "__main__":  # re-record (only for a deliberate change, recorded in docs/design.md)
    arrays = {f"{name}/{k}": v for name, make in STREAMS.items() for k, v in make().items()}
    np.savez_compressed(RECORDING, **arrays)
    print(f"wrote {RECORDING} ({os.path.getsize(RECORDING)} bytes)")
