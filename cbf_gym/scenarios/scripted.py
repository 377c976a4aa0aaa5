"""The scripted scenarios: where the robots start, where they must reach, how the humans walk.

A :class:`Scenario` is plain, frozen data (no PyBullet): robot starts and
end-effector targets (:class:`RobotSpec`) and preset human paths
(:class:`HumanSpec`). :class:`HumanPath` turns a human's path into a pure
function of the distance walked, which the world's mocap humans follow
(``envs/humans.py``). Humans ignore the robots (spec section 2, CrowdNav's
"invisible robot"), so a path never depends on what the robots do.

Named scenarios (:data:`SCENARIO_NAMES`, :func:`get_scenario`):

``"paper"``
    The paper's Sec. 5.1 set-up exactly as ``SPEC.md`` section 2 fixes it.
``"crossing"``
    The paper's robots; three humans shuttle across the robots' diagonal
    paths at right angles.
``"dense"``
    The paper's robots among 8 humans (shuttles, crossings, two orbits).
``"random"``
    Generated from a seed (:func:`make_random_scenario`); seeds in
    :data:`TRAIN_SEEDS` are for training, :data:`TEST_SEEDS` for evaluation.

Units: metres, seconds, radians. World frame z up, floor at z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.kernels.paths import path_states
from cbf_gym.scenarios.pedestrians import ReplayHuman

__all__ = [
    "RobotSpec",
    "HumanSpec",
    "Scenario",
    "HumanPath",
    "PathSet",
    "LOOP_MODES",
    "CLIPS",
    "ROBOT_CLEARANCE_RADIUS",
    "HUMAN_REACH",
    "HUMAN_START_MARGIN",
    "ARENA_HALF_SIZE",
    "TRAIN_SEEDS",
    "TEST_SEEDS",
    "paper_scenario",
    "crossing_scenario",
    "dense_scenario",
    "make_random_scenario",
    "footprint_distance",
    "orbit_waypoints",
]

#: How a human walks its waypoints: back and forth, or round a closed loop.
LOOP_MODES = ("pingpong", "cycle")
#: Motion-capture clips a human can play (``humanoid3d_{clip}.txt`` of pybullet_data).
CLIPS = ("walk", "run")

_ROBOT = RobotConfig()
#: Conservative footprint radius of a platform (m): half its diagonal, 0.5 m for 0.8 x 0.6 m.
#: Two robot starts closer than twice this are rejected as overlapping.
ROBOT_CLEARANCE_RADIUS = 0.5 * math.hypot(_ROBOT.platform_length, _ROBOT.platform_width)

#: Random scenarios live in the square [-5, 5] x [-5, 5] m (a 10 x 10 m arena).
ARENA_HALF_SIZE = 5.0
#: Seeds of random scenarios for training (disjoint from :data:`TEST_SEEDS`).
TRAIN_SEEDS = range(0, 10_000)
#: Seeds of random scenarios held out for evaluation.
TEST_SEEDS = range(10_000, 10_500)


def _float_tuple(value: Any, field: str, length: int) -> tuple[float, ...]:
    """``value`` as a tuple of ``length`` finite floats, else ValueError naming ``field``."""
    try:
        items = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{field}={value!r}: needs {length} numbers") from None
    if len(items) != length:
        raise ValueError(f"{field}={value!r}: needs {length} numbers, got {len(items)}")
    if not all(math.isfinite(v) for v in items):
        raise ValueError(f"{field}={value!r}: numbers must be finite")
    return items


@dataclass(frozen=True)
class RobotSpec:
    """One robot of a scenario.

    ``start``: platform pose (x, y, theta) in m, m, rad; the arm starts at rest
    (all joints 0). ``target``: end-effector target as [rotation vector (rad);
    position (m)], the paper's (rx, ry, rz, x, y, z).
    """

    start: tuple[float, float, float]
    target: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _float_tuple(self.start, "RobotSpec.start", 3))
        object.__setattr__(self, "target", _float_tuple(self.target, "RobotSpec.target", 6))


@dataclass(frozen=True)
class HumanSpec:
    """One human's preset path.

    ``waypoints``: (x, y) points in m, at least 2, no two consecutive ones equal
    (for ``"cycle"`` the last one must not repeat the first either: the loop
    closes itself). ``speed``: walking speed along the path in m/s.
    ``loop``: ``"pingpong"`` walks the polyline forward then back;
    ``"cycle"`` walks the closed polygon round and round. ``clip``: the mocap
    clip played (``"walk"`` or ``"run"``). ``phase``: the distance in m already
    walked along the path at t = 0 (not a fraction), so the human starts at
    ``HumanPath(spec).position(phase)``; any finite value, taken modulo the
    path's period.
    """

    waypoints: tuple[tuple[float, float], ...]
    speed: float = 1.0
    loop: str = "pingpong"
    clip: str = "walk"
    phase: float = 0.0

    def __post_init__(self) -> None:
        try:
            raw = list(self.waypoints)
        except TypeError:
            raise ValueError(f"HumanSpec.waypoints={self.waypoints!r}: needs a sequence of (x, y) points") from None
        points = tuple(_float_tuple(w, f"HumanSpec.waypoints[{i}]", 2) for i, w in enumerate(raw))
        if len(points) < 2:
            raise ValueError(f"HumanSpec.waypoints={points!r}: a path needs at least 2 points")
        for i in range(1, len(points)):
            if points[i] == points[i - 1]:
                raise ValueError(f"HumanSpec.waypoints[{i}]={points[i]!r}: duplicates the previous waypoint")
        if self.loop == "cycle" and points[-1] == points[0]:
            raise ValueError(f"HumanSpec.waypoints[{len(points) - 1}]={points[-1]!r}: repeats the first waypoint; "
                             "a 'cycle' path closes itself")
        object.__setattr__(self, "waypoints", points)
        try:
            speed = float(self.speed)
        except (TypeError, ValueError):
            raise ValueError(f"HumanSpec.speed={self.speed!r}: must be a positive finite number") from None
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"HumanSpec.speed={self.speed!r}: must be a positive finite number")
        object.__setattr__(self, "speed", speed)
        if self.loop not in LOOP_MODES:
            raise ValueError(f"HumanSpec.loop={self.loop!r}: known loops: {', '.join(LOOP_MODES)}")
        if self.clip not in CLIPS:
            raise ValueError(f"HumanSpec.clip={self.clip!r}: known clips: {', '.join(CLIPS)}")
        try:
            phase = float(self.phase)
        except (TypeError, ValueError):
            raise ValueError(f"HumanSpec.phase={self.phase!r}: must be a finite number (m)") from None
        if not math.isfinite(phase):
            raise ValueError(f"HumanSpec.phase={self.phase!r}: must be a finite number (m)")
        object.__setattr__(self, "phase", phase)

    def path(self) -> "HumanPath":
        """The walk along the path (:class:`HumanPath`), what a mocap human follows."""
        return HumanPath(self)


@dataclass(frozen=True)
class Scenario:
    """A named set of robots (at least one) and humans (any number, maybe none).

    A human is a scripted :class:`HumanSpec` or a recorded pedestrian
    (:class:`~cbf_gym.scenarios.pedestrians.ReplayHuman`, present only within its track's span).
    Lists are accepted and stored as tuples. Robot starts closer than
    ``2 * ROBOT_CLEARANCE_RADIUS`` (1.0 m) to each other are rejected: their
    0.8 x 0.6 m platforms could overlap. ``info``: what the scenario was built
    from, frozen (hashable) data or None (a replayed scene's
    :class:`~cbf_gym.scenarios.replay.ReplayInfo`; None for the scripted ones).
    """

    name: str
    robots: tuple[RobotSpec, ...]
    humans: tuple[HumanSpec | ReplayHuman, ...] = ()
    info: Any = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Scenario.name={self.name!r}: must be a non-empty string")
        robots, humans = tuple(self.robots), tuple(self.humans)
        if not robots:
            raise ValueError("Scenario.robots=(): a scenario needs at least one robot")
        for i, robot in enumerate(robots):
            if not isinstance(robot, RobotSpec):
                raise ValueError(f"Scenario.robots[{i}]={robot!r}: must be a RobotSpec")
        for i, human in enumerate(humans):
            if not isinstance(human, (HumanSpec, ReplayHuman)):
                raise ValueError(f"Scenario.humans[{i}]={human!r}: must be a HumanSpec or a ReplayHuman")
        starts = np.array([r.start[:2] for r in robots])
        gap = np.linalg.norm(starts[:, None] - starts[None], axis=-1) + np.diag(np.full(len(robots), np.inf))
        if gap.min() < 2.0 * ROBOT_CLEARANCE_RADIUS:
            i, j = sorted(np.unravel_index(int(np.argmin(gap)), gap.shape))
            raise ValueError(f"Scenario.robots[{j}].start={robots[j].start!r}: within "
                             f"{2.0 * ROBOT_CLEARANCE_RADIUS:.2f} m of robots[{i}].start={robots[i].start!r} "
                             "(platforms overlap)")
        object.__setattr__(self, "robots", robots)
        object.__setattr__(self, "humans", humans)


class HumanPath:
    r"""A human's path as a pure function of the distance walked ``s`` (m).

    ``"pingpong"``: the polyline of length :math:`L` is walked forward for
    :math:`s \bmod 2L \in [0, L)` and backward for :math:`[L, 2L)`; period
    :math:`2L`. ``"cycle"``: the closed polygon (last waypoint joined to the
    first) of perimeter :math:`L`; period :math:`L`. Every method accepts a
    scalar or an array of distances (or times) and broadcasts.
    :meth:`heading` optionally turns the body gradually around corners and
    turnarounds (``turn_distance``); the position always follows the polyline.
    """

    def __init__(self, spec: HumanSpec) -> None:
        self.spec = spec
        points = np.asarray(spec.waypoints, dtype=float)
        if spec.loop == "cycle":
            points = np.vstack([points, points[:1]])
        self._vertices = points
        self._edges = np.diff(points, axis=0)
        self._edge_lengths = np.linalg.norm(self._edges, axis=1)
        self._directions = self._edges / self._edge_lengths[:, None]
        self._cumulative = np.concatenate([[0.0], np.cumsum(self._edge_lengths)])
        #: Length of the polyline (pingpong, one way) or of the closed loop (cycle), m.
        self.length = float(self._cumulative[-1])
        #: Distance after which the motion repeats, m.
        self.period = 2.0 * self.length if spec.loop == "pingpong" else self.length
        # The walk over one period as a cyclic sequence of "legs" (pingpong: the edges forward, then back),
        # for headings that turn gradually at the corners: leg headings, lengths, start distances, and the
        # turn (rad, in (-pi, pi]; a reversal turns left, +pi) from the previous leg into each leg.
        headings = np.arctan2(self._directions[:, 1], self._directions[:, 0])
        lengths = self._edge_lengths
        if spec.loop == "pingpong":
            headings = np.concatenate([headings, headings[::-1] + np.pi])
            lengths = np.concatenate([lengths, lengths[::-1]])
        self._leg_heading = _wrap(headings)
        self._leg_length = lengths
        self._leg_start = np.concatenate([[0.0], np.cumsum(lengths)])  # (legs + 1,), last = period
        turn = _wrap(self._leg_heading - np.roll(self._leg_heading, 1))
        self._leg_turn = np.where(np.abs(turn) > np.pi - 1e-9, np.pi, turn)
        self._leg_half = 0.5 * np.minimum(self._leg_length, np.roll(self._leg_length, 1))  # widest turn window / 2
        # The path packed as :func:`~cbf_gym.kernels.paths.path_states` reads it, for :meth:`state` at one time.
        self._packed = _pack((self,))

    #: A scripted human is there from the episode's first step to its last.
    start, end = -math.inf, math.inf

    def present(self, t: float) -> bool:
        """Whether the human is in the scene at ``t`` (s): always."""
        return True

    def speed(self, t: float) -> float:
        """The walking speed at ``t`` (m/s): the spec's, constant."""
        return self.spec.speed

    def _locate(self, distance: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(edge index, arc length along the polyline, direction sign) for each distance."""
        s = np.mod(np.asarray(distance, dtype=float), self.period)
        if self.spec.loop == "pingpong":
            backward = s >= self.length
            s = np.where(backward, self.period - s, s)
            sign = 1.0 - 2.0 * backward
        else:
            sign = np.ones_like(s)
        edge = np.minimum(np.searchsorted(self._cumulative, s, side="right") - 1, len(self._edges) - 1)
        return np.maximum(edge, 0), s, sign

    def _evaluate(self, distance: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(position, unit tangent) after walking ``distance``, each ``distance.shape + (2,)``."""
        edge, s, sign = self._locate(distance)
        along = (s - self._cumulative[edge])[..., None]
        return self._vertices[edge] + along * self._directions[edge], sign[..., None] * self._directions[edge]

    def position(self, distance: np.ndarray | float) -> np.ndarray:
        """Point on the path after walking ``distance`` m, shape ``distance.shape + (2,)``."""
        return self._evaluate(distance)[0]

    def tangent(self, distance: np.ndarray | float) -> np.ndarray:
        """Unit walking direction after walking ``distance`` m, shape ``distance.shape + (2,)``."""
        return self._evaluate(distance)[1]

    def distance(self, t: np.ndarray | float) -> np.ndarray:
        """Distance walked at time ``t`` (s): ``phase + speed * t`` (m)."""
        return self.spec.phase + self.spec.speed * np.asarray(t, dtype=float)

    def heading(self, distance: np.ndarray | float, turn_distance: float = 0.0) -> np.ndarray:
        r"""Body heading (rad from the x axis, in (-pi, pi]) after walking ``distance`` m.

        With ``turn_distance = 0`` it is the tangent's direction. Otherwise the
        heading turns at a constant rate per metre over ``turn_distance`` m
        centred on each corner (at most half of either adjacent edge), from
        the incoming to the outgoing direction the short way round; a
        pingpong reversal turns left (+pi). The position is unchanged: only
        the body turns gradually instead of flipping in one step.
        """
        s = np.mod(np.asarray(distance, dtype=float), self.period)
        legs = len(self._leg_length)
        leg = np.clip(np.searchsorted(self._leg_start, s, side="right") - 1, 0, legs - 1)
        heading = self._leg_heading[leg]
        if turn_distance > 0.0:
            half = np.minimum(0.5 * turn_distance, self._leg_half)
            after = s - self._leg_start[leg]  # since the corner at the start of this leg
            before = self._leg_start[leg + 1] - s  # to the corner at its end
            following = (leg + 1) % legs
            heading = np.where(after < half[leg], heading - (0.5 - after / (2.0 * half[leg])) * self._leg_turn[leg],
                               heading)
            heading = np.where(before < half[following],
                               heading + (0.5 - before / (2.0 * half[following])) * self._leg_turn[following],
                               heading)
        return _wrap(heading)

    def state(self, t: np.ndarray | float, turn_distance: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position (..., 2) m, heading (...) rad, distance walked (...) m) at time ``t`` (s).

        ``heading`` is :meth:`heading` with ``turn_distance`` (m): the tangent's
        direction when 0.
        """
        if np.ndim(t) == 0:  # one time: the compiled state of this path alone (as PathSet.states)
            position, heading, distance = path_states(float(t), _ONE_ROW, np.array([float(turn_distance)]),
                                                      *self._packed)
            return position[0], heading[0], distance[0]
        distance = self.distance(t)
        position, tangent = self._evaluate(distance)
        if turn_distance > 0.0:
            return position, self.heading(distance, turn_distance), distance
        return position, np.arctan2(tangent[..., 1], tangent[..., 0]), distance


_ONE_ROW = np.zeros(1, dtype=np.int64)


def _pack(paths: Sequence[HumanPath]) -> tuple[np.ndarray, ...]:
    """``paths`` packed end to end as :func:`~cbf_gym.kernels.paths.path_states` reads them (its docstring says
    the layout): per path its phase, speed, period, length and loop, then its vertex rows and its leg rows."""
    def padded(a: np.ndarray) -> np.ndarray:  # one padding row, so that vertices and directions share offsets
        return np.concatenate([a, np.zeros((1,) + a.shape[1:])])

    def joined(name: str, pad: bool = False, width: tuple[int, ...] = ()) -> np.ndarray:  # no paths: no rows
        return np.concatenate([np.zeros((0,) + width)] + [padded(getattr(p, name)) if pad else getattr(p, name)
                                                          for p in paths])

    v0 = np.cumsum([0] + [len(p._vertices) for p in paths]).astype(np.int64)
    l0 = np.cumsum([0] + [len(p._leg_start) for p in paths]).astype(np.int64)
    arrays = (np.array([p.spec.phase for p in paths], dtype=float),
              np.array([p.spec.speed for p in paths], dtype=float),
              np.array([p.period for p in paths], dtype=float), np.array([p.length for p in paths], dtype=float),
              np.array([p.spec.loop == "pingpong" for p in paths], dtype=bool),
              v0, joined("_cumulative"), joined("_vertices", width=(2,)), joined("_directions", True, (2,)),
              l0, joined("_leg_start"), joined("_leg_heading", True), joined("_leg_turn", True),
              joined("_leg_half", True))
    for a in arrays:
        a.setflags(write=False)
    return arrays


class PathSet:
    """Scripted paths evaluated together: :meth:`states` of any of them at one time in one compiled call.

    What the world asks of its scripted humans every step (:class:`envs.humans.HumanPoses`), without a
    Python call per human. Built once per world (the paths are fixed for its life).
    """

    def __init__(self, paths: Sequence[HumanPath]) -> None:
        self.paths = tuple(paths)
        self._packed = _pack(self.paths)

    def states(self, t: float, rows: np.ndarray, turn_distance: np.ndarray) -> tuple[np.ndarray, ...]:
        """(position (H, 2) m, heading (H,) rad, distance walked (H,) m) of paths ``rows`` (int64 indices) at ``t``
        (s), each as :meth:`HumanPath.state` with ``turn_distance[h]`` (m) gives it."""
        return path_states(float(t), rows, turn_distance, *self._packed)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def orbit_waypoints(center: Sequence[float] = (0.0, 0.0), radius: float = 2.0, n_points: int = 48,
                    start_angle: float = 0.0, clockwise: bool = False) -> tuple[tuple[float, float], ...]:
    """Regular ``n_points``-gon inscribed in a circle (m), from ``start_angle`` (rad), for a ``"cycle"`` path."""
    sign = -1.0 if clockwise else 1.0
    angles = start_angle + sign * 2.0 * np.pi * np.arange(n_points) / n_points
    cx, cy = float(center[0]), float(center[1])
    return tuple((cx + radius * float(np.cos(a)), cy + radius * float(np.sin(a))) for a in angles)


# --------------------------------------------------------------------------- named scenarios

_PAPER_ROBOTS = (
    RobotSpec(start=(-3.0, -3.0, math.pi / 2), target=(0.0, 0.97, 0.0, 3.68, 3.0, 1.0)),
    RobotSpec(start=(3.0, 3.0, -math.pi / 2), target=(0.0, 0.97, 0.0, -2.32, -3.0, 1.0)),
)


def paper_scenario() -> Scenario:
    """The paper's Sec. 5.1 scenario as ``SPEC.md`` section 2 fixes it.

    Human 0 shuttles between the two target points (-2.32, -3) and (3.68, 3),
    starting on that line at (-1.3, -1.98), about 2 m from robot 0, walking
    towards robot 1's end; human 1 orbits the origin counter-clockwise on a
    48-gon of radius 2 m, starting at (2, 0); human 2 shuttles between (3, -3)
    and (-3, 3) starting at (3, -3). All walk at 1.0 m/s.
    """
    end_0, end_1 = (-2.32, -3.0), (3.68, 3.0)
    start_0 = (-1.3, -1.98)
    walked = math.hypot(start_0[0] - end_0[0], start_0[1] - end_0[1])
    humans = (
        HumanSpec(waypoints=(end_0, end_1), speed=1.0, loop="pingpong", phase=walked),
        HumanSpec(waypoints=orbit_waypoints((0.0, 0.0), 2.0, 48), speed=1.0, loop="cycle"),
        HumanSpec(waypoints=((3.0, -3.0), (-3.0, 3.0)), speed=1.0, loop="pingpong"),
    )
    return Scenario("paper", _PAPER_ROBOTS, humans)


def _crossing_spec(center: tuple[float, float], half_length: float, phase: float, speed: float = 1.0) -> HumanSpec:
    """A shuttle through ``center`` along the anti-diagonal (1, -1), i.e. at right angles to the robots' paths."""
    u = np.array([1.0, -1.0]) / math.sqrt(2.0)
    a = np.asarray(center) - half_length * u
    b = np.asarray(center) + half_length * u
    return HumanSpec(waypoints=(tuple(a), tuple(b)), speed=speed, loop="pingpong", phase=phase)


def crossing_scenario() -> Scenario:
    """The paper's robots; three humans cross their (diagonal) paths at right angles.

    The robots drive along the diagonal y ~ x; each human shuttles 5 m along
    the anti-diagonal through (-1.5, -1.5), (0, 0) and (1.5, 1.5), with
    starts staggered by 2.5 m of walking, at 1.0 m/s.
    """
    humans = tuple(_crossing_spec(c, 2.5, phase) for c, phase in
                   (((-1.5, -1.5), 0.0), ((0.0, 0.0), 2.5), ((1.5, 1.5), 5.0)))
    return Scenario("crossing", _PAPER_ROBOTS, humans)


def dense_scenario() -> Scenario:
    """The paper's robots among 8 humans.

    Two shuttles along the robots' diagonal (offset 1 m either side), four
    crossings at right angles (through (-2, -2), (-0.7, -0.7), (0.7, 0.7),
    (2, 2)), an orbit of radius 1.5 m counter-clockwise and one of radius
    3 m clockwise, speeds 0.8-1.3 m/s.
    """
    humans = (
        HumanSpec(waypoints=((-3.0, -2.0), (3.0, 4.0)), speed=1.0, phase=1.0),
        HumanSpec(waypoints=((3.0, 2.0), (-3.0, -4.0)), speed=1.2, phase=2.0),
        _crossing_spec((-2.0, -2.0), 2.0, 0.0, 0.9),
        _crossing_spec((-0.7, -0.7), 2.5, 3.0, 1.1),
        _crossing_spec((0.7, 0.7), 2.5, 1.5, 1.3),
        _crossing_spec((2.0, 2.0), 2.0, 2.0, 0.8),
        HumanSpec(waypoints=orbit_waypoints((0.0, 0.0), 1.5, 48, start_angle=math.pi / 2), speed=1.0, loop="cycle"),
        HumanSpec(waypoints=orbit_waypoints((0.0, 0.0), 3.0, 48, start_angle=math.pi, clockwise=True), speed=1.2,
                  loop="cycle"),
    )
    return Scenario("dense", _PAPER_ROBOTS, humans)


# --------------------------------------------------------------------------- random scenarios

_RUN_ABOVE = 1.4  # m/s, faster humans play the run clip (the walk clip's own pace is ~0.98 m/s)
_SPEED_RANGE = (0.5, 1.8)  # m/s
_TARGET_Z_RANGE = (0.6, 1.3)  # m, end-effector target heights the arm on its 0.3 m platform reaches
_START_TARGET_RANGE = (3.0, 8.0)  # m, horizontal distance from a robot's start to its target
_TARGET_TILT_MAX = 1.2  # rad, target tool tilt from vertical (the paper's is 0.97)
_ROBOT_MARGIN = 0.5  # m, starts and targets kept this far inside the arena
_TARGET_SPACING = 2.0  # m, between two robots' targets
_TARGET_TO_OTHER_START = 1.5  # m, a target this far from every other robot's start
_START_SPACING = 1.5  # m, between random robot starts (> 2 * ROBOT_CLEARANCE_RADIUS)
_HUMAN_START_CLEARANCE = 1.2  # m, a human's t = 0 position this far from every robot start (centre)
#: How far a humanoid's collision shapes reach horizontally from its path position (m), per clip, over
#: every phase of the gait (measured with PyBullet: walk 0.480 m, run 0.768 m at the world's
#: ``human_scale`` 0.25; rounded up; ``tests/scenarios/test_scenarios.py`` re-measures them).
HUMAN_REACH = {"walk": 0.50, "run": 0.80}
#: Margin (m) beyond D_min between every human's and every robot's whole body at t = 0 of a random scenario.
HUMAN_START_MARGIN = 0.1
_PATH_KINDS = ("shuttle", "orbit", "crossing", "waypoints")


def _way_fits(start: np.ndarray, target: np.ndarray, robots: Sequence[RobotSpec]) -> bool:
    """Whether a robot driving from ``start`` (x, y) to its target above ``target`` (x, y) fits beside ``robots``:
    3-8 m from start to target, starts at least 1.5 m apart, targets 2 m, a target 1.5 m from every other
    start (the rules of :func:`make_random_scenario`; the arena's bounds are the caller's)."""
    if not _START_TARGET_RANGE[0] <= np.linalg.norm(target - start) <= _START_TARGET_RANGE[1]:
        return False
    return not any(np.linalg.norm(start - r.start[:2]) < _START_SPACING
                   or np.linalg.norm(target - r.target[3:5]) < _TARGET_SPACING
                   or np.linalg.norm(target - r.start[:2]) < _TARGET_TO_OTHER_START
                   or np.linalg.norm(start - r.target[3:5]) < _TARGET_TO_OTHER_START for r in robots)


def _robot_at(rng: np.random.Generator, start: np.ndarray, target: np.ndarray) -> RobotSpec:
    """The robot starting at ``start`` (x, y) for the target above ``target`` (x, y), drawn from ``rng`` in
    this order: heading uniform, the tool's tilt from vertical (up to 1.2 rad) about a uniform horizontal
    axis, the target's height (0.6-1.3 m)."""
    theta = rng.uniform(-math.pi, math.pi)
    tilt, axis = rng.uniform(0.0, _TARGET_TILT_MAX), rng.uniform(-math.pi, math.pi)
    rotvec = (tilt * math.cos(axis), tilt * math.sin(axis), 0.0)  # tool tilted about a horizontal axis
    z = rng.uniform(*_TARGET_Z_RANGE)
    return RobotSpec(start=(start[0], start[1], theta), target=(*rotvec, target[0], target[1], z))


def _random_robots(rng: np.random.Generator, n_robots: int) -> tuple[RobotSpec, ...]:
    lo, hi = -ARENA_HALF_SIZE + _ROBOT_MARGIN, ARENA_HALF_SIZE - _ROBOT_MARGIN
    robots: list[RobotSpec] = []
    for _ in range(1000 * n_robots):
        if len(robots) == n_robots:
            break
        start = rng.uniform(lo, hi, size=2)
        target = rng.uniform(lo, hi, size=2)
        if _way_fits(start, target, robots):
            robots.append(_robot_at(rng, start, target))
    if len(robots) < n_robots:
        raise ValueError(f"n_robots={n_robots}: cannot place that many robots in the "
                         f"{2 * ARENA_HALF_SIZE:.0f} m arena")
    return tuple(robots)


def _inside(points: np.ndarray) -> bool:
    return bool(np.all(np.abs(points) <= ARENA_HALF_SIZE))


def _random_path(rng: np.random.Generator, kind: str, robots: Sequence[RobotSpec]) -> tuple[np.ndarray, str] | None:
    """Waypoints (n, 2) and loop mode of one random path of ``kind``, or None if it left the arena."""
    h = ARENA_HALF_SIZE
    if kind == "shuttle":
        a = rng.uniform(-h, h, size=2)
        heading, length = rng.uniform(-math.pi, math.pi), rng.uniform(3.0, 8.0)
        points, loop = np.array([a, a + length * np.array([math.cos(heading), math.sin(heading)])]), "pingpong"
    elif kind == "orbit":
        radius = rng.uniform(1.0, 3.0)
        center = rng.uniform(-h + radius, h - radius, size=2)
        points = np.asarray(orbit_waypoints(center, radius, 48, rng.uniform(-math.pi, math.pi),
                                            clockwise=bool(rng.integers(2))))
        loop = "cycle"
    elif kind == "crossing":
        robot = robots[int(rng.integers(len(robots)))]
        start, target = np.asarray(robot.start[:2]), np.asarray(robot.target[3:5])
        along = target - start
        center = start + rng.uniform(0.2, 0.8) * along
        normal = np.array([-along[1], along[0]]) / np.linalg.norm(along)
        half = rng.uniform(2.0, 4.0)
        points, loop = np.array([center - half * normal, center + half * normal]), "pingpong"
    else:  # "waypoints": random waypoints in the arena
        n = int(rng.integers(3, 7))
        points = rng.uniform(-h, h, size=(n, 2))
        if np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) < 0.5):
            return None
        loop = "cycle" if rng.integers(2) else "pingpong"
        if loop == "cycle" and np.linalg.norm(points[-1] - points[0]) < 0.5:
            return None
    return (points, loop) if _inside(points) else None


def footprint_distance(point: np.ndarray, start: Sequence[float], cfg: RobotConfig = _ROBOT) -> float:
    """Horizontal distance (m) of ``point`` (x, y) to a robot at rest at ``start`` (x, y, theta).

    At rest (arm joints 0, the arm vertical over the platform centre) the robot's collision shapes lie
    over its footprint: the L x W platform rectangle (0 inside it) and the arm's links, within
    ``arm_link_radius`` of the vertical axis through the centre (inside the rectangle for the default
    sizes; kept for other configs). A lower bound of the 3-D distance to the robot's body.
    """
    x, y, theta = (float(v) for v in start)
    d = np.asarray(point, dtype=float)[:2] - (x, y)
    c, s = math.cos(theta), math.sin(theta)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])  # in the platform frame
    outside = np.maximum(np.abs(local) - (0.5 * cfg.platform_length, 0.5 * cfg.platform_width), 0.0)
    return float(min(np.linalg.norm(outside), max(np.linalg.norm(d) - cfg.arm_link_radius, 0.0)))


def _random_human(rng: np.random.Generator, robots: Sequence[RobotSpec], clearance: float) -> HumanSpec:
    starts = np.array([r.start[:2] for r in robots])
    for _ in range(1000):
        drawn = _random_path(rng, _PATH_KINDS[int(rng.integers(len(_PATH_KINDS)))], robots)
        if drawn is None:
            continue
        points, loop = drawn
        speed = float(rng.uniform(*_SPEED_RANGE))
        clip = "run" if speed > _RUN_ABOVE else "walk"
        spec = HumanSpec(waypoints=tuple(map(tuple, points)), speed=speed, loop=loop, clip=clip)
        path = HumanPath(spec)
        phase = float(rng.uniform(0.0, path.period))
        position = path.position(phase)
        if np.linalg.norm(starts - position, axis=1).min() < _HUMAN_START_CLEARANCE:
            continue
        # Whole bodies, not centres: the human's reach from its path position and the robots' footprints.
        # Checked after the centre rule, so a seed whose humans all pass it draws exactly what it drew before.
        if min(footprint_distance(position, r.start) for r in robots) < clearance + HUMAN_REACH[clip]:
            continue
        return HumanSpec(waypoints=spec.waypoints, speed=speed, loop=loop, clip=clip, phase=phase)
    raise RuntimeError("could not place a random human")  # pragma: no cover (probability ~0)


#: Random scenarios have 1 to this many humans.
MAX_RANDOM_HUMANS = 8


def make_random_scenario(seed: int, n_robots: int = 2, n_humans: int | None = None,
                         human_cap: int | None = None, d_min: float | None = None,
                         start_margin: float = HUMAN_START_MARGIN) -> Scenario:
    """A random scenario, a deterministic function of ``seed`` (numpy ``default_rng``).

    Robots: starts (x, y) uniform within 0.5 m of the edge of the 10 x 10 m
    arena, heading uniform, starts at least 1.5 m apart; targets inside the
    arena 3-8 m (horizontally) from their robot's start, at height 0.6-1.3 m,
    the tool tilted up to 1.2 rad about a random horizontal axis, at least
    2 m from other targets and 1.5 m from other robots' starts. Humans
    (``n_humans`` or uniform 1-8): shuttle, orbit, crossing (at right angles to
    a robot's start-target line) or random-waypoint paths inside the arena,
    speeds uniform 0.5-1.8 m/s (``"run"`` clip above 1.4 m/s), random initial
    phase, and at t = 0 at least 1.2 m from every robot start and, whole
    bodies, at least ``d_min + start_margin`` from every robot: the horizontal
    distance of its path position to the robot's footprint at rest
    (:func:`footprint_distance`) is at least that plus the clip's
    :data:`HUMAN_REACH`, so the ground truth at t = 0 is at least
    ``d_min + start_margin``. A human drawn too close is drawn again (the
    same rejection loop as the 1.2 m rule). ``d_min`` defaults to
    :attr:`WorldConfig.d_min`; ``start_margin`` to :data:`HUMAN_START_MARGIN`.

    ``human_cap`` keeps only the first ``human_cap`` of those humans (a
    curriculum, ``train.py --human-curriculum``): the robots and the humans
    kept are exactly those of the uncapped scenario.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r}: must be a non-negative integer")
    if not isinstance(n_robots, (int, np.integer)) or n_robots < 1:
        raise ValueError(f"n_robots={n_robots!r}: must be a positive integer")
    if n_humans is not None and (not isinstance(n_humans, (int, np.integer)) or n_humans < 0):
        raise ValueError(f"n_humans={n_humans!r}: must be a non-negative integer or None")
    if human_cap is not None and (isinstance(human_cap, bool) or not isinstance(human_cap, (int, np.integer))
                                  or human_cap < 0):
        raise ValueError(f"human_cap={human_cap!r}: must be a non-negative integer or None")
    d_min = WorldConfig().d_min if d_min is None else d_min
    for name, value in (("d_min", d_min), ("start_margin", start_margin)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value)
                                                                                  and value >= 0):
            raise ValueError(f"{name}={value!r}: must be a finite number >= 0 (m)")
    rng = np.random.default_rng(int(seed))
    robots = _random_robots(rng, int(n_robots))
    count = int(rng.integers(1, MAX_RANDOM_HUMANS + 1)) if n_humans is None else int(n_humans)
    humans = tuple(_random_human(rng, robots, float(d_min) + float(start_margin)) for _ in range(count))
    if human_cap is not None and human_cap < count:
        return Scenario(f"random-{int(seed)}-cap{int(human_cap)}", robots, humans[:human_cap])
    return Scenario(f"random-{int(seed)}", robots, humans)
