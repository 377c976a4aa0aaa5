"""The oracle study (``experiments/oracle_prediction.py``): its predictor is handed to the teacher's shield, and
through the default shield (``@default``) the outer shield keeps its own prediction."""

from __future__ import annotations

import numpy as np

from cbf_gym.config import WorldConfig
from cbf_gym.lookahead.prediction import HumanPredictor
from cbf_gym.overrides import parse_overrides
from cbf_gym.rollout import episode_world, make_episode_env
from cbf_gym.scenarios import HumanPath, get_scenario

SEED = 5003  # a training seed with humans in range from the start


class Recording:
    """Wraps a predictor and records every prediction it gives (time, prediction)."""

    def __init__(self, predictor):
        self.predictor, self.seen = predictor, []
        self.dt, self.config = predictor.dt, predictor.config

    def reset(self):
        self.predictor.reset()

    def update(self, time, keypoints, velocity, age=None, ids=None):
        prediction = self.predictor.update(time, keypoints, velocity, age, ids)
        self.seen.append((float(time), prediction))
        return prediction


def test_the_oracle_predicts_for_the_teacher_only():
    from agents import make_agent
    from agents.shielded import through_shield
    from experiments import oracle_prediction as op

    world = WorldConfig()
    paths = [HumanPath(spec) for spec in get_scenario("random", seed=SEED, n_robots=2, d_min=world.d_min).humans]
    overrides = parse_overrides(["shield.lookahead.route_memory=false"])
    shield = overrides.apply("shield")
    oracle = Recording(op.OraclePredictor(world.dt, shield.lookahead, shield.lost_track_speed, paths, "path"))
    teacher = make_agent("ours", robot_index=0, overrides=overrides, predictor=oracle)
    outer = Recording(HumanPredictor(world.dt))
    agent = through_shield(teacher, "default", predictor=outer)  # what the study's @default variants run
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
    steps = shield.lookahead.steps
    assert len(oracle.seen) == len(outer.seen) >= 10
    differs = 0
    for (time, told), (_, own) in zip(oracle.seen, outer.seen):
        times = time + world.dt * np.arange(1, steps + 1)
        now = np.array([p.state(time)[0] for p in paths])
        truth = told.centre[None] + np.stack([p.state(times)[0] for p in paths], axis=1) - now[None]
        np.testing.assert_allclose(told.future[0], truth, atol=1e-9)  # the teacher's search sees the true future
        differs += not np.allclose(own.future[0], truth, atol=1e-3)  # the default shield keeps its own model
    assert differs >= 5
