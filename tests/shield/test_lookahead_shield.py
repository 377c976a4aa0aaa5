"""The default shield (mode ``lookahead``): the search's reference projected by the row families, its report,
its safe stops, its invalid combinations, and a runner faster than the robot that only it avoids."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cbf_gym.config import LookaheadConfig, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.kinematics import MobileManipulator
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.core.qp import register_backend
from cbf_gym.lookahead.prediction import HumanPredictor
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from cbf_gym.shield import SafetyFilter, Shield
from envs.humans import KEYPOINT_NAMES, SKELETON_SEGMENTS
from tests.lookahead.test_prediction import _OFFSETS  # a standing skeleton's keypoints around its pelvis

ROBOT = RobotConfig()
LIMITS = ROBOT.action_limits
WORLD = WorldConfig()
DT, D_MIN = WORLD.dt, WORLD.d_min
K = len(KEYPOINT_NAMES)
_A = np.array([a for a, _ in SKELETON_SEGMENTS])
_B = np.array([b for _, b in SKELETON_SEGMENTS])


def skeleton(pelvis_xy, height: float = 0.95) -> np.ndarray:
    return (np.array([pelvis_xy[0], pelvis_xy[1], height]) + _OFFSETS)[None]


def human_obstacles(kp: np.ndarray, vel: np.ndarray) -> ObstacleSet:
    m = _A.size
    return ObstacleSet(kp[0, _A], kp[0, _B], vel[0, _A], vel[0, _B], np.zeros(m, dtype=int), np.full(m, BODY_HUMAN))


def _state(q=None):
    return MobileManipulator(ROBOT).forward(np.zeros(10) if q is None else np.asarray(q, dtype=float))


def _call(filt: SafetyFilter, state, kp, vel, nu_ref, predictor=None):
    predictor = predictor or HumanPredictor(DT, filt.config.lookahead)
    prediction = predictor.update(0.0, kp, vel)
    return filt(state, human_obstacles(kp, vel), nu_ref, None, prediction)


def test_default_actions_are_finite_within_bounds_and_ok_means_every_row_holds():
    """On random states, the default filter's action is within the bounds, and status ``ok`` means every row of
    an independently built one-step filter (the numpy reference, per_body_margin with passive rows) holds for
    the reference the search chose; any other status carries a positive slack."""
    rng = np.random.default_rng(3)
    filt = SafetyFilter()
    independent = SafetyFilter(ShieldConfig(mode="per_body_margin"), compiled=False)
    statuses, steered = set(), 0
    for _ in range(80):
        q = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi), rng.uniform(-1, 1, 7) * ROBOT.arm_position_limits]
        state = _state(q)
        kp = skeleton(q[:2] + rng.uniform(-1.5, 1.5, 2))
        vel = np.broadcast_to(np.r_[rng.uniform(-1.8, 1.8, 2), 0.0], kp.shape)
        nu_ref = rng.uniform(-3, 3, 11) * LIMITS  # beyond the limits too
        out = _call(filt, state, kp, vel, np.clip(nu_ref, -LIMITS, LIMITS))
        lower, upper = action_bounds(q[3:], DT, ROBOT)
        assert np.all(np.isfinite(out.action))
        assert np.all(out.action >= lower - 1e-9) and np.all(out.action <= upper + 1e-9)
        statuses.add(out.status)
        steered += out.steered
        rows = independent.constraints(state, human_obstacles(kp, vel), out.reference)
        if out.status == "ok":
            for part in (rows.barrier, rows.hard):
                if part is not None:
                    assert np.all(part.G @ out.action <= part.h + 1e-6)
        else:
            assert out.qp.row_slack.max() > 0
    assert "ok" in statuses and steered > 0


def test_a_failing_solver_gives_the_safe_stop():
    register_backend("test-lookahead-fails", lambda P, c, G, h, lb, ub: None)
    filt = SafetyFilter(ShieldConfig(solver="test-lookahead-fails"))
    kp = skeleton((0.75, 0.0))  # a runner right at the platform's front
    vel = np.broadcast_to([-1.8, 0.0, 0.0], kp.shape)
    out = _call(filt, _state(), kp, vel, np.full(11, 1.0))
    assert out.status == "failed"
    np.testing.assert_array_equal(out.action, 0.0)


def _snapshot(kp, vel, age, time=0.0):
    from envs.world import WorldSnapshot

    state = _state()
    target = np.eye(4)
    target[:3, 3] = (3.0, 0.0, 1.0)
    return WorldSnapshot(int(round(time / DT)), time, DT, (state,), target[None], np.zeros((1, 11)), kp, vel,
                         valid=age == 0, age=age, config=WORLD, robot_config=ROBOT)


def test_a_track_lost_past_the_timeout_ends_in_the_protective_stop_and_the_report_says_so():
    shield = Shield()
    kp = skeleton((2.5, 0.0))
    vel = np.zeros_like(kp)
    nu_ref = np.r_[np.full(4, 5.0), np.zeros(7)]
    step = shield.step(_snapshot(kp, vel, np.zeros((1, K))), 0, nu_ref)
    assert not step.report["protective_stop"] and np.any(step.action != 0)
    step = shield.step(_snapshot(kp, vel, np.full((1, K), 0.3), time=0.3), 0, nu_ref)
    assert not step.report["protective_stop"]
    step = shield.step(_snapshot(kp, vel, np.full((1, K), 0.6), time=0.6), 0, nu_ref)
    assert step.report["protective_stop"] and step.report["intervened"]
    np.testing.assert_array_equal(step.action, 0.0)


def test_the_default_report_holds_the_search_and_no_wall_clock_time_unless_asked():
    kp = skeleton((1.2, 0.0))
    vel = np.broadcast_to([-1.5, 0.0, 0.0], kp.shape)
    nu_ref = np.r_[np.full(4, 5.0), np.zeros(7)]  # straight at the human
    report = Shield().step(_snapshot(kp, vel, np.zeros((1, K))), 0, nu_ref).report
    assert {"search_steered", "search_shortfall", "protective_stop"} <= set(report)
    assert not any(key.startswith("horizon") for key in report) and "solve_time" not in report
    assert report["search_steered"] and report["search_shortfall"] >= 0.0
    timed = Shield(report_timing=True).step(_snapshot(kp, vel, np.zeros((1, K))), 0, nu_ref).report
    assert timed["solve_time"] > 0
    assert {k: v for k, v in timed.items() if k != "solve_time"} == report
    one_step = Shield(ShieldConfig(mode="per_body_margin")).step(_snapshot(kp, vel, np.zeros((1, K))), 0, nu_ref)
    assert not any(key.startswith("search") for key in one_step.report)


@pytest.mark.parametrize("make", [
    lambda: ShieldConfig(mode="nosuch"),
    lambda: ShieldConfig(lookahead=LookaheadConfig(steps=0)),
    lambda: ShieldConfig(lookahead="fast"),
    lambda: Shield(ShieldConfig(mode="threat"), predictor=HumanPredictor(DT)),
    lambda: SafetyFilter()(_state(), ObstacleSet.empty(), np.zeros(11)),  # a look-ahead step needs the prediction
    lambda: Shield(predictor=HumanPredictor(0.2)).step(_snapshot(skeleton((2, 0)), np.zeros((1, K, 3)),
                                                                 np.zeros((1, K))), 0, np.zeros(11)),
])
def test_invalid_combinations_are_value_errors(make):
    with pytest.raises(ValueError):
        make()


def test_bad_reference_is_a_value_error():
    filt = SafetyFilter()
    kp = skeleton((2.0, 0.0))
    with pytest.raises(ValueError):
        _call(filt, _state(), kp, np.zeros_like(kp), np.full(11, np.nan))
    with pytest.raises(ValueError):
        _call(filt, _state(), kp, np.zeros_like(kp), np.zeros(5))


def test_a_handed_predictor_is_the_one_the_search_reads():
    """Injection, not patching: a study's predictor (here one that sees the human 1 m further on than it is)
    is what the shield's search reads; the product's class is left alone."""
    class Ahead(HumanPredictor):
        def update(self, time, keypoints, velocity, age=None, ids=None):
            prediction = super().update(time, keypoints, velocity, age, ids)
            return replace(prediction, centre=prediction.centre + np.array([-1.0, 0.0]), future=None)

    kp = skeleton((2.6, 0.0))
    vel = np.broadcast_to([-1.0, 0.0, 0.0], kp.shape)
    snap = _snapshot(kp, vel, np.zeros((1, K)))
    nu_ref = np.r_[np.full(4, 5.0), np.zeros(7)]
    seen = Shield(predictor=Ahead(DT, LookaheadConfig())).step(snap, 0, nu_ref).result
    own = Shield().step(snap, 0, nu_ref).result
    np.testing.assert_allclose(seen.prediction.centre[0], own.prediction.centre[0] + np.array([-1.0, 0.0]))
    assert seen.steered != own.steered or not np.array_equal(seen.action, own.action)


# -- the runner: a human faster than the robot, head on, room at the side ------------------------------------
def runner_scenario(speed: float, offset: float) -> Scenario:
    return Scenario("runner", robots=[RobotSpec(start=(0.0, 0.0, 0.0), target=(0, 0.97, 0, -4.0, 0.0, 1.0))],
                    humans=[HumanSpec(waypoints=[(6.0, offset), (-6.0, offset)], speed=speed, clip="run")])


def run_standing_robot(mode: str, scenario: Scenario, steps: int = 70) -> tuple[bool, list[dict], np.ndarray]:
    """A policy that stands still (action 0) through ``ParallelSafetyShield(mode)``: whether the ground truth saw
    a contact, every step's ``info["shield"]`` and the platform poses."""
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    env = ParallelSafetyShield(parallel_env(scenario=scenario, world_config=WorldConfig(max_steps=steps)), mode=mode)
    contact, reports, poses = False, [], []
    try:
        env.reset(seed=0)
        while env.agents:
            _, _, _, _, infos = env.step({"robot_0": np.zeros(11, dtype=np.float32)})
            info = infos["robot_0"]
            reports.append(info["shield"])
            poses.append(info["world"].robots[0].q[:3].copy())
            contact |= info["min_distance_truth"] <= 0.0
    finally:
        env.close()
    return contact, reports, np.array(poses)


@pytest.mark.parametrize("speed, offset", [(1.5, 0.0), (1.8, 0.3)])
def test_a_runner_faster_than_the_robot_hits_it_under_threat_and_not_under_the_default(speed, offset):
    scenario = runner_scenario(speed, offset)
    hit, _, _ = run_standing_robot("threat", scenario)
    assert hit  # the one-step shield only retreats along the normal, and the runner is faster
    hit, reports, poses = run_standing_robot("default", scenario)
    assert not hit
    assert np.abs(poses[:, 1] - offset).max() > 0.8  # it stepped out of the runner's path, not only back
    assert any(r["search_steered"] for r in reports)
    for report in reports:
        assert report["status"] == "ok" or report["slack"] > 0
        assert not report["protective_stop"]


def test_same_seed_same_episode():
    scenario = runner_scenario(1.5, 0.1)
    _, a, pa = run_standing_robot("default", scenario, steps=40)
    _, b, pb = run_standing_robot("default", scenario, steps=40)
    np.testing.assert_array_equal(pa, pb)
    assert a == b
