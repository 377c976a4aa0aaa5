"""The env's reward, recomputed term by term from what the env reports in ``info``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbf_gym.config import RewardConfig, WorldConfig
from envs.mobile_cbf_v0 import parallel_env

TERMS = RewardConfig(progress=2.0, success=7.0, collision=-3.0, cost=-0.5, time=-0.02, precision=1.5)


def expected_reward(cfg: WorldConfig, before: float, info: dict) -> float:
    r, tol, after = cfg.reward, cfg.goal_tolerance, info["goal_distance"]
    reached = after < tol
    return (r.progress * (before - after) + r.time + r.success * reached + r.collision * info["collision"]
            + r.cost * info["cost"] + r.precision * (math.log(before + tol) - math.log(after + tol)))


@pytest.mark.parametrize("scenario", ["paper", "dense"])
def test_every_reward_term_matches_the_info(scenario: str) -> None:
    cfg = WorldConfig(max_steps=60, goal_tolerance=0.3, reward=TERMS)
    env = parallel_env(scenario=scenario, world_config=cfg)
    try:
        _, infos = env.reset(seed=3)
        before = {a: infos[a]["goal_distance"] for a in env.agents}
        rng, seen_cost = np.random.default_rng(0), False
        while env.agents:
            actions = {a: 0.3 * rng.uniform(env.action_space(a).low, env.action_space(a).high) for a in env.agents}
            _, rewards, _, _, infos = env.step(actions)
            for agent, reward in rewards.items():
                assert reward == pytest.approx(expected_reward(cfg, before[agent], infos[agent]), abs=1e-9)
                before[agent] = infos[agent]["goal_distance"]
                seen_cost |= infos[agent]["cost"] > 0
        assert seen_cost  # the cost term took part
    finally:
        env.close()


def test_precision_term_is_off_by_default_and_a_potential() -> None:
    assert RewardConfig().precision == 0.0
    # potential-based: summed over any path it depends only on the ends
    tol, path = 0.05, [4.0, 3.1, 3.5, 0.7, 0.2, 0.04]
    total = sum(math.log((a + tol) / (b + tol)) for a, b in zip(path, path[1:]))
    assert total == pytest.approx(math.log((path[0] + tol) / (path[-1] + tol)))


@pytest.mark.parametrize("name", ["progress", "precision", "time"])
@pytest.mark.parametrize("value", [math.nan, math.inf, "1"])
def test_reward_terms_must_be_finite_numbers(name: str, value) -> None:
    with pytest.raises(ValueError, match=name):
        RewardConfig(**{name: value})
