"""Tests of :mod:`cbf_gym.core.geometry` (paper eqs. 14-24).

Every expected number comes from somewhere other than the code under test:
the KKT conditions (19)-(23) themselves, a general bounded solver on program
(16), a nested 1-D search, a brute-force grid, PyBullet's ``getClosestPoints``
on thin capsules, or a hand derivation written next to the case.
"""

from __future__ import annotations

import math
import re
import numpy as np
import pybullet
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cbf_gym.core.geometry import PARALLEL_SIN_SQ, SegmentDistance, segment_distance
from tests.oracles import scipy_distance_sq

KINDS = ("generic", "a_point", "c_point", "both_points", "parallel", "antiparallel", "collinear",
         "near_parallel", "crossing", "identical", "shared_endpoint")


def random_pairs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """``n`` segment pairs of every kind in KINDS, at scales 0.01 m to 10 m."""
    a, b, c, d = rng.uniform(-1.0, 1.0, (4, n, 3))
    kind = rng.integers(0, len(KINDS), n)
    u = b - a
    mu = rng.uniform(0.2, 2.0, (n, 1))
    off = rng.uniform(-1.0, 1.0, (n, 1))
    normal = np.cross(u, rng.normal(size=(n, 3)))
    sel = lambda name: kind == KINDS.index(name)  # noqa: E731
    b[sel("a_point")] = a[sel("a_point")]
    d[sel("c_point")] = c[sel("c_point")]
    both = sel("both_points")
    b[both], d[both] = a[both], c[both]
    par = sel("parallel")
    d[par] = c[par] + mu[par] * u[par]
    anti = sel("antiparallel")
    d[anti] = c[anti] - mu[anti] * u[anti]
    col = sel("collinear")  # c, d on the line through a, b: overlapping or disjoint
    c[col] = a[col] + off[col] * 2.0 * u[col]
    d[col] = c[col] + (off[col] - 0.3) * 2.0 * u[col]
    near = sel("near_parallel")
    d[near] = c[near] + mu[near] * u[near] + 1e-7 * normal[near]
    cross = sel("crossing")  # both pass through x = a + 0.3 u
    x = a[cross] + 0.3 * u[cross]
    c[cross] = x - 0.4 * (d[cross] - c[cross])
    d[cross] = c[cross] + (x - c[cross]) / 0.4
    same = sel("identical")
    c[same], d[same] = a[same], b[same]
    shared = sel("shared_endpoint")
    c[shared] = b[shared]
    scale = 10.0 ** rng.uniform(-2.0, 1.0, (n, 1))
    shift = rng.uniform(-5.0, 5.0, (1, 3))
    return tuple(x * scale + shift for x in (a, b, c, d))


def objective(a, b, c, d, s, t):
    """f(s, t) = ||P(s) - Q(t)||^2 (eq. 17), straight from the definition."""
    diff = (a + np.asarray(s)[..., None] * (b - a)) - (c + np.asarray(t)[..., None] * (d - c))
    return np.sum(diff * diff, axis=-1)


def problem_scale(a, b, c, d):
    return np.maximum.reduce([np.linalg.norm(b - a, axis=-1), np.linalg.norm(d - c, axis=-1),
                              np.linalg.norm(a - c, axis=-1), np.full(a.shape[:-1], 1e-300)])


@pytest.fixture(scope="module")
def pairs():
    return random_pairs(np.random.default_rng(1234), 5000)


# -- KKT conditions (eqs. 19-23) ------------------------------------------------------------


def test_kkt_conditions_hold_on_random_pairs(pairs):
    a, b, c, d = pairs
    res = segment_distance(a, b, c, d)
    s, t = res.s, res.t
    # (21) primal feasibility, exactly.
    assert np.all((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1))
    u, v = b - a, d - c
    g = (a - c) + s[:, None] * u - t[:, None] * v  # CA + s AB - t CD
    df_ds = 2.0 * np.sum(u * g, axis=1)
    df_dt = -2.0 * np.sum(v * g, axis=1)
    # Multipliers from stationarity at the active bound; zero at an inactive bound (23).
    lam1 = np.where(s == 0.0, df_ds, 0.0)
    lam2 = np.where(s == 1.0, -df_ds, 0.0)
    lam3 = np.where(t == 0.0, df_dt, 0.0)
    lam4 = np.where(t == 1.0, -df_dt, 0.0)
    tol = 1e-12 * problem_scale(a, b, c, d) ** 2
    # (19), (20): gradient of the Lagrangian (18) vanishes.
    np.testing.assert_array_less(np.abs(df_ds + lam2 - lam1), tol)
    np.testing.assert_array_less(np.abs(df_dt + lam4 - lam3), tol)
    # (22): multipliers non-negative (up to rounding).
    for lam in (lam1, lam2, lam3, lam4):
        np.testing.assert_array_less(-lam, tol)
    # (23): complementary slackness.
    for lam, slack in ((lam1, s), (lam2, s - 1), (lam3, t), (lam4, t - 1)):
        assert np.all(lam * slack == 0.0)


def test_outputs_are_consistent(pairs):
    a, b, c, d = pairs
    res = segment_distance(a, b, c, d)
    np.testing.assert_allclose(res.p, a + res.s[:, None] * (b - a), atol=1e-12 * 100)
    np.testing.assert_allclose(res.q, c + res.t[:, None] * (d - c), atol=1e-12 * 100)
    np.testing.assert_allclose(res.distance, np.linalg.norm(res.p - res.q, axis=1), rtol=1e-12, atol=1e-13)
    assert isinstance(res, SegmentDistance)


# -- agreement with independent solvers ---------------------------------------------------


def test_agrees_with_scipy_on_program_16(pairs):
    """L-BFGS-B on the bounded program (16), pair by pair (more starts only if the first stalls)."""
    a, b, c, d = (x[:1500] for x in pairs)
    res = segment_distance(a, b, c, d)
    f_ours = objective(a, b, c, d, res.s, res.t)
    scale = problem_scale(a, b, c, d)
    for i in range(a.shape[0]):
        best = scipy_distance_sq(a[i], b[i], c[i], d[i], f_ours[i], 1e-8 * scale[i] ** 2)
        # The closed form is never worse than the solver, and the solver reaches it.
        assert f_ours[i] <= best + 1e-12 * scale[i] ** 2
        assert best - f_ours[i] <= 1e-8 * scale[i] ** 2


def _nested_search(a, b, c, d, iters: int = 120):
    """min over s of g(s) = min_t f(s, t), golden-section on s, exact 1-D t (vectorised)."""
    u, v, r = b - a, d - c, a - c
    e = np.sum(v * v, axis=-1)

    def g(s):
        p = r + s[:, None] * u  # P(s) - C
        t = np.clip(np.sum(p * v, axis=-1) / np.where(e > 0, e, 1.0), 0.0, 1.0)
        t = np.where(e > 0, t, 0.0)
        diff = p - t[:, None] * v
        return np.sum(diff * diff, axis=-1)

    lo, hi = np.zeros(a.shape[0]), np.ones(a.shape[0])
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(iters):
        m1, m2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
        left = g(m1) <= g(m2)
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    cands = np.stack([g(lo), g(hi), g(np.zeros_like(lo)), g(np.ones_like(lo))])
    return cands.min(axis=0)


def test_agrees_with_nested_1d_search(pairs):
    a, b, c, d = pairs
    res = segment_distance(a, b, c, d)
    f_ref = _nested_search(a, b, c, d)
    f_ours = objective(a, b, c, d, res.s, res.t)
    scale = problem_scale(a, b, c, d)
    np.testing.assert_array_less(np.abs(f_ours - f_ref), 1e-12 * scale**2)
    np.testing.assert_array_less(np.abs(res.distance - np.sqrt(f_ref)), 1e-7 * scale)


def _grid_search(a, b, c, d, n: int = 201, refine: int = 3):
    """Brute force: f on an n x n grid of (s, t), then ``refine`` zooms of 21 x 21 around the best."""
    m = a.shape[0]
    lo_s, lo_t = np.zeros(m), np.zeros(m)
    width = np.ones(m)
    best = np.full(m, np.inf)
    pts = n
    for _level in range(refine + 1):
        grid = np.linspace(0.0, 1.0, pts)
        s = np.clip(lo_s[:, None] + width[:, None] * grid[None], 0.0, 1.0)  # (m, pts)
        t = np.clip(lo_t[:, None] + width[:, None] * grid[None], 0.0, 1.0)
        P = a[:, None, :] + s[..., None] * (b - a)[:, None, :]
        Q = c[:, None, :] + t[..., None] * (d - c)[:, None, :]
        f = np.sum((P[:, :, None, :] - Q[:, None, :, :]) ** 2, axis=-1)  # (m, pts, pts)
        flat = f.reshape(m, -1).argmin(axis=1)
        i, j = np.unravel_index(flat, (pts, pts))
        best = np.minimum(best, f.reshape(m, -1)[np.arange(m), flat])
        cell = width / (pts - 1)
        s_best, t_best = s[np.arange(m), i], t[np.arange(m), j]
        width = 2.0 * cell
        lo_s, lo_t = s_best - cell, t_best - cell
        pts = 21
    return best


def test_agrees_with_brute_force_grid(pairs):
    a, b, c, d = (x[:2000] for x in pairs)
    res = segment_distance(a, b, c, d)
    f_ours = objective(a, b, c, d, res.s, res.t)
    scale = problem_scale(a, b, c, d)
    f_grid = np.concatenate([_grid_search(*(x[k:k + 100] for x in (a, b, c, d)))
                             for k in range(0, a.shape[0], 100)])
    # Never worse than any grid point; the refined grid gets within its resolution.
    np.testing.assert_array_less(f_ours - f_grid, 1e-12 * scale**2)
    np.testing.assert_array_less(np.sqrt(f_grid) - res.distance, 1e-4 * scale)


# -- degenerate and hand-derived cases ------------------------------------------------------

# (name, a, b, c, d, distance, p, q); p, q None where the minimiser is not unique.
HAND_CASES = [
    # Two points: distance |A - C| = |(3, 4, 0)| = 5.
    ("point-point", [1, 1, 1], [1, 1, 1], [4, 5, 1], [4, 5, 1], 5.0, [1, 1, 1], [4, 5, 1]),
    # Point A above the middle of CD (x axis, 0..2): foot (1, 0, 0), distance 2.
    ("point-segment", [1, 0, 2], [1, 0, 2], [0, 0, 0], [2, 0, 0], 2.0, [1, 0, 2], [1, 0, 0]),
    # Point beyond the end D = (2, 0, 0): nearest is D itself, distance |(1, 1, 0)| = sqrt 2.
    ("point-beyond-end", [3, 1, 0], [3, 1, 0], [0, 0, 0], [2, 0, 0], np.sqrt(2), [3, 1, 0], [2, 0, 0]),
    # Segment against a point C = (0.5, 3, 0) over AB on the x axis: foot (0.5, 0, 0), distance 3.
    ("segment-point", [0, 0, 0], [1, 0, 0], [0.5, 3, 0], [0.5, 3, 0], 3.0, [0.5, 0, 0], [0.5, 3, 0]),
    # Parallel overlapping in x (0..2 vs 1..3), offset 1 in y: distance 1, minimiser not unique.
    ("parallel-overlap", [0, 0, 0], [2, 0, 0], [1, 1, 0], [3, 1, 0], 1.0, None, None),
    # Antiparallel, disjoint in x (0..1 vs 2..4), offset 1 in z: closest B = (1,0,0) to (2,0,1): sqrt 2.
    ("parallel-disjoint", [0, 0, 0], [1, 0, 0], [4, 0, 1], [2, 0, 1], np.sqrt(2), [1, 0, 0], [2, 0, 1]),
    # Collinear overlapping (0..2 and 1..3 on the x axis): distance 0, not unique.
    ("collinear-overlap", [0, 0, 0], [2, 0, 0], [1, 0, 0], [3, 0, 0], 0.0, None, None),
    # Collinear disjoint (0..1 and 3..5): gap from B = (1,0,0) to C = (3,0,0) is 2.
    ("collinear-disjoint", [0, 0, 0], [1, 0, 0], [3, 0, 0], [5, 0, 0], 2.0, [1, 0, 0], [3, 0, 0]),
    # Crossing in the plane at (1, 1, 0): distance 0 there.
    ("crossing", [0, 0, 0], [2, 2, 0], [0, 2, 0], [2, 0, 0], 0.0, [1, 1, 0], [1, 1, 0]),
    # Skew: x axis vs the line x = 0.5, z = 1 along y: common normal from (0.5,0,0) to (0.5,0,1).
    ("skew", [0, 0, 0], [1, 0, 0], [0.5, -1, 1], [0.5, 1, 1], 1.0, [0.5, 0, 0], [0.5, 0, 1]),
    # Skew, lines' closest points outside both: x in [0,1] vs y-line at x = 3, z = 1, y in [2, 4]:
    # nearest B = (1,0,0) and C = (3,2,1): |(2, 2, 1)| = 3.
    ("skew-clamped", [0, 0, 0], [1, 0, 0], [3, 2, 1], [3, 4, 1], 3.0, [1, 0, 0], [3, 2, 1]),
    # T-junction: the end A of one touches the middle of the other.
    ("touching-end", [1, 0, 0], [1, 0, 5], [0, 0, 0], [2, 0, 0], 0.0, [1, 0, 0], [1, 0, 0]),
    # Identical segments and an identical reversed one: distance 0, not unique.
    ("identical", [0, 1, 2], [3, -1, 0], [0, 1, 2], [3, -1, 0], 0.0, None, None),
    ("identical-reversed", [0, 1, 2], [3, -1, 0], [3, -1, 0], [0, 1, 2], 0.0, None, None),
]


@pytest.mark.parametrize("case", HAND_CASES, ids=[c[0] for c in HAND_CASES])
def test_hand_derived_cases(case):
    _, a, b, c, d, dist, p, q = case
    res = segment_distance(a, b, c, d)
    assert np.shape(res.distance) == () and res.p.shape == (3,)
    assert float(res.distance) == pytest.approx(dist, abs=1e-12)
    if p is not None:
        np.testing.assert_allclose(res.p, p, atol=1e-12)
        np.testing.assert_allclose(res.q, q, atol=1e-12)
    # The points returned lie on the segments and realise the distance.
    np.testing.assert_allclose(np.linalg.norm(res.p - res.q), dist, atol=1e-12)
    arr = [np.asarray(x, float)[None] for x in (a, b, c, d)]
    assert _grid_search(*arr)[0] >= float(res.distance) ** 2 - 1e-12


# -- broadcasting ---------------------------------------------------------------------------


def test_broadcast_robot_by_obstacle_matches_pairwise_calls():
    rng = np.random.default_rng(7)
    robot = rng.uniform(-1, 1, (2, 7, 3))
    human = rng.uniform(-1, 1, (2, 45, 3))
    res = segment_distance(robot[0][:, None], robot[1][:, None], human[0][None], human[1][None])
    assert res.distance.shape == res.s.shape == res.t.shape == (7, 45)
    assert res.p.shape == res.q.shape == (7, 45, 3)
    for i in range(7):
        for n in range(45):
            one = segment_distance(robot[0, i], robot[1, i], human[0, n], human[1, n])
            assert res.distance[i, n] == pytest.approx(float(one.distance), abs=1e-14)
            np.testing.assert_allclose(res.p[i, n], one.p, atol=1e-14)
            np.testing.assert_allclose(res.q[i, n], one.q, atol=1e-14)


@pytest.mark.parametrize("shapes, out", [
    (((3,), (3,), (5, 3), (5, 3)), (5,)),
    (((4, 1, 3), (1, 3), (6, 3), (3,)), (4, 6)),
    (((2, 1, 1, 3), (2, 1, 1, 3), (1, 3, 5, 3), (5, 3)), (2, 3, 5)),
])
def test_broadcast_shapes(shapes, out):
    rng = np.random.default_rng(3)
    arrs = [rng.normal(size=s) for s in shapes]
    res = segment_distance(*arrs)
    assert res.distance.shape == res.s.shape == res.t.shape == out
    assert res.p.shape == res.q.shape == out + (3,)
    full = [np.broadcast_to(x, out + (3,)).reshape(-1, 3) for x in arrs]
    flat = segment_distance(*full)
    np.testing.assert_allclose(res.distance.reshape(-1), flat.distance, atol=1e-14)


def test_check_false_gives_the_same_result(pairs):
    a, b, c, d = pairs
    on, off = segment_distance(a, b, c, d), segment_distance(a, b, c, d, check=False)
    for x, y in zip(on, off):
        np.testing.assert_array_equal(x, y)


def test_integer_and_list_inputs():
    res = segment_distance([0, 0, 0], [2, 0, 0], np.array([1, 1, 0]), np.array([1, 3, 0]))
    assert float(res.distance) == pytest.approx(1.0)
    assert res.p.dtype == np.float64


# -- input validation -------------------------------------------------------------------------

GOOD = {"a": [0.0, 0.0, 0.0], "b": [1.0, 0.0, 0.0], "c": [0.0, 1.0, 0.0], "d": [1.0, 1.0, 0.0]}


@pytest.mark.parametrize("name", list(GOOD))
@pytest.mark.parametrize("bad, message", [
    ([0.0, np.nan, 0.0], "contains NaN"),
    ([np.inf, 0.0, 0.0], "contains inf"),
    ([1.0, 2.0], r"shape \(\.\.\., 3\)"),
    (1.0, r"shape \(\.\.\., 3\)"),
    (["x", "y", "z"], "numeric"),
    ([1 + 2j, 0, 0], "numeric"),
    ([[1.0, 2.0, 3.0], [1.0, 2.0]], "numeric"),
])
def test_bad_input_raises_naming_the_argument(name, bad, message):
    args = dict(GOOD, **{name: bad})
    with pytest.raises(ValueError, match=f"segment_distance: argument '{name}'") as info:
        segment_distance(**args)
    assert re.search(message, str(info.value))


def test_non_broadcastable_shapes_name_the_argument():
    with pytest.raises(ValueError, match="argument 'c'"):
        segment_distance(np.zeros((4, 3)), np.ones((4, 3)), np.zeros((5, 3)), np.ones((5, 3)))
    with pytest.raises(ValueError, match="argument 'b'"):
        segment_distance(np.zeros((4, 3)), np.ones((2, 3)), np.zeros((4, 3)), np.ones((4, 3)))


# -- PyBullet ground truth ------------------------------------------------------------------


@pytest.fixture(scope="module")
def bullet():
    client = pybullet.connect(pybullet.DIRECT)
    yield client
    pybullet.disconnect(client)


def _z_to(direction: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w) rotating the local z axis onto ``direction``."""
    z = np.array([0.0, 0.0, 1.0])
    u = direction / np.linalg.norm(direction)
    axis = np.cross(z, u)
    sin, cos = np.linalg.norm(axis), float(z @ u)
    if sin < 1e-12:
        return [0.0, 0.0, 0.0, 1.0] if cos > 0 else [1.0, 0.0, 0.0, 0.0]
    half = 0.5 * np.arctan2(sin, cos)
    return [*(axis / sin * np.sin(half)), float(np.cos(half))]


def _capsule(client: int, a: np.ndarray, b: np.ndarray, radius: float) -> int:
    shape = pybullet.createCollisionShape(pybullet.GEOM_CAPSULE, radius=radius,
                                          height=float(np.linalg.norm(b - a)), physicsClientId=client)
    return pybullet.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                    basePosition=((a + b) / 2).tolist(), baseOrientation=_z_to(b - a),
                                    physicsClientId=client)


def test_agrees_with_pybullet_capsules(bullet):
    rng = np.random.default_rng(99)
    radius = 1e-3
    a, b, c, d = rng.uniform(-1.0, 1.0, (4, 500, 3))
    res = segment_distance(a, b, c, d)
    keep = (res.distance > 0.05) & (np.linalg.norm(b - a, axis=1) > 0.1) & (np.linalg.norm(d - c, axis=1) > 0.1)
    assert keep.sum() > 300
    for i in np.flatnonzero(keep):
        body_1, body_2 = _capsule(bullet, a[i], b[i], radius), _capsule(bullet, c[i], d[i], radius)
        points = pybullet.getClosestPoints(body_1, body_2, distance=10.0, physicsClientId=bullet)
        pybullet.removeBody(body_1, physicsClientId=bullet)
        pybullet.removeBody(body_2, physicsClientId=bullet)
        assert points, f"pybullet found no closest points for pair {i}"
        bullet_distance = min(pt[8] for pt in points)
        # Bullet solves capsule-capsule exactly (segment distance minus the radii); 1e-5 leaves room for GJK.
        assert float(res.distance[i]) - 2 * radius == pytest.approx(bullet_distance, abs=1e-5)


# -- properties (hypothesis) ----------------------------------------------------------------

coord = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord, coord).map(np.array)
unit = st.floats(min_value=0.0, max_value=1.0)


@st.composite
def segment_pairs(draw):
    a, b, c, d = draw(point), draw(point), draw(point), draw(point)
    kind = draw(st.sampled_from(["generic", "a_point", "c_point", "both", "parallel", "collinear", "same"]))
    if kind in ("a_point", "both"):
        b = a.copy()
    if kind in ("c_point", "both"):
        d = c.copy()
    if kind == "parallel":
        d = c + draw(st.floats(-2.0, 2.0)) * (b - a)
    if kind == "collinear":
        c = a + draw(st.floats(-2.0, 2.0)) * (b - a)
        d = a + draw(st.floats(-2.0, 2.0)) * (b - a)
    if kind == "same":
        c, d = a.copy(), b.copy()
    return a, b, c, d


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segment_pairs(), unit, unit)
def test_property_minimal_symmetric_reversible(seg, s_other, t_other):
    a, b, c, d = seg
    res = segment_distance(a, b, c, d)
    dist = float(res.distance)
    scale = float(problem_scale(a, b, c, d))
    tol = 1e-9 * (1.0 + scale)
    u, v = b - a, d - c
    cross, norms = float(np.linalg.norm(np.cross(u, v)) ** 2), float(u @ u) * float(v @ v)
    if norms > 0 and cross <= 10 * PARALLEL_SIN_SQ * norms:
        # Near-parallel pairs are solved as parallel (the documented threshold): the answer can then be off by
        # the segments' divergence, sin(angle) x length <= sqrt(threshold) x scale (seen: 1e-8 m at 1e-8 rad).
        tol += math.sqrt(10 * PARALLEL_SIN_SQ) * scale
    assert 0.0 <= float(res.s) <= 1.0 and 0.0 <= float(res.t) <= 1.0
    # Not beaten by any other pair of points on the segments.
    other = np.linalg.norm((a + s_other * (b - a)) - (c + t_other * (d - c)))
    assert dist <= other + tol
    for x in (a, b):  # nor by the endpoints (the corners of the box)
        for y in (c, d):
            assert dist <= np.linalg.norm(x - y) + tol
    # Symmetric under swapping the segments, invariant under reversing either one.
    assert float(segment_distance(c, d, a, b).distance) == pytest.approx(dist, abs=tol)
    assert float(segment_distance(b, a, c, d).distance) == pytest.approx(dist, abs=tol)
    assert float(segment_distance(a, b, d, c).distance) == pytest.approx(dist, abs=tol)


def test_all_finite_takes_one_sum_and_checks_an_overflow_exactly():
    from cbf_gym.core.obstacles import all_finite

    rng = np.random.default_rng(0)
    kp, vel = rng.normal(size=(3, 15, 3)), rng.normal(size=(3, 15, 3))
    assert all_finite(kp, vel) and all_finite(np.zeros((0, 15, 3)))
    huge = np.full((2, 3), 1e308)  # finite, its sum overflows to inf
    assert all_finite(huge, vel)
    for bad in (np.nan, np.inf, -np.inf):
        spoiled = vel.copy()
        spoiled[1, 4, 2] = bad
        assert not all_finite(kp, spoiled) and not all_finite(huge, spoiled)
    opposite = np.array([np.inf, -np.inf])  # sums to NaN
    assert not all_finite(opposite)
