"""The humans' predictor (:class:`cbf_gym.lookahead.prediction.HumanPredictor`): filter, turns, lost tracks, and its
compiled update against the formulas of its docstring in plain Python."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbf_gym.config import LookaheadConfig, WorldConfig
from cbf_gym.lookahead.prediction import HumanPredictor
from envs.humans import KEYPOINT_NAMES

DT = WorldConfig().dt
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



def test_constant_velocity_walker_is_predicted_on_its_line():
    v = np.array([1.2, -0.5])
    pred = HumanPredictor(DT, LookaheadConfig(velocity_tau=0.3, limb_swing=0.1, envelope_growth=0.2, max_turn_rate=0.0,
                                               route_memory=False))
    for k in range(30):
        kp = skeleton(np.array([1.0, 2.0]) + v * k * DT)
        vel = np.broadcast_to(np.r_[v, 0.0], kp.shape)
        out = pred.update(k * DT, kp, vel)
    np.testing.assert_allclose(out.velocity[0], v, atol=1e-9)
    centre, radius = out.at(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(centre[:, 0], [kp[0, 0, :2], kp[0, 0, :2] + v, kp[0, 0, :2] + 2 * v], atol=1e-9)
    # radius: the largest horizontal distance of a keypoint from the pelvis (brute force), + swing, + growth x t
    spread = max(math.hypot(*o) for o in kp[0, :, :2] - kp[0, 0, :2])
    np.testing.assert_allclose(radius[:, 0], spread + 0.1 + 0.2 * np.array([0.0, 1.0, 2.0]), atol=1e-9)


def test_filter_smooths_a_noisy_velocity_and_a_lost_pelvis_keeps_its_estimate():
    rng = np.random.default_rng(0)
    v = np.array([1.0, 0.0])
    pred = HumanPredictor(DT, LookaheadConfig(velocity_tau=0.5, route_memory=False))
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
    turning = HumanPredictor(DT, LookaheadConfig(velocity_tau=0.3, max_turn_rate=1.0, route_memory=False))
    straight = HumanPredictor(DT, LookaheadConfig(velocity_tau=0.3, max_turn_rate=0.0, route_memory=False))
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


@pytest.mark.parametrize("field, value", [("velocity_tau", -1.0), ("limb_swing", np.nan), ("lost_track_timeout", 0.0),
                                          ("steps", 0), ("route_cos", 1.5), ("max_turn_rate", -0.1),
                                          ("route_memory", "yes"), ("search_lookahead", 2.5)])
def test_bad_lookahead_settings_are_value_errors_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"LookaheadConfig.{field}"):
        LookaheadConfig(**{field: value})


@pytest.mark.parametrize("kwargs", [dict(dt=0.0), dict(dt=np.nan), dict(dt=0.1, lost_track_speed=-1.0),
                                    dict(dt=0.1, config="default")])
def test_predictor_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        HumanPredictor(**kwargs)


def _predictor_oracle(stream, dt, tau, swing, growth, lost_speed, max_turn):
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
            spread = max(math.hypot(*o) for o in kp[i, :, :2] - kp[i, 0, :2])
            oldest = age[i].max()
            lag = w[i] * tau if max_turn > 0 else 0.0
            turned = np.array([math.cos(lag) * v[i][0] - math.sin(lag) * v[i][1],
                               math.sin(lag) * v[i][0] + math.cos(lag) * v[i][1]])
            rows.append((kp[i, 0, :2] + oldest * turned, turned, spread + swing + lost_speed * oldest,
                         kp[i, :, 2].max(), oldest, w[i]))
        out.append(rows)
    return out


@pytest.mark.parametrize("max_turn", [0.0, 1.0, 1.5])
def test_predictor_matches_its_definition(max_turn):
    """HumanPredictor (the compiled predictor_step) against the formulas evaluated in plain Python: three humans
    walking and turning, one of them lost for a while (its pelvis keeps its estimate, its cylinder grows)."""
    rng = np.random.default_rng(3)
    pred = HumanPredictor(DT, LookaheadConfig(velocity_tau=0.3, limb_swing=0.1, envelope_growth=0.1,
                                              lost_track_timeout=0.5, max_turn_rate=max_turn, route_memory=False),
                          lost_track_speed=2.0)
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
    want = _predictor_oracle(stream, DT, 0.3, 0.1, 0.1, 2.0, max_turn)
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
