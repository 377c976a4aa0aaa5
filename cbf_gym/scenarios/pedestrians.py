r"""Recorded pedestrians placed in an episode: a track in the arena, and its walk as a function of time.

A :class:`ReplayHuman` is one pedestrian of a recording (:class:`~cbf_gym.scenarios.tracks.PedestrianTrack`)
placed in the episode: recording time :math:`t_0` is the episode's :math:`t = 0`, and the recording's frame
is mapped into the arena by a rotation :math:`R(\phi)` about the recording point ``origin`` followed by the
translation to the arena's origin:

.. math:: x_{arena}(t) = R(\phi)\,(x_{rec}(t + t_0) - o).

Its :meth:`~ReplayHuman.path` (a :class:`ReplayPath`) is what a mocap human follows, like the scripted
humans' :class:`~cbf_gym.scenarios.scripted.HumanPath`: the position (the track's PCHIP, exact), the heading
(the velocity's direction; held while the pedestrian stands, so one who stops keeps facing where it went),
the distance walked (the arc length of the path, which advances the walking clip's phase, so feet do not
skate) and the speed (a pedestrian slower than a stride stands: the mocap human's stride shrinks with it).
The pedestrian is present from its track's first sample to its last (:attr:`ReplayPath.start`,
:attr:`ReplayPath.end`, episode times); outside, the path goes straight on at the end's velocity (so the
world can observe an entering pedestrian twice, for its first velocity estimate), but the world shows it only
while present.

Plain, frozen data, no PyBullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cbf_gym.scenarios.tracks import TIME_TOLERANCE, PedestrianTrack

__all__ = ["ReplayHuman", "ReplayPath", "MOVING_SPEED", "PATH_RESOLUTION"]

#: Below this speed (m/s) a pedestrian's heading is not measured: it keeps the last one it walked with.
MOVING_SPEED = 0.05
#: Time step (s) of the tables of heading and distance walked along a track (the position is exact).
PATH_RESOLUTION = 0.02


@dataclass(frozen=True)
class ReplayHuman:
    """One recorded pedestrian placed in an episode (module docstring).

    Attributes:
        track: The pedestrian's recorded track (recording frame and time).
        t0: Recording time (s) at the episode's t = 0.
        origin: Recording point (x, y) (m) that becomes the arena's origin.
        rotation: Angle :math:`\\phi` (rad) the recording's frame is turned by into the arena's.
        clip: The mocap clip played (``walk``).
    """

    track: PedestrianTrack
    t0: float = 0.0
    origin: tuple[float, float] = (0.0, 0.0)
    rotation: float = 0.0
    clip: str = "walk"
    _path: "ReplayPath | None" = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.track, PedestrianTrack):
            raise ValueError(f"ReplayHuman.track={self.track!r}: must be a PedestrianTrack")
        for name in ("t0", "rotation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"ReplayHuman.{name}={value!r}: must be a finite number")
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"ReplayHuman.origin={self.origin!r}: needs a finite (x, y)")
        object.__setattr__(self, "origin", origin)
        if self.clip != "walk":
            raise ValueError(f"ReplayHuman.clip={self.clip!r}: recorded pedestrians play the walking clip")

    @property
    def id(self) -> int:
        """The pedestrian's stable identity: its id in the recording."""
        return int(self.track.id)

    def path(self) -> "ReplayPath":
        """Its walk in the arena (built once)."""
        if self._path is None:
            object.__setattr__(self, "_path", ReplayPath(self))
        return self._path


class ReplayPath:
    """A :class:`ReplayHuman`'s walk in episode time: :meth:`state` as the scripted humans'
    :meth:`~cbf_gym.scenarios.scripted.HumanPath.state`, and :meth:`speed`, :attr:`start`, :attr:`end`."""

    def __init__(self, human: ReplayHuman) -> None:
        track = human.track
        self.human = human
        self.t0 = float(human.t0)
        c, s = math.cos(human.rotation), math.sin(human.rotation)
        self._rot = np.array([[c, -s], [s, c]])
        self._origin = np.asarray(human.origin, dtype=float)
        #: Episode times (s) of the pedestrian's first and last sample: present in between, both included.
        self.start = float(track.start) - self.t0
        self.end = float(track.end) - self.t0
        n = max(2, int(math.ceil((self.end - self.start) / PATH_RESOLUTION)) + 1)
        times = np.linspace(self.start, self.end, n)
        velocity = self._velocity_at(times)
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        heading = np.arctan2(velocity[:, 1], velocity[:, 0])
        moving = speed > MOVING_SPEED
        if moving.any():  # a standing pedestrian keeps the heading it last walked with (the first one before)
            index = np.where(moving, np.arange(n), 0)
            np.maximum.accumulate(index, out=index)
            first = int(np.argmax(moving))
            index[:first] = first
            heading = np.unwrap(heading[index])
        else:
            heading = np.zeros(n)
        steps = np.hypot(*np.diff(self._position_at(times), axis=0).T)
        self._times, self._heading = times, heading
        self._distance = np.concatenate([[0.0], np.cumsum(steps)])
        self._end_velocity = (velocity[0], velocity[-1])

    def _position_at(self, t: np.ndarray) -> np.ndarray:
        local = self.human.track.position(np.asarray(t, dtype=float) + self.t0) - self._origin
        return local @ self._rot.T

    def _velocity_at(self, t: np.ndarray) -> np.ndarray:
        return self.human.track.velocity(np.asarray(t, dtype=float) + self.t0) @ self._rot.T

    def present(self, t: float) -> bool:
        """Whether the pedestrian is in the scene at episode time ``t`` (s)."""
        return self.start - TIME_TOLERANCE <= t <= self.end + TIME_TOLERANCE

    def state(self, t: float, turn_distance: float = 0.0) -> tuple[np.ndarray, float, float]:
        """(position (2,) m, heading rad, distance walked m) at episode time ``t`` (s); ``turn_distance`` is
        unused (a recorded path turns smoothly by itself). Before :attr:`start` and after :attr:`end` the
        pedestrian goes straight on at its first (last) velocity."""
        t = float(t)
        if t < self.start or t > self.end:
            edge = self.start if t < self.start else self.end
            v = self._end_velocity[0 if t < self.start else 1]
            position = self._position_at(np.array([edge]))[0] + (t - edge) * v
            heading = float(self._heading[0 if t < self.start else -1])
            distance = float(self._distance[0 if t < self.start else -1]) + (t - edge) * float(np.hypot(*v))
            return position, heading, distance
        position = self._position_at(np.array([t]))[0]
        heading = float(np.interp(t, self._times, self._heading))
        distance = float(np.interp(t, self._times, self._distance))
        return position, heading, distance

    def speed(self, t: float) -> float:
        """The pedestrian's speed (m/s) at episode time ``t`` (its end's speed outside its span)."""
        t = min(max(float(t), self.start), self.end)
        return float(np.hypot(*self._velocity_at(np.array([t]))[0]))
