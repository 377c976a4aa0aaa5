"""The robot model against PyBullet, finite differences and hand-derived values.

PyBullet (``getLinkState``, ``calculateJacobian``) of the generated URDF is
the reference for poses and Jacobians, of both the compiled kernel and the
numpy reference (``tests/kernels/test_robot_kernels.py`` compares the two to
rounding); PyBullet reports link states in single precision, hence
tolerances of 1e-6 m with positions kept within a few metres of the origin.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from cbf_gym.config import RobotConfig
from cbf_gym.core.kinematics import (JOINT_NAMES, OBJECT_NAMES, SEGMENT_ENDPOINTS, SEGMENT_OBJECT, MobileManipulator,
                                integrate, load_robot, mecanum_jacobian, mobile_manipulator_urdf,
                                platform_velocity_map, robot_links, segment_point_jacobian, set_robot_state)
from cbf_gym.core.se3 import se3_inverse, se3_log

CFG = RobotConfig()
RNG = np.random.default_rng(2025)
LIMITS = CFG.arm_position_limits


def _random_q(n: int) -> np.ndarray:
    """Random q with the platform within 3 m of the origin and the arm within its limits."""
    return np.concatenate([RNG.uniform(-3, 3, (n, 2)), RNG.uniform(-np.pi, np.pi, (n, 1)),
                           RNG.uniform(-LIMITS, LIMITS, (n, 7))], axis=1)


def _G(theta: float) -> np.ndarray:
    """qdot = G nu, built from the platform map."""
    G = np.zeros((10, 11))
    G[:3, :4] = platform_velocity_map(theta, CFG)
    G[3:, 4:] = np.eye(7)
    return G


@pytest.fixture(scope="module", params=[True, False], ids=["compiled", "numpy"])
def model(request) -> MobileManipulator:
    """Both forward kinematics: the compiled kernel (the default) and the numpy reference."""
    return MobileManipulator(CFG, compiled=request.param)


@pytest.fixture(scope="module")
def bullet():
    client = p.connect(p.DIRECT)
    body, joints = load_robot(client, CFG, np.zeros(10))
    yield client, body, joints, robot_links(client, body)
    p.disconnect(client)


def _link_frame(client: int, body: int, link: int) -> np.ndarray:
    state = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    T = np.eye(4)
    T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(state[5]), (3, 3))
    T[:3, 3] = state[4]
    return T


# -- the URDF ---------------------------------------------------------------
def test_urdf_is_cached_and_self_contained(tmp_path) -> None:
    path = mobile_manipulator_urdf(CFG)
    assert path == mobile_manipulator_urdf(CFG)
    assert os.path.isabs(path) and os.path.exists(path)
    root = ET.parse(path).getroot()
    movable = [j.get("name") for j in root.findall("joint") if j.get("type") != "fixed"]
    assert tuple(movable) == JOINT_NAMES
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert meshes and all(os.path.isabs(m) and os.path.exists(m) for m in meshes)
    other = mobile_manipulator_urdf(RobotConfig(flange_offset=0.1), cache_dir=str(tmp_path))
    assert other != path and os.path.dirname(other) == str(tmp_path)


def test_urdf_carries_the_config_limits() -> None:
    root = ET.parse(mobile_manipulator_urdf(CFG)).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    for i in range(7):
        limit = joints[f"lbr_iiwa_joint_{i + 1}"].find("limit")
        assert float(limit.get("upper")) == pytest.approx(math.radians(CFG.arm_position_limits_deg[i]))
        assert float(limit.get("lower")) == pytest.approx(-math.radians(CFG.arm_position_limits_deg[i]))
        assert float(limit.get("velocity")) == pytest.approx(math.radians(CFG.arm_speed_limits_deg[i]))


def test_platform_box_in_pybullet(bullet) -> None:
    """The platform's collision box spans the footprint with its bottom on the floor."""
    client, body, joints, links = bullet
    set_robot_state(client, body, np.zeros(10), joints)
    lo, hi = p.getAABB(body, links.platform, physicsClientId=client)
    margin = 0.05  # PyBullet pads AABBs by its contact margin
    np.testing.assert_allclose(lo, [-0.4, -0.3, 0.0], atol=margin)
    np.testing.assert_allclose(hi, [0.4, 0.3, 0.3], atol=margin)
    assert p.getNumJoints(body, physicsClientId=client) == 12
    assert len(links.joint_indices) == 10 and len(set(links.joint_indices)) == 10


# -- forward kinematics -----------------------------------------------------
def test_rest_pose_by_hand(model: MobileManipulator) -> None:
    """Arm straight up on a platform at the origin: heights are sums of the URDF's offsets."""
    st = model.forward(np.zeros(10))
    h = CFG.platform_height
    z2 = h + 0.1575 + 0.2025  # link_0 -> joint 1 -> joint 2
    z4 = z2 + 0.2045 + 0.2155
    z6 = z4 + 0.1845 + 0.2155
    zf = z6 + 0.081 + CFG.flange_offset
    expected = np.array([[0.4, 0.3, 0.15], [0.4, -0.3, 0.15], [-0.4, -0.3, 0.15], [-0.4, 0.3, 0.15],
                         [0, 0, z2], [0, 0, z4], [0, 0, z6], [0, 0, zf]])
    np.testing.assert_allclose(st.keypoints, expected, atol=1e-9)
    np.testing.assert_allclose(st.ee_pose[:3, 2], [0, 0, 1], atol=1e-9)  # flange z up


def test_keypoints_and_flange_match_pybullet(model: MobileManipulator, bullet) -> None:
    client, body, joints, links = bullet
    L, W, H = CFG.platform_length, CFG.platform_width, CFG.platform_height
    corners = np.array([[L, W, H], [L, -W, H], [-L, -W, H], [-L, W, H]]) / 2.0  # FL, FR, RR, RL at H/2
    for q in _random_q(20):
        set_robot_state(client, body, q, joints)
        st = model.forward(q)
        Tp = _link_frame(client, body, links.platform)
        np.testing.assert_allclose(st.keypoints[:4], corners @ Tp[:3, :3].T + Tp[:3, 3], atol=1e-6)
        for k in range(4, 8):
            np.testing.assert_allclose(st.keypoints[k], _link_frame(client, body, links.keypoints[k])[:3, 3],
                                       atol=1e-6)
        np.testing.assert_allclose(st.ee_pose, _link_frame(client, body, links.flange), atol=1e-6)


def test_keypoint_jacobians_match_pybullet(model: MobileManipulator, bullet) -> None:
    """calculateJacobian (point given in the link frame) with the wheel map on the first 3 columns."""
    client, body, joints, links = bullet
    zeros = [0.0] * 10
    for q in _random_q(8):
        set_robot_state(client, body, q, joints)
        st = model.forward(q)
        G = _G(q[2])
        for k, link in enumerate(links.keypoints):
            T = _link_frame(client, body, link)
            local = T[:3, :3].T @ (st.keypoints[k] - T[:3, 3])
            lin, ang = p.calculateJacobian(body, link, local.tolist(), q.tolist(), zeros, zeros,
                                           physicsClientId=client)
            np.testing.assert_allclose(st.keypoint_jacobians[k], np.asarray(lin) @ G, atol=1e-6)
            if k == 7:
                R_t = st.ee_pose[:3, :3].T
                np.testing.assert_allclose(st.ee_jacobian[:3], R_t @ np.asarray(lin) @ G, atol=1e-6)
                np.testing.assert_allclose(st.ee_jacobian[3:], R_t @ np.asarray(ang) @ G, atol=1e-6)
                np.testing.assert_allclose(st.ee_position_jacobian, np.asarray(lin) @ G, atol=1e-6)


def test_keypoint_jacobians_match_finite_differences(model: MobileManipulator) -> None:
    eps = 1e-6
    for q in _random_q(10):
        st = model.forward(q)
        G = _G(q[2])
        fd = np.empty((8, 3, 11))
        for j in range(11):
            dq = eps * G[:, j]
            fd[:, :, j] = (model.forward(q + dq).keypoints - model.forward(q - dq).keypoints) / (2 * eps)
        np.testing.assert_allclose(st.keypoint_jacobians, fd, atol=1e-7)


def test_ee_body_jacobian_matches_finite_differences_of_log(model: MobileManipulator) -> None:
    r""":math:`J_e e_j \approx \log(T(q)^{-1} T(q + \epsilon G e_j))^\vee / \epsilon` (central)."""
    eps = 1e-6
    for q in _random_q(10):
        st = model.forward(q)
        T_inv = se3_inverse(st.ee_pose)
        G = _G(q[2])
        fd = np.empty((6, 11))
        for j in range(11):
            dq = eps * G[:, j]
            fd[:, j] = (se3_log(T_inv @ model.forward(q + dq).ee_pose)
                        - se3_log(T_inv @ model.forward(q - dq).ee_pose)) / (2 * eps)
        np.testing.assert_allclose(st.ee_jacobian, fd, atol=1e-7)
        np.testing.assert_allclose(st.ee_position_jacobian, st.keypoint_jacobians[7])


def test_platform_keypoints_ignore_the_arm(model: MobileManipulator) -> None:
    st = model.forward(_random_q(1)[0])
    np.testing.assert_array_equal(st.keypoint_jacobians[:4, :, 4:], 0.0)
    np.testing.assert_array_equal(st.keypoint_jacobians[4, :, 5:], 0.0)  # joint 2 origin: only joint 1 and up


def test_state_is_read_only(model: MobileManipulator) -> None:
    q = np.zeros(10)
    st = model.forward(q)
    with pytest.raises(ValueError):
        st.keypoints[0, 0] = 1.0
    q[0] = 5.0  # the caller's array is not tied to the state
    assert st.q[0] == 0.0
    assert st == model.forward(np.zeros(10)) and st != model.forward(q)  # value equality


# -- segments ---------------------------------------------------------------
def test_segment_tables() -> None:
    assert SEGMENT_ENDPOINTS.shape == (7, 2) and SEGMENT_OBJECT.shape == (7,)
    assert OBJECT_NAMES == ("platform", "link1", "link2", "link3")
    np.testing.assert_array_equal(SEGMENT_OBJECT, [0, 0, 0, 0, 1, 2, 3])


def test_segment_point_jacobian_matches_finite_differences(model: MobileManipulator) -> None:
    q = _random_q(1)[0]
    st = model.forward(q)
    A, B = st.segments()
    np.testing.assert_array_equal(A, st.keypoints[SEGMENT_ENDPOINTS[:, 0]])
    np.testing.assert_array_equal(B, st.keypoints[SEGMENT_ENDPOINTS[:, 1]])
    index = np.array([0, 3, 4, 5, 6, 6, 2])
    s = np.array([0.0, 0.3, 0.5, 1.0, 0.25, 0.9, 0.7])
    jac = segment_point_jacobian(st, index, s)
    assert jac.shape == (7, 3, 11)

    def points(qq: np.ndarray) -> np.ndarray:
        a, b = model.forward(qq).segments()
        return a[index] + s[:, None] * (b[index] - a[index])

    eps, G = 1e-6, _G(q[2])
    fd = np.stack([(points(q + eps * G[:, j]) - points(q - eps * G[:, j])) / (2 * eps) for j in range(11)], -1)
    np.testing.assert_allclose(jac, fd, atol=1e-7)
    with pytest.raises(ValueError, match="segment_index"):
        segment_point_jacobian(st, np.array([7]), np.array([0.5]))
    with pytest.raises(ValueError, match="s "):
        segment_point_jacobian(st, np.array([1, 2]), np.array([0.5]))


def test_shield_point_jacobians_match_pybullet(model: MobileManipulator, bullet) -> None:
    """The shield's point Jacobian :math:`J_P = (1 - s) J_A + s J_B` (``kinematics.segment_point_jacobian``, the
    numpy path's, and the compiled ``_kernels.dcbf_rows``) against ``calculateJacobian`` at P. Every robot segment is rigid in the link
    of its start keypoint (the platform; arm links 2, 4, 6: joints 3, 5, 7 turn about the segment itself), so
    PyBullet's Jacobian of that link at P is the velocity map of the point."""
    from cbf_gym.kernels import rows as K
    from cbf_gym.core.kinematics import segment_point_jacobian as _point_jacobians  # the numpy path's
    from cbf_gym.modes import MODES

    client, body, joints, links = bullet
    zeros = [0.0] * 10
    rng = np.random.default_rng(4)
    for q in _random_q(6):
        set_robot_state(client, body, q, joints)
        st = model.forward(q)
        G = _G(q[2])
        segment = np.array([rng.integers(0, 4), 4, 5, 6])  # one platform edge, the three arm links
        s = rng.uniform(0.0, 1.0, 4)
        s[rng.integers(0, 4)] = rng.choice([0.0, 1.0])
        hot = _point_jacobians(st, segment, s)
        # dcbf_rows writes G_r = -dt n^T J_P: unit normals along x, y, z read off J_P's rows.
        dt = 0.1
        normal = np.broadcast_to(np.eye(3), (4, 3, 3)).copy()
        zeros43 = np.zeros((4, 3))
        rows = np.array([[i, n] for i in range(4) for n in range(3)], dtype=np.int64)
        G_rows, _ = K.dcbf_rows(rows, np.ones((4, 3)), normal, np.zeros((4, 3, 3)), np.repeat(segment[:, None], 3, 1),
                                np.repeat(s[:, None], 3, 1), zeros43, st.keypoint_jacobians, 0.5, dt, 0.3,
                                MODES["proximity"].barrier_code, MODES["proximity"].margin_code, 0.0, 0.0, 0.0,
                                1, np.zeros(3, dtype=np.int64), np.zeros(3))
        compiled = (G_rows / -dt).reshape(4, 3, 11)
        a, b = st.segments()
        for i, j in enumerate(segment):
            link = links.keypoints[SEGMENT_ENDPOINTS[j, 0]]
            T = _link_frame(client, body, link)
            point = a[j] + s[i] * (b[j] - a[j])
            local = T[:3, :3].T @ (point - T[:3, 3])
            lin, _ = p.calculateJacobian(body, link, local.tolist(), q.tolist(), zeros, zeros, physicsClientId=client)
            want = np.asarray(lin) @ G
            np.testing.assert_allclose(hot[i], want, atol=1e-6)
            np.testing.assert_allclose(compiled[i], want, atol=1e-6)


# -- mecanum platform ---------------------------------------------------------
def test_mecanum_hand_values() -> None:
    Jc = mecanum_jacobian(CFG)
    r, k = CFG.wheel_radius, CFG.lx + CFG.ly
    np.testing.assert_allclose(Jc @ [1, 1, 1, 1], [r, 0, 0], atol=1e-15)  # all forward: pure vx
    np.testing.assert_allclose(Jc @ [-1, 1, 1, -1], [0, r, 0], atol=1e-15)  # FL, RR back: pure vy (left)
    np.testing.assert_allclose(Jc @ [-1, 1, -1, 1], [0, 0, r / k], atol=1e-15)  # left back, right fwd: yaw ccw
    M = platform_velocity_map(np.pi / 2, CFG)  # facing +y: forward is world +y
    np.testing.assert_allclose(M @ [1, 1, 1, 1], [0, r, 0], atol=1e-15)
    np.testing.assert_allclose(M @ [-1, 1, 1, -1], [-r, 0, 0], atol=1e-15)
    assert platform_velocity_map(np.zeros(5), CFG).shape == (5, 3, 4)


# -- integration and bounds ----------------------------------------------------
def test_integrate_exact_arc_matches_fine_euler() -> None:
    q = np.zeros(10)
    q[:3] = [1.0, -2.0, 0.4]
    nu = np.array([3.0, 8.0, -2.0, 9.0, 0, 0, 0, 0, 0, 0, 0])  # forward + sideways + yaw
    exact = integrate(q, nu, 0.1, CFG)
    fine = q.copy()
    for _ in range(20000):
        fine = integrate(fine, nu, 0.1 / 20000, CFG, method="euler")
    np.testing.assert_allclose(exact[:3], fine[:3], atol=1e-6)
    euler = integrate(q, nu, 0.1, CFG, method="euler")  # eq. 1 as written
    np.testing.assert_allclose(euler[:3], q[:3] + 0.1 * platform_velocity_map(q[2], CFG) @ nu[:4], atol=1e-15)


def test_integrate_arm_and_limits() -> None:
    q = np.zeros(10)
    q[3:] = LIMITS - 0.01
    w = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
    out = integrate(q, np.concatenate([np.zeros(4), w]), 0.1, CFG)
    np.testing.assert_allclose(out[3:], np.where(w > 0, LIMITS, q[3:] - 0.1))
    assert np.all(np.abs(out[3:]) <= LIMITS)
    q[2] = np.pi - 0.01
    yaw = integrate(q, np.array([-10, 10, -10, 10.0] + [0] * 7), 0.1, CFG)[2]
    assert -np.pi <= yaw < np.pi  # wrapped


# -- validation -----------------------------------------------------------------
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_bad_input_raises_naming_the_argument(model: MobileManipulator, bad: float) -> None:
    q = np.zeros(10)
    q[4] = bad
    with pytest.raises(ValueError, match="q"):
        model.forward(q)
    with pytest.raises(ValueError, match="q"):
        integrate(q, np.zeros(11), 0.1, CFG)
    nu = np.zeros(11)
    nu[0] = bad
    with pytest.raises(ValueError, match="nu"):
        integrate(np.zeros(10), nu, 0.1, CFG)
    with pytest.raises(ValueError, match="theta"):
        platform_velocity_map(bad, CFG)


def test_wrong_shapes_and_periods_raise(model: MobileManipulator, bullet) -> None:
    with pytest.raises(ValueError, match="q"):
        model.forward(np.zeros(9))
    with pytest.raises(ValueError, match="nu"):
        integrate(np.zeros(10), np.zeros(10), 0.1, CFG)
    with pytest.raises(ValueError, match="dt"):
        integrate(np.zeros(10), np.zeros(11), 0.0, CFG)
    with pytest.raises(ValueError, match="method"):
        integrate(np.zeros(10), np.zeros(11), 0.1, CFG, method="rk4")  # type: ignore[arg-type]
    client, body, joints, _ = bullet
    with pytest.raises(ValueError, match="q"):
        set_robot_state(client, body, np.zeros(7), joints)
