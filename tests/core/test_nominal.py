"""The nominal controller (eqs. 5-7): limits, direction, and the paper's two reaching tasks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cbf_gym.config import NominalConfig, RobotConfig
from cbf_gym.core.kinematics import MobileManipulator, integrate
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.nominal import goal_distance, nominal_action, pose_error, target_pose
from cbf_gym.core.se3 import se3_exp

ROBOT = RobotConfig()
LIMITS = ROBOT.action_limits
DT = 0.1  # spec: control period
#: Damping 0.1 in the limit-normalised Jacobian (see nominal.py); the config's 1e-3
#: chatters around the straight-arm singularity on robot 0's task.
NOMINAL = NominalConfig(damping=0.1)
RNG = np.random.default_rng(11)

#: The paper's scenario (spec section 2): start (x, y, theta), target [rotvec | position].
PAPER_TASKS = {
    "robot_0": ((-3.0, -3.0, np.pi / 2), [0, 0.97, 0, 3.68, 3, 1]),
    "robot_1": ((3.0, 3.0, -np.pi / 2), [0, 0.97, 0, -2.32, -3, 1]),
}


@pytest.fixture(scope="module")
def model() -> MobileManipulator:
    return MobileManipulator(ROBOT)


def _random_state(model: MobileManipulator):
    lim = ROBOT.arm_position_limits
    q = np.concatenate([RNG.uniform(-3, 3, 2), RNG.uniform(-np.pi, np.pi, 1), RNG.uniform(-lim, lim) * 0.8])
    return model.forward(q)


def test_target_pose_from_rotvec_and_position() -> None:
    T = target_pose([0, 0.97, 0, 3.68, 3, 1])
    c, s = np.cos(0.97), np.sin(0.97)
    np.testing.assert_allclose(T[:3, :3], [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)  # about y
    np.testing.assert_allclose(T[:3, 3], [3.68, 3, 1])
    with pytest.raises(ValueError, match="target6"):
        target_pose([0, 0, 0, 1, 2])
    with pytest.raises(ValueError, match="target6"):
        target_pose([0, np.nan, 0, 1, 2, 3])


def test_zero_action_at_the_target(model: MobileManipulator) -> None:
    st = _random_state(model)
    nu = nominal_action(st, st.ee_pose, ROBOT, NOMINAL)
    np.testing.assert_allclose(nu, 0.0, atol=1e-12)
    assert goal_distance(st, st.ee_pose) == 0.0


def test_small_error_is_tracked_exactly(model: MobileManipulator) -> None:
    """Unsaturated and away from singularities, J_e nu = K_s log(a^-1 a_d) (eqs. 5-7)."""
    st = _random_state(model)
    twist = np.array([0.01, -0.02, 0.015, 0.01, 0.02, -0.01])
    target = st.ee_pose @ se3_exp(twist)
    np.testing.assert_allclose(pose_error(st, target), twist, atol=1e-12)
    cfg = NominalConfig(k_s=0.5, damping=1e-4)
    nu = nominal_action(st, target, ROBOT, cfg)
    assert np.all(np.abs(nu) < LIMITS)
    np.testing.assert_allclose(st.ee_jacobian @ nu, 0.5 * twist, atol=1e-6)


def test_saturation_keeps_the_direction(model: MobileManipulator) -> None:
    """A far target saturates one component exactly; a tiny gain (eq. 7 is linear in s) gives the
    same direction unscaled."""
    for _ in range(10):
        st = _random_state(model)
        target = target_pose(np.concatenate([Rotation.random(random_state=RNG.integers(1 << 30)).as_rotvec(),
                                             RNG.uniform(-5, 5, 3)]))
        nu = nominal_action(st, target, ROBOT, NOMINAL)
        assert np.max(np.abs(nu) / LIMITS) == pytest.approx(1.0)
        slow = nominal_action(st, target, ROBOT, NominalConfig(k_s=1e-4, damping=NOMINAL.damping))
        assert np.max(np.abs(slow) / LIMITS) < 1.0
        np.testing.assert_allclose(nu, slow / np.max(np.abs(slow) / LIMITS), atol=1e-9)


def test_action_respects_position_bounds_given_dt(model: MobileManipulator) -> None:
    lim = ROBOT.arm_position_limits
    for _ in range(20):
        q = np.concatenate([RNG.uniform(-3, 3, 2), RNG.uniform(-np.pi, np.pi, 1), lim * RNG.choice([-1, 1], 7)])
        q[3:] -= np.sign(q[3:]) * RNG.uniform(0, 0.05, 7)  # at or near the limits
        st = model.forward(q)
        target = target_pose(np.concatenate([RNG.normal(size=3), RNG.uniform(-3, 3, 2), [1.0]]))
        nu = nominal_action(st, target, ROBOT, NOMINAL, dt=DT)
        lower, upper = action_bounds(q[3:], DT, ROBOT)
        assert np.all(nu >= lower - 1e-12) and np.all(nu <= upper + 1e-12)


def test_bad_target_raises(model: MobileManipulator) -> None:
    st = model.forward(np.zeros(10))
    with pytest.raises(ValueError, match="target"):
        nominal_action(st, np.eye(3), ROBOT, NOMINAL)
    bad = np.eye(4)
    bad[0, 3] = np.inf
    with pytest.raises(ValueError, match="target"):
        nominal_action(st, bad, ROBOT, NOMINAL)


def _reach(model: MobileManipulator, start, target6, dt_arg: float | None, max_steps: int = 300) -> int | None:
    q = np.zeros(10)
    q[:3] = start  # arm at rest, all zeros (straight up, singular)
    target = target_pose(target6)
    for step in range(max_steps + 1):
        st = model.forward(q)
        if goal_distance(st, target) < 0.05:  # spec: success radius
            return step
        nu = nominal_action(st, target, ROBOT, NOMINAL, dt=dt_arg)
        assert np.all(np.abs(nu) <= LIMITS + 1e-12)
        q = integrate(q, nu, DT, ROBOT)
    return None


@pytest.mark.parametrize("name", sorted(PAPER_TASKS))
@pytest.mark.parametrize("dt_arg", [None, DT])
def test_paper_tasks_reach_the_target(model: MobileManipulator, name: str, dt_arg: float | None) -> None:
    start, target6 = PAPER_TASKS[name]
    steps = _reach(model, start, target6, dt_arg)
    print(f"{name} (dt={dt_arg}): within 0.05 m after {steps} steps")
    assert steps is not None and steps < 300
