"""The social metrics (:mod:`cbf_gym.metrics.social`), each on a hand-built trajectory against its value by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbf_gym.metrics.social import SocialConfig, footprint_distances, social_metrics

DT = 0.1


def test_footprint_distance_is_zero_inside_and_to_the_nearest_edge_or_corner_outside():
    pose = np.array([1.0, 2.0, math.pi / 2])  # 0.8 m long along y, 0.6 m wide along x
    points = np.array([[1.0, 2.0], [1.0, 2.9], [1.8, 2.0], [1.6, 2.7], [1.2, 2.3]])
    # inside; 0.5 beyond the front edge (y = 2.4); 0.5 beyond the side (x = 1.3); corner (1.3, 2.4): (0.3, 0.3)
    want = [0.0, 0.5, 0.5, math.hypot(0.3, 0.3), 0.0]
    np.testing.assert_allclose(footprint_distances(points, pose, 0.8, 0.6), want, atol=1e-12)


def test_zone_and_danger_shares_count_steps():
    nearest = np.array([0.1, 0.44, 0.45, 1.0, 1.19, 1.2, 3.0, 3.6, np.inf, 10.0])
    gap = np.array([0.05, 0.19, 0.2, 0.5, 1.0, np.inf, 1.0, 1.0, np.inf, 2.0])
    platform = np.zeros((10, 2))
    out = social_metrics(nearest, gap, platform, np.zeros(2), DT)
    assert out["intimate_share"] == pytest.approx(2 / 10)  # 0.1, 0.44
    assert out["personal_share"] == pytest.approx(3 / 10)  # 0.45, 1.0, 1.19
    assert out["social_share"] == pytest.approx(2 / 10)  # 1.2, 3.0 (3.6 is beyond)
    assert out["danger_share"] == pytest.approx(2 / 10)  # 0.05, 0.19
    assert out["path_length"] == 0.0 and out["path_length_ratio"] is None and out["path_irregularity"] == 0.0


def test_path_length_ratio_irregularity_and_jerk_of_an_l_shaped_path():
    # 10 steps of 0.1 m east, then 10 of 0.1 m north: 2 m walked, sqrt(2) m straight, one 90 degree turn
    moves = [(0.1, 0.0)] * 10 + [(0.0, 0.1)] * 10
    platform = np.cumsum(np.array(moves), axis=0)
    out = social_metrics(np.full(20, np.inf), np.full(20, np.inf), platform, np.zeros(2), DT)
    assert out["path_length"] == pytest.approx(2.0)
    assert out["path_length_ratio"] == pytest.approx(2.0 / math.sqrt(2.0))
    assert out["path_irregularity"] == pytest.approx((math.pi / 2) / 2.0)
    # third differences of the positions (start included): nonzero only around the corner, where the step
    # changes from (0.1, 0) to (0, 0.1): the jerk vectors there are +-(-0.1, 0.1) / dt^3 at two samples
    path = np.vstack([np.zeros((1, 2)), platform])
    third = np.diff(path, n=3, axis=0)
    by_hand = np.hypot(third[:, 0], third[:, 1]).sum() / len(third) / DT ** 3
    assert np.count_nonzero(np.hypot(third[:, 0], third[:, 1]) > 1e-12) == 2
    assert out["jerk"] == pytest.approx(by_hand)
    assert out["jerk"] == pytest.approx(2 * math.hypot(0.1, 0.1) / 18 / DT ** 3)


def test_a_pause_between_two_legs_is_still_one_turn_and_bad_limits_are_value_errors():
    moves = [(0.1, 0.0)] * 5 + [(0.0, 0.0)] * 3 + [(0.0, -0.1)] * 5
    platform = np.cumsum(np.array(moves), axis=0)
    out = social_metrics(np.full(13, np.inf), np.full(13, np.inf), platform, np.zeros(2), DT)
    assert out["path_irregularity"] == pytest.approx((math.pi / 2) / 1.0)
    with pytest.raises(ValueError):
        SocialConfig(intimate=1.5)
