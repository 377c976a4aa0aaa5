"""Episode metrics: the step count convention and who caused a human contact (cbf_gym/metrics/episode.py, evaluate.py)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.base import Agent
from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.metrics import ContactConfig, aggregate, contact_metrics, episode_metrics
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from envs.mobile_cbf_v0 import parallel_env
from cbf_gym.rollout import run_episode


class ConstantAgent(Agent):
    """Applies one fixed action every step."""

    name = "constant"

    def __init__(self, action: np.ndarray, robot_index: int = 0) -> None:
        super().__init__(robot_index)
        self.action = np.asarray(action, dtype=float)

    def act(self, observation, info):
        return self.action.copy()


FAR_TARGET = (0.0, 0.0, 0.0, -4.0, -4.0, 1.0)  # out of reach within these short episodes


def _one_robot(human: HumanSpec) -> Scenario:
    return Scenario("contact-test", (RobotSpec(start=(0.0, 0.0, 0.0), target=FAR_TARGET),), (human,))


# -- steps to goal ------------------------------------------------------------------------------------------
def test_steps_to_goal_counts_actions():
    """Entry i of the arrays is the state after i + 1 actions: reaching at entry 0 is step 1."""
    kw = dict(dt=0.1, d_min=0.5, goal_tolerance=0.05, min_distance=np.ones(3), min_distance_truth=np.ones(3),
              collision=np.zeros(3, bool), robot_speed=np.zeros(3),
              step_time=np.zeros(3))
    assert episode_metrics(goal_distance=np.array([0.01, 0.5, 0.5]), **kw)["steps_to_goal"] == 1
    row = episode_metrics(goal_distance=np.array([0.5, 0.3, 0.01]), **kw)
    assert row["steps_to_goal"] == 3 and row["seconds_to_goal"] == pytest.approx(0.3)
    assert episode_metrics(goal_distance=np.array([0.5, 0.3, 0.2]), **kw)["steps_to_goal"] is None


def test_steps_to_goal_equals_the_number_of_env_steps():
    """The nominal controller in free space: ``steps_to_goal`` is the number of ``env.step`` calls until
    the env reports ``reached`` (counted here, independently of the metrics)."""
    from agents import make_agent

    scenario = Scenario("free", (RobotSpec(start=(0.0, 0.0, 0.0), target=(0.0, 0.97, 0.0, 1.5, 0.5, 1.0)),))
    env = parallel_env(scenario=scenario)
    agent = make_agent("nominal", robot_index=0)
    agent.reset(seed=0)
    obs, infos = env.reset(seed=0)
    calls = 0
    while env.agents:
        obs, _, _, _, infos = env.step({"robot_0": agent.act(obs["robot_0"], infos["robot_0"])})
        calls += 1
        if infos["robot_0"]["reached"]:
            break
    env.close()
    assert infos["robot_0"]["reached"]
    row = run_episode("nominal", scenario, seed=0)["rows"][0]
    assert row["reached"] and row["steps_to_goal"] == calls == row["steps"]


# -- who caused the contact -----------------------------------------------------------------------------------
def test_contact_metrics_from_hand_made_speeds():
    nan = np.nan
    assert contact_metrics(np.array([nan, nan])) == {"contact_robot_caused": False, "contact_robot_speed": None}
    out = contact_metrics(np.array([nan, 0.3, nan]))
    assert out == {"contact_robot_caused": True, "contact_robot_speed": 0.3}
    threshold = ContactConfig().robot_caused_speed
    out = contact_metrics(np.array([nan, threshold, -0.2]))  # at the threshold is not above it
    assert out == {"contact_robot_caused": False, "contact_robot_speed": threshold}
    out = contact_metrics(np.array([0.01, 0.2]), ContactConfig(robot_caused_speed=0.5))
    assert out == {"contact_robot_caused": False, "contact_robot_speed": 0.01}
    rows = [{"reached": False, "collision": True, "violation_steps": 1, "min_distance": 0.0, "min_distance_truth": 0.0,
             "intervention_rate": 0.0, "qp_infeasible_steps": 0, "step_time_ms_median": 0.0, "step_time_ms_p99": 0.0,
             "contact_robot_caused": caused, "contact_robot_speed": speed}
            for caused, speed in ((True, 0.4), (False, -0.1), (False, None), (False, None))]
    g = aggregate(rows)
    assert g["robot_caused_contact_rate"] == 0.25 and g["contact_robot_speed_max"] == 0.4


@pytest.mark.parametrize("speed", [-0.01, float("nan"), float("inf")])
def test_contact_config_rejects_bad_thresholds(speed):
    with pytest.raises(ValueError, match="robot_caused_speed"):
        ContactConfig(robot_caused_speed=speed)


def test_robot_driving_into_a_standing_human_caused_the_contact():
    """All four wheels at 5 rad/s: the platform translates along +x at r u = 0.1 m * 5 rad/s = 0.5 m/s
    (eq. 1, no rotation), so every robot point moves at (0.5, 0, 0) and the component towards a human
    standing ahead is 0.5 m/s times the contact normal's x."""
    cfg = RobotConfig()
    u = 5.0
    v = cfg.wheel_radius * u  # the body twist's vx for four equal wheel speeds (J_c's first row sums to r)
    standing = HumanSpec(waypoints=((1.2, 0.0), (1.2, 1.0)), speed=1e-6)  # 1 um/s: it stands still
    env = parallel_env(scenario=_one_robot(standing))
    env.reset(seed=0)
    action = np.concatenate([np.full(4, u), np.zeros(7)])
    contact = None
    for _ in range(40):
        _, _, _, _, infos = env.step({"robot_0": action})
        if infos["robot_0"]["min_distance_truth"] <= WorldConfig().collision_margin:
            contact = env.world.human_contact(0)
            break
    assert contact is not None, "the robot never reached the human"
    assert contact.distance == pytest.approx(infos["robot_0"]["min_distance_truth"], abs=1e-9)
    np.testing.assert_allclose(contact.robot_point_velocity, [v, 0.0, 0.0], atol=1e-5)  # PyBullet: float32 poses
    assert contact.direction[0] > 0.9  # the human is ahead (+x) of the robot
    assert contact.robot_approach_speed == pytest.approx(v * contact.direction[0], abs=1e-5)
    env.close()

    row = run_episode("constant", _one_robot(standing), seed=0, max_steps=40,
                      agents={"robot_0": ConstantAgent(action)})["rows"][0]
    assert row["collision_human"] and row["contact_robot_caused"]
    assert row["contact_robot_speed"] == pytest.approx(v * contact.direction[0], abs=1e-5)


def test_human_walking_into_a_robot_at_rest_did_not_cause_a_robot_contact():
    walker = HumanSpec(waypoints=((3.0, 0.0), (-3.0, 0.0)), speed=1.0)
    row = run_episode("constant", _one_robot(walker), seed=0, max_steps=60,
                      agents={"robot_0": ConstantAgent(np.zeros(11))})["rows"][0]
    assert row["collision_human"]
    assert row["contact_robot_caused"] is False and row["contact_robot_speed"] == 0.0
    no_contact = run_episode("constant", _one_robot(walker), seed=0, max_steps=5,
                             agents={"robot_0": ConstantAgent(np.zeros(11))})["rows"][0]
    assert not no_contact["collision_human"] and no_contact["contact_robot_speed"] is None


def test_human_contact_points_follow_pybullet():
    """Away from contact the direction is the unit vector between PyBullet's closest points, and the
    distance is the world's ground truth; the robot point's velocity is its link's motion over the step
    (checked against PyBullet's own Jacobian of that point times the applied joint rates)."""
    import pybullet as p

    from cbf_gym.core.kinematics import platform_velocity_map

    walker = HumanSpec(waypoints=((2.5, 0.5), (-3.0, 0.5)), speed=1.0)
    env = parallel_env(scenario=_one_robot(walker))
    env.reset(seed=0)
    world = env.world
    action = np.array([2.0, 1.0, 1.5, 0.5, 0.3, -0.2, 0.1, 0.4, 0.0, -0.3, 0.2])  # turns and moves the arm
    for _ in range(6):
        env.step({"robot_0": action})
        c = world.human_contact(0)
        assert c.distance == pytest.approx(world.ground_truth(0)[0], abs=1e-9)
        gap = c.human_point - c.robot_point
        np.testing.assert_allclose(c.direction, gap / np.linalg.norm(gap), atol=1e-6)
        body = world.robot_bodies[0]
        state = p.getLinkState(body, c.robot_link, computeForwardKinematics=True, physicsClientId=world.client)
        rot = np.asarray(p.getMatrixFromQuaternion(state[1])).reshape(3, 3)
        local = rot.T @ (c.robot_point - np.asarray(state[0]))  # the point in the link's inertial frame
        movable = list(world.robot_joints)
        q = [p.getJointState(body, j, physicsClientId=world.client)[0] for j in movable]
        jac = np.asarray(p.calculateJacobian(body, c.robot_link, local.tolist(), q, [0.0] * len(q), [0.0] * len(q),
                                             physicsClientId=world.client)[0])
        theta = 0.5 * (world.q_previous[0][2] + world.q[0][2])  # the heading halfway through the step
        qdot = np.concatenate([platform_velocity_map(theta, RobotConfig()) @ action[:4], action[4:]])
        np.testing.assert_allclose(c.robot_point_velocity, jac @ qdot, atol=0.02)
    env.close()
