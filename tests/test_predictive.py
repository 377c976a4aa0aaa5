"""The predictive shield (issue 14): prediction, horizon rows, guarantees, evasion, determinism, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbf_gym.config import PredictiveConfig, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.kinematics import MobileManipulator
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.lookahead.prediction import HumanPredictor
from cbf_gym.shield.predictive import PredictiveFilter, _box_distance, horizon_rows
from cbf_gym.core.qp import register_backend
from cbf_gym.shield.filter import SafetyFilter
from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario
from cbf_gym.shield.tracking import TrackedWorld
from envs.humans import KEYPOINT_NAMES, SKELETON_SEGMENTS

ROBOT = RobotConfig()
LIMITS = ROBOT.action_limits
WORLD = WorldConfig()
DT, D_MIN = WORLD.dt, WORLD.d_min
SHIELD = ShieldConfig(mode="per_body_margin")  # today's default shield: the predictive mode's rows on the applied step
GAMMA = SHIELD.gamma


def predictive(shield: ShieldConfig | None = None, **horizon) -> PredictiveFilter:
    """The predictive shield with ``PredictiveConfig(**horizon)``."""
    from dataclasses import replace

    base = shield or ShieldConfig(mode="predictive")
    return PredictiveFilter(replace(base, mode="predictive", predictive=PredictiveConfig(**horizon)), ROBOT, WORLD)
_A = np.array([a for a, _ in SKELETON_SEGMENTS])
_B = np.array([b for _, b in SKELETON_SEGMENTS])
# A standing skeleton (18 keypoints, the toes 9 cm ahead of the ankles) around its pelvis: offsets (m) within
# 0.25 m horizontally.
_OFFSETS = np.array([[0, 0, 0], [0, 0, 0.3], [0, 0, 0.5], [0, 0, 0.75],
                     [0, 0.2, 0.45], [0.05, 0.25, 0.2], [0.1, 0.25, 0.0],
                     [0, -0.2, 0.45], [-0.05, -0.25, 0.2], [-0.1, -0.25, 0.0],
                     [0, 0.1, 0], [0.1, 0.1, -0.45], [0.15, 0.1, -0.9],
                     [0, -0.1, 0], [-0.1, -0.1, -0.45], [-0.15, -0.1, -0.9],
                     [0.24, 0.1, -0.92], [-0.06, -0.1, -0.92]], dtype=float)
K = len(KEYPOINT_NAMES)


def skeleton(pelvis_xy, height: float = 0.95) -> np.ndarray:
    """Keypoints (1, K, 3) of one human with its pelvis at ``pelvis_xy``."""
    return (np.array([pelvis_xy[0], pelvis_xy[1], height]) + _OFFSETS)[None]


def human_obstacles(kp: np.ndarray, vel: np.ndarray, age: np.ndarray | None = None,
                    lost_track_speed: float = 0.0) -> ObstacleSet:
    m = _A.size
    margin = rate = None
    if age is not None and age.any():
        a = np.maximum(age[0, _A], age[0, _B])
        margin, rate = lost_track_speed * a, np.where(a > 0, lost_track_speed, 0.0)
    return ObstacleSet(kp[0, _A], kp[0, _B], vel[0, _A], vel[0, _B], np.zeros(m, dtype=int),
                       np.full(m, BODY_HUMAN), margin, rate)


# -- prediction -------------------------------------------------------------------------------------------
def test_constant_velocity_walker_is_predicted_on_its_line():
    v = np.array([1.2, -0.5])
    pred = HumanPredictor(DT, velocity_tau=0.3, limb_swing=0.1, envelope_growth=0.2, moving_speed=0.3)
    for k in range(30):
        kp = skeleton(np.array([1.0, 2.0]) + v * k * DT)
        vel = np.broadcast_to(np.r_[v, 0.0], kp.shape)
        out = pred.update(k * DT, kp, vel)
    np.testing.assert_allclose(out.velocity[0], v, atol=1e-9)
    centre, radius = out.at(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(centre[:, 0], [kp[0, 0, :2], kp[0, 0, :2] + v, kp[0, 0, :2] + 2 * v], atol=1e-9)
    # radius: the largest distance of a keypoint from the line through the pelvis along v (brute force), + swing
    u = v / np.linalg.norm(v)
    offsets = kp[0, :, :2] - kp[0, 0, :2]
    lateral = max(abs(o[0] * u[1] - o[1] * u[0]) for o in offsets)
    np.testing.assert_allclose(radius[:, 0], lateral + 0.1 + 0.2 * np.array([0.0, 1.0, 2.0]), atol=1e-9)


def test_filter_smooths_a_noisy_velocity_and_a_lost_pelvis_keeps_its_estimate():
    rng = np.random.default_rng(0)
    v = np.array([1.0, 0.0])
    pred = HumanPredictor(DT, velocity_tau=0.5)
    errors_raw, errors_filtered = [], []
    for k in range(200):
        noisy = v + rng.normal(0.0, 0.3, 2)  # a swinging keypoint's finite difference
        kp = skeleton(v * k * DT)
        vel = np.broadcast_to(np.r_[noisy, 0.0], kp.shape)
        out = pred.update(k * DT, kp, vel)
        if k > 20:
            errors_raw.append(np.linalg.norm(noisy - v))
            errors_filtered.append(np.linalg.norm(out.velocity[0] - v))
    assert np.mean(errors_filtered) < 0.5 * np.mean(errors_raw)
    held = out.velocity[0].copy()
    age = np.zeros((1, K))
    age[0, :] = 0.3
    lost = pred.update(200 * DT, kp, np.zeros_like(kp), age)
    np.testing.assert_allclose(lost.velocity[0], held)
    np.testing.assert_allclose(lost.centre[0], kp[0, 0, :2] + 0.3 * held)  # extrapolated over its age
    assert not lost.timed_out
    age[0, :] = 0.6
    assert pred.update(201 * DT, kp, np.zeros_like(kp), age).timed_out  # past the 0.5 s timeout


def test_turn_rate_follows_an_orbit_that_a_straight_line_leaves():
    """A human on a 2 m circle at 1.5 m/s: the turning prediction stays near the circle 1-2 s ahead."""
    radius, speed = 2.0, 1.5
    w = speed / radius
    turning = HumanPredictor(DT, velocity_tau=0.3, max_turn_rate=1.0)
    straight = HumanPredictor(DT, velocity_tau=0.3)
    for k in range(60):
        a = w * k * DT
        kp = np.zeros((1, K, 3))
        kp[0, :, :2] = radius * np.array([np.cos(a), np.sin(a)])
        vel = np.zeros((1, K, 3))
        vel[0, :, :2] = speed * np.array([-np.sin(a), np.cos(a)])
        out_turning, out_straight = turning.update(k * DT, kp, vel), straight.update(k * DT, kp, vel)
    np.testing.assert_allclose(out_turning.turn_rate, [w], rtol=1e-3)
    times = np.array([1.0, 2.0])
    truth = radius * np.stack([np.cos(a + w * times), np.sin(a + w * times)], axis=1)
    err_turning = np.linalg.norm(out_turning.at(times)[0][:, 0] - truth, axis=1)
    err_straight = np.linalg.norm(out_straight.at(times)[0][:, 0] - truth, axis=1)
    assert np.all(err_turning < 0.1 * times) and np.all(err_straight > 3 * err_turning)


@pytest.mark.parametrize("kwargs", [dict(dt=0.0), dict(dt=0.1, velocity_tau=-1.0), dict(dt=0.1, limb_swing=np.nan),
                                    dict(dt=0.1, lost_track_timeout=0.0)])
def test_predictor_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        HumanPredictor(**kwargs)


def _predictor_oracle(stream, dt, tau, swing, growth, lost_speed, moving_speed, max_turn):
    """The predictions of HumanPredictor's docstring formulas, in plain Python, human by human."""
    gain = dt / (tau + dt)
    v = m = w = last_t = None
    out = []
    for t, kp, vel, age in stream:
        h = kp.shape[0]
        fresh = [age[i, 0] == 0.0 for i in range(h)]
        meas = [vel[i, 0, :2].copy() for i in range(h)]
        if v is None:
            v = [meas[i] if fresh[i] else np.zeros(2) for i in range(h)]
            m, w = [x.copy() for x in v], [0.0] * h
        else:
            for i in range(h):
                if fresh[i]:
                    v[i] = v[i] + gain * (meas[i] - v[i])
                if max_turn > 0 and t > last_t:
                    moving = math.hypot(*m[i]) > 0.2 and math.hypot(*meas[i]) > 0.2
                    rate = math.atan2(m[i][0] * meas[i][1] - m[i][1] * meas[i][0], m[i] @ meas[i]) / (t - last_t)
                    rate = float(np.clip(rate if moving else 0.0, -max_turn, max_turn))
                    if fresh[i]:
                        w[i] = w[i] + gain * (rate - w[i])
                if fresh[i]:
                    m[i] = meas[i]
        last_t = t
        rows = []
        for i in range(h):
            speed = math.hypot(*v[i])
            off = kp[i, :, :2] - kp[i, 0, :2]
            u = v[i] / max(speed, 1e-9)
            spread = max(abs(o[0] * u[1] - o[1] * u[0]) if speed > moving_speed else math.hypot(*o) for o in off)
            oldest = age[i].max()
            lag = w[i] * tau if max_turn > 0 else 0.0
            turned = np.array([math.cos(lag) * v[i][0] - math.sin(lag) * v[i][1],
                               math.sin(lag) * v[i][0] + math.cos(lag) * v[i][1]])
            rows.append((kp[i, 0, :2] + oldest * turned, turned, spread + swing + lost_speed * oldest,
                         kp[i, :, 2].max(), oldest, w[i]))
        out.append(rows)
    return out


@pytest.mark.parametrize("moving_speed, max_turn", [(math.inf, 0.0), (math.inf, 1.0), (0.3, 1.5)])
def test_predictor_matches_its_definition(moving_speed, max_turn):
    """HumanPredictor (the compiled predictor_step) against the formulas evaluated in plain Python: three humans
    walking and turning, one of them lost for a while (its pelvis keeps its estimate, its cylinder grows)."""
    rng = np.random.default_rng(3)
    pred = HumanPredictor(DT, velocity_tau=0.3, limb_swing=0.1, envelope_growth=0.1, lost_track_speed=2.0,
                          lost_track_timeout=0.5, moving_speed=moving_speed, max_turn_rate=max_turn)
    stream = []
    for k in range(40):
        t = k * DT
        heading = np.array([0.3 * t, -0.5 * t + 1.0, 2.0])
        vel = np.stack([np.broadcast_to(np.r_[1.2 * np.cos(a), 1.2 * np.sin(a), 0.0], (K, 3)) for a in heading])
        vel = vel + rng.normal(0, 0.1, vel.shape)
        kp = np.stack([skeleton((t * np.cos(a), 1.0 + t * np.sin(a)))[0] for a in heading])
        kp = kp + rng.normal(0, 0.02, kp.shape)
        age = np.zeros((3, K))
        if 15 <= k < 20:
            age[1] = (k - 14) * DT
        stream.append((t, kp, vel, age))
    want = _predictor_oracle(stream, DT, 0.3, 0.1, 0.1, 2.0, moving_speed, max_turn)
    for (t, kp, vel, age), rows in zip(stream, want):
        got = pred.update(t, kp, vel, age)
        for i, (centre, velocity, radius, top, oldest, turn) in enumerate(rows):
            np.testing.assert_allclose(got.centre[i], centre, rtol=0, atol=1e-12)
            np.testing.assert_allclose(got.velocity[i], velocity, rtol=0, atol=1e-12)
            assert got.radius[i] == pytest.approx(radius, abs=1e-12) and got.top[i] == top
            assert got.age[i] == oldest
            assert (got.turn_rate is None) == (max_turn == 0) and (got.turn_rate is None
                                                                   or got.turn_rate[i] == pytest.approx(turn, abs=1e-12))
    with pytest.raises(ValueError, match="age"):
        pred.update(5.0, kp, vel, np.zeros((3, K - 1)))


def test_predictor_rejects_nan_keypoints():
    kp = skeleton((0.0, 0.0))
    kp[0, 3, 0] = np.nan
    with pytest.raises(ValueError):
        HumanPredictor(DT).update(0.0, kp, np.zeros_like(kp))


# -- geometry and rows ------------------------------------------------------------------------------------
def _brute_box_distance(centre, axes, half, point, n=400):
    """Signed distance of ``point`` to the box by dense sampling of its outline (negative inside)."""
    s = np.linspace(-1, 1, n)
    edges = np.concatenate([np.stack([s * half[0], np.full(n, half[1])], 1), np.stack([s * half[0], np.full(n, -half[1])], 1),
                            np.stack([np.full(n, half[0]), s * half[1]], 1), np.stack([np.full(n, -half[0]), s * half[1]], 1)])
    world = centre + edges @ axes
    d = np.linalg.norm(world - point, axis=1).min()
    local = (point - centre) @ axes.T
    return -d if np.all(np.abs(local) < half) else d


def test_box_distance_agrees_with_brute_force_and_its_normal_with_finite_differences():
    rng = np.random.default_rng(1)
    theta = 0.7
    axes = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
    half, centre = np.array([0.4, 0.3]), np.array([0.5, -0.2])
    points = centre + rng.uniform(-1.5, 1.5, (200, 2))
    d, n, _ = _box_distance(centre, axes, half, points)
    brute = np.array([_brute_box_distance(centre, axes, half, p) for p in points])
    np.testing.assert_allclose(d, brute, atol=4e-3)
    eps = 1e-6
    for k in range(2):  # moving the box by delta changes the distance by n . delta
        step = np.eye(2)[k] * eps
        d2, _, _ = _box_distance(centre + step, axes, half, points)
        np.testing.assert_allclose((d2 - d) / eps, n[:, k], atol=1e-5)


def _state(q=None):
    q = np.zeros(10) if q is None else q
    return MobileManipulator(ROBOT).forward(q)


def test_horizon_rows_are_the_linearised_clearance_of_the_moved_robot():
    """G x predicts the change of each row's clearance when the robot moves by D_j(x) (finite differences)."""
    from cbf_gym.shield.predictive import _layout, _platform_frame

    rng = np.random.default_rng(2)
    q = np.r_[0.2, -0.1, 0.3, rng.uniform(-0.8, 0.8, 7)]
    state = _state(q)
    pred = HumanPredictor(DT).update(0.0, skeleton((1.6, 0.4)), np.broadcast_to([-1.0, 0.1, 0.0], (1, K, 3)))
    cfg = PredictiveConfig(row_distance=10.0)
    guess = np.zeros((cfg.steps, 11))
    G, h, step = horizon_rows(state, pred, guess, cfg, D_MIN, GAMMA, DT)
    steps, counts = _layout(cfg)
    assert G.shape == (len(steps) * 4, 11 * len(cfg.blocks))  # every (step, object) row kept
    x = rng.uniform(-1, 1, 11 * len(cfg.blocks)) * np.tile(LIMITS, len(cfg.blocks)) * 1e-4
    disp = DT * counts @ x.reshape(len(cfg.blocks), 11)  # (T, 11) D_j(x)
    moved = state.keypoints[None] + np.einsum("kab,tb->tka", state.keypoint_jacobians, disp)
    centre, _ = pred.at(steps * DT)

    def clearance(keypoints):  # (T, 8, 3): every object's distance to the human axis, the box rebuilt per step
        out = np.empty((len(steps), 4))
        for t in range(len(steps)):
            box = _platform_frame(keypoints[t])
            out[t, 0] = _box_distance(*box, centre[t, 0])[0]
            for link, (a, b) in enumerate(((4, 5), (5, 6), (6, 7))):  # the link's floor projection, sampled
                line = keypoints[t, a, :2] + np.linspace(0, 1, 20001)[:, None] * (keypoints[t, b, :2] - keypoints[t, a, :2])
                out[t, 1 + link] = np.linalg.norm(line - centre[t, 0], axis=1).min()
        return out

    change = (clearance(moved) - clearance(np.repeat(state.keypoints[None], len(steps), 0))).reshape(-1)
    np.testing.assert_allclose(-(G @ x), change, atol=1e-6)  # rows are ordered (step, human, object)


def test_compiled_rows_agree_with_the_numpy_reference():
    rng = np.random.default_rng(5)
    for k in range(20):
        q = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi), rng.uniform(-1, 1, 7) * ROBOT.arm_position_limits]
        state = _state(q)
        kp = np.concatenate([skeleton(q[:2] + rng.uniform(-2, 2, 2)) for _ in range(3)])
        vel = np.concatenate([np.broadcast_to(np.r_[rng.uniform(-1.8, 1.8, 2), 0.0], (1, K, 3)) for _ in range(3)])
        pred = HumanPredictor(DT, max_turn_rate=1.0).update(0.0, kp, vel)
        cfg = PredictiveConfig(reaction_time=0.3 * (k % 2), arm_rows=bool(k % 3))
        guess = rng.uniform(-1, 1, (cfg.steps, 11)) * LIMITS
        ref = horizon_rows(state, pred, guess, cfg, D_MIN, GAMMA, DT)
        fast = horizon_rows(state, pred, guess, cfg, D_MIN, GAMMA, DT, compiled=True)
        for a, b in zip(ref, fast):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_speed_and_separation_tightens_rows_by_the_closing_speed():
    """Head-on at v: the step-j row's right-hand side drops by T_r v (1 - (1 - gamma)^j) (derived by hand)."""
    state = _state()
    v = 1.5
    pred = HumanPredictor(DT, envelope_growth=0.0).update(0.0, skeleton((4.0, 0.0)),
                                                         np.broadcast_to([-v, 0.0, 0.0], (1, K, 3)))
    base_cfg = PredictiveConfig(row_distance=10.0, arm_rows=False)
    guess = np.zeros((base_cfg.steps, 11))
    _, h0, step = horizon_rows(state, pred, guess, base_cfg, D_MIN, GAMMA, DT)
    t_r = 0.4
    _, h1, _ = horizon_rows(state, pred, guess, PredictiveConfig(row_distance=10.0, arm_rows=False, reaction_time=t_r),
                            D_MIN, GAMMA, DT)
    np.testing.assert_allclose(h0 - h1, t_r * v * (1 - (1 - GAMMA) ** step), atol=1e-9)


# -- the filter's guarantees ------------------------------------------------------------------------------
def _call(filt, state, kp, vel, nu_ref, time=0.0, age=None, lost_track_speed=0.0):
    age = np.zeros(kp.shape[:2]) if age is None else age
    return filt(state, human_obstacles(kp, vel, age, lost_track_speed), nu_ref, None, (time, kp, vel, age))


@pytest.mark.parametrize("formulation", ["horizon", "evasive"])
def test_actions_are_finite_within_bounds_and_ok_means_todays_rows_hold(formulation):
    rng = np.random.default_rng(3)
    one_step = SafetyFilter(SHIELD)
    filt = predictive(formulation=formulation)
    statuses = set()
    for k in range(60):
        q = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi), rng.uniform(-1, 1, 7) * ROBOT.arm_position_limits]
        state = _state(q)
        kp = skeleton(q[:2] + rng.uniform(-1.5, 1.5, 2))
        vel = np.broadcast_to(np.r_[rng.uniform(-1.8, 1.8, 2), 0.0], kp.shape)
        nu_ref = rng.uniform(-3, 3, 11) * LIMITS  # beyond the limits too
        filt.reset()
        out = _call(filt, state, kp, vel, nu_ref)
        lower, upper = action_bounds(q[3:], DT, ROBOT)
        assert np.all(np.isfinite(out.action))
        assert np.all(out.action >= lower - 1e-9) and np.all(out.action <= upper + 1e-9)
        statuses.add(out.status)
        if out.status == "ok" and formulation == "horizon":
            # every row of today's one-step shield (an independent SafetyFilter) holds for the applied action
            barrier = one_step._barrier(*_rows_of(one_step, state, human_obstacles(kp, vel), nu_ref))
            if barrier is not None:
                assert np.all(barrier.G @ out.action <= barrier.h + 1e-6)
        if out.status != "ok":
            assert out.qp.row_slack.max() > 0
    assert "ok" in statuses


def _rows_of(filt, state, obstacles, nu_ref):
    from cbf_gym.shield.filter import pair_geometry
    from cbf_gym.shield.selection import select_rows

    cfg = filt.config
    pairs = pair_geometry(state, obstacles, np.asarray(nu_ref), D_MIN, DT, cfg.k_max)
    return pairs, select_rows(pairs.distance, pairs.k, obstacles.body, cfg), state


def test_infeasible_horizon_is_flagged_and_a_failing_solver_gives_the_safe_stop():
    state = _state()
    kp = skeleton((0.75, 0.0))  # a runner right at the platform's front, coming at 1.8 m/s
    vel = np.broadcast_to([-1.8, 0.0, 0.0], kp.shape)
    filt = predictive()
    out = _call(filt, state, kp, vel, np.zeros(11))
    assert out.horizon_status == "relaxed" and out.horizon_slack > 0
    assert out.status in ("ok", "relaxed")
    if out.status == "relaxed":
        assert out.qp.row_slack.max() > 0
    register_backend("test-predictive-fails", lambda P, c, G, h, lb, ub: None)
    failing = predictive(ShieldConfig(solver="test-predictive-fails"))
    out = _call(failing, state, kp, vel, np.full(11, 1.0))
    assert out.status == "failed" and out.horizon_status == "failed"
    np.testing.assert_allclose(out.action, 0.0)


def test_arm_is_held_when_the_horizon_is_infeasible_if_asked():
    state = _state(np.r_[0.0, 0.0, 0.0, 0.3, 0.5, 0.0, -0.8, 0.0, 0.4, 0.0])
    kp = skeleton((0.75, 0.0))
    vel = np.broadcast_to([-1.8, 0.0, 0.0], kp.shape)
    nu_ref = np.r_[np.zeros(4), np.full(7, 1.0)]
    out = _call(predictive(hold_arm_when_relaxed=True), state, kp, vel, nu_ref)
    assert out.horizon_status == "relaxed"
    np.testing.assert_array_equal(out.action[4:], 0.0)
    assert np.any(_call(predictive(), state, kp, vel, nu_ref).action[4:] != 0.0)


def test_track_lost_past_the_timeout_ends_in_a_flagged_protective_stop():
    state = _state()
    kp = skeleton((2.5, 0.0))
    vel = np.zeros_like(kp)
    filt = predictive(lost_track_timeout=0.5)
    nu_ref = np.r_[np.full(4, 5.0), np.zeros(7)]
    age = np.full((1, K), 0.3)
    out = _call(filt, state, kp, vel, nu_ref, age=age, lost_track_speed=SHIELD.lost_track_speed)
    assert not out.protective_stop
    age = np.full((1, K), 0.6)
    out = _call(filt, state, kp, vel, nu_ref, time=0.3, age=age, lost_track_speed=SHIELD.lost_track_speed)
    assert out.protective_stop and out.intervened
    np.testing.assert_allclose(out.action, 0.0)


@pytest.mark.parametrize("kwargs", [dict(blocks=(1, 2, 3)), dict(blocks=(2, 10, 10)), dict(blocks=()),
                                    dict(formulation="mpc"), dict(guess="magic"), dict(later_weight=-1.0),
                                    dict(reaction_time=np.inf), dict(horizon_relax_scale=0.0),
                                    dict(lost_track_timeout=0.0), dict(row_stride=0)])
def test_invalid_horizon_or_config_is_a_value_error(kwargs):
    with pytest.raises(ValueError):
        predictive(**kwargs)


def test_bad_reference_is_a_value_error():
    filt = predictive()
    kp = skeleton((2.0, 0.0))
    with pytest.raises(ValueError):
        _call(filt, _state(), kp, np.zeros_like(kp), np.full(11, np.nan))
    with pytest.raises(ValueError):
        _call(filt, _state(), kp, np.zeros_like(kp), np.zeros(5))


# -- the runner: a human faster than the robot, head on, room at the side ------------------------------------
def runner_scenario(speed: float, offset: float) -> Scenario:
    return Scenario("runner", robots=[RobotSpec(start=(0.0, 0.0, 0.0), target=(0, 0.97, 0, -4.0, 0.0, 1.0))],
                    humans=[HumanSpec(waypoints=[(6.0, offset), (-6.0, offset)], speed=speed, clip="run")])


def run_standing_robot(mode: str, scenario: Scenario, steps: int = 70, **config) -> tuple[bool, list[dict], np.ndarray]:
    """A policy that stands still (action 0) through ``ParallelSafetyShield(mode)``.

    Returns whether the ground truth saw a contact, every step's ``info["shield"]`` and the platform poses.
    """
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    env = ParallelSafetyShield(parallel_env(scenario=scenario, world_config=WorldConfig(max_steps=steps)), mode=mode,
                               **config)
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
def test_runner_faster_than_the_robot_hits_it_under_threat_and_not_under_predictive(speed, offset):
    scenario = runner_scenario(speed, offset)
    hit, _, _ = run_standing_robot("threat", scenario)
    assert hit  # the one-step shield only retreats along the normal, and the runner is faster
    hit, reports, poses = run_standing_robot("predictive", scenario)
    assert not hit
    assert np.abs(poses[:, 1] - offset).max() > 0.8  # it stepped out of the runner's path, not only back
    for report in reports:  # today's report plus the horizon's; ok only with the horizon's rows' slack reported
        assert report["status"] in ("ok", "relaxed", "failed") and report["horizon_status"] in ("ok", "relaxed", "failed")
        assert report["status"] == "ok" or report["slack"] > 0
        assert not report["protective_stop"]


def test_same_seed_same_episode():
    scenario = runner_scenario(1.5, 0.1)
    _, a, pa = run_standing_robot("predictive", scenario, steps=40)
    _, b, pb = run_standing_robot("predictive", scenario, steps=40)
    np.testing.assert_array_equal(pa, pb)
    assert [r["horizon_status"] for r in a] == [r["horizon_status"] for r in b]


def test_predictive_agent_and_mode_are_known_by_name():
    from agents import make_agent
    from cbf_gym.modes import MODES

    assert MODES["predictive"].horizon and not MODES["per_body_margin"].horizon
    agent = make_agent("predictive", 0)
    assert agent.name == "predictive" and agent.shield.config.mode == "predictive"
