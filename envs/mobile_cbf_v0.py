"""``mobile_cbf_v0``: mobile manipulators among mocap humans, as a PettingZoo ParallelEnv.

Agents ``robot_0``, ``robot_1``, ... each drive one mecanum platform + iiwa
arm with joint velocities ``nu = (u (4 wheels, rad/s), w (7 joints, rad/s))``;
the action Box is exactly the limits (paper Sec. 5.1). Actions beyond the
limits are clipped and reported as ``info["action_clipped"]``; a wrong shape,
a non-numeric dtype, NaN or inf raise ``ValueError`` naming the agent.

Observation (float32, one flat Box per agent; positions and velocities are in
the agent's platform frame, centred on its platform origin; the block sizes,
the distance cap and :func:`~envs.observation.hide_humans` are in
:mod:`envs.observation`):

====================  ======  ==================================================
block                 size    content
====================  ======  ==================================================
own arm               7       joint positions / position limits
own platform          4       x, y (m, world), cos(theta), sin(theta)
goal                  7       end-effector position error (3, m), body-frame
                              rotation error (3, rad), goal distance (m)
last action           11      previous applied action / limits
other robots          10 each relative platform position (2), cos/sin of the
                              relative heading (2), relative end-effector
                              position (3), platform velocity (3)
humans                (1 + 3K + 3) x ``max_humans``: present flag, the K
                              keypoints of the spec (K = 16, 3 each; not the
                              toes), pelvis velocity
                              estimated from the last two observations;
                              zero-padded up to ``WorldConfig.max_humans_obs``
distances             4       segment-model distance of each robot object
                              (platform, link 1-3) to the nearest human, capped
                              at ``DISTANCE_CAP`` = 5 m
====================  ======  ==================================================

With ``observation="egocentric"`` the humans block is instead the nearest
:data:`envs.egocentric.SLOTS` humans' closest pairs (14 values each: distance,
distance rate, threat index, relative position and velocity; the table of
:mod:`envs.egocentric`), sorted by distance, so the policy sees the humans
independently of their order and number.

Reward (``RewardConfig``): ``progress`` x metres of end-effector distance
gained, ``success`` once on reaching the target, ``collision`` on a
ground-truth contact, ``cost`` x the step's cost, ``time`` per step, and
``precision`` x the gain of ``log(d + goal_tolerance)``, ``d`` the end-effector
distance (off by default).

``info[agent]``: ``cost`` (1.0 when any part is closer than D_min to a human,
segment model), ``distances`` (4,), ``min_distance``, ``min_distance_truth``
(PyBullet collision shapes), ``min_distance_robot_truth``, ``goal_distance``,
``reached``, ``collision``, ``action_clipped``, ``robot_index`` and ``world``
(a :class:`~envs.world.WorldSnapshot`: robot states and Jacobians, segment
arrays, human velocities estimated from past observations only).

An agent terminates on reaching its target or on a collision; every agent is
truncated at ``WorldConfig.max_steps``. ``parallel_env(max_cycles=N)`` (and
``env(max_cycles=N)``; PettingZoo's name for the step limit) sets that limit:
the env runs on ``world_config`` with ``max_steps=N``. Given together with a
``world_config`` whose ``max_steps`` differs, it raises ``ValueError``: two
limits, and neither wins silently.

The segment-model distances and the observations of all robots are each one
compiled call per step (``cbf_gym.kernels.robot.object_distances``,
``_observations``); ``parallel_env(compiled=False)`` runs the numpy reference
instead (``tests/envs/test_env_kernels.py`` checks that they agree: bit for bit here).

Rendering, ``render_mode="human"``: PyBullet's GUI window shows a second
world (:attr:`MobileCBFParallelEnv.display`, its client ``display.client``),
opened at the first ``reset()``, built from the same scenario and stepped
with the same actions; the env computes everything (ground truth,
observations) in its DIRECT world as in the other modes, so the numbers are
those of a headless run, and the GUI, which answers each call between its
frames, only gets the bodies' poses (the viewer, :mod:`cbf_gym.rollout.viewer`, draws the
overlays there). Without a display the constructor raises
:class:`envs.display.NoDisplayError` (PyBullet would end the process).
PyBullet opens one GUI per process: a second human-mode env that resets
while the first one's window is open raises ``RuntimeError``.

Rendering, ``render_mode="rgb_array"``: headless TinyRenderer frames of
``render_size`` (``(w, h)`` or ``"WxH"``) from ``render_camera`` (``fixed``,
``top``, ``follow:<i>``; :mod:`envs.rendering`), with ``render_overlays`` the
shield's steps (:meth:`MobileCBFParallelEnv.show_shield`, which the shield
wrappers call), any world-space layer (:meth:`MobileCBFParallelEnv.set_overlay`)
and the contacts drawn on them (:mod:`envs.overlays`); ``render(overlays=,
camera=)`` overrides both for one frame. Bad values raise ``ValueError``.

Lifetime: ``close()`` disconnects the PyBullet client and may be called any
number of times, before or after ``reset()``. A closed env is not reopened:
``reset()``, ``step()`` and ``render()`` after ``close()`` raise
``RuntimeError`` (make a new env instead). Any number of envs may live in
one process, each with its own PyBullet client.
"""

from __future__ import annotations

import functools
import math
import weakref
from dataclasses import replace
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from numba import types
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from cbf_gym.kernels import se3 as _se3_kernel
from cbf_gym.kernels.cache import njit_cached
from cbf_gym.kernels.robot import object_distances
from cbf_gym.kernels.se3 import matrix_to_rotvec as _rotvec_kernel
from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import OBJECT_SEGMENTS, SEGMENT_ENDPOINTS
from cbf_gym.scenarios import SEEDED, TRAIN_SEEDS, Scenario, get_scenario
from cbf_gym.core.se3 import matrix_to_rotvec
from envs.display import check_display
from envs.egocentric import egocentric_observation, observation_size
from envs.humans import skeleton_segments
from envs.observation import DISTANCE_CAP, HUMAN, N_KEYPOINTS, N_OBJECTS, hide_humans
from envs.overlays import CONTACT, Label, Overlay, contact_overlay, rendering_paused, shield_overlay
from envs.rendering import parse_camera, parse_size, render_rgb
from envs.world import World, WorldSnapshot

# hide_humans, N_KEYPOINTS and DISTANCE_CAP live in envs.observation (the layout) and are re-exported here.
__all__ = ["MobileCBFParallelEnv", "parallel_env", "env", "hide_humans", "N_KEYPOINTS", "DISTANCE_CAP"]

_PELVIS = 0


_F1, _F2, _F3, _F4 = (types.Array(types.float64, n, "A", readonly=True) for n in (1, 2, 3, 4))


@njit_cached(types.float32[:, ::1](_F2, _F3, _F3, _F1, _F2, _F4, _F3, _F2, _F2, _F1, _F1, types.int64,
                                   types.float64), depends=(_se3_kernel,))
def _observations(q, ee, targets, goal_distance, robot_velocity, platform_jacobians, human_keypoints,
                  human_velocity, object_distance, limits, arm_limits, max_humans, cap):
    """Every robot's observation (the layout of the module docstring) in one compiled call, shape (R, n).

    The arithmetic of :meth:`MobileCBFParallelEnv._observe_numpy` (the reference, tested against) in
    float64, summed in its own order (agreement to rounding before the cast to float32). The rotation error
    is :func:`cbf_gym.kernels.se3.matrix_to_rotvec` of :math:`R_e^T R_d` (flange, target),
    ``platform_jacobians`` the keypoint Jacobians of the 4 platform corners (R, 4, 3, 11),
    ``human_velocity`` the pelvis velocities.
    """
    n_robots, n_nu = robot_velocity.shape
    n_arm = arm_limits.shape[0]
    n_humans, n_kp = human_keypoints.shape[0], human_keypoints.shape[1]
    human_size = 1 + 3 * n_kp + 3
    own = n_arm + 4 + 7 + n_nu
    size = own + 10 * (n_robots - 1) + human_size * max_humans + object_distance.shape[1]
    out = np.zeros((n_robots, size), dtype=np.float32)
    vel = np.empty((n_robots, 3))  # world velocity of each platform: mean corner Jacobian @ nu
    rot = np.empty((3, 3))  # R_e^T R_d of one robot
    for j in range(n_robots):
        for r in range(3):
            acc = 0.0
            for k in range(n_nu):
                mean = (((platform_jacobians[j, 0, r, k] + platform_jacobians[j, 1, r, k])
                         + platform_jacobians[j, 2, r, k]) + platform_jacobians[j, 3, r, k]) / 4.0
                acc += mean * robot_velocity[j, k]
            vel[j, r] = acc
    for i in range(n_robots):
        x, y, th = q[i, 0], q[i, 1], q[i, 2]
        c, s = math.cos(th), math.sin(th)  # world -> platform frame: [[c, s, 0], [-s, c, 0], [0, 0, 1]]
        o = out[i]
        for k in range(n_arm):
            o[k] = q[i, 3 + k] / arm_limits[k]
        o[n_arm], o[n_arm + 1], o[n_arm + 2], o[n_arm + 3] = x, y, c, s
        ex, ey, ez = targets[i, 0, 3] - ee[i, 0, 3], targets[i, 1, 3] - ee[i, 1, 3], targets[i, 2, 3] - ee[i, 2, 3]
        w = n_arm + 4
        o[w], o[w + 1], o[w + 2] = c * ex + s * ey, -s * ex + c * ey, ez
        for r in range(3):
            for k in range(3):
                rot[r, k] = ee[i, 0, r] * targets[i, 0, k] + ee[i, 1, r] * targets[i, 1, k] \
                    + ee[i, 2, r] * targets[i, 2, k]
        o[w + 3], o[w + 4], o[w + 5] = _rotvec_kernel(rot)
        o[w + 6] = goal_distance[i]
        for k in range(n_nu):
            o[w + 7 + k] = robot_velocity[i, k] / limits[k]
        w = own
        for j in range(n_robots):
            if j == i:
                continue
            rx, ry = q[j, 0] - x, q[j, 1] - y
            o[w], o[w + 1] = c * rx + s * ry, -s * rx + c * ry
            o[w + 2], o[w + 3] = math.cos(q[j, 2] - th), math.sin(q[j, 2] - th)
            px, py, pz = ee[j, 0, 3] - x, ee[j, 1, 3] - y, ee[j, 2, 3]
            o[w + 4], o[w + 5], o[w + 6] = c * px + s * py, -s * px + c * py, pz
            o[w + 7], o[w + 8], o[w + 9] = c * vel[j, 0] + s * vel[j, 1], -s * vel[j, 0] + c * vel[j, 1], vel[j, 2]
            w += 10
        for h in range(min(n_humans, max_humans)):  # the env keeps n_humans <= max_humans
            o[w] = 1.0
            for k in range(n_kp):
                px, py, pz = human_keypoints[h, k, 0] - x, human_keypoints[h, k, 1] - y, human_keypoints[h, k, 2]
                o[w + 1 + 3 * k], o[w + 2 + 3 * k], o[w + 3 + 3 * k] = c * px + s * py, -s * px + c * py, pz
            vx, vy, vz = human_velocity[h, 0], human_velocity[h, 1], human_velocity[h, 2]
            o[w + 1 + 3 * n_kp], o[w + 2 + 3 * n_kp], o[w + 3 + 3 * n_kp] = c * vx + s * vy, -s * vx + c * vy, vz
            w += human_size
        w = own + 10 * (n_robots - 1) + human_size * max_humans
        for k in range(object_distance.shape[1]):
            dist = object_distance[i, k]
            o[w + k] = dist if dist < cap or math.isnan(dist) else cap  # np.minimum
    return out


#: The env whose display world holds this process's one PyBullet GUI (a weak reference), if any.
_GUI_HOLDER: weakref.ref | None = None


def _with_step_limit(world_config: WorldConfig | None, max_cycles: int | None) -> WorldConfig:
    """``world_config`` (default :class:`WorldConfig`) with the step limit ``max_cycles`` when it is given."""
    if max_cycles is None:
        return world_config or WorldConfig()
    if isinstance(max_cycles, bool) or not isinstance(max_cycles, (int, np.integer)) or max_cycles < 1:
        raise ValueError(f"max_cycles={max_cycles!r}: the step limit must be a positive integer")
    if world_config is not None and world_config.max_steps != max_cycles:
        raise ValueError(f"max_cycles={max_cycles} and world_config.max_steps={world_config.max_steps} are two "
                         "step limits; give one of them (or the same value)")
    return replace(world_config or WorldConfig(), max_steps=int(max_cycles))


def _validate_action(agent: str, action: Any, size: int) -> np.ndarray:
    """``action`` as an array of real numbers of shape ``(size,)`` (finiteness: checked for all agents at once)."""
    arr = np.asarray(action)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"action of {agent}: dtype {arr.dtype} is not a real number type")
    if arr.shape != (size,):
        raise ValueError(f"action of {agent}: expected shape ({size},), got {arr.shape}")
    return arr


class MobileCBFParallelEnv(ParallelEnv):
    """Two (or more) mobile manipulators reach their targets among humans."""

    metadata = {"name": "mobile_cbf_v0", "render_modes": ["human", "rgb_array"], "render_fps": 10,
                "is_parallelizable": True}

    def __init__(self, scenario: str | Scenario = "paper", render_mode: str | None = None,
                 world_config: WorldConfig | None = None, robot_config: RobotConfig | None = None,
                 scenario_seeds: range | list[int] | None = None, n_robots: int = 2,
                 render_size: tuple[int, int] | str = (480, 360), compiled: bool = True,
                 render_camera: str = "fixed", render_overlays: bool = False,
                 observation: str = "keypoints", max_cycles: int | None = None,
                 tracks: str | list[str] | tuple[str, ...] | None = None) -> None:
        #: Observation layout: ``"keypoints"`` (the table above) or ``"egocentric"`` (:mod:`envs.egocentric`).
        self.observation = observation
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r}: known modes {self.metadata['render_modes']}")
        if render_mode == "human":
            check_display()  # raises NoDisplayError here; PyBullet would end the process instead
        self.render_mode = render_mode
        self.render_size = parse_size(render_size)
        #: Draw the overlays (:mod:`envs.overlays`: shield rows, D_min, status, contacts) on rendered frames.
        self.render_overlays = bool(render_overlays)
        self._layers: dict[str, tuple[int, Any]] = {}  # name -> (world step it was set at, Overlay or FilterResult)
        #: Measure and observe with the compiled kernels (default) or the numpy reference (same layout).
        self.compiled = bool(compiled)
        self._observations: np.ndarray | None = None
        self.world_config = _with_step_limit(world_config, max_cycles)
        self.robot_config = robot_config or RobotConfig()
        #: A seeded family (``random``, ``circle_crossing``, ``replay``): every reset draws one of its scenarios.
        self.family = scenario if isinstance(scenario, str) and scenario in SEEDED else None
        self._random = self.family == "random"
        #: Track files of scenario ``replay`` (the four-column format; :mod:`cbf_gym.scenarios.tracks`).
        self.tracks = (tracks,) if isinstance(tracks, str) else tuple(tracks or ())
        if self.family == "replay" and not self.tracks:
            raise ValueError("scenario 'replay' needs tracks: parallel_env(scenario='replay', tracks=[FILE, ...]) "
                             "(evaluate.py and train.py: --tracks FILE)")
        if self.tracks and self.family != "replay":
            raise ValueError(f"tracks are the recordings of scenario 'replay'; scenario {scenario!r} has none")
        self.scenario_seeds = list(scenario_seeds if scenario_seeds is not None else TRAIN_SEEDS)
        #: Random scenarios keep at most this many of their humans from the next reset on (None: all of
        #: them). A training curriculum; set it with :meth:`set_human_cap`.
        self.human_cap: int | None = None
        if self.family and not self.scenario_seeds:
            raise ValueError("scenario_seeds must not be empty")
        self._n_robots_asked = n_robots
        first = self._seeded(self.scenario_seeds[0]) if self.family else get_scenario(scenario)
        self.scenario = first
        self.n_robots = len(first.robots)
        self.render_camera = parse_camera(render_camera, self.n_robots)
        self.possible_agents = [f"robot_{i}" for i in range(self.n_robots)]
        self._agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.limits = self.robot_config.action_limits
        self._arm_position_limits = self.robot_config.arm_position_limits
        #: Humans in the observation (K): a scene with more shows each robot its nearest K.
        self.max_humans = self.world_config.max_humans_obs
        self.obs_size = observation_size(self.n_robots, observation, self.max_humans)
        box = spaces.Box(-np.inf, np.inf, shape=(self.obs_size,), dtype=np.float32)
        act = spaces.Box(-self.limits.astype(np.float32), self.limits.astype(np.float32), dtype=np.float32)
        self._box_limit = np.maximum(act.high.astype(float), self.limits)
        self._observation_spaces = {a: box for a in self.possible_agents}
        self._action_spaces = {a: act for a in self.possible_agents}
        #: The world every mode computes in: PyBullet DIRECT, in this process (ground truth, poses, frames).
        self.world = World(first, self.world_config, self.robot_config)
        #: ``render_mode="human"``: a second world in PyBullet's GUI that only shows (module docstring),
        #: opened at the first reset.
        self.display: World | None = None
        self.np_random, _ = gymnasium.utils.seeding.np_random(None)
        self._snapshot: WorldSnapshot | None = None

    def _seeded(self, seed: int) -> Scenario:
        """Scenario ``seed`` of the env's seeded family, built from the world's config (``WorldConfig.n_humans``,
        ``circle_radius``, ``max_scene_humans``, the episode's length, ...)."""
        cfg, n_robots = self.world_config, self._n_robots_asked
        if self.family == "random":
            return get_scenario("random", seed=seed, n_robots=n_robots, human_cap=self.human_cap, d_min=cfg.d_min,
                                n_humans=cfg.n_humans)
        if self.family == "circle_crossing":
            return get_scenario("circle_crossing", seed=seed, n_robots=n_robots, n_humans=cfg.n_humans,
                                radius=cfg.circle_radius, speed=cfg.human_speed or 1.0, d_min=cfg.d_min)
        return get_scenario("replay", seed=seed, tracks=self.tracks, n_robots=n_robots,
                            max_humans=cfg.max_scene_humans, d_min=cfg.d_min, duration=cfg.max_steps * cfg.dt,
                            start_margin=cfg.entry_margin, dt=cfg.dt)

    def set_human_cap(self, cap: int | None) -> None:
        """Random scenarios keep only their first ``cap`` humans from the next reset on (None: all)."""
        if not self._random:
            raise ValueError(f"set_human_cap: scenario {self.scenario.name!r} is fixed; only 'random' has a cap")
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, (int, np.integer)) or cap < 0):
            raise ValueError(f"set_human_cap: cap={cap!r} must be a non-negative integer or None")
        self.human_cap = None if cap is None else int(cap)

    # -- PettingZoo API ---------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._require_open("reset")
        if seed is not None:
            self.np_random, _ = gymnasium.utils.seeding.np_random(seed)
        options = options or {}
        if self.family:
            scenario_seed = options.get("scenario_seed")
            if scenario_seed is None:
                scenario_seed = int(self.scenario_seeds[int(self.np_random.integers(len(self.scenario_seeds)))])
            scenario = self._seeded(int(scenario_seed))
            if scenario != self.world.scenario:
                self.world.rebuild(scenario)
            self.scenario = scenario
        self.agents = list(self.possible_agents)
        self._layers.clear()
        self._done = np.zeros(self.n_robots, dtype=bool)
        self._reached = np.zeros(self.n_robots, dtype=bool)
        # reactive humans draw their speeds, targets and who sees the robots from the episode's seed
        self._crowd_seed = int(self.np_random.integers(2**31)) if self.world.reactive else None
        self._snapshot = self.world.reset(seed=self._crowd_seed)
        if self.render_mode == "human":
            self._show_reset()
        self._measure()
        self._prev_goal = self._goal_distance.copy()
        clipped = np.zeros(self.n_robots, dtype=bool)
        observations = {a: self._observe(i) for i, a in enumerate(self.possible_agents)}
        infos = {a: self._info(i, clipped[i]) for i, a in enumerate(self.possible_agents)}
        return observations, infos

    def step(self, actions: dict[str, Any]):
        self._require_open("step")
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        nu = np.zeros((self.n_robots, self.limits.size))  # a finished agent's robot stands still
        for agent in self.agents:
            if agent not in actions:
                raise ValueError(f"no action for live agent {agent}")
        acting = []
        for agent, action in actions.items():
            i = self._agent_index.get(agent)
            if i is None:
                raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
            if self._done[i]:
                continue
            nu[i] = _validate_action(agent, action, self.limits.size)
            acting.append((agent, i))
        finite = np.isfinite(nu).all(axis=1)
        if not finite.all():
            agent, i = next((agent, i) for agent, i in acting if not finite[i])
            raise ValueError(f"action of {agent} contains NaN or inf: {nu[i]}")
        # Flagged when outside the (float32) action Box: a float32 action at the Box's bound may round
        # past the float64 limit by ~1e-7 relative; it is clipped to the limit but is a valid action.
        clipped = (np.abs(nu) > self._box_limit).any(axis=1)
        nu = np.minimum(np.maximum(nu, -self.limits), self.limits)  # np.clip, without its wrapper
        self._snapshot = self.world.step(nu)
        if self.display is not None:  # kinematic and deterministic: the same state, posed in the GUI
            with rendering_paused(self.display.client):
                self.display.step(nu)
        self._measure()
        cfg = self.world_config
        rewards, terminations, truncations, observations, infos = {}, {}, {}, {}, {}
        truncate = self.world.step_count >= cfg.max_steps
        # Python floats, once: the same IEEE double arithmetic as on numpy's scalars, without their overhead
        goal, prev, cost = self._goal_distance.tolist(), self._prev_goal.tolist(), self._cost.tolist()
        for agent in list(self.agents):
            i = self._agent_index[agent]
            reached = goal[i] < cfg.goal_tolerance
            collision = bool(self._collision[i])
            r = cfg.reward
            reward = r.progress * (prev[i] - goal[i]) + r.time
            if r.precision:
                reward += r.precision * math.log((prev[i] + cfg.goal_tolerance) / (goal[i] + cfg.goal_tolerance))
            reward += r.success * reached + r.collision * collision + r.cost * cost[i]
            rewards[agent] = float(reward)
            terminations[agent] = reached or collision
            truncations[agent] = bool(truncate and not (reached or collision))
            self._reached[i] |= reached
            observations[agent] = self._observe(i)
            infos[agent] = self._info(i, clipped[i])
            if terminations[agent] or truncations[agent]:
                self._done[i] = True
        self._prev_goal = self._goal_distance.copy()
        self.agents = [a for a in self.agents if not self._done[self._agent_index[a]]]
        return observations, rewards, terminations, truncations, infos

    def render(self, *, overlays: bool | None = None, camera: str | None = None):
        """The current frame (``rgb_array``: (H, W, 3) uint8 of ``render_size``; ``human``: None, the GUI shows it).

        ``camera`` (``fixed``, ``top``, ``follow:<i>``; default ``render_camera``)
        and ``overlays`` (default ``render_overlays``) override the env's
        options for this frame. The overlays are the layers of
        :meth:`show_shield` and :meth:`set_overlay` set at this step or the one
        before, and every ground-truth contact of this step.
        """
        self._require_open("render")
        if self.render_mode == "rgb_array":
            cam = self.render_camera if camera is None else parse_camera(camera, self.n_robots)
            self.world.pose_bodies()  # the world poses its PyBullet bodies only when something needs them
            overlay = self.overlay() if (self.render_overlays if overlays is None else overlays) else None
            return render_rgb(self.world, *self.render_size, camera=cam, overlay=overlay)
        return None

    # -- overlays -------------------------------------------------------------------
    def show_shield(self, agent: str, result: Any) -> None:
        """Draw ``agent``'s shield step ``result`` (a :class:`~cbf_gym.shield.filter.FilterResult`) on frames.

        Shown at this step and the next (a wrapper reports the step it just
        applied, 0.1 s before the frame; a runner that renders before stepping
        shows the decision on the state it was made at); ``None`` removes it.
        """
        self.set_overlay(f"shield/{agent}", result)

    def set_overlay(self, name: str, overlay: Any) -> None:
        """Layer ``name``: an :class:`envs.overlays.Overlay` (world-space polylines, markers, text) or None.

        The hook for anything else to draw (e.g. the predictive mode's paths,
        :func:`envs.overlays.paths_overlay`); drawn at this step and the next.
        """
        if overlay is None:
            self._layers.pop(name, None)
        else:
            self._layers[name] = (getattr(self.world, "step_count", 0), overlay)

    def overlay(self) -> Overlay:
        """The :class:`envs.overlays.Overlay` of this step: the live layers and the contacts, robots labelled."""
        now = self.world.step_count
        parts = [Overlay(labels=tuple(Label(np.r_[state.q[:2], self.robot_config.platform_height + 0.2],
                                            name) for name, state in zip(self.possible_agents, self.world.states)))]
        for name, (step, layer) in sorted(self._layers.items()):
            if step < now - 1:
                continue
            if isinstance(layer, Overlay):
                parts.append(layer)
            else:
                parts.append(shield_overlay(layer, name.split("/", 1)[-1], self.world_config.d_min))
        for i, name in enumerate(self.possible_agents):
            if self._truth_human[i] <= self.world_config.collision_margin:
                contact = self.world.human_contact(i)
                if contact is not None:
                    parts.append(contact_overlay(contact, name))
            if self._truth_robot[i] <= self.world_config.collision_margin:
                parts.append(Overlay(text=((f"{name}: CONTACT with a robot ({self._truth_robot[i]:+.3f} m)",
                                            CONTACT),)))
        return Overlay.join(parts)

    def _show_reset(self) -> None:
        """The display world at the start of the episode: opened on the first reset, rebuilt on a new scenario."""
        global _GUI_HOLDER
        if self.display is None:
            holder = _GUI_HOLDER() if _GUI_HOLDER is not None else None
            if holder is not None and holder is not self and holder.display is not None and not holder.display.closed:
                raise RuntimeError("render_mode='human': PyBullet opens one GUI window per process and another "
                                   "mobile_cbf_v0 env holds it; close() that env first")
            self.display = World(self.scenario, self.world_config, self.robot_config, gui=True)
            _GUI_HOLDER = weakref.ref(self)
        with rendering_paused(self.display.client):
            if self.display.scenario != self.scenario:
                self.display.rebuild(self.scenario)
            self.display.reset(seed=self._crowd_seed)  # as self.world was reset: it replays the same episode

    def close(self) -> None:
        """Disconnect the PyBullet clients (and close the GUI window). Idempotent; any later
        ``reset``/``step``/``render`` raises."""
        self.world.close()
        if self.display is not None:
            self.display.close()

    def _require_open(self, method: str) -> None:
        if self.world.closed:
            raise RuntimeError(f"mobile_cbf_v0: {method}() after close(); a closed env cannot be reopened, "
                               "make a new one")

    def state(self) -> np.ndarray:
        return np.concatenate([self._observe(i) for i in range(self.n_robots)])

    # -- measurements -------------------------------------------------------------
    def _measure(self) -> None:
        snap = self._snapshot
        _, keypoints, _, self._ee_poses = snap.robot_arrays()  # (R, 8, 3), (R, 4, 4) (for the observations too)
        # Every robot's segments against every human skeleton segment (the segments of
        # WorldSnapshot.human_obstacles, without the velocities and margins that only shields read), in one
        # compiled call (inf without humans).
        human = snap.human_keypoints
        ends = _skeleton_ends(*human.shape[:2])
        points = human.reshape(-1, 3)
        c, d = points.take(ends[0], axis=0), points.take(ends[1], axis=0)
        self._object_distance = object_distances(keypoints, c, d) if self.compiled else \
            _object_distances_numpy(keypoints, c, d)
        self._observations = None  # computed for every robot at the first _observe of the step
        error = self._ee_poses[:, :3, 3] - snap.targets[:, :3, 3]
        self._goal_distance = np.sqrt(np.einsum("ij,ij->i", error, error))
        self._truth_human, self._truth_robot = self.world.ground_truths()
        margin = self.world_config.collision_margin
        self._collision = (self._truth_human <= margin) | (self._truth_robot <= margin)
        self._min_distance = self._object_distance.min(axis=1)
        self._cost = (self._min_distance < self.world_config.d_min).astype(float)

    def _observe(self, i: int) -> np.ndarray:
        obs = self._observe_keypoints(i)
        if self.observation == "egocentric":
            return egocentric_observation(obs, self._snapshot, i)
        return obs

    def _observed_humans(self, i: int) -> np.ndarray:
        """The humans robot ``i`` observes (rows of the snapshot): all of them, in the scene's order, when the
        observation holds them all (at most ``max_humans_obs``); else the nearest ``max_humans_obs`` to its
        platform (pelvis to platform origin, in the floor plane), nearest first."""
        snap = self._snapshot
        rows = np.arange(snap.n_humans)
        if snap.n_humans <= self.max_humans:
            return rows
        gap = snap.human_keypoints[:, _PELVIS, :2] - snap.robots[i].q[:2]
        return np.argsort(np.hypot(gap[:, 0], gap[:, 1]), kind="stable")[:self.max_humans]

    def _observe_keypoints(self, i: int) -> np.ndarray:
        if not self.compiled:
            return self._observe_numpy(i)
        snap = self._snapshot
        if snap.n_humans > self.max_humans:  # each robot its own nearest K: one call per robot
            return self._compiled_observations(self._observed_humans(i))[i].copy()
        if self._observations is None:
            self._observations = self._compiled_observations(slice(None))
        return self._observations[i].copy()

    def _compiled_observations(self, humans: np.ndarray | slice) -> np.ndarray:
        """Every robot's observation (R, n) with the humans of rows ``humans`` of the snapshot (indices, or
        ``slice(None)`` for all of them: views, no copies), one compiled call."""
        snap = self._snapshot
        q, _, jacobians, _ = snap.robot_arrays()
        return _observations(
            q, self._ee_poses, snap.targets, self._goal_distance, snap.robot_velocity, jacobians[:, :4],
            snap.human_keypoints[humans, :N_KEYPOINTS], snap.human_velocity[humans, _PELVIS], self._object_distance,
            self.limits, self._arm_position_limits, self.max_humans, DISTANCE_CAP)

    def _observe_numpy(self, i: int) -> np.ndarray:
        """The numpy reference of :meth:`_observe` (one robot's observation)."""
        snap = self._snapshot
        state = snap.robots[i]
        x, y, th = state.q[:3]
        c, s = np.cos(th), np.sin(th)
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> platform frame
        origin = np.array([x, y, 0.0])
        target = snap.targets[i]
        ee = state.ee_pose
        error_world = target[:3, 3] - ee[:3, 3]
        rot_err = matrix_to_rotvec(ee[:3, :3].T @ target[:3, :3])
        own = np.concatenate([state.q[3:] / self._arm_position_limits, [x, y, c, s],
                              rot @ error_world, rot_err, [self._goal_distance[i]],
                              snap.robot_velocity[i] / self.limits])
        others = []
        for j, other in enumerate(snap.robots):
            if j == i:
                continue
            ox, oy, oth = other.q[:3]
            rel = rot @ (np.array([ox, oy, 0.0]) - origin)
            vel = other.keypoint_jacobians[:4].mean(axis=0) @ snap.robot_velocity[j]
            others.append(np.concatenate([rel[:2], [np.cos(oth - th), np.sin(oth - th)],
                                          rot @ (other.ee_pose[:3, 3] - origin), rot @ vel]))
        humans = np.zeros((self.max_humans, HUMAN))
        rows = self._observed_humans(i)
        h = rows.size
        if h:
            kp = (snap.human_keypoints[rows, :N_KEYPOINTS] - origin) @ rot.T
            vel = snap.human_velocity[rows, _PELVIS] @ rot.T
            humans[:h, 0] = 1.0
            humans[:h, 1:1 + 3 * N_KEYPOINTS] = kp.reshape(h, -1)
            humans[:h, 1 + 3 * N_KEYPOINTS:] = vel
        dist = np.minimum(self._object_distance[i], DISTANCE_CAP)
        obs = np.concatenate([own, *others, humans.ravel(), dist])
        return obs.astype(np.float32)

    def _info(self, i: int, clipped: bool) -> dict[str, Any]:
        return {
            "cost": float(self._cost[i]),
            "distances": self._object_distance[i].copy(),
            "min_distance": float(self._min_distance[i]),
            "min_distance_truth": float(self._truth_human[i]),
            "min_distance_robot_truth": float(self._truth_robot[i]),
            "goal_distance": float(self._goal_distance[i]),
            "reached": bool(self._reached[i] or self._goal_distance[i] < self.world_config.goal_tolerance),
            "collision": bool(self._collision[i]),
            "action_clipped": bool(clipped),
            "robot_index": i,
            "world": self._snapshot,
        }


@functools.lru_cache(maxsize=64)
def _skeleton_ends(n_humans: int, n_keypoints: int) -> np.ndarray:
    """Rows of the (H * K, 3) keypoints that are the skeleton segments' ends, shape (2, H * S): human by
    human, segment by segment (the order of :meth:`envs.world.WorldSnapshot.human_obstacles`). Read-only."""
    segments = skeleton_segments(n_keypoints)
    ends = (np.arange(n_humans)[:, None, None] * n_keypoints + segments[None]).reshape(-1, 2).T.copy()
    ends.setflags(write=False)
    return ends


def _object_distances_numpy(keypoints: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The numpy reference of :func:`cbf_gym.kernels.robot.object_distances`, shape (R, 4)."""
    if not c.shape[0]:
        return np.full((keypoints.shape[0], N_OBJECTS), np.inf)
    a = keypoints[:, SEGMENT_ENDPOINTS[:, 0]].reshape(-1, 1, 3)
    b = keypoints[:, SEGMENT_ENDPOINTS[:, 1]].reshape(-1, 1, 3)
    dist = segment_distance(a, b, c[None], d[None], check=False).distance.min(axis=1)
    return dist.reshape(keypoints.shape[0], -1)[:, OBJECT_SEGMENTS].min(axis=2)


def parallel_env(**kwargs: Any) -> MobileCBFParallelEnv:
    """The PettingZoo ParallelEnv (see the module docstring for spaces, reward and info)."""
    return MobileCBFParallelEnv(**kwargs)


def env(**kwargs: Any):
    """The AEC version, through PettingZoo's conversion."""
    return parallel_to_aec(parallel_env(**kwargs))
