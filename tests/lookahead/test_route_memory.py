"""The route memory of the human predictor (cbf_gym.lookahead.route_memory): walkers who repeat their routes are
predicted from their own past, through turnarounds and corners the constant-turn model cannot see.

The truth is :class:`cbf_gym.scenarios.HumanPath`, the humans' scripted paths; the compiled matching rule
(:func:`cbf_gym.kernels.prediction.replay`) is checked against a plain-Python reading of its docstring.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cbf_gym.kernels.prediction import replay
from cbf_gym.config import LookaheadConfig, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.kinematics import MobileManipulator, mecanum_pinv
from cbf_gym.lookahead.prediction import HumanPrediction, HumanPredictor
from cbf_gym.scenarios import HumanPath, HumanSpec
from cbf_gym.lookahead.search import search_reference

DT = WorldConfig().dt
STEPS = LookaheadConfig().steps
ROBOT = RobotConfig()
# A rigid stick figure around its pelvis (16 keypoints, within 0.2 m horizontally).
_OFFSETS = np.column_stack([0.2 * np.cos(np.arange(16)), 0.15 * np.sin(np.arange(16)), np.linspace(-0.9, 0.7, 16)])


def _observe(path: HumanPath, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (1, 16, 3) and velocities of a human whose pelvis follows ``path`` at time ``t``."""
    position = path.state(t)[0]
    eps = 1e-4
    velocity = (path.state(t + eps)[0] - path.state(t - eps)[0]) / (2 * eps)
    kp = np.r_[position, 0.95] + _OFFSETS
    vel = np.broadcast_to(np.r_[velocity, 0.0], kp.shape)
    return kp[None], np.array(vel)[None]


def _walk(path: HumanPath, duration: float, memory: bool = True) -> list[tuple[float, HumanPrediction]]:
    predictor = HumanPredictor(DT, LookaheadConfig(max_turn_rate=1.0, route_memory=memory))
    out = []
    for i in range(int(round(duration / DT)) + 1):
        t = i * DT
        out.append((t, predictor.update(t, *_observe(path, t))))
    return out


def _truth(path: HumanPath, t: float, prediction: HumanPrediction) -> np.ndarray:
    """The true future axis (T, 2): the pelvis's path displacement added to the axis now."""
    ahead = path.state(t + DT * np.arange(1, STEPS + 1))[0]
    return prediction.centre[0] + ahead - path.state(t)[0]


def _errors(path: HumanPath, walk) -> tuple[np.ndarray, np.ndarray]:
    """Per update: the largest error of the route memory's future and of the model's, against the truth (m)."""
    memory, model = [], []
    for t, prediction in walk:
        truth = _truth(path, t, prediction)
        memory.append(np.abs(prediction.future[0][:, 0] - truth).max())
        model.append(np.abs(prediction.at(DT * np.arange(1, STEPS + 1))[0][:, 0] - truth).max())
    return np.array(memory), np.array(model)


def test_a_shuttle_walker_is_predicted_through_its_turnaround_once_it_has_walked_there():
    # 4 m back and forth at 1.2 m/s: a period of 6.7 s; it starts at 0 heading for (4, 0)
    path = HumanPath(HumanSpec(waypoints=((0.0, 0.0), (4.0, 0.0)), speed=1.2, loop="pingpong"))
    walk = _walk(path, 20.0)
    memory, model = _errors(path, walk)
    times = np.array([t for t, _ in walk])
    # the turnarounds at (4, 0) come at 3.33 s, 10 s, 16.7 s; at (0, 0) at 6.67 s and 13.3 s
    before_turn = [int(np.abs(times - (tc - 1.0)).argmin()) for tc in (10.0 / 3, 10.0, 50.0 / 3)]
    first, second, third = before_turn
    # the first approach to (4, 0) was never walked: the model's straight line, 1.2 m off at the horizon
    np.testing.assert_array_equal(memory[first], model[first])
    assert model[first] > 1.0
    # once it has walked there, the memory replays the turnaround: within 10 cm (the nearest recorded update is up
    # to half a period's walk away, 6 cm here, and the turnaround falls between updates), where the model is 1 m off
    for i in (second, third):
        assert model[i] > 1.0
        assert memory[i] < 0.1
    # after the first full period every prediction is within 10 cm of the truth (a retrace or a replay), but at
    # the instants of a turnaround, where the measured velocity is 0 and the model holds the human still
    walking = np.array([np.hypot(*_observe(path, t)[1][0, 0, :2]) > LookaheadConfig().route_speed for t in times])
    assert memory[(times > 6.67 + 2.0) & walking].max() < 0.1
    assert model[times > 6.67 + 2.0].max() > 1.0


def test_a_walker_round_a_square_is_predicted_round_its_corners_after_one_lap():
    path = HumanPath(HumanSpec(waypoints=((0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0)), speed=1.5, loop="cycle"))
    walk = _walk(path, 20.0)  # one lap: 12 m, 8 s
    memory, model = _errors(path, walk)
    times = np.array([t for t, _ in walk])
    lap = 8.0
    assert memory[times > lap + 0.5].max() < 0.1
    assert model[times > lap + 0.5].max() > 0.5  # the corners' 90 degrees are beyond the model's turn rate
    # nothing replayed in the first lap but the turn-rate model itself
    np.testing.assert_array_equal(memory[times < lap - 0.5], model[times < lap - 0.5])


def test_the_memory_starts_afresh_on_a_gap_a_new_crowd_or_a_reset():
    path = HumanPath(HumanSpec(waypoints=((0.0, 0.0), (4.0, 0.0)), speed=1.2, loop="pingpong"))
    predictor = HumanPredictor(DT, LookaheadConfig(max_turn_rate=1.0))
    for i in range(120):
        prediction = predictor.update(i * DT, *_observe(path, i * DT))
    model = prediction.at(DT * np.arange(1, STEPS + 1))[0]
    assert np.abs(prediction.future[0] - model).max() > 0.5  # replaying
    t = 120 * DT + 0.35  # a gap: not one control period later
    prediction = predictor.update(t, *_observe(path, t))
    np.testing.assert_array_equal(prediction.future[0], prediction.at(DT * np.arange(1, STEPS + 1))[0])
    predictor.reset()
    prediction = predictor.update(0.0, *_observe(path, 0.0))
    np.testing.assert_array_equal(prediction.future[0], prediction.at(DT * np.arange(1, STEPS + 1))[0])


def test_without_the_memory_a_prediction_carries_no_future_and_bad_settings_are_value_errors():
    path = HumanPath(HumanSpec(waypoints=((0.0, 0.0), (4.0, 0.0)), speed=1.2, loop="pingpong"))
    assert _walk(path, 1.0, memory=False)[-1][1].future is None
    for field, bad in (("route_lag", -1.0), ("route_match", np.inf), ("route_cos", 1.5), ("route_memory", "yes")):
        with pytest.raises(ValueError, match=field):
            LookaheadConfig(**{field: bad})


def _replay_by_definition(past_c, past_v, n, centre, velocity, axes, lag, dt, match, away, cos_min, min_speed):
    """The matching rule of :func:`replay`'s docstring, evaluated update by update in plain Python."""
    out = axes.copy()
    mask = np.zeros(centre.shape[0], dtype=bool)
    for h in range(centre.shape[0]):
        c, v = centre[h], velocity[h]
        speed = float(np.hypot(*v))
        if speed < min_speed:
            continue
        kinds = np.zeros(n, dtype=int)  # 1 along, -1 against, 0 no match
        for i in range(0, n - lag):
            if np.hypot(*(past_c[i, h] - c)) >= match:
                continue
            if not any(np.hypot(*(past_c[k, h] - c)) > away for k in range(i + 1, n)):
                continue
            u = past_v[i, h]
            if np.hypot(*u) * speed <= 1e-9:
                continue
            cos = float(u @ v) / (np.hypot(*u) * speed)
            kinds[i] = 1 if cos > cos_min else -1 if cos < -cos_min else 0

        def nearest_of_latest_pass(kind):
            hits = np.flatnonzero(kinds == kind)
            if not hits.size:
                return None
            end = start = int(hits[-1])
            while start > 0 and kinds[start - 1] == kind:
                start -= 1
            run = range(start, end + 1)
            dist = [np.hypot(*(past_c[i, h] - c)) for i in run]
            return run[len(dist) - 1 - int(np.argmin(dist[::-1]))]  # the latest of the nearest

        forward, backward = nearest_of_latest_pass(1), nearest_of_latest_pass(-1)
        forward, backward = ([forward] if forward is not None else []), ([backward] if backward is not None else [])
        mask[h] = bool(forward or backward)
        for j in range(axes.shape[0]):
            if forward:
                i = forward[-1]
                out[j, h] = c + past_c[min(i + j + 1, n - 1), h] - past_c[i, h]
            elif backward:
                i = backward[-1]
                k = i - j - 1
                out[j, h] = c + past_c[max(k, 0), h] - past_c[i, h] - max(-k, 0) * dt * past_v[0, h]
    return out, mask


def test_the_compiled_replay_matches_its_definition_on_random_revisiting_walks():
    rng = np.random.default_rng(3)
    replayed = 0
    for trial in range(40):
        n, h, t = int(rng.integers(5, 90)), int(rng.integers(1, 4)), int(rng.integers(1, 12))
        # random walks on a small grid of places, so that some revisit where they are now, both ways
        places = rng.integers(0, 4, size=(n, h, 2)) * 0.25 + rng.normal(0, 0.05, (n, h, 2))
        past_v = rng.normal(0, 1.0, (n, h, 2))
        past_v[-1] = np.where(rng.random((h, 1)) < 0.5, past_v[0], -past_v[0])  # along or against a past one
        centre, velocity = places[-1].copy(), past_v[-1].copy()
        axes = rng.normal(0, 1.0, (t, h, 2))
        args = (int(rng.integers(0, 10)), DT, 0.3, float(rng.choice([0.2, 0.5])), 0.9, 0.3)
        # each human's record starts where it entered: the definition on its own rows from there
        start = np.where(rng.random(h) < 0.5, 0, rng.integers(0, n, h)).astype(np.int64)
        want, want_mask = axes.copy(), np.zeros(h, dtype=bool)
        for k in range(h):
            s = int(start[k])
            w, m = _replay_by_definition(places[s:, k:k + 1], past_v[s:, k:k + 1], n - s, centre[k:k + 1],
                                         velocity[k:k + 1], axes[:, k:k + 1], *args)
            want[:, k], want_mask[k] = w[:, 0], m[0]
        got = axes.copy()
        mask = replay(places, past_v, n, start, centre, velocity, got, *args)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=f"trial {trial}")
        np.testing.assert_array_equal(mask, want_mask)
        replayed += int(mask.sum())
    assert replayed > 10  # the walks do revisit


def test_the_search_follows_the_future_a_prediction_carries():
    state = MobileManipulator(ROBOT).forward(np.zeros(10))
    nu = np.zeros(11)
    nu[:4] = mecanum_pinv(ROBOT) @ np.array([0.5, 0.0, 0.0])
    # the model says the human walks away along +x ahead of the robot: the reference's path stays clear
    model = HumanPrediction(np.array([[3.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([0.3]), np.array([1.7]),
                            np.zeros(1), 0.1, 0.5)
    out, result = search_reference(state, model, nu, ROBOT, STEPS, DT, 0.3)
    assert not result.active
    # the same human known to turn round and come back at 1.5 m/s: the search steps aside
    times = DT * np.arange(1, STEPS + 1)
    axes = np.stack([3.0 - 1.5 * times, np.zeros(STEPS)], axis=1)[:, None]
    back = replace(model, future=(axes, 0.3 + 0.1 * times[:, None]))
    out, result = search_reference(state, back, nu, ROBOT, STEPS, DT, 0.3)
    assert result.active and abs(result.path[-1, 1]) > 0.5
    with pytest.raises(ValueError, match="future"):
        search_reference(state, replace(model, future=(axes[:5], np.zeros((5, 1)))), nu, ROBOT, STEPS, DT, 0.3)


def test_the_shield_predicts_with_the_memory_when_configured():
    from cbf_gym.shield import Shield

    on = Shield(world=WorldConfig(), robot=ROBOT)
    assert on.predictor.memory is not None and on.predictor.memory.times.size == STEPS
    off = Shield(replace(ShieldConfig(), lookahead=LookaheadConfig(route_memory=False)), ROBOT, WorldConfig())
    assert off.predictor.memory is None


def test_the_overlays_draw_the_future_the_search_saw():
    from cbf_gym.shield import SafetyFilter

    filt = SafetyFilter(ShieldConfig(), ROBOT, WorldConfig())
    state = MobileManipulator(ROBOT).forward(np.zeros(10))
    times = DT * np.arange(1, STEPS + 1)
    model = HumanPrediction(np.array([[3.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([0.3]), np.array([1.7]),
                            np.zeros(1), 0.1, 0.5)
    axes = np.stack([3.0 - 1.5 * times, 0.2 * times], axis=1)[:, None]
    from cbf_gym.core.obstacles import ObstacleSet

    seen = filt(state, ObstacleSet.empty(), np.zeros(11), None, replace(model, future=(axes, 0.3 + 0.1 * times[:, None])))
    np.testing.assert_allclose(seen.human_paths[0, 1:, :2], axes[:, 0])
    np.testing.assert_allclose(seen.human_paths[0, 0, :2], model.centre[0])
    plain = filt(state, ObstacleSet.empty(), np.zeros(11), None, model)  # no future: the model's line
    np.testing.assert_allclose(plain.human_paths[0, 1:, :2], model.at(times)[0][:, 0])
    np.testing.assert_allclose(plain.robot_path, np.repeat(state.keypoints[:4].mean(axis=0)[None], STEPS + 1, 0))
