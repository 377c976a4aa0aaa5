"""Property-based tests (hypothesis) of the geometry, the threat index and the whole safety filter.

They complement the per-module tests (``test_geometry.py``, ``test_threat.py``,
``test_qp.py``): here the claims are invariances and guarantees that must hold
for *any* input, degenerate ones included, not numbers of chosen cases.

- segment distance: invariant under rigid motions, equivariant under scaling,
  1-Lipschitz in every endpoint, batched = one pair at a time, the closed form
  of a point against a segment;
- threat index: ``k >= 0``, ``k = 0`` when receding, ``k_A <= 1``,
  ``k_I d cos(theta) = |v| dt`` when approaching, invariance of ``k_A`` (and
  ``k``) under scaling space (with D_min) and time, under rigid motions, under
  a common velocity (Galilean) and under swapping robot and human;
- safety filter (:class:`cbf_gym.shield.filter.SafetyFilter`) on random robot
  states, random obstacle sets (touching, zero-length, lost-track margins) and
  their humans predicted ahead, with the default shield's settings in every
  mode (the default's look-ahead and passive rows included): the action is
  always within the bounds; status ``"ok"`` means every linearised row and
  bound holds (:func:`cbf_gym.core.qp.check_solution`); any other status says by
  how much (``row_slack``), the rows relaxed are exactly the violated ones, and
  the passive rows hold unless the solve failed (the safe stop).
"""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from cbf_gym.config import SHIELD_MODES, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import MobileManipulator
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.obstacles import BODY_HUMAN, BODY_ROBOT, ObstacleSet
from cbf_gym.core.qp import check_solution
from cbf_gym.core.pairs import pair_geometry, with_margin
from cbf_gym.lookahead.prediction import HumanPrediction
from cbf_gym.modes import MODES
from cbf_gym.shield.filter import SafetyFilter
from cbf_gym.shield.rows import StepRows, dcbf_rows
from cbf_gym.shield.selection import select_rows
from cbf_gym.core.threat import TOUCH_DISTANCE, threat_index

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(coord, coord, coord).map(np.array)
unit_float = st.floats(0.0, 1.0)


@st.composite
def segments(draw):
    """A segment pair, degenerate kinds included (points, parallel, collinear, identical, touching)."""
    a, b, c, d = draw(vec), draw(vec), draw(vec), draw(vec)
    kind = draw(st.sampled_from(["generic", "a_point", "both_points", "parallel", "collinear", "identical",
                                 "touching"]))
    if kind in ("a_point", "both_points"):
        b = a.copy()
    if kind == "both_points":
        d = c.copy()
    if kind == "parallel":
        d = c + draw(st.floats(-2.0, 2.0)) * (b - a)
    if kind == "collinear":
        c, d = a + draw(st.floats(-2, 2)) * (b - a), a + draw(st.floats(-2, 2)) * (b - a)
    if kind == "identical":
        c, d = a.copy(), b.copy()
    if kind == "touching":  # c -> d passes through a point of a -> b
        x = a + draw(unit_float) * (b - a)
        c = x - draw(st.floats(0.0, 1.0)) * (d - x)
    return a, b, c, d


def _rotation(angles: tuple[float, float, float]) -> np.ndarray:
    ax, ay, az = angles
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


angles = st.tuples(*(st.floats(-np.pi, np.pi),) * 3)


def _scale(*points: np.ndarray) -> float:
    return 1.0 + max(float(np.linalg.norm(p)) for p in points)


# -- segment distance ---------------------------------------------------------------------------


@SETTINGS
@given(segments(), angles, vec)
def test_distance_is_invariant_under_rigid_motions(seg, rot, shift):
    r = _rotation(rot)
    d0 = float(segment_distance(*seg).distance)
    d1 = float(segment_distance(*(r @ x + shift for x in seg)).distance)
    assert d1 == pytest.approx(d0, abs=1e-9 * _scale(*seg, shift))


@SETTINGS
@given(segments(), st.floats(1e-3, 1e3))
def test_distance_scales_with_the_segments(seg, lam):
    d0 = float(segment_distance(*seg).distance)
    d1 = float(segment_distance(*(lam * x for x in seg)).distance)
    assert d1 == pytest.approx(lam * d0, rel=1e-9, abs=1e-9 * lam * _scale(*seg))


@SETTINGS
@given(segments(), st.integers(0, 3), vec.map(lambda v: 0.1 * v))
def test_distance_is_1_lipschitz_in_each_endpoint(seg, which, delta):
    # The distance of convex sets moves no more than the sets do: |d(x + delta) - d(x)| <= |delta|.
    moved = list(seg)
    moved[which] = moved[which] + delta
    d0 = float(segment_distance(*seg).distance)
    d1 = float(segment_distance(*moved).distance)
    assert abs(d1 - d0) <= float(np.linalg.norm(delta)) + 1e-9 * _scale(*seg)


@SETTINGS
@given(st.lists(segments(), min_size=1, max_size=8))
def test_batched_call_equals_one_pair_at_a_time(pairs):
    a, b, c, d = (np.stack(x) for x in zip(*pairs))
    batch = segment_distance(a, b, c, d)
    for k, seg in enumerate(pairs):
        one = segment_distance(*seg)
        assert float(batch.distance[k]) == pytest.approx(float(one.distance), abs=1e-12 * _scale(*seg))


@SETTINGS
@given(vec, vec, vec)
def test_point_against_segment_is_the_clamped_projection(x, c, d):
    # Distance of a point to a segment: project onto the line, clamp to [0, 1] (independent closed form).
    v = d - c
    t = 0.0 if v @ v < 1e-24 else float(np.clip((x - c) @ v / (v @ v), 0.0, 1.0))
    expected = float(np.linalg.norm(x - (c + t * v)))
    res = segment_distance(x, x, c, d)
    assert float(res.distance) == pytest.approx(expected, abs=1e-9 * _scale(x, c, d))
    assert float(res.s) == 0.0  # a zero-length first segment has parameter 0 (documented)


# -- threat index -------------------------------------------------------------------------------

speed = st.tuples(*(st.floats(-3.0, 3.0),) * 3).map(np.array)
D_MIN, DT, K_MAX = 0.5, 0.1, 1e6


@st.composite
def threat_pairs(draw):
    p, q = draw(vec), draw(vec)
    assume(np.linalg.norm(q - p) > 1e-3)
    return p, q, draw(speed), draw(speed)


def _k(p, q, vr, vh, d_min=D_MIN, dt=DT):
    return threat_index(p, q, vr, vh, d_min, dt, K_MAX)


def _off_tangent(p, q, vr, vh) -> bool:
    # k_I = |v| dt / (d cos theta) jumps from 0 (cos <= 0) to the cap as cos -> 0+ (eq. 25 with the spec's
    # receding rule): a rounding-level change of the frame can flip a tangential motion. Keep clear of it,
    # and of relative speeds near the absolute rest tolerance v_tol (1e-9 m/s), which no rescaling keeps.
    v, w = vr - vh, q - p
    speed = float(np.linalg.norm(v))
    if speed == 0.0:
        return True
    return speed > 1e-4 and abs(float(v @ w)) > 1e-6 * speed * float(np.linalg.norm(w))


@SETTINGS
@given(threat_pairs())
def test_threat_index_range_and_receding(pair):
    p, q, vr, vh = pair
    res = _k(p, q, vr, vh)
    assert 0.0 <= float(res.k) <= K_MAX and 0.0 <= float(res.k_i) <= K_MAX
    assert float(res.k_a) <= 1.0
    v, w = vr - vh, q - p
    if v @ w <= 0:  # receding or sideways (cos(theta) <= 0): no threat
        assert float(res.k) == 0.0 and float(res.k_i) == 0.0
    if float(res.k_a) < 0:  # the straight-line motion misses by more than D_min
        assert float(res.k) == 0.0


@SETTINGS
@given(threat_pairs())
def test_k_i_times_closing_distance_is_the_step_travel(pair):
    # k_I = |v| dt / (d cos theta)  <=>  k_I * d cos(theta) = |v| dt  (eq. 25), theta from its definition.
    p, q, vr, vh = pair
    v, w = vr - vh, q - p
    nv, d = float(np.linalg.norm(v)), float(np.linalg.norm(w))
    assume(nv > 1e-6)
    cos = float(v @ w) / (nv * d)
    assume(cos > 1e-3)
    k_i = float(_k(p, q, vr, vh).k_i)
    assume(k_i < K_MAX)
    assert k_i * d * cos == pytest.approx(nv * DT, rel=1e-9)


@SETTINGS
@given(threat_pairs(), st.floats(0.01, 100.0), st.floats(0.01, 100.0))
def test_threat_index_is_invariant_under_scaling_space_and_time(pair, lam, c):
    # Positions and D_min times lam, velocities times lam * c, dt / c: every angle and ratio is kept.
    p, q, vr, vh = pair
    assume(_off_tangent(p, q, vr, vh))
    base = _k(p, q, vr, vh)
    scaled = threat_index(lam * p, lam * q, lam * c * vr, lam * c * vh, lam * D_MIN, DT / c, K_MAX)
    assert float(scaled.k_a) == pytest.approx(float(base.k_a), rel=1e-7, abs=1e-7)
    if float(base.k) < 1e5:
        assert float(scaled.k) == pytest.approx(float(base.k), rel=1e-6, abs=1e-9)


@SETTINGS
@given(threat_pairs(), angles, vec, speed)
def test_threat_index_is_invariant_under_motion_of_the_frame(pair, rot, shift, common):
    # A rigid motion of space and a common velocity (Galilean) leave the relative motion unchanged.
    p, q, vr, vh = pair
    assume(_off_tangent(p, q, vr, vh))
    r = _rotation(rot)
    base = _k(p, q, vr, vh)
    moved = _k(r @ p + shift, r @ q + shift, r @ vr + common, r @ vh + common)
    for a, b in zip(base, moved):
        if float(a) < 1e5:
            assert float(b) == pytest.approx(float(a), rel=1e-6, abs=1e-6)


@SETTINGS
@given(threat_pairs())
def test_threat_index_is_symmetric_in_robot_and_human(pair):
    p, q, vr, vh = pair
    base, swapped = _k(p, q, vr, vh), _k(q, p, vh, vr)
    for a, b in zip(base, swapped):
        assert float(b) == pytest.approx(float(a), rel=1e-9, abs=1e-12)


@SETTINGS
@given(vec, speed, speed)
def test_touching_pairs_are_the_largest_threat_when_moving(p, vr, vh):
    res = _k(p, p, vr, vh)
    moving = np.linalg.norm(vr - vh) > 1e-9
    assert float(res.k) == (K_MAX if moving else 0.0)
    assert TOUCH_DISTANCE > 0


# -- the whole safety filter --------------------------------------------------------------------

ROBOT = RobotConfig()
LIMITS = ROBOT.action_limits
TOL = 1e-6


@lru_cache(maxsize=1)
def _model() -> MobileManipulator:
    return MobileManipulator(ROBOT)


@st.composite
def robot_states(draw):
    q = np.zeros(10)
    q[:2] = draw(st.tuples(st.floats(-3, 3), st.floats(-3, 3)))
    q[2] = draw(st.floats(-np.pi, np.pi))
    lim = ROBOT.arm_position_limits
    frac = draw(st.lists(st.floats(-1.02, 1.02), min_size=7, max_size=7))  # a joint may sit just past its limit
    q[3:] = np.asarray(frac) * lim
    return _model().forward(q)


@st.composite
def obstacle_sets(draw, state):
    """Random segments around the robot: near or touching its keypoints, zero-length, with margins."""
    m = draw(st.integers(0, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    anchor = state.keypoints[rng.integers(0, state.keypoints.shape[0], m)]
    c = anchor + rng.normal(scale=draw(st.sampled_from([0.05, 0.4, 1.5])), size=(m, 3))
    d = c + rng.normal(scale=0.3, size=(m, 3)) * (rng.random((m, 1)) > 0.2)  # 20 % zero-length
    touch = rng.random(m) < 0.1
    c[touch] = anchor[touch]  # exactly on a robot keypoint: distance 0
    vc = rng.normal(scale=draw(st.sampled_from([0.0, 0.5, 2.0])), size=(m, 3))
    vd = vc + rng.normal(scale=0.5, size=(m, 3))
    n_bodies = max(1, m // 3)
    body = np.sort(rng.integers(0, n_bodies, m))
    kind = np.where(rng.random(m) < 0.8, BODY_HUMAN, BODY_ROBOT)
    kind = kind[np.searchsorted(np.unique(body), body)] if m else kind  # one kind per body
    margin = rate = None
    if draw(st.booleans()):  # lost tracks
        stale = rng.random(m) < 0.5
        margin = np.where(stale, rng.uniform(0.0, 1.5, m), 0.0)
        rate = np.where(stale, 2.0, 0.0)
    return ObstacleSet(c, d, vc, vd, body, kind, margin, rate)


def _prediction(obstacles: ObstacleSet, rng: np.random.Generator) -> HumanPrediction:
    """The human bodies of ``obstacles`` as the look-ahead's cylinders: on each body's centre, at its mean
    velocity (turning at a random rate), the radius its segments' spread."""
    humans = [b for b in np.unique(obstacles.body) if (obstacles.kind[obstacles.body == b] == BODY_HUMAN).all()]
    centre, velocity, radius = np.zeros((len(humans), 2)), np.zeros((len(humans), 2)), np.zeros(len(humans))
    for j, b in enumerate(humans):
        ends = np.concatenate([obstacles.c[obstacles.body == b], obstacles.d[obstacles.body == b]])
        centre[j] = ends[:, :2].mean(axis=0)
        velocity[j] = obstacles.vc[obstacles.body == b][:, :2].mean(axis=0)
        radius[j] = np.linalg.norm(ends[:, :2] - centre[j], axis=1).max() + 0.1
    return HumanPrediction(centre, velocity, radius, np.full(len(humans), 1.7), np.zeros(len(humans)), 0.1, 0.5,
                           rng.uniform(-1.0, 1.0, len(humans)))


@st.composite
def filter_cases(draw):
    state = draw(robot_states())
    obstacles = draw(obstacle_sets(state))
    scale = draw(st.sampled_from([0.1, 1.0, 1.5]))  # 1.5: the reference exceeds the limits
    nu_ref = np.asarray(draw(st.lists(st.floats(-1, 1), min_size=11, max_size=11))) * LIMITS * scale
    mode = draw(st.sampled_from(SHIELD_MODES))
    prediction = _prediction(obstacles, np.random.default_rng(draw(st.integers(0, 2**32 - 1))))
    return state, obstacles, nu_ref, mode, prediction


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(filter_cases())
def test_the_shield_in_every_mode_ok_means_every_row_holds(case):
    """The compiled filter with the default shield's settings in each mode (passive rows included; in the
    default mode, the look-ahead's reference): within the bounds; ``ok`` means every row of the numpy
    reference's rebuild holds; otherwise the slack says exactly which DCBF rows give and by how much, and the
    passive rows hold all the same unless the solve failed."""
    state, obstacles, nu_ref, mode, prediction = case
    cfg = ShieldConfig(mode=mode)
    filt = SafetyFilter(cfg, ROBOT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = filt(state, obstacles, np.clip(nu_ref, -LIMITS, LIMITS), None,
                   prediction if MODES[mode].lookahead else None)
    lower, upper = action_bounds(state.q[3:], 0.1, ROBOT)
    # Always within the bounds, whatever the status.
    assert res.action.shape == (11,) and np.all(np.isfinite(res.action))
    assert np.all(res.action >= lower - 1e-12) and np.all(res.action <= upper + 1e-12)
    assert res.status in ("ok", "relaxed", "failed")
    event(f"status {res.status}, {'with' if obstacles.has_margin else 'no'} margin, steered {res.steered}")
    # The rows the filter solved against, rebuilt by the numpy reference for the reference it projected.
    rebuilt = SafetyFilter(cfg, ROBOT, compiled=False).constraints(state, obstacles, res.reference)
    np.testing.assert_array_equal(rebuilt.rows, res.rows)
    barrier = rebuilt.barrier
    if barrier is not None:
        np.testing.assert_allclose(res.qp.residual, barrier.h - barrier.G @ res.action, atol=1e-9)
    if res.status != "failed" and rebuilt.hard is not None:  # never relaxed
        assert np.all(rebuilt.hard.G @ res.action <= rebuilt.hard.h + TOL)
    if res.status == "ok":
        assert check_solution(res.qp, barrier, TOL, lower, upper) == 0.0
        assert not res.qp.row_slack.any()
    elif res.status == "relaxed":  # flagged, and the slack says exactly which rows give and by how much
        assert barrier is not None and barrier.n_rows
        np.testing.assert_allclose(res.qp.row_slack, np.maximum(barrier.G @ res.action - barrier.h, 0.0),
                                   atol=1e-12)
        assert check_solution(res.qp, barrier, TOL + res.qp.row_slack.max(), lower, upper) == 0.0
    else:  # failed: the safe stop
        np.testing.assert_array_equal(res.action, np.clip(np.zeros(11), lower, upper))
    # The reported distances are the segment model's, never shrunk by a lost-track margin.
    if obstacles.size:
        a, b = state.segments()
        seg = segment_distance(a[:, None], b[:, None], obstacles.c[None], obstacles.d[None])
        assert res.min_distance == pytest.approx(float(seg.distance.min()), abs=1e-12)


@SETTINGS
@given(robot_states(), st.floats(0.3, 3.0), st.floats(0.0, 2.0))
def test_a_lost_track_margin_tightens_every_row_by_its_worst_case(state, distance, margin):
    # One obstacle point ahead of the flange. Held still with margin m growing at 2 m/s, every row keeps
    # its G and asks the robot for gamma * min(m, d) + dt * 2 m/s more (never less) than a fresh track.
    point = state.keypoints[-1] + distance * np.array([1.0, 0.0, 0.0])
    base = ObstacleSet(point[None], point[None], np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, dtype=int),
                       np.zeros(1, dtype=int))
    lost = ObstacleSet(base.c, base.d, base.vc, base.vd, base.body, base.kind, np.array([margin]), np.array([2.0]))
    cfg = ShieldConfig(mode="proximity")
    filt = SafetyFilter(cfg, ROBOT)
    pairs = pair_geometry(state, base, np.zeros(11), WorldConfig().d_min, 0.1, cfg.k_max)
    worst = with_margin(pairs, lost, WorldConfig().d_min, 0.1, cfg.k_max)
    rows = select_rows(pairs.distance, pairs.k, base.body, cfg)
    fresh, stale = (dcbf_rows(StepRows(state, base, p, rows, np.zeros(11), None, cfg, filt.mode, filt.d_min, filt.dt,
                                       filt.compiled)) for p in (pairs, worst))
    np.testing.assert_array_equal(fresh.G, stale.G)
    d = pairs.distance[rows[:, 0], rows[:, 1]]
    np.testing.assert_allclose(fresh.h - stale.h, cfg.gamma * np.minimum(margin, d) + 0.1 * 2.0, atol=1e-12)
    assert np.all(worst.distance >= 0) and np.all(worst.k >= pairs.k - 1e-12)
