"""Mocap humans (envs/humans.py): the clip, the gait along a path, the skeleton, in headless PyBullet."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation, Slerp

from cbf_gym.scenarios import HumanPath, HumanSpec, orbit_waypoints
from envs.humans import (KEYPOINT_NAMES, SKELETON_SEGMENTS, SPEC_KEYPOINTS, SPEC_SEGMENTS, MocapClip, MocapHuman,
                         skeleton_segments)

K = {name: i for i, name in enumerate(KEYPOINT_NAMES)}
HEADING = math.radians(30.0)
DIRECTION = np.array([math.cos(HEADING), math.sin(HEADING)])
STRAIGHT = ((-1.0, -0.5), (-1.0 + 30 * DIRECTION[0], -0.5 + 30 * DIRECTION[1]))
ONWARD = 1.0  # m walked at t = 0: clear of the turnaround at the path's start


def straight(speed: float = 1.0, clip: str = "walk") -> HumanSpec:
    """A 30 m straight shuttle at 30 deg, the human 1 m along it at t = 0."""
    return HumanSpec(waypoints=STRAIGHT, speed=speed, clip=clip, phase=ONWARD)


@pytest.fixture(scope="module")
def client() -> Iterator[int]:
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


@pytest.fixture
def human(client: int) -> Iterator[MocapHuman]:
    h = MocapHuman(client, straight())
    yield h
    h.remove()


def raw_frames(name: str) -> np.ndarray:
    with open(MocapClip.path(name)) as f:
        return np.asarray(json.load(f)["Frames"], dtype=float)


def trajectory(h: MocapHuman, times: np.ndarray) -> np.ndarray:
    """Keypoints (T, K, 3) over ``times``."""
    out = []
    for t in times:
        h.update(t)
        out.append(h.keypoints().copy())
    return np.array(out)


def lowest_sole(h: MocapHuman) -> float:
    """Lowest point of the two foot boxes (m), from PyBullet's AABBs."""
    return min(p.getAABB(h.body, h._keypoint_links[K[a]], physicsClientId=h.client)[0][2]
               for a in ("left_ankle", "right_ankle"))


# --------------------------------------------------------------------------- the clip

@pytest.mark.parametrize("name", ["walk", "run"])
def test_clip_cycle_from_the_file(name: str) -> None:
    frames = raw_frames(name)
    clip = MocapClip.load(name)
    assert clip.cycle_duration == pytest.approx(frames[:-1, 0].sum())
    travel = frames[-1, 1:4] - frames[0, 1:4]
    assert clip.distance_per_cycle == pytest.approx(math.hypot(travel[0], travel[2]))
    if name == "walk":  # spec: about 1.24 m per 1.27 s, about 0.98 m/s
        assert clip.distance_per_cycle == pytest.approx(1.24, abs=0.01)
        assert clip.cycle_duration == pytest.approx(1.27, abs=0.01)
        assert clip.natural_speed == pytest.approx(0.98, abs=0.01)


def test_clip_sample_interpolates_the_frames() -> None:
    frames = raw_frames("walk")
    clip = MocapClip.load("walk")
    cycle = frames[:-1, 0].sum()
    knees = [20, 34]  # right and left knee columns of the 44-value frame
    for k in (0, 7, 20):
        pose = clip.sample(frames[:k, 0].sum() / cycle)
        np.testing.assert_allclose(pose.revolute[[clip.revolute_joints.index("right_knee"),
                                                  clip.revolute_joints.index("left_knee")]],
                                   frames[k, knees], atol=1e-9)
        np.testing.assert_allclose(pose.root_offset[2], frames[k, 2], atol=1e-9)  # vertical bob (y-up -> z)
    # halfway between frames 3 and 4: slerp of the chest (scipy), lerp of a knee
    phase = (frames[:3, 0].sum() + 0.5 * frames[3, 0]) / cycle
    pose = clip.sample(phase)
    chest = Rotation.from_quat(frames[3:5, 8:12], scalar_first=True)
    expected = Slerp([0.0, 1.0], chest)([0.5]).as_quat()[0]
    got = pose.spherical[clip.spherical_joints.index("chest")]
    assert min(np.abs(got - expected).max(), np.abs(got + expected).max()) < 1e-9
    assert pose.revolute[clip.revolute_joints.index("right_knee")] == pytest.approx(frames[3:5, 20].mean())
    # the phase wraps
    for a, b in zip(clip.sample(0.3), clip.sample(2.3)):
        np.testing.assert_allclose(a, b, atol=1e-12)


# --------------------------------------------------------------------------- the body

def test_human_height_is_plausible(human: MocapHuman) -> None:
    times = np.linspace(0.0, 2.0, 60)
    head = trajectory(human, times)[:, K["head_top"], 2]
    assert 1.5 <= head.max() <= 1.9
    tops = []
    for t in times[::5]:
        human.update(t)
        tops.append(max(p.getAABB(human.body, link, physicsClientId=human.client)[1][2] for link in range(-1, 15)))
    assert 1.5 <= max(tops) <= 1.9
    assert abs(max(tops) - head.max()) < 0.03  # the head-top keypoint is the top of the head sphere


def test_pelvis_advances_at_the_configured_speed(client: int) -> None:
    for clip, speed in (("walk", 1.0), ("walk", 1.3), ("run", 1.6)):
        h = MocapHuman(client, straight(speed, clip))
        t = np.linspace(0.0, 5.0, 101)
        pelvis = trajectory(h, t)[:, K["pelvis"], :2]
        measured = (pelvis[-1] - pelvis[0]) @ DIRECTION / (t[-1] - t[0])
        assert measured == pytest.approx(speed, rel=0.05), clip
        lateral = (pelvis - STRAIGHT[0]) @ np.array([-DIRECTION[1], DIRECTION[0]])
        assert np.abs(lateral).max() < 0.05  # stays on the path (sway of a few cm)
        h.remove()


def test_pelvis_follows_a_curved_path(client: int) -> None:
    spec = HumanSpec(waypoints=orbit_waypoints((1.0, 2.0), 2.0, 48), speed=1.2, loop="cycle")
    h = MocapHuman(client, spec)
    t = np.linspace(0.0, 8.0, 161)
    pelvis = trajectory(h, t)[:, K["pelvis"], :2]
    np.testing.assert_allclose(np.linalg.norm(pelvis - (1.0, 2.0), axis=1), 2.0, atol=0.06)
    angle = np.unwrap(np.arctan2(pelvis[:, 1] - 2.0, pelvis[:, 0] - 1.0))
    assert (angle[-1] - angle[0]) * 2.0 / (t[-1] - t[0]) == pytest.approx(1.2, rel=0.05)
    h.remove()


def test_limbs_move_through_the_gait_cycle(human: MocapHuman) -> None:
    frames = raw_frames("walk")
    period = (frames[-1, 1] - frames[0, 1]) / human.spec.speed  # s per cycle: the clip's stride at 1 m/s
    t = np.arange(0.0, 3 * period, 0.01)
    kp = trajectory(human, t)
    stride = (kp[:, K["left_ankle"], :2] - kp[:, K["right_ankle"], :2]) @ DIRECTION
    assert stride.max() > 0.3 and stride.min() < -0.3  # the feet pass each other, ~0.6 m apart at most
    crossings = np.count_nonzero(np.diff(np.sign(stride)) != 0)
    assert 5 <= crossings <= 7  # twice per cycle over 3 cycles
    shifted = trajectory(human, t[:100] + period)
    here = (shifted[:, K["left_ankle"], :2] - shifted[:, K["right_ankle"], :2]) @ DIRECTION
    np.testing.assert_allclose(here, stride[:100], atol=1e-6)  # repeats with the clip's period
    # arms swing against the legs: left wrist forward when the left ankle is back
    swing = (kp[:, K["left_wrist"], :2] - kp[:, K["right_wrist"], :2]) @ DIRECTION
    assert np.corrcoef(swing, stride)[0, 1] < -0.5


def test_feet_touch_the_floor_and_do_not_skate(human: MocapHuman) -> None:
    dt = 0.01
    t = np.arange(0.0, 4.0, dt)
    kp, soles = [], []
    for ti in t:
        human.update(ti)
        kp.append(human.keypoints().copy())
        soles.append(lowest_sole(human))
    kp, soles = np.array(kp), np.array(soles)
    assert -0.02 <= soles.min() and soles.max() <= 0.03  # always a foot on the floor, never deep in it
    ankles = kp[:, [K["left_ankle"], K["right_ankle"]]]
    assert 0.03 <= ankles[..., 2].min() <= 0.08
    # the lower foot is the stance foot: it barely moves while the body walks at 1 m/s
    left_low = ankles[:, 0, 2] < ankles[:, 1, 2]
    stance = np.where(left_low[:, None], ankles[:, 0, :2], ankles[:, 1, :2])
    same = left_low[1:] == left_low[:-1]
    speed = np.linalg.norm(np.diff(stance, axis=0), axis=1)[same] / dt
    assert np.median(speed) < 0.1 * human.spec.speed


def test_run_clip_stays_near_the_floor(client: int) -> None:
    h = MocapHuman(client, straight(1.6, "run"))
    soles = []
    for t in np.arange(0.0, 2.0, 0.02):
        h.update(t)
        soles.append(lowest_sole(h))
    assert -0.1 < min(soles) and max(soles) < 0.2  # flight phases lift both feet a little
    h.remove()


def facing(kp: np.ndarray) -> np.ndarray:
    """Direction the pelvis faces (rad): the right-to-left hip vector turned -90 deg."""
    hips = kp[:, K["left_hip"], :2] - kp[:, K["right_hip"], :2]
    return np.arctan2(-hips[:, 0], hips[:, 1])


def test_body_faces_the_path_tangent(client: int) -> None:
    path = ((0.0, 0.0), (4.0, 0.0), (4.0, -4.0))
    h = MocapHuman(client, HumanSpec(waypoints=path, speed=1.0, loop="pingpong"))
    t = np.arange(0.0, 16.0, 0.05)
    kp = trajectory(h, t)
    tangent = HumanPath(h.spec).tangent(t)
    error = np.degrees(np.angle(np.exp(1j * (facing(kp) - np.arctan2(tangent[:, 1], tangent[:, 0])))))
    corners = np.array([0.0, 4.0, 8.0, 12.0, 16.0])  # walked distances of the corners and turnarounds
    away = np.abs(np.mod(t, 16.0)[:, None] - corners).min(axis=1) > 0.5 * h.turn_distance + 0.05
    assert abs(error[away].mean()) < 3.0 and np.abs(error[away]).max() < 12.0
    h.remove()


def test_turnarounds_are_gradual(client: int) -> None:
    spec = HumanSpec(waypoints=((0.0, 0.0), (3.0, 0.0)), speed=1.0)
    t = np.arange(0.0, 12.0, 0.1)  # the world's control period
    peak = {}
    for turn in (0.0, 0.5):
        h = MocapHuman(client, spec, turn_distance=turn)
        kp = trajectory(h, t)
        step = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(facing(kp))))))
        peak[turn] = (step.max(), (np.linalg.norm(np.diff(kp, axis=0), axis=2) / 0.1).max())
        h.remove()
    assert peak[0.0][0] > 150.0  # without a turn distance the body flips in one step
    assert peak[0.5][0] < 60.0  # 180 deg over 0.5 s at 1 m/s: 36 deg per 0.1 s, plus the clip's own sway
    assert peak[0.5][1] < peak[0.0][1]  # so do the finite-difference keypoint speeds


def test_skeleton_segments_are_rigid_bones(client: int) -> None:
    """With its feet (WorldConfig.human_feet): 18 keypoints, 15 segments, each a rigid bone of the URDF."""
    human = MocapHuman(client, straight(), feet=True)
    assert len(SKELETON_SEGMENTS) == 15  # the spec's 13 and two feet
    used = {i for pair in SKELETON_SEGMENTS for i in pair}
    assert used == set(range(len(KEYPOINT_NAMES)))
    s = 0.25  # bone lengths of humanoid.urdf (joint origins, unscaled) times globalScaling
    bones = {("left_hip", "left_knee"): 1.686184 * s, ("right_knee", "right_ankle"): 1.639480 * s,
             ("left_shoulder", "left_elbow"): 1.099152 * s, ("right_elbow", "right_wrist"): 1.035788 * s,
             ("left_hip", "right_hip"): 2 * 0.339548 * s, ("pelvis", "chest"): 0.944604 * s,
             # foot box of size (0.708, 0.22, 0.36) at (0.18, -0.09, 0) in the ankle frame: the toe half a width
             # (0.18) short of its front face
             ("left_ankle", "left_toe"): np.hypot(0.18 + 0.354 - 0.18, 0.09) * s}
    for t in np.linspace(0.0, 3.0, 13):
        human.update(t)
        c, d = human.segments()
        assert c.shape == d.shape == (15, 3)
        kp = human.keypoints()
        for n, (a, b) in enumerate(SKELETON_SEGMENTS):
            np.testing.assert_array_equal(c[n], kp[a])
            np.testing.assert_array_equal(d[n], kp[b])
        for (a, b), length in bones.items():
            assert np.linalg.norm(kp[K[a]] - kp[K[b]]) == pytest.approx(length, abs=1e-5)
        assert kp[K["head_top"], 2] > kp[K["neck"], 2] + 0.2
        links = dict(zip(KEYPOINT_NAMES, human._keypoint_links))
        for toe in ("left_toe", "right_toe"):  # inside its foot's collision box, as PyBullet has it
            low, high = (np.asarray(v) for v in p.getAABB(human.body, links[toe], physicsClientId=human.client))
            assert np.all(kp[K[toe]] > low) and np.all(kp[K[toe]] < high)
    # without feet (the default, the spec's skeleton): the same first 16 keypoints and 13 segments
    plain = MocapHuman(client, straight())
    plain.update(1.3)
    human.update(1.3)
    np.testing.assert_array_equal(plain.keypoints(), human.keypoints()[:SPEC_KEYPOINTS])
    assert plain.segments()[0].shape == (SPEC_SEGMENTS, 3)
    np.testing.assert_array_equal(skeleton_segments(SPEC_KEYPOINTS), np.asarray(SKELETON_SEGMENTS[:SPEC_SEGMENTS]))
    with pytest.raises(ValueError, match="keypoints"):
        skeleton_segments(17)
    plain.remove()
    human.remove()


def test_keypoints_are_deterministic(client: int) -> None:
    spec = HumanSpec(waypoints=((0.0, 0.0), (3.0, 1.0), (0.0, 4.0)), speed=1.1, loop="cycle", phase=2.5)
    a = MocapHuman(client, spec)
    other = p.connect(p.DIRECT)
    try:
        b = MocapHuman(other, spec)
        for t in (0.0, 0.37, 5.0, -1.2):
            a.update(t)
            b.update(t)
            np.testing.assert_array_equal(a.keypoints(), b.keypoints())
        a.update(0.37)
        first = a.keypoints().copy()
        a.update(9.0)
        a.update(0.37)
        np.testing.assert_array_equal(a.keypoints(), first)
    finally:
        p.disconnect(other)
        a.remove()


def test_negative_time_walks_backwards_along_the_path(human: MocapHuman) -> None:
    human.update(-0.5)
    expected = HumanPath(human.spec).position(human.spec.phase - 0.5)
    assert np.linalg.norm(human.keypoints()[K["pelvis"], :2] - expected) < 0.05


def test_true_velocity(human: MocapHuman) -> None:
    human.update(1.0)
    before = human.keypoints().copy()
    velocity = human.true_velocity()
    np.testing.assert_array_equal(human.keypoints(), before)  # the pose is restored
    assert velocity.shape == (SPEC_KEYPOINTS, 3)
    frames = raw_frames("walk")
    period = frames[-1, 1] - frames[0, 1]
    mean = np.mean([human.true_velocity(t)[K["pelvis"], :2] for t in np.linspace(0, period, 40, endpoint=False)],
                   axis=0)
    np.testing.assert_allclose(mean, human.spec.speed * DIRECTION, atol=0.03)
    # agrees with a finite difference of update()
    human.update(2.0 - 1e-4)
    behind = human.keypoints().copy()
    human.update(2.0 + 1e-4)
    np.testing.assert_allclose(human.true_velocity(2.0), (human.keypoints() - behind) / 2e-4, atol=1e-2)


def test_collision_shapes_serve_closest_points(human: MocapHuman) -> None:
    human.update(0.0)
    pelvis = human.keypoints()[K["pelvis"]]
    ahead = pelvis + np.append(1.0 * DIRECTION, 0.0)
    box = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.05] * 3,
                                                      physicsClientId=human.client),
                            basePosition=ahead.tolist(), physicsClientId=human.client)
    distance = min(c[8] for c in p.getClosestPoints(human.body, box, 2.0, physicsClientId=human.client))
    p.removeBody(box, physicsClientId=human.client)
    assert 0.5 < distance < 0.95  # the body has volume in front of the pelvis


def test_scale_scales_the_human(client: int) -> None:
    spec = HumanSpec(waypoints=STRAIGHT)  # phase 0: both start at gait phase 0
    small = MocapHuman(client, spec, turn_distance=0.0)
    big = MocapHuman(client, spec, scale=0.3, turn_distance=0.0)
    assert big.distance_per_cycle == pytest.approx(1.2 * small.distance_per_cycle)
    for t in (0.0, 0.4, 0.9):
        small.update(t)
        big.update(1.2 * t)  # the same gait phase: the bigger human's strides are 1.2 times longer
        ratio = big.keypoints()[K["head_top"], 2] / small.keypoints()[K["head_top"], 2]
        assert ratio == pytest.approx(1.2, rel=0.01)
        assert -0.02 < lowest_sole(big) < 0.04
    small.remove()
    big.remove()
    with pytest.raises(ValueError, match="scale"):
        MocapHuman(client, spec, scale=0.0)
    with pytest.raises(ValueError, match="turn_distance"):
        MocapHuman(client, spec, turn_distance=-1.0)


def test_creating_and_removing_humans_leaks_nothing(client: int) -> None:
    baseline = p.getNumBodies(physicsClientId=client)
    for _ in range(3):
        humans = [MocapHuman(client, HumanSpec(waypoints=STRAIGHT, phase=0.1 * i)) for i in range(15)]
        assert p.getNumBodies(physicsClientId=client) == baseline + 15
        for h in humans:
            h.update(0.5)
            h.remove()
        assert p.getNumBodies(physicsClientId=client) == baseline
    humans[0].remove()  # idempotent
    with pytest.raises(RuntimeError):
        humans[0].update(0.0)
    for _ in range(3):  # whole clients come and go
        cid = p.connect(p.DIRECT)
        MocapHuman(cid, straight()).update(1.0)
        p.disconnect(cid)


def test_loading_the_world_prints_nothing(capfd) -> None:
    """The URDF parser's chatter (``b3Warning ... no axis element for Joint``) no longer reaches fd 1 or 2."""
    from cbf_gym.scenarios import get_scenario
    from envs.world import World

    capfd.readouterr()
    world = World(get_scenario("paper"))
    world.reset()
    world.ground_truth(0)
    world.close()
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_the_quiet_humanoid_is_the_shipped_one(client: int) -> None:
    """The copy with explicit spherical-joint axes loads the same body: joints, links and poses as the
    shipped file (both loaded here side by side)."""
    import os

    import pybullet_data

    from envs.humans import humanoid_urdf

    shipped = os.path.join(pybullet_data.getDataPath(), "humanoid", "humanoid.urdf")
    bodies = [p.loadURDF(path, useFixedBase=True, globalScaling=0.25, flags=p.URDF_MAINTAIN_LINK_ORDER,
                         physicsClientId=client) for path in (shipped, humanoid_urdf())]
    n = p.getNumJoints(bodies[0], physicsClientId=client)
    assert n == p.getNumJoints(bodies[1], physicsClientId=client) == 15
    for j in range(n):
        assert p.getJointInfo(bodies[0], j, physicsClientId=client) == p.getJointInfo(bodies[1], j,
                                                                                          physicsClientId=client)
        shapes = [[shape[1:] for shape in p.getCollisionShapeData(body, j, physicsClientId=client)]
                  for body in bodies]  # (shape[0] is the body id)
        assert shapes[0] == shapes[1]
    for body in bodies:  # the same random pose of every joint
        rng_body = np.random.default_rng(0)
        for j in range(n):
            kind = p.getJointInfo(body, j, physicsClientId=client)[2]
            if kind == p.JOINT_SPHERICAL:
                quat = rng_body.normal(size=4)
                p.resetJointStateMultiDof(body, j, (quat / np.linalg.norm(quat)).tolist(), physicsClientId=client)
            elif kind == p.JOINT_REVOLUTE:
                p.resetJointState(body, j, float(rng_body.uniform(-1, 1)), physicsClientId=client)
    for j in range(n):
        a = p.getLinkState(bodies[0], j, computeForwardKinematics=True, physicsClientId=client)
        b = p.getLinkState(bodies[1], j, computeForwardKinematics=True, physicsClientId=client)
        np.testing.assert_array_equal(np.concatenate([np.ravel(x) for x in a[:6]]),
                                      np.concatenate([np.ravel(x) for x in b[:6]]))
    for body in bodies:
        p.removeBody(body, physicsClientId=client)


def test_a_missing_urdf_still_raises(client: int, tmp_path) -> None:
    """PyBullet's own errors surface: loading a file that is not there raises, and so does the copy."""
    from envs.humans import humanoid_urdf

    with pytest.raises(p.error):
        p.loadURDF(str(tmp_path / "missing.urdf"), physicsClientId=client)
    with pytest.raises(FileNotFoundError, match="missing.urdf"):
        humanoid_urdf(source=str(tmp_path / "missing.urdf"), cache_dir=str(tmp_path))
