r"""Kinematics of the mecanum platform + KUKA iiwa mobile manipulator (paper eqs. 1-4, 6).

One robot is one serial chain (spec section 2): a world-fixed base, virtual
prismatic ``x`` and ``y`` joints and a revolute yaw joint carrying the
platform, the platform box, then the seven iiwa joints of
``pybullet_data/kuka_iiwa/model.urdf`` with link 0 on the platform top, and a
fixed flange. :func:`mobile_manipulator_urdf` writes that chain as a URDF;
PyBullet loads it (:func:`load_robot`) for rendering and ground-truth contact,
and :class:`MobileManipulator` parses the *same file* into a numpy model that
gives keypoints, poses and Jacobians without calling the engine.

Conventions (``docs/design.md``):

- generalised coordinates :math:`q = (x, y, \theta, q_1, \dots, q_7)` (m, rad);
- action :math:`\nu = (u, w)`, four wheel speeds (FL, FR, RL, RR) then seven
  arm joint speeds (rad/s); :math:`\dot q = G(\theta)\, \nu` with
  :math:`G = \mathrm{diag}(M(\theta), I_7)` and :math:`M` from
  :func:`platform_velocity_map`;
- keypoints (8): platform corners at half height FL, FR, RR, RL, the origins
  of arm joints 2, 4, 6, and the flange; segments (7) in
  :data:`SEGMENT_ENDPOINTS`, grouped into the paper's four objects
  (:data:`SEGMENT_OBJECT`, :data:`OBJECT_NAMES`);
- twists (v, omega), linear first; ``ee_jacobian`` is the body-frame Jacobian
  matching :func:`cbf_gym.core.se3.se3_log` of :math:`a^{-1} a_d` (eq. 6).
"""

from __future__ import annotations

import copy
import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Literal, NamedTuple

import numpy as np

from cbf_gym.config import RobotConfig
from cbf_gym.core.se3 import hat

__all__ = [
    "mecanum_pinv",
    "N_Q",
    "N_NU",
    "N_KEYPOINTS",
    "KEYPOINT_NAMES",
    "SEGMENT_ENDPOINTS",
    "SEGMENT_OBJECT",
    "OBJECT_NAMES",
    "OBJECT_SEGMENTS",
    "JOINT_NAMES",
    "PLATFORM_LINK",
    "FLANGE_LINK",
    "ARM_URDF",
    "mecanum_jacobian",
    "platform_velocity_map",
    "mobile_manipulator_urdf",
    "LoadedRobot",
    "RobotLinks",
    "load_robot",
    "robot_links",
    "set_robot_state",
    "RobotState",
    "MobileManipulator",
    "segment_point_jacobian",
    "integrate",
]

N_Q = 10  #: generalised coordinates (x, y, theta, q1..q7)
N_NU = 11  #: action (u1..u4, w1..w7)
N_KEYPOINTS = 8

#: Names of the keypoints, in order.
KEYPOINT_NAMES = ("corner_fl", "corner_fr", "corner_rr", "corner_rl", "joint2", "joint4", "joint6", "flange")

#: Robot segments as keypoint index pairs: 4 platform edges, then links 1-3 (spec section 2).
SEGMENT_ENDPOINTS = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7]], dtype=int)
SEGMENT_ENDPOINTS.flags.writeable = False
#: Robot object of every segment (index into :data:`OBJECT_NAMES`).
SEGMENT_OBJECT = np.array([0, 0, 0, 0, 1, 2, 3], dtype=int)
SEGMENT_OBJECT.flags.writeable = False
#: The paper's four robot objects (Sec. 5.1).
OBJECT_NAMES = ("platform", "link1", "link2", "link3")
#: Segments of every object, ascending, padded with the object's first segment, shape (4, 4) here: for
#: distances ``d`` (7, ...) of the segments, ``d[OBJECT_SEGMENTS].min(axis=1)`` is each object's distance
#: and ``argmin(axis=1)`` picks its segment (ties and padding going to the smallest segment index).
_MEMBERS = [np.flatnonzero(SEGMENT_OBJECT == i) for i in range(len(OBJECT_NAMES))]
_WIDTH = max(m.size for m in _MEMBERS)
OBJECT_SEGMENTS = np.array([np.concatenate([m, np.full(_WIDTH - m.size, m[0])]) for m in _MEMBERS])
OBJECT_SEGMENTS.flags.writeable = False

#: Arm description inside ``pybullet_data``.
ARM_URDF = os.path.join("kuka_iiwa", "model.urdf")
_ARM_JOINTS = tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
_ARM_BASE_LINK = "lbr_iiwa_link_0"
_ARM_TIP_LINK = "lbr_iiwa_link_7"
#: Movable joints of the generated URDF, in the order of q.
JOINT_NAMES = ("base_x", "base_y", "base_yaw") + _ARM_JOINTS
PLATFORM_LINK = "platform"
FLANGE_LINK = "flange"
_WORLD_LINK = "world"

# Inertial placeholders written to the URDF only. The world is kinematic (joint
# states are reset, never simulated), so these never enter the results; they
# exist because PyBullet wants every link to have an inertia.
_PLATFORM_MASS = 50.0  # kg
_VIRTUAL_MASS = 1e-3  # kg, the x/y carriages and the flange
_VIRTUAL_INERTIA = 1e-6  # kg m^2
_ARM_LINK0_MASS = 5.0  # kg; model.urdf sets 0 (its comment: "5 Kg original")
_PLANAR_RANGE = 1e3  # m, limits of the virtual prismatic joints

# Last q index that moves each keypoint (corners: the yaw; joint k origin: q index k + 2).
_KEYPOINT_DEPENDS_ON = np.array([2, 2, 2, 2, 4, 6, 8, 9])
_KEYPOINT_MASK = (np.arange(N_Q)[None, :] <= _KEYPOINT_DEPENDS_ON[:, None]).astype(float)  # (8, 10)
_HAT_BASIS = hat(np.eye(3)).reshape(3, 9)  # hat(a).reshape(9) = a @ _HAT_BASIS


# -- validation ---------------------------------------------------------------
def _vector(name: str, value: object, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf: {arr}")
    return arr


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}={value!r} must be a positive finite number")
    return value


# -- mecanum platform (eqs. 1-2) ----------------------------------------------
def mecanum_jacobian(cfg: RobotConfig) -> np.ndarray:
    r"""Body twist of the platform per wheel speed, :math:`(v_x, v_y, \omega) = J_c u` (eq. 2).

    .. math:: J_c = \frac{r}{4} \begin{bmatrix} 1 & 1 & 1 & 1 \\ -1 & 1 & 1 & -1 \\
              -\frac{1}{l_x + l_y} & \frac{1}{l_x + l_y} & -\frac{1}{l_x + l_y} & \frac{1}{l_x + l_y}
              \end{bmatrix}

    Wheel order front-left, front-right, rear-left, rear-right; body x
    forward, y left. Units: (m/s, m/s, rad/s) per rad/s.

    Returns:
        :math:`J_c`, shape (3, 4).
    """
    k = 1.0 / (cfg.lx + cfg.ly)
    return cfg.wheel_radius / 4.0 * np.array([[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-k, k, -k, k]])


@lru_cache(maxsize=16)
def _mecanum_jacobian(cfg: RobotConfig) -> np.ndarray:
    """:func:`mecanum_jacobian`, computed once per config (read-only; the per-step path)."""
    jc = mecanum_jacobian(cfg)
    jc.flags.writeable = False
    return jc


@lru_cache(maxsize=16)
def mecanum_pinv(cfg: RobotConfig) -> np.ndarray:
    """Pseudo-inverse (4, 3) of :func:`mecanum_jacobian`: the wheel speeds of a body twist (read-only, once per config)."""
    pinv = np.linalg.pinv(mecanum_jacobian(cfg))
    pinv.flags.writeable = False
    return pinv


@lru_cache(maxsize=16)
def _arm_position_limits(cfg: RobotConfig) -> np.ndarray:
    limit = cfg.arm_position_limits
    limit.flags.writeable = False
    return limit


def platform_velocity_map(theta: float | np.ndarray, cfg: RobotConfig) -> np.ndarray:
    r"""World velocity of the platform pose per wheel speed (eqs. 1-2).

    .. math:: (\dot x, \dot y, \dot\theta) = M(\theta)\, u, \quad
              M(\theta) = \begin{bmatrix} R_z(\theta)_{2\times2} & 0 \\ 0 & 1 \end{bmatrix} J_c

    Args:
        theta: Platform heading(s) (rad), scalar or shape (...,).
        cfg: Robot geometry.

    Returns:
        :math:`M(\theta)`, shape (3, 4) or (..., 3, 4).
    """
    th = np.asarray(theta, dtype=float)
    if not np.all(np.isfinite(th)):
        raise ValueError(f"theta contains NaN or inf: {theta}")
    jc = mecanum_jacobian(cfg)
    c, s = np.cos(th)[..., None], np.sin(th)[..., None]
    return np.stack([c * jc[0] - s * jc[1], s * jc[0] + c * jc[1], np.broadcast_to(jc[2], c.shape[:-1] + (4,))],
                    axis=-2)


# -- the URDF ---------------------------------------------------------------
def _pybullet_data_path() -> str:
    import pybullet_data

    return pybullet_data.getDataPath()


def _fmt(values: np.ndarray | tuple[float, ...]) -> str:
    return " ".join(repr(float(v)) for v in values)


def _inertial(parent: ET.Element, mass: float, diag: tuple[float, float, float], xyz=(0.0, 0.0, 0.0)) -> None:
    inertial = ET.SubElement(parent, "inertial")
    ET.SubElement(inertial, "origin", rpy="0 0 0", xyz=_fmt(xyz))
    ET.SubElement(inertial, "mass", value=repr(float(mass)))
    ET.SubElement(inertial, "inertia", ixx=repr(diag[0]), ixy="0", ixz="0", iyy=repr(diag[1]), iyz="0",
                  izz=repr(diag[2]))


def _virtual_link(robot: ET.Element, name: str) -> None:
    _inertial(ET.SubElement(robot, "link", name=name), _VIRTUAL_MASS, (_VIRTUAL_INERTIA,) * 3)


def _joint(robot: ET.Element, name: str, kind: str, parent: str, child: str, xyz=(0.0, 0.0, 0.0),
           axis: tuple[float, float, float] | None = None, limit: dict[str, str] | None = None) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    ET.SubElement(joint, "origin", rpy="0 0 0", xyz=_fmt(xyz))
    if axis is not None:
        ET.SubElement(joint, "axis", xyz=_fmt(axis))
    if limit is not None:
        ET.SubElement(joint, "limit", **limit)


@lru_cache(maxsize=16)
def _urdf_text(cfg: RobotConfig) -> str:
    """The mobile manipulator URDF as a string (deterministic for a given config)."""
    data = _pybullet_data_path()
    arm = ET.parse(os.path.join(data, ARM_URDF)).getroot()
    robot = ET.Element("robot", name="mecanum_iiwa")
    for material in arm.findall("material"):
        robot.append(copy.deepcopy(material))
    ET.SubElement(ET.SubElement(robot, "material", name="Platform"), "color", rgba="0.35 0.35 0.4 1.0")

    _virtual_link(robot, _WORLD_LINK)
    _virtual_link(robot, "base_x_link")
    _virtual_link(robot, "base_y_link")
    planar = {"lower": repr(-_PLANAR_RANGE), "upper": repr(_PLANAR_RANGE), "effort": "1000", "velocity": "10"}
    _joint(robot, "base_x", "prismatic", _WORLD_LINK, "base_x_link", axis=(1, 0, 0), limit=planar)
    _joint(robot, "base_y", "prismatic", "base_x_link", "base_y_link", axis=(0, 1, 0), limit=planar)
    _joint(robot, "base_yaw", "continuous", "base_y_link", PLATFORM_LINK, axis=(0, 0, 1))

    # Platform: box L x W x H with its bottom at z = 0 of the platform frame.
    size = (cfg.platform_length, cfg.platform_width, cfg.platform_height)
    box_centre = (0.0, 0.0, 0.5 * cfg.platform_height)
    platform = ET.SubElement(robot, "link", name=PLATFORM_LINK)
    m = _PLATFORM_MASS
    _inertial(platform, m, (m / 12 * (size[1] ** 2 + size[2] ** 2), m / 12 * (size[0] ** 2 + size[2] ** 2),
                            m / 12 * (size[0] ** 2 + size[1] ** 2)), xyz=box_centre)
    for tag in ("visual", "collision"):
        element = ET.SubElement(platform, tag)
        ET.SubElement(element, "origin", rpy="0 0 0", xyz=_fmt(box_centre))
        ET.SubElement(ET.SubElement(element, "geometry"), "box", size=_fmt(size))
        if tag == "visual":
            ET.SubElement(element, "material", name="Platform")
    _joint(robot, "platform_to_arm", "fixed", PLATFORM_LINK, _ARM_BASE_LINK, xyz=(0.0, 0.0, cfg.platform_height))

    # The iiwa: links with absolute mesh paths, joints with the config's limits.
    mesh_dir = os.path.dirname(os.path.join(data, ARM_URDF))
    for link in arm.findall("link"):
        link = copy.deepcopy(link)
        for mesh in link.iter("mesh"):
            mesh.set("filename", os.path.join(mesh_dir, mesh.get("filename")))
        if link.get("name") == _ARM_BASE_LINK:
            link.find("inertial/mass").set("value", repr(_ARM_LINK0_MASS))
        robot.append(link)
    limits, speeds = cfg.arm_position_limits, cfg.arm_speed_limits
    joints = {j.get("name"): j for j in arm.findall("joint")}
    for i, name in enumerate(_ARM_JOINTS):
        joint = copy.deepcopy(joints[name])
        limit = joint.find("limit")
        limit.set("lower", repr(-float(limits[i])))
        limit.set("upper", repr(float(limits[i])))
        limit.set("velocity", repr(float(speeds[i])))
        robot.append(joint)

    _virtual_link(robot, FLANGE_LINK)
    _joint(robot, "flange_joint", "fixed", _ARM_TIP_LINK, FLANGE_LINK, xyz=(0.0, 0.0, cfg.flange_offset))
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode")


def _cached_urdf(cfg: RobotConfig, cache_dir: str) -> str:
    text = _urdf_text(cfg)
    key = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = os.path.join(cache_dir, f"mecanum_iiwa_{key}.urdf")
    if not os.path.exists(path):
        os.makedirs(cache_dir, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache_dir, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)  # atomic: concurrent processes never read a half file
    return path


def mobile_manipulator_urdf(cfg: RobotConfig, cache_dir: str | None = None) -> str:
    """Path of the URDF of the whole robot as one articulated body (spec section 2).

    Chain: ``world`` -prismatic x-> ``base_x_link`` -prismatic y->
    ``base_y_link`` -continuous yaw (z)-> ``platform`` (box
    L x W x H, bottom at z = 0) -fixed at (0, 0, H)-> ``lbr_iiwa_link_0`` ->
    iiwa joints 1-7 (from ``pybullet_data``, position and speed limits
    replaced by the config's, link 0 given its 5 kg) -> ``lbr_iiwa_link_7``
    -fixed at (0, 0, flange_offset)-> ``flange``. Mesh paths are absolute.

    The file is written once per distinct content (name keyed by its hash) to
    ``cache_dir`` (default ``$TMPDIR/cbf_gym_urdf``); no network access.

    Args:
        cfg: Robot geometry and limits.
        cache_dir: Where to write the file.

    Returns:
        Absolute path of the URDF.
    """
    if cache_dir is None:
        cache_dir = os.path.join(tempfile.gettempdir(), "cbf_gym_urdf")
    return _cached_urdf(cfg, os.path.abspath(cache_dir))


# -- PyBullet ---------------------------------------------------------------
class LoadedRobot(NamedTuple):
    """A robot body in a PyBullet client and the joint indices of q, in order."""

    body_id: int
    joint_indices: tuple[int, ...]


@dataclass(frozen=True)
class RobotLinks:
    """PyBullet joint and link indices of one loaded robot body.

    A PyBullet link index equals the index of the joint that carries it;
    the fixed base ``world`` is link -1.

    Attributes:
        joint_indices: Joints of q = (x, y, theta, q1..q7), shape (10,).
        platform: Link of the platform box (moves with x, y, theta).
        arm: Links ``lbr_iiwa_link_0`` .. ``lbr_iiwa_link_7``, shape (8,).
        flange: The flange link.
        keypoints: Link carrying each keypoint (:data:`KEYPOINT_NAMES`); a
            joint origin is the origin of its child link's frame.
        by_name: Every link index by link name.
    """

    joint_indices: tuple[int, ...]
    platform: int
    arm: tuple[int, ...]
    flange: int
    keypoints: tuple[int, ...]
    by_name: dict[str, int]


def robot_links(client_id: int, body_id: int) -> RobotLinks:
    """Look up the joint and link indices of a body loaded from :func:`mobile_manipulator_urdf`."""
    import pybullet as p

    joints: dict[str, int] = {}
    links: dict[str, int] = {}
    for index in range(p.getNumJoints(body_id, physicsClientId=client_id)):
        info = p.getJointInfo(body_id, index, physicsClientId=client_id)
        joints[info[1].decode()] = index
        links[info[12].decode()] = index
    missing = [name for name in JOINT_NAMES if name not in joints]
    if missing:
        raise ValueError(f"body_id={body_id} is not a mobile manipulator body: no joints {missing}")
    arm = tuple(links[f"lbr_iiwa_link_{i}"] for i in range(8))
    keypoints = (links[PLATFORM_LINK],) * 4 + (arm[2], arm[4], arm[6], links[FLANGE_LINK])
    return RobotLinks(tuple(joints[n] for n in JOINT_NAMES), links[PLATFORM_LINK], arm, links[FLANGE_LINK],
                      keypoints, links)


def set_robot_state(client_id: int, body_id: int, q: np.ndarray, joint_indices: tuple[int, ...]) -> None:
    """Reset the body's joints to q = (x, y, theta, q1..q7) with zero velocity (no physics)."""
    import pybullet as p

    q = _vector("q", q, N_Q)
    if len(joint_indices) != N_Q:
        raise ValueError(f"joint_indices must hold {N_Q} indices, got {len(joint_indices)}")
    p.resetJointStatesMultiDof(body_id, list(joint_indices), [[float(v)] for v in q],
                               targetVelocities=[[0.0]] * N_Q, physicsClientId=client_id)


def load_robot(client_id: int, cfg: RobotConfig, q0: np.ndarray) -> LoadedRobot:
    """Load the robot into a PyBullet client (fixed base at the world origin) and set it to ``q0``.

    Uses the inertias of the file and keeps the URDF's link order. The body
    is meant to be kinematic: set its state with :func:`set_robot_state`
    every step rather than relying on ``stepSimulation`` to leave it in place.

    Returns:
        ``(body_id, joint_indices)``; see :func:`robot_links` for link indices.
    """
    import pybullet as p

    q0 = _vector("q0", q0, N_Q)
    body = p.loadURDF(mobile_manipulator_urdf(cfg), basePosition=(0.0, 0.0, 0.0), useFixedBase=True,
                      flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_MAINTAIN_LINK_ORDER,
                      physicsClientId=client_id)
    joints = robot_links(client_id, body).joint_indices
    set_robot_state(client_id, body, q0, joints)
    return LoadedRobot(body, joints)


# -- the numpy model --------------------------------------------------------
def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: :math:`R = R_z(y) R_y(p) R_x(r)`."""
    cr, sr = math.cos(rpy[0]), math.sin(rpy[0])
    cp, sp = math.cos(rpy[1]), math.sin(rpy[1])
    cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _floats(text: str) -> np.ndarray:
    return np.array(text.split(), dtype=float)


def _origin(joint: ET.Element) -> np.ndarray:
    element = joint.find("origin")
    xyz = np.zeros(3) if element is None else _floats(element.get("xyz", "0 0 0"))
    rpy = np.zeros(3) if element is None else _floats(element.get("rpy", "0 0 0"))
    T = np.eye(4)
    T[:3, :3] = _rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


@dataclass(frozen=True)
class _Chain:
    """The serial chain of a URDF, fixed joints folded into the next joint's origin."""

    origins: np.ndarray  # (10, 4, 4) parent frame -> joint frame at q = 0
    axes: np.ndarray  # (10, 3) joint axes in the joint frame (unit)
    revolute: np.ndarray  # (10,) bool
    tip: np.ndarray  # (4, 4) last joint frame -> flange
    lower: np.ndarray  # (10,)
    upper: np.ndarray  # (10,)


def _parse_chain(path: str) -> _Chain:
    root = ET.parse(path).getroot()
    by_parent = {j.find("parent").get("link"): j for j in root.findall("joint")}
    link, pending = _WORLD_LINK, np.eye(4)
    origins, axes, revolute, lower, upper, names = [], [], [], [], [], []
    while link in by_parent:
        joint = by_parent[link]
        kind = joint.get("type")
        T = pending @ _origin(joint)
        if kind == "fixed":
            pending = T
        else:
            axis = _floats(joint.find("axis").get("xyz"))
            limit = joint.find("limit")
            lo = -np.inf if kind == "continuous" or limit is None else float(limit.get("lower"))
            hi = np.inf if kind == "continuous" or limit is None else float(limit.get("upper"))
            origins.append(T)
            axes.append(axis / np.linalg.norm(axis))
            revolute.append(kind in ("revolute", "continuous"))
            lower.append(lo)
            upper.append(hi)
            names.append(joint.get("name"))
            pending = np.eye(4)
        link = joint.find("child").get("link")
    if tuple(names) != JOINT_NAMES or link != FLANGE_LINK:
        raise ValueError(f"{path} is not the mobile manipulator chain: joints {names}, tip {link!r}")
    return _Chain(np.array(origins), np.array(axes), np.array(revolute), pending, np.array(lower),
                  np.array(upper))


def _readonly(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


@dataclass(frozen=True, eq=False)
class RobotState:
    r"""Kinematic state of one robot at one instant (arrays are read-only).

    Attributes:
        q: Generalised coordinates (x, y, theta, q1..q7), shape (10,) (m, rad).
        keypoints: World positions of :data:`KEYPOINT_NAMES`, shape (8, 3) (m).
        keypoint_jacobians: :math:`\partial p_k / \partial \nu`, the linear
            velocity of each keypoint per action component, shape (8, 3, 11)
            (m/s per rad/s); ``keypoint_jacobians @ nu`` is (8, 3).
        ee_pose: Flange pose in the world, :math:`a` of eq. 4, shape (4, 4).
        ee_jacobian: Body-frame Jacobian :math:`J_e` of eq. 6, shape (6, 11):
            the flange twist (v, omega) in the flange frame is ``ee_jacobian @ nu``.
        ee_position_jacobian: World-frame linear Jacobian of the flange
            origin, shape (3, 11) (equals ``keypoint_jacobians[7]``).
    """

    q: np.ndarray
    keypoints: np.ndarray
    keypoint_jacobians: np.ndarray
    ee_pose: np.ndarray
    ee_jacobian: np.ndarray
    ee_position_jacobian: np.ndarray

    def __eq__(self, other: object) -> bool:
        """Value equality (every array equal), so states compare like the values they are."""
        if not isinstance(other, RobotState):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    __hash__ = None  # type: ignore[assignment]  # mutable-looking arrays: not hashable

    @property
    def ee_position(self) -> np.ndarray:
        """Flange position in the world, shape (3,) (m)."""
        return self.ee_pose[:3, 3]

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Endpoints ``(A, B)`` of the 7 robot segments (:data:`SEGMENT_ENDPOINTS`), each (7, 3)."""
        return self.keypoints[SEGMENT_ENDPOINTS[:, 0]], self.keypoints[SEGMENT_ENDPOINTS[:, 1]]

    def keypoint_velocities(self, nu: np.ndarray) -> np.ndarray:
        """World velocities of the keypoints under action ``nu``, shape (8, 3) (m/s)."""
        return self.keypoint_jacobians @ _vector("nu", nu, N_NU)


class MobileManipulator:
    r"""Numpy forward kinematics and Jacobians of the robot (eqs. 4, 6).

    Built from the joint origins and axes of :func:`mobile_manipulator_urdf`,
    so it agrees with PyBullet's model of the same file, but never calls the
    engine. For a chain of joint frames :math:`F_j = F_{j-1} O_j M_j(q_j)`
    (origin :math:`O_j`, motion :math:`M_j` a rotation about or a translation
    along the axis :math:`a_j`), the geometric Jacobian of a point :math:`p`
    carried after joint :math:`j` has the column

    .. math:: \frac{\partial p}{\partial q_j} = \begin{cases}
              a_j \times (p - o_j) & \text{revolute} \\ a_j & \text{prismatic} \end{cases}

    with :math:`o_j` the joint origin and :math:`a_j` its world axis; the
    angular column is :math:`a_j` (revolute) or 0. Columns in :math:`\nu` follow
    from :math:`\dot q = G(\theta) \nu`, and the flange body Jacobian is
    :math:`J_e = \mathrm{diag}(R^T, R^T) J^{world}` (eq. 6).

    :meth:`forward` runs the compiled kernel
    :func:`cbf_gym.kernels.robot.forward_kinematics` (one call, a few us);
    ``compiled=False`` runs the numpy code below it, the reference the kernel is
    tested against (agreement to rounding, ~1e-15 m here; not bit for bit).

    Args:
        cfg: Robot geometry and limits.
        urdf_path: URDF to parse (default :func:`mobile_manipulator_urdf` of ``cfg``).
        compiled: Use the compiled kernel (default) or the numpy reference.
    """

    def __init__(self, cfg: RobotConfig | None = None, urdf_path: str | None = None,
                 compiled: bool = True) -> None:
        cfg = cfg or RobotConfig()
        self.cfg = cfg
        self.compiled = bool(compiled)
        self.urdf_path = urdf_path or mobile_manipulator_urdf(cfg)
        chain = _parse_chain(self.urdf_path)
        #: Joint position limits of q from the URDF, shape (10,) (x, y: the planar range, yaw: inf).
        self.lower, self.upper = chain.lower, chain.upper
        rev = chain.revolute.astype(float)[:, None]
        self._rev = rev  # (10, 1)
        self._pris = 1.0 - rev
        self._axes = chain.axes[:, :, None]  # (10, 3, 1), in the joint frames
        # O_j M_j(q_j) = O_j + sin q_j O_j K_j + (1 - cos q_j) O_j K_j^2 + q_j O_j [0, a_j; 0, 0]
        # (Rodrigues for revolute joints, a translation along a_j for prismatic ones).
        K = np.zeros((N_Q, 4, 4))
        K[:, :3, :3] = rev[:, :, None] * hat(chain.axes)
        P = np.zeros((N_Q, 4, 4))
        P[:, :3, 3] = self._pris * chain.axes
        self._O, self._OK, self._OK2, self._OP = chain.origins, chain.origins @ K, chain.origins @ K @ K, \
            chain.origins @ P
        self._tip = chain.tip
        L, W, H = cfg.platform_length, cfg.platform_width, cfg.platform_height
        # Corners FL, FR, RR, RL at half height, homogeneous columns in the platform frame.
        self._corners = np.array([[L / 2, L / 2, -L / 2, -L / 2], [W / 2, -W / 2, -W / 2, W / 2],
                                  [H / 2] * 4, [1.0] * 4])
        self._jc = mecanum_jacobian(cfg)
        self._G = np.zeros((N_Q, N_NU))  # qdot = G(theta) nu, G = diag(M(theta), I7)
        self._G[3:, 4:] = np.eye(7)
        self._G[2, :4] = self._jc[2]
        if self.compiled:
            from cbf_gym.kernels.robot import forward_kinematics, forward_kinematics_many  # numba: when first needed

            self._kernel, self._many_kernel = forward_kinematics, forward_kinematics_many
            self._kernel_args = tuple(np.ascontiguousarray(a, dtype=float) for a in (
                self._O, self._OK, self._OK2, self._OP, self._tip, chain.axes, rev[:, 0], self._corners,
                self._jc))

    def forward(self, q: np.ndarray) -> RobotState:
        """Keypoints, flange pose and all Jacobians at ``q`` (shape (10,))."""
        q = _vector("q", q, N_Q).copy()
        if not self.compiled:
            return self._forward_numpy(q)
        keypoints, kp_jac, ee, ee_jac = self._kernel(q, *self._kernel_args)
        ee_pos_jac = kp_jac[7]
        _readonly(q, keypoints, kp_jac, ee, ee_jac, ee_pos_jac)
        return RobotState(q, keypoints, kp_jac, ee, ee_jac, ee_pos_jac)

    def forward_many(self, q: np.ndarray, *, stacked: bool = False):
        """:meth:`forward` of every row of ``q`` (R, 10): one compiled call for all robots (the world's step).

        The states' arrays are read-only views of stacked (R, ...) arrays, bit for bit those of :meth:`forward`
        (on the numpy path its rows, stacked). ``stacked=True`` returns ``(states, stacks)`` with those arrays,
        ``(q, keypoints, keypoint_jacobians, ee_pose)`` ((R, 10), (R, 8, 3), (R, 8, 3, 11), (R, 4, 4)).
        """
        q = np.array(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != N_Q or not np.isfinite(q).all():
            raise ValueError(f"q must be finite, shape (R, {N_Q}); got {q.shape}")
        if self.compiled:
            keypoints, kp_jac, ee, ee_jac = self._many_kernel(q, *self._kernel_args)
        else:
            rows = [self._forward_numpy(row.copy()) for row in q]
            keypoints, kp_jac, ee, ee_jac = (np.stack([getattr(r, name) for r in rows]) for name in (
                "keypoints", "keypoint_jacobians", "ee_pose", "ee_jacobian"))
        _readonly(q, keypoints, kp_jac, ee, ee_jac)
        states = tuple(RobotState(q[j], keypoints[j], kp_jac[j], ee[j], ee_jac[j], kp_jac[j, 7]) for j in range(len(q)))
        return (states, (q, keypoints, kp_jac, ee)) if stacked else states

    def _forward_numpy(self, q: np.ndarray) -> RobotState:
        """The numpy reference of :meth:`forward` (``q`` validated, a private copy)."""
        s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
        local = self._O + s * self._OK + (1.0 - c) * self._OK2 + q[:, None, None] * self._OP
        # Frames F_j = F_{j-1} O_j M_j(q_j); frames[10] is the flange.
        frames = np.empty((N_Q + 1, 4, 4))
        frames[0] = local[0]
        for j in range(1, N_Q):
            np.matmul(frames[j - 1], local[j], out=frames[j])
        np.matmul(frames[N_Q - 1], self._tip, out=frames[N_Q])
        ee = frames[N_Q]

        # Keypoints: platform corners (yaw joint frame), origins of arm joints 2, 4, 6, flange.
        keypoints = np.empty((N_KEYPOINTS, 3))
        keypoints[:4] = (frames[2, :3] @ self._corners).T
        keypoints[4:] = frames[[4, 6, 8, 10], :3, 3]

        # Geometric Jacobian in q: a_j x (p - o_j) (revolute) or a_j (prismatic), (10, 3, 8).
        axes = (frames[:N_Q, :3, :3] @ self._axes)[:, :, 0]  # world axes, (10, 3)
        w_axes = axes * self._rev
        A = (w_axes @ _HAT_BASIS).reshape(N_Q, 3, 3)
        lin = A @ (keypoints.T - frames[:N_Q, :3, 3, None]) + (axes * self._pris)[:, :, None]
        jq = lin.transpose(2, 1, 0) * _KEYPOINT_MASK[:, None, :]  # (8, 3, 10)

        G = self._G.copy()
        ct, st = math.cos(q[2]), math.sin(q[2])
        G[:2, :4] = np.array([[ct, -st], [st, ct]]) @ self._jc[:2]
        kp_jac = jq @ G  # (8, 3, 11)

        # Flange: world (linear, angular) rows rotated into the flange frame.
        R_t = ee[:3, :3].T
        ee_jac = np.empty((6, N_NU))
        np.matmul(R_t, kp_jac[7], out=ee_jac[:3])
        np.matmul(R_t @ w_axes.T, G, out=ee_jac[3:])
        ee_pos_jac = kp_jac[7]
        ee = ee.copy()
        _readonly(q, keypoints, kp_jac, ee, ee_jac, ee_pos_jac)
        return RobotState(q, keypoints, kp_jac, ee, ee_jac, ee_pos_jac)

    __call__ = forward


def segment_point_jacobian(state: RobotState, segment_index: np.ndarray, s: np.ndarray) -> np.ndarray:
    r"""Linear Jacobians of points :math:`P = A + s (B - A)` on robot segments.

    .. math:: J_P = (1 - s) J_A + s J_B

    (positions are affine in :math:`s`, so the velocity interpolates too).

    Args:
        state: Robot state.
        segment_index: Segment of each point (index into :data:`SEGMENT_ENDPOINTS`), shape (m,).
        s: Segment parameter of each point (usually in [0, 1]), shape (m,).

    Returns:
        Jacobians with respect to :math:`\nu`, shape (m, 3, 11).
    """
    index = np.asarray(segment_index)
    if index.ndim != 1 or not np.issubdtype(index.dtype, np.integer):
        raise ValueError(f"segment_index must be a 1-D integer array, got {index.dtype} {index.shape}")
    if index.size and (index.min() < 0 or index.max() >= len(SEGMENT_ENDPOINTS)):
        raise ValueError(f"segment_index must lie in [0, {len(SEGMENT_ENDPOINTS)}), got {index}")
    s = np.asarray(s, dtype=float)
    if s.shape != index.shape:
        raise ValueError(f"s must have shape {index.shape} like segment_index, got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("s contains NaN or inf")
    ja = state.keypoint_jacobians[SEGMENT_ENDPOINTS[index, 0]]
    jb = state.keypoint_jacobians[SEGMENT_ENDPOINTS[index, 1]]
    return (1.0 - s)[:, None, None] * ja + s[:, None, None] * jb


# -- time stepping (eqs. 1, 3) and bounds -------------------------------------
def integrate(q: np.ndarray, nu: np.ndarray, dt: float, cfg: RobotConfig,
              method: Literal["exact", "euler"] = "exact") -> np.ndarray:
    r"""One control period of the kinematics, ``nu`` held constant (eqs. 1, 3).

    Platform, ``method="exact"`` (default): the body twist
    :math:`(v_x, v_y, \omega) = J_c u` held for ``dt`` moves the platform
    along an arc, the SE(2) exponential:

    .. math:: \begin{bmatrix} x \\ y \end{bmatrix}_{k+1} =
              \begin{bmatrix} x \\ y \end{bmatrix}_k + R(\theta_k)\, V(\omega\delta_t)
              \begin{bmatrix} v_x \\ v_y \end{bmatrix} \delta_t, \quad
              V(\phi) = \frac{1}{\phi}\begin{bmatrix} \sin\phi & \cos\phi - 1 \\
              1 - \cos\phi & \sin\phi \end{bmatrix}, \quad
              \theta_{k+1} = \theta_k + \omega \delta_t

    which is what the wheels actually do under a zero-order hold and agrees
    with eq. 1 to first order in ``dt`` (exactly when :math:`\omega = 0`).
    ``method="euler"`` is eq. 1 itself, :math:`p_{k+1} = p_k + M(\theta_k) u \delta_t`.
    The heading is wrapped to :math:`[-\pi, \pi)`.

    Arm (eq. 3): :math:`q_{k+1} = \mathrm{clip}(q_k + w \delta_t, -q_{lim}, q_{lim})`.
    Speeds are not clipped here (keep ``nu`` within :attr:`RobotConfig.action_limits`).

    Args:
        q: Generalised coordinates, shape (10,).
        nu: Action (u, w), shape (11,) (rad/s).
        dt: Period (s).
        cfg: Robot geometry and limits.
        method: ``"exact"`` or ``"euler"``.

    Returns:
        The next q, shape (10,).
    """
    q = _vector("q", q, N_Q)
    nu = _vector("nu", nu, N_NU)
    dt = _positive("dt", dt)
    if method not in ("exact", "euler"):
        raise ValueError(f"method={method!r}: known methods 'exact', 'euler'")
    vx, vy, w = _mecanum_jacobian(cfg) @ nu[:4]
    phi = w * dt
    if method == "exact" and abs(phi) > 1e-9:
        a, b = math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi
    else:  # Euler, or the exact arc's limit (a, b) -> (1, phi / 2)
        a, b = 1.0, (0.5 * phi if method == "exact" else 0.0)
    bx, by = (a * vx - b * vy) * dt, (b * vx + a * vy) * dt  # body-frame displacement
    c, s = math.cos(q[2]), math.sin(q[2])
    out = q.copy()
    out[0] += c * bx - s * by
    out[1] += s * bx + c * by
    out[2] = (q[2] + phi + math.pi) % (2.0 * math.pi) - math.pi
    limit = _arm_position_limits(cfg)
    out[3:] = np.minimum(np.maximum(q[3:] + nu[4:] * dt, -limit), limit)  # np.clip, without its wrapper
    return out
