"""SO(3)/SE(3) maps against independent references (scipy's Rotation and matrix exp/log)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from cbf_gym.core.se3 import (adjoint, hat, matrix_to_rotvec, pose_from_rotvec_position, rotvec_to_matrix, se3_exp,
                         se3_hat, se3_inverse, se3_log, se3_vee, vee)

RNG = np.random.default_rng(7)


def _unit(n: int) -> np.ndarray:
    v = RNG.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


#: Rotation angles covering the identity, the series threshold and the half turn.
ANGLES = [0.0, 1e-12, 1e-8, 5e-5, 1e-4, 2e-4, 1e-3, 0.1, 1.0, 2.5, np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9]


def test_hat_is_cross_product_and_vee_inverts_it() -> None:
    w, x = RNG.normal(size=(20, 3)), RNG.normal(size=(20, 3))
    np.testing.assert_allclose((hat(w) @ x[..., None])[..., 0], np.cross(w, x), atol=1e-14)
    np.testing.assert_allclose(vee(hat(w)), w, atol=1e-15)
    xi = RNG.normal(size=(5, 6))
    np.testing.assert_allclose(se3_vee(se3_hat(xi)), xi, atol=1e-15)


def test_rotvec_to_matrix_matches_scipy() -> None:
    r = _unit(500) * RNG.uniform(0, np.pi, (500, 1))
    np.testing.assert_allclose(rotvec_to_matrix(r), Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    for angle in ANGLES:
        rv = angle * _unit(1)[0]
        np.testing.assert_allclose(rotvec_to_matrix(rv), Rotation.from_rotvec(rv).as_matrix(), atol=1e-15)


@pytest.mark.parametrize("angle", ANGLES)
def test_matrix_to_rotvec_round_trip(angle: float) -> None:
    for axis in _unit(20):
        rv = angle * axis
        back = matrix_to_rotvec(Rotation.from_rotvec(rv).as_matrix())
        if angle > np.pi - 1e-5:  # r and -r are the same half turn (to within 1e-5 rad)
            back = back if np.dot(back, rv) > 0 else -back
        np.testing.assert_allclose(back, rv, atol=1e-12)


def test_matrix_to_rotvec_exact_half_turns() -> None:
    for axis in list(np.eye(3)) + list(_unit(10)):
        R = 2.0 * np.outer(axis, axis) - np.eye(3)  # rotation by pi about axis
        back = matrix_to_rotvec(R)
        assert np.isclose(np.linalg.norm(back), np.pi, atol=1e-12)
        np.testing.assert_allclose(np.abs(back / np.pi), np.abs(axis), atol=1e-12)
        np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), R, atol=1e-14)


def test_se3_exp_matches_matrix_exponential() -> None:
    for angle in ANGLES:
        xi = np.concatenate([RNG.normal(size=3), angle * _unit(1)[0]])
        np.testing.assert_allclose(se3_exp(xi), expm(se3_hat(xi)), atol=1e-12)


@pytest.mark.parametrize("angle", ANGLES)
def test_se3_log_inverts_exp(angle: float) -> None:
    for axis in _unit(10):
        xi = np.concatenate([RNG.normal(size=3) * 3.0, angle * axis])
        T = se3_exp(xi)
        back = se3_log(T)
        np.testing.assert_allclose(se3_exp(back), T, atol=1e-12)
        if angle < np.pi - 1e-5:  # the twist itself is unique below a half turn
            np.testing.assert_allclose(back, xi, atol=1e-10)


def test_se3_log_matches_matrix_logarithm() -> None:
    for angle in [0.3, 1.0, 2.0, 3.0]:
        xi = np.concatenate([RNG.normal(size=3), angle * _unit(1)[0]])
        T = expm(se3_hat(xi))
        np.testing.assert_allclose(se3_log(T), se3_vee(np.real(logm(T))), atol=1e-9)


def test_batched_shapes() -> None:
    xi = RNG.normal(size=(4, 3, 6))
    T = se3_exp(xi)
    assert T.shape == (4, 3, 4, 4)
    assert se3_log(T).shape == (4, 3, 6)
    assert adjoint(T).shape == (4, 3, 6, 6)
    np.testing.assert_allclose(se3_exp(xi[2, 1]), T[2, 1], atol=1e-15)


def test_inverse_and_pose_from_rotvec_position() -> None:
    rv, p = RNG.normal(size=3), RNG.normal(size=3)
    T = pose_from_rotvec_position(rv, p)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(rv).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], p)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    np.testing.assert_allclose(se3_inverse(T), np.linalg.inv(T), atol=1e-14)


def test_adjoint_transports_twists() -> None:
    r""":math:`T \exp(\hat\xi) T^{-1} = \exp(\widehat{\mathrm{Ad}_T \xi})` for (v, omega) twists."""
    T = se3_exp(RNG.normal(size=6))
    xi = RNG.normal(size=6) * 0.5
    np.testing.assert_allclose(T @ se3_exp(xi) @ np.linalg.inv(T), se3_exp(adjoint(T) @ xi), atol=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises_naming_the_argument(bad: float) -> None:
    with pytest.raises(ValueError, match="rotvec"):
        rotvec_to_matrix([0.0, bad, 0.0])
    with pytest.raises(ValueError, match="xi"):
        se3_exp([0, 0, 0, 0, 0, bad])
    T = np.eye(4)
    T[0, 3] = bad
    with pytest.raises(ValueError, match="T"):
        se3_log(T)
    with pytest.raises(ValueError, match="position"):
        pose_from_rotvec_position(np.zeros(3), [bad, 0, 0])


def test_wrong_shapes_raise() -> None:
    with pytest.raises(ValueError, match="w"):
        hat(np.zeros(4))
    with pytest.raises(ValueError, match="R"):
        matrix_to_rotvec(np.eye(4))
    with pytest.raises(ValueError, match="xi"):
        se3_exp(np.zeros(5))
    with pytest.raises(ValueError, match="T"):
        adjoint(np.eye(3))


def test_matrix_to_rotvec_of_one_matrix_equals_the_batched_path():
    # The single-matrix path is scalar arithmetic; it must give the batched path's bits.
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(600, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 200), rng.uniform(0, 1e-5, 200), np.pi - rng.uniform(0, 1e-6, 200)])
    R = rotvec_to_matrix(axes * angles[:, None])
    batched = matrix_to_rotvec(R)
    for k in range(len(R)):
        np.testing.assert_array_equal(matrix_to_rotvec(R[k]), batched[k])
