"""Hostile policies for the safety campaign (``docs/safety.md``): they try to hit people.

- ``chase``: drives the platform and the end effector at the nearest human's
  pelvis at full speed (the worst a policy can mean to do);
- ``bangbang``: every wheel and joint at plus or minus its limit, signs held
  for a random number of steps (full-speed motion in random directions).

Neither reads a human's future path: ``chase`` picks the nearest pelvis in the
latest observed :class:`~envs.world.WorldSnapshot` (held positions included:
a policy is not told that a track is stale).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import RobotConfig
from cbf_gym.core.kinematics import mecanum_jacobian

__all__ = ["ChaseAgent", "BangBangAgent", "PELVIS"]

#: Keypoint index of the pelvis in a human's skeleton (``envs.humans.KEYPOINT_NAMES``).
PELVIS = 0


class ChaseAgent(Agent):
    r"""Platform and end effector towards the nearest human's pelvis, at full speed.

    Platform: the wheel speeds :math:`u = J_c^+ (R_z(\theta)^T e_{xy}, 0)` of a
    pure translation along the horizontal unit direction :math:`e_{xy}` from
    the platform origin to the pelvis, scaled so the fastest wheel turns at
    its limit (1 m/s along an axis). Arm: the least-squares joint speeds that
    move the flange along the unit direction from the flange to the pelvis,
    :math:`w = J_{arm}^+ e`, scaled uniformly so the fastest joint is at its
    limit. A human whose pelvis is missing (NaN, a lost track) is chased at
    its last seen position: the adversary does not give up when the sensor
    does. Without humans the robot stands still.
    """

    name = "chase"

    def __init__(self, robot_index: int = 0, robot: RobotConfig | None = None) -> None:
        super().__init__(robot_index)
        self.robot = robot or RobotConfig()
        self.limits = self.robot.action_limits
        self._jc_pinv = np.linalg.pinv(mecanum_jacobian(self.robot))
        self._seen: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        self._seen = None

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        world = info["world"]
        i = info.get("robot_index", self.robot_index)
        state = world.robots[i]
        pelvis = np.asarray(world.human_keypoints, dtype=float)[:, PELVIS]
        if self._seen is None or self._seen.shape != pelvis.shape:
            self._seen = np.full(pelvis.shape, np.nan)
        self._seen = np.where(np.isfinite(pelvis), pelvis, self._seen)  # last seen pelvis of every human
        pelvis = self._seen[np.all(np.isfinite(self._seen), axis=1)]
        nu = np.zeros(self.limits.size)
        if pelvis.shape[0] == 0:
            return nu
        x, y, theta = state.q[:3]
        target = pelvis[int(np.argmin(np.linalg.norm(pelvis[:, :2] - (x, y), axis=1)))]
        e_xy = target[:2] - (x, y)
        if np.linalg.norm(e_xy) > 1e-9:
            c, s = np.cos(theta), np.sin(theta)
            body = np.array([c * e_xy[0] + s * e_xy[1], -s * e_xy[0] + c * e_xy[1], 0.0])
            u = self._jc_pinv @ body
            nu[:4] = u * (self.limits[:4] / np.abs(u)).min()
        e = target - state.ee_position
        if np.linalg.norm(e) > 1e-9:
            w = np.linalg.lstsq(state.ee_position_jacobian[:, 4:], e / np.linalg.norm(e), rcond=1e-6)[0]
            peak = np.max(np.abs(w) / self.limits[4:])
            if peak > 1e-12:
                nu[4:] = w / peak
        return nu


class BangBangAgent(Agent):
    """Every component at plus or minus its limit; each sign flips with ``switch_prob`` per step."""

    name = "bangbang"

    def __init__(self, robot_index: int = 0, robot: RobotConfig | None = None, switch_prob: float = 0.1) -> None:
        super().__init__(robot_index)
        if not 0.0 <= switch_prob <= 1.0:
            raise ValueError(f"switch_prob={switch_prob!r}: must lie in [0, 1]")
        self.limits = (robot or RobotConfig()).action_limits
        self.switch_prob = float(switch_prob)
        self.reset(seed=robot_index)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.signs = self.rng.choice([-1.0, 1.0], size=self.limits.size)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        flip = self.rng.random(self.limits.size) < self.switch_prob
        self.signs = np.where(flip, -self.signs, self.signs)
        return self.signs * self.limits
