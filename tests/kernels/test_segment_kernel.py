"""The one compiled segment distance (:mod:`cbf_gym.kernels.segment`) against independent oracles.

The kernel is what the shield (``pair_geometry``), the env's measurement
(``object_distances``) and the ground-truth gate (``link_pair_bounds``) run.
Expected numbers come from exact rational arithmetic, ``scipy.optimize`` on
program (16) and a brute-force grid (``tests/oracles.py``), on random pairs
of every degenerate kind (points, parallel, antiparallel, collinear
overlapping and disjoint, near-parallel, crossing, identical, shared
endpoints; ``test_geometry.random_pairs``), not from the numpy twin.
Also: the disk cache of a kernel that calls it follows edits of its file.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from cbf_gym.kernels import segment as sk
from cbf_gym.core import geometry
from tests.oracles import exact_distances, grid_distance_sq, scipy_distance_sq
from tests.core.test_geometry import KINDS, problem_scale, random_pairs

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def pairs():
    return random_pairs(np.random.default_rng(77), 2000)


def _check(got: np.ndarray, s: np.ndarray, t: np.ndarray, a, b, c, d) -> None:
    """Parameters in [0, 1] and the distance is that of the points they give."""
    assert np.all((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1))
    p, q = a + s[:, None] * (b - a), c + t[:, None] * (d - c)
    np.testing.assert_array_less(np.abs(got - np.linalg.norm(p - q, axis=1)), 1e-13 * problem_scale(a, b, c, d))


def test_constants_are_the_references():
    assert (sk.ZERO_LENGTH_SQ, sk.PARALLEL_SIN_SQ) == (geometry.ZERO_LENGTH_SQ, geometry.PARALLEL_SIN_SQ)


def test_exact_rational_minimum(pairs):
    """Never below the exact minimum (beyond rounding), and above it by at most the parallel floor's error."""
    a, b, c, d = pairs
    got, s, t = sk.segment_distances(a, b, c, d)
    _check(got, s, t, a, b, c, d)
    exact = exact_distances(a, b, c, d)
    scale = problem_scale(a, b, c, d)
    length = np.linalg.norm(b - a, axis=1)
    assert np.all(got >= exact - 1e-13 * scale)  # rounding: at most 3.4e-14 scale measured
    # The documented bound: sqrt(PARALLEL_SIN_SQ) per metre of the first segment (near-parallel pairs), else rounding.
    assert np.all(got - exact <= np.sqrt(sk.PARALLEL_SIN_SQ) * length + 1e-13 * scale)
    generic = np.abs(np.cross(b - a, d - c)).max(axis=1) > 1e-3 * scale**2
    assert np.all(np.abs(got - exact)[generic] <= 1e-13 * scale[generic])


@pytest.mark.parametrize("kind", ["a_point", "c_point", "both_points", "parallel", "antiparallel", "collinear",
                                  "crossing", "identical"])
def test_degenerate_kinds_are_exact(kind):
    """Each degenerate kind alone (zero-length, parallel, collinear overlapping, intersecting) at several scales."""
    rng = np.random.default_rng(KINDS.index(kind))
    a, b, c, d = random_pairs(rng, 4000)
    # random_pairs draws the kind per pair; keep the pairs it made of this kind (same draw as inside).
    kinds = np.random.default_rng(KINDS.index(kind))
    kinds.uniform(-1.0, 1.0, (4, 4000, 3))
    mask = kinds.integers(0, len(KINDS), 4000) == KINDS.index(kind)
    a, b, c, d = a[mask], b[mask], c[mask], d[mask]
    assert a.shape[0] > 200
    got, s, t = sk.segment_distances(a, b, c, d)
    exact = exact_distances(a, b, c, d)
    scale = problem_scale(a, b, c, d)
    np.testing.assert_array_less(np.abs(got - exact), 1e-13 * scale)
    if kind == "identical":  # exactly 0, and the kernel finds 0 to rounding
        assert (exact == 0.0).any()


def test_agrees_with_scipy(pairs):
    """L-BFGS-B on the bounded program (16): the closed form is never worse, and the solver reaches it."""
    a, b, c, d = (x[:300] for x in pairs)
    got, _, _ = sk.segment_distances(a, b, c, d)
    scale = problem_scale(a, b, c, d)
    for i in range(a.shape[0]):
        best = scipy_distance_sq(a[i], b[i], c[i], d[i], got[i] ** 2, 1e-8 * scale[i] ** 2)
        assert got[i] ** 2 <= best + 1e-12 * scale[i] ** 2
        assert best - got[i] ** 2 <= 1e-8 * scale[i] ** 2


def test_agrees_with_brute_force_grid(pairs):
    a, b, c, d = (x[:600] for x in pairs)
    got, _, _ = sk.segment_distances(a, b, c, d)
    scale = problem_scale(a, b, c, d)
    grid = grid_distance_sq(a, b, c, d)
    np.testing.assert_array_less(got**2 - grid, 1e-12 * scale**2)  # never worse than a grid point
    np.testing.assert_array_less(np.sqrt(grid) - got, 1e-4 * scale)  # the refined grid gets close


def test_nan_propagates():
    a = np.zeros((3, 3))
    b = np.ones((3, 3))
    c = np.array([[np.nan, 0, 0], [0, np.inf, 0], [0, 0, 2.0]])
    got, _, _ = sk.segment_distances(a, b, c, c + 1.0)
    assert np.isnan(got[:2]).all() and np.isfinite(got[2])


def test_overestimate_stays_under_the_shape_bounds_rounding_margin():
    """The ground-truth gate subtracts ``_ROUNDING`` (1e-6 m) from every bound: the kernel's excess over the exact
    distance must stay below it for features of up to 1.5 m (the longest are ~1 m), near-parallel ones included."""
    from envs.shape_bounds import _ROUNDING

    rng = np.random.default_rng(5)
    n = 3000
    a = rng.uniform(-2, 2, (n, 3))
    u = rng.normal(size=(n, 3))
    u *= rng.uniform(0.01, 1.5, (n, 1)) / np.linalg.norm(u, axis=1, keepdims=True)
    b = a + u
    normal = np.cross(u, rng.normal(size=(n, 3)))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tilt = 10.0 ** rng.uniform(-10, -3, (n, 1))  # sin of the angle between the features: 1e-10 .. 1e-3
    c = a + rng.uniform(-1, 1, (n, 1)) * u + rng.uniform(0, 0.5, (n, 1)) * normal
    d = c + rng.uniform(0.2, 1.5, (n, 1)) * (u / np.linalg.norm(u, axis=1, keepdims=True) + tilt * normal)
    got, _, _ = sk.segment_distances(a, b, c, d)
    excess = got - exact_distances(a, b, c, d)
    assert excess.max() < _ROUNDING / 2 and excess.min() > -1e-14


def test_cache_follows_edits_of_a_callee_in_another_file(tmp_path):
    """A kernel cached with ``njit_cached(depends=...)`` loads from the disk cache when nothing changed and
    recompiles after its callee's file is edited (plain ``cache=True`` would load the stale code)."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    helper = pkg / "helper.py"
    helper.write_text("from numba import njit\n\n@njit(inline='always')\ndef value():\n    return 1.0\n")
    (pkg / "caller.py").write_text(textwrap.dedent("""
        from numba import types
        from cbf_gym.kernels.cache import njit_cached
        from pkg import helper

        @njit_cached(types.float64(), depends=(helper,))
        def kernel():
            return helper.value()
        """))
    code = "from pkg import caller; print(caller.kernel(), sum(caller.kernel.stats.cache_hits.values()))"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join([str(tmp_path), ROOT])}

    def run() -> tuple[float, int]:
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        value, hits = out.stdout.split()
        return float(value), int(hits)

    assert run() == (1.0, 0)  # compiled
    assert run() == (1.0, 1)  # loaded from the cache
    helper.write_text(helper.read_text().replace("return 1.0", "return 2.0"))
    assert run() == (2.0, 0)  # the edit recompiled the caller
