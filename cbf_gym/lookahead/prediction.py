r"""Humans predicted forward over a horizon, from a filtered estimate of each body (issue 14).

The one-step shield extrapolates every skeleton keypoint by its own finite
difference over the last control period; for a swinging limb that is
typically 4 cm and up to 28 cm off after one step, and useless two seconds
ahead. A look-ahead needs a model that is right on average for seconds,
and honest about what it does not know. :class:`HumanPredictor` models a
human as a **vertical cylinder** on its pelvis (the body axis):

- the axis moves at the pelvis' horizontal velocity, smoothed by a first-order
  filter of time constant :math:`\tau` (``PredictiveConfig.velocity_tau``):
  :math:`\hat v \leftarrow \hat v + \frac{\Delta t}{\tau + \Delta t}(v_{pelvis} - \hat v)`
  (the pelvis follows the walked path; the limbs swing about it);
- the radius is the largest horizontal distance of any keypoint from the
  axis now (across the direction of motion for a moving human: the width a
  sidestep must clear), plus ``limb_swing`` (how much further a limb reaches within a
  stride than where it is now), growing with the look-ahead time :math:`t` at
  ``envelope_growth`` (turns, speed changes):
  :math:`r(t) = r_0 + r_{swing} + g\,t`;
- at look-ahead :math:`t` the axis is at :math:`c(t) = c_0 + \hat v\,t`, or, with a turn rate
  (``max_turn_rate`` > 0), on the arc of a velocity turning at the filtered
  rate :math:`\hat\omega` of the pelvis velocity's heading (orbits, curved paths):
  :math:`c(t) = c_0 + \hat\omega^{-1} [[\sin \hat\omega t, \cos \hat\omega t - 1], [1 - \cos \hat\omega t, \sin \hat\omega t]]\, \hat v`.

A human whose keypoints are stale (a lost track, :mod:`cbf_gym.shield.tracking`)
keeps its last filtered velocity; its cylinder is extrapolated from where it
was last seen over its age :math:`a` as well, and widened by
``lost_track_speed`` x :math:`a` (it may have gone anywhere at that speed).
Past ``lost_track_timeout`` the caller ends in a protective stop
(:attr:`HumanPrediction.timed_out`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from cbf_gym.kernels.prediction import predictor_step
from cbf_gym.kernels.prediction import replay as _replay
from cbf_gym.kernels.search import predict_axes

__all__ = ["HumanPrediction", "HumanPredictor", "PELVIS"]

#: Index of the pelvis among the human keypoints (``envs.humans.KEYPOINT_NAMES``).
PELVIS = 0


@dataclass(frozen=True)
class HumanPrediction:
    r"""The humans of one step as cylinders, ``H`` of them.

    Attributes:
        centre: Axis position (x, y) now (m), shape (H, 2) (extrapolated over the age of a stale track).
        velocity: Filtered axis velocity (m/s), shape (H, 2).
        radius: Cylinder radius now (m), shape (H,): keypoint spread + limb swing (+ lost-track margin).
        top: Height of the cylinder (m), shape (H,) (the highest keypoint).
        age: Age of each human's oldest keypoint (s), shape (H,); 0 when fully observed.
        growth: Radius growth with look-ahead time (m/s).
        timeout: Lost-track timeout (s).
        turn_rate: Filtered turn rate :math:`\\hat\\omega` of each velocity (rad/s), shape (H,), or None.
        future: The axes (T, H, 2) and radii (T, H) at the search's steps 1..T given outright, or None (the
            model above). A study's ground truth (``experiments/oracle_prediction.py``) or another
            predictor; only :func:`cbf_gym.lookahead.search.search_reference` reads it.
    """

    centre: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    top: np.ndarray
    age: np.ndarray
    growth: float
    timeout: float
    turn_rate: np.ndarray | None = None  # (H,) rad/s, filtered turn rate of the velocity (None: straight lines)
    future: tuple[np.ndarray, np.ndarray] | None = None  # (axes (T, H, 2), radii (T, H)) given outright

    @property
    def size(self) -> int:
        return int(self.centre.shape[0])

    @property
    def turn(self) -> np.ndarray:
        """:attr:`turn_rate`, zeros when the prediction follows straight lines (H,)."""
        return self.turn_rate if self.turn_rate is not None else np.zeros(self.size)

    @property
    def timed_out(self) -> bool:
        """Whether some human has been lost for longer than the timeout (the caller stops)."""
        return bool(self.size and self.age.max() > self.timeout)

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""Axes :math:`c(t)` (T, H, 2) and radii :math:`r(t)` (T, H) at look-ahead times ``times`` (T,) (s)."""
        return predict_axes(self.centre, self.velocity, self.turn, self.radius, float(self.growth),
                            np.asarray(times, dtype=float).reshape(-1))

    @staticmethod
    def empty(growth: float = 0.0, timeout: float = np.inf) -> "HumanPrediction":
        return HumanPrediction(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0),
                               growth, timeout)


class HumanPredictor:
    r"""Filtered body velocities of the humans of one stream (one env); :meth:`reset` every episode.

    Args:
        dt: Control period (s), from the world.
        velocity_tau: Time constant :math:`\tau` of the velocity filter (s), >= 0 (0: no smoothing).
        limb_swing: Extra radius for the limbs' swing (m), >= 0.
        envelope_growth: Radius growth per second of look-ahead (m/s), >= 0.
        lost_track_speed: Margin growth of a lost track per second of age (m/s), >= 0.
        lost_track_timeout: Age (s) beyond which :attr:`HumanPrediction.timed_out` is set, > 0.
        max_turn_rate: Largest turn rate (rad/s) of the velocity the prediction follows (0: straight lines).
        moving_speed: Above this filtered speed (m/s) the radius is the keypoints' spread across the
            direction of motion (the stride's reach ahead is left to the one-step skeleton rows); below, in
            every direction.
        route_steps: With a positive count, the route memory: every prediction carries its ``future``, the
            axes at the next ``route_steps`` control periods, each human's replayed from its own recorded
            past where it walked here before (:meth:`route_future`), the model's elsewhere. 0: off.

    :meth:`update` is called once per snapshot (the robots of one step share
    it: a repeated call with the same time returns the same prediction).
    """

    def __init__(self, dt: float, velocity_tau: float = 0.3, limb_swing: float = 0.1, envelope_growth: float = 0.1,
                 lost_track_speed: float = 2.0, lost_track_timeout: float = 0.5, moving_speed: float = math.inf,
                 max_turn_rate: float = 0.0, route_steps: int = 0) -> None:
        for name, value in (("dt", dt), ("lost_track_timeout", lost_track_timeout)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: must be a positive finite number (s)")
        for name, value in (("velocity_tau", velocity_tau), ("limb_swing", limb_swing),
                            ("envelope_growth", envelope_growth), ("lost_track_speed", lost_track_speed)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}={value!r}: must be a finite number >= 0")
        self.dt = float(dt)
        self.gain = self.dt / (float(velocity_tau) + self.dt)
        self.tau = float(velocity_tau)
        self.limb_swing = float(limb_swing)
        self.envelope_growth = float(envelope_growth)
        self.lost_track_speed = float(lost_track_speed)
        self.lost_track_timeout = float(lost_track_timeout)
        if not (moving_speed >= 0):  # inf: the spread in every direction, always
            raise ValueError(f"moving_speed={moving_speed!r}: must be a number >= 0 (m/s), inf allowed")
        self.moving_speed = float(moving_speed)
        if not (np.isfinite(max_turn_rate) and max_turn_rate >= 0):
            raise ValueError(f"max_turn_rate={max_turn_rate!r}: must be a finite number >= 0 (rad/s)")
        self.max_turn_rate = float(max_turn_rate)
        if isinstance(route_steps, bool) or not isinstance(route_steps, (int, np.integer)) or route_steps < 0:
            raise ValueError(f"route_steps={route_steps!r}: must be an integer >= 0 (control periods)")
        self.route_steps = int(route_steps)
        self._route_times = self.dt * np.arange(1, self.route_steps + 1)  # the future's look-ahead times (s)
        self._route_lag = max(int(round(self.route_lag / self.dt)), self.route_steps)  # in updates
        self.reset()

    #: Speeds (m/s) below which a heading is not measured (a human at rest has none).
    moving_floor = 0.2
    #: Route memory (:meth:`route_future`): a past axis within this (m) of the axis now matches,
    route_match = 0.3
    #: if the axis went farther than this (m) from here in between,
    route_away = 1.0
    #: at least this long ago (s; and at least the look-ahead),
    route_lag = 2.0
    #: heading then along (cos above this) or against (below minus this) the heading now,
    route_cos = 0.9
    #: for a human walking faster than this (m/s).
    route_speed = 0.3

    def reset(self) -> None:
        """Forget every estimate (a new episode)."""
        self._velocity: np.ndarray | None = None
        self._measured: np.ndarray | None = None
        self._turn: np.ndarray | None = None
        self._time: float | None = None
        self._last: HumanPrediction | None = None
        self._route_c = np.zeros((0, 0, 2))  # route memory: the axis and measured velocity of every update, (N, H, 2)
        self._route_v = np.zeros((0, 0, 2))
        self._route_n = 0

    def update(self, time: float, keypoints: np.ndarray, velocity: np.ndarray, age: np.ndarray | None = None
               ) -> HumanPrediction:
        """The prediction at ``time`` from the tracked keypoints (H, K, 3), their velocities and ages (H, K).

        Keypoints must be finite (a tracker holds lost ones, :class:`cbf_gym.shield.tracking.TrackedWorld`).
        """
        kp = np.asarray(keypoints, dtype=float)
        vel = np.asarray(velocity, dtype=float)
        if kp.ndim != 3 or kp.shape[-1] != 3 or vel.shape != kp.shape:
            raise ValueError(f"keypoints and velocity must have the same shape (H, K, 3), got {kp.shape}, {vel.shape}")
        if not (np.isfinite(kp).all() and np.isfinite(vel).all()):
            raise ValueError("HumanPredictor.update: keypoints or velocities contain NaN or inf (hold lost tracks "
                             "with cbf_gym.shield.tracking.TrackedWorld first)")
        h = kp.shape[0]
        ages = np.zeros(kp.shape[:2]) if age is None else np.asarray(age, dtype=float)
        if ages.shape != kp.shape[:2]:
            raise ValueError(f"age must have the shape (H, K) of the keypoints {kp.shape[:2]}, got {ages.shape}")
        if self._last is not None and self._time == time and self._last.size == h:
            return self._last
        first = self._velocity is None or self._velocity.shape[0] != h
        state = (np.zeros((h, 2)), np.zeros((h, 2)), np.zeros(h)) if first else (self._velocity, self._measured,
                                                                                 self._turn)
        elapsed = time - self._time if self._time is not None else 0.0
        (self._velocity, self._measured, self._turn, centre, velocity, radius, top, oldest) = predictor_step(
            kp, vel, ages, *state, first, self.gain, float(elapsed), self.max_turn_rate, self.moving_floor,
            self.moving_speed, self.limb_swing, self.lost_track_speed, self.tau, PELVIS)
        regular = not first and abs(elapsed - self.dt) <= 1e-6 * self.dt  # the memory's clock: one update per dt
        self._time = time
        self._last = HumanPrediction(centre, velocity, radius, top, oldest, self.envelope_growth,
                                     self.lost_track_timeout, self._turn.copy() if self.max_turn_rate > 0 else None)
        if self.route_steps:
            self._last = self.route_future(self._last, regular)
        return self._last

    def route_future(self, prediction: HumanPrediction, regular: bool = True) -> HumanPrediction:
        r"""``prediction`` with its ``future``: the model's axes, replayed where a human walked here before.

        The route memory: the axis and the measured pelvis velocity of every update are recorded (``regular``: one
        control period after the last; otherwise, a new human count or a gap, the record starts afresh). A
        human faster than :attr:`route_speed` whose axis was within :attr:`route_match` of where it is now
        at least :attr:`route_lag` ago (and at least the look-ahead), went farther than :attr:`route_away`
        in between, and was heading along (cos > :attr:`route_cos`) its heading now (both as measured, not filtered: the
        filter's lag would blur a turnaround), is predicted to walk
        on as it did from there; one heading against it, to retrace that walk (a shuttle walker coming
        back). The nearest update of the latest forward pass wins, then that of the latest backward one
        (:func:`cbf_gym.kernels.prediction.replay`); the rest keep the model
        (:meth:`HumanPrediction.at`). Walkers who repeat their routes (the scenarios' scripted paths;
        people shuttling between stations) are predicted through their turns and turnarounds; one who
        never repeats is the model's. The radii are the model's, growing with look-ahead.
        """
        h = prediction.size
        if not regular or self._route_c.shape[1] != h:
            self._route_n = 0
            if self._route_c.shape[1] != h:
                self._route_c = np.zeros((0, h, 2))
                self._route_v = np.zeros((0, h, 2))
        if self._route_n == self._route_c.shape[0]:  # grow the record (doubling)
            size = max(2 * self._route_n, 64)
            self._route_c = np.concatenate([self._route_c, np.zeros((size - self._route_n, h, 2))])
            self._route_v = np.concatenate([self._route_v, np.zeros((size - self._route_n, h, 2))])
        self._route_c[self._route_n] = prediction.centre
        self._route_v[self._route_n] = self._measured  # the heading as measured: the filter lags a turnaround
        self._route_n += 1
        axes, radii = prediction.at(self._route_times)
        _replay(self._route_c, self._route_v, self._route_n, prediction.centre, self._measured, axes,
                self._route_lag, self.dt, self.route_match, self.route_away, self.route_cos, self.route_speed)
        return replace(prediction, future=(axes, radii))
