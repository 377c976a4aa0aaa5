r"""Humans predicted forward over the look-ahead, from a filtered estimate of each body.

The one-step shield extrapolates every skeleton keypoint by its own finite
difference over the last control period; for a swinging limb that is
typically 4 cm and up to 28 cm off after one step, and useless two seconds
ahead. A look-ahead needs a model that is right on average for seconds,
and honest about what it does not know. :class:`HumanPredictor` models a
human as a **vertical cylinder** on its pelvis (the body axis):

- the axis moves at the pelvis' horizontal velocity, smoothed by a first-order
  filter of time constant :math:`\tau` (``LookaheadConfig.velocity_tau``):
  :math:`\hat v \leftarrow \hat v + \frac{\Delta t}{\tau + \Delta t}(v_{pelvis} - \hat v)`
  (the pelvis follows the walked path; the limbs swing about it);
- the radius is the largest horizontal distance of any keypoint from the
  axis now, plus ``limb_swing`` (how much further a limb reaches within a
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

With the route memory (``LookaheadConfig.route_memory``, :mod:`cbf_gym.lookahead.route_memory`) a
walker who walked here before is predicted to walk on as it did then; every prediction then carries its
``future``, the axes at the look-ahead's steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbf_gym.config import LookaheadConfig
from cbf_gym.core.obstacles import all_finite
from cbf_gym.kernels.prediction import predictor_step
from cbf_gym.lookahead.route_memory import RouteMemory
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
            model above): the route memory's, or a study's ground truth (a predictor handed to the shield,
            ``experiments/oracle_prediction.py``); :func:`cbf_gym.lookahead.search.search_reference` reads it.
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
        return self.size > 0 and max(self.age.tolist()) > self.timeout  # a few numbers: no numpy reduction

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
        config: The predictor's settings (:class:`~cbf_gym.config.LookaheadConfig`: the velocity filter, the
            envelope, the turn rate, the lost-track timeout, the route memory); default the product's.
        lost_track_speed: Margin growth of a lost track per second of age (m/s), ``ShieldConfig``'s.

    :meth:`update` is called once per snapshot (the robots of one step share it: a repeated call with the
    same time returns the same prediction). A shield builds its own from its config, or is handed one
    (``Shield(predictor=...)``): a study's predictor subclasses this one.
    """

    def __init__(self, dt: float, config: LookaheadConfig | None = None, lost_track_speed: float = 2.0) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r}: must be a positive finite number (s)")
        if not (np.isfinite(lost_track_speed) and lost_track_speed >= 0):
            raise ValueError(f"lost_track_speed={lost_track_speed!r}: must be a finite number >= 0 (m/s)")
        self.config = config = config or LookaheadConfig()
        if not isinstance(config, LookaheadConfig):
            raise ValueError(f"config must be a LookaheadConfig, got {config!r}")
        self.dt = float(dt)
        self.gain = self.dt / (float(config.velocity_tau) + self.dt)
        self.lost_track_speed = float(lost_track_speed)
        self.memory = RouteMemory(self.dt, config) if config.route_memory else None
        self.reset()

    def reset(self) -> None:
        """Forget every estimate (a new episode)."""
        self._velocity: np.ndarray | None = None
        self._measured: np.ndarray | None = None
        self._turn: np.ndarray | None = None
        self._ids: np.ndarray | None = None
        self._time: float | None = None
        self._last: HumanPrediction | None = None
        self._inputs: tuple = (None,) * 4  # the arrays _last was predicted from
        if self.memory is not None:
            self.memory.reset()

    def _state(self, h: int, ids: np.ndarray | None, same_ids: bool
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The filter's state in the rows of this update's humans and which of them are new: (velocity, measured,
        turn, new). Humans are their ``ids`` (a new identity starts afresh, one who left is forgotten); without
        ids, their index (a new count starts every estimate afresh). ``same_ids``: ``ids`` are the last
        update's (both None, or equal)."""
        fresh = (np.zeros((h, 2)), np.zeros((h, 2)), np.zeros(h), np.ones(h, dtype=bool))
        if self._velocity is None:
            return fresh
        if ids is None or self._ids is None:
            if self._velocity.shape[0] != h or (ids is None) != (self._ids is None):
                return fresh
            return self._velocity, self._measured, self._turn, np.zeros(h, dtype=bool)
        if same_ids:
            return self._velocity, self._measured, self._turn, np.zeros(h, dtype=bool)
        velocity, measured, turn, new = fresh
        old = {int(i): row for row, i in enumerate(self._ids)}
        for row, i in enumerate(ids.tolist()):
            if i in old:
                j = old[i]
                velocity[row], measured[row], turn[row], new[row] = self._velocity[j], self._measured[j], \
                    self._turn[j], False
        return velocity, measured, turn, new

    def update(self, time: float, keypoints: np.ndarray, velocity: np.ndarray, age: np.ndarray | None = None,
               ids: np.ndarray | None = None) -> HumanPrediction:
        """The prediction at ``time`` from the tracked keypoints (H, K, 3), their velocities and ages (H, K).

        ``ids`` (H,) are the humans' stable identities (the world's ``human_ids``): a human who enters is newly
        observed (its estimate starts from its measured velocity), one who left is forgotten. Keypoints must
        be finite (a tracker holds lost ones, :class:`cbf_gym.shield.tracking.TrackedWorld`).
        """
        inputs = (keypoints, velocity, age, ids)
        if self._last is not None and self._time == time and all(a is b for a, b in zip(inputs, self._inputs)):
            return self._last  # the same arrays again (the other robots of the step): checked and predicted
        kp = np.asarray(keypoints, dtype=float)
        vel = np.asarray(velocity, dtype=float)
        if kp.ndim != 3 or kp.shape[-1] != 3 or vel.shape != kp.shape:
            raise ValueError(f"keypoints and velocity must have the same shape (H, K, 3), got {kp.shape}, {vel.shape}")
        if not all_finite(kp, vel):
            raise ValueError("HumanPredictor.update: keypoints or velocities contain NaN or inf (hold lost tracks "
                             "with cbf_gym.shield.tracking.TrackedWorld first)")
        h = kp.shape[0]
        ages = np.zeros(kp.shape[:2]) if age is None else np.asarray(age, dtype=float)
        if ages.shape != kp.shape[:2]:
            raise ValueError(f"age must have the shape (H, K) of the keypoints {kp.shape[:2]}, got {ages.shape}")
        same_ids = (ids is None and self._ids is None) or (ids is not None and self._ids is not None
                                                           and np.array_equal(ids, self._ids))
        if ids is not None:
            ids = np.asarray(ids, dtype=np.int64)
            if ids.shape != (h,) or (not same_ids and np.unique(ids).size != h):  # the last update's were checked
                raise ValueError(f"ids must be ({h},) distinct identities, got {ids!r}")
        if self._last is not None and self._time == time and self._last.size == h and same_ids:
            return self._last
        cfg = self.config
        *state, new = self._state(h, ids, same_ids)
        elapsed = time - self._time if self._time is not None else 0.0
        (self._velocity, self._measured, self._turn, centre, velocity, radius, top, oldest) = predictor_step(
            kp, vel, ages, *state, new, self.gain, float(elapsed), float(cfg.max_turn_rate),
            float(cfg.heading_speed), float(cfg.limb_swing), self.lost_track_speed, float(cfg.velocity_tau), PELVIS)
        regular = not new.all() and abs(elapsed - self.dt) <= 1e-6 * self.dt  # the memory's clock: one update per dt
        memory_ids = self.memory is not None and self.memory._ids is self._ids  # the memory's last ids are ours
        self._ids = ids
        self._time = time
        growth, turn = float(cfg.envelope_growth), self._turn.copy() if cfg.max_turn_rate > 0 else None
        future = None
        if self.memory is not None:
            future = self.memory.future(centre, velocity, turn if turn is not None else np.zeros(h), radius, growth,
                                        self._measured, regular, ids, same_ids if memory_ids else None)
        self._last = HumanPrediction(centre, velocity, radius, top, oldest, growth, float(cfg.lost_track_timeout),
                                     turn, future)
        self._inputs = inputs
        return self._last
