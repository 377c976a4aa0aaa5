"""The space-time search (cbf_gym.lookahead.search) against brute force, and the avoidability study's bounds."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cbf_gym.config import LookaheadConfig, RobotConfig, WorldConfig
from cbf_gym.core.kinematics import MobileManipulator, mecanum_jacobian, mecanum_pinv
from cbf_gym.lookahead.prediction import HumanPrediction
from cbf_gym.lookahead.search import maximin_layers, search_reference

ROBOT = RobotConfig()
WORLD = WorldConfig()
MOVES = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))


def test_cross_max_is_the_largest_of_each_cell_and_its_four_neighbours():
    from experiments.avoidability import cross_grow, cross_max

    rng = np.random.default_rng(0)
    values = rng.normal(size=(7, 9))
    out = cross_max(values)
    for i, j in itertools.product(range(7), range(9)):
        near = [values[i + a, j + b] for a, b in MOVES if 0 <= i + a < 7 and 0 <= j + b < 9]
        assert out[i, j] == max(near)
    mask = np.zeros((9, 9), dtype=bool)
    mask[4, 4] = True
    ii, jj = np.indices((9, 9))
    np.testing.assert_array_equal(cross_grow(mask, 3), np.abs(ii - 4) + np.abs(jj - 4) <= 3)


def _rectangle_to_point(point: np.ndarray, half: tuple[float, float]) -> float:
    """Distance of a point to the axis-aligned rectangle at the origin, by dense sampling of its border."""
    if abs(point[0]) <= half[0] and abs(point[1]) <= half[1]:
        return 0.0
    xs = np.linspace(-half[0], half[0], 801)
    ys = np.linspace(-half[1], half[1], 601)
    border = np.concatenate([np.stack([xs, np.full_like(xs, y)], 1) for y in (-half[1], half[1])]
                            + [np.stack([np.full_like(ys, x), ys], 1) for x in (-half[0], half[0])])
    return float(np.min(np.linalg.norm(border - point, axis=1)))


def test_maximin_layers_equal_the_best_worst_clearance_over_every_lattice_path():
    """V_T(cell) = max over every T-step lattice path from the centre ending there of its worst clearance, the
    clearance of each cell from a sampled footprint (not the kernel's formula)."""
    rng = np.random.default_rng(1)
    steps, cell, half, cap = 3, 0.1, (0.4, 0.3), 0.3
    # two humans closing in from either side, a little off their straight lines
    lx = np.array([[1.0, -0.9], [0.9, -0.8], [0.8, -0.7]]) + rng.uniform(-0.03, 0.03, size=(steps, 2))
    ly = np.array([[0.3, -0.8], [0.3, -0.7], [0.2, -0.6]]) + rng.uniform(-0.03, 0.03, size=(steps, 2))
    radii = rng.uniform(0.2, 0.3, size=(steps, 2))
    values = maximin_layers(lx, ly, radii, cell, steps, half, cap)
    n = 2 * steps + 1

    def clearance(t, i, j):
        x, y = (i - steps) * cell, (j - steps) * cell
        gaps = [_rectangle_to_point(np.array([lx[t, h] - x, ly[t, h] - y]), half) - radii[t, h] for h in range(2)]
        return min(cap, *gaps)

    best = np.full((n, n), -np.inf)
    for moves in itertools.product(MOVES, repeat=steps):
        i = j = steps
        worst = np.inf
        for t, (a, b) in enumerate(moves):
            i, j = i + a, j + b
            worst = min(worst, clearance(t, i, j))
        best[i, j] = max(best[i, j], worst)
    reached = np.isfinite(best)
    np.testing.assert_array_equal(np.isfinite(values[-1]), reached)
    np.testing.assert_allclose(values[-1][reached], best[reached], atol=2e-3)
    assert np.ptp(best[reached]) > 0.2  # the paths are ranked, not all alike


def _state(x=0.0, y=0.0, theta=0.0):
    return MobileManipulator(ROBOT).forward(np.r_[x, y, theta, np.zeros(7)])


def _human(centre, velocity, radius=0.35) -> HumanPrediction:
    return HumanPrediction(np.array([centre], float), np.array([velocity], float), np.array([radius]),
                           np.array([1.7]), np.zeros(1), 0.1, 0.5)


def _forward(speed: float) -> np.ndarray:
    nu = np.zeros(11)
    nu[:4] = mecanum_pinv(ROBOT) @ np.array([speed, 0.0, 0.0])
    return nu


def test_search_keeps_a_reference_whose_path_stays_clear():
    nu = _forward(0.5)
    out, result = search_reference(_state(), _human((0.0, 4.0), (1.0, 0.0)), nu, ROBOT, 20, WORLD.dt, 0.25)
    np.testing.assert_array_equal(out, nu)
    assert not result.active


def test_search_steps_aside_from_a_faster_human_on_a_collision_course():
    """A runner at 1.6 m/s head on: the reference (standing still) is replaced by a sideways way whose predicted
    clearance is positive, and the platform's first move is mostly sideways."""
    nu = np.zeros(11)
    nu[4:] = 0.1  # the arm's reference is kept
    out, result = search_reference(_state(theta=0.3), _human((2.6 * math.cos(0.3), 2.6 * math.sin(0.3)),
                                                             (-1.6 * math.cos(0.3), -1.6 * math.sin(0.3))),
                                   nu, ROBOT, 20, WORLD.dt, 0.25)
    assert result.active and result.clearance > 0
    np.testing.assert_array_equal(out[4:], nu[4:])
    vx, vy, _ = mecanum_jacobian(ROBOT) @ out[:4]
    assert abs(vy) > abs(vx) and abs(vy) > 0.5
    assert np.abs(out[:4]).max() <= ROBOT.wheel_speed_limit
    # the chosen way, checked on its own: the footprint along it stays clear of the predicted cylinder
    prediction = _human((2.6 * math.cos(0.3), 2.6 * math.sin(0.3)), (-1.6 * math.cos(0.3), -1.6 * math.sin(0.3)))
    axes, radii = prediction.at(WORLD.dt * np.arange(1, 21))
    c, s = math.cos(0.3), math.sin(0.3)
    for k in range(20):
        d = axes[k, 0] - result.path[k + 1]
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        gap = _rectangle_to_point(local, (0.4, 0.3)) - radii[k, 0]
        assert gap >= result.clearance - 2e-3


def test_search_does_not_keep_a_reference_into_a_human():
    out, result = search_reference(_state(), _human((1.6, 0.0), (0.0, 0.0)), _forward(1.0), ROBOT, 20, WORLD.dt,
                                   0.25)
    assert result.active
    vx, _, _ = mecanum_jacobian(ROBOT) @ out[:4]
    assert vx < 0.6  # it no longer drives on at full speed into the standing person


def test_predicted_axes_follow_the_integrated_turning_velocity():
    """HumanPrediction.at (the compiled predict_axes): each axis against a fine Euler integration of its velocity
    turning at its rate, straight for a zero rate."""
    prediction = HumanPrediction(np.array([[1.0, -2.0], [0.0, 0.5], [3.0, 3.0]]),
                                 np.array([[1.2, 0.3], [-0.4, 1.0], [0.8, -0.8]]), np.array([0.3, 0.4, 0.5]),
                                 np.full(3, 1.7), np.zeros(3), 0.1, 0.5, turn_rate=np.array([0.9, 0.0, -1e-8]))
    times = np.array([0.0, 0.1, 0.7, 2.0])
    axes, radii = prediction.at(times)
    fine = 20000
    dt = times[-1] / fine
    for h in range(3):
        v, point, w = prediction.velocity[h].copy(), prediction.centre[h].copy(), prediction.turn_rate[h]
        track = [point.copy()]
        for _ in range(fine):
            point = point + dt * v
            c, s = math.cos(w * dt), math.sin(w * dt)
            v = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
            track.append(point.copy())
        for j, t in enumerate(times):
            np.testing.assert_allclose(axes[j, h], track[int(round(t / dt))], atol=2e-4)
    np.testing.assert_allclose(radii, prediction.radius[None] + 0.1 * times[:, None])


def test_search_takes_the_clearest_end_nearest_to_the_reference_and_a_path_that_keeps_it():
    """The compiled search's choices against their definitions, from the layers of maximin_layers: two humans
    closing in; the end is within the tolerance of the best of the last layer and, among those, nearest to
    where the reference was going; the path starts at the centre, moves by a lattice step or stays, and keeps
    the end's clearance in every layer."""
    rng = np.random.default_rng(5)
    steps, separation, tolerance = 20, 0.25, 0.02
    cell = ROBOT.wheel_speed_limit * ROBOT.wheel_radius * WORLD.dt
    half = (0.5 * ROBOT.platform_length, 0.5 * ROBOT.platform_width)
    searched = 0
    for trial in range(6):
        centre = rng.uniform(-2.5, 2.5, (2, 2)) + np.array([[2.0, 0.0], [-2.0, 0.5]])
        prediction = HumanPrediction(centre, -0.8 * centre + rng.normal(0, 0.2, (2, 2)), np.array([0.3, 0.35]),
                                     np.full(2, 1.7), np.zeros(2), 0.1, 0.5)
        theta = rng.uniform(-1, 1)
        nu = _forward(rng.uniform(0.0, 1.0))
        out, result = search_reference(_state(theta=theta), prediction, nu, ROBOT, steps, WORLD.dt, separation)
        if not result.active:
            continue
        searched += 1
        axes, radii = prediction.at(WORLD.dt * np.arange(1, steps + 1))
        c, s = math.cos(theta), math.sin(theta)
        d = axes - _state(theta=theta).keypoints[:4, :2].mean(axis=0)
        values = maximin_layers(c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], radii, cell, steps,
                                half, separation)
        last = values[-1]
        ends = np.argwhere(last >= last.max() - tolerance)
        vx, vy, _ = mecanum_jacobian(ROBOT) @ nu[:4]
        goal = np.array([vx, vy]) * steps * WORLD.dt / cell + steps
        cost = ((ends - goal) ** 2).sum(axis=1)
        end = tuple(result.cells[-1])
        assert list(end) in ends.tolist() and cost[ends.tolist().index(list(end))] == cost.min()
        assert result.clearance == last[end]
        assert tuple(result.cells[0]) == (steps, steps)
        assert np.all(np.abs(np.diff(result.cells, axis=0)).sum(axis=1) <= 1)
        assert all(values[j][tuple(result.cells[j])] >= result.clearance for j in range(steps + 1))
    assert searched >= 4  # the cases search (clearances from -0.13 to 0.25 m)


@pytest.mark.parametrize("field, value", [("search_lookahead", 0), ("search_separation", -0.1),
                                          ("search_tolerance", np.nan), ("steps", 1.5)])
def test_invalid_search_config_is_a_value_error(field, value):
    with pytest.raises(ValueError, match=field):
        LookaheadConfig(**{field: value})


# -- the avoidability study's bounds (experiments/avoidability.py) -------------------------------------------
def _ring(radius: float, n: int = 60, z: float = 0.15):
    from experiments.avoidability import HumanSamples

    angles = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    points = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.full(n, z)], axis=1)
    return HumanSamples(points, np.full(n, 0.12), np.full(n, 0.1))


def test_a_closing_ring_is_a_certain_contact_and_a_passing_one_is_avoidable():
    from experiments.avoidability import classify

    start, target = np.zeros(3), np.array([6.0, 0.0])
    closing = [[_ring(3.0 - 0.1 * k)] for k in range(31)]  # closes at 1 m/s onto the robot, no gap
    out = classify(closing, start, target, WORLD, ROBOT, 0.5)
    assert out["certain_contact_step"] is not None and not out["avoidable"]
    assert out["certain_contact_step"] <= 28  # the ring's points reach the platform disc by then
    far = [[_ring(3.0 + 0.1 * k)] for k in range(31)]  # opens away from the robot
    out = classify(far, start, target, WORLD, ROBOT, 0.5)
    assert out["certain_contact_step"] is None and out["avoidable"] and out["avoidable_in_arena"]
