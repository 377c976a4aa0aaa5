"""The compiled path state (:func:`cbf_gym.kernels.paths.path_states`) against the numpy evaluation of
:meth:`HumanPath.state` at an array of times and against points walked off by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbf_gym.scenarios import HumanPath, HumanSpec, PathSet, make_random_scenario, orbit_waypoints

SQUARE = ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0))


def _paths() -> list[HumanPath]:
    specs = [h for seed in range(12) for h in make_random_scenario(seed).humans]
    specs += [HumanSpec(waypoints=SQUARE, speed=0.7, loop="cycle", phase=1.3),
              HumanSpec(waypoints=SQUARE, speed=1.1, loop="pingpong", phase=-4.0),
              HumanSpec(waypoints=orbit_waypoints((1.0, -1.0), 1.5, 48), speed=1.0, loop="cycle")]
    return [HumanPath(spec) for spec in specs]


@pytest.mark.parametrize("turn_distance", [0.0, 0.5, 3.0])
def test_path_set_equals_numpy_state_of_each_path(turn_distance):
    paths = _paths()
    paths_set = PathSet(paths)
    times = np.concatenate([np.arange(0.0, 40.0, 0.1), np.random.default_rng(0).uniform(-200.0, 200.0, 40)])
    rows = np.arange(len(paths))[::-1].copy()  # any order of rows
    turn = np.full(rows.size, turn_distance)
    expected = [path.state(times, turn_distance) for path in paths]  # numpy, over the times
    for k, t in enumerate(times.tolist()):
        position, heading, distance = paths_set.states(t, rows, turn)
        for h, p in enumerate(rows.tolist()):
            e_position, e_heading, e_distance = (a[k] for a in expected[p])
            np.testing.assert_allclose(position[h], e_position, rtol=0, atol=1e-12)
            np.testing.assert_allclose(distance[h], e_distance, rtol=0, atol=1e-12)
            gap = (heading[h] - e_heading + math.pi) % (2 * math.pi) - math.pi
            assert abs(gap) < 1e-9 and -math.pi <= heading[h] <= math.pi
        one = paths[rows[0]].state(t, turn_distance)  # a scalar time: the same compiled state
        assert np.array_equal(one[0], position[0]) and one[1] == heading[0] and one[2] == distance[0]


def test_points_walked_by_hand():
    """The 2 m square walked at 1 m/s: cycle from (0, 0) anticlockwise; pingpong out along its three edges and back."""
    cycle = PathSet([HumanPath(HumanSpec(waypoints=SQUARE, loop="cycle")),
                     HumanPath(HumanSpec(waypoints=SQUARE, loop="pingpong"))])
    rows, straight = np.array([0, 1]), np.zeros(2)
    for t, (c_xy, c_heading), (p_xy, p_heading) in (
            (0.5, ((0.5, 0.0), 0.0), ((0.5, 0.0), 0.0)),
            (3.0, ((2.0, 1.0), math.pi / 2), ((2.0, 1.0), math.pi / 2)),
            (5.0, ((1.0, 2.0), math.pi), ((1.0, 2.0), math.pi)),
            (7.0, ((0.0, 1.0), -math.pi / 2), ((1.0, 2.0), 0.0)),  # pingpong: back along the top edge
            (11.0, ((2.0, 1.0), math.pi / 2), ((1.0, 0.0), math.pi))):
        position, heading, distance = cycle.states(t, rows, straight)
        np.testing.assert_allclose(position, [c_xy, p_xy], rtol=0, atol=1e-12)
        expected = np.array([c_heading, p_heading])  # pi and -pi are one heading
        np.testing.assert_allclose(np.c_[np.cos(heading), np.sin(heading)], np.c_[np.cos(expected), np.sin(expected)],
                                   rtol=0, atol=1e-12)
        np.testing.assert_array_equal(distance, [t, t])
    # Turning over 1 m round the corner at (2, 0) (walked 2 m): halfway through the turn at the corner itself.
    _, heading, _ = cycle.states(2.0, rows, np.ones(2))
    np.testing.assert_allclose(heading, [math.pi / 4, math.pi / 4], rtol=0, atol=1e-12)
