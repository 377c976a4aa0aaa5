"""The simulated world of the paper's Sec. 5: robots and mocap humans in PyBullet.

The world is kinematic: robots integrate their joint-velocity actions
(eqs. 1-3), humans are posed from motion capture along their preset paths.
PyBullet holds the bodies so that ground truth (``getClosestPoints`` between
collision shapes) and rendering come from the engine, not from the
controllers' segment model.

Each step the world publishes a :class:`WorldSnapshot`: what a controller may
know (robot states and Jacobians, human keypoints *observed so far* and their
finite-difference velocities), never a human's future path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p
import pybullet_data

from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.kinematics import (SEGMENT_ENDPOINTS, MobileManipulator, RobotState, integrate, load_robot,
                                set_robot_state)
from cbf_gym.nominal import target_pose
from cbf_gym.obstacles import BODY_HUMAN, BODY_ROBOT, ObstacleSet
from cbf_gym.scenarios import Scenario
from envs.humans import SKELETON_SEGMENTS, MocapHuman

__all__ = ["World", "WorldSnapshot", "GROUND_TRUTH_RANGE"]

#: Ground-truth distances are searched up to this range (m); farther reads as inf.
GROUND_TRUTH_RANGE = 3.0

_H_A = np.asarray(SKELETON_SEGMENTS)[:, 0]
_H_B = np.asarray(SKELETON_SEGMENTS)[:, 1]
_N_KEYPOINTS = int(np.asarray(SKELETON_SEGMENTS).max()) + 1
_R_A = SEGMENT_ENDPOINTS[:, 0]
_R_B = SEGMENT_ENDPOINTS[:, 1]


@dataclass(frozen=True, eq=False)
class WorldSnapshot:
    """What the controllers may know at one step.

    ``human_keypoints`` (H, K, 3) are the latest observed keypoints and
    ``human_velocity`` their finite difference over the last two
    observations (m/s). ``robot_velocity`` (R, 11) is each robot's last
    applied action. ``valid`` (H, K) marks keypoints observed this step
    (a lost track holds its last known position and reads False).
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

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WorldSnapshot):
            return NotImplemented
        arrays = ("targets", "robot_velocity", "human_keypoints", "human_velocity", "valid")
        return (self.step == other.step and self.time == other.time and self.robots == other.robots
                and all(np.array_equal(getattr(self, k), getattr(other, k)) for k in arrays))

    __hash__ = None  # type: ignore[assignment]

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    def n_humans(self) -> int:
        return int(self.human_keypoints.shape[0])

    def human_obstacles(self) -> ObstacleSet:
        """Every human skeleton segment, bodies numbered by human."""
        h = self.n_humans
        if h == 0:
            return ObstacleSet.empty()
        kp, vel = self.human_keypoints, self.human_velocity
        n_seg = _H_A.size
        return ObstacleSet(kp[:, _H_A].reshape(-1, 3), kp[:, _H_B].reshape(-1, 3),
                           vel[:, _H_A].reshape(-1, 3), vel[:, _H_B].reshape(-1, 3),
                           np.repeat(np.arange(h), n_seg), np.full(h * n_seg, BODY_HUMAN))

    def robot_obstacles(self, robot_index: int) -> ObstacleSet:
        """The 7 segments of every robot other than ``robot_index``, with their velocities."""
        parts = []
        for j, state in enumerate(self.robots):
            if j == robot_index:
                continue
            kv = state.keypoint_jacobians @ self.robot_velocity[j]
            kp = state.keypoints
            n = _R_A.size
            parts.append(ObstacleSet(kp[_R_A], kp[_R_B], kv[_R_A], kv[_R_B], np.zeros(n, dtype=int),
                                     np.full(n, BODY_ROBOT)))
        return ObstacleSet.concatenate(parts)

    def obstacles(self, robot_index: int, include_robots: bool = True) -> ObstacleSet:
        """Everything robot ``robot_index`` must keep away from."""
        humans = self.human_obstacles()
        if not include_robots:
            return humans
        return ObstacleSet.concatenate([humans, self.robot_obstacles(robot_index)])


class World:
    """PyBullet world built from a :class:`~cbf_gym.scenarios.Scenario`."""

    def __init__(self, scenario: Scenario, config: WorldConfig | None = None, robot: RobotConfig | None = None,
                 gui: bool = False) -> None:
        self.config = config or WorldConfig()
        self.robot_config = robot or RobotConfig()
        self.scenario = scenario
        self.model = MobileManipulator(self.robot_config)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        self._closed = False
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.plane = p.loadURDF("plane.urdf", physicsClientId=self.client)
        self._build(scenario)

    # -- construction -------------------------------------------------------
    def _build(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.n_robots = len(scenario.robots)
        self.targets = np.stack([target_pose(np.asarray(r.target, dtype=float)) for r in scenario.robots])
        self.robot_bodies: list[int] = []
        self.robot_joints = None
        for spec in scenario.robots:
            q0 = self._start_q(spec)
            body, joints = load_robot(self.client, self.robot_config, q0)
            self.robot_bodies.append(body)
            self.robot_joints = joints
        self.humans = [MocapHuman(self.client, spec, scale=self.config.human_scale) for spec in scenario.humans]

    def _start_q(self, spec) -> np.ndarray:
        q = np.zeros(10)
        q[:3] = spec.start
        return q

    def rebuild(self, scenario: Scenario) -> None:
        """Replace every body by those of ``scenario`` (same client)."""
        for human in self.humans:
            human.remove()
        for body in self.robot_bodies:
            p.removeBody(body, physicsClientId=self.client)
        self._build(scenario)

    # -- episode ----------------------------------------------------------
    def reset(self) -> WorldSnapshot:
        self.step_count = 0
        self.time = 0.0
        self.q = np.stack([self._start_q(spec) for spec in self.scenario.robots])
        self.nu = np.zeros((self.n_robots, self.robot_config.action_limits.size))
        # Two past observations of the humans give the first velocity estimate.
        previous = self._observe_humans(-self.config.dt)
        current = self._observe_humans(0.0)
        self._human_prev, self._human_now = previous, current
        self._sync_robots()
        return self.snapshot()

    def _observe_humans(self, t: float) -> np.ndarray:
        if not self.humans:
            return np.zeros((0, _N_KEYPOINTS, 3))
        for human in self.humans:
            human.update(t)
        return np.stack([human.keypoints() for human in self.humans])

    def _sync_robots(self) -> None:
        self.states = tuple(self.model.forward(q) for q in self.q)
        for body, q in zip(self.robot_bodies, self.q):
            set_robot_state(self.client, body, q, self.robot_joints)

    def step(self, actions: np.ndarray) -> WorldSnapshot:
        """Apply joint-velocity actions (R, 11), already within limits, for one period."""
        dt = self.config.dt
        self.nu = np.asarray(actions, dtype=float).reshape(self.n_robots, -1).copy()
        self.q = np.stack([integrate(q, nu, dt, self.robot_config) for q, nu in zip(self.q, self.nu)])
        self.step_count += 1
        self.time = self.step_count * dt
        self._human_prev = self._human_now
        self._human_now = self._observe_humans(self.time)
        self._sync_robots()
        return self.snapshot()

    def snapshot(self) -> WorldSnapshot:
        velocity = (self._human_now - self._human_prev) / self.config.dt
        valid = np.ones(self._human_now.shape[:2], dtype=bool)
        return WorldSnapshot(self.step_count, self.time, self.config.dt, self.states, self.targets,
                             self.nu.copy(), self._human_now.copy(), velocity, valid)

    # -- ground truth ---------------------------------------------------------
    def ground_truth(self, robot_index: int, max_range: float = GROUND_TRUTH_RANGE) -> tuple[float, float]:
        """(min distance to any human, min distance to any other robot) between collision shapes (m).

        Negative values are penetrations; ``inf`` means nothing within ``max_range``.
        """
        body = self.robot_bodies[robot_index]
        to_human = min((self._closest(body, h.body, max_range) for h in self.humans), default=np.inf)
        to_robot = min((self._closest(body, other, max_range) for j, other in enumerate(self.robot_bodies)
                        if j != robot_index), default=np.inf)
        return to_human, to_robot

    def _closest(self, a: int, b: int, max_range: float) -> float:
        points = p.getClosestPoints(a, b, max_range, physicsClientId=self.client)
        return min((pt[8] for pt in points), default=np.inf)

    # -- lifetime -------------------------------------------------------------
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
