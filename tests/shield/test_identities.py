"""Humans who come and go: the shield's tracker, predictor and route memory follow each human's identity.

The oracle of each test is the same stream with the other humans left out: what the shield knows of a human
must not depend on who else entered or left."""

from __future__ import annotations

import numpy as np
import pytest

from cbf_gym.config import LookaheadConfig, WorldConfig
from cbf_gym.lookahead.prediction import HumanPredictor
from cbf_gym.scenarios import HumanPath, HumanSpec
from cbf_gym.shield.tracking import HumanTracker

DT = WorldConfig().dt
K = 18
_OFFSETS = np.column_stack([0.2 * np.cos(np.arange(K)), 0.15 * np.sin(np.arange(K)), np.linspace(-0.9, 0.7, K)])
PATHS = {  # identity -> path: 7 shuttles, 8 walks round a square, 9 crosses
    7: HumanPath(HumanSpec(waypoints=((0.0, 0.0), (4.0, 0.0)), speed=1.2, loop="pingpong")),
    8: HumanPath(HumanSpec(waypoints=((0.0, 2.0), (3.0, 2.0), (3.0, 5.0), (0.0, 5.0)), speed=1.0, loop="cycle")),
    9: HumanPath(HumanSpec(waypoints=((-3.0, -3.0), (3.0, 3.0)), speed=1.5, loop="pingpong")),
}


def _observe(ids: list[int], t: float) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (H, K, 3) and their velocities of the humans ``ids`` at time ``t``."""
    kp, vel = [], []
    for i in ids:
        xy = PATHS[i].state(t)[0]
        v = (PATHS[i].state(t + 1e-4)[0] - PATHS[i].state(t - 1e-4)[0]) / 2e-4
        kp.append(np.r_[xy, 0.95] + _OFFSETS)
        vel.append(np.broadcast_to(np.r_[v, 0.0], (K, 3)))
    return np.array(kp).reshape(len(ids), K, 3), np.array(vel).reshape(len(ids), K, 3)


def _crowd(step: int) -> list[int]:
    """Who is there at ``step``: 7 throughout; 8 from step 30 on; 9 until step 60, then gone."""
    return [i for i, present in ((9, step < 60), (7, True), (8, step >= 30)) if present]


def test_a_human_is_predicted_the_same_whoever_else_comes_and_goes():
    crowd = HumanPredictor(DT, LookaheadConfig())
    alone = {i: HumanPredictor(DT, LookaheadConfig()) for i in PATHS}
    for step in range(150):
        t = step * DT
        ids = _crowd(step)
        got = crowd.update(t, *_observe(ids, t), ids=np.array(ids))
        for row, i in enumerate(ids):
            want = alone[i].update(t, *_observe([i], t), ids=np.array([i]))  # its stream starts when it entered
            np.testing.assert_array_equal(got.centre[row], want.centre[0])
            np.testing.assert_array_equal(got.velocity[row], want.velocity[0])
            np.testing.assert_array_equal(got.turn_rate[row], want.turn_rate[0])
            np.testing.assert_array_equal(got.future[0][:, row], want.future[0][:, 0])
    assert got.size == 2 and list(ids) == [7, 8]


def test_an_entering_human_starts_from_its_measured_velocity():
    predictor = HumanPredictor(DT, LookaheadConfig(velocity_tau=0.5, route_memory=False))
    for step in range(10):
        predictor.update(step * DT, *_observe([7], step * DT), ids=np.array([7]))
    t = 10 * DT
    kp, vel = _observe([7, 9], t)
    out = predictor.update(t, kp, vel, ids=np.array([7, 9]))
    np.testing.assert_array_equal(out.velocity[1], vel[1, 0, :2])  # new: the measurement itself, no filter lag


def test_the_tracker_holds_a_lost_human_through_a_change_of_crowd_and_drops_one_who_left():
    tracker = HumanTracker(lost_track_speed=2.0, lost_track_reach=1.0)
    kp, vel = _observe([9, 7], 0.0)
    tracker.update(0.0, kp, vel, ids=np.array([9, 7]))
    # 9 leaves, 8 enters, and 7's keypoints are lost at the same step (NaN)
    kp1, vel1 = _observe([7, 8], DT)
    kp1[0] = np.nan
    tracks = tracker.update(DT, kp1, vel1, ids=np.array([7, 8]))
    np.testing.assert_array_equal(tracks.keypoints[0], kp[1])  # 7 held where it was last seen (row 1 before)
    np.testing.assert_allclose(tracks.age[0], DT) and np.testing.assert_array_equal(tracks.velocity[0], 0.0)
    assert tracks.known.all() and (tracks.age[1] == 0).all()  # 8 entered observed: newly observed, not unknown
    # 8 lost at its first step would be unknown (nothing of it was ever seen): the shields stop for it
    fresh = HumanTracker()
    fresh.update(0.0, *_observe([7], 0.0), ids=np.array([7]))
    kp2, vel2 = _observe([7, 8], DT)
    kp2[1] = np.nan
    assert list(fresh.update(DT, kp2, vel2, ids=np.array([7, 8])).known) == [True, False]


def test_identities_must_be_distinct_and_match_the_humans():
    kp, vel = _observe([7, 8], 0.0)
    with pytest.raises(ValueError, match="ids"):
        HumanTracker().update(0.0, kp, vel, ids=np.array([7, 7]))
    with pytest.raises(ValueError, match="ids"):
        HumanPredictor(DT).update(0.0, kp, vel, ids=np.array([7]))
