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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pybullet as p
import pybullet_data

from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.kinematics import (SEGMENT_ENDPOINTS, MobileManipulator, RobotState, integrate, load_robot,
                                set_robot_state)
from cbf_gym.nominal import target_pose
from cbf_gym.obstacles import BODY_HUMAN, BODY_ROBOT, ObstacleSet
from cbf_gym.scenarios import Scenario
from envs.humans import SKELETON_SEGMENTS, MocapHuman, link_aabbs

__all__ = ["World", "WorldSnapshot", "GROUND_TRUTH_RANGE"]

#: Ground-truth distances are searched up to this range (m); farther reads as inf.
GROUND_TRUTH_RANGE = 3.0
#: Slack (m) of the AABB lower bound in :meth:`World.ground_truth`: a link pair whose boxes are
#: this much farther apart than the best distance so far is not queried (margins and GJK's
#: tolerance are far below it, so the pruning never drops the minimum).
_AABB_SLACK = 0.01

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
    (a lost track holds its last known position and reads False) and ``age``
    (H, K) is the time since each keypoint was last observed (s; 0 when
    observed now). The world always observes everything (all valid, age 0);
    sensor faults (``envs/faults.py``) and the shields' tracker
    (:mod:`cbf_gym.tracking`) produce the other cases. A snapshot with NaN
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

    def __post_init__(self) -> None:
        shape = np.shape(self.human_keypoints)[:2]
        if self.valid is None:
            object.__setattr__(self, "valid", np.ones(shape, dtype=bool))
        if self.age is None:
            object.__setattr__(self, "age", np.zeros(shape))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WorldSnapshot):
            return NotImplemented
        arrays = ("targets", "robot_velocity", "human_keypoints", "human_velocity", "valid", "age")
        return (self.step == other.step and self.time == other.time and self.robots == other.robots
                and all(np.array_equal(getattr(self, k), getattr(other, k)) for k in arrays))

    __hash__ = None  # type: ignore[assignment]

    @property
    def n_robots(self) -> int:
        return len(self.robots)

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
        was seen (:class:`~cbf_gym.obstacles.ObstacleSet`). Raises
        ``ValueError`` on NaN or inf keypoints: a lost track must be held by a
        tracker (:class:`cbf_gym.tracking.HumanTracker`), never dropped.

        Built once per snapshot and speed (the arrays are read-only and shared).
        """
        stale = lost_track_speed > 0 and bool(self.age.any())
        return self._cached(("humans", float(lost_track_speed) if stale else 0.0),
                            lambda: self._human_obstacles(lost_track_speed if stale else 0.0))

    def _human_obstacles(self, lost_track_speed: float) -> ObstacleSet:
        h = self.n_humans
        if h == 0:
            return ObstacleSet.empty()
        kp, vel = self.human_keypoints, self.human_velocity
        if not (np.isfinite(kp).all() and np.isfinite(vel).all()):
            bad = np.flatnonzero(~(np.isfinite(kp).all(axis=(1, 2)) & np.isfinite(vel).all(axis=(1, 2)))).tolist()
            raise ValueError(f"human_obstacles: humans {bad} have NaN or inf keypoints or velocities (a lost "
                             "track); hold them with cbf_gym.tracking.HumanTracker (the shields do) instead of "
                             "reading them as free space")
        n_seg = _H_A.size
        margin = rate = None
        if lost_track_speed > 0:
            age = np.maximum(self.age[:, _H_A], self.age[:, _H_B]).reshape(-1)
            margin = lost_track_speed * age
            rate = np.where(age > 0, float(lost_track_speed), 0.0)
            if not (np.all(np.isfinite(margin)) and np.all(margin >= 0)):  # ages come from outside: check them
                return ObstacleSet(kp[:, _H_A].reshape(-1, 3), kp[:, _H_B].reshape(-1, 3),
                                   vel[:, _H_A].reshape(-1, 3), vel[:, _H_B].reshape(-1, 3),
                                   np.repeat(np.arange(h), n_seg), np.full(h * n_seg, BODY_HUMAN), margin, rate)
        return ObstacleSet.trusted(kp[:, _H_A].reshape(-1, 3), kp[:, _H_B].reshape(-1, 3),
                                   vel[:, _H_A].reshape(-1, 3), vel[:, _H_B].reshape(-1, 3),
                                   np.repeat(np.arange(h), n_seg), np.full(h * n_seg, BODY_HUMAN), margin, rate)

    def _robot_segments(self, j: int) -> ObstacleSet:
        """The 7 segments of robot ``j`` with their velocities (cached)."""
        def build() -> ObstacleSet:
            state = self.robots[j]
            kv = state.keypoint_jacobians @ self.robot_velocity[j]
            kp = state.keypoints
            n = _R_A.size
            return ObstacleSet.trusted(kp[_R_A], kp[_R_B], kv[_R_A], kv[_R_B], np.zeros(n, dtype=int),
                                       np.full(n, BODY_ROBOT))
        return self._cached(("robot", j), build)

    def robot_obstacles(self, robot_index: int) -> ObstacleSet:
        """The 7 segments of every robot other than ``robot_index``, with their velocities (cached)."""
        return self._cached(("others", robot_index), lambda: ObstacleSet.concatenate(
            [self._robot_segments(j) for j in range(len(self.robots)) if j != robot_index]))

    def obstacles(self, robot_index: int, include_robots: bool = True,
                  lost_track_speed: float = 0.0) -> ObstacleSet:
        """Everything robot ``robot_index`` must keep away from (``lost_track_speed``: :meth:`human_obstacles`).

        Built once per snapshot and arguments (read-only arrays, shared).
        """
        humans = self.human_obstacles(lost_track_speed)
        if not include_robots:
            return humans
        return self._cached(("all", robot_index, id(humans)),
                            lambda: ObstacleSet.concatenate([humans, self.robot_obstacles(robot_index)]))


class World:
    """PyBullet world built from a :class:`~cbf_gym.scenarios.Scenario`."""

    def __init__(self, scenario: Scenario, config: WorldConfig | None = None, robot: RobotConfig | None = None,
                 gui: bool = False) -> None:
        self.config = config or WorldConfig()
        self.robot_config = robot or RobotConfig()
        self.scenario = scenario
        self.model = MobileManipulator(self.robot_config)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        self.gui = bool(gui)
        self._closed = False
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.plane = p.loadURDF("plane.urdf", physicsClientId=self.client)
        self._build(scenario)

    # -- construction -------------------------------------------------------
    def _build(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.n_robots = len(scenario.robots)
        self.targets = np.stack([target_pose(np.asarray(r.target, dtype=float)) for r in scenario.robots])
        self._robot_ids: list[int] = []
        self.robot_joints = None
        for spec in scenario.robots:
            q0 = self._start_q(spec)
            body, joints = load_robot(self.client, self.robot_config, q0)
            self._robot_ids.append(body)
            self.robot_joints = joints
        self._robot_links = [tuple(link for link in range(p.getNumJoints(body, physicsClientId=self.client))
                                   if p.getCollisionShapeData(body, link, physicsClientId=self.client))
                             for body in self._robot_ids]
        self._robot_boxes: list[np.ndarray | None] = [None] * self.n_robots
        self._robot_posed = [True] * self.n_robots
        self.humans = [MocapHuman(self.client, spec, scale=self.config.human_scale) for spec in scenario.humans]

    def _start_q(self, spec) -> np.ndarray:
        q = np.zeros(10)
        q[:3] = spec.start
        return q

    def rebuild(self, scenario: Scenario) -> None:
        """Replace every body by those of ``scenario`` (same client)."""
        for human in self.humans:
            human.remove()
        for body in self._robot_ids:
            p.removeBody(body, physicsClientId=self.client)
        self._build(scenario)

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
        for human in self.humans:
            human.body  # noqa: B018  (reading the property poses the human)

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
        self._robot_posed = [False] * self.n_robots  # posed in PyBullet when needed (robot_bodies)
        self._robot_boxes = [None] * self.n_robots
        if self.gui:
            self.pose_bodies()  # the viewer shows the current step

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

        The value is the minimum over every (robot link, other link) pair of what
        ``getClosestPoints(robot, other, max_range)`` reports, found by branch and
        bound: link pairs are queried one at a time (``linkIndexA``/``linkIndexB``)
        in the order of their AABB distances, and the search stops at the first
        pair whose boxes are farther apart than the best distance so far (plus
        :data:`_AABB_SLACK`) or than ``max_range``; pairs whose boxes overlap are
        always queried (a box does not bound a penetration depth). A box encloses
        its link's collision shape, so no skipped pair could be closer: the result
        is the one of the whole-body query, after a few pair queries instead of 135.
        """
        humans = [(lambda h=h: h.body, h.collision_links, h.link_aabbs()) for h in self.humans]
        robots = [(lambda j=j: self._pose_robot(j), self._robot_links[j], self._boxes_of_robot(j))
                  for j in range(self.n_robots) if j != robot_index]
        to_human, to_robot = self._closest(robot_index, [humans, robots], max_range)
        return to_human, to_robot

    def _boxes_of_robot(self, j: int) -> np.ndarray:
        boxes = self._robot_boxes[j]
        if boxes is None:
            boxes = self._robot_boxes[j] = link_aabbs(self.client, self._pose_robot(j), self._robot_links[j])
        return boxes

    def _closest(self, robot_index: int, groups: list[list[tuple[Callable[[], int], tuple[int, ...], np.ndarray]]],
                 max_range: float) -> list[float]:
        """Per group of (body, links, link boxes): the smallest ``getClosestPoints`` distance of the robot to it.

        ``body`` is a function that poses the body and returns its id: a body is
        posed only when one of its link pairs is queried (a human's link boxes
        come from its kept poses, :meth:`envs.humans.MocapHuman.link_aabbs`).
        Branch and bound (see :meth:`ground_truth`): the box distances of all link
        pairs in one array, then one search per group over its pairs in the order
        of those distances.
        """
        a_links, a_boxes = self._robot_links[robot_index], self._boxes_of_robot(robot_index)
        a = self._pose_robot(robot_index)
        others = [other for group in groups for other in group]
        if not others or not a_links:
            return [np.inf] * len(groups)
        b_boxes = np.concatenate([boxes for _, _, boxes in others])  # (Lb, 2, 3)
        # Lower bound of each pair's distance: the distance between its boxes, the norm of the per-axis gaps
        # (coordinates first, (3, La, Lb)); -inf where the boxes overlap (nothing bounds a penetration depth),
        # so such pairs are always queried.
        a_lo, a_hi = a_boxes[:, 0].T[:, :, None], a_boxes[:, 1].T[:, :, None]
        b_lo, b_hi = b_boxes[:, 0].T[:, None, :], b_boxes[:, 1].T[:, None, :]
        gap = np.maximum(np.maximum(b_lo - a_hi, a_lo - b_hi), 0.0)
        gap *= gap
        bound = np.sqrt(gap[0] + gap[1] + gap[2])  # (La, Lb)
        bound[bound == 0.0] = -np.inf
        result, column = [], 0
        for group in groups:
            links = [(body, link) for body, group_links, _ in group for link in group_links]
            width = len(links)
            sub = bound[:, column:column + width].ravel()
            column += width
            candidates = np.flatnonzero(sub < max_range + _AABB_SLACK)
            order = candidates[np.argsort(sub[candidates], kind="stable")]
            best = np.inf
            for index, lower in zip(order.tolist(), sub[order].tolist()):
                if lower - _AABB_SLACK >= min(best, max_range):
                    break
                i, j = divmod(index, width)
                for point in p.getClosestPoints(a, links[j][0](), max_range, linkIndexA=a_links[i],
                                                linkIndexB=links[j][1], physicsClientId=self.client):
                    if point[8] < best:
                        best = point[8]
            result.append(best)
        return result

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
