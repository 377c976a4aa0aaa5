r"""Scenario ``replay``: robots cross a recorded crowd.

:func:`make_replay_scenario` builds a :class:`~cbf_gym.scenarios.scripted.Scenario` from recordings
(:class:`~cbf_gym.scenarios.tracks.Recording`) as a deterministic function of a seed (numpy ``default_rng``).
Plain data, numpy only. The recorded people react to each other, not to our robots (the invisible robot).

**What a seed draws**, in this order:

1. a recording, uniform among ``recordings`` (once per seed: every resample below stays in it);
2. a window :math:`[t_0, t_0 + T]` of the episode's duration :math:`T`, :math:`t_0` uniform on the
   recording's sample grid;
3. the crossing point :math:`c`: the position of one pedestrian at one control time of the window, uniform
   among the samples of pedestrians walking (faster than ``MOVING_SPEED``, 0.05 m/s; among all present if
   nobody walks), so the robots cross where people walk; it becomes the arena's origin;
   and the rotation :math:`\phi` of the recording's frame into the arena's, uniform
   (:class:`~cbf_gym.scenarios.pedestrians.ReplayHuman`: :math:`x = R(\phi)(x_{rec} - c)`);
4. each robot's straight way: the flow axis :math:`a` is the principal axis of the window's velocities
   (the eigenvector of :math:`\sum v v^\top` of the largest eigenvalue; it has no sign, so a sidewalk walked
   both ways has one; drawn uniformly if nobody walks); the way runs at
   :math:`\pm 90° \pm 30°` to it (:data:`WAY_ANGLE`), through the point :math:`q = u\,a`,
   :math:`|u| \le` :data:`CROSSING_SPREAD`, which it passes after a share
   :data:`CROSSING_FRACTION` of its length, 3-8 m long; starts and targets 0.5 m inside the 10 m arena and
   the random scenarios' spacings (:func:`~cbf_gym.scenarios.scripted._way_fits`), heading, tool tilt
   and target height drawn as theirs (:func:`~cbf_gym.scenarios.scripted._robot_at`).

**The scene's humans.** Robot :math:`i`'s way is the segment :math:`[s_i, g_i]` from its platform start
:math:`s_i` to the point :math:`g_i` under its end-effector target, of length :math:`L_i` and direction
:math:`w_i`. A pedestrian's nearness is

.. math:: \delta_j = \min_{i,\ k:\ j \text{ present at } t_k} \operatorname{dist}(p_j(t_k), [s_i, g_i]),
          \qquad t_k = k\,\Delta t,\ 0 \le t_k \le T,

(episode times, arena frame, :math:`\Delta t` the env's control period). The scene holds the pedestrians
present in the window with :math:`\delta_j \le` :data:`NEAR`, at most ``max_humans`` of them: the smallest
:math:`\delta_j` (a tie: the lower id), in ascending order of id, each a ``ReplayHuman`` (present from its
track's first sample to its last).

**Clear starts.** Every pedestrian of the scene present at :math:`t = 0` lies, whole bodies, at least
``d_min + start_margin`` from every robot: :math:`\operatorname{footprint}(p_j(0), s_i) -`
``HUMAN_REACH["walk"]`` :math:`\ge d_{min} + m` (:func:`~cbf_gym.scenarios.scripted.footprint_distance`, a
lower bound of the ground truth at rest). ``start_margin`` defaults to ``WorldConfig.entry_margin``, the
margin by which the world leaves out a pedestrian who appears that close (it checks at reset too), so the
world never drops one of these at t = 0.

**Encounters.** A robot driving at most :math:`v` = 1 m/s (``wheel_speed_limit * wheel_radius``) can be, at
time :math:`t`, anywhere on the part of its way within :math:`v t` of its start,
:math:`W_i(t) = \{s_i + \lambda w_i : 0 \le \lambda \le \min(v t, L_i)\}`. Pedestrian :math:`j` of the scene
*encounters* robot :math:`i` if at some control time :math:`t_k` (as above) it is present and
:math:`\operatorname{dist}(p_j(t_k), W_i(t_k)) \le` :data:`ENCOUNTER_RADIUS` (2 m). The scenario's
encounters are the pairs (robot, pedestrian) that do (a pedestrian who passes both robots counts twice).
They are counted from the recording alone: the world may still leave out a pedestrian who enters
mid-episode near where a robot has driven (``World.suppressed_entries``).

**Resampling.** A draw whose robots do not fit, whose window holds nobody near, whose starts are not clear
or that has no encounter is drawn again (steps 2-4, in the same recording), at most ``max_tries`` times;
then ValueError naming the recording. :class:`ReplayInfo` (``Scenario.info``) says what was drawn, how many
encounters and how many tries it took.

**Bad input** raises ValueError naming it: no recordings, a recording without pedestrians, a recording
shorter than the episode (the window must lie within the recording: ``duration`` is the episode's
``max_steps * dt``, and a shorter recording is refused rather than replayed with an empty end).

Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from cbf_gym.config import RobotConfig, WorldConfig
from cbf_gym.scenarios.pedestrians import MOVING_SPEED, ReplayHuman
from cbf_gym.scenarios.scripted import (_ROBOT_MARGIN, _START_TARGET_RANGE, ARENA_HALF_SIZE, HUMAN_REACH,
                                        RobotSpec, Scenario, _robot_at, _way_fits, footprint_distance)
from cbf_gym.scenarios.tracks import Recording, read_tracks

__all__ = ["ReplayInfo", "make_replay_scenario", "cached_recording", "ENCOUNTER_RADIUS", "NEAR", "WAY_ANGLE",
           "CROSSING_SPREAD", "CROSSING_FRACTION", "MAX_TRIES", "ROBOT_TOP_SPEED"]

_WORLD = WorldConfig()
_ROBOT = RobotConfig()
#: m, a pedestrian this close to the part of a robot's way the robot could be on is an encounter (SPEC.md section 6).
ENCOUNTER_RADIUS = 2.0
#: m, a pedestrian of the window whose nearness to the robots' ways exceeds this is left out of the scene
#: (the observation caps distances at 5 m).
NEAR = 5.0
#: rad, a way runs at 90 degrees to the flow axis, give or take this.
WAY_ANGLE = math.pi / 6
#: m, a way crosses the flow axis this far either side of the crossing point, at most.
CROSSING_SPREAD = 2.5
#: The share of its length after which a way crosses the flow axis (the robot has driven off and not yet
#: arrived).
CROSSING_FRACTION = (0.25, 0.75)
#: Draws of a window and a placement before a seed gives up.
MAX_TRIES = 200
#: m/s, the platform's top speed: every wheel at its limit (10 rad/s x 0.1 m).
ROBOT_TOP_SPEED = _ROBOT.wheel_speed_limit * _ROBOT.wheel_radius
_TRIES_PER_ROBOT = 100  # placements of one robot's way within one draw


@dataclass(frozen=True)
class ReplayInfo:
    """What a replay scenario was drawn from (``Scenario.info``; module docstring).

    Attributes:
        recording: The recording's name (its file's name).
        seed: The scenario's seed.
        t0: Recording time (s) at the episode's t = 0: the window is ``(t0, t0 + duration)``.
        duration: The window's length (s): the episode's.
        origin: The crossing point (recording frame, m): the arena's origin.
        rotation: The recording frame's rotation into the arena's (rad).
        flow_axis: The flow axis (arena frame, unit, no sign).
        encounters: Pairs (robot, pedestrian of the scene) that encounter (module docstring).
        robot_encounters: Per robot, the pedestrians of the scene that encounter it.
        nearby: Pedestrians of the window within :data:`NEAR` of a way, before the cap ``max_humans``.
        tries: Draws it took (1: the first one).
    """

    recording: str
    seed: int
    t0: float
    duration: float
    origin: tuple[float, float]
    rotation: float
    flow_axis: tuple[float, float]
    encounters: int
    robot_encounters: tuple[int, ...]
    nearby: int
    tries: int

    @property
    def window(self) -> tuple[float, float]:
        """The recording's time window (s) the episode replays."""
        return (self.t0, self.t0 + self.duration)


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _way_distances(points: np.ndarray, start: np.ndarray, direction: np.ndarray, reach: np.ndarray | float
                   ) -> np.ndarray:
    r"""Distances (m) of ``points`` (T, P, 2) to the segments :math:`\{s + \lambda w : 0 \le \lambda \le r_k\}`,
    ``start`` :math:`s` (2,), unit ``direction`` :math:`w` (2,), ``reach`` :math:`r_k` (T,) or a scalar;
    shape (T, P), NaN where a point is NaN (absent)."""
    along = (points - start) @ direction
    lam = np.clip(along, 0.0, np.broadcast_to(np.asarray(reach, dtype=float), points.shape[:1])[:, None])
    return np.linalg.norm(points - start - lam[..., None] * direction, axis=-1)


def _flow_axis(velocity: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    r"""The principal axis (2,) of ``velocity`` (N, 2): the eigenvector of the largest eigenvalue of
    :math:`\sum v v^\top`; drawn uniformly if the mean square speed is below ``MOVING_SPEED**2`` (nobody
    walks)."""
    moment = velocity.T @ velocity
    if np.trace(moment) / max(velocity.shape[0], 1) > MOVING_SPEED**2:
        return np.linalg.eigh(moment)[1][:, -1]
    angle = rng.uniform(-math.pi, math.pi)
    return np.array([math.cos(angle), math.sin(angle)])


def _ways_across(rng: np.random.Generator, axis: np.ndarray, n_robots: int) -> tuple[RobotSpec, ...] | None:
    """``n_robots`` robots whose ways cross the flow ``axis`` (arena frame) near the origin (module docstring,
    step 4), or None if they do not fit in :data:`_TRIES_PER_ROBOT` draws each."""
    bound = ARENA_HALF_SIZE - _ROBOT_MARGIN
    robots: list[RobotSpec] = []
    for _ in range(_TRIES_PER_ROBOT * n_robots):
        if len(robots) == n_robots:
            break
        crossing = rng.uniform(-CROSSING_SPREAD, CROSSING_SPREAD) * axis
        side = math.pi / 2 if rng.integers(2) else -math.pi / 2
        way = _rotation(side + rng.uniform(-WAY_ANGLE, WAY_ANGLE)) @ axis
        length = rng.uniform(*_START_TARGET_RANGE)
        fraction = rng.uniform(*CROSSING_FRACTION)
        start = crossing - fraction * length * way
        target = crossing + (1.0 - fraction) * length * way
        if np.abs(start).max() <= bound and np.abs(target).max() <= bound and _way_fits(start, target, robots):
            robots.append(_robot_at(rng, start, target))
    return tuple(robots) if len(robots) == n_robots else None


def _ways(robots: Sequence[RobotSpec]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Each robot's way: (platform start (2,), unit direction (2,), length) towards the point under its target."""
    out = []
    for robot in robots:
        start, end = np.asarray(robot.start[:2]), np.asarray(robot.target[3:5])
        length = float(np.linalg.norm(end - start))
        out.append((start, (end - start) / length, length))
    return out


def _check_inputs(seed, recordings, n_robots, max_humans, d_min, duration, start_margin, dt, max_tries
                  ) -> tuple[Recording, ...]:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r}: must be a non-negative integer")
    for name, value in (("n_robots", n_robots), ("max_humans", max_humans), ("max_tries", max_tries)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name}={value!r}: must be a positive integer")
    for name, value, positive in (("d_min", d_min, False), ("start_margin", start_margin, False),
                                  ("duration", duration, True), ("dt", dt, True)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or value < 0 or (positive and value == 0):
            raise ValueError(f"{name}={value!r}: must be a finite number {'> 0' if positive else '>= 0'}")
    if isinstance(recordings, Recording):
        recordings = (recordings,)
    recordings = tuple(recordings)
    if not recordings:
        raise ValueError("recordings=(): scenario 'replay' needs at least one recording (track file)")
    for k, recording in enumerate(recordings):
        if not isinstance(recording, Recording):
            raise ValueError(f"recordings[{k}]={recording!r}: must be a Recording (read_tracks)")
        if not recording.pedestrians:
            raise ValueError(f"recording {recording.name!r}: has no pedestrians")
    short = [f"{r.name!r} ({r.duration:.1f} s)" for r in recordings if r.duration < duration - 1e-9]
    if short:
        raise ValueError(f"recording{'s' if len(short) > 1 else ''} {', '.join(short)} shorter than the episode's "
                         f"{duration:.1f} s: a replayed window must lie within its recording (shorten the "
                         "episode, world.max_steps)")
    return recordings


def make_replay_scenario(seed: int, recordings: Sequence[Recording], n_robots: int = 2, max_humans: int = 8,
                         d_min: float = _WORLD.d_min, duration: float = 30.0,
                         start_margin: float = _WORLD.entry_margin, dt: float = _WORLD.dt,
                         max_tries: int = MAX_TRIES) -> Scenario:
    """The replay scenario of ``seed`` among ``recordings`` (module docstring), carrying a :class:`ReplayInfo`.

    Args:
        seed: Non-negative integer; the same seed and recordings give the same scenario.
        recordings: One or more recordings (:func:`~cbf_gym.scenarios.tracks.read_tracks`).
        n_robots: Robots, each with its way across the flow.
        max_humans: The most pedestrians the scene holds (``WorldConfig.max_scene_humans``).
        d_min: D_min (m), ``WorldConfig.d_min``.
        duration: The episode's length (s), ``WorldConfig.max_steps * dt``: the window's.
        start_margin: Margin (m) beyond D_min between the robots and the pedestrians present at t = 0
            (default ``WorldConfig.entry_margin``).
        dt: The env's control period (s): the times at which nearness and encounters are measured.
        max_tries: Draws of a window and a placement before giving up.

    Raises:
        ValueError: Bad arguments (named), or no draw with clear starts and an encounter in ``max_tries``
            (naming the recording).
    """
    recordings = _check_inputs(seed, recordings, n_robots, max_humans, d_min, duration, start_margin, dt,
                               max_tries)
    rng = np.random.default_rng(int(seed))
    recording = recordings[int(rng.integers(len(recordings)))]
    step = recording.step
    last_start = int(math.floor((recording.duration - duration) / step + 1e-9))
    clearance = float(d_min) + float(start_margin) + HUMAN_REACH["walk"]
    for tries in range(1, int(max_tries) + 1):
        # 2. the window
        t0 = step * int(rng.integers(last_start + 1))
        window = recording.window(t0, t0 + duration, dt)
        present = window.present  # (T, P) at the control times t_k = k dt
        if not present.any():
            continue
        # 3. the crossing point (where someone walks; anyone if nobody does) and the rotation
        walking = present & (np.hypot(window.velocity[..., 0], window.velocity[..., 1]) > MOVING_SPEED)
        rows, cols = np.nonzero(walking if walking.any() else present)
        pick = int(rng.integers(rows.size))
        origin = window.position[rows[pick], cols[pick]].copy()
        rotation = float(rng.uniform(-math.pi, math.pi))
        turn = _rotation(rotation)
        # 4. the ways across the flow
        axis = turn @ _flow_axis(window.velocity[present], rng)
        robots = _ways_across(rng, axis, int(n_robots))
        if robots is None:
            continue
        # the scene: the nearest to the whole ways over the window
        position = (window.position - origin) @ turn.T  # (T, P, 2), arena frame, NaN if absent
        ways = _ways(robots)
        near = np.min([np.where(present, _way_distances(position, s, w, length), np.inf).min(axis=0)
                       for s, w, length in ways], axis=0)
        nearby = int(np.count_nonzero(near <= NEAR))
        chosen = np.sort(np.lexsort((window.ids, near))[: min(int(max_humans), nearby)])
        if not chosen.size:
            continue
        # clear starts at t = 0
        if any(footprint_distance(position[0, j], r.start) < clearance
               for j in chosen if present[0, j] for r in robots):
            continue
        # encounters: within ENCOUNTER_RADIUS of the part of a way within v t_k of its start
        reach = ROBOT_TOP_SPEED * dt * np.arange(window.times.size)
        robot_encounters = tuple(
            int(np.any(present[:, chosen] & (_way_distances(position[:, chosen], s, w, np.minimum(reach, length))
                                             <= ENCOUNTER_RADIUS), axis=0).sum()) for s, w, length in ways)
        if not sum(robot_encounters):
            continue
        info = ReplayInfo(recording=recording.name, seed=int(seed), t0=float(t0), duration=float(duration),
                          origin=(float(origin[0]), float(origin[1])), rotation=rotation,
                          flow_axis=(float(axis[0]), float(axis[1])), encounters=sum(robot_encounters),
                          robot_encounters=robot_encounters, nearby=nearby, tries=tries)
        humans = tuple(ReplayHuman(recording.pedestrian(int(window.ids[j])), t0=float(t0), origin=info.origin,
                                   rotation=rotation) for j in chosen)
        return Scenario(f"replay-{Path(recording.name).stem}-t{t0:.1f}-seed{int(seed)}", robots, humans,
                        info=info)
    raise ValueError(f"scenario 'replay', seed {int(seed)}: no window of recording {recording.name!r} (of "
                     f"{', '.join(repr(r.name) for r in recordings)}) gave {int(n_robots)} robots clear starts "
                     f"(d_min + {start_margin} m) and an encounter within {ENCOUNTER_RADIUS} m in {int(max_tries)} "
                     "tries")


_CACHE: dict[Path, tuple[int, int, Recording]] = {}  # resolved path -> (mtime_ns, size, recording)


def cached_recording(path: str | Path) -> Recording:
    """The recording of the track file ``path``, read once per process while the file is unchanged (keyed on
    the resolved path, its modification time and size): every reset builds a scenario.

    Raises:
        ValueError: The file is missing or not a file (naming it), or malformed
            (:func:`~cbf_gym.scenarios.tracks.read_tracks`' ``"<file>:<line>: <what>"``).
    """
    resolved = Path(path).expanduser().resolve()
    try:
        stat = resolved.stat()
    except OSError as error:
        raise ValueError(f"track file {str(path)!r}: cannot be read ({error.strerror})") from None
    if not resolved.is_file():
        raise ValueError(f"track file {str(path)!r}: not a file")
    cached = _CACHE.get(resolved)
    if cached is None or cached[:2] != (stat.st_mtime_ns, stat.st_size):
        cached = _CACHE[resolved] = (stat.st_mtime_ns, stat.st_size, read_tracks(resolved))
    return cached[2]
