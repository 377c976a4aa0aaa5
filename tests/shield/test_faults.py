"""Faults: bad actions, lost human tracks, a failing QP solver, env lifetime (``docs/safety.md``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from agents import make_agent
from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.qp import register_backend
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from cbf_gym.shield.tracking import HumanTracker
from envs.faults import SensorFaults
from envs.humans import SPEC_KEYPOINTS
from envs.mobile_cbf_v0 import parallel_env
from shields import ParallelSafetyShield, SafetyShield

LIMITS = RobotConfig().action_limits
D_MIN = WorldConfig().d_min
SHORT = WorldConfig(max_steps=30)
MARGIN = 0.05  # m, the linearisation margin of tests/agents/test_adversarial.py


def standing_human() -> Scenario:
    # One human standing at the origin (5 m path at 1 cm/s); robot 0 2.8 m away, robot 1 far.
    return Scenario("standing", robots=[RobotSpec(start=(-2.0, -2.0, 0.0), target=(0, 0.97, 0, 3.0, 3.0, 1.0)),
                                        RobotSpec(start=(4.5, -4.5, np.pi / 2), target=(0, 0.97, 0, -3.0, 3.0, 1.0))],
                    humans=[HumanSpec(waypoints=[(0.0, 0.0), (0.0, 5.0)], speed=0.01)])


def connected_clients() -> int:
    return sum(p.isConnected(physicsClientId=i) for i in range(256))


# -- bad actions through the shields ---------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_becomes_the_safe_stop_and_is_flagged(bad):
    env = ParallelSafetyShield(parallel_env(world_config=SHORT), mode="threat")
    _, infos = env.reset(seed=0)
    start = infos["robot_0"]["world"].robots[0].q.copy()
    action = np.full(11, 5.0)
    action[3] = bad
    _, _, _, _, infos = env.step({"robot_0": action, "robot_1": np.zeros(11)})
    shield = infos["robot_0"]["shield"]
    assert shield["invalid_action"] and shield["intervened"] and not shield["action_clipped"]
    safe = infos["robot_0"]["safe_action"]
    assert np.all(np.isfinite(safe)) and np.all(np.abs(safe) <= LIMITS)
    np.testing.assert_allclose(safe, 0.0, atol=1e-9)  # nothing near: the QP keeps the stop reference
    np.testing.assert_allclose(infos["robot_0"]["world"].robots[0].q, start, atol=1e-9)
    assert not infos["robot_1"]["shield"]["invalid_action"]
    env.close()


def test_gym_shield_flags_non_finite_and_out_of_range_actions():
    env = SafetyShield(gym.make("MobileCBF-v0", co_agent=None, world_config=SHORT))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(11, np.nan, dtype=np.float32))
    assert info["shield"]["invalid_action"] and not info["shield"]["action_clipped"]
    _, _, _, _, info = env.step(np.full(11, 1e3, dtype=np.float32))
    assert info["shield"]["action_clipped"] and not info["shield"]["invalid_action"]
    assert np.all(np.abs(info["safe_action"]) <= LIMITS + 1e-9)
    assert not info["action_clipped"]  # the world received an action within its limits
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(10, dtype=np.float32))
    env.close()


def test_out_of_range_action_is_clipped_and_flagged_by_the_parallel_shield():
    env = ParallelSafetyShield(parallel_env(world_config=SHORT), mode="proximity")
    env.reset(seed=0)
    big = np.concatenate([np.full(4, -50.0), np.full(7, 9.0)])
    _, _, _, _, infos = env.step({"robot_0": big, "robot_1": np.zeros(11)})
    shield = infos["robot_0"]["shield"]
    assert shield["action_clipped"] and shield["intervened"]
    np.testing.assert_allclose(infos["robot_0"]["safe_action"], np.clip(big, -LIMITS, LIMITS), atol=1e-9)
    assert not infos["robot_1"]["shield"]["action_clipped"]
    env.close()


# -- lost human tracks: the tracker ----------------------------------------------------------------


def test_tracker_holds_ages_and_recovers():
    tr = HumanTracker(lost_track_speed=2.0, lost_track_reach=1.0)
    kp = np.zeros((2, 3, 3))
    kp[1] += 5.0
    vel = np.ones((2, 3, 3))
    t0 = tr.update(0.0, kp, vel)
    assert t0.valid.all() and t0.known.all() and not t0.age.any() and t0.n_stale == 0
    lost = kp.copy()
    lost[0] = np.nan  # human 0 lost
    t1 = tr.update(0.1, lost, np.where(np.isnan(lost), np.nan, vel))
    np.testing.assert_array_equal(t1.keypoints[0], kp[0])  # held where last seen
    np.testing.assert_array_equal(t1.velocity[0], 0.0)  # held still: the worst case is in the margin
    np.testing.assert_allclose(t1.age[0], 0.1)
    assert not t1.valid[0].any() and t1.valid[1].all() and t1.n_stale == 1
    t2 = tr.update(0.3, lost, vel)
    np.testing.assert_allclose(t2.age[0], 0.3) and np.testing.assert_allclose(t2.max_age, 0.3)
    back = kp.copy()
    back[0] += [0.6, 0.0, 0.0]  # seen again 0.6 m further, velocity unknown on the first frame back
    t3 = tr.update(0.4, back, np.where(np.arange(2)[:, None, None] == 0, np.nan, vel))
    np.testing.assert_allclose(t3.velocity[0], np.tile([1.5, 0.0, 0.0], (3, 1)))  # 0.6 m over 0.4 s
    assert t3.valid.all() and not t3.age.any()
    # The sensor's own flag counts too: a finite keypoint marked invalid is not an observation.
    valid = np.ones((2, 3), dtype=bool)
    valid[1, 2] = False
    t4 = tr.update(0.5, back + 1.0, vel, valid)
    np.testing.assert_array_equal(t4.keypoints[1, 2], back[1, 2])
    tr.reset()
    assert tr.update(0.0, lost, vel).known.tolist() == [False, True]


def test_tracker_places_never_seen_keypoints_conservatively():
    tr = HumanTracker(lost_track_speed=2.0, lost_track_reach=1.0)
    kp = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.5], [np.nan, np.nan, np.nan]],
                   [[np.nan] * 3] * 3])
    t = tr.update(0.0, kp, np.zeros_like(kp))
    np.testing.assert_allclose(t.keypoints[0, 2], [0.0, 0.0, 1.25])  # the centroid of the known ones
    assert t.age[0, 2] == pytest.approx(0.5)  # margin 2 m/s x 0.5 s = the 1 m reach
    assert t.known.tolist() == [True, False] and np.isnan(t.keypoints[1]).all() and np.isinf(t.age[1]).all()
    with pytest.raises(ValueError, match="shape"):
        tr.update(0.1, kp[:, :2], np.zeros_like(kp))
    with pytest.raises(ValueError, match="lost_track_speed"):
        HumanTracker(lost_track_speed=-1.0)


def test_raw_nan_snapshot_is_not_an_obstacle_set():
    env = SensorFaults(parallel_env(scenario=standing_human(), world_config=SHORT), schedule={0: [0]})
    _, infos = env.reset(seed=0)
    world = infos["robot_0"]["world"]
    assert np.isnan(world.human_keypoints[0]).all() and not world.valid[0].any()
    assert infos["robot_0"]["sensor_faults"] == {"lost_humans": [0], "hidden_keypoints": SPEC_KEYPOINTS}
    with pytest.raises(ValueError, match="HumanTracker"):
        world.human_obstacles()  # a lost track must be held, never silently dropped
    assert np.isfinite(infos["robot_0"]["min_distance"])  # what the env measures stays ground truth
    env.close()


# -- lost human tracks: through the shield ---------------------------------------------------------


def run_chase(env, steps: int) -> list[dict]:
    obs, infos = env.reset(seed=0)
    agents = {a: make_agent("chase", i) for i, a in enumerate(env.possible_agents)}
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        obs, _, _, _, infos = env.step({a: agents[a].act(obs[a], infos[a]) for a in env.agents})
        trace.append(infos["robot_0"])
    return trace


@pytest.mark.parametrize("mode", ["default", "threat"])
def test_lost_track_is_never_free_space(mode):
    """The human is lost for good at step 8 while robot 0 charges it: the robot still gets rows and stops. The
    one-step shield backs off as the lost track's margin grows; the default shield, once the track is lost past
    its 0.5 s timeout, holds the protective stop."""
    lost_from = 8
    faults = SensorFaults(parallel_env(scenario=standing_human(), world_config=WorldConfig(max_steps=60)),
                          schedule=lambda step, h, k: [0] if step >= lost_from else [])
    env = ParallelSafetyShield(faults, mode=mode)
    trace = run_chase(env, 60)
    env.close()
    after = trace[lost_from + 1:]  # info[k]["shield"] reports the decision taken on snapshot k - 1
    assert all(info["shield"]["lost_tracks"] == 1 for info in after)
    assert all(info["shield"]["rows"] > 0 for info in after)  # the held human still has rows
    assert all(info["shield"]["intervened"] for info in after)  # the chase (at the last seen pelvis) goes on
    ages = [info["shield"]["max_track_age"] for info in after]
    assert ages == sorted(ages) and ages[-1] > 4.0
    truth = min(info["min_distance"] for info in trace)
    # The true (segment-model) distance stays well above D_min: the held human plus its growing margin
    # stop the robot farther off than a fresh track would (0.5 m, tests/agents/test_adversarial.py).
    assert truth > D_MIN + 0.3
    assert all(info["shield"]["status"] in ("ok", "relaxed") for info in trace)
    if mode == "default":
        timed_out = [info for info in after if info["shield"]["max_track_age"] > 0.5 + 1e-9]
        assert timed_out and all(info["shield"]["protective_stop"] for info in timed_out)
        assert all(np.all(info["safe_action"] == 0.0) for info in timed_out)  # the safe stop, held
        return
    # The margin (2 m/s x age) outgrows what the robot (1 m/s) can keep: it backs off at full speed.
    last = [info["min_distance"] for info in trace[-10:]]
    assert last[-1] > last[0] + 0.5
    assert np.abs(trace[-1]["safe_action"][:4]).max() == pytest.approx(LIMITS[0])


@pytest.mark.parametrize("mode", ["default", "threat"])
def test_never_seen_human_makes_the_shield_stop_and_random_dropouts_do_not_crash(mode):
    env = ParallelSafetyShield(SensorFaults(parallel_env(scenario=standing_human(), world_config=SHORT),
                                            schedule={0: [0]}), mode=mode)
    _, infos = env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.full(11, 5.0) for a in env.agents})  # decided on the NaN snapshot
    for agent in ("robot_0", "robot_1"):
        assert infos[agent]["shield"]["unknown_humans"] == 1 and infos[agent]["shield"]["intervened"]
        np.testing.assert_allclose(infos[agent]["safe_action"], 0.0, atol=1e-9)  # nobody far: the plain stop
    _, _, _, _, infos = env.step({a: np.full(11, 5.0) for a in env.agents})  # seen at step 1: normal again
    assert infos["robot_0"]["shield"]["unknown_humans"] == 0
    env.close()
    # Random whole-human losses and single-keypoint flicker in a crowd: every step is handled.
    env = ParallelSafetyShield(SensorFaults(parallel_env(scenario="dense", world_config=SHORT), dropout_prob=0.3,
                                            keypoint_prob=0.1, seed=3), mode=mode)
    trace = run_chase(env, 30)
    env.close()
    assert len(trace) == 30 and any(info["sensor_faults"]["lost_humans"] for info in trace)
    for info in trace:
        assert info["shield"]["status"] in ("ok", "relaxed")
        assert np.all(np.abs(info["safe_action"]) <= LIMITS + 1e-9)


def test_sensor_faults_validation_and_seeding():
    with pytest.raises(ValueError, match="dropout_prob"):
        SensorFaults(parallel_env(world_config=SHORT), dropout_prob=1.5)
    env = SensorFaults(parallel_env(world_config=SHORT), dropout_prob=0.5, keypoint_prob=0.2, seed=7)
    runs = []
    for _ in range(2):
        env.reset(seed=1)
        lost = []
        for _ in range(10):
            _, _, _, _, infos = env.step({a: np.zeros(11) for a in env.agents})
            lost.append(np.isnan(infos["robot_0"]["world"].human_keypoints).any(axis=-1))
        runs.append(np.array(lost))
    np.testing.assert_array_equal(runs[0], runs[1])  # same seeds, same faults
    assert runs[0].any() and not runs[0].all()
    env.close()
    bad = SensorFaults(parallel_env(world_config=SHORT), schedule={0: [7]})
    with pytest.raises(ValueError, match="out of range"):
        bad.reset(seed=0)
    bad.close()


# -- a failing QP solver ---------------------------------------------------------------------------


def _no_solution(P, c, G, h, lb, ub):
    return None


def _raises(P, c, G, h, lb, ub):
    raise RuntimeError("injected solver crash")


register_backend("test-no-solution", _no_solution)
register_backend("test-raises", _raises)


@pytest.mark.parametrize("mode", ["default", "threat"])
@pytest.mark.parametrize("solver", ["test-no-solution", "test-raises"])
def test_failing_solver_gives_the_safe_stop_flagged_failed(solver, mode):
    env = ParallelSafetyShield(parallel_env(scenario=standing_human(), world_config=WorldConfig(max_steps=60)),
                               mode=mode, solver=solver)
    trace = run_chase(env, 60)
    env.close()
    failed = [info for info in trace if info["shield"]["status"] == "failed"]
    assert failed, "the chase never needed the solver"
    for info in failed:
        q_arm = info["world"].robots[0].q[3:]
        safe = info["safe_action"]
        assert info["shield"]["intervened"]
        assert np.all(np.abs(safe) <= LIMITS + 1e-12)
        np.testing.assert_allclose(safe, 0.0, atol=1e-12)  # the stop (0 is inside the bounds here)
        lower, upper = action_bounds(q_arm, 0.1)
        assert np.all(lower <= 0.0) and np.all(upper >= 0.0)
    assert min(info["min_distance"] for info in trace) >= D_MIN - MARGIN  # stopping is safe here


def test_failing_solver_through_the_gym_shield():
    env = SafetyShield(gym.make("MobileCBF-v0", co_agent=None, scenario=standing_human(),
                                world_config=WorldConfig(max_steps=60)), solver=_no_solution)
    obs, info = env.reset(seed=0)
    agent = make_agent("chase", 0)
    statuses = []
    for _ in range(60):
        obs, _, term, trunc, info = env.step(agent.act(obs, info).astype(np.float32))
        statuses.append(info["shield"]["status"])
        if info["shield"]["status"] == "failed":
            np.testing.assert_allclose(info["safe_action"], 0.0, atol=1e-12)
        if term or trunc:
            break
    env.close()
    assert "failed" in statuses and set(statuses) <= {"ok", "failed"}


# -- lifetime: reset and close in any order --------------------------------------------------------


def _make(kind: str):
    if kind == "parallel":
        return parallel_env(world_config=SHORT)
    if kind == "shield":
        return ParallelSafetyShield(parallel_env(world_config=SHORT), mode="blend")
    if kind == "faults":
        return ParallelSafetyShield(SensorFaults(parallel_env(world_config=SHORT), dropout_prob=0.2, seed=0))
    return SafetyShield(gym.make("MobileCBF-v0", world_config=SHORT))


def _step(env):
    if isinstance(env, gym.Env):
        return env.step(np.zeros(11, dtype=np.float32))
    return env.step({a: np.zeros(11) for a in env.agents})


@pytest.mark.parametrize("kind", ["parallel", "shield", "faults", "gym"])
def test_close_in_any_order(kind):
    env = _make(kind)
    env.close()  # before reset
    env.close()  # twice
    with pytest.raises(RuntimeError, match="close"):
        env.reset(seed=0)  # decided: a closed env is not reopened (docs/safety.md)
    env = _make(kind)
    env.reset(seed=0)
    _step(env)
    env.reset(seed=1)  # reset mid-episode
    env.close()
    with pytest.raises(RuntimeError, match="close"):
        _step(env)
    with pytest.raises(RuntimeError, match="close"):
        env.reset(seed=0)
    env.close()


def test_many_envs_alive_at_once_leak_no_clients():
    before = connected_clients()
    rng = np.random.default_rng(0)
    envs = [_make(kind) for kind in ("parallel", "shield", "faults", "gym") * 2]
    for env in envs:
        env.reset(seed=int(rng.integers(100)))
    for _ in range(3):
        for k in rng.permutation(len(envs)):
            _step(envs[k])
    assert connected_clients() == before + len(envs)
    for k in rng.permutation(len(envs)):
        envs[k].close()
    for env in envs:
        env.close()
    assert connected_clients() == before
