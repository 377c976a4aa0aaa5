"""Ray: the evaluation executor against the process pool, the RLlib adapter's episode ends, RLlib through the shield.

Skipped without the ``ray`` extra. Every Ray here is a private local instance with at most 2 CPUs (never a
cluster found on the machine: see the stray-address test).
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

from gymnasium import spaces  # noqa: E402

from cbf_gym.rollout.executors import make_executor  # noqa: E402
from evaluate import run_jobs  # noqa: E402

TIMING = ("step_time_ms_median", "step_time_ms_p99")


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def test_ray_rows_equal_pool_rows():
    jobs = [("paper", "paper", 0, 8, None, None), ("ours", "random", 3, 8, None, None)]
    pool = run_jobs(jobs, workers=1, progress=False, executor="pool")
    ray = run_jobs(jobs, workers=2, progress=False, executor="ray")
    rows_pool = [r for res in pool for r in res["rows"]]
    rows_ray = [r for res in ray for r in res["rows"]]
    assert len(rows_pool) == len(rows_ray) == 4
    for p, r in zip(rows_pool, rows_ray):
        assert p.keys() == r.keys()
        differ = [k for k in p if k not in TIMING and not _same(p[k], r[k])]
        assert not differ, differ
    assert [res["trace"]["robot_0"]["min_distance"] for res in pool] == \
        [res["trace"]["robot_0"]["min_distance"] for res in ray]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bad_address_is_a_clear_error_not_a_hang():
    address = f"127.0.0.1:{_free_port()}"  # nothing listens there
    start = time.perf_counter()
    with pytest.raises(ConnectionError, match="no Ray cluster answers at 127.0.0.1"):
        make_executor("ray", workers=1, address=address, connect_timeout=1.0)
    assert time.perf_counter() - start < 30
    with pytest.raises(ValueError, match="HOST:PORT"):
        make_executor("ray", address="no-port-here", connect_timeout=1.0)
    with pytest.raises(ValueError, match="use it with --executor ray"):
        make_executor("pool", address=address)


def test_without_an_address_a_private_ray_starts_beside_a_stray_cluster(monkeypatch):
    """A cluster's address left in the environment (as ``RAY_ADDRESS``; ``ray start`` leaves it in
    /tmp/ray/ray_current_cluster, which Ray reads the same way) must not be joined without ``--address``:
    Ray would connect there and refuse the CPU count (``ValueError: When connecting to an existing cluster,
    num_cpus and num_gpus must not be provided``). Nothing listens at the stray address here, so joining it
    could not succeed either."""
    import ray

    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{_free_port()}")
    with make_executor("ray", workers=1) as executor:
        assert ray.is_initialized() and executor.workers == 1  # its own instance, of the CPUs asked for
        assert list(executor.imap(abs, [-2, 3, -5])) == [2, 3, 5]
    assert not ray.is_initialized()  # stopped on close


class _MixedEnd:
    """A two-robot ParallelEnv whose first step terminates robot_0 and truncates robot_1."""

    possible_agents = ["robot_0", "robot_1"]

    def __init__(self) -> None:
        self.agents: list[str] = []
        self.box = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def observation_space(self, agent):
        return self.box

    def action_space(self, agent):
        return self.box

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {a: np.zeros(2, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        obs = {a: np.zeros(2, np.float32) for a in self.agents}
        terms, truncs = {"robot_0": True, "robot_1": False}, {"robot_0": False, "robot_1": True}
        self.agents = []
        return obs, {a: 0.0 for a in obs}, terms, truncs, {a: {} for a in obs}

    def close(self):
        pass


def test_mixed_terminated_truncated_step_ends_the_episode():
    from cbf_gym.rl.rllib_env import RLlibMultiAgentEnv

    env = RLlibMultiAgentEnv(_MixedEnd())
    env.reset(seed=0)
    _, _, terminateds, truncateds, _ = env.step({a: np.zeros(2) for a in env.possible_agents})
    assert terminateds["robot_0"] and not terminateds["robot_1"]  # each agent keeps its own flags
    assert truncateds["robot_1"] and not truncateds["robot_0"]
    assert terminateds["__all__"] and truncateds["__all__"]
    assert env.agents == []
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({})
    env.reset()
    assert env.agents == env.possible_agents


def test_one_agent_done_the_episode_goes_on():
    from cbf_gym.rl.rllib_env import all_done

    assert not all_done({"robot_0": True}, {}, ["robot_0", "robot_1"])
    assert all_done({"robot_0": True}, {"robot_1": True}, ["robot_0", "robot_1"])


def test_rllib_trains_through_the_shield_and_the_checkpoint_evaluates(tmp_path):
    import train_rllib
    from evaluate import run_episode

    out = tmp_path / "run"
    summary = train_rllib.main(["--iterations", "1", "--train-batch-size", "60", "--minibatch-size", "30",
                                "--num-epochs", "1", "--max-steps", "20", "--env-runners", "0",
                                "--policies", "separate", "--scenario", "paper", "--out", str(out)])
    audit = summary["shield_audit"]
    assert audit["steps"] > 0 and audit["steps"] == audit["agent_steps_sampled"]  # every agent step audited
    assert audit["unsafe_applied"] == 0
    assert summary["modules"] == ["robot_0", "robot_1"]
    res = run_episode(f"rllib:{out}", "paper", 0, max_steps=5)
    assert len(res["rows"]) == 2 and all(r["steps"] == 5 for r in res["rows"])
    assert len(res["trace"]["robot_0"]["status"]) == 5  # every step went through the shield
