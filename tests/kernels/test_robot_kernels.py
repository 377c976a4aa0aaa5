"""The compiled forward kinematics (:mod:`cbf_gym.kernels.robot`) against the numpy reference.

``MobileManipulator(compiled=False)`` is the reference; the kernel sums in
its own order, so the two agree to rounding (1e-12, scaled by the platform's
distance from the origin), not bit for bit. ``tests/core/test_kinematics.py`` runs
its PyBullet and finite-difference checks on both.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from cbf_gym.kernels import robot as rk
from cbf_gym.core import kinematics as kin
from cbf_gym.config import RobotConfig
from cbf_gym.core.kinematics import MobileManipulator

CFG = RobotConfig()
LIMITS = CFG.arm_position_limits
FIELDS = ("q", "keypoints", "keypoint_jacobians", "ee_pose", "ee_jacobian", "ee_position_jacobian")


def _configurations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random q, then the corner cases: arm joints at their limits (every sign pattern drawn), headings at
    +-pi and 0, a platform far from the origin, joints beyond their limits (forward does not clip)."""
    q = np.concatenate([rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1)),
                        rng.uniform(-LIMITS, LIMITS, (n, 7))], axis=1)
    at_limits = q[: n // 2].copy()
    at_limits[:, 3:] = rng.choice([-1.0, 1.0], (n // 2, 7)) * LIMITS
    at_limits[:, 2] = rng.choice([-np.pi, 0.0, np.pi, np.nextafter(np.pi, 0)], n // 2)
    special = np.zeros((6, 10))
    special[1, 3:] = LIMITS
    special[2, 3:] = -LIMITS
    special[3, :3] = [999.0, -999.0, 3.0]  # near the planar range of the URDF
    special[4, 3:] = 2.0 * LIMITS  # beyond the limits
    special[5, 2] = 1e3  # a heading many turns around
    return np.concatenate([q, at_limits, special])


def _assert_close(model: MobileManipulator, reference: MobileManipulator, qs: np.ndarray) -> float:
    worst = 0.0
    for q in qs:
        got, want = model.forward(q), reference.forward(q)
        scale = 1.0 + np.abs(q[:2]).max()  # positions (and their rounding) grow with the distance from the origin
        for name in FIELDS:
            a, b = getattr(got, name), getattr(want, name)
            assert a.shape == b.shape and a.dtype == b.dtype == np.float64, name
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale, err_msg=f"{name} at q={q}")
            worst = max(worst, float(np.abs(a - b).max()) / scale)
    return worst


def test_constants_match_the_reference_module() -> None:
    assert (rk.N_Q, rk.N_NU, rk.N_KEYPOINTS) == (kin.N_Q, kin.N_NU, kin.N_KEYPOINTS)
    np.testing.assert_array_equal(rk.KEYPOINT_DEPENDS_ON, kin._KEYPOINT_DEPENDS_ON)
    # Keypoints 4-7 are the origins of arm joints 2, 4, 6 (q indices 4, 6, 8, frames 4, 6, 8) and the flange.
    assert tuple(rk.KEYPOINT_FRAMES) == (4, 6, 8, kin.N_Q)
    assert kin.KEYPOINT_NAMES[4:] == ("joint2", "joint4", "joint6", "flange")


def test_kernel_matches_numpy_reference_on_random_configurations() -> None:
    model, reference = MobileManipulator(CFG), MobileManipulator(CFG, compiled=False)
    assert model.compiled and not reference.compiled
    worst = _assert_close(model, reference, _configurations(np.random.default_rng(7), 400))
    assert worst < 1e-12


@pytest.mark.parametrize("cfg", [RobotConfig(flange_offset=0.1),
                                 RobotConfig(platform_length=1.1, platform_width=0.5, platform_height=0.45)],
                         ids=["flange", "platform"])
def test_kernel_follows_the_model_geometry(cfg: RobotConfig) -> None:
    """The kernel takes the chain and corners of its model, not those of the default config."""
    model, reference = MobileManipulator(cfg), MobileManipulator(cfg, compiled=False)
    _assert_close(model, reference, _configurations(np.random.default_rng(3), 40))
    default = MobileManipulator(CFG).forward(np.zeros(10))
    assert not np.allclose(model.forward(np.zeros(10)).keypoints, default.keypoints)


def test_exact_zeros_and_structure() -> None:
    """Columns of joints after a keypoint are exactly zero, the frame's bottom row is exact, and the flange's
    position Jacobian is the flange keypoint's (the same array)."""
    model = MobileManipulator(CFG)
    for q in _configurations(np.random.default_rng(11), 20):
        st = model.forward(q)
        for k, last in enumerate(kin._KEYPOINT_DEPENDS_ON):
            # q column j feeds nu columns j + 1 for arm joints (j >= 3), the wheel columns 0-3 otherwise.
            np.testing.assert_array_equal(st.keypoint_jacobians[k, :, last + 2:], 0.0)
        np.testing.assert_array_equal(st.ee_pose[3], [0.0, 0.0, 0.0, 1.0])
        assert st.ee_position_jacobian.base is st.keypoint_jacobians or \
            np.shares_memory(st.ee_position_jacobian, st.keypoint_jacobians)
        np.testing.assert_array_equal(st.ee_position_jacobian, st.keypoint_jacobians[7])


def test_states_are_fresh_and_read_only() -> None:
    """Every call returns new read-only arrays (states are kept across steps), equal for equal q."""
    model = MobileManipulator(CFG)
    q = np.zeros(10)
    a, b = model.forward(q), model.forward(q)
    assert a == b
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert not x.flags.writeable and not np.shares_memory(x, y)
    q[0] = 1.0
    assert a.q[0] == 0.0


@pytest.mark.parametrize("compiled", [True, False])
def test_bad_input_raises_the_same_errors(compiled: bool) -> None:
    model = MobileManipulator(CFG, compiled=compiled)
    for bad, match in ((np.zeros(9), r"q must have shape \(10,\)"), (np.full(10, np.nan), "q contains NaN"),
                       (np.array([0.0] * 9 + [np.inf]), "q contains NaN or inf"), ([[0.0] * 10], "q must have")):
        with pytest.raises(ValueError, match=match):
            model.forward(bad)


def test_kernels_share_one_segment_distance_and_its_helpers():
    """The shield kernels, the robot kernels and the shape bounds call one compiled segment distance (and one
    ``_dot3``), and each caller's disk cache is keyed on its file too (``tests/kernels/test_segment_kernel.py``)."""
    from cbf_gym.kernels import rows as _kernels
    from cbf_gym.kernels import robot as _robot_kernels
    from cbf_gym.kernels import segment as _segment_kernel
    from envs import shape_bounds

    assert _kernels.segment_closest is _robot_kernels.segment_closest is _segment_kernel.segment_closest
    assert shape_bounds.segment_distance is _segment_kernel.segment_distance
    assert _kernels._dot3 is _robot_kernels._dot3 is _segment_kernel._dot3
    for kernel in (_kernels.pair_geometry, _kernels.with_margin, _kernels.step_pairs, _kernels.dcbf_rows,
                   _robot_kernels.object_distances,
                   shape_bounds._link_pair_bounds, shape_bounds._ordered_link_pairs):
        stamp = kernel._cache._impl.locator.get_source_stamp()
        assert hashlib.sha256(open(_segment_kernel.__file__, "rb").read()).digest() in stamp[1], kernel


def test_integrate_robots_matches_integrate() -> None:
    """The world's compiled kinematics step against :func:`cbf_gym.core.kinematics.integrate` (the numpy
    reference), robot by robot: random actions within the limits, arm joints pushed past their limits (the
    clip), headings at +-pi (the wrap) and actions without rotation (the straight-line limit)."""
    rng = np.random.default_rng(3)
    n = 300
    q = _configurations(rng, n)
    nu = rng.uniform(-1, 1, (q.shape[0], 11)) * CFG.action_limits
    nu[:20, :4] = rng.uniform(-1, 1, (20, 1)) * CFG.action_limits[:4]  # equal wheel speeds: no rotation
    nu[20:40, 4:] = np.sign(nu[20:40, 4:]) * CFG.action_limits[4:]  # full speed into the limits
    got = rk.integrate_robots(q, nu, 0.1, kin.mecanum_jacobian(CFG), LIMITS)
    want = np.stack([kin.integrate(qi, ni, 0.1, CFG) for qi, ni in zip(q, nu)])
    assert got.shape == want.shape == (q.shape[0], 10)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * (1.0 + np.abs(q[:, :2]).max()))
    assert np.all((got[:, 2] >= -np.pi) & (got[:, 2] < np.pi))
    assert np.array_equal(got[:, 3:], want[:, 3:])  # the arm: one addition and a clip, the same bits


@pytest.mark.parametrize("compiled", [True, False])
def test_forward_many_is_forward_row_by_row(compiled: bool) -> None:
    """The world's batched forward kinematics: every state bit for bit the one :meth:`forward` gives for its row
    (the compiled kernel runs :func:`~cbf_gym.kernels.robot.forward_kinematics` per row), read-only."""
    model = MobileManipulator(CFG, compiled=compiled)
    qs = _configurations(np.random.default_rng(9), 40)
    states = model.forward_many(qs)
    assert len(states) == len(qs)
    for q, state in zip(qs, states):
        want = model.forward(q)
        for name in FIELDS:
            got = getattr(state, name)
            np.testing.assert_array_equal(got, getattr(want, name), err_msg=name)
            assert not got.flags.writeable, name
    with pytest.raises(ValueError, match="shape"):
        model.forward_many(qs[:, :9])
    with pytest.raises(ValueError, match="finite"):
        model.forward_many(np.full((2, 10), np.nan))


@pytest.mark.parametrize("humans, robots", [(3, 1), (0, 2), (5, 0), (1, 3)])
def test_gather_segments_is_concatenate_then_take(humans, robots):
    rng = np.random.default_rng(humans + 10 * robots)
    human_points, human_velocity = rng.normal(size=(2, humans * 15, 3))
    robot_points, robot_velocity = rng.normal(size=(2, robots * 8, 3))
    rows = humans * 15 + robots * 8
    a, b = rng.integers(0, rows, (2, 40))
    got = rk.gather_segments(human_points, human_velocity, robot_points, robot_velocity, a, b)
    points, velocity = np.concatenate([human_points, robot_points]), np.concatenate([human_velocity, robot_velocity])
    for value, want in zip(got, (points.take(a, axis=0), points.take(b, axis=0), velocity.take(a, axis=0),
                                 velocity.take(b, axis=0))):
        np.testing.assert_array_equal(value, want)
