"""Baseline of the paper (Sec. 5.1, ref. 41): DWA for the platform, APF for the arm.

**DWA.** Sample body twists ``(vx, vy, w)`` in the dynamic window around the
current twist (acceleration limits over one period, intersected with what
the wheels can do), roll each out for ``horizon`` steps at constant twist and
score it with the paper's weights: target 0.70 (progress of the platform
towards a point within arm's reach of the target), velocity 0.15, obstacle
0.05 (clearance to the humans' and other robots' observed points),
orientation 0.05 (heading towards the target), smoothness 0.05 (change of
twist). Each term is normalised to [0, 1] over the samples; rollouts that
come closer than ``collision_radius`` to an obstacle point are discarded
(the robot stops if all are). The twist maps to wheel speeds with
:math:`J_c^+`.

**APF.** The arm joints follow :math:`w = J^T F`: attraction ``k_attract``
pulls the end effector to the target, repulsion
:math:`F = k_{rep} (1/d - 1/\\rho_0) / d^2 \\, \\hat n` pushes the arm's
keypoints away from human points within the influence radius
:math:`\\rho_0`; the result is clipped to the joint speed limits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import APFConfig, DWAConfig, RobotConfig, world_parameter
from cbf_gym.core.kinematics import mecanum_jacobian
from cbf_gym.shield.tracking import TrackedWorld

__all__ = ["DWAAPFAgent"]

_ARM_KEYPOINTS = np.array([5, 6, 7])  # joints 4, 6 and the flange


class DWAAPFAgent(Agent):
    """DWA (platform) + APF (arm); reads only the current world snapshot."""

    name = "dwa_apf"

    def __init__(self, robot_index: int = 0, dwa: DWAConfig | None = None, apf: APFConfig | None = None,
                 robot: RobotConfig | None = None, dt: float | None = None, reach: float = 0.6,
                 collision_radius: float = 0.45) -> None:
        super().__init__(robot_index)
        self.dwa = dwa or DWAConfig()
        self.apf = apf or APFConfig()
        self._robot_given = robot  # None: the world's (read from the snapshot)
        self.dt = dt  # None: the world's (read every step from the snapshot)
        self.reach = reach
        self.collision_radius = collision_radius
        self._bind(robot or RobotConfig())
        self.tracked = TrackedWorld()

    def reset(self, seed: int | None = None) -> None:
        self.tracked.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        world, _ = self.tracked(info["world"])  # lost human tracks: the last known positions (no margin)
        robot = world_parameter("robot", self._robot_given, getattr(world, "robot_config", None)) or self.robot
        if robot != self.robot:
            self._bind(robot)
        dt = world_parameter("dt", self.dt, float(world.dt))
        i = info.get("robot_index", self.robot_index)
        state = world.robots[i]
        target = world.targets[i][:3, 3]
        points = self._obstacle_points(world, i)
        u = self._dwa(state.q[:3], self.jc @ world.robot_velocity[i][:4], target[:2], points, dt)
        w = self._apf(state, target, points)
        return np.concatenate([u, w])

    def _bind(self, robot: RobotConfig) -> None:
        self.robot = robot
        self.jc = mecanum_jacobian(robot)
        self.jc_pinv = np.linalg.pinv(self.jc)
        self.limits = robot.action_limits

    @staticmethod
    def _obstacle_points(world, i: int) -> np.ndarray:
        pts = [world.human_keypoints.reshape(-1, 3)]
        for j, other in enumerate(world.robots):
            if j != i:
                pts.append(other.keypoints)
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    # -- platform ---------------------------------------------------------------
    def _dwa(self, pose: np.ndarray, twist: np.ndarray, goal: np.ndarray, points: np.ndarray,
             dt: float) -> np.ndarray:
        cfg = self.dwa
        dv, dw = cfg.max_accel * dt, cfg.max_ang_accel * dt
        vx = twist[0] + np.linspace(-dv, dv, cfg.samples_v)
        vy = twist[1] + np.linspace(-dv, dv, cfg.samples_v)
        wz = twist[2] + np.linspace(-dw, dw, cfg.samples_w)
        cand = np.stack(np.meshgrid(vx, vy, wz, indexing="ij"), axis=-1).reshape(-1, 3)
        wheels = cand @ self.jc_pinv.T
        scale = np.maximum(1.0, np.abs(wheels).max(axis=1) / self.robot.wheel_speed_limit)
        cand = cand / scale[:, None]  # what the wheels can do
        # Roll out (constant body twist, Euler steps).
        n = cand.shape[0]
        x = np.tile(pose, (n, 1)).astype(float)
        traj = np.empty((n, cfg.horizon, 3))
        for k in range(cfg.horizon):
            c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
            x[:, 0] += (c * cand[:, 0] - s * cand[:, 1]) * dt
            x[:, 1] += (s * cand[:, 0] + c * cand[:, 1]) * dt
            x[:, 2] += cand[:, 2] * dt
            traj[:, k] = x
        if points.size:
            d = np.linalg.norm(traj[:, :, None, :2] - points[None, None, :, :2], axis=-1).min(axis=(1, 2))
        else:
            d = np.full(n, np.inf)
        ok = d > self.collision_radius
        if not ok.any():
            return np.zeros(4)
        end = traj[:, -1]
        goal_dist = np.maximum(np.linalg.norm(end[:, :2] - goal, axis=1) - self.reach, 0.0)
        to_goal = np.arctan2(goal[1] - end[:, 1], goal[0] - end[:, 0])
        heading_err = np.abs(np.angle(np.exp(1j * (to_goal - end[:, 2]))))
        terms = {
            "target": -goal_dist,
            "velocity": np.linalg.norm(cand[:, :2], axis=1),
            "obstacle": np.minimum(d, cfg.obstacle_radius),
            "orientation": -heading_err,
            "smoothness": -np.linalg.norm(cand - twist, axis=1),
        }
        score = np.zeros(n)
        for name, value in terms.items():
            v = value[ok]
            span = v.max() - v.min()
            norm = (value - v.min()) / span if span > 1e-12 else np.zeros(n)
            score += getattr(cfg, f"w_{name}") * norm
        score[~ok] = -np.inf
        best = cand[int(np.argmax(score))]
        if np.linalg.norm(pose[:2] - goal) < self.reach:
            best = np.zeros(3)
        u = self.jc_pinv @ best
        return np.clip(u, -self.robot.wheel_speed_limit, self.robot.wheel_speed_limit)

    # -- arm --------------------------------------------------------------------------
    def _apf(self, state, target: np.ndarray, points: np.ndarray) -> np.ndarray:
        cfg = self.apf
        ee = state.keypoints[7]
        jac = state.keypoint_jacobians[:, :, 4:]  # arm columns
        w = jac[7].T @ (cfg.k_attract * (target - ee))
        if points.size:
            kp = state.keypoints[_ARM_KEYPOINTS]
            diff = kp[:, None, :] - points[None]
            d = np.linalg.norm(diff, axis=-1)
            near = d < cfg.influence_radius
            if near.any():
                dd = np.maximum(d, 1e-3)
                mag = np.where(near, cfg.k_repulse * (1 / dd - 1 / cfg.influence_radius) / dd**2, 0.0)
                force = (mag[..., None] * diff / dd[..., None]).sum(axis=1)  # (3 keypoints, 3)
                w = w + np.einsum("kij,ki->j", jac[_ARM_KEYPOINTS], force)
        return np.clip(w, -self.limits[4:], self.limits[4:])
