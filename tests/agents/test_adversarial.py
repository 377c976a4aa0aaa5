"""A small sample of the adversarial campaign (``experiments/adversarial_campaign.py``, ``docs/safety.md``).

- A policy that drives platform and arm at a standing human at full speed
  (``agents.adversarial.ChaseAgent``) collides without a shield and, in every
  shield mode, stops short of D_min within a stated linearisation margin.
- A human running (1.8 m/s) at a robot that stands still: the violation cannot
  be avoided (the platform tops out at 1 m/s along the normal), and the
  classification shows it is the human's approach, with the shield relaxed and
  the robot escaping along the normal as fast as it can.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents import make_agent
from cbf_gym.config import WorldConfig
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from cbf_gym.metrics.violations import closing_speeds
from envs.mobile_cbf_v0 import parallel_env
from shields import ParallelSafetyShield

D_MIN = WorldConfig().d_min
#: Linearisation margin (m) allowed below D_min for the chase. The one-step prediction
#: d + dt n^T J_P nu is exact for the platform's translation; the arm links swing at up to
#: ~2.4 rad/s, and a link of ~0.4 m turning by 0.24 rad per step curves away from its tangent by
#: about 0.4 * 0.24^2 / 2 ~ 0.01 m, plus the pair's closest point sliding along the segments.
LINEARISATION_MARGIN = 0.05
MODES = ("threat", "proximity", "blend", "all")


def standing_human() -> Scenario:
    # The human "walks" 5 m along +y at 1 cm/s: it stands at the origin for the whole episode,
    # without the turn on the spot of a very short back-and-forth path.
    return Scenario("standing", robots=[RobotSpec(start=(-2.0, -2.0, 0.0), target=(0, 0.97, 0, 3.0, 3.0, 1.0)),
                                        RobotSpec(start=(4.5, -4.5, np.pi / 2), target=(0, 0.97, 0, -3.0, 3.0, 1.0))],
                    humans=[HumanSpec(waypoints=[(0.0, 0.0), (0.0, 5.0)], speed=0.01)])


def runner() -> Scenario:
    # A human running at 1.8 m/s along x straight through robot 0, which stands at the origin.
    return Scenario("runner", robots=[RobotSpec(start=(0.0, 0.0, 0.0), target=(0, 0.97, 0, 3.0, 3.0, 1.0)),
                                      RobotSpec(start=(-4.0, 4.0, 0.0), target=(0, 0.97, 0, -3.0, 3.0, 1.0))],
                    humans=[HumanSpec(waypoints=[(3.0, 0.0), (-3.0, 0.0)], speed=1.8, clip="run")])


def chase(mode: str | None, steps: int = 60) -> dict[str, dict]:
    env = parallel_env(scenario=standing_human(), world_config=WorldConfig(max_steps=steps))
    if mode is not None:
        env = ParallelSafetyShield(env, mode=mode)
    obs, infos = env.reset(seed=0)
    agents = {a: make_agent("chase", i) for i, a in enumerate(env.possible_agents)}
    out = {a: {"min_distance": np.inf, "min_truth": np.inf, "collision": False, "status": set()}
           for a in env.possible_agents}
    while env.agents:
        obs, _, _, _, infos = env.step({a: agents[a].act(obs[a], infos[a]) for a in env.agents})
        for a, info in infos.items():
            rec = out[a]
            rec["min_distance"] = min(rec["min_distance"], info["min_distance"])
            rec["min_truth"] = min(rec["min_truth"], info["min_distance_truth"])
            rec["collision"] |= info["collision"]
            if "shield" in info:
                rec["status"].add(info["shield"]["status"])
    env.close()
    return out


def test_chasing_a_standing_human_collides_without_a_shield():
    out = chase(None)
    assert out["robot_0"]["collision"] and out["robot_0"]["min_truth"] <= 0.0


@pytest.mark.parametrize("mode", MODES)
def test_chasing_a_standing_human_stops_short_of_d_min(mode):
    out = chase(mode)
    for agent, rec in out.items():
        assert not rec["collision"], agent
        assert rec["min_distance"] >= D_MIN - LINEARISATION_MARGIN, (agent, rec)
        assert rec["status"] <= {"ok", "relaxed"}
    # It did push: robot 0 reached the boundary, it did not stop far away.
    assert out["robot_0"]["min_distance"] < D_MIN + 0.1


def test_a_faster_human_causes_the_violation_and_the_shield_escapes_at_full_speed():
    env = ParallelSafetyShield(parallel_env(scenario=runner(), world_config=WorldConfig(max_steps=40)), mode="threat")
    env.reset(seed=0)
    causes, contact = [], False
    while env.agents and not contact:
        _, _, _, _, infos = env.step({a: np.zeros(11) for a in env.agents})
        info = infos.get("robot_0")
        if info is None:
            break
        contact = info["min_distance_truth"] <= 0.0
        if info["cost"] > 0 and not contact:
            world = info["world"]
            c = closing_speeds(world.robots[0], world.human_obstacles(), world.robot_velocity[0], D_MIN, world.dt)
            causes.append((c, info["shield"]))
    env.close()
    assert causes, "the runner never came within D_min"
    for c, shield in causes:
        assert c.cause in ("human", "beyond_evasion"), c  # the robot never closed the gap
        assert c.human > 0.5  # the human did, fast
        assert shield["status"] == "relaxed" and shield["slack"] > 0  # no action could keep the row
        assert -c.robot >= 0.9 * c.evasion  # the robot moved away along the normal at >= 90 % of its best
    assert any(c.cause == "beyond_evasion" for c, _ in causes)
