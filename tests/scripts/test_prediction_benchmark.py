"""The prediction benchmark (experiments/prediction_benchmark.py) on hand-built track files, in tmp_path."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cbf_gym.scenarios.tracks import read_tracks
from experiments import prediction_benchmark as pb


def write(tmp_path, tracks: dict[int, tuple[int, np.ndarray]], name: str = "scene.txt"):
    """A four-column file: ``{id: (first frame, positions (N, 2))}``, frames 10 apart."""
    rows = [f"{first + 10 * k}\t{pid}\t{x}\t{y}" for pid, (first, xy) in tracks.items() for k, (x, y) in enumerate(xy)]
    path = tmp_path / name
    path.write_text("\n".join(rows) + "\n")
    return path


def straight(n: int, start=(0.0, 0.0), velocity=(1.0, 0.5)) -> np.ndarray:
    return np.asarray(start) + 0.4 * np.arange(n)[:, None] * np.asarray(velocity)


def test_windows_one_per_start_where_the_pedestrian_stays_twenty_samples(tmp_path):
    # 19 samples: none; 20: one; 25: six; 40 starting late: 21. By hand: 0 + 1 + 6 + 21 = 28.
    path = write(tmp_path, {1: (0, straight(19)), 2: (0, straight(20)), 3: (50, straight(25)), 4: (300, straight(40))})
    win = pb.windows(read_tracks(path))
    assert win.size == 28
    assert np.bincount(win.ids).tolist() == [0, 0, 1, 6, 21]
    np.testing.assert_allclose(win.starts[win.ids == 3], 0.4 * (5 + np.arange(6)))
    assert win.past.shape == (28, 8, 2) and win.future.shape == (28, 12, 2)
    np.testing.assert_allclose(win.ahead, 0.4 * np.arange(1, 13))
    third = read_tracks(path).pedestrian(3).positions
    np.testing.assert_array_equal(win.positions[win.ids == 3][2], third[2:22])  # the window starting at its 3rd


def test_cv_on_a_straight_walk_has_zero_error(tmp_path):
    rec = read_tracks(write(tmp_path, {1: (0, straight(30, velocity=(1.1, -0.4)))}))
    row = pb.benchmark(rec, models=("cv",))["cv"]
    assert row["windows"] == 11
    assert row["ade"] == pytest.approx(0.0, abs=1e-12) and row["fde"] == pytest.approx(0.0, abs=1e-12)
    assert row["coverage_2s"] is None and row["radius_2s"] is None


def test_cv_on_a_right_angle_turn_has_the_error_computed_by_hand(tmp_path):
    # 8 samples along +x at 1 m/s, then a 90 degree turn onto +y at the last observed sample. cv goes on along +x:
    # after j steps it is 0.4 j m ahead in x where the walker is 0.4 j m up in y, an error of 0.4 sqrt(2) j.
    xy = np.array([[0.4 * k, 0.0] for k in range(8)] + [[2.8, 0.4 * j] for j in range(1, 13)])
    row = pb.benchmark(read_tracks(write(tmp_path, {1: (0, xy)})), models=("cv",))["cv"]
    assert row["windows"] == 1
    assert row["ade"] == pytest.approx(0.4 * math.sqrt(2) * 6.5)  # mean of j = 1..12 is 6.5
    assert row["fde"] == pytest.approx(0.4 * math.sqrt(2) * 12)


def test_score_coverage_counts_the_steps_up_to_two_seconds():
    ahead = 0.4 * np.arange(1, 13)
    truth = np.zeros((2, 12, 2))
    predicted = np.zeros((2, 12, 2))
    predicted[0, :, 0] = 0.2  # window 0: 0.2 m off at every step
    radii = np.tile(0.1 + 0.1 * ahead, (2, 1))  # 0.14, 0.18, 0.22, 0.26, 0.30 m up to 2 s
    row = pb.score(predicted, truth, ahead, radii, lookahead=2.0)
    assert row["coverage_2s"] == pytest.approx((3 + 5) / 10)  # window 0 covered from 1.2 s on, window 1 always
    assert row["radius_2s"] == pytest.approx(0.3)
    assert row["ade"] == pytest.approx(0.1) and row["fde"] == pytest.approx(0.1)


def test_shield_on_a_straight_walk_has_zero_error_and_covers_it(tmp_path):
    """The filter starts at the measured velocity and a straight walk never turns: the model is exact."""
    rec = read_tracks(write(tmp_path, {1: (0, straight(22, velocity=(0.9, 0.6))), 2: (0, straight(20, (5, 5), (0, 0)))}))
    rows = pb.benchmark(rec, models=("shield", "shield_no_turn"))
    for row in rows.values():
        assert row["windows"] == 4
        assert row["ade"] == pytest.approx(0.0, abs=1e-9) and row["fde"] == pytest.approx(0.0, abs=1e-9)
        assert row["coverage_2s"] == 1.0
        assert row["radius_2s"] == pytest.approx(0.1 + 0.1 * 2.0)  # limb swing + growth x 2 s, the pelvis alone
    body = pb.benchmark(rec, models=("shield",), body_spread=0.37)["shield"]
    assert body["radius_2s"] == pytest.approx(0.37 + 0.1 + 0.1 * 2.0)


def test_main_writes_the_json_and_the_table(tmp_path):
    a = write(tmp_path, {1: (0, straight(21))}, "a.txt")
    b = write(tmp_path, {5: (0, straight(19)), 6: (10, straight(20))}, "b.txt")
    pb.main(["--tracks", str(a), str(b), "--out", str(tmp_path / "out"), "--models", "cv"])
    data = json.loads((tmp_path / "out" / "prediction.json").read_text())
    assert set(data) == {"a.txt", "b.txt"}
    assert data["a.txt"]["cv"]["windows"] == 2 and data["b.txt"]["cv"]["windows"] == 1
    assert set(data["a.txt"]["cv"]) == {"ade", "fde", "windows", "coverage_2s", "radius_2s"}
    table = (tmp_path / "out" / "prediction.md").read_text()
    assert "| a.txt | `cv` | 2 |" in table


def test_a_file_without_windows_scores_none(tmp_path):
    rec = read_tracks(write(tmp_path, {1: (0, straight(19))}))
    rows = pb.benchmark(rec, models=("cv", "shield"))
    assert rows["shield"] == {"ade": None, "fde": None, "windows": 0, "coverage_2s": None, "radius_2s": None}
    assert rows["cv"]["windows"] == 0 and rows["cv"]["ade"] is None
