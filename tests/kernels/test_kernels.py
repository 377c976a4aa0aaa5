"""The compiled shield kernels (cbf_gym/kernels/rows.py) against the numpy reference they replace.

Every kernel does the reference's floating-point operations in the
reference's order, so on a machine whose BLAS ``ddot`` fuses multiply-adds
(numpy's ``vecdot`` of 3-vectors, the reference's dot product) the two agree
bit for bit, and the tests say so with ``assert_array_equal``; elsewhere
they must agree to rounding (``_same`` falls back to a 1e-12 tolerance).
Where a comparison includes discrete or ill-conditioned results (the
parameters of parallel pairs, whose minimiser is not unique; the normals of
touching pairs, divided by 1e-12; tie-broken rows; QP actions) rounding can
flip them, so those tests are bit-exact only and skip on an unfused numpy;
``test_pair_geometry_against_exact_distances_and_the_spec_threat_index``
and ``tests/kernels/test_segment_kernel.py`` check the kernels against independent
oracles everywhere. The scenes are random and degenerate on
purpose: zero-length, parallel, collinear, duplicated and touching segments,
obstacles at relative rest, lost-track margins (larger than the distance
too), every shield mode, empty obstacle sets and non-finite input.
"""

from __future__ import annotations

import inspect
import warnings

import numpy as np
import pytest

from cbf_gym.kernels import rows as K
from cbf_gym.core import geometry
from cbf_gym.core import kinematics
from cbf_gym.core import threat
from cbf_gym.config import SHIELD_MODES, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.kinematics import MobileManipulator
from cbf_gym.modes import MODES
from cbf_gym.core.obstacles import BODY_HUMAN, BODY_ROBOT, ObstacleSet
from cbf_gym.core.pairs import PairGeometry, pair_geometry, with_margin
from cbf_gym.lookahead.prediction import HumanPrediction
from cbf_gym.shield.filter import SafetyFilter
from cbf_gym.shield.rows import StepRows, dcbf_rows, passive_rows
from cbf_gym.shield.selection import select_rows

ROBOT = RobotConfig()
MODEL = MobileManipulator(ROBOT)
DT, D_MIN, K_MAX = 0.1, 0.5, 1e6


def _numpy_dot_is_fused() -> bool:
    """Whether numpy's ``vecdot`` of 3-vectors rounds ``x1 y1 + x0 y0`` once (a fused multiply-add)."""
    x, y = np.array([1.0, 1.0 + 2.0**-30, 0.0]), np.array([-1.0, 1.0 - 2.0**-30, 0.0])
    return float(np.vecdot(x, y)) == -(2.0**-60)  # unfused: (1 - 2^-60) rounds to 1, and the sum to 0


FUSED = _numpy_dot_is_fused()
exact = pytest.mark.skipif(not FUSED, reason="numpy's dot does not fuse multiply-adds here: agreement to rounding only")


def _same(got: np.ndarray, want: np.ndarray, name: str = "") -> None:
    assert got.shape == want.shape and got.dtype == want.dtype, name
    if FUSED or got.dtype.kind in "iub":
        np.testing.assert_array_equal(got, want, err_msg=name)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=name)


# -- scenes ----------------------------------------------------------------------------------------


def _state(rng: np.random.Generator):
    q = np.zeros(10)
    q[:2] = rng.uniform(-2, 2, 2)
    q[2] = rng.uniform(-np.pi, np.pi)
    q[3:] = rng.uniform(-1.02, 1.02, 7) * ROBOT.arm_position_limits  # a joint may sit just past its limit
    return MODEL.forward(q)


def _obstacles(rng: np.random.Generator, state, m: int = 30, margins: bool = False,
               spread: tuple[float, ...] = (0.05, 0.4, 1.5)) -> ObstacleSet:
    """Segments around the robot (``spread``: scales of their offsets from its keypoints, m), every degenerate kind."""
    kp = state.keypoints
    anchor = kp[rng.integers(0, kp.shape[0], m)]
    c = anchor + rng.normal(scale=rng.choice(spread), size=(m, 3))
    d = c + rng.normal(scale=0.4, size=(m, 3))
    kind = rng.integers(0, 7, m)
    a, b = kp[kinematics.SEGMENT_ENDPOINTS[:, 0]], kp[kinematics.SEGMENT_ENDPOINTS[:, 1]]
    j = rng.integers(0, 7, m)  # a robot segment for the parallel and collinear kinds
    for n in range(m):
        if kind[n] == 1:  # zero length
            d[n] = c[n]
        elif kind[n] == 2:  # parallel to robot segment j, offset
            d[n] = c[n] + rng.uniform(-2, 2) * (b[j[n]] - a[j[n]])
        elif kind[n] == 3:  # collinear with robot segment j, overlapping it
            c[n] = a[j[n]] + rng.uniform(-0.5, 0.5) * (b[j[n]] - a[j[n]])
            d[n] = a[j[n]] + rng.uniform(0.5, 1.5) * (b[j[n]] - a[j[n]])
        elif kind[n] == 4:  # touching: starts on a robot keypoint
            c[n] = anchor[n]
        elif kind[n] == 5 and n:  # a duplicate of the previous segment: exact ties
            c[n], d[n] = c[n - 1], d[n - 1]
    vc = rng.normal(scale=rng.choice([0.0, 0.5, 2.0]), size=(m, 3))
    vd = vc + rng.normal(scale=0.5, size=(m, 3)) * (rng.random((m, 1)) < 0.7)
    vc[kind == 6] = vd[kind == 6] = 0.0  # at rest
    body = np.sort(rng.integers(0, max(1, m // 5), m))
    kinds = np.where(rng.random(m) < 0.8, BODY_HUMAN, BODY_ROBOT)
    if not margins:
        return ObstacleSet(c, d, vc, vd, body, kinds)
    lost = rng.random(m) < 0.5
    margin = np.where(lost, rng.choice([0.05, 0.5, 5.0], m), 0.0)  # 5 m: larger than any distance
    rate = np.where(lost, 2.0, 0.0)
    return ObstacleSet(c, d, vc, vd, body, kinds, margin, rate)


def _scenes(n: int, seed: int = 0, margins: bool = False, spread: tuple[float, ...] = (0.05, 0.4, 1.5)):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        state = _state(rng)
        obstacles = _obstacles(rng, state, int(rng.integers(1, 40)), margins, spread)
        yield state, obstacles, rng.uniform(-1, 1, 11) * ROBOT.action_limits


def _assert_pairs_equal(got: PairGeometry, want: PairGeometry) -> None:
    for name in PairGeometry.__dataclass_fields__:
        _same(getattr(got, name), getattr(want, name), name)


# -- constants and signatures ------------------------------------------------------------------------


def test_kernel_constants_are_the_references():
    assert K.ZERO_LENGTH_SQ == geometry.ZERO_LENGTH_SQ
    assert K.PARALLEL_SIN_SQ == geometry.PARALLEL_SIN_SQ
    assert K.TOUCH_DISTANCE == threat.TOUCH_DISTANCE
    assert K.V_TOL == inspect.signature(threat.threat_index).parameters["v_tol"].default
    np.testing.assert_array_equal(K.SEGMENT_ENDPOINTS, kinematics.SEGMENT_ENDPOINTS)
    np.testing.assert_array_equal(K.OBJECT_SEGMENTS, kinematics.OBJECT_SEGMENTS)
    # The kernels branch on the codes of the one mode table, the same the numpy reference reads.
    from cbf_gym.modes import BARRIER_CODES, MARGIN_CODES, PAIR_CODES

    assert (K._CLOSEST, K._CLOSEST_THREATENED, K._NEAR, K._PER_BODY) == tuple(PAIR_CODES.values())
    assert K._BLENDED == BARRIER_CODES["blended"]
    assert (K._THREAT_DECAY, K._THREAT_MARGIN) == (MARGIN_CODES["threat_decay"], MARGIN_CODES["threat_margin"])
    assert K._BODY_HUMAN == BODY_HUMAN  # the columns a mode without human velocity takes as static


def test_numpy_dot_probe_matches_a_fused_multiply_add():
    # The probe's claim, checked on random vectors: vecdot = fma(x2, y2, fma(x1, y1, x0 y0)) iff FUSED.
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(2000, 3)) * 1e3, rng.normal(size=(2000, 3))
    unfused = (x[:, 0] * y[:, 0] + x[:, 1] * y[:, 1]) + x[:, 2] * y[:, 2]
    if FUSED:
        assert (np.vecdot(x, y) != unfused).any()
    np.testing.assert_allclose(np.vecdot(x, y), unfused, rtol=1e-12, atol=1e-9)


# -- pair geometry, margins ------------------------------------------------------------------------------


@exact
def test_pair_geometry_matches_the_reference():
    for state, obstacles, nu_ref in _scenes(150):
        want = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX)
        got = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX, compiled=True)
        _assert_pairs_equal(got, want)


@exact
def test_pair_geometry_handles_every_degenerate_pair_kind():
    # One robot segment against each kind alone, both orders of the obstacle's endpoints.
    state = MODEL.forward(np.zeros(10))
    a, b = state.segments()
    u = b[5] - a[5]
    c = np.array([a[5], a[5] + [0.3, 0, 0], a[5] - 0.5 * u, a[5] + [0, 0.2, 0], b[5], a[5] + 2 * u, a[5] + [1e-7, 0, 0]])
    d = np.array([a[5], a[5] + [0.3, 0, 0] + u, a[5] + 0.5 * u, a[5] + [0, 0.2, 0] + 1e-9 * u, b[5] + u,
                  a[5] + 3 * u, a[5] + [1e-7, 0, 0] + 1e-16 * u])  # points, parallel, collinear, near-point
    for cc, dd in ((c, d), (d, c)):
        v = np.zeros_like(cc)
        obstacles = ObstacleSet(cc, dd, v, v, np.arange(len(cc)), np.zeros(len(cc), dtype=int))
        for nu in (np.zeros(11), np.full(11, 0.3)):
            _assert_pairs_equal(pair_geometry(state, obstacles, nu, D_MIN, DT, K_MAX, compiled=True),
                                pair_geometry(state, obstacles, nu, D_MIN, DT, K_MAX))


@exact
@pytest.mark.parametrize("d_min", [0.0, 1e-320, 0.5])
def test_pair_geometry_threat_edge_parameters(d_min):
    # D_min = 0 and a subnormal D_min take the reference's k_A = 1 / -inf branch.
    for state, obstacles, nu_ref in _scenes(20, seed=5):
        _assert_pairs_equal(pair_geometry(state, obstacles, nu_ref, d_min, DT, 10.0, compiled=True),
                            pair_geometry(state, obstacles, nu_ref, d_min, DT, 10.0))


@exact
@pytest.mark.parametrize("margins", [False, True])
@pytest.mark.parametrize("reach", [0.5, 2.0])
def test_pair_geometry_within_reach_matches_the_reference(margins, reach):
    left_out = 0
    for state, obstacles, nu_ref in _scenes(150, seed=11 + margins, margins=margins, spread=(0.4, 1.5, 3.0, 6.0)):
        want = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX, reach=reach)
        _assert_pairs_equal(pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX, compiled=True, reach=reach),
                            want)
        left_out += int(np.isinf(want.distance).all(axis=0).sum())
    assert left_out > 20  # the rule did leave bodies out


@pytest.mark.parametrize("margins", [False, True])
def test_body_bounds_are_lower_bounds_of_the_brute_force_distances(margins):
    """Every segment pair, by the general segment distance: no body is closer than its bound plus its margin."""
    for state, obstacles, _ in _scenes(150, seed=41 + margins, margins=margins, spread=(0.05, 0.4, 1.5, 6.0)):
        bound = K.body_bounds(state.keypoints, obstacles.c, obstacles.d, obstacles.body, obstacles.margin)
        a, b = state.segments()
        brute = geometry.segment_distance(a[:, None], b[:, None], obstacles.c[None], obstacles.d[None]).distance
        for body in np.unique(obstacles.body):
            cols = obstacles.body == body
            assert bound[body] <= (brute[:, cols] - obstacles.margin[cols]).min()
        assert bound.size == obstacles.body.max() + 1


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("margins", [False, True])
def test_bodies_out_of_reach_are_provably_out_of_reach(compiled, margins):
    """Brute force: every pair of a body left out is at least ``reach`` away less its margin, and no closer than
    the smallest distance; the pairs computed are those of the whole computation, and so is that minimum."""
    reach = 2.0
    left_out = 0
    for state, obstacles, nu_ref in _scenes(150, seed=21 + margins, margins=margins, spread=(0.4, 1.5, 3.0, 6.0)):
        full = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX, compiled=compiled)
        got = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX, compiled=compiled, reach=reach)
        out = np.isinf(got.distance).all(axis=0)
        kept = ~out
        assert np.isfinite(full.distance).all()
        for name in PairGeometry.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(got, name)[:, kept], getattr(full, name)[:, kept], err_msg=name)
        assert got.distance.min() == full.distance.min()
        if out.any():
            left_out += int(out.sum())
            np.testing.assert_array_equal(got.k[:, out], 0.0)
            assert (full.distance[:, out] >= reach - obstacles.margin[out]).all()
            assert full.distance[:, out].min() >= full.distance.min()
            for b in np.unique(obstacles.body[out]):  # a body is left out whole
                assert out[obstacles.body == b].all()
    assert left_out > 20


@pytest.mark.parametrize("mode", [m for m in SHIELD_MODES if MODES[m].pairs in ("near", "per_body")])
@pytest.mark.parametrize("margins", [False, True])
def test_filter_within_reach_decides_as_the_whole_computation(mode, margins):
    """The filter of a mode with a detection distance leaves far bodies out (``SafetyFilter.reach``) and decides
    the same as the same filter computing every pair: the same rows, action, status and smallest distance."""
    cfg = ShieldConfig(mode=mode, use_dclf=True)
    filt = SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT))
    whole = SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT))
    whole.reach = np.inf
    assert filt.reach == cfg.detection_distance
    rng = np.random.default_rng(3)
    left_out = rows = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for state, obstacles, nu_ref in _scenes(60, seed=31 + margins, margins=margins, spread=(0.4, 1.5, 3.0, 6.0)):
            target = state.ee_pose.copy()
            target[:3, 3] += rng.normal(scale=0.4, size=3)
            got = filt(state, obstacles, nu_ref, target, _prediction(cfg))
            want = whole(state, obstacles, nu_ref, target, _prediction(cfg))
            np.testing.assert_array_equal(got.rows, want.rows)
            np.testing.assert_array_equal(got.action, want.action)
            assert got.status == want.status and got.min_distance == want.min_distance
            left_out += int(np.isinf(got.pairs.distance).all(axis=0).sum())
            rows += got.rows.shape[0]
    assert left_out > 20 and rows > 50


def test_with_margin_matches_the_reference():
    for state, obstacles, nu_ref in _scenes(100, seed=1, margins=True):
        pairs = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX)
        _assert_pairs_equal(with_margin(pairs, obstacles, D_MIN, DT, K_MAX, compiled=True),
                            with_margin(pairs, obstacles, D_MIN, DT, K_MAX))


def _spec_threat_index(p, q, v_robot, v_obstacle, d_min, dt, k_max):
    """Threat index of SPEC.md (eqs. 25-27) from the angle: cos(theta) = v.(Q - P)/(|v| d), k_I = |v| dt/(d cos),
    k_A = (D_min - d sin)/D_min, k = 0 if receding, at rest or k_A < 0, else k_I (k_A + 1), capped at k_max."""
    w, v = q - p, v_robot - v_obstacle
    d, speed = np.linalg.norm(w), np.linalg.norm(v)
    if speed <= 1e-9:
        return 0.0
    cos = float(v @ w) / (speed * d)
    if cos <= 0.0:
        return 0.0
    sin = np.linalg.norm(np.cross(v, w)) / (speed * d)
    k_i, k_a = speed * dt / (d * cos), (d_min - d * sin) / d_min
    return 0.0 if k_a < 0 else min(k_i * (k_a + 1.0), k_max)


def test_pair_geometry_against_exact_distances_and_the_spec_threat_index():
    """The compiled pairs checked without the numpy twin: each object's distance is the exact minimum over its
    member segments (rational arithmetic), P and Q lie on the segments at s and t, and k is the spec's formula."""
    from tests.oracles import exact_distances

    checked = 0
    for state, obstacles, nu_ref in _scenes(12, seed=21):
        got = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX, compiled=True)
        kp, (a, b) = state.keypoints, state.segments()
        m = obstacles.size
        j, n = np.meshgrid(np.arange(7), np.arange(m), indexing="ij")
        exact = exact_distances(a[j.ravel()], b[j.ravel()], obstacles.c[n.ravel()], obstacles.d[n.ravel()])
        exact = exact.reshape(7, m)
        want = np.stack([exact[kinematics.SEGMENT_OBJECT == i].min(axis=0) for i in range(4)])
        np.testing.assert_allclose(got.distance, want, rtol=0, atol=1e-12)
        seg = got.segment
        np.testing.assert_allclose(got.p, a[seg] + got.s[..., None] * (b[seg] - a[seg]), rtol=0, atol=1e-14)
        v_kp = state.keypoint_jacobians @ nu_ref
        ends = kinematics.SEGMENT_ENDPOINTS
        np.testing.assert_allclose(got.v_robot, (1 - got.s[..., None]) * v_kp[ends[seg, 0]]
                                   + got.s[..., None] * v_kp[ends[seg, 1]], rtol=1e-12, atol=1e-14)
        for i in range(4):
            for k in range(m):
                if got.distance[i, k] < 1e-9:  # touching: the angle is undefined (the kernel's k_max branch)
                    continue
                want_k = _spec_threat_index(got.p[i, k], got.q[i, k], got.v_robot[i, k], got.v_obstacle[i, k],
                                            D_MIN, DT, K_MAX)
                near_edge = abs(got.k[i, k] - want_k) > 0 and (want_k == 0.0 or got.k[i, k] == 0.0)
                if near_edge:  # k_A or cos(theta) within rounding of 0: either side of the jump is right
                    w, v = got.q[i, k] - got.p[i, k], got.v_robot[i, k] - got.v_obstacle[i, k]
                    miss = np.linalg.norm(np.cross(v, w)) / np.linalg.norm(v)
                    assert abs(miss - D_MIN) < 1e-9 or abs(v @ w) < 1e-9 * np.linalg.norm(v) * np.linalg.norm(w)
                    continue
                assert got.k[i, k] == pytest.approx(want_k, rel=1e-7, abs=1e-12), (i, k)
                checked += want_k > 0
    assert checked > 100  # many threatening pairs among them


# -- selection and rows -------------------------------------------------------------------------------


def _prediction(cfg: ShieldConfig) -> HumanPrediction | None:
    """What a filter of ``cfg`` is handed: no humans predicted in a look-ahead mode (the scenes' segments are not
    humans), nothing in the others."""
    return HumanPrediction.empty() if MODES[cfg.mode].lookahead else None


def _rows(filt: SafetyFilter, state, obstacles, pairs, rows, nu_ref):
    """The mode's DCBF rows of ``filt`` (compiled or the reference) for the given pairs."""
    return dcbf_rows(StepRows(state, obstacles, pairs, rows, nu_ref, None, filt.config, filt.mode, filt.d_min, filt.dt,
                              filt.compiled))


def _tied_pairs(rng: np.random.Generator, m: int):
    """Pair arrays with many exact ties: quantised distances, k mostly 0 or a few levels."""
    distance = rng.integers(0, 12, (4, m)) * 0.25
    k = np.where(rng.random((4, m)) < 0.5, 0.0, rng.integers(1, 4, (4, m)) * 0.5)
    body = rng.integers(-1, 4, m)  # any ints, not sorted
    return distance, k, body


@pytest.mark.parametrize("mode", SHIELD_MODES)
def test_select_rows_matches_the_reference(mode):
    cfg = ShieldConfig(mode=mode)
    rng = np.random.default_rng(2)
    for m in [0, 1, 2, 5, 13, 46] * 20:
        distance, k, body = _tied_pairs(rng, m)
        want = select_rows(distance, k, body, cfg)
        got = select_rows(distance, k, body, cfg, compiled=True)
        np.testing.assert_array_equal(got, want)
        assert got.shape == want.shape and got.dtype == want.dtype
    for state, obstacles, nu_ref in _scenes(40, seed=3):
        pairs = pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX)
        np.testing.assert_array_equal(select_rows(pairs.distance, pairs.k, obstacles.body, cfg, compiled=True),
                                      select_rows(pairs.distance, pairs.k, obstacles.body, cfg))


@exact
@pytest.mark.parametrize("mode", SHIELD_MODES)
def test_dcbf_rows_match_the_reference(mode):
    cfg = ShieldConfig(mode=mode)
    reference, compiled = SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT), compiled=False), SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT))
    for state, obstacles, nu_ref in _scenes(60, seed=4, margins=True):
        pairs = with_margin(pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX), obstacles, D_MIN, DT, K_MAX)
        rows = select_rows(pairs.distance, pairs.k, obstacles.body, cfg)
        want, got = _rows(reference, state, obstacles, pairs, rows, nu_ref), _rows(compiled, state, obstacles, pairs, rows, nu_ref)
        if want is None:
            assert got is None and rows.size == 0
            continue
        _same(got.G, want.G, "G")
        _same(got.h, want.h, "h")
        assert got.labels is None and want.labels is None


@pytest.mark.parametrize("mode", [m for m in SHIELD_MODES if not MODES[m].human_velocity])
def test_static_human_rows_match_the_reference_to_rounding(mode):
    # Runs where numpy's dot does not fuse too (the bit-exact test above is skipped there): the static-human
    # drift (a lost track's margin growth only) and the other robots' velocities, kernel against numpy.
    cfg = ShieldConfig(mode=mode)
    reference, compiled = SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT), compiled=False), SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT))
    built = 0
    for state, obstacles, nu_ref in _scenes(60, seed=4, margins=True):
        pairs = with_margin(pair_geometry(state, obstacles, nu_ref, D_MIN, DT, K_MAX), obstacles, D_MIN, DT, K_MAX)
        rows = select_rows(pairs.distance, pairs.k, obstacles.body, cfg)
        want, got = _rows(reference, state, obstacles, pairs, rows, nu_ref), _rows(compiled, state, obstacles, pairs, rows, nu_ref)
        if want is None:
            assert got is None
            continue
        np.testing.assert_allclose(got.G, want.G, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got.h, want.h, rtol=1e-9, atol=1e-12)
        built += 1
    assert built


@pytest.mark.parametrize("mode", SHIELD_MODES)
@pytest.mark.parametrize("margins", [False, True])
@pytest.mark.parametrize("reach", [np.inf, 0.5])
def test_step_pairs_is_the_three_kernels_in_one_call(mode, margins, reach):
    # The filter's one call: pair geometry, the margins, the selection, and the reductions numpy made of them.
    cfg = ShieldConfig(mode=mode)
    code, detection = MODES[mode].pair_code, float(cfg.detection_distance)
    close = 0
    for state, obstacles, nu_ref in _scenes(25, seed=21 + margins, margins=margins):
        velocity = state.keypoint_jacobians @ nu_ref
        o = obstacles
        want = PairGeometry(*K.pair_geometry(state.keypoints, velocity, o.c, o.d, o.vc, o.vd, o.body, o.margin,
                                             D_MIN, DT, K_MAX, reach))
        object_distance = want.distance.min(axis=1)
        if margins:
            distance, q, v_obstacle, k = K.with_margin(want.p, want.q, want.normal, want.v_robot, want.v_obstacle,
                                                       want.distance, o.margin, o.margin_rate, D_MIN, DT, K_MAX)
            want = PairGeometry(distance, want.segment, want.s, want.t, want.p, q, want.normal, want.v_robot,
                                v_obstacle, k)
        rows = K.select_rows(want.distance, want.k, o.body, code, detection)
        *fields, got_rows, got_distance, got_k_bar, nearest = K.step_pairs(
            state.keypoints, velocity, o.c, o.d, o.vc, o.vd, o.body, o.margin, o.margin_rate, o.has_margin, D_MIN,
            DT, K_MAX, reach, code, detection)
        for name, got in zip(PairGeometry.__dataclass_fields__, fields):
            np.testing.assert_array_equal(got, getattr(want, name), err_msg=name)
        np.testing.assert_array_equal(got_rows, rows)
        np.testing.assert_array_equal(got_distance, object_distance)
        np.testing.assert_array_equal(got_k_bar, want.k.max(axis=1))
        assert nearest == want.distance.min()
        # The passive rows skip a step whose nearest pair is at least D_min away: the same rows as without.
        step = StepRows(state, o, want, rows, nu_ref, None, cfg, MODES[mode], D_MIN, DT, True)
        given, unknown = passive_rows(step._replace(nearest=nearest)), passive_rows(step)
        assert (given is None) == (unknown is None)
        if given is not None:
            np.testing.assert_array_equal(given.G, unknown.G)
            close += 1
    assert close  # some scenes had a human within D_min


# -- the whole filter ----------------------------------------------------------------------------------


def _assert_results_equal(got, want) -> None:
    assert got.status == want.status and got.qp.solver == want.qp.solver
    for name in ("action", "rows", "object_distance", "k_bar"):
        _same(getattr(got, name), getattr(want, name), name)
    for name in ("residual", "row_slack", "active"):
        _same(getattr(got.qp, name), getattr(want.qp, name), name)
    assert (got.correction == want.correction) if FUSED else got.correction == pytest.approx(want.correction)
    assert got.intervened == want.intervened and got.qp.slack == pytest.approx(want.qp.slack, abs=1e-12)


@exact
@pytest.mark.parametrize("mode", SHIELD_MODES)
@pytest.mark.parametrize("margins", [False, True])
def test_filter_matches_the_reference_in_every_mode(mode, margins):
    cfg = ShieldConfig(mode=mode, use_dclf=True)
    reference, compiled = SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT), compiled=False), SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT))
    rng = np.random.default_rng(7)
    statuses, solved = set(), 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for state, obstacles, nu_ref in _scenes(30, seed=6 + margins, margins=margins, spread=(0.4, 1.5, 3.0, 5.0)):
            target = state.ee_pose.copy()
            target[:3, 3] += rng.normal(scale=0.4, size=3)  # within the DCLF radius, mostly
            want = reference(state, obstacles, nu_ref, target, _prediction(cfg))
            got = compiled(state, obstacles, nu_ref, target, _prediction(cfg))
            _assert_results_equal(got, want)
            statuses.add(got.status)
            solved += got.qp.solver != "none"
    assert statuses >= {"ok", "relaxed"} and solved  # fast path, solver and relaxation all reached


def _generic_scenes(n: int, seed: int):
    """Scenes without the degenerate kinds of :func:`_obstacles`: segments 0.6-2.5 m out from the robot's keypoints."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        state = _state(rng)
        m = int(rng.integers(5, 40))
        kp = state.keypoints
        direction = rng.normal(size=(m, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        c = kp[rng.integers(0, kp.shape[0], m)] + rng.uniform(0.6, 2.5, (m, 1)) * direction
        d = c + rng.normal(scale=0.3, size=(m, 3))
        vc = rng.normal(scale=1.0, size=(m, 3))
        vd = vc + rng.normal(scale=0.3, size=(m, 3))
        body = np.sort(rng.integers(0, max(1, m // 5), m))
        yield state, ObstacleSet(c, d, vc, vd, body, np.zeros(m, dtype=int)), rng.uniform(-1, 1, 11) * ROBOT.action_limits


@pytest.mark.parametrize("mode", SHIELD_MODES)
def test_filter_agrees_with_the_reference_to_rounding_in_every_mode(mode):
    """Every machine: the compiled path and the numpy reference read the same mode entry (``cbf_gym.modes``).

    Where numpy's dot does not fuse, the two round differently, so a near-tie between two pairs may select
    another row, and the normal of a touching pair (d near 0) is ill-conditioned. On scenes without touching
    pairs they select the same rows in nearly every scene, and there the actions agree to 1e-9 of the limits.
    """
    cfg = ShieldConfig(mode=mode, use_dclf=True)
    reference, compiled = (SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT), compiled=False),
                           SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT)))
    same = scenes = 0
    statuses = set()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for state, obstacles, nu_ref in _generic_scenes(40, seed=11):
            want = reference(state, obstacles, nu_ref, None, _prediction(cfg))
            got = compiled(state, obstacles, nu_ref, None, _prediction(cfg))
            scenes += 1
            np.testing.assert_allclose(got.object_distance, want.object_distance, rtol=1e-12, atol=1e-12)
            if np.array_equal(got.rows, want.rows):
                same += 1
                assert got.status == want.status
                statuses.add(got.status)
                np.testing.assert_allclose(got.action / ROBOT.action_limits, want.action / ROBOT.action_limits,
                                           rtol=0, atol=1e-9)
    assert same >= 0.9 * scenes and "relaxed" in statuses


def test_filter_without_obstacles():
    state = MODEL.forward(np.zeros(10))
    for compiled in (False, True):
        res = SafetyFilter(ShieldConfig(mode="threat"), ROBOT, WorldConfig(dt=DT), compiled=compiled)(state, ObstacleSet.empty(),
                                                                                                   np.ones(11))
        assert res.rows.shape == (0, 2) and np.isinf(res.object_distance).all() and not res.k_bar.any()
        np.testing.assert_array_equal(res.action, np.ones(11))


def test_filter_is_deterministic_and_keeps_one_signature_per_kernel():
    # Read-only, writable and strided arrays all use the one compiled signature of each kernel.
    (state, obstacles, nu_ref), = _scenes(1, seed=8, margins=True)
    filt = SafetyFilter(ShieldConfig(mode="blend"), ROBOT, WorldConfig(dt=DT))
    first = filt(state, obstacles, nu_ref)
    frozen = [np.array(getattr(obstacles, f)) for f in ("c", "d", "vc", "vd")]
    for a in frozen:
        a.flags.writeable = False
    strided = [np.repeat(getattr(obstacles, f), 2, axis=0)[::2] for f in ("c", "d", "vc", "vd")]
    for arrays in (frozen, strided):
        again = filt(state, ObstacleSet(*arrays, obstacles.body.astype(np.int32), obstacles.kind, obstacles.margin,
                                        obstacles.margin_rate), nu_ref)
        np.testing.assert_array_equal(again.action, first.action)
        np.testing.assert_array_equal(again.rows, first.rows)
    for kernel in (K.pair_geometry, K.with_margin, K.select_rows, K.step_pairs, K.dcbf_rows):
        assert len(kernel.signatures) == 1, kernel


# -- bad input -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("compiled", [False, True])
def test_non_finite_obstacle_raises_the_same_error(bad, compiled):
    (state, obstacles, nu_ref), = _scenes(1, seed=9)
    c = obstacles.c.copy()
    c[0, 1] = bad
    broken = ObstacleSet(c, obstacles.d, obstacles.vc, obstacles.vd, obstacles.body, obstacles.kind)
    with pytest.raises(ValueError, match="pair_geometry: an obstacle segment contains NaN or inf"):
        SafetyFilter(ShieldConfig(), ROBOT, WorldConfig(dt=DT), compiled=compiled)(state, broken, nu_ref, None,
                                                                                   HumanPrediction.empty())


@pytest.mark.parametrize("mode", SHIELD_MODES)
@pytest.mark.parametrize("compiled", [False, True])
def test_non_finite_obstacle_velocity_raises_the_same_error(mode, compiled):
    # A point obstacle right next to the flange is every object's closest pair: its row is always built.
    state = MODEL.forward(np.zeros(10))
    p = state.keypoints[-1] + [0.3, 0.0, 0.0]
    v = np.array([[np.nan, 0.0, 0.0]])
    obstacles = ObstacleSet(p[None], p[None], v, v, np.zeros(1, dtype=int), np.zeros(1, dtype=int))
    with pytest.raises(ValueError, match="obstacle_velocity contains NaN or inf"):
        cfg = ShieldConfig(mode=mode)
        SafetyFilter(cfg, ROBOT, WorldConfig(dt=DT), compiled=compiled)(state, obstacles, np.zeros(11), None,
                                                                        _prediction(cfg))
