"""The compiled nominal controller (``cbf_gym.kernels.nominal``) against numpy's and a least-squares oracle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cbf_gym.config import NominalConfig, RobotConfig
from cbf_gym.core import se3
from cbf_gym.core.kinematics import MobileManipulator
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.nominal import BOUND_SLACK, nominal_action, pose_error
from cbf_gym.kernels import nominal as kernel

ROBOT = RobotConfig()
LIMITS = ROBOT.action_limits
NOMINAL = NominalConfig()


@pytest.fixture(scope="module")
def model() -> MobileManipulator:
    return MobileManipulator(ROBOT)


def _states(model, rng, n: int, near_limits: bool = False):
    lim = ROBOT.arm_position_limits
    for _ in range(n):
        arm = rng.uniform(-lim, lim) * (rng.uniform(0.99, 1.0, 7) if near_limits else 0.8)
        yield model.forward(np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi, 1), arm]))


def _targets(state, rng):
    """Targets at random, at the flange (the identity error), just off it, and a half turn away."""
    ee = state.ee_pose
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec(np.pi * rng.normal(size=3) / 1.7320508).as_matrix()  # ~pi, any axis
    off = np.eye(4)
    off[:3, :3] = Rotation.from_rotvec(1e-6 * rng.normal(size=3)).as_matrix()
    off[:3, 3] = 1e-7 * rng.normal(size=3)
    flip = np.eye(4)
    flip[:3, :3] = Rotation.from_rotvec([0.0, np.pi - 1e-9, 0.0]).as_matrix()
    return [se3.se3_exp(rng.normal(size=6) * [1, 1, 1, 1.5, 1.5, 1.5]), ee.copy(), ee @ off, ee @ turn, ee @ flip]


def test_the_constants_are_the_references():
    assert kernel._SMALL_ANGLE == se3.SMALL_ANGLE


@pytest.mark.parametrize("near_limits", [False, True])
def test_the_kernel_is_numpys_nominal_controller(model, near_limits):
    """Random states and targets (the identity, a half turn), without and with the one-step bounds, joints
    inside their range or at its edge (where the clamping loop works): the action to 1e-12 rad/s."""
    rng = np.random.default_rng(3 + near_limits)
    clamped = 0
    for state in _states(model, rng, 60, near_limits):
        for target in _targets(state, rng):
            for dt in (None, 0.1):
                expected = nominal_action(state, target, ROBOT, NOMINAL, dt=dt, compiled=False)
                got = nominal_action(state, target, ROBOT, NOMINAL, dt=dt)
                np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
                if dt is not None:
                    lower, upper = action_bounds(state.q[3:], dt, ROBOT)
                    assert np.all(got >= lower - BOUND_SLACK * LIMITS) and np.all(got <= upper + BOUND_SLACK * LIMITS)
                    clamped += not np.allclose(got, nominal_action(state, target, ROBOT, NOMINAL))
    if near_limits:  # the bounds changed the action often enough to test the loop
        assert clamped >= 10


def test_the_kernel_is_the_damped_least_squares_solution(model):
    """Without bounds: nu = L y / max(1, max |L y| / L) with y the least-squares solution of
    [S J L; lambda I] y = [S K_s e; 0] (scipy's general solver), e the pose error."""
    from scipy.linalg import lstsq

    rng = np.random.default_rng(5)
    cfg = NominalConfig(k_s=1.3, damping=0.2, orientation_weight=0.6)
    for state in _states(model, rng, 40):
        for target in _targets(state, rng)[:3]:
            weight = np.array([1, 1, 1, *[cfg.orientation_weight] * 3])
            a = np.vstack([weight[:, None] * state.ee_jacobian * LIMITS, cfg.damping * np.eye(LIMITS.size)])
            b = np.concatenate([weight * cfg.k_s * pose_error(state, target), np.zeros(LIMITS.size)])
            nu = LIMITS * lstsq(a, b)[0]
            nu = nu / max(1.0, np.max(np.abs(nu) / LIMITS))
            np.testing.assert_allclose(nominal_action(state, target, ROBOT, cfg), nu, rtol=0, atol=1e-9)


def test_a_joint_at_its_bound_by_rounding_is_not_clamped(model):
    """The uniform scaling leaves the fastest joint at its speed limit to an ulp; with bounds equal to the
    speed limits the action is the unbounded one, in both implementations."""
    rng = np.random.default_rng(8)
    seen = 0
    for state in _states(model, rng, 40):
        target = se3.se3_exp(rng.normal(size=6) * 3)
        free = nominal_action(state, target, ROBOT, NOMINAL, compiled=False)
        lower, upper = action_bounds(state.q[3:], 0.1, ROBOT)
        if not (np.any(np.isclose(np.abs(free), LIMITS, rtol=1e-15, atol=0))
                and np.allclose(lower, -LIMITS) and np.allclose(upper, LIMITS)):
            continue
        seen += 1
        for compiled in (False, True):
            np.testing.assert_allclose(nominal_action(state, target, ROBOT, NOMINAL, dt=0.1, compiled=compiled),
                                       free, rtol=0, atol=1e-12)
    assert seen >= 5


def test_without_damping_the_numpy_code_runs(model):
    """Damping 0 (allowed) leaves the 6 x 6 system possibly singular, which the kernel's Cholesky does not
    take: the numpy code answers (the same action as compiled=False)."""
    cfg = NominalConfig(damping=0.0)
    state = next(_states(model, np.random.default_rng(9), 1))
    target = se3.se3_exp(np.array([0.3, -0.2, 0.1, 0.2, 0.1, -0.3]))
    np.testing.assert_array_equal(nominal_action(state, target, ROBOT, cfg),
                                  nominal_action(state, target, ROBOT, cfg, compiled=False))
