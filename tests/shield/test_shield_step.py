"""The one shield step (:mod:`cbf_gym.shield`): every path through the shield, one world's parameters.

- every caller (both wrappers, each DCBF agent, each committed SB3 model, the
  residual wrapper) survives heavy sensor faults with finite actions within
  the limits;
- a policy through the wrapper and the same policy as an agent apply the
  same action;
- an env with ``dt = 0.2`` gives every agent and shield 0.2, and a component
  built for another world raises a ``ValueError`` naming both values.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from agents import make_agent
from agents.base import Agent
from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.shield import Shield, shield_config
from envs.faults import SensorFaults
from envs.mobile_cbf_v0 import parallel_env
from shields import ParallelSafetyShield, SafetyShield

LIMITS = RobotConfig().action_limits
FAULTS = dict(dropout_prob=0.5, recover_prob=0.2, keypoint_prob=0.2, seed=0)
DCBF_AGENTS = ("paper", "proximity", "ours", "blend", "all")


def _model_names() -> list[str]:
    from agents.sb3_agent import MODEL_NAMES

    return sorted(MODEL_NAMES)


def _run_agents(env, agents: dict[str, Agent], steps: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    obs, infos = env.reset(seed=seed)
    for agent in agents.values():
        agent.reset(seed=seed)
    applied = []
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: agents[a].act(obs[a], infos[a]) for a in env.agents}
        for a, action in actions.items():
            assert action.shape == (11,) and np.isfinite(action).all(), a
            assert np.all(np.abs(action) <= LIMITS * (1 + 1e-9)), a
        applied.append(actions)
        obs, _, _, _, infos = env.step(actions)
    return applied


@pytest.mark.parametrize("name", DCBF_AGENTS + ("dwa_apf",))
def test_every_controller_runs_through_heavy_dropout(name):
    env = SensorFaults(parallel_env(scenario="dense", world_config=WorldConfig(max_steps=25)), **FAULTS)
    agents = {a: make_agent(name, robot_index=i) for i, a in enumerate(env.possible_agents)}
    applied = _run_agents(env, agents, 25)
    assert len(applied) >= 2
    lost = [agents[a].report["lost_tracks"] for a in env.possible_agents if getattr(agents[a], "report", None)]
    assert name == "dwa_apf" or lost  # the DCBF agents report their tracks like the wrappers
    env.close()


@pytest.mark.parametrize("name", _model_names())
def test_every_committed_model_runs_through_heavy_dropout(name):
    """The learned policies (the ones that need the shield most) under the sensor faults of tests/shield/test_faults.py."""
    env = SensorFaults(parallel_env(scenario="paper", world_config=WorldConfig(max_steps=12)), **FAULTS)
    agents = {a: make_agent(name, robot_index=i) for i, a in enumerate(env.possible_agents)}
    _run_agents(env, agents, 12)
    shielded = [agents[a] for a in env.possible_agents if agents[a].shield is not None]
    for agent in shielded:
        assert agent.report["status"] in ("ok", "relaxed", "failed")
    env.close()


def test_the_residual_pipeline_with_threat_features_runs_through_heavy_dropout():
    from cbf_gym.rl.config import PolicySpec
    from cbf_gym.rl.pipeline import PolicyPipeline
    from cbf_gym.rl.wrappers import PolicyWrapper

    base = gym.make("MobileCBF-v0", co_agent="paper", scenario="dense", world_config=WorldConfig(max_steps=20))
    base.unwrapped.parallel = SensorFaults(base.unwrapped.parallel, **FAULTS)
    spec = PolicySpec(residual=0.3, threat_features=True)
    env = PolicyWrapper(SafetyShield(base), PolicyPipeline(spec, base.unwrapped.parallel.robot_config))
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 11).astype(np.float32))
        assert np.isfinite(obs).all() and np.isfinite(info["safe_action"]).all()
        if terminated or truncated:
            break
    env.close()


@pytest.mark.parametrize("wrapper", ["gym", "parallel"])
def test_wrappers_run_through_heavy_dropout(wrapper):
    rng = np.random.default_rng(1)
    if wrapper == "parallel":
        env = ParallelSafetyShield(SensorFaults(parallel_env(scenario="dense", world_config=WorldConfig(max_steps=20)),
                                                **FAULTS))
        env.reset(seed=0)
        while env.agents:
            _, _, _, _, infos = env.step({a: rng.uniform(-LIMITS, LIMITS) for a in env.agents})
            for a, info in infos.items():
                assert np.isfinite(info["safe_action"]).all()
                assert info["shield"]["status"] in ("ok", "relaxed", "failed")
        env.close()
        return
    base = gym.make("MobileCBF-v0", co_agent="paper", scenario="dense", world_config=WorldConfig(max_steps=20))
    base.unwrapped.parallel = SensorFaults(base.unwrapped.parallel, **FAULTS)
    env = SafetyShield(base)
    env.reset(seed=0)
    for _ in range(20):
        _, _, term, trunc, info = env.step(rng.uniform(-LIMITS, LIMITS))
        assert np.isfinite(info["safe_action"]).all()
        if term or trunc:
            break
    env.close()


class _Scripted(Agent):
    """A policy that ignores the world: the same sequence of random actions, shielded or not."""

    def __init__(self, robot_index: int = 0, shield: str | None = None) -> None:
        super().__init__(robot_index)
        self.rng = np.random.default_rng(7 + robot_index)
        self.shield = Shield(shield_config(shield)) if shield else None

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(7 + self.robot_index)
        if self.shield is not None:
            self.shield.reset()

    def act(self, observation, info):
        nu = self.rng.uniform(-LIMITS, LIMITS)
        if self.shield is None:
            return nu
        return self.shield.step(info["world"], info["robot_index"], nu).action


@pytest.mark.parametrize("mode", ["default", "threat", "per_body_margin"])
def test_the_wrapper_and_an_agent_apply_the_same_action(mode):
    """The same policy through ParallelSafetyShield and as a shielded agent: the same applied actions."""
    def episode(shielded_env: bool):
        env = parallel_env(scenario="dense", world_config=WorldConfig(max_steps=30))
        if shielded_env:
            env = ParallelSafetyShield(env, mode=mode)
        agents = {a: _Scripted(i, None if shielded_env else mode) for i, a in enumerate(env.possible_agents)}
        obs, infos = env.reset(seed=3)
        for agent in agents.values():
            agent.reset()
        out = []
        while env.agents:
            actions = {a: agents[a].act(obs[a], infos[a]) for a in env.agents}
            obs, _, _, _, infos = env.step(actions)
            out.append({a: infos[a]["world"].robot_velocity[infos[a]["robot_index"]] for a in infos})
        env.close()
        return out

    wrapped, as_agent = episode(True), episode(False)
    assert len(wrapped) == len(as_agent) > 5
    for w, g in zip(wrapped, as_agent):
        for a in w:
            np.testing.assert_array_equal(w[a], g[a])


# -- one source for dt, D_min and the limits ------------------------------------------------------------


def test_every_agent_and_shield_takes_the_worlds_dt():
    world = WorldConfig(dt=0.2, max_steps=4)
    env = ParallelSafetyShield(parallel_env(scenario="paper", world_config=world))
    assert env.shield.filter.dt == 0.2 and env.shield.filter.d_min == world.d_min
    obs, infos = env.reset(seed=0)
    names = DCBF_AGENTS + ("dwa_apf", "nominal") + tuple(_model_names()[:1])
    agents = {n: make_agent(n, robot_index=0) for n in names}
    for name, agent in agents.items():
        agent.reset(seed=0)
        agent.act(obs["robot_0"], infos["robot_0"])
        shield = getattr(agent, "shield", None)
        if shield is not None:
            assert shield.filter.dt == 0.2, name
    single = SafetyShield(gym.make("MobileCBF-v0", world_config=world))
    assert single.shield.filter.dt == 0.2
    single.close()
    env.close()


def test_a_dt_mismatch_names_both_values():
    env = parallel_env(scenario="paper", world_config=WorldConfig(dt=0.2, max_steps=3))
    _, infos = env.reset(seed=0)
    shield = Shield(ShieldConfig(), world=WorldConfig(dt=0.1))
    with pytest.raises(ValueError, match=r"dt=0\.1.*dt=0\.2"):
        shield.step(infos["robot_0"]["world"], 0, np.zeros(11))
    from agents.dwa_apf import DWAAPFAgent

    with pytest.raises(ValueError, match=r"dt=0\.1.*dt=0\.2"):
        DWAAPFAgent(0, dt=0.1).act(None, infos["robot_0"])
    env.close()


def test_d_min_has_one_source():
    env = parallel_env(scenario="paper", world_config=WorldConfig(d_min=0.7, max_steps=3))
    _, infos = env.reset(seed=0)
    shield = Shield(ShieldConfig())
    shield.step(infos["robot_0"]["world"], 0, np.zeros(11))
    assert shield.filter.d_min == 0.7
    with pytest.raises(ValueError, match=r"d_min=0\.5.*d_min=0\.7"):
        Shield(ShieldConfig(d_min=0.5)).step(infos["robot_0"]["world"], 0, np.zeros(11))
    Shield(ShieldConfig(d_min=0.7)).step(infos["robot_0"]["world"], 0, np.zeros(11))  # repeating it is fine
    env.close()


def test_the_worlds_robot_limits_reach_the_agents():
    slow = replace(RobotConfig(), wheel_speed_limit=5.0)
    env = parallel_env(scenario="paper", robot_config=slow, world_config=WorldConfig(max_steps=3))
    obs, infos = env.reset(seed=0)
    for name in ("nominal", "paper", "random"):
        action = make_agent(name, robot_index=0).act(obs["robot_0"], infos["robot_0"])
        assert np.all(np.abs(action[:4]) <= 5.0 + 1e-9), name
    with pytest.raises(ValueError, match="robot"):
        make_agent("nominal", robot_index=0, robot=RobotConfig()).act(obs["robot_0"], infos["robot_0"])
    env.close()


def test_shield_rejects_bad_actions_and_stops_on_nan():
    env = parallel_env(scenario="paper", world_config=WorldConfig(max_steps=3))
    _, infos = env.reset(seed=0)
    shield = Shield()
    world = infos["robot_0"]["world"]
    with pytest.raises(ValueError, match=r"action of the policy: expected shape \(11,\)"):
        shield.step(world, 0, np.zeros(10))
    step = shield.step(world, 0, np.full(11, np.nan))
    assert step.report["invalid_action"] and np.isfinite(step.action).all()
    env.close()


def test_every_default_constructor_builds_the_products_shield():
    """ShieldConfig(), shield_config(), the name 'default', Shield(), SafetyFilter(), both wrappers, a policy through
    '@default', train.py's --shield: one shield; agent ours is that shield plus the DCLF row, nothing else."""
    from agents.shielded import through_shield
    from cbf_gym.modes import DEFAULT_MODE
    from cbf_gym.shield import SafetyFilter

    default = ShieldConfig()
    assert default.mode == DEFAULT_MODE == "lookahead" and default.passive and not default.use_dclf
    env = parallel_env(scenario="paper", world_config=WorldConfig(max_steps=3))
    single = SafetyShield(gym.make("MobileCBF-v0", world_config=WorldConfig(max_steps=3)))
    import train

    built = {"shield_config()": shield_config(), "shield_config('default')": shield_config("default"),
             "Shield()": Shield().config, "SafetyFilter()": SafetyFilter().config,
             "ParallelSafetyShield(env)": ParallelSafetyShield(env).config, "SafetyShield(env)": single.config,
             "chase@default": make_agent("chase@default").shield.config,
             "through_shield(.., 'default')": through_shield(make_agent("nominal"), "default").shield.config,
             "train.py --shield": train.make_parallel_env(train.parse_args([]), [0]).config}
    for name, config in built.items():
        assert config == default, name
    assert make_agent("ours").shield.config == replace(default, use_dclf=True)
    assert make_agent("paper").shield.config == ShieldConfig(mode="threat", passive=False, use_dclf=True)
    single.close()
    env.close()


def test_an_unknown_mode_or_shield_is_a_value_error_naming_the_known_ones():
    from cbf_gym.modes import ShieldMode

    with pytest.raises(ValueError, match="unknown pairs"):
        ShieldMode("x", "nearest")
    with pytest.raises(ValueError, match="mode='nope': known modes: threat"):
        ShieldConfig(mode="nope")
    from cbf_gym.modes import shield_mode

    with pytest.raises(ValueError, match="unknown shield mode 'nope'"):
        shield_mode("nope")
    with pytest.raises(ValueError, match="unknown shield 'predictive'; known shields: default, threat"):
        shield_config("predictive")
