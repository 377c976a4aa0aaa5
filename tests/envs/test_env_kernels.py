"""The env's compiled measurement and observation (``object_distances``, ``_observations``) against numpy.

``mobile_cbf_v0.parallel_env(compiled=False)`` measures with
:func:`cbf_gym.core.geometry.segment_distance` and observes with
``_observe_numpy``, the readable reference. The distance kernel does the
reference's operations in its order, so where numpy's 3-vector dot fuses
multiply-adds (``tests/kernels/test_kernels.py``) the two agree bit for bit; the
observation kernel sums in its own order in float64, and the float32
observations agree bit for bit on the episodes here, and to float32
rounding in general.
"""

from __future__ import annotations

import numpy as np
import pytest

from cbf_gym.kernels import robot as rk
from cbf_gym.core import kinematics
from cbf_gym.config import RobotConfig
from cbf_gym.core.kinematics import MobileManipulator
from envs.mobile_cbf_v0 import _object_distances_numpy, parallel_env
from shields import ParallelSafetyShield

ROBOT = RobotConfig()
MODEL = MobileManipulator(ROBOT)
LIMITS = ROBOT.action_limits


def _numpy_dot_is_fused() -> bool:
    x, y = np.array([1.0, 1.0 + 2.0**-30, 0.0]), np.array([-1.0, 1.0 - 2.0**-30, 0.0])
    return float(np.vecdot(x, y)) == -(2.0**-60)


FUSED = _numpy_dot_is_fused()


def _same(got: np.ndarray, want: np.ndarray, rtol: float = 1e-12) -> None:
    assert got.shape == want.shape and got.dtype == want.dtype
    if FUSED:
        np.testing.assert_array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol)


def _keypoints(rng: np.random.Generator, n: int) -> np.ndarray:
    q = np.concatenate([rng.uniform(-2, 2, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1)),
                        rng.uniform(-1, 1, (n, 7)) * ROBOT.arm_position_limits], axis=1)
    return np.stack([MODEL.forward(x).keypoints for x in q])


def _degenerate_segments(rng: np.random.Generator, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Random segments near the robots plus zero-length ones, ones parallel to and touching robot segments."""
    c = rng.uniform(-2.5, 2.5, (30, 3))
    d = c + rng.normal(size=(30, 3)) * rng.choice([0.0, 0.05, 0.5], (30, 1))  # some of zero length
    kp = keypoints[0]
    a, b = kp[kinematics.SEGMENT_ENDPOINTS[:, 0]], kp[kinematics.SEGMENT_ENDPOINTS[:, 1]]
    offset = np.array([0.0, 0.0, 0.2])
    c = np.concatenate([c, a + offset, a, 0.5 * (a + b)])  # parallel copies, touching endpoints, midpoints
    d = np.concatenate([d, b + offset, a - 0.3 * (b - a), 0.5 * (a + b) + rng.normal(size=a.shape)])
    return c, d


def test_constants_match_the_kinematics_module() -> None:
    np.testing.assert_array_equal(rk.SEGMENT_ENDPOINTS, kinematics.SEGMENT_ENDPOINTS)
    np.testing.assert_array_equal(rk.OBJECT_SEGMENTS, kinematics.OBJECT_SEGMENTS)
    from cbf_gym.core import geometry
    assert (rk.ZERO_LENGTH_SQ, rk.PARALLEL_SIN_SQ) == (geometry.ZERO_LENGTH_SQ, geometry.PARALLEL_SIN_SQ)


def test_object_distances_match_segment_distance() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        keypoints = _keypoints(rng, int(rng.integers(1, 4)))
        c, d = _degenerate_segments(rng, keypoints)
        got = rk.object_distances(keypoints, c, d)
        want = _object_distances_numpy(keypoints, c, d)
        _same(got, want)
        # Brute force: every segment pair through the checked public function, then the objects' minima.
        brute = np.array([[min(float(kinematics_distance(k, j, c, d)) for j in np.flatnonzero(
            kinematics.SEGMENT_OBJECT == i)) for i in range(4)] for k in keypoints])
        np.testing.assert_allclose(got, brute, rtol=0, atol=1e-12)
    assert (rk.object_distances(keypoints, c[:1], d[:1]) > 0).all()


def test_object_distances_match_an_exact_brute_force() -> None:
    """Every (robot segment, obstacle segment) pair's exact minimum (rational arithmetic, ``tests/oracles.py``),
    then the minimum over obstacles and each object's member segments: independent of the numpy twin."""
    from tests.oracles import exact_distances

    rng = np.random.default_rng(8)
    for _ in range(3):
        keypoints = _keypoints(rng, 2)
        c, d = _degenerate_segments(rng, keypoints)
        got = rk.object_distances(keypoints, c, d)
        a_idx, b_idx = kinematics.SEGMENT_ENDPOINTS[:, 0], kinematics.SEGMENT_ENDPOINTS[:, 1]
        for r, kp in enumerate(keypoints):
            j, n = np.meshgrid(np.arange(7), np.arange(len(c)), indexing="ij")
            exact = exact_distances(kp[a_idx[j.ravel()]], kp[b_idx[j.ravel()]], c[n.ravel()], d[n.ravel()])
            per_segment = exact.reshape(7, len(c)).min(axis=1)
            want = [per_segment[kinematics.SEGMENT_OBJECT == i].min() for i in range(4)]
            np.testing.assert_allclose(got[r], want, rtol=0, atol=1e-13)


def test_object_distances_skip_no_pair_that_wins() -> None:
    """Far segments (the kernel bounds them by their midpoints and skips them) among near ones, in every
    order, and segments just beyond a minimum (ties within the slack): the minima are numpy's over every
    pair, bit for bit where numpy's dot is not fused."""
    rng = np.random.default_rng(12)
    for trial in range(20):
        keypoints = _keypoints(rng, 2)
        near_c, near_d = _degenerate_segments(rng, keypoints)
        direction = rng.normal(size=(40, 3))
        far_c = direction / np.linalg.norm(direction, axis=1)[:, None] * rng.uniform(3, 40, (40, 1))
        far_d = far_c + rng.normal(size=(40, 3)) * rng.uniform(0, 3, (40, 1))  # long ones reach back in
        want = _object_distances_numpy(keypoints, near_c, near_d)
        # a copy of each nearest segment moved out by a hair (1e-12 m to 1e-6 m): never the minimum's loss
        shifted_c = near_c + rng.choice([1e-12, 1e-9, 1e-6], (len(near_c), 1)) * np.array([0.0, 0.0, 1.0])
        c = np.concatenate([far_c, near_c, shifted_c])
        d = np.concatenate([far_d, near_d, near_d + (shifted_c - near_c)])
        order = rng.permutation(len(c)) if trial % 2 else np.arange(len(c))
        got = rk.object_distances(keypoints, c[order], d[order])
        _same(got, _object_distances_numpy(keypoints, c[order], d[order]))
        assert (got <= want).all()
        only_far = rk.object_distances(keypoints, far_c, far_d)
        _same(only_far, _object_distances_numpy(keypoints, far_c, far_d))


def kinematics_distance(keypoints: np.ndarray, segment: int, c: np.ndarray, d: np.ndarray) -> float:
    from cbf_gym.core.geometry import segment_distance
    a, b = keypoints[kinematics.SEGMENT_ENDPOINTS[segment]]
    return min(float(segment_distance(a, b, cc, dd).distance) for cc, dd in zip(c, d))


def test_object_distances_without_obstacles_and_with_nan() -> None:
    keypoints = _keypoints(np.random.default_rng(1), 2)
    empty = np.zeros((0, 3))
    np.testing.assert_array_equal(rk.object_distances(keypoints, empty, empty), np.full((2, 4), np.inf))
    np.testing.assert_array_equal(_object_distances_numpy(keypoints, empty, empty), np.full((2, 4), np.inf))
    c, d = np.array([[0.0, 0.0, 1.0], [np.nan, 0.0, 0.0]]), np.array([[1.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    assert np.isnan(rk.object_distances(keypoints, c, d)).all()  # NaN wins the minimum, as in numpy
    assert np.isnan(_object_distances_numpy(keypoints, c, d)).all()
    for bad in (np.inf, -np.inf, np.nan):  # after a near segment (the pruning's bound is on): as numpy
        c, d = np.array([[0.0, 0.0, 1.0], [bad, 0.0, 0.0]]), np.array([[1.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
        np.testing.assert_array_equal(rk.object_distances(keypoints, c, d), _object_distances_numpy(keypoints, c, d))


def _episode(compiled: bool, scenario: str, seed: int, shield: bool, steps: int, **kwargs) -> list:
    env = parallel_env(scenario=scenario, compiled=compiled, **kwargs)
    run = ParallelSafetyShield(env, mode="threat") if shield else env
    rng = np.random.default_rng(seed)
    obs, infos = run.reset(seed=seed)
    trace = [(obs, {a: i["distances"] for a, i in infos.items()}, env.state())]
    for _ in range(steps):
        if not run.agents:
            break
        obs, rew, term, trunc, infos = run.step({a: rng.uniform(-1.1, 1.1, 11) * LIMITS for a in run.agents})
        trace.append((obs, {a: (i["distances"], i["min_distance"], i["cost"], i["collision"]) for a, i in
                            infos.items()}, rew, term, trunc, env.state()))
    env.close()
    return trace


def _compare(a, b, path=()) -> None:
    if isinstance(a, dict):
        assert list(a) == list(b), path
        for k in a:
            _compare(a[k], b[k], path + (k,))
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _compare(x, y, path + (i,))
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path
        if FUSED:
            np.testing.assert_array_equal(a, b, err_msg=str(path))
        else:  # float32 observations: one rounding of float32 apart
            np.testing.assert_allclose(a, b, rtol=2e-7, atol=1e-7, err_msg=str(path))
    elif isinstance(a, float) and not FUSED:
        assert a == pytest.approx(b, rel=1e-12, abs=1e-12), path
    else:
        assert a == b, path


@pytest.mark.parametrize("scenario, seed, shield, kwargs", [
    ("paper", 0, False, {}),
    ("paper", 1, True, {}),
    ("random", 2, True, {"scenario_seeds": [3, 11]}),
    ("random", 3, False, {"scenario_seeds": [5], "n_robots": 3}),  # two other robots in each observation
], ids=["paper", "paper-shield", "random-shield", "three-robots"])
def test_compiled_env_matches_the_numpy_reference(scenario, seed, shield, kwargs) -> None:
    compiled = _episode(True, scenario, seed, shield, 60, **kwargs)
    reference = _episode(False, scenario, seed, shield, 60, **kwargs)
    _compare(compiled, reference)


def test_observations_are_independent_arrays() -> None:
    env = parallel_env()
    obs, _ = env.reset(seed=0)
    a, b = obs["robot_0"], obs["robot_1"]
    assert not np.shares_memory(a, b)
    before = env.state().copy()
    a[:] = 123.0
    np.testing.assert_array_equal(env.state(), before)  # the env's own copy is untouched
    assert env.observation_space("robot_0").contains(b)
    env.close()


def test_same_seed_same_episode() -> None:
    _compare(_episode(True, "paper", 5, True, 40), _episode(True, "paper", 5, True, 40))
