"""The oracle study's ``@default`` variants (``experiments/oracle_prediction.py``): the oracle's action through
the default shield, whose prediction must stay its own."""

from __future__ import annotations

import numpy as np

from cbf_gym.config import PredictiveConfig, WorldConfig
from cbf_gym.lookahead.prediction import HumanPredictor
from cbf_gym.rollout import episode_world, make_episode_env
from cbf_gym.scenarios import HumanPath, get_scenario

SEED = 5003  # a training seed with humans in range from the start


def test_through_default_the_oracle_predicts_for_the_teacher_only(monkeypatch):
    from agents import make_agent
    from cbf_gym.overrides import parse_overrides
    from experiments import oracle_prediction as op

    monkeypatch.setattr(HumanPredictor, "update", HumanPredictor.update)  # restored after the test
    op._install()
    seen: list[tuple[int, float, object]] = []  # (predictor, time, prediction) of every update
    oracle_update = HumanPredictor.update

    def record(self, time, keypoints, velocity, age=None):
        prediction = oracle_update(self, time, keypoints, velocity, age)
        seen.append((id(self), float(time), prediction))
        return prediction

    monkeypatch.setattr(HumanPredictor, "update", record)
    world = WorldConfig()
    paths = [HumanPath(spec) for spec in get_scenario("random", seed=SEED, n_robots=2, d_min=world.d_min).humans]
    steps = PredictiveConfig().steps
    monkeypatch.setattr(op, "_ORACLE", dict(paths=paths, variant="path", steps=steps, dt=world.dt))
    teacher = make_agent("ours", robot_index=0, overrides=parse_overrides(["shield.predictive.route_memory=false"]))
    agent = op.ThroughDefault(teacher, 0)
    agent.reset(seed=0)
    env, options = make_episode_env("random", SEED, episode_world(max_steps=15))
    try:
        obs, infos = env.reset(seed=SEED, options=options)
        while env.agents:
            actions = {a: np.zeros(11) for a in env.agents}
            actions["robot_0"] = agent.act(obs["robot_0"], infos["robot_0"])
            obs, _, _, _, infos = env.step(actions)
    finally:
        env.close()
    teacher_id = id(teacher.shield.filter.predictor)
    shield_id = id(agent.shield.filter.predictor)
    assert {pid for pid, _, _ in seen} == {teacher_id, shield_id}
    differs = 0
    for pid, time, prediction in seen:
        if prediction.size == 0:
            continue
        times = time + world.dt * np.arange(1, steps + 1)
        now = np.array([p.state(time)[0] for p in paths])
        truth = prediction.centre[None] + np.stack([p.state(times)[0] for p in paths], axis=1) - now[None]
        if pid == teacher_id:  # the teacher's search is given the humans' true future
            np.testing.assert_allclose(prediction.future[0], truth, atol=1e-9)
        else:  # the default shield keeps its model and route memory
            axes = prediction.future[0] if prediction.future is not None else prediction.centre[None]
            differs += not np.allclose(axes[:truth.shape[0]], truth, atol=1e-3)
    assert differs >= 5
    assert op._ORACLE["off"] is False  # the flag is down again between the default shield's steps
