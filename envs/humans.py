"""Humans from real motion capture: DeepMimic clips played along preset paths.

``pybullet_data`` ships DeepMimic's mocap clips (``data/motions/humanoid3d_*.txt``)
for its ``humanoid/humanoid.urdf``. :class:`MocapClip` reads one clip and
turns it into one gait cycle in a z-up "walker frame" (x forward along the
clip's travel, y left, z up) with the clip's own horizontal travel removed;
:class:`MocapHuman` poses a kinematic humanoid along a
:class:`~cbf_gym.scenarios.HumanPath` (or a recorded pedestrian's
:class:`~cbf_gym.scenarios.ReplayPath`) from it (spec section 2, "Humans from
real motion capture"). A human slower than :data:`STRIDE_SPEED` shortens
its stride towards standing, so a pedestrian who stands still stands.

Clip frame layout (44 values): frame duration (s), root position (3, y-up, m
for the humanoid at ``globalScaling=0.25``), root quaternion (w, x, y, z),
then chest (4), neck (4), right hip (4), right knee (1), right ankle (4),
right shoulder (4), right elbow (1), left hip (4), left knee (1), left ankle
(4), left shoulder (4), left elbow (1); quaternions (w, x, y, z), angles in rad.

The human skeleton the controllers see (:data:`KEYPOINT_NAMES`,
:data:`SKELETON_SEGMENTS`) joins link origins of the humanoid, plus the top of
its head sphere: the spec's 16 keypoints and 13 segments. With ``feet=True``
(``WorldConfig.human_feet``) a toe keypoint on each foot box and the two
ankle-to-toe segments follow them (a foot reaches 13 cm ahead of its ankle;
``docs/design.md``, "The humans' feet").
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pybullet as p
import pybullet_data
from numba import njit

from cbf_gym.scenarios import HumanPath, HumanSpec, PathSet, ReplayHuman

__all__ = [
    "CLIP_SCALE",
    "TURN_DISTANCE",
    "KEYPOINT_NAMES",
    "SPEC_KEYPOINTS",
    "SPEC_SEGMENTS",
    "SKELETON_SEGMENTS",
    "skeleton_segments",
    "ClipPose",
    "MocapClip",
    "MocapHuman",
    "humanoid_urdf",
    "HumanPoses",
]

#: ``globalScaling`` of humanoid.urdf that the clips' root positions are in metres for.
CLIP_SCALE = 0.25
#: Default distance walked (m) over which a human turns at a corner or turnaround of its path
#: (:meth:`cbf_gym.scenarios.HumanPath.heading`), instead of flipping its body in one step.
TURN_DISTANCE = 0.5
#: Below this walking speed (m/s) the stride shrinks linearly towards standing (0 m/s: the humanoid stands,
#: joints at rest). The scripted humans walk at 0.5 m/s or more, so their poses are the clip's.
STRIDE_SPEED = 0.3

#: The clip's joints after the root, in frame order: (URDF joint name, number of values).
_CLIP_JOINTS = (
    ("chest", 4), ("neck", 4),
    ("right_hip", 4), ("right_knee", 1), ("right_ankle", 4), ("right_shoulder", 4), ("right_elbow", 1),
    ("left_hip", 4), ("left_knee", 1), ("left_ankle", 4), ("left_shoulder", 4), ("left_elbow", 1),
)
_SPHERICAL = tuple(name for name, n in _CLIP_JOINTS if n == 4)
_REVOLUTE = tuple(name for name, n in _CLIP_JOINTS if n == 1)

#: Keypoints of a human with its feet, in the order of :meth:`MocapHuman.keypoints` (K = 18): the spec's 16,
#: then the toes (:data:`SPEC_KEYPOINTS`: without the feet, the first 16).
KEYPOINT_NAMES = (
    "pelvis", "chest", "neck", "head_top",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_hip", "left_knee", "left_ankle",
    "right_hip", "right_knee", "right_ankle",
    "left_toe", "right_toe",
)
#: The spec's keypoints (the first 16 of :data:`KEYPOINT_NAMES`): a human without feet, and what the env's
#: observation carries either way.
SPEC_KEYPOINTS = 16
# Link whose frame origin is each keypoint ("head_top" is offset from the neck link, a toe from its ankle link).
_KEYPOINT_LINKS = (
    "root", "chest", "neck", "neck",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_hip", "left_knee", "left_ankle",
    "right_hip", "right_knee", "right_ankle",
    "left_ankle", "right_ankle",
)
_HEAD_TOP = KEYPOINT_NAMES.index("head_top")
_TOES = (KEYPOINT_NAMES.index("left_toe"), KEYPOINT_NAMES.index("right_toe"))


def _k(name: str) -> int:
    return KEYPOINT_NAMES.index(name)


#: The skeleton segments (keypoint index pairs): the 13 of spec section 2 (:data:`SPEC_SEGMENTS`), then the two
#: feet (ankle to toe).
SKELETON_SEGMENTS: tuple[tuple[int, int], ...] = (
    (_k("pelvis"), _k("chest")),
    (_k("chest"), _k("neck")),
    (_k("neck"), _k("head_top")),
    (_k("left_shoulder"), _k("left_elbow")),
    (_k("right_shoulder"), _k("right_elbow")),
    (_k("left_elbow"), _k("left_wrist")),
    (_k("right_elbow"), _k("right_wrist")),
    (_k("left_hip"), _k("left_knee")),
    (_k("right_hip"), _k("right_knee")),
    (_k("left_knee"), _k("left_ankle")),
    (_k("right_knee"), _k("right_ankle")),
    (_k("left_shoulder"), _k("right_shoulder")),
    (_k("left_hip"), _k("right_hip")),
    (_k("left_ankle"), _k("left_toe")),
    (_k("right_ankle"), _k("right_toe")),
)
#: The spec's segments: the first 13 of :data:`SKELETON_SEGMENTS`.
SPEC_SEGMENTS = 13


# The segments (S, 2) of a human by its keypoint count: the spec's 13 for 16, all 15 for 18 (read-only).
_SEGMENTS = {SPEC_KEYPOINTS: np.asarray(SKELETON_SEGMENTS[:SPEC_SEGMENTS]),
             len(KEYPOINT_NAMES): np.asarray(SKELETON_SEGMENTS)}
for _segments in _SEGMENTS.values():
    _segments.setflags(write=False)


def skeleton_segments(n_keypoints: int) -> np.ndarray:
    """The segments (S, 2) of a human with ``n_keypoints`` keypoints: the spec's 13 for 16, all 15 for 18."""
    try:
        return _SEGMENTS[n_keypoints]
    except KeyError:
        raise ValueError(f"a human has {SPEC_KEYPOINTS} keypoints (the spec's) or {len(KEYPOINT_NAMES)} (with its "
                         f"feet), got {n_keypoints}") from None


#: A ``<joint ... type="spherical" ...>`` opening tag of humanoid.urdf (none of them has an ``<axis>``).
_SPHERICAL_JOINT = re.compile(r'(<joint\b[^>]*\btype\s*=\s*"spherical"[^>]*>)')


def humanoid_urdf(source: str | None = None, cache_dir: str | None = None) -> str:
    """Path of ``pybullet_data``'s humanoid.urdf with an explicit axis on each spherical joint.

    The file's eight spherical joints have no ``<axis>``; PyBullet's URDF parser then prints two lines per
    joint and load (``b3Warning ... urdfdom: no axis element for Joint, defaulting to (1,0,0)``) straight to
    the C-level stdout, about 100 lines over a run's progress bar. The copy adds exactly that default,
    ``<axis xyz="1 0 0" />`` (a spherical joint does not use it), and changes nothing else (trailing NUL
    bytes of the shipped file dropped), so the loaded body is the same while PyBullet's other messages and
    errors still surface. Written once per content (name keyed by its hash) to ``cache_dir`` (default
    ``$TMPDIR/cbf_gym_urdf``), atomically.

    Args:
        source: The URDF to copy (default ``pybullet_data``'s ``humanoid/humanoid.urdf``).
        cache_dir: Where to write the copy.

    Raises:
        FileNotFoundError: ``source`` does not exist.
    """
    source = source or os.path.join(pybullet_data.getDataPath(), "humanoid", "humanoid.urdf")
    with open(source, encoding="utf-8") as f:  # raises FileNotFoundError naming the path
        text = f.read().rstrip("\0")
    text = _SPHERICAL_JOINT.sub(r'\1<axis xyz="1 0 0" />', text)
    cache_dir = os.path.abspath(cache_dir or os.path.join(tempfile.gettempdir(), "cbf_gym_urdf"))
    path = os.path.join(cache_dir, f"humanoid_{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf")
    if not os.path.exists(path):
        os.makedirs(cache_dir, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache_dir, suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)  # concurrent processes never read a half file
    return path


# --------------------------------------------------------------------------- quaternions (x, y, z, w)

def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (..., 4) quaternions (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _qaxis(axis: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Quaternions of rotations by ``angle`` (...) rad about the unit ``axis`` (3,)."""
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.sin(half) * axis, np.cos(half)], axis=-1)


_X, _Y, _Z = np.eye(3)
_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_HIDDEN = (0.0, 0.0, -100.0)  # where a human who is not in the scene waits (m)
#: Ground-truth gate features per (scale, joints, links) (:meth:`MocapHuman.shape_features`).
_SHAPE_FEATURES: dict = {}
_Y_UP_TO_Z_UP = _qaxis(_X, math.pi / 2)  # maps the clip's (x fwd, y up, z right) to (x fwd, z up, -y right)


# --------------------------------------------------------------------------- the clip

class ClipPose(NamedTuple):
    """One pose of a clip in the walker frame (x forward, y left, z up).

    ``root_offset`` (3,) m: the root's position minus its uniform travel
    (surge, lateral sway, height above the floor); ``root_rotation`` (4,)
    (x, y, z, w): the root's orientation in the walker frame; ``spherical``
    (8, 4) (x, y, z, w) and ``revolute`` (4,) rad: joint values in the order
    of :attr:`MocapClip.spherical_joints` / :attr:`MocapClip.revolute_joints`.
    """

    root_offset: np.ndarray
    root_rotation: np.ndarray
    spherical: np.ndarray
    revolute: np.ndarray


@dataclass(frozen=True, eq=False)
class MocapClip:
    """One gait cycle of a DeepMimic clip, frames at ``times`` (s) over ``[0, cycle_duration]``.

    Arrays hold one row per frame, in the walker frame (x forward along the
    clip's travel, y left, z up). The clip wraps: its last frame (duration 0)
    is where the next cycle's first frame takes over, so phase 1 is phase 0.
    Build with :meth:`load`.
    """

    name: str
    times: np.ndarray  # (N,) s
    root_offset: np.ndarray  # (N, 3) m, walker frame, horizontal travel removed
    root_rotation: np.ndarray  # (N, 4) xyzw, walker frame
    spherical: np.ndarray  # (N, 8, 4) xyzw
    revolute: np.ndarray  # (N, 4) rad
    distance_per_cycle: float  # m, horizontal root travel over one cycle
    spherical_joints: tuple[str, ...] = _SPHERICAL
    revolute_joints: tuple[str, ...] = _REVOLUTE

    @property
    def cycle_duration(self) -> float:
        """Duration of one cycle at the clip's own pace (s)."""
        return float(self.times[-1])

    @property
    def natural_speed(self) -> float:
        """The clip's own walking speed, ``distance_per_cycle / cycle_duration`` (m/s)."""
        return self.distance_per_cycle / self.cycle_duration

    @staticmethod
    def path(name: str) -> str:
        """File of clip ``name`` in ``pybullet_data`` (local; nothing is fetched)."""
        return os.path.join(pybullet_data.getDataPath(), "data", "motions", f"humanoid3d_{name}.txt")

    @classmethod
    def load(cls, name: str = "walk") -> MocapClip:
        """Read ``humanoid3d_{name}.txt`` (cached; the arrays are read-only).

        The root's horizontal travel is removed up to its periodic part (the
        walk's lateral sway of +-1.8 cm and surge of a few cm), which is kept
        with the vertical bob so that a stance foot stays put. The root's
        orientation is kept as recorded, turned so the clip travels along the
        walker's x axis: its heading oscillates by up to +-7 deg (walk) or
        +-9 deg (run) about the direction of travel. The frames are played as
        recorded (no smoothing): the clips are built from mirrored half cycles
        whose seam makes the landing (walk) or swinging (run) foot jump 9-11 cm
        sideways once per step; every stance foot is still to within a few mm.
        """
        return _load_clip(name)

    def __post_init__(self) -> None:
        # Packed copies for :func:`walker_poses`: the 9 quaternions (root, then spherical joints) and the 7
        # scalars (root offset, then revolute joints), with each frame interval's slerp angle precomputed.
        quats = np.concatenate([self.root_rotation[:, None], self.spherical], axis=1)
        start, end = quats[:-1], quats[1:].copy()
        end[np.sum(start * end, axis=-1) < 0.0] *= -1.0  # the shorter arc
        omega = np.arccos(np.clip(np.sum(start * end, axis=-1, keepdims=True), -1.0, 1.0))
        omega = np.maximum(omega, 1e-9)  # sin(u w) / sin(w) -> u as w -> 0
        for name, value in (("_q_start", start), ("_q_end", end), ("_omega", omega),
                            ("_sin_omega", np.sin(omega)),
                            ("_linear", np.concatenate([self.root_offset, self.revolute], axis=1))):
            object.__setattr__(self, name, value)

    @functools.cached_property
    def standing(self) -> ClipPose:
        """The humanoid standing upright (joints at rest) in the walker frame, its root at the clip's mean height."""
        return ClipPose(np.array([0.0, 0.0, float(self.root_offset[:, 2].mean())]), _Y_UP_TO_Z_UP.copy(),
                        np.tile(np.asarray(_IDENTITY), (self.spherical.shape[1], 1)), np.zeros(self.revolute.shape[1]))

    @functools.cached_property
    def _rest(self) -> tuple[np.ndarray, np.ndarray]:
        """The standing pose packed as the kernel reads it: its 1 + S quaternions and its root offset."""
        rest = self.standing
        return np.concatenate([rest.root_rotation[None], rest.spherical]), rest.root_offset

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """The clip packed as :func:`walker_poses` reads it: frame times, each interval's quaternions at its ends
        and their slerp angle, the root offset and revolute values, the standing pose's quaternions and offset."""
        rest_quats, rest_offset = self._rest
        return (self.times, self._q_start, self._q_end, self._omega, self._sin_omega, self._linear, rest_quats,
                rest_offset)

    def poses(self, phase: np.ndarray, heading: np.ndarray, x: np.ndarray, y: np.ndarray, stride: np.ndarray,
              length_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Base (H, 3), orientation (H, 4), spherical (H, S, 4) and revolute (H, R) values of H walkers
        (:func:`walker_poses`, the one implementation): at ``(x, y)`` facing ``heading`` (rad) at gait
        ``phase`` (cycles) with the stride scaled by ``stride`` (1: the clip's; 0: standing)."""
        return walker_poses(*(np.ascontiguousarray(a, dtype=float) for a in (phase, heading, x, y, stride)),
                            *self.arrays, float(length_scale))

    def sample(self, phase: float, stride: float = 1.0) -> ClipPose:
        """The pose at gait ``phase`` (cycles; wrapped to [0, 1)) in the walker frame: slerp of quaternions,
        lerp of the rest; with ``stride`` < 1 blended towards :attr:`standing` (normalised lerp of every rotation
        on the shorter arc, the rest scaled)."""
        zero = np.zeros(1)
        base, orientation, spherical, revolute = self.poses(np.array([phase]), zero, zero, zero, np.array([stride]))
        return ClipPose(base[0], orientation[0], spherical[0], revolute[0])


@functools.lru_cache(maxsize=None)
def _load_clip(name: str) -> MocapClip:
    with open(MocapClip.path(name)) as f:
        frames = np.asarray(json.load(f)["Frames"], dtype=float)
    if frames.ndim != 2 or frames.shape[1] != 44 or len(frames) < 2:
        raise ValueError(f"clip {name!r}: expected frames of 44 values, got shape {frames.shape}")
    times = np.concatenate([[0.0], np.cumsum(frames[:-1, 0])])
    u = times / times[-1]
    wxyz_to_xyzw = [1, 2, 3, 0]

    # Root: the clip's travel (x, z horizontal in y-up) becomes uniform motion along the walker's x.
    root = frames[:, 1:4]
    travel = root[-1] - root[0]
    travel_heading = math.atan2(-travel[2], travel[0])  # about the clip's y (up) axis
    residual = root - root[0] - u[:, None] * travel
    residual = _qrotate(_qaxis(_Y, -travel_heading), residual)  # into the travel frame
    root_offset = np.stack([residual[:, 0], -residual[:, 2], root[:, 1]], axis=1)  # y-up -> z-up

    # Root orientation as recorded, turned about y so the travel is along x, then y-up -> z-up.
    q_root = frames[:, 4:8][:, wxyz_to_xyzw]
    q_root = q_root / np.linalg.norm(q_root, axis=1, keepdims=True)
    q_root = _qmul(_Y_UP_TO_Z_UP, _qmul(_qaxis(_Y, -travel_heading), q_root))

    spherical, revolute, column = [], [], 8
    for _, n in _CLIP_JOINTS:
        values = frames[:, column:column + n]
        (spherical if n == 4 else revolute).append(values[:, wxyz_to_xyzw] if n == 4 else values[:, 0])
        column += n
    spherical_arr = np.stack(spherical, axis=1)
    spherical_arr /= np.linalg.norm(spherical_arr, axis=-1, keepdims=True)
    revolute_arr = np.stack(revolute, axis=1)
    arrays = [times, root_offset, q_root, spherical_arr, revolute_arr]
    for a in arrays:
        a.setflags(write=False)
    return MocapClip(name, *arrays, distance_per_cycle=float(np.hypot(travel[0], travel[2])))


# --------------------------------------------------------------------------- the humanoid's kinematics

@njit(cache=True)
def _qmul_n(ax, ay, az, aw, bx, by, bz, bw):
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


@njit(cache=True)
def _qrot_n(qx, qy, qz, qw, vx, vy, vz):
    # v + 2 w (q x v) + 2 q x (q x v)
    cx, cy, cz = qy * vz - qz * vy, qz * vx - qx * vz, qx * vy - qy * vx
    dx, dy, dz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx
    return vx + 2.0 * (qw * cx + dx), vy + 2.0 * (qw * cy + dy), vz + 2.0 * (qw * cz + dz)


@njit(cache=True)
def humanoid_keypoints(parents, offset_pos, offset_quat, kind, slot, axis, keypoint_links, keypoint_offsets, base,
                       orientation, spherical, revolute):
    """World keypoints (K, 3) of the humanoid posed at ``base`` (3,) and ``orientation`` (4,) (xyzw) with joint
    values ``spherical`` (S, 4) (xyzw) and ``revolute`` (R,) (rad): forward kinematics down the link tree
    (:class:`HumanoidKinematics`), each link's frame its parent's, moved by its fixed offset, turned by its joint."""
    n = parents.shape[0]
    pos = np.empty((n, 3))
    quat = np.empty((n, 4))
    for j in range(n):
        par = parents[j]
        if par < 0:
            px, py, pz = base[0], base[1], base[2]
            qx, qy, qz, qw = orientation[0], orientation[1], orientation[2], orientation[3]
        else:
            px, py, pz = pos[par, 0], pos[par, 1], pos[par, 2]
            qx, qy, qz, qw = quat[par, 0], quat[par, 1], quat[par, 2], quat[par, 3]
        ox, oy, oz = _qrot_n(qx, qy, qz, qw, offset_pos[j, 0], offset_pos[j, 1], offset_pos[j, 2])
        pos[j, 0], pos[j, 1], pos[j, 2] = px + ox, py + oy, pz + oz
        qx, qy, qz, qw = _qmul_n(qx, qy, qz, qw, offset_quat[j, 0], offset_quat[j, 1], offset_quat[j, 2],
                                 offset_quat[j, 3])
        if kind[j] == 1:
            s = slot[j]
            qx, qy, qz, qw = _qmul_n(qx, qy, qz, qw, spherical[s, 0], spherical[s, 1], spherical[s, 2],
                                     spherical[s, 3])
        elif kind[j] == 2:
            half = 0.5 * revolute[slot[j]]
            sin = math.sin(half)
            qx, qy, qz, qw = _qmul_n(qx, qy, qz, qw, axis[j, 0] * sin, axis[j, 1] * sin, axis[j, 2] * sin,
                                     math.cos(half))
        quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3] = qx, qy, qz, qw
    k = keypoint_links.shape[0]
    out = np.empty((k, 3))
    for i in range(k):
        j = keypoint_links[i]
        ox, oy, oz = _qrot_n(quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3], keypoint_offsets[i, 0],
                             keypoint_offsets[i, 1], keypoint_offsets[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = pos[j, 0] + ox, pos[j, 1] + oy, pos[j, 2] + oz
    return out


@njit(cache=True)
def walker_poses(phase, heading, x, y, stride, times, q_start, q_end, omega, sin_omega, linear, rest_quats,
                 rest_offset, length_scale):
    """Base (H, 3), orientation (H, 4) (xyzw) and joint values (H, S, 4), (H, R) of H walkers, in one call.

    Walker ``h`` is at ``(x[h], y[h])`` facing ``heading[h]`` at gait ``phase[h]`` (cycles) with its stride scaled
    by ``stride[h]`` (1: the clip's; towards 0, standing). The clip (:class:`MocapClip`'s packed arrays: frame
    ``times``, each interval's quaternions at its ends, their slerp angle, the root offset and revolute values)
    is sampled by slerp of its 1 + S quaternions and lerp of the rest (:meth:`MocapClip.sample`); a stride below
    1 blends every rotation from the standing pose by a normalised lerp on the shorter arc and scales the rest
    (the stride blend); then the root offset, scaled by ``length_scale``, is turned to the heading and
    the root's orientation turned about the world z axis (:meth:`MocapHuman.update`).
    """
    n = phase.shape[0]
    n_q = q_start.shape[1]
    n_lin = linear.shape[1]
    last = times.shape[0] - 1
    base = np.empty((n, 3))
    orientation = np.empty((n, 4))
    spherical = np.empty((n, n_q - 1, 4))
    revolute = np.empty((n, n_lin - 3))
    quats = np.empty((n_q, 4))
    lin = np.empty(n_lin)
    for h in range(n):
        t = (phase[h] % 1.0) * times[last]
        i = np.searchsorted(times, t, side="right") - 1
        i = min(max(i, 0), last - 1)
        u = (t - times[i]) / (times[i + 1] - times[i])
        for q in range(n_q):
            w = omega[i, q, 0]
            a, b = math.sin((1.0 - u) * w), math.sin(u * w)
            for c in range(4):
                quats[q, c] = (a * q_start[i, q, c] + b * q_end[i, q, c]) / sin_omega[i, q, 0]
        for k in range(n_lin):
            lin[k] = (1.0 - u) * linear[i, k] + u * linear[i + 1, k]
        s = stride[h]
        if s < 1.0:
            s = max(s, 0.0)
            for q in range(n_q):
                dot = 0.0
                for c in range(4):
                    dot += rest_quats[q, c] * quats[q, c]
                sign = -1.0 if dot < 0.0 else 1.0
                norm = 0.0
                for c in range(4):
                    quats[q, c] = (1.0 - s) * rest_quats[q, c] + s * sign * quats[q, c]
                    norm += quats[q, c] * quats[q, c]
                norm = math.sqrt(norm)
                for c in range(4):
                    quats[q, c] /= norm
            for k in range(3):
                lin[k] = (1.0 - s) * rest_offset[k] + s * lin[k]
            for k in range(3, n_lin):
                lin[k] = s * lin[k]
        ox, oy, oz = lin[0] * length_scale, lin[1] * length_scale, lin[2] * length_scale
        c, sn = math.cos(heading[h]), math.sin(heading[h])
        base[h, 0], base[h, 1], base[h, 2] = x[h] + c * ox - sn * oy, y[h] + sn * ox + c * oy, oz
        qx, qy, qz, qw = quats[0, 0], quats[0, 1], quats[0, 2], quats[0, 3]
        hs, hc = math.sin(0.5 * heading[h]), math.cos(0.5 * heading[h])
        orientation[h, 0], orientation[h, 1] = hc * qx - hs * qy, hc * qy + hs * qx
        orientation[h, 2], orientation[h, 3] = hc * qz + hs * qw, hc * qw - hs * qz
        for q in range(1, n_q):
            for cc in range(4):
                spherical[h, q - 1, cc] = quats[q, cc]
        for k in range(3, n_lin):
            revolute[h, k - 3] = lin[k]
    return base, orientation, spherical, revolute


@njit(cache=True)
def posed_walkers(t, at, members, position, heading, distance, speed, distance_per_cycle, stride_speed, times, q_start,
                  q_end, omega, sin_omega, linear, rest_quats, rest_offset, length_scale, parents, offset_pos,
                  offset_quat, kind, slot, axis, keypoint_links, keypoint_offsets, state, keypoints):
    """Pose walkers ``members`` of one clip and scale at time ``t`` (s) into rows ``at`` of ``state`` and
    ``keypoints`` (:class:`HumanPoses`' table and keypoints), in one call.

    Walker ``members[h]`` is at ``position`` (m) facing ``heading`` (rad), has walked ``distance`` (m) at ``speed``
    (m/s): its gait phase is ``distance / distance_per_cycle``, its stride ``speed / stride_speed``. Its pose is
    :func:`walker_poses`' (the clip's packed arrays and ``length_scale``), its keypoints those of
    :func:`humanoid_keypoints` (the humanoid's link tree).
    """
    m = members.shape[0]
    phase, turned, x, y, stride = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for h in range(m):
        i = members[h]
        phase[h] = distance[i] / distance_per_cycle
        turned[h], x[h], y[h] = heading[i], position[i, 0], position[i, 1]
        stride[h] = speed[i] / stride_speed
    base, orientation, spherical, revolute = walker_poses(phase, turned, x, y, stride, times, q_start, q_end, omega,
                                                          sin_omega, linear, rest_quats, rest_offset, length_scale)
    n_spherical = spherical.shape[1]
    for h in range(m):
        r, i = at[h], members[h]
        state[r, 0], state[r, 1], state[r, 2], state[r, 3], state[r, 4] = t, x[h], y[h], turned[h], distance[i]
        state[r, 5:8] = base[h]
        state[r, 8:12] = orientation[h]
        for q in range(n_spherical):
            state[r, 12 + 4 * q:16 + 4 * q] = spherical[h, q]
        state[r, 12 + 4 * n_spherical:] = revolute[h]
        keypoints[r] = humanoid_keypoints(parents, offset_pos, offset_quat, kind, slot, axis, keypoint_links,
                                          keypoint_offsets, base[h], orientation[h], spherical[h], revolute[h])


@dataclass(frozen=True, eq=False)
class HumanoidKinematics:
    """The humanoid's link tree as PyBullet builds it, for its keypoints without PyBullet.

    Per link (PyBullet's order, parents first): its parent (-1: the base), the fixed offset of its URDF frame
    from its parent's at rest (read off PyBullet once, with every joint at rest), its joint (0 fixed, 1
    spherical, 2 revolute), the joint's slot among the pose's spherical or revolute values and a revolute
    joint's axis. Per keypoint: its link and its offset in that link's frame (the head top, the toes).
    :func:`humanoid_keypoints` is then pure forward kinematics in float64: PyBullet's own
    link frames agree to about 1e-7 m (its float32 internals; ``tests/envs/test_humans.py`` checks them against each
    other on random poses), so the world reads a human's keypoints without posing its body, and poses the
    body only when a ground-truth query or a frame needs it.
    """

    parents: np.ndarray
    offset_pos: np.ndarray
    offset_quat: np.ndarray
    kind: np.ndarray
    slot: np.ndarray
    axis: np.ndarray
    keypoint_links: np.ndarray
    keypoint_offsets: np.ndarray

    @classmethod
    def measure(cls, client: int, body: int, joint_indices: list[int], n_spherical: int,
                keypoint_links: list[int], keypoint_offsets: list[list[float]]) -> "HumanoidKinematics":
        """The tree of ``body``, posed at rest for the measurement (re-pose it afterwards)."""
        n = p.getNumJoints(body, physicsClientId=client)
        infos = [p.getJointInfo(body, j, physicsClientId=client) for j in range(n)]
        p.resetBasePositionAndOrientation(body, [0.0, 0.0, 0.0], list(_IDENTITY), physicsClientId=client)
        rest = [list(_IDENTITY)] * n_spherical + [[0.0]] * (len(joint_indices) - n_spherical)
        p.resetJointStatesMultiDof(body, joint_indices, rest, physicsClientId=client)
        states = p.getLinkStates(body, list(range(n)), computeForwardKinematics=1, physicsClientId=client)
        base_pos, base_orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
        frames = [(np.asarray(s[4], dtype=float), np.asarray(s[5], dtype=float)) for s in states]
        parents = np.array([int(info[16]) for info in infos], dtype=np.int64)
        offset_pos, offset_quat = np.zeros((n, 3)), np.zeros((n, 4))
        for j in range(n):
            ppos, porn = ((np.asarray(base_pos), np.asarray(base_orn)) if parents[j] < 0 else frames[parents[j]])
            inverse = np.array([-porn[0], -porn[1], -porn[2], porn[3]])
            offset_pos[j] = _qrotate(inverse, frames[j][0] - ppos)
            offset_quat[j] = _qmul(inverse, frames[j][1])
        kind, slot, axis = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.zeros((n, 3))
        for k, j in enumerate(joint_indices):
            spherical = k < n_spherical
            kind[j] = 1 if spherical else 2
            slot[j] = k if spherical else k - n_spherical
            axis[j] = infos[j][13]
        if np.any((kind == 0) & np.isin([info[2] for info in infos], (p.JOINT_SPHERICAL, p.JOINT_REVOLUTE))):
            raise ValueError("humanoid: a moving joint the clip does not drive")
        arrays = (parents, offset_pos, offset_quat, kind, slot, axis, np.asarray(keypoint_links, dtype=np.int64),
                  np.asarray(keypoint_offsets, dtype=float).reshape(-1, 3))
        for a in arrays:
            a.setflags(write=False)
        return cls(*arrays)

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """The tree's arrays in the order :func:`humanoid_keypoints` and :func:`posed_walkers` read them."""
        return (self.parents, self.offset_pos, self.offset_quat, self.kind, self.slot, self.axis, self.keypoint_links,
                self.keypoint_offsets)


#: The humanoid's kinematics per (scale, feet), measured once per process.
_KINEMATICS: dict[tuple[float, bool], HumanoidKinematics] = {}
#: Per (scale, feet): the humanoid's links by name, the head-top and toe offsets and the links with a collision
#: shape, read from the first body loaded (every humanoid of a scale has the same).
_BODY_LAYOUTS: dict[tuple[float, bool], tuple] = {}


# --------------------------------------------------------------------------- the human

class HumanPoses:
    """The current poses of some humans (a world's, or one human's own), posed together.

    :meth:`pose` is the one implementation of posing: one compiled call for the scripted paths of every
    human posed (:class:`~cbf_gym.scenarios.PathSet`; a recorded pedestrian's path is asked one by one),
    then one :func:`posed_walkers` call per clip and scale. Human ``n`` of :attr:`humans` reads its pose at
    row ``n``. Each call writes new arrays (read-only) and leaves the old ones as they were, so a keypoint
    array handed out before (:meth:`MocapHuman.keypoints`) keeps its values. :attr:`stamp` says which call
    posed each human last: a human's PyBullet body is moved to its pose only when read
    (:attr:`MocapHuman.body`), with no work per human and step before that.

    Attributes:
        keypoints: (N, K, 3) m, world positions of :data:`KEYPOINT_NAMES` (K = 16; 18 with the feet).
        state: (N, 12 + 4 S + R), per human the time (s), position (2, m), heading (rad) and distance walked (m)
            of its pose, then its base (3, m), orientation (4, xyzw), spherical (S x 4, xyzw) and revolute (R,
            rad) joint values; :attr:`time` ... :attr:`revolute` are views of it.
    """

    def __init__(self, humans: list[MocapHuman]) -> None:
        """Take over ``humans`` (all with the same keypoints) and the poses they have (none for a new human)."""
        self.humans = list(humans)
        n = len(self.humans)
        shapes = {(h.kinematics.keypoint_links.shape[0], h.clip.spherical.shape[1], h.clip.revolute.shape[1])
                  for h in self.humans}
        if len(shapes) != 1:
            raise ValueError(f"humans posed together need the same keypoints and joints, got {sorted(shapes)}")
        ((k, self._n_spherical, n_revolute),) = shapes
        self.state = np.zeros((n, 12 + 4 * self._n_spherical + n_revolute))
        self.keypoints = np.zeros((n, k, 3))
        self.stamp = np.zeros(n, dtype=np.int64)
        self._calls = 0
        scripted = [j for j, h in enumerate(self.humans) if isinstance(h.path, HumanPath)]
        self._paths = PathSet([self.humans[j].path for j in scripted])
        self._path_row = np.full(n, -1, dtype=np.int64)  # each human's row in _paths (-1: a recorded pedestrian)
        self._path_row[scripted] = np.arange(len(scripted))
        self._all_scripted = len(scripted) == n
        self._turn_distance = np.array([h.turn_distance for h in self.humans])
        # A scripted human's speed (m/s) is constant along its path; a recorded pedestrian's is asked each time.
        self._speed = np.array([h.path.speed(0.0) if isinstance(h.path, HumanPath) else np.nan for h in self.humans])
        groups: dict[tuple, int] = {}
        self._group = np.array([groups.setdefault((id(h.clip), h._length_scale, id(h.kinematics)), len(groups))
                                for h in self.humans], dtype=np.int64)
        # Per clip and scale: its humans, and what posed_walkers reads of the clip and the humanoid.
        self._groups = []
        for g in range(len(groups)):
            members = np.flatnonzero(self._group == g)
            first = self.humans[int(members[0])]
            self._groups.append((members, (first.distance_per_cycle, STRIDE_SPEED, *first.clip.arrays,
                                           first._length_scale, *first.kinematics.arrays)))
        for row, human in enumerate(self.humans):
            old = getattr(human, "_poses", None)
            if old is not None:
                self.state[row], self.keypoints[row] = old.state[human._row], old.keypoints[human._row]
            human._poses, human._row, human._applied = self, row, -1  # the body is posed again when read
        self.state.setflags(write=False)
        self.keypoints.setflags(write=False)

    @property
    def time(self) -> np.ndarray:
        """(N,) s."""
        return self.state[:, 0]

    @property
    def position(self) -> np.ndarray:
        """(N, 2) m, on the floor."""
        return self.state[:, 1:3]

    @property
    def heading(self) -> np.ndarray:
        """(N,) rad."""
        return self.state[:, 3]

    @property
    def distance(self) -> np.ndarray:
        """(N,) m walked."""
        return self.state[:, 4]

    @property
    def base(self) -> np.ndarray:
        """(N, 3) m."""
        return self.state[:, 5:8]

    @property
    def orientation(self) -> np.ndarray:
        """(N, 4) xyzw."""
        return self.state[:, 8:12]

    @property
    def spherical(self) -> np.ndarray:
        """(N, S, 4) xyzw."""
        return self.state[:, 12:12 + 4 * self._n_spherical].reshape(len(self.humans), self._n_spherical, 4)

    @property
    def revolute(self) -> np.ndarray:
        """(N, R) rad."""
        return self.state[:, 12 + 4 * self._n_spherical:]

    def pose(self, rows: np.ndarray | list[int], t: float, walkers: tuple[np.ndarray, ...] | None = None) -> None:
        """Pose humans ``rows`` (indices into :attr:`humans`, ascending) at time ``t`` (s): each along its path, or,
        with ``walkers`` = (position (H, 2) m, heading (H,) rad, distance walked (H,) m, speed (H,) m/s), there
        (a reactive human, :mod:`envs.crowd`). The gait phase is the distance walked over the clip's distance
        per cycle, the stride the speed over :data:`STRIDE_SPEED`."""
        rows = np.asarray(rows, dtype=np.int64)
        t = float(t)
        every = rows.size == len(self.humans)  # rows is then arange(N) (ascending), the rows of _paths too
        if walkers is not None:
            position, heading, distance, speed = (np.ascontiguousarray(w, dtype=float) for w in walkers)
        elif every and self._all_scripted:
            position, heading, distance = self._paths.states(t, self._path_row, self._turn_distance)
            speed = self._speed
        else:
            position, heading, distance, speed = self._path_states(rows, t)
        state = np.empty_like(self.state) if every else self.state.copy()
        keypoints = np.empty_like(self.keypoints) if every else self.keypoints.copy()
        group = None if every else self._group[rows]
        for g, (members, constants) in enumerate(self._groups):
            if group is not None:  # rows' entries of this group
                members = np.flatnonzero(group == g)
                if not members.size:
                    continue
            posed_walkers(t, rows[members] if group is not None else members, members, position, heading, distance,
                          speed, *constants, state, keypoints)
        state.setflags(write=False)
        keypoints.setflags(write=False)
        self.state, self.keypoints = state, keypoints
        self._calls += 1
        self.stamp[rows] = self._calls

    def _path_states(self, rows: np.ndarray, t: float) -> tuple[np.ndarray, ...]:
        """(position, heading, distance, speed) of humans ``rows`` at ``t`` along their paths, scripted or recorded."""
        position, heading = np.empty((rows.size, 2)), np.empty(rows.size)
        distance, speed = np.empty(rows.size), np.empty(rows.size)
        path_rows = self._path_row[rows]
        scripted = np.flatnonzero(path_rows >= 0)
        if scripted.size:
            position[scripted], heading[scripted], distance[scripted] = self._paths.states(
                t, path_rows[scripted], self._turn_distance[rows[scripted]])
            speed[scripted] = self._speed[rows[scripted]]
        for n in np.flatnonzero(path_rows < 0).tolist():
            human = self.humans[rows[n]]
            position[n], heading[n], distance[n] = human.path.state(t, human.turn_distance)
            speed[n] = human.path.speed(t)
        return position, heading, distance, speed


class MocapHuman:
    """A kinematic DeepMimic humanoid walking a preset path in one PyBullet client.

    The humanoid (``humanoid/humanoid.urdf``, ``globalScaling=scale``, fixed
    base, ``URDF_MAINTAIN_LINK_ORDER``) is never simulated: :meth:`update`
    poses it with ``resetBasePositionAndOrientation`` and
    ``resetJointStatesMultiDof``; its collision shapes serve
    ``getClosestPoints``. The gait phase advances with the distance walked,
    ``phase = distance / distance_per_cycle``, so the feet do not skate; the
    walker frame of the clip is turned to the path's tangent, gradually over
    ``turn_distance`` m around corners and turnarounds. Do not rely on
    ``stepSimulation`` leaving a human in place (its links would sag under
    gravity): the world re-poses every human each step (all of them together,
    :class:`HumanPoses`; a lone human with :meth:`update`).

    At ``scale = 0.25`` the humanoid stands 1.62 m with all joints at zero
    (sole to the top of the head); walking, the top of its head is at
    1.58-1.61 m. Positions of the clip scale with ``scale / CLIP_SCALE``.
    """

    def __init__(self, client_id: int, spec: HumanSpec | ReplayHuman, scale: float = 0.25, clip: MocapClip | None = None,
                 turn_distance: float = TURN_DISTANCE, rgba: tuple[float, float, float, float] | None = None,
                 feet: bool = False, body: int | None = None) -> None:
        # body: a humanoid of this scale already in the client (from release()) to reuse instead of loading one
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale={scale!r}: must be a positive finite number")
        if not (math.isfinite(turn_distance) and turn_distance >= 0):
            raise ValueError(f"turn_distance={turn_distance!r}: must be a finite number >= 0 (m)")
        self.turn_distance = float(turn_distance)
        self.client = int(client_id)
        self.spec = spec
        self.scale = float(scale)
        self.path = spec.path()
        self.clip = clip if clip is not None else MocapClip.load(spec.clip)
        self._length_scale = self.scale / CLIP_SCALE
        #: Horizontal distance of one gait cycle at this scale (m).
        self.distance_per_cycle = self.clip.distance_per_cycle * self._length_scale
        if body is None:
            body = p.loadURDF(humanoid_urdf(), [0.0, 0.0, 0.0], useFixedBase=True, globalScaling=self.scale,
                              flags=p.URDF_MAINTAIN_LINK_ORDER, physicsClientId=self.client)
        self._body: int | None = body
        layout = (self.scale, bool(feet))  # what the body's links and shapes give, the same for every body
        if layout not in _BODY_LAYOUTS:
            links = {p.getJointInfo(body, j, physicsClientId=self.client)[12].decode(): j
                     for j in range(p.getNumJoints(body, physicsClientId=self.client))}
            _BODY_LAYOUTS[layout] = (links, self._head_top_offset(links["neck"]),
                                     [self._toe_point(links[name]) for name in ("left_ankle", "right_ankle")]
                                     if feet else [],
                                     tuple(link for link in range(-1, len(links))
                                           if p.getCollisionShapeData(body, link, physicsClientId=self.client)))
        links, self._head_offset, self._toe_offset, collision_links = _BODY_LAYOUTS[layout]
        self._joint_indices = [links[n] for n in self.clip.spherical_joints + self.clip.revolute_joints]
        #: Whether :meth:`keypoints` includes the toes (and :meth:`segments` the feet).
        self.feet = bool(feet)
        self._keypoint_links = [links[n] for n in _KEYPOINT_LINKS[:None if self.feet else SPEC_KEYPOINTS]]
        key = (self.scale, self.feet)
        if key not in _KINEMATICS:
            offsets = np.zeros((len(self._keypoint_links), 3))
            offsets[_HEAD_TOP] = self._head_offset
            for toe, offset in zip(_TOES, self._toe_offset):
                offsets[toe] = offset
            _KINEMATICS[key] = HumanoidKinematics.measure(self.client, self._body, self._joint_indices,
                                                          len(self.clip.spherical_joints), self._keypoint_links,
                                                          offsets.tolist())
        #: The humanoid's forward kinematics: its keypoints without posing the PyBullet body.
        self.kinematics = _KINEMATICS[key]
        #: Links that carry a collision shape (for per-link ground-truth queries).
        self.collision_links = collision_links
        if rgba is not None:
            for link in range(-1, len(links)):
                p.changeVisualShape(self._body, link, rgbaColor=rgba, physicsClientId=self.client)
        self._poses: HumanPoses | None = None
        HumanPoses([self])  # its own poses until a world poses it with the others
        self.update(0.0)

    def _head_top_offset(self, neck: int) -> list[float]:
        """Top of the head sphere in the neck link's frame (m), read from the collision shape."""
        shape = p.getCollisionShapeData(self._body, neck, physicsClientId=self.client)[0]
        radius = float(shape[3][0])
        inertial = p.getDynamicsInfo(self._body, neck, physicsClientId=self.client)
        centre, _ = p.multiplyTransforms(inertial[3], inertial[4], shape[5], shape[6])
        return (np.asarray(centre) + radius * _Y).tolist()  # the link frames are y-up like the clip

    def _toe_point(self, ankle: int) -> list[float]:
        """The toe keypoint in the ankle link's frame (m): on the foot box's long (x) axis, half the box's width
        short of its front face, so the foot segment with the shin's radius reaches the box's front."""
        shape = p.getCollisionShapeData(self._body, ankle, physicsClientId=self.client)[0]
        if shape[2] != p.GEOM_BOX:
            raise ValueError(f"humanoid link {ankle}: the foot is not a box (geometry type {shape[2]})")
        length, _, width = (float(v) for v in shape[3])  # full extents: forward, up, across
        inertial = p.getDynamicsInfo(self._body, ankle, physicsClientId=self.client)
        centre, _ = p.multiplyTransforms(inertial[3], inertial[4], shape[5], shape[6])
        return (np.asarray(centre) + 0.5 * (length - width) * _X).tolist()

    @property
    def time(self) -> float:
        """Time (s) of the current pose."""
        return float(self._poses.time[self._row])

    @property
    def position(self) -> np.ndarray:
        """Position (2,) m on the floor at the current pose (read-only)."""
        return self._poses.position[self._row]

    @property
    def heading(self) -> float:
        """Heading (rad) of the body at the current pose."""
        return float(self._poses.heading[self._row])

    @property
    def distance(self) -> float:
        """Distance walked (m) at the current pose."""
        return float(self._poses.distance[self._row])

    @property
    def phase(self) -> float:
        """Gait phase at the last :meth:`update` (cycles, in [0, 1))."""
        return (self.distance / self.distance_per_cycle) % 1.0

    @property
    def body(self) -> int | None:
        """The PyBullet body id (``None`` once removed), posed at the last :meth:`update` when read.

        :meth:`update` only computes the pose; the body is moved there the
        first time this property is read after it (:meth:`keypoints` is the
        humanoid's own forward kinematics), so a step that queries no
        collision shape of this human costs no PyBullet call.
        """
        if self._body is not None and not self._posed:
            self._apply_pose()
        return self._body

    @property
    def _posed(self) -> bool:
        """Whether the PyBullet body is at the current pose (set False after moving it elsewhere)."""
        return self._applied == self._poses.stamp[self._row]

    @_posed.setter
    def _posed(self, value: bool) -> None:
        self._applied = int(self._poses.stamp[self._row]) if value else -1

    def update(self, t: float) -> None:
        """Pose the humanoid at time ``t`` (s) of its path (any real t; the path is periodic)."""
        if self._body is None:
            raise RuntimeError("this human was removed")
        self._poses.pose([self._row], t)

    def pose_at(self, t: float, position: np.ndarray, heading: float, distance: float, speed: float) -> None:
        """Pose the humanoid as a walker driven from outside (a reactive human, :mod:`envs.crowd`): at
        ``position`` (m) facing ``heading`` (rad), its clip's phase from ``distance`` walked (m), its stride from
        ``speed`` (m/s); ``t`` (s) is recorded as the time of the pose (not memoised: the pose is not a function
        of t)."""
        if self._body is None:
            raise RuntimeError("this human was removed")
        self._poses.pose([self._row], t, (np.asarray(position, dtype=float)[None], np.array([heading]),
                                          np.array([distance]), np.array([speed])))

    def _apply_pose(self) -> None:
        """Move the PyBullet body to the pose of the last :meth:`update`."""
        poses, row = self._poses, self._row
        values = poses.spherical[row].tolist() + [[a] for a in poses.revolute[row].tolist()]
        p.resetBasePositionAndOrientation(self._body, poses.base[row].tolist(), poses.orientation[row].tolist(),
                                          physicsClientId=self.client)
        p.resetJointStatesMultiDof(self._body, self._joint_indices, values, physicsClientId=self.client)
        self._posed = True

    def keypoints(self) -> np.ndarray:
        """World positions (K, 3) m of :data:`KEYPOINT_NAMES` at the current pose (K = 16; 18 with the feet).

        The humanoid's forward kinematics (:class:`HumanoidKinematics`) at posing (:meth:`HumanPoses.pose`),
        without posing the PyBullet body; the array is read-only and keeps its values after the next pose (copy
        it to modify it).
        """
        if self._body is None:
            raise RuntimeError("this human was removed")
        return self._poses.keypoints[self._row]

    def _read_keypoints(self) -> np.ndarray:
        """The keypoints (K, 3) of the PyBullet body as it is posed now (one ``getLinkStates``)."""
        states = p.getLinkStates(self._body, self._keypoint_links, computeForwardKinematics=1,
                                 physicsClientId=self.client)
        points = np.array([s[4] for s in states])
        neck = states[_HEAD_TOP]
        points[_HEAD_TOP] = p.multiplyTransforms(neck[4], neck[5], self._head_offset, _IDENTITY)[0]
        for toe, offset in zip(_TOES, self._toe_offset):
            ankle = states[toe]
            points[toe] = p.multiplyTransforms(ankle[4], ankle[5], offset, _IDENTITY)[0]
        return points

    def _random_pose(self, rng: np.random.Generator) -> None:
        """Pose the PyBullet body at a random base pose and random joint values (not a gait pose).

        For the gate's rigidity sampling and its tests; the body is re-posed at the current pose when next
        needed.
        """
        orientation = rng.normal(size=4)
        p.resetBasePositionAndOrientation(self._body, rng.uniform(-2, 2, 3).tolist(),
                                          (orientation / np.linalg.norm(orientation)).tolist(),
                                          physicsClientId=self.client)
        values = []
        for _ in self.clip.spherical_joints:
            quat = rng.normal(size=4)
            values.append((quat / np.linalg.norm(quat)).tolist())
        values += [[float(rng.uniform(-math.pi, math.pi))] for _ in self.clip.revolute_joints]
        p.resetJointStatesMultiDof(self._body, self._joint_indices, values, physicsClientId=self.client)
        self._posed = False

    def shape_features(self):
        """The ground-truth gate's features of this humanoid (:func:`envs.shape_bounds.link_features`).

        Computed once per scale and clip joints (the same for every human of a world) by posing this body
        at random joint values; the body is re-posed at the current pose when next needed.
        """
        key = (self.scale, tuple(self._joint_indices), tuple(self.collision_links))
        features = _SHAPE_FEATURES.get(key)
        if features is None:
            from envs.shape_bounds import link_features

            features = _SHAPE_FEATURES[key] = link_features(self.client, self._body, self.collision_links,
                                                            self._read_keypoints, self._random_pose)
            self._posed = False
        return features

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Endpoints ``(C, D)``, each (S, 3) m, of :data:`SKELETON_SEGMENTS` at the current pose (S = 13; 15 with
        the feet)."""
        points = self.keypoints()
        segments = skeleton_segments(points.shape[0])
        return points[segments[:, 0]], points[segments[:, 1]]

    def true_velocity(self, t: float | None = None, h: float = 1e-3) -> np.ndarray:
        """Keypoint velocities (K, 3) m/s at time ``t`` (default: the last update), central difference over ±h s.

        For tests and ground truth only (controllers estimate velocities from
        past observations). Poses the humanoid twice, then restores the pose
        at the last update's time.
        """
        now = self.time
        t = now if t is None else float(t)
        self.update(t + h)
        ahead = self.keypoints()
        self.update(t - h)
        behind = self.keypoints()
        self.update(now)
        return (ahead - behind) / (2.0 * h)

    def hide(self) -> None:
        """Move the PyBullet body out of the scene (far below the floor): a human who is not there now. Its
        pose is kept; the next read of :attr:`body` after an :meth:`update` puts it back."""
        if self._body is not None:
            p.resetBasePositionAndOrientation(self._body, _HIDDEN, _IDENTITY, physicsClientId=self.client)
            self._posed = False

    def release(self) -> int | None:
        """Hide the humanoid and hand its body over (``MocapHuman(..., body=...)`` of the same scale reuses it);
        this human has no body after it. None if it had none."""
        body = self._body
        if body is not None:
            self.hide()
            self._body = None
        return body

    def remove(self) -> None:
        """Remove the humanoid from its client (idempotent)."""
        if self._body is not None:
            p.removeBody(self._body, physicsClientId=self.client)
            self._body = None
