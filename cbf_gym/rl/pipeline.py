r"""The policy pipeline: between the env and a policy, written once.

A policy does not see the env's observation as it is, nor does the env get
the policy's output as it is. Between them, for one robot:

observation (:meth:`PolicyPipeline.observe`)
    1. **hidden humans** (``PolicySpec.observe_humans`` false, ``train.py --no-observe-humans``): the human
       block as if there were nobody (:func:`envs.mobile_cbf_v0.hide_humans`); the shield still sees them;
    2. **egocentric layout** (``PolicySpec.observation == "egocentric"``): each human's closest pair to the
       robot, sorted by distance (:func:`envs.egocentric.egocentric_observation`), built here from the
       default layout when the env gives that one (an env built with ``observation="egocentric"`` gives it
       already);
    3. **residual** (``PolicySpec.residual > 0``): followed by :math:`\nu_{nom} / \bar\nu` and, with
       ``threat_features``, the shield's closest obstacles (:mod:`cbf_gym.rl.residual`).

action (:meth:`PolicyPipeline.action`), from the policy's output :math:`a \in [-1, 1]^{11}`:

.. math:: \nu_{ref} = \mathrm{clip}(a, -1, 1) \odot \bar\nu
          \quad\text{or, residual,}\quad
          \nu_{ref} = \mathrm{clip}\bigl(\nu_{nom} + \rho(d_g)\, \mathrm{clip}(a, -1, 1) \odot \bar\nu,
          -\bar\nu, \bar\nu\bigr)

in physical units (rad/s), :math:`\bar\nu` the world's action limits. A shield, when there is one,
projects :math:`\nu_{ref}` like any other action; it is not part of the pipeline (training puts the
wrapper ``shields.SafetyShield`` around the env, evaluation :class:`agents.shielded.ShieldedAgent`
around the policy). Nor is the observation normalisation, which is the model's (``VecNormalize`` in
training, the saved statistics in :class:`agents.sb3_agent.SB3Agent`).

Training (:class:`cbf_gym.rl.wrappers.PolicyWrapper`, one Gymnasium wrapper), the shared-policy
vector env (:class:`cbf_gym.rl.vec_env.SharedPolicyVecEnv`, one pipeline per robot slot) and
:class:`agents.sb3_agent.SB3Agent` all run this class, built from the same :class:`PolicySpec`, so a
policy is evaluated exactly as it was trained.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from gymnasium import spaces

from cbf_gym.config import RobotConfig, world_parameter
from cbf_gym.rl.config import PolicySpec
from cbf_gym.rl.residual import ResidualController

__all__ = ["PolicyPipeline"]


class PolicyPipeline:
    """One robot's observation -> policy input and policy output -> :math:`\\nu_{ref}` (the module docstring).

    Args:
        spec: What the policy was trained on (:class:`~cbf_gym.rl.config.PolicySpec`, from its run config
            or from ``train.py``'s flags).
        robot: The robot's limits; ``None`` (the default): the world's, read from each snapshot.
        base: With ``spec.residual_base`` other than ``"nominal"``: ``base(robot_index)`` builds the
            controller the residual corrects (an agent, e.g. ``agents.make_agent("ours", ...)``). The RL
            edge does not build agents: the caller (``train.py``, ``SB3Agent``) hands the builder in.

    Call :meth:`reset` at every episode, then per step :meth:`observe` before :meth:`action` (the
    residual's action is built on the nominal action of the observed snapshot).
    """

    def __init__(self, spec: PolicySpec = PolicySpec(), robot: RobotConfig | None = None, *,
                 base: Callable[[int], Any] | None = None) -> None:
        self.spec = spec
        self._robot = robot  # None: the world's
        self.residual: ResidualController | None = None
        if spec.residual:
            if spec.residual_base != "nominal" and base is None:
                raise ValueError(f"policy pipeline: residual base {spec.residual_base!r} needs its builder "
                                 "(base=robot_index -> agent); only 'nominal' (eq. 7) is built here")
            self.residual = ResidualController(spec.residual, robot, fade=spec.residual_fade,
                                               features=spec.threat_features,
                                               base=base if spec.residual_base != "nominal" else None)
        self._nominal: np.ndarray | None = None
        self._goal_distance = math.inf
        self._limits: np.ndarray | None = None
        self._limits_of: RobotConfig | None = None  # the config _limits are of

    @property
    def extra_size(self) -> int:
        """Values the residual appends to the observation (0 without a residual)."""
        return self.residual.extra_size if self.residual is not None else 0

    def observation_space(self, env_space: spaces.Box) -> spaces.Box:
        """The policy's observation space, given the env's (of the layout the policy sees)."""
        if not self.extra_size:
            return env_space
        return spaces.Box(-np.inf, np.inf, (env_space.shape[0] + self.extra_size,), np.float32)

    def reset(self) -> None:
        """Start an episode (forgets the residual's tracks and resets its base controller)."""
        if self.residual is not None:
            self.residual.reset()
        self._nominal, self._limits, self._goal_distance, self._limits_of = None, None, math.inf, None

    def observe(self, observation: np.ndarray, world: Any, robot_index: int) -> np.ndarray:
        """The policy's input (float32) for robot ``robot_index``'s ``observation`` of snapshot ``world``.

        Also keeps what :meth:`action` needs of this snapshot (the nominal action, the goal distance, the
        limits).
        """
        obs = np.asarray(observation, dtype=np.float32)
        spec = self.spec
        if not spec.observe_humans:
            from envs.mobile_cbf_v0 import hide_humans

            obs = hide_humans(obs, len(world.robots))
        if spec.observation == "egocentric":
            from envs.egocentric import egocentric_observation, observation_size

            if obs.shape[-1] != observation_size(len(world.robots), "egocentric", 0):  # the default layout
                obs = egocentric_observation(obs, world, robot_index)
        if self.residual is None:
            robot = world_parameter("robot", self._robot, getattr(world, "robot_config", None)) or RobotConfig()
            if robot is not self._limits_of:  # the limits of a config, computed once
                self._limits, self._limits_of = robot.action_limits, robot
            return obs
        self._nominal = self.residual.nominal(world, robot_index)
        self._goal_distance = self.residual.goal_distance
        return self.residual.observation(obs, self._nominal)

    def action(self, policy_output: np.ndarray) -> np.ndarray:
        """:math:`\\nu_{ref}` (rad/s, float64) for the policy's output in [-1, 1], on the last observed snapshot.

        A non-finite output of a residual policy is passed on as NaN (:meth:`ResidualController.action`),
        for a shield downstream to flag.
        """
        if self.residual is not None:
            if self._nominal is None:
                raise RuntimeError("PolicyPipeline.action() before observe(): the residual needs the snapshot")
            return self.residual.action(self._nominal, policy_output, self._goal_distance)
        if self._limits is None:
            raise RuntimeError("PolicyPipeline.action() before observe(): the limits are the world's")
        return np.clip(np.asarray(policy_output, dtype=float), -1.0, 1.0) * self._limits
