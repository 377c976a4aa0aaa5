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
        distance = np.hypot(*(past_c[:n, h] - c).T)
        gone_after = np.append(np.logical_or.accumulate((distance > away)[::-1])[::-1][1:], False)  # any k > i
        for i in range(0, n - lag):
            if distance[i] >= match:
                continue
            if not gone_after[i]:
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


def _path_lengths(places: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(N, H) each human's path length from its record's start (NaN before it), as the route memory keeps it."""
    steps = np.hypot(*np.diff(places, axis=0).transpose(2, 0, 1))  # (N - 1, H)
    arc = np.full(places.shape[:2], np.nan)
    for k, s in enumerate(start.tolist()):
        arc[s:, k] = np.concatenate([[0.0], np.cumsum(steps[s:, k])])
    return arc


def _shuttles(rng: np.random.Generator, n: int, h: int) -> np.ndarray:
    """(N, H, 2) walkers going back and forth along lines of 2-6 m at 1-1.5 m/s, with a little noise: long
    stretches away from where they are at the end, then revisits (what :func:`replay` skips over)."""
    t = DT * np.arange(n)[:, None]
    length, speed = rng.uniform(2.0, 6.0, h), rng.uniform(1.0, 1.5, h)
    phase = (speed * t + rng.uniform(0, 10, h)) % (2 * length)
    along = np.where(phase < length, phase, 2 * length - phase)
    heading = rng.uniform(-np.pi, np.pi, h)
    return (np.stack([along * np.cos(heading), along * np.sin(heading)], axis=-1)
            + rng.normal(0, 0.02, (n, h, 2)))


@pytest.mark.parametrize("walks", ["grid", "shuttles"])
def test_the_compiled_replay_matches_its_definition_on_random_revisiting_walks(walks):
    rng = np.random.default_rng(3)
    replayed = 0
    for trial in range(40):
        n, h, t = int(rng.integers(5, 90)), int(rng.integers(1, 4)), int(rng.integers(1, 12))
        if walks == "grid":  # random walks on a small grid of places, so that some revisit where they are now
            places = rng.integers(0, 4, size=(n, h, 2)) * 0.25 + rng.normal(0, 0.05, (n, h, 2))
            past_v = rng.normal(0, 1.0, (n, h, 2))
        else:  # long records of shuttle walkers, heading as they walk
            n = int(rng.integers(50, 400))
            places = _shuttles(rng, n, h)
            past_v = np.gradient(places, DT, axis=0)
        past_v[-1] = np.where(rng.random((h, 1)) < 0.5, past_v[0], -past_v[0])  # along or against a past one
        centre, velocity = places[-1].copy(), past_v[-1].copy()
        axes = rng.normal(0, 1.0, (t, h, 2))
        args = (int(rng.integers(0, 10)), DT, 0.3, float(rng.choice([0.2, 0.5])), 0.9, 0.3)
        # each human's record starts where it entered: the definition on its own rows from there
        start = np.where(rng.random(h) < 0.5, 0, rng.integers(0, n, h)).astype(np.int64)
        arc = _path_lengths(places, start)
        want, want_mask = axes.copy(), np.zeros(h, dtype=bool)
        for k in range(h):
            s = int(start[k])
            w, m = _replay_by_definition(places[s:, k:k + 1], past_v[s:, k:k + 1], n - s, centre[k:k + 1],
                                         velocity[k:k + 1], axes[:, k:k + 1], *args)
            want[:, k], want_mask[k] = w[:, 0], m[0]
        got = axes.copy()
        kept = arc.copy()
        arc[-1] = -1.0  # replay writes the last update's path length
        mask = replay(places, past_v, arc, n, start, centre, velocity, got, *args)
        np.testing.assert_allclose(arc[-1], kept[-1], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=f"trial {trial}")
        np.testing.assert_array_equal(mask, want_mask)
        replayed += int(mask.sum())
    assert replayed > 10  # the walks do revisit


def test_the_replay_skips_no_update_that_makes_the_walker_gone():
    # Newest to oldest: here, 0.2 m, 0.45 m (beyond match 0.3, within away 0.5), 0.55 m (beyond away), 0.1 m heading
    # along. The skip after the 0.45 m update may not pass over the 0.55 m one: that one makes the oldest a match.
    places = np.array([[0.1, 0.0], [0.55, 0.0], [0.45, 0.0], [0.2, 0.0], [0.0, 0.0]])[:, None]
    past_v = np.tile([[1.0, 0.0]], (5, 1))[:, None]
    start = np.zeros(1, dtype=np.int64)
    args = (0, DT, 0.3, 0.5, 0.9, 0.3)
    want, want_mask = _replay_by_definition(places, past_v, 5, places[-1], past_v[-1], np.zeros((3, 1, 2)), *args)
    got = np.zeros((3, 1, 2))
    mask = replay(places, past_v, _path_lengths(places, start), 5, start, places[-1], past_v[-1], got, *args)
    assert want_mask[0] and mask[0]
    np.testing.assert_allclose(got, want, atol=1e-12)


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
