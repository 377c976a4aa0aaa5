"""The simulated world of the paper's Sec. 5: robots and mocap humans in PyBullet.

The world is kinematic: robots integrate their joint-velocity actions
(eqs. 1-3), humans are posed from motion capture along their preset paths.
PyBullet holds the bodies so that ground truth (``getClosestPoints`` between
collision shapes) and rendering come from the engine, not from the
controllers' segment model. The world's state lives in numpy; a PyBullet body
is moved to the current step only when something reads it
(:attr:`World.robot_bodies`, :attr:`envs.humans.MocapHuman.body`,
:meth:`World.ground_truth`, :meth:`World.pose_bodies`; the GUI viewer every
step).

Each step the world publishes a :class:`WorldSnapshot`: what a controller may
know (robot states and Jacobians, human keypoints *observed so far* and their
finite-difference velocities), never a human's future path.

Humans may come and go: a recorded pedestrian (:class:`cbf_gym.scenarios.ReplayHuman`)
is in the scene from its track's first sample to its last. The snapshot holds
the humans present, each with its stable identity (``human_ids``); one who left
is dropped from it. A pedestrian whose track begins during the episode closer
than ``D_min + WorldConfig.entry_margin`` to a robot (ground truth, whole
bodies) is left out of that episode (:attr:`World.suppressed_entries`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
import pybullet as p
import pybullet_data

from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.core.kinematics import (N_KEYPOINTS, N_NU, SEGMENT_ENDPOINTS, MobileManipulator, RobotState, load_robot,
                                     mecanum_jacobian, set_robot_state)
from cbf_gym.core.nominal import target_pose
from cbf_gym.core.obstacles import BODY_HUMAN, BODY_ROBOT, ObstacleSet, all_finite
from cbf_gym.kernels.robot import gather_segments, integrate_robots
from cbf_gym.scenarios import Scenario
from envs.humans import KEYPOINT_NAMES, SPEC_KEYPOINTS, HumanPoses, MocapHuman, skeleton_segments
from envs.shape_bounds import LinkFeatures, link_features, ordered_link_pairs

__all__ = ["World", "WorldSnapshot", "HumanContact"]

#: Slack (m) of the lower bounds in :meth:`World.ground_truth`: a link pair whose bound is this much
#: farther than the best distance so far is not queried (GJK's tolerance is far below it, so the
#: pruning never drops the minimum).
_BOUND_SLACK = 0.01

#: m, what the gate's first pass adds to each robot's last distance (:meth:`World._nearest`): about what a
#: step can close between a robot's arm and a person's foot (a guess; the answer does not depend on it).
_GUESS_MARGIN = 0.5

#: Gate features of the robot body per (URDF, links) (:meth:`World._shape_features_of_robot`).
_ROBOT_FEATURES: dict = {}

_R_A = SEGMENT_ENDPOINTS[:, 0]
_R_B = SEGMENT_ENDPOINTS[:, 1]
_EMPTY_POINTS = np.zeros((0, 3))  # no human or no other robot: no rows of them
_EMPTY_POINTS.setflags(write=False)


@dataclass(frozen=True, eq=False)
class WorldSnapshot:
    """What the controllers may know at one step.

    ``human_keypoints`` (H, K, 3) are the latest observed keypoints and
    ``human_velocity`` their finite difference over the last two
    observations (m/s), of the ``H`` humans present, whose stable identities
    are ``human_ids`` (H,). ``robot_velocity`` (R, 11) is each robot's last
    applied action. ``valid`` (H, K) marks keypoints observed this step
    (a lost track holds its last known position and reads False) and ``age``
    (H, K) is the time since each keypoint was last observed (s; 0 when
    observed now). The world always observes everything (all valid, age 0);
    sensor faults (``envs/faults.py``) and the shields' tracker
    (:mod:`cbf_gym.shield.tracking`) produce the other cases. A snapshot with NaN
    keypoints (a raw dropout) has no obstacle set: :meth:`human_obstacles`
    raises until a tracker has filled them in.
    """

    step: int
    time: float
    dt: float
    robots: tuple[RobotState, ...]
    targets: np.ndarray
    robot_velocity: np.ndarray
    human_keypoints: np.ndarray
    human_velocity: np.ndarray
    valid: np.ndarray = field(default=None)  # type: ignore[assignment]
    age: np.ndarray = field(default=None)  # type: ignore[assignment]
    config: WorldConfig | None = None  # the world's parameters (dt, d_min, ...): what shields and agents run by
    robot_config: RobotConfig | None = None  # the robots' dimensions and limits
    human_ids: np.ndarray = field(default=None)  # type: ignore[assignment]  # (H,) stable identities (0..H-1 default)
    #: The robots' q, keypoints, keypoint Jacobians and flange poses stacked ((R, ...) each) when the world has
    #: them (the states are views of them), else None: :meth:`robot_arrays` stacks them.
    stacks: tuple[np.ndarray, ...] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        shape = np.shape(self.human_keypoints)[:2]
        if self.valid is None:
            object.__setattr__(self, "valid", np.ones(shape, dtype=bool))
        if self.age is None:
            object.__setattr__(self, "age", np.zeros(shape))
        if self.human_ids is None:
            object.__setattr__(self, "human_ids", np.arange(shape[0]))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WorldSnapshot):
            return NotImplemented
        arrays = ("targets", "robot_velocity", "human_keypoints", "human_velocity", "valid", "age", "human_ids")
        return (self.step == other.step and self.time == other.time and self.robots == other.robots
                and all(np.array_equal(getattr(self, k), getattr(other, k)) for k in arrays))

    __hash__ = None  # type: ignore[assignment]

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    def robot_arrays(self) -> tuple[np.ndarray, ...]:
        """The robots' ``(q (R, 10), keypoints (R, 8, 3), keypoint_jacobians (R, 8, 3, 11), ee_pose (R, 4, 4))``,
        stacked once per snapshot (read-only; the world's own stacks when it has them)."""
        arrays = self.__dict__.get("_stacked")
        if arrays is None:
            arrays = self.stacks
            # the world's stacks, if the states are still their views (not a copy's other robots)
            if arrays is None or len(arrays[1]) != len(self.robots) \
                    or not all(s.keypoints.base is arrays[1] for s in self.robots):
                arrays = tuple(np.stack([getattr(s, name) for s in self.robots])
                               for name in ("q", "keypoints", "keypoint_jacobians", "ee_pose"))
                for a in arrays:
                    a.setflags(write=False)
            self.__dict__["_stacked"] = arrays
        return arrays

    @property
    def n_humans(self) -> int:
        return int(self.human_keypoints.shape[0])

    def _cached(self, key: tuple, build) -> ObstacleSet:
        """The obstacle set ``key`` of this snapshot, built once (the robots of one step share it)."""
        cache = self.__dict__.setdefault("_obstacle_cache", {})
        value = cache.get(key)
        if value is None:
            value = cache[key] = build()
            for arr in (value.c, value.d, value.vc, value.vd, value.body, value.kind, value.margin,
                        value.margin_rate):
                arr.setflags(write=False)  # shared by every caller of this snapshot
        return value

    def human_obstacles(self, lost_track_speed: float = 0.0) -> ObstacleSet:
        """Every human skeleton segment, bodies numbered by human.

        A segment with a stale endpoint (age ``a`` > 0, the older endpoint's)
        gets the margin ``lost_track_speed * a`` (m) growing at
        ``lost_track_speed`` (m/s): the human may have moved that far since it
        was seen (:class:`~cbf_gym.core.obstacles.ObstacleSet`). Raises
        ``ValueError`` on NaN or inf keypoints: a lost track must be held by a
        tracker (:class:`cbf_gym.shield.tracking.HumanTracker`), never dropped.

        Built once per snapshot and speed (the arrays are read-only and shared).
        """
        if self._stale(lost_track_speed):
            return self._cached(("humans", float(lost_track_speed)), lambda: self._human_obstacles(lost_track_speed))
        return self._cached(("humans", 0.0), lambda: self._gathered(None))

    def _stale(self, lost_track_speed: float) -> bool:
        if not lost_track_speed > 0:
            return False
        aged = self.__dict__.get("_aged")  # once per snapshot (its arrays are not changed)
        if aged is None:
            aged = self.__dict__["_aged"] = bool(self.age.any())
        return aged

    def _check_humans(self) -> None:
        if self.__dict__.get("_humans_checked"):  # once per snapshot (its arrays are not changed)
            return
        kp, vel = self.human_keypoints, self.human_velocity
        if not all_finite(kp, vel):
            bad = np.flatnonzero(~(np.isfinite(kp).all(axis=(1, 2)) & np.isfinite(vel).all(axis=(1, 2)))).tolist()
            raise ValueError(f"human_obstacles: humans {bad} have NaN or inf keypoints or velocities (a lost "
                             "track); hold them with cbf_gym.shield.tracking.HumanTracker (the shields do) instead of "
                             "reading them as free space")
        self.__dict__["_humans_checked"] = True

    def _human_obstacles(self, lost_track_speed: float) -> ObstacleSet:
        """The humans' segments with the margins of their stale endpoints (a lost track)."""
        seg = self._gathered(None)
        segments = skeleton_segments(self.human_keypoints.shape[1])  # the spec's 13, or 15 with the feet
        age = np.maximum(self.age[:, segments[:, 0]], self.age[:, segments[:, 1]]).reshape(-1)
        margin = lost_track_speed * age
        rate = np.where(age > 0, float(lost_track_speed), 0.0)
        build = ObstacleSet.trusted
        if not (np.all(np.isfinite(margin)) and np.all(margin >= 0)):  # ages come from outside: check them
            build = ObstacleSet
        return build(seg.c, seg.d, seg.vc, seg.vd, seg.body, seg.kind, margin, rate)

    def _gathered(self, robot_index: int | None, humans: bool = True) -> ObstacleSet:
        """The humans' segments (no margins; none unless ``humans``), then, unless ``robot_index`` is None, the
        other robots': one stack of points and one of velocities, each segment end one take of rows fixed per
        layout (:func:`_layout`)."""
        others = [] if robot_index is None else [j for j in range(len(self.robots)) if j != robot_index]
        h = k = 0
        if humans:
            self._check_humans()
            h, k = self.human_keypoints.shape[:2]
        a, b, body, kind, zeros = _layout(h, k, len(others))
        if not a.size:
            return ObstacleSet.empty()
        points = [self.robots[j].keypoints for j in others]
        velocities = [self.robots[j].keypoint_jacobians @ self.robot_velocity[j] for j in others]
        points, velocities = (_EMPTY_POINTS if not p else p[0] if len(p) == 1 else np.concatenate(p)
                              for p in (points, velocities))
        f64 = np.float64
        human_points, human_velocity = (np.asarray(x, f64).reshape(-1, 3) if humans else _EMPTY_POINTS
                                        for x in (self.human_keypoints, self.human_velocity))
        c, d, vc, vd = gather_segments(human_points, human_velocity, np.asarray(points, f64),
                                       np.asarray(velocities, f64), a, b)  # rows a, b of the humans' then the robots'
        return ObstacleSet.trusted(c, d, vc, vd, body, kind, zeros, zeros, has_margin=False)

    def robot_obstacles(self, robot_index: int) -> ObstacleSet:
        """The 7 segments of every robot other than ``robot_index``, with their velocities, a body each (cached)."""
        return self._cached(("others", robot_index), lambda: self._gathered(robot_index, humans=False))

    def obstacles(self, robot_index: int, include_robots: bool = True,
                  lost_track_speed: float = 0.0) -> ObstacleSet:
        """Everything robot ``robot_index`` must keep away from (``lost_track_speed``: :meth:`human_obstacles`):
        the humans' segments, then the other robots' (bodies numbered after the humans').

        Built once per snapshot and arguments (read-only arrays, shared).
        """
        if not include_robots:
            return self.human_obstacles(lost_track_speed)
        if self._stale(lost_track_speed):
            humans = self.human_obstacles(lost_track_speed)
            return self._cached(("all", robot_index, float(lost_track_speed)),
                                lambda: ObstacleSet.concatenate([humans, self.robot_obstacles(robot_index)]))
        return self._cached(("all", robot_index, 0.0), lambda: self._gathered(robot_index))


@functools.lru_cache(maxsize=None)
def _layout(n_humans: int, n_keypoints: int, n_robots: int) -> tuple[np.ndarray, ...]:
    """The obstacle set's layout of ``n_humans`` humans (``n_keypoints`` each) and ``n_robots`` other robots, over
    the stacked points (the humans' keypoints, then each robot's 8): the rows of every segment's two ends (a, b),
    its body (the humans', then each robot after them), its kind, and zeros for the margins. Read-only."""
    segments = skeleton_segments(n_keypoints) if n_humans else np.zeros((0, 2), dtype=np.int64)
    human_rows = (np.arange(n_humans)[:, None] * n_keypoints + segments[None, :, 0]).reshape(-1), \
        (np.arange(n_humans)[:, None] * n_keypoints + segments[None, :, 1]).reshape(-1)
    base = n_humans * n_keypoints + np.arange(n_robots)[:, None] * N_KEYPOINTS
    robot_rows = (base + _R_A[None]).reshape(-1), (base + _R_B[None]).reshape(-1)
    n_seg = segments.shape[0]
    out = (np.concatenate([human_rows[0], robot_rows[0]]), np.concatenate([human_rows[1], robot_rows[1]]),
           np.concatenate([np.repeat(np.arange(n_humans), n_seg), n_humans + np.repeat(np.arange(n_robots), _R_A.size)]),
           np.concatenate([np.full(n_humans * n_seg, BODY_HUMAN), np.full(n_robots * _R_A.size, BODY_ROBOT)]),
           np.zeros(n_seg * n_humans + _R_A.size * n_robots))
    for arr in out:
        arr.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class HumanContact:
    """The closest pair of points between one robot and the humans, from PyBullet (ground truth).

    Attributes:
        distance: ``getClosestPoints`` distance (m); 0 or less is a contact (negative: penetration depth).
        human: Index of the human.
        robot_link: PyBullet link of the robot that carries ``robot_point``.
        robot_point: Closest point on the robot's collision shape, world frame, shape (3,) (m).
        human_point: Closest point on the human's collision shape, shape (3,) (m).
        direction: Unit vector from the robot towards the human, shape (3,): PyBullet's contact normal
            reversed (``contactNormalOnB`` points from the human, body B, to the robot), which stays
            defined in a penetration, where ``human_point - robot_point`` points the other way.
        robot_point_velocity: Velocity of the robot's material point at ``robot_point`` over the last
            step (m/s), shape (3,): its displacement from the previous step's pose of ``robot_link`` to
            this step's, divided by ``dt``. What the robot actually did (the applied action integrated by
            :func:`~cbf_gym.core.kinematics.integrate`, joint-position clipping included); zeros at reset.
    """

    distance: float
    human: int
    robot_link: int
    robot_point: np.ndarray
    human_point: np.ndarray
    direction: np.ndarray
    robot_point_velocity: np.ndarray

    @property
    def robot_approach_speed(self) -> float:
        """The robot point's velocity component towards the human, ``robot_point_velocity . direction`` (m/s)."""
        return float(self.robot_point_velocity @ self.direction)


def _episode_seed(seed: int | None, name: str) -> int:
    """The reactive humans' seed: the episode's, or a stable one of the scenario's name."""
    if seed is not None:
        return int(seed) % 2**32
    import zlib

    return zlib.crc32(name.encode())


def _next_waypoint(path) -> np.ndarray:
    """Where a scripted human's path heads at t = 0: the next vertex along its walk."""
    edge, _, sign = path._locate(path.spec.phase)
    edge, sign = int(edge), float(sign)
    return np.asarray(path._vertices[edge + 1] if sign > 0 else path._vertices[edge], dtype=float)


def _scaled(spec, speed: float):
    """A scripted human's spec walking at ``speed`` x its speed (``WorldConfig.human_speed_scale``); a recorded
    pedestrian walks as recorded."""
    if speed == 1.0 or not hasattr(spec, "speed"):
        return spec
    return replace(spec, speed=spec.speed * speed)


class World:
    """PyBullet world built from a :class:`~cbf_gym.scenarios.Scenario`."""

    def __init__(self, scenario: Scenario, config: WorldConfig | None = None, robot: RobotConfig | None = None,
                 gui: bool = False) -> None:
        self.config = config or WorldConfig()
        self.robot_config = robot or RobotConfig()
        self.scenario = scenario
        self.model = MobileManipulator(self.robot_config)
        # The arguments of the kinematics step (cbf_gym.kernels.robot.integrate_robots), once per world.
        self._mecanum = mecanum_jacobian(self.robot_config)
        self._arm_limits = self.robot_config.arm_position_limits
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        self.gui = bool(gui)
        self._closed = False
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.plane = p.loadURDF("plane.urdf", physicsClientId=self.client)
        self._spare_humans: list[int] = []  # hidden humanoids of an earlier scenario, reused by the next
        self._build(scenario)

    # -- construction -------------------------------------------------------
    def _build(self, scenario: Scenario, bodies: list[int] | tuple = ()) -> None:
        """Bodies of ``scenario``; ``bodies``: robot bodies already loaded (:attr:`robot_joints` kept) to re-pose."""
        self.scenario = scenario
        self.n_robots = len(scenario.robots)
        self.targets = np.stack([target_pose(np.asarray(r.target, dtype=float)) for r in scenario.robots])
        if not bodies:
            self.robot_joints = None
        self._robot_ids: list[int] = []
        for j, spec in enumerate(scenario.robots):
            q0 = self._start_q(spec)
            if j < len(bodies):
                set_robot_state(self.client, bodies[j], q0, self.robot_joints)
                self._robot_ids.append(bodies[j])
                continue
            body, joints = load_robot(self.client, self.robot_config, q0)
            self._robot_ids.append(body)
            self.robot_joints = joints
        self._robot_links = [tuple(link for link in range(p.getNumJoints(body, physicsClientId=self.client))
                                   if p.getCollisionShapeData(body, link, physicsClientId=self.client))
                             for body in self._robot_ids]
        self._robot_posed = [True] * self.n_robots
        speed = self.config.human_speed_scale  # WorldConfig: every scripted human's speed times this
        #: Every human of the scenario, present now or not (:attr:`humans`: those present).
        spare = self._spare_humans
        self.all_humans = [MocapHuman(self.client, _scaled(spec, speed), scale=self.config.human_scale,
                                      feet=self.config.human_feet, body=spare.pop() if spare else None)
                           for spec in scenario.humans]
        #: Each human's stable identity: a recorded pedestrian's id, else its index in the scenario.
        self.all_human_ids = np.array([getattr(spec, "id", k) for k, spec in enumerate(scenario.humans)], dtype=np.int64)
        if np.unique(self.all_human_ids).size != self.all_human_ids.size:
            raise ValueError(f"scenario {scenario.name!r}: two humans share an identity")
        self._entering = np.array([np.isfinite(h.path.start) for h in self.all_humans], dtype=bool)
        #: Whether a human may come or go (a recorded pedestrian); else every human is there at every step.
        self._transient = any(np.isfinite(h.path.start) or np.isfinite(h.path.end) for h in self.all_humans)
        #: The humans' poses, posed together every step (a human reads its own row).
        self._poses = HumanPoses(self.all_humans) if self.all_humans else None
        #: Reactive humans (``WorldConfig.human_motion``): a navground crowd drives the scripted humans, who
        #: start where their paths start and head first for their paths' next waypoints (:mod:`envs.crowd`).
        self.reactive = self.config.human_motion == "reactive"
        if self.reactive and self._entering.any():
            raise ValueError(f"world.human_motion='reactive' drives a scenario's scripted humans; scenario "
                             f"{scenario.name!r} replays recorded pedestrians (human_motion must stay 'scripted')")
        self.crowd = None
        self._present = np.ones(len(self.all_humans), dtype=bool)
        self.humans = list(self.all_humans)
        # The ground-truth gate's features (envs/shape_bounds.py), computed once per process and body type.
        self._robot_features = self._shape_features_of_robot() if self._robot_ids else None
        self._human_features = self.all_humans[0].shape_features() if self.all_humans else None
        if any(h.collision_links != self.all_humans[0].collision_links for h in self.all_humans):
            raise ValueError("humans of one world must share their collision links")

    def _shape_features_of_robot(self) -> LinkFeatures:
        """The gate's features of the robot body (:func:`envs.shape_bounds.link_features`), once per URDF."""
        key = (self.model.urdf_path, self._robot_links[0])
        features = _ROBOT_FEATURES.get(key)
        if features is None:
            body, state = self._robot_ids[0], {}

            def random_pose(rng: np.random.Generator) -> None:
                state["q"] = self._random_robot_pose(0, rng)

            features = _ROBOT_FEATURES[key] = link_features(self.client, body, self._robot_links[0],
                                                            lambda: self.model.forward(state["q"]).keypoints,
                                                            random_pose, platform=lambda: state["q"][:3])
            set_robot_state(self.client, body, self._start_q(self.scenario.robots[0]), self.robot_joints)
            self._robot_posed[0] = True  # back at its start pose, as loaded
        return features

    def _random_robot_pose(self, j: int, rng: np.random.Generator) -> np.ndarray:
        """Pose robot ``j``'s PyBullet body at a random q (|x|, |y| <= 3 m, arm within limits) and return q.

        For the gate's rigidity sampling and its tests; the body is re-posed at the current step when needed.
        """
        q = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi, 1),
                            rng.uniform(-1, 1, 7) * self.robot_config.arm_position_limits])
        set_robot_state(self.client, self._robot_ids[j], q, self.robot_joints)
        self._robot_posed[j] = False
        return q

    def _start_q(self, spec) -> np.ndarray:
        q = np.zeros(10)
        q[:3] = spec.start
        return q

    def rebuild(self, scenario: Scenario) -> None:
        """Replace every body by those of ``scenario`` (same client).

        Robot bodies are kept and re-posed, and only the missing ones loaded: PyBullet does not give back
        all the memory of a removed robot (about 1.5 MB per load and remove of this URDF, measured), which
        over a training run's resets added up to gigabytes. Humanoids are hidden and handed to the next
        scenario's humans (:meth:`envs.humans.MocapHuman.release`): loading one took most of a reset.
        """
        self._spare_humans += [body for body in (human.release() for human in self.all_humans) if body is not None]
        keep = self._robot_ids[:len(scenario.robots)]
        for body in self._robot_ids[len(scenario.robots):]:
            p.removeBody(body, physicsClientId=self.client)
        self._build(scenario, bodies=keep)

    # -- PyBullet bodies, posed when needed ------------------------------------------
    @property
    def robot_bodies(self) -> list[int]:
        """PyBullet body ids of the robots, posed at the current step when read.

        The world keeps its state in numpy (:attr:`q`, :attr:`states`) and
        moves a PyBullet body only when something reads it: this property,
        :meth:`ground_truth`, :meth:`pose_bodies`. Humans do the same
        (:attr:`envs.humans.MocapHuman.body`).
        """
        for j in range(self.n_robots):
            self._pose_robot(j)
        return list(self._robot_ids)

    def _pose_robot(self, j: int) -> int:
        if not self._robot_posed[j]:
            set_robot_state(self.client, self._robot_ids[j], self.q[j], self.robot_joints)
            self._robot_posed[j] = True
        return self._robot_ids[j]

    def pose_bodies(self) -> None:
        """Move every PyBullet body to the current step (before rendering or direct PyBullet queries)."""
        for j in range(self.n_robots):
            self._pose_robot(j)
        for human, present in zip(self.all_humans, self._present):
            if present:
                human.body  # noqa: B018  (reading the property poses the human)
            else:
                human.hide()  # out of the scene: out of sight

    # -- episode ----------------------------------------------------------
    def reset(self, seed: int | None = None) -> WorldSnapshot:
        """Start an episode; ``seed`` seeds the reactive humans (their speeds, targets, who sees the robots;
        default: from the scenario's name), so the same seed gives the same episode."""
        self.step_count = 0
        self.time = 0.0
        self.q = np.stack([self._start_q(spec) for spec in self.scenario.robots])
        self.q_previous = self.q.copy()  # the robots' q one step ago (at reset: the start)
        self.nu = np.zeros((self.n_robots, self.robot_config.action_limits.size))
        #: Recorded pedestrians left out of this episode: their track began this close to a robot (module docstring).
        self.suppressed_entries = 0
        self._suppressed = np.zeros(len(self.all_humans), dtype=bool)
        self._present = np.zeros(len(self.all_humans), dtype=bool)
        self._sync_robots()
        # Each robot's last ground-truth distances, to the humans and to the robots: the gate's first guess.
        self._truth_guess = (np.full(self.n_robots, np.inf), np.full(self.n_robots, np.inf))
        if self.reactive and self.all_humans:
            from envs.crowd import ReactiveCrowd

            starts = np.array([h.path.state(0.0)[0] for h in self.all_humans])
            targets = np.array([_next_waypoint(h.path) for h in self.all_humans])
            self.crowd = ReactiveCrowd(self.config, starts, _episode_seed(seed, self.scenario.name), targets=targets,
                                       robot=self.robot_config)
            self._crowd_state = self.crowd.state()
        self._human_now = None  # no previous step: every human present is seen afresh
        self._human_now = self._observe_humans(0.0)
        return self.snapshot()

    def _pose_humans(self, rows: list[int], t: float) -> None:
        """Pose humans ``rows`` (indices into :attr:`all_humans`) at ``t``, in one batch: along their paths, or
        where the crowd has put them (reactive humans)."""
        if self.crowd is None:
            self._poses.pose(rows, t)
            return
        state = self._crowd_state
        self._poses.pose(rows, t, (state.position[rows], state.heading[rows], state.distance[rows],
                                   np.hypot(state.velocity[rows, 0], state.velocity[rows, 1])))

    def _observe_humans(self, t: float) -> np.ndarray:
        """Pose the humans present at ``t`` and return their keypoints (H, K, 3); keep the previous step's as
        :attr:`_human_prev` (for a human who just entered, its pose one period earlier on its path)."""
        k = len(KEYPOINT_NAMES) if self.config.human_feet else SPEC_KEYPOINTS
        was = self._present
        previous = self._human_now
        if previous is not None and not self._transient:  # every human is there at every step
            rows = self._rows
            self._human_prev = previous
        else:
            now = ~self._suppressed
            if self._transient:
                now &= np.array([h.path.present(t) for h in self.all_humans], dtype=bool)
                entered = np.flatnonzero(now & ~was & self._entering)
                if entered.size:
                    now[entered[self._too_close(entered, t)]] = False
            if previous is not None and np.array_equal(now, was):  # the same humans as one step ago
                rows = self._rows
                self._human_prev = previous
            else:
                rows = self._seen(now, was, previous, t, k)
        if not rows.size:
            return np.zeros((0, k, 3))
        self._pose_humans(rows, t)
        keypoints = self._poses.keypoints
        return keypoints if rows.size == keypoints.shape[0] else keypoints[rows]

    def _seen(self, now: np.ndarray, was: np.ndarray, previous: np.ndarray | None, t: float, k: int) -> np.ndarray:
        """The humans present change to ``now`` (or the episode starts): their rows (indices into
        :attr:`all_humans`) and :attr:`_human_prev`; a human first seen gets its pose one period earlier on its
        path, or, a reactive human (who starts at rest), its pose now; one who left is hidden."""
        rows = np.flatnonzero(now)
        old_rows = {} if previous is None else {int(j): row for row, j in enumerate(np.flatnonzero(was))}
        fresh = [j for j in rows.tolist() if j not in old_rows]
        if fresh:
            if self.crowd is None:
                self._poses.pose(fresh, t - self.config.dt)
            else:
                self._pose_humans(fresh, t)
        prev = np.empty((rows.size, k, 3))
        for row, j in enumerate(rows.tolist()):
            prev[row] = previous[old_rows[j]] if j in old_rows else self._poses.keypoints[j]
        for j in np.flatnonzero(was & ~now).tolist():
            self.all_humans[j].hide()
        self._present = now
        self._rows = rows
        self.humans = [self.all_humans[j] for j in rows.tolist()]
        self.human_ids = self.all_human_ids[rows]
        self._human_prev = prev
        return rows

    def _too_close(self, humans: np.ndarray, t: float) -> np.ndarray:
        """Which of the entering ``humans`` (indices into :attr:`all_humans`) begin closer than
        ``D_min + entry_margin`` to a robot (ground truth at ``t``); they are suppressed for the episode."""
        limit = self.config.d_min + self.config.entry_margin
        close = np.zeros(humans.size, dtype=bool)
        for n, j in enumerate(humans.tolist()):
            human = self.all_humans[j]
            human.update(t)
            body = human.body
            for r in range(self.n_robots):
                if p.getClosestPoints(self._pose_robot(r), body, limit, physicsClientId=self.client):
                    close[n] = True
                    break
        if close.any():
            self._suppressed[humans[close]] = True
            self.suppressed_entries += int(close.sum())
            for j in humans[close].tolist():
                self.all_humans[j].hide()
        return close

    def _sync_robots(self, previous: np.ndarray | None = None) -> None:
        """Robot states at :attr:`q`, every robot's in one compiled call; a robot whose q equals ``previous``
        (it did not move) keeps its PyBullet pose."""
        self.states, self._stacks = self.model.forward_many(self.q, stacked=True)  # states: views of the stacks
        moved = [True] * self.n_robots if previous is None else (self.q != previous).any(axis=1).tolist()
        for j, move in enumerate(moved):
            if move:
                self._robot_posed[j] = False  # posed in PyBullet when needed (robot_bodies)
        if self.gui:
            self.pose_bodies()  # the viewer shows the current step

    def step(self, actions: np.ndarray) -> WorldSnapshot:
        """Apply joint-velocity actions (R, 11), already within limits, for one period."""
        dt = self.config.dt
        self.nu = np.array(actions, dtype=float).reshape(self.n_robots, -1)
        if self.nu.shape[1] != N_NU or not np.isfinite(self.nu).all():
            raise ValueError(f"actions must be finite, shape ({self.n_robots}, {N_NU}); got {np.shape(actions)}")
        previous = self.q_previous = self.q
        self.q = integrate_robots(self.q, self.nu, dt, self._mecanum, self._arm_limits)  # integrate(), all robots
        self.step_count += 1
        self.time = self.step_count * dt
        if self.crowd is not None:  # the humans react to the robots as they were, while both move
            self._crowd_state = self.crowd.step(*self._platforms(previous), dt, self._arm_points())
        self._sync_robots(previous)
        self._human_now = self._observe_humans(self.time)
        return self.snapshot()

    def _platforms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The platforms' poses (R, 3) at ``q`` and their world velocities (R, 2) under the applied actions."""
        velocity = np.stack([(s.keypoint_jacobians[:4].mean(axis=0) @ nu)[:2] for s, nu in zip(self.states, self.nu)])
        return q[:, :3].copy(), velocity

    def _arm_points(self) -> np.ndarray:
        """The arm joints' floor projections (R, 4, 2) as the humans see them (discs, :mod:`envs.crowd`)."""
        return np.stack([s.keypoints[4:8, :2] for s in self.states])

    def snapshot(self) -> WorldSnapshot:
        velocity = (self._human_now - self._human_prev) / self.config.dt
        valid = np.ones(self._human_now.shape[:2], dtype=bool)
        return WorldSnapshot(self.step_count, self.time, self.config.dt, self.states, self.targets,
                             self.nu.copy(), self._human_now.copy(), velocity, valid, config=self.config,
                             robot_config=self.robot_config, human_ids=self.human_ids.copy(), stacks=self._stacks)

    # -- ground truth ---------------------------------------------------------
    def ground_truth(self, robot_index: int, max_range: float | None = None) -> tuple[float, float]:
        """(min distance to any human, min distance to any other robot) between collision shapes (m).

        Negative values are penetrations; ``inf`` means nothing within ``max_range`` (default: the world's
        ``truth_range``). One robot of :meth:`ground_truths`, which computes them all in one pass.
        """
        to_human, to_robot = self._ground_truth(np.array([robot_index], dtype=np.int64), max_range)
        return float(to_human[0]), float(to_robot[0])

    def ground_truths(self, max_range: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Every robot's :meth:`ground_truth`: (distances to the humans (R,), to the other robots (R,)) (m).

        The value is the minimum over every (robot link, other link) pair of what
        ``getClosestPoints(robot, other, max_range)`` reports, found by branch and
        bound: every pair gets a proven lower bound of its distance from the
        keypoints, eq. (gate) of :mod:`envs.shape_bounds` (segments rigid in each
        link, minus how far the link's collision shape reaches from them), with no
        PyBullet call; pairs are queried one at a time (``linkIndexA``/``linkIndexB``)
        in the order of their bounds, each only as far as the best distance so far
        (PyBullet answers a farther pair sooner), and the search stops at the first
        pair whose bound exceeds the best distance so far (plus :data:`_BOUND_SLACK`)
        or ``max_range``. Pairs that may touch (bound at most 0) are always queried.
        No skipped pair could be closer, so the result is the one of the
        whole-body query; a body is posed in PyBullet only when one of its pairs
        is queried, and a step with nothing within reach costs no PyBullet call.
        The bounds of every robot against the humans, and against the other
        robots, are each one compiled call (:func:`envs.shape_bounds.ordered_link_pairs`), first only out to
        each robot's last distance plus :data:`_GUESS_MARGIN`, the whole way only when the search may go on
        past that (:meth:`_nearest`).
        """
        return self._ground_truth(np.arange(self.n_robots, dtype=np.int64), max_range)

    def _ground_truth(self, robots: np.ndarray, max_range: float | None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`ground_truths` of ``robots`` (indices, (Q,) int64)."""
        max_range = self.config.truth_range if max_range is None else float(max_range)
        cutoff = max_range + _BOUND_SLACK
        keypoints = self._stacks[1]  # the kinematics' (R, 8, 3), read-only
        frames = np.ascontiguousarray(self.q[:, :3])  # the platforms' poses: eq. (box) of the gate
        to_human = to_robot = [np.inf] * robots.size
        guess_human, guess_robot = self._truth_guess
        if self.humans:
            to_human = self._nearest(robots, keypoints, frames, self._human_now, self._human_features, False,
                                     lambda n: self.humans[n].body, cutoff, max_range, guess_human)
        if self.n_robots > 1:
            to_robot = self._nearest(robots, keypoints, frames, keypoints, self._robot_features, True,
                                     self._pose_robot, cutoff, max_range, guess_robot)
        return np.array(to_human), np.array(to_robot)

    def _nearest(self, robots: np.ndarray, keypoints: np.ndarray, frames: np.ndarray, keypoints_b: np.ndarray,
                 features_b: LinkFeatures, same: bool, body: Callable[[int], int], cutoff: float, max_range: float,
                 guess: np.ndarray) -> list[float]:
        """Each of ``robots``' smallest distance to the bodies ``keypoints_b`` (:meth:`ground_truths`).

        The gate first lists only the pairs whose bound is below each robot's last distance plus
        :data:`_GUESS_MARGIN` (``guess``, updated here): in a crowd, most of the thousands within
        ``max_range`` are then not bounded at all. A robot whose search could still go on past that
        (every listed pair queried, the best distance not below the first cutoff) is searched again with the
        whole cutoff. The pairs below a cutoff and their order are what the whole cutoff gives, so the
        answer is the one-pass answer.
        """
        first = np.minimum(guess[robots] + _GUESS_MARGIN, cutoff)
        found = ordered_link_pairs(robots, keypoints, self._robot_features, keypoints_b, features_b, same, first,
                                   frames)
        best = self._search(robots, found, body, features_b.links, max_range)
        again = [k for k, value in enumerate(best) if first[k] < cutoff
                 and first[k] - _BOUND_SLACK < min(value, max_range)]
        if again:
            rows = robots[again]
            found = ordered_link_pairs(rows, keypoints, self._robot_features, keypoints_b, features_b, same,
                                       cutoff, frames)
            for k, value in zip(again, self._search(rows, found, body, features_b.links, max_range,
                                                    [best[k] for k in again])):
                best[k] = value
        guess[robots] = best
        return best

    def _search(self, robots: np.ndarray, found: tuple[np.ndarray, np.ndarray, np.ndarray],
                body: Callable[[int], int], links: tuple[int, ...], max_range: float,
                best: list[float] | None = None) -> list[float]:
        """The smallest ``getClosestPoints`` distance of each of ``robots`` to the bodies, by branch and bound.

        ``found`` are each robot's link pairs within reach in the order of their bounds
        (:func:`envs.shape_bounds.ordered_link_pairs`), ``links`` the links of each body; ``body(n)`` poses
        body ``n`` and returns its id; ``best`` the distances found so far (default ``inf``). (Raising the
        bounds to the links' AABB distances first cost one ``getAABB`` per link of every body within reach and
        did not pay for itself: the same distances, slower; docs/design.md.)
        """
        start, pairs, bounds = found
        best = [np.inf] * robots.size if best is None else list(best)
        if not bounds.size:
            return best
        start = start.tolist()
        a_links = self._robot_features.links
        ids: dict[int, int] = {}  # body n -> its PyBullet id, posed at its first query
        for k, i in enumerate(robots.tolist()):
            if start[k] == start[k + 1]:
                continue
            a = self._pose_robot(i)
            nearest, reach = best[k], np.inf
            # The search stops at its first pair out of reach, usually within a few of a crowd's thousands:
            # the pairs become Python numbers in growing chunks, not all at once.
            row, end, chunk, searching = start[k], start[k + 1], 8, True
            while searching and row < end:
                stop = min(row + chunk, end)
                for (link_a, other, link_b), lower in zip(pairs[row:stop].tolist(), bounds[row:stop].tolist()):
                    reach = min(nearest, max_range)
                    if lower - _BOUND_SLACK >= reach:
                        searching = False
                        break
                    b = ids.get(other)
                    if b is None:
                        b = ids[other] = body(other)
                    # Asked only as far as the best so far (0 after a penetration: deeper ones are still
                    # reported): a pair no closer cannot lower the minimum, and PyBullet answers it faster.
                    for point in p.getClosestPoints(a, b, max(reach, 0.0), linkIndexA=a_links[link_a],
                                                    linkIndexB=links[link_b], physicsClientId=self.client):
                        if point[8] < nearest:
                            nearest = point[8]
                row, chunk = stop, 2 * chunk
            best[k] = nearest
        return best

    def human_contact(self, robot_index: int, max_range: float | None = None) -> HumanContact | None:
        """The closest points between robot ``robot_index`` and any human, or None if none within ``max_range``.

        Whole-body ``getClosestPoints`` between the robot and each humanoid (the query that
        :meth:`ground_truth` reproduces by branch and bound, so ``distance`` equals its first value); meant
        for the rare steps that need the points (a contact), not for every step. The robot point's velocity
        is its displacement over the last step (:class:`HumanContact`): the point is fixed in its link's frame
        at this step, and the link is posed at the previous step's q to find where that point was.
        """
        max_range = self.config.truth_range if max_range is None else float(max_range)
        if not self.humans:
            return None
        body = self._pose_robot(robot_index)
        best = None
        for n, human in enumerate(self.humans):
            for point in p.getClosestPoints(body, human.body, max_range, physicsClientId=self.client):
                if best is None or point[8] < best[0][8]:
                    best = (point, n)
        if best is None:
            return None
        point, n = best
        link = int(point[3])
        robot_point = np.asarray(point[5], dtype=float)
        frame_now = self._link_frame(body, link)
        local = frame_now[:3, :3].T @ (robot_point - frame_now[:3, 3])
        set_robot_state(self.client, body, self.q_previous[robot_index], self.robot_joints)
        frame_before = self._link_frame(body, link)
        self._robot_posed[robot_index] = False  # posed at the current step again when next needed
        before = frame_before[:3, :3] @ local + frame_before[:3, 3]
        normal = np.asarray(point[7], dtype=float)  # on B (the human), pointing towards A (the robot)
        return HumanContact(float(point[8]), n, link, robot_point, np.asarray(point[6], dtype=float), -normal,
                            (robot_point - before) / self.config.dt)

    def _link_frame(self, body: int, link: int) -> np.ndarray:
        """World pose (4, 4) of a link's URDF frame (link -1: the base) as PyBullet has it posed now."""
        if link < 0:
            position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        else:
            position, orientation = p.getLinkState(body, link, computeForwardKinematics=True,
                                                   physicsClientId=self.client)[4:6]
        frame = np.eye(4)
        frame[:3, :3] = np.asarray(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        frame[:3, 3] = position
        return frame

    # -- lifetime -------------------------------------------------------------
    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has disconnected the PyBullet client (the world cannot be used again)."""
        return self._closed

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
