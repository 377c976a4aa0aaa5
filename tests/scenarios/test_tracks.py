"""The track-file reader and the pedestrians' paths (cbf_gym/scenarios/tracks.py): files built here, in tmp_path."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from cbf_gym.scenarios.tracks import PedestrianTrack, Recording, pchip_tangents, read_tracks


def write(tmp_path, rows: list[str], name: str = "scene.txt"):
    path = tmp_path / name
    path.write_text("\n".join(rows) + "\n")
    return path


# -- well-formed files --------------------------------------------------------------------------------------
def test_reads_ids_times_and_samples_in_any_row_order(tmp_path):
    path = write(tmp_path, ["# a comment", "20.0\t1.0\t2.0\t0.5", "", "0\t1\t1.0\t0.5", "10 1 1.5 0.5",
                            "10 7 -3 4", "20 7 -3 4.4", "30 7 -3 4.8"])
    rec = read_tracks(path)
    assert rec.name == "scene.txt" and rec.first_frame == 0
    assert rec.ids.tolist() == [1, 7]
    one, seven = rec.pedestrian(1), rec.pedestrian(7)
    assert one.frames.tolist() == [0, 10, 20] and seven.frames.tolist() == [10, 20, 30]
    np.testing.assert_allclose(one.times, [0.0, 0.4, 0.8])
    np.testing.assert_allclose(seven.times, [0.4, 0.8, 1.2])
    np.testing.assert_allclose(one.positions, [[1.0, 0.5], [1.5, 0.5], [2.0, 0.5]])
    assert (one.start, one.end) == (0.0, pytest.approx(0.8))
    assert rec.duration == pytest.approx(1.2)
    assert rec.time(30) == pytest.approx(1.2)
    with pytest.raises(KeyError, match="no pedestrian with id 3"):
        rec.pedestrian(3)


def test_frame_step_and_duration_are_parameters(tmp_path):
    path = write(tmp_path, ["786 2 0 0", "792 2 0.3 0", "798 2 0.6 0"])  # ETH's step of 6 frames
    rec = read_tracks(path, frame_step=6, frame_duration=0.4)
    assert rec.first_frame == 786
    np.testing.assert_allclose(rec.pedestrian(2).times, [0.0, 0.4, 0.8])
    with pytest.raises(ValueError, match="gap"):  # on a grid of 3 frames, a step of 6 skips one
        read_tracks(path, frame_step=3, frame_duration=0.1)


def test_samples_are_read_only(tmp_path):
    rec = read_tracks(write(tmp_path, ["0 1 0 0", "10 1 1 0"]))
    with pytest.raises(ValueError):
        rec.pedestrian(1).positions[0, 0] = 5.0


# -- malformed files: each error names the file and the line ------------------------------------------------
GOOD = ["0 1 0.0 0.0", "10 1 0.4 0.0", "0 2 5.0 5.0"]


@pytest.mark.parametrize("bad, line, what", [
    ("10 2 5.0", 4, "expected 4 columns"),
    ("10 2 5.0 5.0 1.0", 4, "expected 4 columns"),
    ("10 2 five 5.0", 4, "x 'five' is not a number"),
    ("10 2 5.0 nan", 4, "not a finite number"),
    ("10.5 2 5.0 5.0", 4, "frame must be an integer"),
    ("10 2.5 5.0 5.0", 4, "id must be an integer"),
    ("10 1 0.8 0.0", 4, r"duplicate \(frame, id\) = \(10, 1\), first on line 2"),
    ("15 2 5.0 5.0", 4, "off the step grid"),
    ("30 2 5.0 5.4", 4, "pedestrian 2 has a gap: frame 0 then 30"),
])
def test_malformed_line_is_named(tmp_path, bad, line, what):
    path = write(tmp_path, GOOD + [bad])
    with pytest.raises(ValueError, match=re.escape(f"{path}:{line}:") + ".*" + what):
        read_tracks(path)


def test_gap_is_reported_at_the_first_row_after_it_whatever_the_row_order(tmp_path):
    path = write(tmp_path, ["40 3 1.2 0", "0 3 0 0", "10 3 0.4 0", "20 3 0.8 0"])  # frame 30 missing
    with pytest.raises(ValueError, match=re.escape(f"{path}:1:") + ".*frame 20 then 40"):
        read_tracks(path)


def test_file_without_rows_and_bad_parameters(tmp_path):
    with pytest.raises(ValueError, match="no rows"):
        read_tracks(write(tmp_path, ["# nothing", ""]))
    path = write(tmp_path, GOOD, "good.txt")
    with pytest.raises(ValueError, match="frame_step"):
        read_tracks(path, frame_step=0)
    with pytest.raises(ValueError, match="frame_duration"):
        read_tracks(path, frame_duration=-0.4)


# -- the path through the samples ---------------------------------------------------------------------------
def walker(seed: int = 0, n: int = 12) -> PedestrianTrack:
    rng = np.random.default_rng(seed)
    times = 0.4 * np.arange(n) + 2.0
    positions = np.cumsum(rng.normal(0.3, 0.25, (n, 2)), axis=0)
    return PedestrianTrack(5, times, positions)


def test_path_passes_through_every_recorded_position():
    track = walker()
    np.testing.assert_allclose(track.position(track.times), track.positions, atol=1e-12)
    np.testing.assert_allclose(track.velocity(track.times), track.tangents, atol=1e-12)


def test_path_and_velocity_are_scipys_pchip():
    """An independent implementation of the same interpolant: scipy's PchipInterpolator, per coordinate."""
    track = walker(1)
    t = np.linspace(track.start, track.end, 401)
    reference = PchipInterpolator(track.times, track.positions, axis=0)
    np.testing.assert_allclose(track.position(t), reference(t), atol=1e-12)
    np.testing.assert_allclose(track.velocity(t), reference.derivative()(t), atol=1e-10)
    uneven = np.array([0.0, 0.3, 1.0, 1.2, 2.0])
    samples = np.array([[0, 0], [1, 0.2], [1.5, 1.0], [1.4, 1.1], [3.0, 1.0]])
    np.testing.assert_allclose(pchip_tangents(uneven, samples),
                               PchipInterpolator(uneven, samples, axis=0).derivative()(uneven), atol=1e-12)


def test_velocity_is_the_derivative_of_the_position():
    track = walker(2)
    t = np.linspace(track.start + 1e-3, track.end - 1e-3, 200)
    eps = 1e-6
    np.testing.assert_allclose(track.velocity(t), (track.position(t + eps) - track.position(t - eps)) / (2 * eps),
                               atol=1e-5)


def test_a_standing_pedestrian_stands():
    times = 0.4 * np.arange(5)
    still = PedestrianTrack(1, times, np.tile([2.0, -1.0], (5, 1)))
    t = np.linspace(0, 1.6, 50)
    np.testing.assert_array_equal(still.position(t), np.tile([2.0, -1.0], (50, 1)))
    np.testing.assert_array_equal(still.velocity(t), np.zeros((50, 2)))
    # walks 1 m/s along x, stops at x = 1.2 for three steps, walks on: stands exactly while stopped
    stop = PedestrianTrack(2, 0.4 * np.arange(8), [[0, 0], [0.4, 0], [0.8, 0], [1.2, 0], [1.2, 0], [1.2, 0],
                                                   [1.6, 0.1], [2.0, 0.2]])
    t = np.linspace(stop.times[3], stop.times[5], 41)
    np.testing.assert_array_equal(stop.position(t), np.tile([1.2, 0.0], (41, 1)))
    np.testing.assert_array_equal(stop.velocity(t), np.zeros((41, 2)))
    # and never overshoots: between two samples each coordinate stays between theirs
    t = np.linspace(0, 2.8, 1001)
    x = stop.position(t)
    k = np.clip(np.searchsorted(stop.times, t, side="right") - 1, 0, 6)
    low = np.minimum(stop.positions[k], stop.positions[k + 1]) - 1e-12
    high = np.maximum(stop.positions[k], stop.positions[k + 1]) + 1e-12
    assert ((x >= low) & (x <= high)).all()


def test_absent_outside_its_span_and_single_samples():
    track = walker(3)
    outside = np.array([track.start - 0.1, track.end + 0.1])
    assert np.isnan(track.position(outside)).all() and np.isnan(track.velocity(outside)).all()
    assert track.present([track.start, track.end]).all() and not track.present(outside).any()
    assert track.position(track.start).shape == (2,)
    single = PedestrianTrack(9, [1.2], [[3.0, 4.0]])
    np.testing.assert_array_equal(single.position(1.2), [3.0, 4.0])
    np.testing.assert_array_equal(single.velocity(1.2), [0.0, 0.0])
    assert np.isnan(single.position(1.3)).all()


def test_bad_samples_are_refused():
    with pytest.raises(ValueError, match="increase"):
        PedestrianTrack(1, [0.0, 0.0], [[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="positions"):
        PedestrianTrack(1, [0.0, 0.4], [[0, 0]])
    with pytest.raises(ValueError, match="finite"):
        PedestrianTrack(1, [0.0, 0.4], [[0, 0], [np.nan, 1]])


# -- who is there, and where --------------------------------------------------------------------------------
def test_present_and_window():
    a = PedestrianTrack(4, [0.0, 0.4, 0.8], [[0, 0], [0.4, 0], [0.8, 0]])
    b = PedestrianTrack(2, [0.8, 1.2], [[5, 5], [5, 5.4]])
    c = PedestrianTrack(8, [2.0, 2.4], [[9, 9], [9, 9]])
    rec = Recording("hand", (a, b, c))
    assert rec.ids.tolist() == [2, 4, 8]  # ascending by id, whatever the order given
    assert [p.id for p in rec.present(0.8)] == [2, 4]  # both ends included
    assert [p.id for p in rec.present(0.9, 1.9)] == [2]
    assert [p.id for p in rec.present(1.3, 1.9)] == []
    win = rec.window(0.4, 1.2, 0.1)
    assert win.ids.tolist() == [2, 4] and win.times.size == 9
    np.testing.assert_allclose(win.times, 0.4 + 0.1 * np.arange(9))
    assert win.position.shape == (9, 2, 2) and win.velocity.shape == (9, 2, 2)
    np.testing.assert_array_equal(win.present[:, 0], win.times >= 0.8 - 1e-9)  # b appears at 0.8
    np.testing.assert_array_equal(win.present[:, 1], win.times <= 0.8 + 1e-9)  # a leaves after 0.8
    np.testing.assert_allclose(win.position[:5, 1, 0], [0.4, 0.5, 0.6, 0.7, 0.8], atol=1e-12)  # a straight walk
    assert np.isnan(win.position[~win.present]).all()
    with pytest.raises(ValueError):
        Recording("twice", (a, PedestrianTrack(4, [3.0], [[0, 0]])))
