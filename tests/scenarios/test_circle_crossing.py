"""``circle_crossing`` (:mod:`cbf_gym.scenarios.circle`): CrowdNav's circle, two robots crossing it."""

from __future__ import annotations

import numpy as np
import pytest

from cbf_gym.scenarios import HUMAN_REACH, footprint_distance, get_scenario


@pytest.mark.parametrize("seed", range(20))
def test_humans_start_on_the_circle_and_head_for_the_opposite_point_clear_of_the_robots(seed):
    scenario = get_scenario("circle_crossing", seed=seed)
    assert scenario == get_scenario("circle_crossing", seed=seed) and len(scenario.humans) == 5
    starts = np.array([h.waypoints[0] for h in scenario.humans])
    goals = np.array([h.waypoints[1] for h in scenario.humans])
    np.testing.assert_allclose(goals, -starts)
    assert np.all(np.abs(np.linalg.norm(starts, axis=1) - 4.0) <= np.hypot(0.25, 0.25) + 1e-9)
    gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1) + np.eye(len(starts)) * 10
    assert gaps.min() >= 1.0
    for robot in scenario.robots:
        for point in starts:
            assert footprint_distance(point, robot.start) >= 0.5 + HUMAN_REACH["walk"]
    ways = [np.array(r.target[3:5]) - np.array(r.start[:2]) for r in scenario.robots]
    assert abs(ways[0] @ ways[1]) < 1e-6  # the two ways cross at right angles
    for robot, way in zip(scenario.robots, ways):
        assert 3.0 <= np.linalg.norm(way) <= 8.0 and np.all(np.abs(robot.start[:2]) < 5.0)
        start = np.array(robot.start[:2])  # the way passes through the centre
        assert np.linalg.norm(start - (start @ way) / (way @ way) * way) < 1e-9


def test_options_and_bad_values():
    assert len(get_scenario("circle_crossing", seed=1, n_humans=12).humans) == 12
    assert len(get_scenario("circle_crossing", seed=1, n_robots=1).robots) == 1
    assert get_scenario("circle_crossing", seed=1, speed=1.6).humans[0].clip == "run"
    for bad in (dict(n_humans=-1), dict(radius=9.0), dict(speed=0.0), dict(n_robots=3), dict(n_humans=80)):
        with pytest.raises(ValueError):
            get_scenario("circle_crossing", seed=1, **bad)
    with pytest.raises(ValueError, match="seed"):
        get_scenario("circle_crossing")
