r"""Reactive humans: navground pedestrians who may see the robots (``SPEC.md`` section 6).

:class:`ReactiveCrowd` owns one navground ``core.Behavior`` per human and
moves the humans in the floor plane, one control period at a time. The world
calls :meth:`ReactiveCrowd.step` every step with the robots' platform poses and
velocities and gets each human's new position, velocity, heading and distance
walked; it animates the mocap clip from them (the clip's phase follows the
distance walked, the body's heading the heading). The crowd keeps its own
state: the humans are where the crowd put them, the robots are where the
world says they are.

Human motion (``WorldConfig.human_model``): navground's HL pedestrian model
(Guzzi et al., ICRA 2013), ORCA (van den Berg et al. 2011), HRVO (Snape et al.
2011) or the social force model (Helbing and Molnar 1995), each human a disc
of radius ``WorldConfig.human_radius`` (0.3 m, CrowdNav's human radius) with
omnidirectional kinematics, navground's defaults otherwise (HL: tau 0.125 s,
eta 0.5 s, horizon 5 m, no safety margin). Each human walks to a target drawn
uniformly in the scene and draws a new one when within
:attr:`PeopleConfig.target_tolerance` of it; its desired speed is
``WorldConfig.human_speed`` or drawn from
:math:`\mathcal N(\mu, \sigma)` = N(1.34, 0.26) m/s clipped to [0.5, 2.0] m/s
(pedsim's and Arena-Rosnav's setting). The humans always see each other, as
moving neighbours.

What a human sees of a robot: its platform's circumscribed disc, radius
:math:`\tfrac12\sqrt{L^2 + W^2}` = 0.5 m for the 0.8 x 0.6 m platform (the
honest conservative disc: the whole footprint lies inside it), and, when the
world passes them, discs of radius ``RobotConfig.arm_link_radius`` at points
of the arm's floor projection. navground's obstacle types are discs, moving
(``Neighbor``) or static (``Disc``), and static ``LineSegment`` walls: a
moving arm fits only as discs, which every one of the four behaviours
accepts.

Who sees the robots (``WorldConfig.robot_visibility``, a share ``s`` in
[0, 1]): of ``N`` humans the :math:`\lfloor sN + \tfrac12 \rfloor` with the
smallest draws of a per-human uniform variable (from the seed), so a larger
share adds seers and never swaps them; 0 is CrowdNav's invisible robot.

People's behaviours towards the robots (``WorldConfig.human_behaviour``,
after HuNavSim, Pérez-Higueras et al., RA-L 2023, robotics-upo/hunav_sim;
:class:`PeopleConfig` cites each parameter). Every behaviour but ``regular``
sees the robots whatever the share, since it reacts to them; each reacts to
the nearest robot (centre to centre, as HuNavSim measures) and walks like
``regular`` (seeing the robots) when no robot is within its distance:

``regular``
    Walks its way; sees the robots as moving neighbours if it is among the
    share that sees them (HuNavSim: "treats the robot like another human").
``impassive``
    Walks its way; sees the robots as static obstacles (discs at their current
    place, no velocity), as HuNavSim adds the robot to the agent's obstacles.
``surprised``
    Within 4 m of a robot: stops and turns to face it at up to pi rad/s.
``scared``
    Within 3 m: walks at 0.6 m/s at most, along its own way with the part
    towards the robot removed, pushed away the more the nearer it is
    (:meth:`ReactiveCrowd._flee_direction`), and never towards the robot, so
    its distance to a standing robot does not shrink; at 3 m it slides round
    the robot (HuNavSim: speed 0.6 m/s and an extra repulsion from the robot).
``curious``
    Within 10 m (HuNavSim's view distance): walks to the robot at its desired
    speed times ``d / 10 m`` (slower as it nears), stops 1.5 m from the robot's
    centre and faces it.
``threatening``
    Within 4 m: heads for the point 1.1 m in front of the robot (along the
    platform's x axis) at 2 m/s, round the robot if it must, slows as it
    arrives, stays there, and faces the robot once it is standing.

A crowd's level of detail (``WorldConfig.far_human_period`` P, off at 1): a human walking its way farther
than ``WorldConfig.far_human_distance`` from every robot's platform centre runs its behaviour once per P
control steps and holds the command in between, as navground's ``sim.Agent`` does with a control period
(the behaviour computes for the period it holds, :meth:`ReactiveCrowd._schedule`).

HuNavSim's field of view (a robot behind a human is not seen) and its
behaviour durations (30-40 s, once) are left out: the field of view makes a
scared human who turns to flee forget the robot and turn back, and no
duration is shorter than our 30 s episode.

The models differ in how far they give way: HL, ORCA and HRVO humans who see
a standing robot keep their discs apart (centres 0.80 m apart head-on, the
0.3 + 0.5 m of the discs); navground's social force is soft, and its humans
pass with their centre 0.43 m from the robot's (``tests/envs/test_crowd.py``).

Units: metres, seconds, radians; world frame, z up, floor plane (x, y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

try:
    from navground import core
except ImportError as exc:  # pragma: no cover (the extra is missing)
    raise ImportError("envs.crowd needs navground, the 'crowd' extra: pip install -e '.[crowd]'") from exc

from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.kernels.crowd import neighbours_in_reach
from cbf_gym.scenarios import ARENA_HALF_SIZE

__all__ = ["NAVGROUND_BEHAVIOURS", "PeopleConfig", "CrowdState", "ReactiveCrowd", "visible_humans",
           "desired_speeds"]

#: navground's registered name of each ``WorldConfig.human_model``.
NAVGROUND_BEHAVIOURS = {"hl": "HL", "orca": "ORCA", "hrvo": "HRVO", "social_force": "SocialForce"}
assert tuple(NAVGROUND_BEHAVIOURS) == WorldConfig.HUMAN_MODELS

# Random streams of a human (one SeedSequence per seed, human and stream: a human's draws do not depend on how
# many humans there are or on the other streams).
_CROWD_TAG = 30  # a fixed tag of the crowd's streams; keeps them apart from other users of the episode seed
_VISIBILITY, _SPEED, _TARGETS = 0, 1, 2

# Behaviours, in WorldConfig.HUMAN_BEHAVIOURS' order.
_REGULAR, _IMPASSIVE, _SURPRISED, _SCARED, _CURIOUS, _THREATENING = range(6)
assert len(WorldConfig.HUMAN_BEHAVIOURS) == 6 and WorldConfig.HUMAN_BEHAVIOURS[_THREATENING] == "threatening"
#: rad, how far from the direction to its target navground's HL tries headings (``HLBehavior::
#: desired_velocity_towards_point``'s ``max_angle``).
_HL_MAX_ANGLE = 1.6
# Per-step modes of a human: walking to its own target (not seeing the robots, seeing them as moving neighbours, as
# static obstacles), then the reactions.
_WALK, _WALK_SEEING, _WALK_STATIC, _STOP_AND_LOOK, _FLEE, _APPROACH, _BLOCK = range(7)


@dataclass(frozen=True)
class PeopleConfig:
    """Targets, standing and HuNavSim's behaviour parameters (robotics-upo/hunav_sim, ``hunav_agent_manager``).

    HuNavSim's defaults are its ``hunav_loader.cpp`` "default" configuration and
    its ``AgentManager`` (``agent_manager.cpp``); the first release hard-coded
    the threatening goal 1.1 m in front of the robot and 2.0 m/s
    (``blockRobot``), which later releases made the parameter ``behavior.dist``
    (default 1.4 m). HuNavSim computes that point as
    ``(x + d sin(yaw), y + d cos(yaw))``, although it turns frames by
    ``(cos(yaw), sin(yaw))`` elsewhere (``lineOfSight``); here it lies along the
    platform's heading.
    """

    target_tolerance: float = 0.3  # m, a target is reached within this (HuNavSim's example goal_radius)
    min_target_distance: float = 2.0  # m, a new target lies at least this far from the human (assumed)
    target_margin: float = 0.5  # m, targets are drawn this far inside the scene's bounds (assumed)
    standing_speed: float = 0.05  # m/s, below this a human stands: its heading holds (or faces the robot)
    look_rate: float = math.pi  # rad/s, turn rate facing a robot (HuNavSim lookAtTheRobot: max_ang_vel = M_PI)
    surprised_distance: float = 4.0  # m (HuNavSim default config: surprised dist 4.0)
    scared_distance: float = 3.0  # m (HuNavSim default config: scared dist 3.0)
    scared_speed: float = 0.6  # m/s (HuNavSim default config: scared vel 0.6; avoidRobot)
    curious_distance: float = 10.0  # m (HuNavSim BTCuriousNav IsRobotVisible distance 10.0, max_dist_view_ 10.0)
    curious_stop_distance: float = 1.5  # m (HuNavSim default config: curious dist 1.5; approximateRobot)
    threatening_distance: float = 4.0  # m (HuNavSim BTThreateningNav IsRobotVisible distance 4.0)
    threatening_front: float = 1.1  # m, goal ahead of the robot (HuNavSim blockRobot, first release)
    threatening_speed: float = 2.0  # m/s (HuNavSim blockRobot: desiredVelocity = 2.0)
    threatening_tolerance: float = 0.05  # m, that goal's radius (HuNavSim blockRobot: g.radius = 0.05)
    # s, a threatening human slows to (distance to its goal) / this, so it stops there instead of overshooting
    # at 2 m/s by up to 0.2 m a step (assumed)
    arrival_time: float = 0.5

    def __post_init__(self) -> None:
        for name in ("target_tolerance", "look_rate", "surprised_distance", "scared_distance", "scared_speed",
                     "curious_distance", "curious_stop_distance", "threatening_speed", "threatening_tolerance",
                     "arrival_time"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"PeopleConfig.{name}={value!r}: must be a positive finite number")
        for name in ("min_target_distance", "target_margin", "standing_speed", "threatening_front"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"PeopleConfig.{name}={value!r}: must be a finite number >= 0")


class CrowdState(NamedTuple):
    """The humans after a step (copies; N humans).

    ``position`` (N, 2) m and ``velocity`` (N, 2) m/s in the floor plane;
    ``heading`` (N,) rad in (-pi, pi], the body's facing (the velocity's
    direction while walking); ``distance`` (N,) m walked since the start (the
    gait phase is ``distance / distance_per_cycle``); ``reacting`` (N,) bool,
    whether the human's behaviour (surprised, scared, curious, threatening)
    acts on a robot this step.
    """

    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    distance: np.ndarray
    reacting: np.ndarray


def _stream(seed: int, human: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), _CROWD_TAG, int(human), stream]))


def visible_humans(share: float, n_humans: int, seed: int) -> np.ndarray:
    r"""Which of ``n_humans`` see the robots, (N,) bool: the :math:`\lfloor sN + \frac12\rfloor` with the smallest
    per-human draw (``seed``), so a larger share only adds seers."""
    draws = np.array([_stream(seed, k, _VISIBILITY).random() for k in range(n_humans)])
    sees = np.zeros(n_humans, dtype=bool)
    sees[np.argsort(draws, kind="stable")[:int(math.floor(share * n_humans + 0.5))]] = True
    return sees


def desired_speeds(world: WorldConfig, n_humans: int, seed: int) -> np.ndarray:
    """Each human's desired speed (N,) m/s: ``world.human_speed``, or N(mean, std) clipped to the range."""
    if world.human_speed is not None:
        return np.full(n_humans, float(world.human_speed))
    lo, hi = world.human_speed_range
    return np.array([min(max(_stream(seed, k, _SPEED).normal(world.human_speed_mean, world.human_speed_std), lo), hi)
                     for k in range(n_humans)])


def _wrap(angle: float) -> float:
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


class ReactiveCrowd:
    """N reactive humans, each one navground behaviour, stepped by the world.

    Args:
        world: The world's config: ``human_model``, ``robot_visibility``,
            ``human_behaviour``, the speeds, ``human_radius``, ``dt``.
        positions: (N, 2) m, the humans' start (e.g. a scenario human's path
            position at t = 0).
        seed: The episode's seed: the same seed gives the same crowd (speeds,
            who sees the robots, every target).
        targets: (N, 2) m, each human's first target (e.g. the opposite point
            of a circle crossing); default: drawn like every later one.
        headings: (N,) rad at the start; default: towards the first target.
        bounds: ((x_min, y_min), (x_max, y_max)) m of the scene targets are drawn
            in; default the random scenarios' 10 x 10 m arena.
        robot: The robots' config (the platform's disc, the arm links' radius).
        people: Targets, standing and the behaviours' parameters.

    Per step (:meth:`step`), for each human: its own position, velocity and
    heading, its target, the other humans as moving neighbours, and the robots
    as the behaviour wants them go into its navground behaviour; the command's
    velocity moves it for ``dt``. The world's loop::

        crowd = ReactiveCrowd(world_config, starts, seed)        # at reset
        state = crowd.state()                                    # t = 0, at rest
        ...
        state = crowd.step(platform_poses, platform_velocities)  # every step: (R, 3), (R, 2)
        # human k: state.position[k] (m), state.heading[k] (rad), gait phase
        # state.distance[k] / distance_per_cycle, standing when state.velocity[k] is ~0

    A step creates no navground object: each human's behaviour, target and
    neighbour objects are built once and updated in place.
    """

    def __init__(self, world: WorldConfig, positions: np.ndarray | Sequence, seed: int, *,
                 targets: np.ndarray | Sequence | None = None, headings: np.ndarray | Sequence | None = None,
                 bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
                 robot: RobotConfig | None = None, people: PeopleConfig | None = None) -> None:
        if not isinstance(world, WorldConfig):
            raise ValueError(f"world={world!r}: must be a WorldConfig")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed={seed!r}: must be a non-negative integer")
        self.world, self.seed = world, int(seed)
        self.robot = robot if robot is not None else RobotConfig()
        self.people = people if people is not None else PeopleConfig()
        p = self.people
        self._position = self._points(positions, "positions")
        n = self.n_humans = len(self._position)
        h = ARENA_HALF_SIZE
        (x0, y0), (x1, y1) = bounds if bounds is not None else ((-h, -h), (h, h))
        m = p.target_margin
        self._low, self._high = np.array([x0 + m, y0 + m]), np.array([x1 - m, y1 - m])
        if not np.all(self._low < self._high):
            raise ValueError(f"bounds={bounds!r}: leave no room for targets {m} m inside them")
        #: Each human's behaviour towards the robots (``WorldConfig.human_behaviours``).
        self.behaviours = world.human_behaviours(n)
        #: Whether each human sees the robots: the visibility share's, or any behaviour but ``regular``.
        self.sees_robots = visible_humans(world.robot_visibility, n, self.seed) | np.array(
            [b != "regular" for b in self.behaviours], dtype=bool)
        #: Each human's desired speed (m/s).
        self.speeds = desired_speeds(world, n, self.seed)
        self._target_rngs = [_stream(self.seed, k, _TARGETS) for k in range(n)]
        self._goal = (self._points(targets, "targets") if targets is not None
                      else np.array([self._draw_target(k, self._position[k]) for k in range(n)]).reshape(n, 2))
        if len(self._goal) != n:
            raise ValueError(f"targets: {len(self._goal)} targets for {n} humans")
        self._velocity = np.zeros((n, 2))
        if headings is None:
            to_goal = self._goal - self._position
            self._heading = np.arctan2(to_goal[:, 1], to_goal[:, 0])
        else:
            self._heading = np.asarray(headings, dtype=float).reshape(-1).copy()
            if self._heading.shape != (n,) or not np.all(np.isfinite(self._heading)):
                raise ValueError(f"headings: needs {n} finite angles (rad)")
        self._distance = np.zeros(n)
        self._reacting = np.zeros(n, dtype=bool)
        self.platform_radius = 0.5 * math.hypot(self.robot.platform_length, self.robot.platform_width)

        # One navground behaviour per human, one Neighbor per human (updated in place every step), and each
        # human's list of the others, so a step creates no navground object.
        navground_name = NAVGROUND_BEHAVIOURS[world.human_model]
        self._behaviour_objects, self._targets = [], []
        for k in range(n):
            b = core.Behavior.make_type(navground_name)
            b.kinematics = core.Kinematics.make_type("Omni")
            b.kinematics.max_speed = max(float(self.speeds[k]), p.threatening_speed)
            b.radius = world.human_radius
            b.optimal_speed = float(self.speeds[k])
            b.target = core.Target.Point(self._goal[k], p.target_tolerance)
            self._behaviour_objects.append(b)
            self._targets.append(b.target_ref)
        self._goal_set = [True] * n  # whether the navground target is the human's own target
        # Only the social force reads the human's orientation (its field of view); HL (aperture pi) and the
        # velocity obstacles of a holonomic agent do not.
        self._set_orientation = world.human_model == "social_force"
        # HL does not read the human's own velocity either: it relaxes from the command it gave last
        # (navground's actuated twist), and its free distances use the target speed (tested).
        self._set_velocity = world.human_model != "hl"
        self._human_neighbours = [core.Neighbor(self._position[k], world.human_radius, (0.0, 0.0), 0)
                                  for k in range(n)]
        self._neighbour_velocity = np.zeros((n, 2))  # the velocities the neighbours hold (set when they change)
        # Each human's position and velocity as a row view, made once: the arrays are updated in place, and a
        # view per setter call would be made afresh every step.
        self._position_rows, self._velocity_rows = list(self._position), list(self._velocity)
        self._others = [[nb for j, nb in enumerate(self._human_neighbours) if j != k] for k in range(n)]
        self._states = [b.environment_state for b in self._behaviour_objects]  # the behaviours' own (by reference)
        self._rows = np.arange(n)
        # HL humans are given only the neighbours within their reach (:meth:`_reachable`): HL's horizon, the
        # margin it adds to the two radii and its eta, as navground's behaviours hold them.
        self._cut = world.human_model == "hl" and n > 0
        if self._cut:
            b = self._behaviour_objects[0]
            self._horizon = float(b.horizon)
            self._margin = float(b.safety_margin) + float(b.social_margin.max_value)
            # with the slack of :meth:`_reachable`: the horizon, the gap HL slows for, the cone of headings
            self._reach_horizon = self._horizon * (1.0 + 1e-3) + 0.01
            self._stopping = self.speeds * float(b.eta) * (1.0 + 1e-3) + 0.01
            self._cone = _HL_MAX_ANGLE + 0.01
        self._commands = np.zeros((n, 2))  # each step's commanded velocities
        self._robot_shape: tuple[int, int] | None = None  # (robots, arm points) the neighbour lists are built for
        self._static_set = [False] * n  # whether a human's static obstacles are non-empty
        # The modes of walking its way, without robots and with; each reaction as (its humans, distance, mode).
        kind = np.array([WorldConfig.HUMAN_BEHAVIOURS.index(b) for b in self.behaviours], dtype=int)
        with_robots = np.where(self.sees_robots, _WALK_SEEING, _WALK)
        with_robots[kind == _IMPASSIVE] = _WALK_STATIC
        self._walk_mode = (np.full(n, _WALK), with_robots)
        self._impassive = bool(np.any(kind == _IMPASSIVE))
        self._reactions = tuple((kind == behaviour, limit, reaction) for behaviour, limit, reaction in (
            (_SURPRISED, p.surprised_distance, _STOP_AND_LOOK), (_SCARED, p.scared_distance, _FLEE),
            (_CURIOUS, p.curious_distance, _APPROACH), (_CURIOUS, p.curious_stop_distance, _STOP_AND_LOOK),
            (_THREATENING, p.threatening_distance, _BLOCK)) if np.any(kind == behaviour))
        # The level of detail (WorldConfig.far_human_period, far_human_distance; :meth:`_schedule`): the step at
        # which each human runs its behaviour next, and the crowd's steps so far.
        self._period, self._far = world.far_human_period, float(world.far_human_distance)
        self._next_plan = np.zeros(n, dtype=np.int64)
        self._steps = 0

    # ------------------------------------------------------------------ construction helpers

    @staticmethod
    def _points(value: np.ndarray | Sequence, name: str) -> np.ndarray:
        points = np.asarray(value, dtype=float)
        if points.size == 0:
            return np.zeros((0, 2))
        if points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
            raise ValueError(f"{name}: needs (N, 2) finite points (m), got shape {points.shape}")
        return points.copy()

    def _draw_target(self, k: int, position: np.ndarray) -> np.ndarray:
        """Human ``k``'s next target: uniform in the bounds, at least ``min_target_distance`` from ``position``."""
        rng = self._target_rngs[k]
        for _ in range(100):
            target = rng.uniform(self._low, self._high)
            if math.hypot(target[0] - position[0], target[1] - position[1]) >= self.people.min_target_distance:
                return target
        return target  # pragma: no cover (a scene too small for the distance: the last draw)

    def _build_robot_neighbours(self, n_robots: int, n_arm: int) -> None:
        """Neighbours and static discs for ``n_robots`` platforms with ``n_arm`` arm points each, and the lists."""
        arm_radius = self.robot.arm_link_radius
        self._robot_neighbours = ([core.Neighbor((0.0, 0.0), self.platform_radius, (0.0, 0.0), 1)
                                   for _ in range(n_robots)]
                                  + [core.Neighbor((0.0, 0.0), arm_radius, (0.0, 0.0), 1)
                                     for _ in range(n_robots * n_arm)])
        self._robot_discs = ([core.Disc((0.0, 0.0), self.platform_radius) for _ in range(n_robots)]
                             + [core.Disc((0.0, 0.0), arm_radius) for _ in range(n_robots * n_arm)])
        self._seeing = [others + self._robot_neighbours for others in self._others]
        self._robot_shape = (n_robots, n_arm)
        if self._cut:  # every neighbour in one array (the humans, then the robots' discs), for the cut lists
            self._objects = np.empty(self.n_humans + len(self._robot_neighbours), dtype=object)
            self._objects[:] = self._human_neighbours + self._robot_neighbours
            # the gap to each neighbour leaves off both radii and HL's margins
            self._object_margin = self.world.human_radius + self._margin + np.array(
                [nb.radius for nb in self._objects.tolist()], dtype=float)
            self._touching = self._object_margin + 0.01  # the radius the discs touch at, with the reach's slack

    def _reachable(self, position: np.ndarray, velocity: np.ndarray, robots: np.ndarray,
                   robot_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        r"""Which neighbours can change the command of each HL human walking its way this step: ``reach``
        (N, N + M) bool (the humans, then the robots' discs; a human is not its own neighbour), how many humans
        and how many neighbours in all each keeps, (N,) int each, and whether any is left out
        (:func:`cbf_gym.kernels.crowd.neighbours_in_reach`).

        navground's HL (``HLBehavior::desired_velocity_towards_point``) tries headings :math:`e` within 1.6 rad
        of the direction to the target, at the target speed :math:`s`, and takes from a neighbour j two
        things: its free distance along each heading (how far the human walks before their discs touch, each
        heading's an ``fmin`` over the neighbours that starts at the horizon :math:`H`), and, along the heading
        it picks, the distance to the neighbour's disc standing, which sets the speed
        :math:`\min(s, d / \eta)`. With :math:`u` the unit vector to j and :math:`g` the gap (centres'
        distance less the radii and HL's margins), the centres' distance at time :math:`t` is at least
        :math:`g + m - t\,u \cdot (s e - v_j)`, so the discs touch no earlier than :math:`g / c` with
        :math:`c = s \max_e u \cdot e - u \cdot v_j` the fastest the gap can close over the cone, after the
        human walks :math:`s g / c`; if :math:`c \le 0` never. The standing distance is at least :math:`g`.
        So a neighbour with :math:`g > s \eta` and :math:`s g > H c` changes no free distance and no speed:
        the command is the same bit for bit without it. (navground 0.7 writes the cruder
        :math:`c = s + \lVert v_j \rVert` in ``CollisionComputation::dynamic_may_collide`` and leaves it
        off.) Nor does one with :math:`g > s \eta` that the human cannot meet within :math:`H / s` along any
        heading in the cone: :math:`\lVert d + v_j t - s t e\rVert > R` for every such :math:`e` and
        :math:`t \in [0, H / s]` (:math:`d` to j's centre, :math:`R` the radii and margins plus 1 cm;
        ``kernels.crowd._may_meet`` decides it exactly), which drops neighbours walking alongside or behind.
        Slack for navground's float32: 1e-3 relative and 1 cm on :math:`H` and :math:`s\eta`, 0.01 rad on the
        cone. ``position`` and ``velocity`` (N, 2) are the humans', ``robots`` and ``robot_velocity`` (M, 2) the
        robots' discs' (m, m/s); a human walking its way heads for its own target at its optimal speed.
        """
        return neighbours_in_reach(position, velocity, self._goal, robots, robot_velocity, self.speeds,
                                   self._object_margin, self._touching, self._reach_horizon, self._stopping,
                                   self._cone)

    def _flee_direction(self, to_goal: np.ndarray, away: np.ndarray, distance: float) -> tuple[float, float]:
        r"""A scared human's unit direction: its way with the part towards the robot removed, plus a push away.

        With :math:`\hat g` the unit direction to its target, :math:`\hat a` the unit direction away from
        the robot and :math:`d_s` the scared distance,

        .. math:: w = \hat g - \min(\hat g \cdot \hat a, 0)\, \hat a
                      + \frac{d_s - d}{d_s}\, \hat a, \qquad u = w / \lVert w \rVert,

        so :math:`u \cdot \hat a \ge 0`: the distance to a standing robot never shrinks. At the edge of the
        scared distance the human slides round the robot; nearer, it is pushed out (HuNavSim's extra
        repulsion grows as the robot nears). A target straight behind the robot leaves no way round: then
        the human turns left of the line to the robot.
        """
        ax, ay = float(away[0]) / max(distance, 1e-9), float(away[1]) / max(distance, 1e-9)
        gx, gy = float(to_goal[0]), float(to_goal[1])
        norm = max(math.hypot(gx, gy), 1e-9)
        gx, gy = gx / norm, gy / norm
        towards = min(gx * ax + gy * ay, 0.0)
        wx, wy = gx - towards * ax, gy - towards * ay
        if math.hypot(wx, wy) < 0.1:  # the target (almost) straight behind the robot
            wx, wy = -ay, ax
        push = max(self.people.scared_distance - distance, 0.0) / self.people.scared_distance
        wx, wy = wx + push * ax, wy + push * ay
        norm = math.hypot(wx, wy)
        return wx / norm, wy / norm

    def _schedule(self, mode: np.ndarray, near: np.ndarray | None) -> np.ndarray:
        """How many control steps each human holds the command its behaviour computes this step (N,) int; 0:
        it does not run its behaviour this step and keeps the command it holds.

        With ``far_human_period`` P > 1 (the crowd's level of detail), a human walking its way (no reaction)
        whose nearest robot's platform centre is farther than ``far_human_distance`` (``near``, (N,) m; None:
        no robots) runs its behaviour once per P steps and holds the command, as a navground agent with a
        control period of P steps (``sim.Agent``: the behaviour computes for that period, the command holds);
        the humans' first periods are staggered (human k's first lasts 1 + k mod P steps) so that about a
        P-th of them run each step. Every other human runs it every step, and so does one that comes within
        the distance (at once) or reaches its target (the next step). P = 1: every human every step.
        """
        n, period = self.n_humans, self._period
        hold = np.ones(n, dtype=np.int64)
        if period == 1:
            return hold
        t = self._steps
        far = mode <= _WALK_STATIC
        if near is not None:
            far &= near > self._far
        if t == 0:
            hold[far] = 1 + self._rows[far] % period
        else:
            hold[far] = period
        hold[far & (t < self._next_plan)] = 0
        running = hold > 0
        self._next_plan[running] = t + hold[running]
        return hold

    # ------------------------------------------------------------------ state

    def state(self) -> CrowdState:
        """The humans now (before the first step: their start, at rest)."""
        return CrowdState(self._position.copy(), self._velocity.copy(), self._heading.copy(),
                          self._distance.copy(), self._reacting.copy())

    @property
    def targets(self) -> np.ndarray:
        """Each human's own current target (N, 2) m (a copy)."""
        return self._goal.copy()

    # ------------------------------------------------------------------ the step

    def step(self, robot_poses: np.ndarray, robot_velocities: np.ndarray, dt: float | None = None,
             arm_points: np.ndarray | None = None) -> CrowdState:
        """Move every human by one control period and return the humans after it.

        Args:
            robot_poses: (R, 3) platform poses (x m, y m, theta rad), theta the
                platform's heading (its x axis, "in front").
            robot_velocities: (R, 2) platform velocities (m/s, world frame).
            dt: The period (s); default ``world.dt``.
            arm_points: Optional (R, K, 2) m, points of each robot's arm in the
                floor plane, each seen as a disc of ``robot.arm_link_radius``
                moving with its platform (e.g. the elbow and the flange when
                they reach beyond the platform's disc).

        The robots are taken as they are now; the humans move with the
        commands their behaviours compute from the state before the step
        (all humans at once, none sees another's new command).
        """
        dt = self.world.dt if dt is None else float(dt)
        poses = np.asarray(robot_poses, dtype=float).reshape(-1, 3)
        velocities = np.asarray(robot_velocities, dtype=float).reshape(-1, 2)
        n_robots = len(poses)
        if len(velocities) != n_robots:
            raise ValueError(f"robot_velocities: {len(velocities)} velocities for {n_robots} robot poses")
        arm = None if arm_points is None else np.asarray(arm_points, dtype=float).reshape(n_robots, -1, 2)
        n_arm = 0 if arm is None else arm.shape[1]
        if self._robot_shape != (n_robots, n_arm):
            self._build_robot_neighbours(n_robots, n_arm)
        if self.n_humans == 0:
            return self.state()
        p = self.people
        position, velocity, heading = self._position, self._velocity, self._heading

        # The robots as moving neighbours and as static discs, the humans as neighbours: updated in place.
        discs = self._impassive
        for r in range(n_robots):
            self._robot_neighbours[r].position = poses[r, :2]
            self._robot_neighbours[r].velocity = velocities[r]
            if discs:
                self._robot_discs[r].position = poses[r, :2]
        if n_arm:
            flat, arm_velocity = arm.reshape(-1, 2), np.repeat(velocities, n_arm, axis=0)
            for a in range(len(flat)):
                self._robot_neighbours[n_robots + a].position = flat[a]
                self._robot_neighbours[n_robots + a].velocity = arm_velocity[a]
                if discs:
                    self._robot_discs[n_robots + a].position = flat[a]
        neighbours, position_rows, velocity_rows = self._human_neighbours, self._position_rows, self._velocity_rows
        for nb, row in zip(neighbours, position_rows):
            nb.position = row
        # A velocity only where its bits changed: a far human holding its command (the level of detail) keeps it.
        changed = (velocity.view(np.int64) != self._neighbour_velocity.view(np.int64)).any(axis=1).nonzero()[0]
        for k in changed.tolist():
            neighbours[k].velocity = velocity_rows[k]
        self._neighbour_velocity[changed] = velocity[changed]
        reach = None  # HL: which neighbours can change each human's command (:meth:`_reachable`)
        if self._cut:
            robots, robot_velocity = ((np.concatenate([poses[:, :2], flat]), np.concatenate([velocities, arm_velocity]))
                                      if n_arm else (poses[:, :2], velocities))
            reach, in_reach, kept, cut = self._reachable(position, velocity, robots, robot_velocity)
            if cut:  # else every human keeps every neighbour: the lists built once
                in_reach, kept = in_reach.tolist(), kept.tolist()
                humans, objects = self._objects[:self.n_humans], self._objects
                every_human, every_neighbour = self.n_humans - 1, len(self._objects) - 1
            else:
                reach = None

        # Each human's mode this step: walking its way (not seeing the robots, seeing them moving, or static), or
        # a reaction to its nearest robot (centre to centre) within the behaviour's distance.
        near = None  # each human's distance to its nearest robot's platform centre (m)
        if n_robots and (self._reactions or self._period > 1):
            offset = poses[None, :, :2] - position[:, None, :]  # (N, R, 2) human -> robot
            gaps = np.hypot(offset[..., 0], offset[..., 1])
            nearest = np.argmin(gaps, axis=1)
            near = gaps[self._rows, nearest]
        if not n_robots:
            mode = self._walk_mode[0]
        elif not self._reactions:
            mode = self._walk_mode[1]
        else:
            mode = self._walk_mode[1].copy()
            for kind, limit, reaction in self._reactions:
                mode[kind & (near <= limit)] = reaction
        self._reacting = mode >= _STOP_AND_LOOK

        modes, holds = mode.tolist(), self._schedule(mode, near).tolist()
        commands = self._commands
        absolute = core.Frame.absolute
        for k in range(self.n_humans):
            hold = holds[k]
            if not hold:
                continue  # the level of detail: it keeps the command it holds (commands[k])
            m = modes[k]
            if m == _STOP_AND_LOOK:
                self._goal_set[k] = False
                commands[k] = 0.0  # stands; faces the robot below
                continue
            b, target, state = self._behaviour_objects[k], self._targets[k], self._states[k]
            b.position = position_rows[k]
            if self._set_velocity:
                b.velocity = velocity_rows[k]
            if self._set_orientation:
                b.orientation = heading[k]
            # HL walking its way: the neighbours within its reach (a list of its own only where some are out).
            if m == _WALK or m == _WALK_STATIC:
                state.neighbors = (self._others[k] if reach is None or in_reach[k] == every_human
                                   else humans[reach[k, :self.n_humans]].tolist())
            elif m == _WALK_SEEING and reach is not None and kept[k] < every_neighbour:
                state.neighbors = objects[reach[k]].tolist()
            else:  # every neighbour within reach, or a reaction (it keeps them all)
                state.neighbors = self._seeing[k]
            if m == _WALK_STATIC:
                state.static_obstacles = self._robot_discs
                self._static_set[k] = True
            elif self._static_set[k]:
                state.static_obstacles = []
                self._static_set[k] = False
            if m <= _WALK_STATIC:
                if not self._goal_set[k]:
                    target.direction = None
                    target.speed = None
                    target.position = self._goal[k]
                    target.position_tolerance = p.target_tolerance
                    self._goal_set[k] = True
            else:
                self._goal_set[k] = False
                r = nearest[k]
                if m == _FLEE:
                    target.position = None
                    target.direction = self._flee_direction(self._goal[k] - position[k], -offset[k, r], near[k])
                    target.speed = p.scared_speed
                elif m == _APPROACH:
                    target.direction = None
                    target.position = poses[r, :2]
                    target.position_tolerance = p.curious_stop_distance
                    target.speed = float(self.speeds[k]) * min(near[k] / p.curious_distance, 1.0)
                else:  # _BLOCK
                    x, y, theta = poses[r].tolist()
                    point = (x + p.threatening_front * math.cos(theta), y + p.threatening_front * math.sin(theta))
                    target.direction = None
                    target.position = point
                    target.position_tolerance = p.threatening_tolerance
                    to_point = math.hypot(point[0] - position[k, 0], point[1] - position[k, 1])
                    target.speed = min(p.threatening_speed, to_point / p.arrival_time)
            commands[k] = b.compute_cmd(dt if hold == 1 else hold * dt, absolute).velocity
        new_velocity = commands
        if self._reactions:
            flee = (mode == _FLEE).nonzero()[0]
            if len(flee):  # never towards the robot (the behaviour relaxes from the last velocity), at most 0.6 m/s
                away = -offset[flee, nearest[flee]] / np.maximum(near[flee], 1e-9)[:, None]
                v = new_velocity[flee]
                v -= np.minimum(np.sum(v * away, axis=1), 0.0)[:, None] * away
                speed = np.hypot(v[:, 0], v[:, 1])
                new_velocity[flee] = v * np.minimum(1.0, p.scared_speed / np.maximum(speed, 1e-12))[:, None]

        # Move; the heading along the velocity while walking, turning to the robot while standing and reacting.
        position += new_velocity * dt
        velocity[:] = new_velocity
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        self._distance += speed * dt
        walking = speed >= p.standing_speed
        heading[:] = np.where(walking, np.arctan2(velocity[:, 1], velocity[:, 0]), heading)
        if self._reactions:
            for k in (~walking & self._reacting).nonzero()[0]:
                r = nearest[k]
                bearing = math.atan2(poses[r, 1] - position[k, 1], poses[r, 0] - position[k, 0])
                step = p.look_rate * dt
                heading[k] = _wrap(heading[k] + min(max(_wrap(bearing - heading[k]), -step), step))

        # A human at its own target draws the next one.
        to_goal = self._goal - position
        for k in (np.hypot(to_goal[:, 0], to_goal[:, 1]) <= p.target_tolerance).nonzero()[0]:
            self._goal[k] = self._draw_target(k, position[k])
            self._goal_set[k] = False
            self._next_plan[k] = self._steps + 1  # it runs its behaviour for the new target next step
        self._steps += 1
        return self.state()
