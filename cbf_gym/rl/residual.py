r"""Residual policies: a learned correction on top of the nominal controller (or of another controller).

In residual policy learning (Silver et al., 2018; Johannink et al., 2019) the
policy does not produce the whole action. It adds a bounded correction to a
hand-made controller, here the paper's nominal end-effector controller
(eqs. 5-7, :func:`cbf_gym.core.nominal.nominal_action`):

.. math:: \nu_{ref} = \mathrm{clip}\bigl(\nu_{nom} + \rho(d_g)\, a \odot \bar\nu,\; -\bar\nu,\; \bar\nu\bigr),
          \qquad a \in [-1, 1]^{11}, \qquad \rho(d_g) = \rho \min(1, d_g / r_{fade})

with :math:`\bar\nu` the action limits, :math:`\rho` the residual scale
(``train.py --residual``) and :math:`d_g` the goal distance of the flange. The
correction fades out linearly within :math:`r_{fade}` of the target
(``--residual-fade``; 0 keeps :math:`\rho` constant), so the nominal controller
alone settles the last centimetres. Without the fade, a learned correction
that is almost but not exactly zero keeps the flange from settling inside the
5 cm success radius: in the pilot runs of ``docs/rl.md`` the share of episodes
ending unsuccessful within 30 cm of the target grew as training went on.

:math:`a = 0` is the nominal controller, so learning starts from a policy that
already reaches its target when nothing is in the way, and the policy has to
learn only what the nominal controller lacks: getting out of people's way. A
shield, when there is one, projects :math:`\nu_{ref}` like any other action.

The policy also sees the nominal action: its observation is the env's,
followed by :math:`\nu_{nom} / \bar\nu` (11 values in [-1, 1]). With
``threat_features`` (``train.py --threat-features``) it also sees, per robot
object (platform, links 1-3), what the shield itself sees of the closest
obstacle segment (:func:`threat_features`): the distance, the unit normal in
the platform frame, the rate at which the distance changes under
:math:`\nu_{nom}`, and :math:`\log(1 + \bar k)` of the object's largest
threat index (eqs. 25-31). The env's own observation lists every human's
keypoints in fixed slots; these 24 values say directly which part of the robot
is threatened, from where, and how fast.

With ``base`` (``train.py --residual-base ours``) the corrected controller is
an agent instead of eq. 7, e.g. ``ours`` (the nominal controller through the
default shield with DCLF): :math:`a = 0` is then that agent, step for step,
and the policy learns what it lacks.

The controller is the residual step of the policy pipeline
(:class:`cbf_gym.rl.pipeline.PolicyPipeline`), which training and
:class:`agents.sb3_agent.SB3Agent` both run, so a model is judged exactly as
it was trained.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from cbf_gym.config import NominalConfig, RobotConfig, world_parameter
from cbf_gym.core.nominal import nominal_action
from cbf_gym.shield.filter import pair_geometry
from cbf_gym.shield import Shield

__all__ = ["ResidualController", "check_scale", "threat_features", "N_THREAT_FEATURES", "FEATURE_DISTANCE_CAP"]

FEATURE_DISTANCE_CAP = 5.0  # m, as the env's observation caps its distances
N_THREAT_FEATURES = 4 * 6


def threat_features(shield: Shield, world, robot_index: int, nu: np.ndarray) -> np.ndarray:
    r"""Per robot object, the closest obstacle segment as ``shield`` sees it: (24,) float32.

    For each of the 4 objects: the segment-model distance :math:`d` (capped at
    5 m), the unit normal :math:`n` from the obstacle to the robot in the
    platform frame (3), the distance rate :math:`n^T (V_r - V_h)` (m/s, < 0
    when closing; :math:`V_r` from ``nu``), and :math:`\log(1 + \bar k)`
    with :math:`\bar k` the object's largest threat index (eqs. 25-31). With
    no obstacle: (5, 0, 0, 0, 0, 0). The obstacles are the shield's view of
    ``world`` (lost tracks held at their last known positions), with the
    world's ``dt`` and ``D_min``.
    """
    filt = shield.bind(world)
    view, _ = shield.view(world)
    out = np.zeros((4, 6))
    out[:, 0] = FEATURE_DISTANCE_CAP
    obstacles = view.obstacles(robot_index, include_robots=True)
    if obstacles.size:
        state = view.robots[robot_index]
        pairs = pair_geometry(state, obstacles, np.asarray(nu, dtype=float), filt.d_min, filt.dt,
                              shield.config.k_max, compiled=True)
        closest = pairs.distance.argmin(axis=1)
        rows = np.arange(4)
        c, s = math.cos(state.q[2]), math.sin(state.q[2])
        to_platform = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        normal = pairs.normal[rows, closest]
        relative = pairs.v_robot[rows, closest] - pairs.v_obstacle[rows, closest]
        out[:, 0] = np.minimum(pairs.distance[rows, closest], FEATURE_DISTANCE_CAP)
        out[:, 1:4] = normal @ to_platform.T
        out[:, 4] = np.einsum("ij,ij->i", normal, relative)
        out[:, 5] = np.log1p(pairs.k.max(axis=1))
    return out.ravel().astype(np.float32)


def check_scale(scale: float) -> float:
    """``scale`` as a float; a ValueError naming it unless it is finite and > 0."""
    value = float(scale)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"residual scale {scale!r}: must be a finite number > 0")
    return value


class ResidualController:
    """The nominal controller of one robot, and the residual action and observation built on it."""

    def __init__(self, scale: float, robot: RobotConfig | None = None, nominal: NominalConfig | None = None,
                 fade: float = 0.0, features: bool = False, shield: Shield | None = None,
                 base: Callable[[int], Any] | None = None) -> None:
        self.scale = check_scale(scale)
        #: ``base(robot_index)`` builds the controller corrected instead of eq. 7 (an agent with
        #: ``act(observation, info)`` and ``reset()``, e.g. ``agents.make_agent("ours", ...)``, handed in by
        #: the caller); None: eq. 7.
        self.base = base
        self._base_agents: dict[int, Any] = {}
        self.fade = float(fade)
        if not (math.isfinite(self.fade) and self.fade >= 0):
            raise ValueError(f"residual fade radius {fade!r}: must be a finite number >= 0 (m; 0: no fade)")
        self._robot_given = robot  # None: the world's
        self.robot = robot or RobotConfig()
        self.nominal_config = nominal or NominalConfig()
        self.limits = self.robot.action_limits
        self.goal_distance = math.inf
        self.features = bool(features)
        self._features = np.zeros(N_THREAT_FEATURES, np.float32)
        # The features are the shield's view: the policy's own shield, or one of this controller's (for tracking).
        self._own_shield = features and shield is None
        self.shield = Shield() if self._own_shield else shield

    def reset(self) -> None:
        """Start an episode (forgets the tracks of a shield this controller owns)."""
        if self._own_shield:
            self.shield.reset()
        for agent in self._base_agents.values():
            agent.reset()

    def nominal(self, world, robot_index: int) -> np.ndarray:
        r"""$\nu_{nom}$ (eq. 7) of robot ``robot_index`` in a :class:`~envs.world.WorldSnapshot`.

        Also keeps that robot's goal distance in ``goal_distance``, for the fade of :meth:`action`, and,
        with ``features``, its :func:`threat_features` for :meth:`observation`.
        """
        robot = world_parameter("robot", self._robot_given, getattr(world, "robot_config", None)) or self.robot
        if robot != self.robot:
            if robot.action_limits.shape != self.limits.shape:
                raise ValueError(f"residual controller for {self.limits.size} joints runs a robot with "
                                 f"{robot.action_limits.size}")
            self.robot, self.limits = robot, robot.action_limits
        state, target = world.robots[robot_index], world.targets[robot_index]
        self.goal_distance = float(np.linalg.norm(target[:3, 3] - state.ee_pose[:3, 3]))
        if self.base is None:
            nu = nominal_action(state, target, self.robot, self.nominal_config)
        else:  # the base controller's action, as it would act on this snapshot
            if robot_index not in self._base_agents:
                self._base_agents[robot_index] = self.base(robot_index)
            nu = np.asarray(self._base_agents[robot_index].act(None, {"world": world, "robot_index": robot_index}),
                            dtype=float)
        if self.features:
            self._features = threat_features(self.shield, world, robot_index, nu)
        return nu

    @property
    def extra_size(self) -> int:
        """Values :meth:`observation` appends to the env's observation."""
        return self.limits.size + (N_THREAT_FEATURES if self.features else 0)

    def effective_scale(self, goal_distance: float) -> float:
        r"""$\rho(d_g)$: the scale, faded linearly to 0 within ``fade`` metres of the target."""
        if self.fade == 0.0:
            return self.scale
        return self.scale * min(1.0, goal_distance / self.fade)

    def observation(self, obs: np.ndarray, nominal: np.ndarray) -> np.ndarray:
        r"""The env's observation, $\nu_{nom} / \bar\nu$ and, with ``features``, the threat features (float32).

        The features are those of the snapshot of the last :meth:`nominal` call.
        """
        parts = [np.asarray(obs, dtype=np.float32), (nominal / self.limits).astype(np.float32)]
        if self.features:
            parts.append(self._features)
        return np.concatenate(parts)

    def action(self, nominal: np.ndarray, policy_action: np.ndarray, goal_distance: float = math.inf) -> np.ndarray:
        r"""$\mathrm{clip}(\nu_{nom} + \rho(d_g)\, a \bar\nu)$; ``policy_action`` is clipped to [-1, 1] first.

        A non-finite ``policy_action`` is passed on as NaN (never replaced by a
        plausible action here), so that a shield downstream flags it and stops,
        and an unshielded env rejects it with a clear error.
        """
        a = np.asarray(policy_action, dtype=float)
        if a.shape != self.limits.shape:
            raise ValueError(f"residual action: expected shape {self.limits.shape}, got {a.shape}")
        if not np.isfinite(a).all():
            return np.full(self.limits.shape, np.nan)
        nu = nominal + self.effective_scale(goal_distance) * np.clip(a, -1.0, 1.0) * self.limits
        return np.clip(nu, -self.limits, self.limits)
