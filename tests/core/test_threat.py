"""Tests of :mod:`cbf_gym.core.threat` (paper eqs. 24-31, 35).

Expected numbers are derived by hand in the comments (D_min = 0.5 m,
dt = 0.1 s unless stated), or computed by an independent trigonometric
implementation and brute-force loops.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.threat import (TOUCH_DISTANCE, PairSelection, ThreatIndex, lambda_d, reduce_to_objects,
                            select_pairs, threat_index)

D_MIN, DT = 0.5, 0.1
ZERO = [0.0, 0.0, 0.0]


def k_of(p, q, v_robot, v_human, d_min=D_MIN, dt=DT, **kw) -> ThreatIndex:
    res = threat_index(p, q, v_robot, v_human, d_min, dt, **kw)
    return ThreatIndex(*(float(x) for x in res))


# -- hand-derived single pairs --------------------------------------------------------------


def test_head_on():
    # w = Q - P = (2,0,0), v = (1,0,0) - (-1,0,0) = (2,0,0): d = 2, |v| = 2, cos = 1, sin = 0.
    # k_I = |v| dt / (d cos) = 2 * 0.1 / 2 = 0.1; k_A = (0.5 - 0) / 0.5 = 1; k = k_I (k_A + 1) = 0.2.
    r = k_of(ZERO, [2, 0, 0], [1, 0, 0], [-1, 0, 0])
    assert r.k_i == pytest.approx(0.1)
    assert r.k_a == pytest.approx(1.0)
    assert r.k == pytest.approx(0.2)
    assert r.k == pytest.approx(2 * r.k_i)


def test_human_approaching_a_robot_at_rest():
    # v = 0 - (-0.5,0,0) = (0.5,0,0) toward Q - P = (1,0,0): k_I = 0.5 * 0.1 / 1 = 0.05, k = 0.1.
    r = k_of(ZERO, [1, 0, 0], ZERO, [-0.5, 0, 0])
    assert (r.k_i, r.k_a, r.k) == pytest.approx((0.05, 1.0, 0.1))


def test_receding():
    # v = (-1,0,0) against w = (2,0,0): cos = -1 <= 0 -> k = k_I = 0.
    # k_A uses the miss distance d = 2 (closest now): (0.5 - 2) / 0.5 = -3.
    r = k_of(ZERO, [2, 0, 0], [-1, 0, 0], ZERO)
    assert (r.k, r.k_i) == (0.0, 0.0)
    assert r.k_a == pytest.approx(-3.0)


def test_pass_with_miss_distance_above_d_min():
    # w = (3,1,0), v = (1,0,0): d cos = v.w/|v| = 3, miss d sin = 1 > 0.5.
    # k_A = (0.5 - 1)/0.5 = -1 < 0 -> k = 0; k_I = 1 * 0.1 / 3 = 1/30 is still reported.
    r = k_of(ZERO, [3, 1, 0], [1, 0, 0], ZERO)
    assert r.k == 0.0
    assert r.k_a == pytest.approx(-1.0)
    assert r.k_i == pytest.approx(1 / 30)


def test_pass_with_miss_distance_below_d_min():
    # w = (0.3,0.4,0), d = 0.5, v = (2,0,0): d cos = 0.3, miss = 0.4.
    # k_I = 2 * 0.1 / 0.3 = 2/3; k_A = (0.5 - 0.4)/0.5 = 0.2; k = 2/3 * 1.2 = 0.8.
    r = k_of(ZERO, [0.3, 0.4, 0], [2, 0, 0], ZERO)
    assert r.k_i == pytest.approx(2 / 3)
    assert r.k_a == pytest.approx(0.2)
    assert r.k == pytest.approx(0.8)


def test_miss_distance_equal_to_d_min_gives_k_i():
    # w = (4,0.5,0), v = (1,0,0): miss = 0.5 = D_min -> k_A = 0 -> k = k_I = 0.1/4 = 0.025.
    r = k_of(ZERO, [4, 0.5, 0], [1, 0, 0], ZERO)
    assert r.k_a == pytest.approx(0.0, abs=1e-15)
    assert r.k == pytest.approx(0.025)


def test_same_pass_in_a_rotated_and_shifted_frame():
    # The 0.8 case of test_pass_with_miss_distance_below_d_min, rotated and translated.
    rng = np.random.default_rng(5)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    shift = rng.normal(size=3)
    p, q = shift, rot @ [0.3, 0.4, 0] + shift
    common = rng.normal(size=3)  # a common velocity does not change the relative one
    r = k_of(p, q, rot @ [2, 0, 0] + common, common)
    assert r.k == pytest.approx(0.8)


def test_tangential_motion_is_no_threat():
    # w = (0,0.3,0) inside D_min, v = (1,0,0): cos = 0 -> receding by convention, k = 0.
    r = k_of(ZERO, [0, 0.3, 0], [1, 0, 0], ZERO)
    assert r.k == 0.0


@pytest.mark.parametrize("v", [[0.0, 0.0, 0.0], [0.7, -0.2, 0.1]])
def test_both_at_rest_or_moving_together(v):
    # v_robot = v_human -> v = 0 -> k = 0; k_A = (0.5 - 0.3)/0.5 = 0.4 from the miss distance d.
    r = k_of(ZERO, [0, 0.3, 0], v, v)
    assert (r.k, r.k_i) == (0.0, 0.0)
    assert r.k_a == pytest.approx(0.4)


def test_touching():
    # d = 0: moving -> maximal threat k = k_I = k_max, k_A = 1; at rest -> 0. Never NaN.
    moving = k_of([1, 1, 1], [1, 1, 1], [0.3, 0, 0], ZERO)
    assert (moving.k, moving.k_i, moving.k_a) == (1e6, 1e6, 1.0)
    rest = k_of([1, 1, 1], [1, 1, 1], ZERO, ZERO)
    assert (rest.k, rest.k_i, rest.k_a) == (0.0, 0.0, 1.0)
    below = k_of(ZERO, [TOUCH_DISTANCE / 2, 0, 0], [-1, 0, 0], ZERO, k_max=50.0)  # even "receding"
    assert below.k == 50.0


def test_cap():
    # Head-on at d = 1e-9, |v| = 1: k_I = 0.1 / 1e-9 = 1e8, k = 2e8 -> capped at k_max.
    assert k_of(ZERO, [1e-9, 0, 0], [1, 0, 0], ZERO).k == 1e6
    assert k_of(ZERO, [1e-9, 0, 0], [1, 0, 0], ZERO, k_max=1e9).k == pytest.approx(2e8)


def test_d_min_zero():
    # D_min = 0: only a head-on course counts; k = 2 k_I = 2 * 1 * 0.1 / 2 = 0.1.
    assert k_of(ZERO, [2, 0, 0], [1, 0, 0], ZERO, d_min=0.0).k == pytest.approx(0.1)
    assert k_of(ZERO, [2, 0.1, 0], [1, 0, 0], ZERO, d_min=0.0).k == 0.0


# -- independent implementation and batching ------------------------------------------------


def trig_threat(p, q, vr, vh, d_min, dt, k_max):
    """The paper's formulas with explicit angles (eqs. 25-27), one pair, plain Python."""
    w = [qi - pi for pi, qi in zip(p, q)]
    v = [a - b for a, b in zip(vr, vh)]
    d = math.sqrt(sum(x * x for x in w))
    speed = math.sqrt(sum(x * x for x in v))
    cos = sum(a * b for a, b in zip(v, w)) / (speed * d)
    if cos <= 0:
        return 0.0
    theta = math.acos(min(1.0, cos))
    k_i = speed * dt / (d * math.cos(theta))
    k_a = (d_min - d * math.sin(theta)) / d_min
    return 0.0 if k_a < 0 else min(k_max, k_i * (k_a + 1))


def test_agrees_with_trigonometric_formula_batched():
    rng = np.random.default_rng(11)
    shape = (6, 40)
    p = rng.uniform(-1, 1, shape + (3,))
    q = p + rng.uniform(-0.8, 0.8, shape + (3,))
    vr = rng.uniform(-1, 1, (6, 1, 3))  # one velocity per robot object, broadcast over segments
    vh = rng.uniform(-1, 1, (1, 40, 3))
    res = threat_index(p, q, vr, vh, D_MIN, DT)
    assert res.k.shape == res.k_i.shape == res.k_a.shape == shape
    expected = np.array([[trig_threat(p[i, n], q[i, n], vr[i, 0], vh[0, n], D_MIN, DT, 1e6)
                          for n in range(40)] for i in range(6)])
    np.testing.assert_allclose(res.k, expected, rtol=1e-9, atol=1e-12)
    assert (expected > 0).sum() > 20 and (expected == 0).sum() > 20  # both regimes covered


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=12, max_size=12), st.floats(0.0, 2.0), st.floats(0.01, 1.0))
def test_property_range_and_receding(xs, d_min, dt):
    p, q, vr, vh = (np.array(xs[3 * i:3 * i + 3]) for i in range(4))
    r = threat_index(p, q, vr, vh, d_min, dt)
    assert 0.0 <= float(r.k) <= 1e6 and not np.isnan(float(r.k_a))
    v, w = vr - vh, q - p
    if v @ w <= 0 and np.linalg.norm(w) > TOUCH_DISTANCE:
        assert float(r.k) == 0.0


# -- validation -----------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, name", [
    ({"d_min": -0.1}, "d_min"), ({"d_min": np.nan}, "d_min"), ({"dt": 0.0}, "dt"),
    ({"dt": np.inf}, "dt"), ({"dt": np.nan}, "dt"), ({"k_max": 0.0}, "k_max"), ({"dt": "x"}, "dt"),
])
def test_bad_scalars(kwargs, name):
    args = dict(p=ZERO, q=[1, 0, 0], v_robot=ZERO, v_human=ZERO, d_min=D_MIN, dt=DT) | kwargs
    with pytest.raises(ValueError, match=f"argument '{name}'"):
        threat_index(**args)


@pytest.mark.parametrize("name", ["p", "q", "v_robot", "v_human"])
@pytest.mark.parametrize("bad, what", [([0, np.nan, 0], "NaN"), ([0, 0, -np.inf], "inf"), ([1, 2], "shape")])
def test_bad_arrays_name_the_argument(name, bad, what):
    args = dict(p=ZERO, q=[1, 0, 0], v_robot=ZERO, v_human=ZERO) | {name: bad}
    with pytest.raises(ValueError, match=f"threat_index: argument '{name}'.*{what}"):
        threat_index(**args, d_min=D_MIN, dt=DT)


def test_non_broadcastable_arrays():
    with pytest.raises(ValueError, match="argument 'v_human'"):
        threat_index(np.zeros((4, 3)), np.ones((4, 3)), np.zeros((4, 3)), np.zeros((5, 3)), D_MIN, DT)


# -- lambda_D (eq. 35) ----------------------------------------------------------------------


def test_lambda_d():
    # 1/(0+1) = 1, 1/(1+1) = 0.5, 1/(3+1) = 0.25, 1/(inf+1) = 0.
    np.testing.assert_allclose(lambda_d([0.0, 1.0, 3.0, np.inf]), [1.0, 0.5, 0.25, 0.0])
    assert float(lambda_d(0.25)) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="k_bar"):
        lambda_d([-0.5])
    with pytest.raises(ValueError, match="k_bar"):
        lambda_d([np.nan])


# -- select_pairs (eqs. 24, 28-31) ------------------------------------------------------------


def test_select_pairs_paper_fig3():
    """Fig. 3: the closest human segment h_m recedes, a farther one h_n approaches and is threatened.

    Object 0: robot link r_0 from (0,0,0) to (1,0,0), at rest. Human segments are vertical
    (z in [-0.5, 0.5]) at x = 0.5 and all move with V_h = (0, 1, 0):
      h_m at y = +0.4: d = 0.4, Q - P = (0,0.4,0), v = (0,-1,0): v.(Q-P) < 0, receding, k = 0.
      h_n at y = -0.8: d = 0.8, head-on: k_I = 1 * 0.1 / 0.8 = 0.125, k_A = 1, k = 0.25.
      h_o at y = -3.0: d = 3,   head-on: k = 2 * 0.1 / 3 = 0.0667.
    Object 1: link from (0,0,2) to (1,0,2). Every pair has P = (0.5,0,2), Q at z = 0.5: h_m recedes;
      h_n and h_o approach with miss distance 1.5 > 0.5, so k = 0 everywhere and the
      threatened pair is the closest one, h_m at d = sqrt(0.4^2 + 1.5^2) = sqrt(2.41).
    """
    a = np.array([[0, 0, 0], [0, 0, 2]], float)[:, None]
    b = np.array([[1, 0, 0], [1, 0, 2]], float)[:, None]
    ys = np.array([0.4, -0.8, -3.0])
    c = np.stack([np.full(3, 0.5), ys, np.full(3, -0.5)], axis=1)[None]
    d = np.stack([np.full(3, 0.5), ys, np.full(3, 0.5)], axis=1)[None]
    seg = segment_distance(a, b, c, d)
    k = threat_index(seg.p, seg.q, np.zeros(3), np.array([0.0, 1.0, 0.0]), D_MIN, DT).k
    np.testing.assert_allclose(seg.distance[0], [0.4, 0.8, 3.0])
    np.testing.assert_allclose(k[0], [0.0, 0.25, 0.2 / 3])
    np.testing.assert_allclose(k[1], 0.0)
    sel = select_pairs(seg.distance, k)
    assert isinstance(sel, PairSelection)
    np.testing.assert_array_equal(sel.closest, [0, 0])  # h_m for both objects
    np.testing.assert_array_equal(sel.threatened, [1, 0])  # h_n for object 0, = closest for object 1
    np.testing.assert_allclose(sel.d_min, [0.4, math.sqrt(2.41)])
    np.testing.assert_allclose(sel.d_threat, [0.8, math.sqrt(2.41)])
    np.testing.assert_allclose(sel.k_bar, [0.25, 0.0])
    np.testing.assert_allclose(sel.lambda_d, [1 / 1.25, 1.0])  # eq. 35
    np.testing.assert_array_equal(sel.has_pair, [True, True])


def test_select_pairs_ties():
    # Row 0: k ties at 0.5 (n = 0, 1) -> the nearer, n = 1; closest is n = 2.
    # Row 1: distance ties at 0.3 (n = 0, 1) -> closest is the larger k, n = 1 (eqs. 30-31).
    # Row 2: full tie -> smallest index for both.
    distance = [[1.0, 0.7, 0.1], [0.3, 0.3, 1.0], [0.3, 0.3, 0.3]]
    k = [[0.5, 0.5, 0.2], [0.1, 0.4, 0.0], [0.2, 0.2, 0.2]]
    sel = select_pairs(distance, k)
    np.testing.assert_array_equal(sel.threatened, [1, 1, 0])
    np.testing.assert_array_equal(sel.closest, [2, 1, 0])
    np.testing.assert_allclose(sel.k_bar, [0.5, 0.4, 0.2])
    np.testing.assert_allclose(sel.d_threat, [0.7, 0.3, 0.3])


def test_select_pairs_all_zero_threatened_is_closest():
    distance = [[0.9, 0.2, 0.2, 0.5]]
    sel = select_pairs(distance, np.zeros((1, 4)))
    assert sel.closest[0] == sel.threatened[0] == 1
    assert sel.lambda_d[0] == 1.0


def test_select_pairs_valid_mask():
    # Row 0: the closest (n = 0) and the most threatening (n = 2) pairs are masked out; they even hold NaN.
    # Row 1: nothing valid.
    distance = np.array([[np.nan, 0.5, 0.6, 0.9], [0.1, 0.2, 0.3, 0.4]])
    k = np.array([[0.0, 0.1, np.nan, 0.3], [1.0, 1.0, 1.0, 1.0]])
    valid = np.array([[False, True, False, True], [False] * 4])
    sel = select_pairs(distance, k, valid)
    np.testing.assert_array_equal(sel.closest, [1, -1])
    np.testing.assert_array_equal(sel.threatened, [3, -1])
    np.testing.assert_array_equal(sel.d_min, [0.5, np.inf])
    np.testing.assert_array_equal(sel.k_bar, [0.3, 0.0])
    np.testing.assert_array_equal(sel.lambda_d, [1 / 1.3, 1.0])
    np.testing.assert_array_equal(sel.has_pair, [True, False])


def test_select_pairs_against_brute_force():
    rng = np.random.default_rng(21)
    distance = rng.integers(0, 4, (50, 12)).astype(float)  # small integers: many ties
    distance[rng.random((50, 12)) < 0.05] = np.inf
    k = rng.integers(0, 3, (50, 12)) * 0.5
    valid = rng.random((50, 12)) < 0.7
    sel = select_pairs(distance, k, valid)
    for i in range(50):
        ns = [n for n in range(12) if valid[i, n]]
        if not ns:
            assert sel.closest[i] == sel.threatened[i] == -1
            continue
        closest = min(ns, key=lambda n: (distance[i, n], -k[i, n], n))
        threatened = min(ns, key=lambda n: (-k[i, n], distance[i, n], n))
        assert sel.closest[i] == closest and sel.threatened[i] == threatened
        assert sel.d_min[i] == distance[i, closest] and sel.k_bar[i] == k[i, threatened]


def test_select_pairs_no_obstacles():
    sel = select_pairs(np.zeros((4, 0)), np.zeros((4, 0)))
    np.testing.assert_array_equal(sel.closest, [-1] * 4)
    np.testing.assert_array_equal(sel.lambda_d, [1.0] * 4)


@pytest.mark.parametrize("args, name", [
    (([[0.1, 0.2]], [[0.0]]), "'k'"),
    (([0.1, 0.2], [0.0, 0.0]), "'distance'"),
    (([[np.nan, 0.2]], [[0.0, 0.0]]), "'distance'"),
    (([[0.1, 0.2]], [[-1.0, 0.0]]), "'k'"),
    (([[0.1, 0.2]], [[0.0, 0.0]], [[1, 0]]), "'valid'"),
])
def test_select_pairs_validation(args, name):
    with pytest.raises(ValueError, match=name):
        select_pairs(*args)


# -- reduce_to_objects ----------------------------------------------------------------------


def _reduce_loop(distance, segment_object, n_objects):
    out = np.full((n_objects, distance.shape[1]), -1)
    for o in range(n_objects):
        members = [j for j in range(distance.shape[0]) if segment_object[j] == o]
        for n in range(distance.shape[1]):
            if members:
                out[o, n] = min(members, key=lambda j: (distance[j, n], j))
    return out


@pytest.mark.parametrize("seed", range(5))
def test_reduce_to_objects_against_loop(seed):
    rng = np.random.default_rng(seed)
    paper = np.array([0, 0, 0, 0, 1, 2, 3])
    distance = rng.uniform(0, 3, (7, 45))
    np.testing.assert_array_equal(reduce_to_objects(distance, paper, 4), _reduce_loop(distance, paper, 4))
    # Unsorted mapping, an object without segments, ties and inf distances.
    mapping = rng.permutation([0, 0, 1, 1, 1, 3, 3])
    distance = rng.integers(0, 3, (7, 45)).astype(float)
    distance[rng.random((7, 45)) < 0.1] = np.inf
    got = reduce_to_objects(distance, mapping, 5)
    np.testing.assert_array_equal(got, _reduce_loop(distance, mapping, 5))
    assert np.all(got[[2, 4]] == -1)


def test_reduce_to_objects_gathers_the_object_minimum():
    rng = np.random.default_rng(8)
    distance = rng.uniform(0, 3, (7, 45))
    paper = np.array([0, 0, 0, 0, 1, 2, 3])
    best = reduce_to_objects(distance, paper, 4)
    gathered = distance[best, np.arange(45)]
    np.testing.assert_array_equal(gathered[0], distance[:4].min(axis=0))
    np.testing.assert_array_equal(gathered[1:], distance[4:])


@pytest.mark.parametrize("args", [
    (np.zeros((7, 3)), np.array([0, 0, 0, 0, 1, 2, 4]), 4),
    (np.zeros((7, 3)), np.array([0, 0, 0, 0, 1, 2]), 4),
    (np.zeros((7, 3)), np.array([0.0] * 7), 4),
    (np.full((7, 3), np.nan), np.zeros(7, int), 4),
    (np.zeros((7, 3)), np.zeros(7, int), 0),
])
def test_reduce_to_objects_validation(args):
    with pytest.raises(ValueError, match="reduce_to_objects"):
        reduce_to_objects(*args)


def test_select_pairs_without_a_mask_equals_the_all_valid_mask():
    # The unmasked per-step path against the masked one, with ties in d and in k and infinite distances.
    rng = np.random.default_rng(3)
    for _ in range(200):
        d = rng.choice([0.4, 0.7, 1.0, np.inf], size=(4, 9)) + rng.choice([0.0, 0.1], size=(4, 9))
        k = rng.choice([0.0, 0.0, 0.5, 2.0], size=(4, 9))
        fast, masked = select_pairs(d, k), select_pairs(d, k, valid=np.ones(d.shape, dtype=bool))
        for a, b in zip(fast, masked):
            np.testing.assert_array_equal(a, b)


def test_object_segments_pick_the_segment_of_reduce_to_objects():
    from cbf_gym.core.kinematics import OBJECT_SEGMENTS, SEGMENT_OBJECT

    rng = np.random.default_rng(4)
    for _ in range(100):
        d = rng.choice([0.3, 0.5, 0.8], size=(7, 11))  # many ties
        best = OBJECT_SEGMENTS[np.arange(4)[:, None], d[OBJECT_SEGMENTS].argmin(axis=1)]
        np.testing.assert_array_equal(best, reduce_to_objects(d, SEGMENT_OBJECT, 4))
