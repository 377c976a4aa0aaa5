"""The far-crowd study's metrics on hand-built walks, and one short run."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("navground")

from experiments.far_crowd import METRICS, main, run, walk_metrics  # noqa: E402


def test_the_metrics_of_a_hand_built_walk():
    # Three humans (radius 0.3): the first two 0.5 m apart, then 0.3 m (0.3 m into each other); the third alone.
    positions = np.array([[[0.0, 0.0], [0.5, 0.0], [5.0, 0.0]],
                          [[0.0, 0.0], [0.3, 0.0], [5.0, 0.1]]])
    velocities = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]],
                           [[0.0, 0.0], [-2.0, 0.0], [0.0, 1.0]]])
    m = walk_metrics(positions, velocities, reached=3, radius=0.3, dt=0.1)
    assert m["overlapping pairs / step"] == 1.0
    assert m["steps deeper than 0.2 m"] == 0.5
    assert m["closest centres (m)"] == pytest.approx(0.3)
    assert m["speed (m/s)"] == pytest.approx((1.0 + 2.0 + 1.0) / 6)
    assert m["targets reached / human"] == 1.0
    # |dv| / dt: step 0 from rest (0, 1, 0), step 1 (0, 3, 1), over 6 human-steps
    assert m["|acceleration| (m/s^2)"] == pytest.approx((1.0 + 3.0 + 1.0) / 6 / 0.1)


def test_a_short_run_walks_and_the_reference_period_is_required():
    m = run("arena", 2, seed=0, steps=30)
    assert set(m) == set(METRICS) and all(math.isfinite(v) for v in m.values())
    assert 0.5 < m["speed (m/s)"] < 2.0  # walking (desired speeds are clipped to [0.5, 2])
    with pytest.raises(SystemExit):
        main(["--periods", "2,5"])
