r"""Which way keeps the platform clearest of the predicted humans over the next seconds?

A one-step DCBF pushes along the current normal; a horizon QP linearised
along one guess keeps that guess's side of every human. Both fail in a
crowd, where the way out may lie on the far side of a human or between two.
This module searches instead, over every lattice path of the platform
centre in the platform's frame (the mecanum platform translates without
turning over the horizon):

- the lattice has the cell edge of one step at top speed
  (:math:`h = r\,\bar u\,\Delta t`, 0.1 m, from the robot's config and the
  world's dt), and a step moves to one of the four neighbours or stays:
  exactly the mecanum diamond :math:`|v_x| + |v_y| \le r \bar u` on the lattice;
- :math:`C_j(c)`, the clearance of the footprint centred on cell :math:`c`
  to the nearest predicted cylinder at step :math:`j`
  (:meth:`HumanPrediction.at`: filtered velocity, turn rate, the envelope
  growing with :math:`t`), capped at the wanted separation;
- :math:`V_j = \min(C_j, \max_{\text{cross}} V_{j-1})` from the centre: the
  best worst clearance of any path to each cell (:func:`maximin_layers`,
  compiled in :mod:`cbf_gym.kernels.search`).

:func:`search_reference` keeps the reference when its own platform path
keeps the separation; otherwise, among the ends of the last layer within a
tolerance of the best, it takes the one nearest to where the reference was
going, back-tracks its path and points the platform's velocity at the
path's cell a few steps ahead. When no way keeps the separation the ranking
still holds: it takes the way that stays clearest. The arm's reference and
the yaw rate are kept. The one-step shield then projects that reference as
any other: the search only chooses where to go.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from cbf_gym.kernels.search import maximin as _maximin
from cbf_gym.kernels.search import search as _search
from cbf_gym.kernels.search import search_axes as _search_axes
from cbf_gym.config import RobotConfig
from cbf_gym.core.kinematics import RobotState, _mecanum_jacobian, mecanum_pinv
from cbf_gym.lookahead.prediction import HumanPrediction

__all__ = ["SearchResult", "maximin_layers", "search_reference"]

_NO_WAY = np.zeros((1, 2), dtype=np.int64)  # the cells of a search that kept the reference (read-only)
_NO_WAY.setflags(write=False)


class SearchResult(NamedTuple):
    """What :func:`search_reference` decided (for the report and the overlays)."""

    active: bool  # the reference's own path came closer than the separation and was replaced
    clearance: float  # the chosen way's worst predicted clearance over the horizon (m), capped at the separation
    cells: np.ndarray  # (steps + 1, 2) lattice cells of the chosen way, platform frame, centre cell (steps, steps)
    frame: tuple[float, float, float, float]  # platform centre x, y (m), yaw (rad) and lattice cell edge (m)
    separation: float = 0.0  # the wanted footprint-to-cylinder clearance the ways were ranked by (m)

    @property
    def path(self) -> np.ndarray:
        """(steps + 1, 2) world x, y of the platform centre along the chosen way (for drawing; not on the step)."""
        x, y, theta, cell = self.frame
        c, s = math.cos(theta), math.sin(theta)
        local = (self.cells.astype(float) - (len(self.cells) - 1)) * cell
        return np.array([x, y]) + np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]],
                                           axis=1)


def maximin_layers(lx: np.ndarray, ly: np.ndarray, radii: np.ndarray, cell: float, steps: int,
                   half: tuple[float, float], cap: float) -> np.ndarray:
    r"""(T + 1, n, n): :math:`V_j`, the best worst clearance of a lattice path from the centre cell to each cell.

    :math:`C_j(c)` is the footprint centred on cell :math:`c` to the nearest predicted cylinder at step
    :math:`j` (m, at most ``cap``); :math:`V_0` is :math:`+\infty` at the centre and :math:`-\infty`
    elsewhere; :math:`V_j = \min(C_j, \max_{\text{cross}} V_{j-1})`, a step moving to a neighbour or staying.
    ``lx``, ``ly``, ``radii``: the humans at steps 1..T in the platform frame, (T, H) each.
    """
    return _maximin(np.ascontiguousarray(lx, dtype=float), np.ascontiguousarray(ly, dtype=float),
                    np.ascontiguousarray(radii, dtype=float), float(cell), int(steps), float(half[0]),
                    float(half[1]), float(cap))


def search_reference(state: RobotState, prediction: HumanPrediction, nu_ref: np.ndarray, robot: RobotConfig,
                     steps: int, dt: float, separation: float, lookahead: int = 6, tolerance: float = 0.02
                     ) -> tuple[np.ndarray, SearchResult]:
    """``nu_ref`` with its platform translation along the safest way, when its own path comes too close.

    The reference is kept when its own platform path (the reference held over the horizon) keeps at least
    ``separation`` from every predicted cylinder. Otherwise the lattice paths are ranked by their worst
    clearance over the horizon (:func:`maximin_layers`, clearance capped at ``separation``, so every way
    that keeps it ranks first); among the ends within ``tolerance`` of the best, the one nearest to where
    the reference was going is taken, back-tracked, and the platform heads for its cell ``lookahead`` steps
    ahead at up to top speed. The reference's yaw rate is kept while the wheels have room; the arm's always.

    Args:
        state: The robot now (platform keypoints 0-3, yaw ``q[2]``).
        prediction: The humans over the horizon.
        nu_ref: The reference (11,): wheel speeds then arm joint speeds.
        robot: Its config (top speed ``wheel_speed_limit * wheel_radius``, footprint).
        steps: Look-ahead in control steps.
        dt: Control period (s).
        separation: Wanted between footprint and predicted cylinder (m).
        lookahead: Steps ahead of the chosen cell the velocity points at.
        tolerance: Ends this close (m) to the best worst clearance count as equally safe.
    """
    nu_ref = np.asarray(nu_ref, dtype=float)
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = state.keypoints[:4, :2].tolist()
    theta = float(state.q[2])
    cell = robot.wheel_speed_limit * robot.wheel_radius * dt
    # the platform centre, the corners' .mean(axis=0) (its sums in its order), in Python floats
    frame = ((x0 + x1 + x2 + x3) / 4, (y0 + y1 + y2 + y3) / 4, theta, cell)
    none = SearchResult(False, separation, _NO_WAY, frame, separation)
    if prediction.size == 0:
        return nu_ref, none
    half = (0.5 * robot.platform_length, 0.5 * robot.platform_width)
    twist = _mecanum_jacobian(robot) @ nu_ref[:4]  # body (vx, vy, w); J_c cached per config
    robot_args = (frame[0], frame[1], theta, float(twist[0]), float(twist[1]), float(dt), cell, int(steps), half[0],
                  half[1], float(separation), float(tolerance))
    if prediction.future is None:
        active, clearance, path = _search(prediction.centre, prediction.velocity, prediction.turn, prediction.radius,
                                          float(prediction.growth), *robot_args)
    else:
        axes, radii = (np.ascontiguousarray(a, dtype=float) for a in prediction.future)
        if axes.shape != (steps, prediction.size, 2) or radii.shape != (steps, prediction.size):
            raise ValueError(f"HumanPrediction.future: expected axes ({steps}, {prediction.size}, 2) and radii "
                             f"({steps}, {prediction.size}), got {axes.shape} and {radii.shape}")
        active, clearance, path = _search_axes(axes, radii, *robot_args)
    if not active:  # the reference's own path keeps the separation
        return nu_ref, none
    m = min(lookahead, steps)
    offset = (path[m].astype(float) - steps) * cell / (m * dt)  # body-frame velocity
    top = cell / dt
    l1 = abs(offset[0]) + abs(offset[1])
    if l1 > top:
        offset *= top / l1
    pinv = mecanum_pinv(robot)
    u = pinv @ np.array([offset[0], offset[1], twist[2]])
    if np.abs(u).max() > robot.wheel_speed_limit:  # no room to turn as well: translate only
        u = pinv @ np.array([offset[0], offset[1], 0.0])
    out = nu_ref.copy()
    out[:4] = np.clip(u, -robot.wheel_speed_limit, robot.wheel_speed_limit)
    return out, SearchResult(True, float(clearance), path, frame, separation)

