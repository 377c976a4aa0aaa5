"""``<agent>@<shield>`` (agents.shielded): any agent without a QP of its own, projected by the one shield step."""

from __future__ import annotations

import numpy as np
import pytest

from agents import DCBF_AGENTS, make_agent
from agents.adversarial import ChaseAgent
from agents.shielded import ShieldedAgent
from cbf_gym.config import WorldConfig
from cbf_gym.rollout import run_episode
from cbf_gym.shield import SHIELD_NAMES, Shield, shield_config
from envs.mobile_cbf_v0 import parallel_env


def _episode(agents: dict, steps: int, scenario: str = "dense", seed: int = 0):
    """(per step, {robot: (observation, info, action)}) of ``agents`` on one episode."""
    env = parallel_env(scenario=scenario, world_config=WorldConfig(max_steps=steps))
    for i, agent in enumerate(agents.values()):
        agent.reset(seed=seed * 100 + i)
    obs, infos = env.reset(seed=seed)
    trace = []
    try:
        while env.agents:
            actions = {a: agents[a].act(obs[a], infos[a]) for a in env.agents}
            trace.append({a: (obs[a], infos[a], actions[a]) for a in env.agents})
            obs, _, _, _, infos = env.step(actions)
    finally:
        env.close()
    return trace


def test_chase_through_a_shield_is_chase_then_that_shield_s_step():
    """The product function against the two pieces assembled by hand: chase's action, then a shield of its own."""
    names = ("robot_0", "robot_1")
    through = {a: make_agent("chase@threat", robot_index=i) for i, a in enumerate(names)}
    trace = _episode(through, 30)
    by_hand = {a: (ChaseAgent(i), Shield(shield_config("threat"))) for i, a in enumerate(names)}
    intervened = 0
    for step in trace:
        for a, (obs, info, action) in step.items():
            chase, shield = by_hand[a]
            expected = shield.step(info["world"], info["robot_index"], chase.act(obs, info))
            np.testing.assert_array_equal(action, expected.action)
            intervened += expected.report["intervened"]
    assert intervened > 0  # chase runs at people: the shield had work to do
    last = through["robot_0"]
    assert {"qp", "intervened", "correction"} <= set(dir(last.last)) and last.report["status"] in ("ok", "relaxed",
                                                                                                    "failed")


def test_at_none_is_the_agent_itself():
    trace = _episode({"robot_0": make_agent("chase@none", 0), "robot_1": make_agent("chase@none", 1)}, 10)
    plain = _episode({"robot_0": make_agent("chase", 0), "robot_1": make_agent("chase", 1)}, 10)
    for a, b in zip(trace, plain):
        for robot in a:
            np.testing.assert_array_equal(a[robot][2], b[robot][2])
    assert make_agent("chase@none").shield is None


def test_the_rollout_traces_the_shield_of_an_at_agent():
    """``cbf_gym.rollout`` reads ``agent.last``: the shielded chase's rows count interventions, the bare one's none."""
    shielded = run_episode("chase@default", "dense", 0, max_steps=25)["rows"]
    bare = run_episode("chase", "dense", 0, max_steps=25)["rows"]
    assert max(r["intervention_rate"] for r in shielded) > 0
    assert all(r["intervention_rate"] == 0 for r in bare)


@pytest.mark.parametrize("shield", ["default", "threat", "none"])
def test_every_scripted_agent_goes_through_any_shield(shield):
    for name in ("nominal", "random", "chase", "bangbang", "dwa_apf"):
        agent = make_agent(f"{name}@{shield}", robot_index=1)
        assert isinstance(agent, ShieldedAgent) and agent.name == f"{name}@{shield}" and agent.robot_index == 1
        expected = None if shield == "none" else shield_config(shield)
        assert (agent.shield.config if agent.shield is not None else None) == expected


@pytest.mark.parametrize("name", DCBF_AGENTS)
def test_an_agent_with_its_own_qp_names_nominal_at_the_shield_instead(name):
    with pytest.raises(ValueError, match=f"has its own QP; ask for 'nominal@threat'"):
        make_agent(f"{name}@threat")


def test_bad_shields_and_double_shields_are_value_errors():
    with pytest.raises(ValueError, match="unknown shield 'nosuch'; known: " + ", ".join(SHIELD_NAMES)):
        make_agent("chase@nosuch")
    with pytest.raises(ValueError, match="'chase@threat'"):
        make_agent("chase@default@threat")
