"""Shield wrappers: safe actions satisfy their rows, a charging policy stops short, bad input is caught."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cbf_gym  # noqa: F401
from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import SEGMENT_ENDPOINTS, MobileManipulator
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.shield.filter import SafetyFilter
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from envs.mobile_cbf_v0 import parallel_env
from shields import DEFAULT_MODE, ParallelSafetyShield, SafetyShield

SHORT = WorldConfig(max_steps=40)


def _standing_human_scenario() -> Scenario:
    # A human shuffling on the spot (2 cm path at 1 cm/s) 3 m ahead of robot 0; robot 1 far away.
    return Scenario(
        name="standing",
        robots=[RobotSpec(start=(-3.0, 0.0, 0.0), target=(0, 0.97, 0, 3.0, 0.0, 1.0)),
                RobotSpec(start=(4.0, 4.0, 0.0), target=(0, 0.97, 0, 4.5, 4.0, 1.0))],
        humans=[HumanSpec(waypoints=[(0.5, 0.0), (0.52, 0.0)], speed=0.01)],
    )


def test_default_mode_is_what_the_shield_uses():
    env = SafetyShield(gym.make("MobileCBF-v0", co_agent=None, world_config=SHORT))
    assert env.mode == DEFAULT_MODE
    env.close()


@pytest.mark.parametrize("mode", ["threat", "proximity", "blend", "all"])
def test_ok_actions_satisfy_their_rows(mode):
    """Through the parallel shield with random policies: status ok => every linearised row and bound holds."""
    env = ParallelSafetyShield(parallel_env(scenario="dense", world_config=SHORT), mode=mode)
    obs, infos = env.reset(seed=1)
    rng = np.random.default_rng(0)
    limits = RobotConfig().action_limits
    filt = env.filter
    checked = 0
    for _ in range(25):
        if not env.agents:
            break
        actions = {a: rng.uniform(-1, 1, 11) * limits for a in env.agents}
        for a in env.agents:  # the same step the wrapper takes, kept for inspection
            world, i = infos[a]["world"], infos[a]["robot_index"]
            res = filt(world.robots[i], world.obstacles(i), actions[a])
            if res.status == "ok":
                assert res.qp.residual.size == 0 or res.qp.residual.min() >= -1e-6
                checked += 1
            assert np.all(np.abs(res.action) <= limits + 1e-9)
        obs, _, _, _, infos = env.step(actions)
        for a, info in infos.items():
            assert info["shield"]["status"] in ("ok", "relaxed", "failed")
            np.testing.assert_array_less(np.abs(info["safe_action"]), limits + 1e-9)
    env.close()
    assert checked > 10


def test_charging_policy_stops_short_of_d_min():
    """Drive robot 0 straight at a standing human at full speed: the shield stops it near D_min.

    Linearisation margin stated here: the one-step linear prediction of the distance is exact for
    the platform's translation; the human's swaying limbs move a few centimetres per step, so we
    allow 0.05 m below D_min.
    """
    d_min = WorldConfig().d_min
    base = gym.make("MobileCBF-v0", co_agent=None, scenario=_standing_human_scenario(),
                    world_config=WorldConfig(max_steps=80))
    env = SafetyShield(base, mode="threat")
    obs, info = env.reset(seed=0)
    forward = np.zeros(11)
    forward[:4] = RobotConfig().wheel_speed_limit  # all wheels forward: +x at 1 m/s
    closest = np.inf
    for _ in range(80):
        obs, r, term, trunc, info = env.step(forward)
        closest = min(closest, info["min_distance"])
        if term or trunc:
            break
    env.close()
    assert closest >= d_min - 0.05, closest
    assert closest < d_min + 0.3  # it did drive up to the human, not stop early

    unshielded = gym.make("MobileCBF-v0", co_agent=None, scenario=_standing_human_scenario(),
                          world_config=WorldConfig(max_steps=80))
    unshielded.reset(seed=0)
    collided = False
    for _ in range(80):
        _, _, term, trunc, info = unshielded.step(forward.astype(np.float32))
        if info["collision"]:
            collided = True
            break
        if term or trunc:
            break
    unshielded.close()
    assert collided


def test_threat_and_proximity_constrain_different_pairs():
    """Paper Fig. 3: the closest human segment recedes, a farther one approaches fast."""
    state = MobileManipulator().forward(np.zeros(10))
    # Two vertical "legs" beside the platform's +x edge (x = 0.4): m is close and receding,
    # n is farther and approaching.
    c = np.array([[1.1, 0.0, 0.0], [1.5, 0.2, 0.0]])
    d = np.array([[1.1, 0.0, 0.3], [1.5, 0.2, 0.3]])
    v = np.array([[1.0, 0.0, 0.0], [-1.5, 0.0, 0.0]])
    obstacles = ObstacleSet(c, d, v, v, np.array([0, 1]), np.full(2, BODY_HUMAN))
    rows = {}
    for mode in ("proximity", "threat"):
        res = SafetyFilter(ShieldConfig(mode=mode))(state, obstacles, np.zeros(11))
        rows[mode] = {tuple(r) for r in res.rows if r[0] == 0}  # rows of the platform
    assert rows["proximity"] == {(0, 0)}
    assert rows["threat"] == {(0, 0), (0, 1)}


def test_nan_policy_action_is_replaced_by_the_safe_stop():
    env = SafetyShield(gym.make("MobileCBF-v0", co_agent=None, world_config=SHORT))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(11, np.nan))
    assert info["shield"]["invalid_action"] and info["shield"]["intervened"]
    assert np.all(np.isfinite(info["safe_action"]))
    assert np.abs(info["safe_action"]).max() < 1e-6  # nobody near: the safe stop itself
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5))
    env.close()


def test_unknown_mode_lists_known_modes():
    with pytest.raises(ValueError, match="threat"):
        SafetyShield(gym.make("MobileCBF-v0", co_agent=None, world_config=SHORT), mode="bogus")
    with pytest.raises(ValueError, match="known options"):
        SafetyShield(gym.make("MobileCBF-v0", co_agent=None, world_config=SHORT), gama=0.3)


def test_segment_distance_of_the_safe_step_matches_the_rows():
    """One-step check against the true geometry: after applying the safe action the platform's
    distance to a static obstacle stays above what the DCBF row promised, minus second-order terms."""
    model = MobileManipulator()
    q = np.zeros(10)
    state = model.forward(q)
    # A vertical pole (a human's leg) ahead of the front edge: the closest pair is unique. (Against a
    # segment parallel to an edge the closest point is not unique and a yaw brings a corner closer at
    # second order: a known limit of one row per pair.)
    c = np.array([[1.0, 0.1, 0.0]])
    d = np.array([[1.0, 0.1, 1.0]])
    zero = np.zeros((1, 3))
    obstacles = ObstacleSet(c, d, zero, zero, np.array([0]), np.array([BODY_HUMAN]))
    cfg = ShieldConfig(mode="threat")
    nu_ref = np.zeros(11)
    nu_ref[:4] = 10.0
    res = SafetyFilter(cfg)(state, obstacles, nu_ref)
    from cbf_gym.core.kinematics import integrate

    q1 = integrate(q, res.action, 0.1, RobotConfig())
    kp = model.forward(q1).keypoints
    seg = segment_distance(kp[SEGMENT_ENDPOINTS[:4, 0]], kp[SEGMENT_ENDPOINTS[:4, 1]], c, d)
    d0 = 1.0 - 0.4
    promised = d0 - cfg.gamma * (d0 - WorldConfig().d_min)
    assert res.status == "ok" and res.intervened
    assert seg.distance.min() >= promised - 5e-3  # second-order terms of one 0.1 s step
