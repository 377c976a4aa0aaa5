r"""The route memory: a walker who walked here before is predicted to walk on as it did then.

Every update of the predictor records each human's axis and its measured pelvis velocity (one record per
control period; a gap or a new human count starts the record afresh). A human faster than ``route_speed``
whose axis was within ``route_match`` of where it is now at least ``route_lag`` ago (and at least the
look-ahead), went farther than ``route_away`` in between, and was heading along (:math:`\cos >`
``route_cos``) its heading now, is predicted to walk on as it did from there; one heading against it
(:math:`\cos < -`\ ``route_cos``), to retrace that walk (a shuttle walker coming back). Both headings are
as measured, not filtered: the filter's lag would blur a turnaround. The nearest update of the latest
forward pass wins, then that of the latest backward one (:func:`cbf_gym.kernels.prediction.replay`); the
others keep the model's axes (:meth:`~cbf_gym.lookahead.prediction.HumanPrediction.at`). The radii are
the model's, growing with look-ahead.

Walkers who repeat their routes (the scripted scenarios' paths; people shuttling between stations) are
predicted through their turns and turnarounds; one who never repeats is the model's. The settings are
``LookaheadConfig.route_*``.
"""

from __future__ import annotations

import numpy as np

from cbf_gym.config import LookaheadConfig
from cbf_gym.kernels.prediction import replay
from cbf_gym.kernels.search import predict_axes

__all__ = ["RouteMemory"]


class RouteMemory:
    """The recorded axes and headings of one stream's humans, and the future they replay (one per predictor).

    Args:
        dt: Control period (s): one record per update, ``dt`` apart.
        config: ``steps`` (the look-ahead of the future) and the ``route_*`` settings.
    """

    def __init__(self, dt: float, config: LookaheadConfig) -> None:
        self.dt = float(dt)
        self.config = config
        self.times = self.dt * np.arange(1, config.steps + 1)  # the future's look-ahead times (s)
        self.lag = max(int(round(config.route_lag / self.dt)), config.steps)  # in updates
        self.reset()

    def reset(self) -> None:
        """Forget the record (a new episode)."""
        self._centre = np.zeros((0, 0, 2))  # the axis and measured velocity of every update, (N, H, 2)
        self._velocity = np.zeros((0, 0, 2))
        self._arc = np.zeros((0, 0))  # each human's path length from its record's start to every update (m)
        self._start = np.zeros(0, dtype=np.int64)  # the update each human's record starts at (it entered then)
        self._ids: np.ndarray | None = None
        self._n = 0

    def _columns(self, h: int, ids: np.ndarray | None, same_ids: bool | None = None) -> None:
        """The record's columns for this update's humans: by identity (a human who left is forgotten, one who
        entered starts its record now); without ids, by index (a new count starts the record afresh).
        ``same_ids``: whether ``ids`` are the last update's (None: compared here)."""
        if same_ids is None:
            same_ids = (ids is None and self._ids is None) or (
                ids is not None and self._ids is not None and np.array_equal(ids, self._ids))
        same = self._centre.shape[1] == h and same_ids
        if same:
            return
        if ids is None or self._ids is None or self._n == 0:
            self._n = 0
            self._centre, self._velocity, self._arc = np.zeros((0, h, 2)), np.zeros((0, h, 2)), np.zeros((0, h))
            self._start = np.zeros(h, dtype=np.int64)
            return
        size = self._centre.shape[0]
        centre, velocity = np.full((size, h, 2), np.nan), np.full((size, h, 2), np.nan)
        arc = np.full((size, h), np.nan)
        start = np.full(h, self._n, dtype=np.int64)
        old = {int(i): col for col, i in enumerate(self._ids)}
        for col, i in enumerate(ids.tolist()):
            if i in old:
                j = old[i]
                centre[:, col], velocity[:, col], start[col] = self._centre[:, j], self._velocity[:, j], self._start[j]
                arc[:, col] = self._arc[:, j]
        self._centre, self._velocity, self._arc, self._start = centre, velocity, arc, start

    def future(self, centre: np.ndarray, velocity: np.ndarray, turn: np.ndarray, radius: np.ndarray,
               growth: float, measured: np.ndarray, regular: bool = True, ids: np.ndarray | None = None,
               same_ids: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The prediction's ``future`` (axes (T, H, 2), radii (T, H)), after recording this update.

        ``centre``, ``velocity``, ``turn``, ``radius`` (H, ...) and ``growth`` are the predictor's model now
        (:class:`~cbf_gym.lookahead.prediction.HumanPrediction`'s fields; the replay starts from its axes);
        ``measured`` (H, 2) is each human's measured pelvis velocity now; ``regular``: this update is one
        control period after the last one recorded (otherwise the record starts afresh); ``ids`` (H,): the
        humans' identities (their records follow them when humans come and go); ``same_ids``: whether they
        are the last update's (None: compared here).
        """
        h = centre.shape[0]
        if not regular:
            self._n = 0
            self._start = np.zeros(self._centre.shape[1], dtype=np.int64)
        self._columns(h, ids, same_ids)
        self._ids = ids
        if self._n == self._centre.shape[0]:  # grow the record (doubling)
            size = max(2 * self._n, 64)
            self._centre = np.concatenate([self._centre, np.zeros((size - self._n, h, 2))])
            self._velocity = np.concatenate([self._velocity, np.zeros((size - self._n, h, 2))])
            self._arc = np.concatenate([self._arc, np.zeros((size - self._n, h))])
        self._centre[self._n] = centre
        self._velocity[self._n] = measured
        self._n += 1  # replay() writes the path length to this update in self._arc
        axes, radii = predict_axes(centre, velocity, turn, radius, float(growth), self.times)  # HumanPrediction.at
        cfg = self.config
        replay(self._centre, self._velocity, self._arc, self._n, self._start, centre, measured, axes,
               self.lag, self.dt, float(cfg.route_match), float(cfg.route_away), float(cfg.route_cos),
               float(cfg.route_speed))
        return axes, radii
