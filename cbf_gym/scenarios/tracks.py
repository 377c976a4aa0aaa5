r"""Recorded pedestrian tracks: the four-column format, and each pedestrian as a smooth path in time.

The trajectory-forecasting literature (ETH/UCY, TrajNet) stores a recording
as one row per observation, whitespace separated,

    frame   pedestrian_id   x   y

frames on a grid of ``frame_step`` (10 for ETH/UCY), one step lasting
``frame_duration`` seconds (0.4 s, 2.5 Hz); x, y in metres on the scene's
ground plane. :func:`read_tracks` reads such a file into a
:class:`Recording`: plain, frozen data (no PyBullet), one
:class:`PedestrianTrack` per id. Time 0 is the file's first frame:
:math:`t = (f - f_0)\,\Delta t_f / s_f` for frame :math:`f`, first frame
:math:`f_0`, step :math:`s_f` and step duration :math:`\Delta t_f`.

**What a file must satisfy** (else ValueError ``"<file>:<line>: <what>"``):
four columns; finite numbers; integral frame and id; no (frame, id) twice;
every frame on the grid of the first row's frame (:math:`f \equiv f_{first}
\bmod s_f`); and a pedestrian present in consecutive steps from its first
row to its last (a gap is an error, reported at the first row after it: a
missing detection would otherwise be bridged by an invented path over
seconds, and a reused id would join two people). Blank lines and lines
starting with ``#`` are skipped; rows may come in any order.

**The path between the samples** is the piecewise-cubic Hermite
interpolant with Fritsch-Carlson (PCHIP) tangents, per coordinate
(:func:`pchip_tangents`, the tangents of ``scipy.interpolate.PchipInterpolator``).
On the segment :math:`[t_i, t_{i+1}]`, :math:`h = t_{i+1} - t_i`, :math:`s = (t - t_i)/h`:

.. math::

    p(t) = p_i + (3s^2 - 2s^3)\,(p_{i+1} - p_i) + h\,[(s^3 - 2s^2 + s)\,m_i + (s^3 - s^2)\,m_{i+1}],

with :math:`m_i` the weighted harmonic mean of the neighbouring slopes
:math:`\delta_{i-1}, \delta_i` where they have the same sign and 0 where
they differ or one is 0. Why this one: it passes through every recorded
position, its velocity is continuous (C1: the heading of a replayed walker
does not jump), it is local (a sample moves only its two neighbouring
segments, so a window's path never depends on samples far outside it), and
each coordinate is monotone between two samples, so the path never leaves
the box the two samples span: a pedestrian who stands (two equal samples)
stands, exactly, and one who stops does not overshoot and come back (a
Catmull-Rom spline overshoots there by up to :math:`4/27\,h\,|m|`, about
3 cm at 1 m/s; a natural cubic spline is global and rings). The price: the
construction works per coordinate, so it depends (slightly) on the scene's
axes, and a velocity component is 0 at a sample where that coordinate
turns back.

A pedestrian is present from its first sample to its last, both included
(:attr:`PedestrianTrack.start`, :attr:`PedestrianTrack.end`); outside that
span its position and velocity are NaN. :meth:`Recording.present` answers
"who is there in :math:`[t_0, t_1]`" from two sorted arrays, and
:meth:`Recording.window` samples them on a time grid, ordered by id (the
file's id is each pedestrian's stable identity).

Units: metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["FRAME_STEP", "FRAME_DURATION", "PedestrianTrack", "Recording", "TrackWindow", "read_tracks",
           "pchip_tangents"]

#: Frames between two recorded samples in the ETH/UCY files.
FRAME_STEP = 10
#: Duration of one step of ``FRAME_STEP`` frames (s): ETH/UCY are annotated at 2.5 Hz.
FRAME_DURATION = 0.4
#: Times within this (s) of a track's ends count as inside it (sums of steps are not exact in floating point).
TIME_TOLERANCE = 1e-9


def pchip_tangents(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    r"""Fritsch-Carlson tangents :math:`m_i` (N, D) of samples ``positions`` (N, D) at increasing ``times`` (N,).

    Interior (slopes :math:`\delta_k = (p_{k+1} - p_k)/h_k`, :math:`h_k = t_{k+1} - t_k`):
    :math:`m_i = (w_1 + w_2) / (w_1/\delta_{i-1} + w_2/\delta_i)` with :math:`w_1 = 2h_i + h_{i-1}`,
    :math:`w_2 = h_i + 2h_{i-1}` where :math:`\delta_{i-1}\delta_i > 0`, else 0. Ends: the three-point
    estimate :math:`((2h_0 + h_1)\delta_0 - h_0\delta_1)/(h_0 + h_1)`, 0 if its sign differs from
    :math:`\delta_0`'s, limited to :math:`3\delta_0` where :math:`\delta_0, \delta_1` differ in sign. Two
    samples: the chord's slope; one: 0. (Fritsch & Butland 1984; ``scipy.interpolate.PchipInterpolator``.)
    """
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    m = np.zeros_like(p)
    if len(t) < 2:
        return m
    h = np.diff(t)[:, None]
    delta = np.diff(p, axis=0) / h
    if len(t) == 2:
        m[:] = delta[0]
        return m
    w1, w2 = 2 * h[1:] + h[:-1], h[1:] + 2 * h[:-1]
    d0, d1 = delta[:-1], delta[1:]
    same = d0 * d1 > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        m[1:-1] = np.where(same, (w1 + w2) / (w1 / np.where(same, d0, 1) + w2 / np.where(same, d1, 1)), 0.0)

    def end(h0: float, h1: float, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
        d = ((2 * h0 + h1) * s0 - h0 * s1) / (h0 + h1)
        d = np.where(np.sign(d) != np.sign(s0), 0.0, d)
        return np.where((np.sign(s0) != np.sign(s1)) & (np.abs(d) > 3 * np.abs(s0)), 3 * s0, d)

    m[0] = end(h[0, 0], h[1, 0], delta[0], delta[1])
    m[-1] = end(h[-1, 0], h[-2, 0], delta[-1], delta[-2])
    return m


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class PedestrianTrack:
    r"""One pedestrian's recorded samples and the smooth path through them (module docstring: PCHIP).

    Attributes:
        id: The file's pedestrian id: the pedestrian's stable identity.
        times: Sample times (s), shape (N,), strictly increasing (N >= 1).
        positions: Recorded positions (x, y) (m), shape (N, 2).
        frames: The samples' frame numbers, shape (N,) (None: none recorded; a track built from samples).
        tangents: The interpolant's velocity at the samples (m/s), shape (N, 2) (computed).
    """

    id: int
    times: np.ndarray
    positions: np.ndarray
    frames: np.ndarray | None = None
    tangents: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        times = np.array(self.times, dtype=float).reshape(-1)
        positions = np.array(self.positions, dtype=float)
        if times.size == 0 or positions.shape != (times.size, 2):
            raise ValueError(f"PedestrianTrack {self.id}: needs N >= 1 times and (N, 2) positions, got "
                             f"{times.shape} and {positions.shape}")
        if not (np.isfinite(times).all() and np.isfinite(positions).all()):
            raise ValueError(f"PedestrianTrack {self.id}: times and positions must be finite")
        if np.any(np.diff(times) <= 0):
            raise ValueError(f"PedestrianTrack {self.id}: times must increase strictly")
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "times", _frozen(times))
        object.__setattr__(self, "positions", _frozen(positions))
        if self.frames is not None:
            frames = np.array(self.frames, dtype=np.int64).reshape(-1)
            if frames.shape != times.shape:
                raise ValueError(f"PedestrianTrack {self.id}: frames {frames.shape} do not match times {times.shape}")
            object.__setattr__(self, "frames", _frozen(frames))
        object.__setattr__(self, "tangents", _frozen(pchip_tangents(times, positions)))

    @property
    def start(self) -> float:
        """Time of the first sample (s): the pedestrian appears."""
        return float(self.times[0])

    @property
    def end(self) -> float:
        """Time of the last sample (s): the pedestrian leaves after it."""
        return float(self.times[-1])

    @property
    def size(self) -> int:
        """Number of recorded samples N."""
        return int(self.times.size)

    def present(self, t: float | np.ndarray) -> np.ndarray:
        """Whether the pedestrian is there at times ``t`` (any shape): :attr:`start` <= t <= :attr:`end`."""
        t = np.asarray(t, dtype=float)
        return (t >= self.start - TIME_TOLERANCE) & (t <= self.end + TIME_TOLERANCE)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Position (m) at times ``t`` (any shape S), shape S + (2,); NaN where the pedestrian is absent."""
        return self._hermite(t, derivative=False)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        """Velocity (m/s) at times ``t`` (any shape S), shape S + (2,); NaN where the pedestrian is absent."""
        return self._hermite(t, derivative=True)

    def _hermite(self, t: float | np.ndarray, derivative: bool) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        inside = self.present(t)
        if self.size == 1:
            value = np.zeros(t.shape + (2,)) if derivative else np.broadcast_to(self.positions[0], t.shape + (2,))
            return np.where(inside[..., None], value, np.nan)
        tc = np.clip(t, self.start, self.end)
        i = np.clip(np.searchsorted(self.times, tc, side="right") - 1, 0, self.size - 2)
        h = (self.times[i + 1] - self.times[i])[..., None]
        s = ((tc - self.times[i]) / h[..., 0])[..., None]
        p0, p1 = self.positions[i], self.positions[i + 1]
        m0, m1 = self.tangents[i], self.tangents[i + 1]
        if derivative:
            value = (6 * s - 6 * s**2) * (p1 - p0) / h + (3 * s**2 - 4 * s + 1) * m0 + (3 * s**2 - 2 * s) * m1
        else:  # written about p0, so that equal samples with zero tangents give p0 exactly
            value = p0 + (3 * s**2 - 2 * s**3) * (p1 - p0) + h * ((s**3 - 2 * s**2 + s) * m0 + (s**3 - s**2) * m1)
        return np.where(inside[..., None], value, np.nan)


@dataclass(frozen=True, eq=False)
class TrackWindow:
    """The pedestrians of a recording sampled on a time grid (:meth:`Recording.window`).

    Attributes:
        ids: The pedestrians' ids, shape (P,), ascending: everyone present at some time of the grid.
        times: The grid (s), shape (T,).
        position: Positions (m), shape (T, P, 2); NaN where a pedestrian is absent.
        velocity: Velocities (m/s), shape (T, P, 2); NaN where absent.
        present: Who is there at each time, shape (T, P).
    """

    ids: np.ndarray
    times: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    present: np.ndarray


@dataclass(frozen=True, eq=False)
class Recording:
    """The pedestrians of one track file (:func:`read_tracks`).

    Attributes:
        name: The file's name (results and messages are keyed by it).
        pedestrians: One track per id, ascending by id.
        frame_step: Frames between two samples.
        frame_duration: Duration of one step (s).
        first_frame: The file's first frame: time 0.
        starts, ends: Every pedestrian's :attr:`~PedestrianTrack.start` and :attr:`~PedestrianTrack.end` (s),
            shape (P,), in the order of :attr:`pedestrians` (computed).
    """

    name: str
    pedestrians: tuple[PedestrianTrack, ...]
    frame_step: int = FRAME_STEP
    frame_duration: float = FRAME_DURATION
    first_frame: int = 0
    starts: np.ndarray = field(init=False, repr=False)
    ends: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pedestrians = tuple(sorted(self.pedestrians, key=lambda p: p.id))
        ids = [p.id for p in pedestrians]
        if len(set(ids)) != len(ids):
            raise ValueError(f"Recording {self.name!r}: pedestrian ids must be unique")
        object.__setattr__(self, "pedestrians", pedestrians)
        object.__setattr__(self, "starts", _frozen(np.array([p.start for p in pedestrians], dtype=float)))
        object.__setattr__(self, "ends", _frozen(np.array([p.end for p in pedestrians], dtype=float)))
        object.__setattr__(self, "_index", {i: k for k, i in enumerate(ids)})  # id -> position in pedestrians

    @property
    def ids(self) -> np.ndarray:
        """The pedestrians' ids, ascending, shape (P,)."""
        return np.array([p.id for p in self.pedestrians], dtype=np.int64)

    @property
    def step(self) -> float:
        """Time between two samples (s): ``frame_duration``."""
        return float(self.frame_duration)

    @property
    def duration(self) -> float:
        """Time of the file's last sample (s); the first is at 0."""
        return float(self.ends.max()) if self.ends.size else 0.0

    def time(self, frame: int | np.ndarray) -> float | np.ndarray:
        """The time (s) of frame number ``frame``."""
        t = (np.asarray(frame, dtype=float) - self.first_frame) / self.frame_step * self.frame_duration
        return float(t) if np.ndim(t) == 0 else t

    def pedestrian(self, pedestrian_id: int) -> PedestrianTrack:
        """The track of the pedestrian with the file's id ``pedestrian_id`` (KeyError if none)."""
        try:
            return self.pedestrians[self._index[int(pedestrian_id)]]
        except KeyError:
            raise KeyError(f"{self.name}: no pedestrian with id {pedestrian_id}") from None

    def present(self, t0: float, t1: float | None = None) -> tuple[PedestrianTrack, ...]:
        """The pedestrians present at some time of ``[t0, t1]`` (``t1`` None: at ``t0``), ascending by id."""
        t1 = t0 if t1 is None else t1
        keep = (self.starts <= t1 + TIME_TOLERANCE) & (self.ends >= t0 - TIME_TOLERANCE)
        return tuple(p for p, k in zip(self.pedestrians, keep) if k)

    def window(self, t0: float, t1: float, dt: float) -> TrackWindow:
        """Everyone present in ``[t0, t1]``, sampled at ``t0, t0 + dt, ...`` up to ``t1`` (within tolerance)."""
        if not (math.isfinite(dt) and dt > 0 and t1 >= t0):
            raise ValueError(f"window({t0}, {t1}, {dt}): needs t1 >= t0 and dt > 0")
        times = t0 + dt * np.arange(int(math.floor((t1 - t0) / dt + 1e-9)) + 1)
        tracks = self.present(t0, float(times[-1]))
        position = np.full((times.size, len(tracks), 2), np.nan)
        velocity = np.full((times.size, len(tracks), 2), np.nan)
        for k, track in enumerate(tracks):
            position[:, k] = track.position(times)
            velocity[:, k] = track.velocity(times)
        return TrackWindow(np.array([p.id for p in tracks], dtype=np.int64), times, position, velocity,
                           ~np.isnan(position[..., 0]))


_COLUMNS = ("frame", "id", "x", "y")


def read_tracks(path: str | Path, frame_step: int = FRAME_STEP, frame_duration: float = FRAME_DURATION
                ) -> Recording:
    """The :class:`Recording` of the four-column file ``path`` (``frame id x y``; module docstring).

    Args:
        path: The track file.
        frame_step: Frames between two samples (10 for ETH/UCY), a positive integer.
        frame_duration: Duration of one step (s), 0.4 for ETH/UCY.

    Raises:
        ValueError: ``"<path>:<line>: <what>"`` for the first malformed line (module docstring's rules);
            ``"<path>: ..."`` for a file without rows or bad parameters.
    """
    path = Path(path)
    if isinstance(frame_step, bool) or not isinstance(frame_step, (int, np.integer)) or frame_step < 1:
        raise ValueError(f"{path}: frame_step={frame_step!r} must be a positive integer")
    if not (isinstance(frame_duration, (int, float)) and math.isfinite(frame_duration) and frame_duration > 0):
        raise ValueError(f"{path}: frame_duration={frame_duration!r} must be a positive number (s)")
    rows: dict[int, list[tuple[int, int, float, float]]] = {}  # id -> (frame, line, x, y)
    seen: dict[tuple[int, int], int] = {}  # (frame, id) -> line
    grid: int | None = None
    with open(path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue

            def fail(what: str) -> ValueError:
                return ValueError(f"{path}:{number}: {what}: {text!r}")

            fields = text.split()
            if len(fields) != 4:
                raise fail(f"expected 4 columns (frame id x y), got {len(fields)}")
            values = []
            for name, item in zip(_COLUMNS, fields):
                try:
                    value = float(item)
                except ValueError:
                    raise fail(f"{name} {item!r} is not a number") from None
                if not math.isfinite(value):
                    raise fail(f"{name} {item!r} is not a finite number")
                values.append(value)
            frame_f, id_f, x, y = values
            if frame_f != int(frame_f) or id_f != int(id_f):
                raise fail(f"{'frame' if frame_f != int(frame_f) else 'id'} must be an integer")
            frame, pid = int(frame_f), int(id_f)
            if grid is None:
                grid = frame
            if (frame - grid) % frame_step:
                raise fail(f"frame {frame} is off the step grid (frame {grid} + multiples of {frame_step})")
            if (frame, pid) in seen:
                raise fail(f"duplicate (frame, id) = ({frame}, {pid}), first on line {seen[frame, pid]}")
            seen[frame, pid] = number
            rows.setdefault(pid, []).append((frame, number, x, y))
    if not rows:
        raise ValueError(f"{path}: no rows (expected lines 'frame id x y')")
    first = min(r[0] for samples in rows.values() for r in samples)
    tracks = []
    for pid, samples in rows.items():
        samples.sort()
        frames = np.array([s[0] for s in samples], dtype=np.int64)
        gaps = np.flatnonzero(np.diff(frames) != frame_step)
        if gaps.size:
            k = int(gaps[0]) + 1
            raise ValueError(f"{path}:{samples[k][1]}: pedestrian {pid} has a gap: frame {frames[k - 1]} then "
                             f"{frames[k]} (step {frame_step}); a pedestrian must be present in consecutive steps")
        times = (frames - first) / frame_step * frame_duration
        tracks.append(PedestrianTrack(pid, times, np.array([(s[2], s[3]) for s in samples]), frames))
    return Recording(path.name, tuple(tracks), int(frame_step), float(frame_duration), int(first))
