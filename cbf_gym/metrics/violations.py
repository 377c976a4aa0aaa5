r"""Who closed the gap: the cause of a step below D_min, from the motion along the normal.

When a robot part is closer than :math:`D_{min}` to a human, the step that led
there is split along the unit normal :math:`n = (P - Q)/d` (from the human to
the robot) of the closest pair:

.. math::

    \dot d = n^T (V_r(P) - V_h(Q)) = -(r + h), \qquad
    h = n^T V_h, \quad r = -n^T V_r(P),

:math:`h` the human's closing speed and :math:`r` the robot's (m/s; positive
means closing). The robot point's fastest escape along the normal within the
speed limits is :math:`e = \sum_j |n^T J_P|_j \bar\nu_j` (position limits
ignored, so :math:`e` is an upper bound). A step is

- ``"robot"`` if :math:`r >` ``tol``: the robot came closer;
- ``"beyond_evasion"`` if the robot did not (:math:`r \le` ``tol``), the human
  did, and :math:`h > e`: no action within the limits could have kept the gap;
- ``"human"`` if the robot did not close and the human did (:math:`h > ` ``tol``),
  within what the robot could in principle have escaped;
- ``"static"`` otherwise: nobody closed (lingering below D_min, recovering).

The velocities are those of the step that led to the snapshot: the human's
finite-difference velocity and the robot's last applied action.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cbf_gym.config import RobotConfig
from cbf_gym.core.kinematics import SEGMENT_ENDPOINTS, RobotState
from cbf_gym.core.obstacles import ObstacleSet
from cbf_gym.shield.filter import pair_geometry

__all__ = ["ClosingSpeeds", "closing_speeds", "CAUSES", "CLOSING_TOL"]

#: Causes of a step below D_min, in the order of the module docstring.
CAUSES = ("robot", "beyond_evasion", "human", "static")
#: Closing speed (m/s) below which a party counts as not closing (5 mm per 0.1 s step).
CLOSING_TOL = 0.05


class ClosingSpeeds(NamedTuple):
    """The closest robot-obstacle pair of one snapshot and who closed it (module docstring).

    Attributes:
        cause: One of :data:`CAUSES`.
        human: :math:`h = n^T V_h` (m/s).
        robot: :math:`r = -n^T V_r(P)` (m/s).
        evasion: :math:`e`, the fastest escape of the robot point along ``n`` (m/s).
        distance: The pair's distance (m).
        object: The robot object of the pair (0 platform, 1-3 links).
        segment: The obstacle segment of the pair.
    """

    cause: str
    human: float
    robot: float
    evasion: float
    distance: float
    object: int
    segment: int


def closing_speeds(state: RobotState, obstacles: ObstacleSet, nu: np.ndarray, d_min: float, dt: float,
                   robot: RobotConfig | None = None, tol: float = CLOSING_TOL) -> ClosingSpeeds | None:
    """Cause of the closest pair's distance, given the robot's applied action ``nu`` (None without obstacles)."""
    if obstacles.size == 0:
        return None
    limits = (robot or RobotConfig()).action_limits
    pairs = pair_geometry(state, obstacles, np.asarray(nu, dtype=float), d_min, dt, 1e6)
    i, n = np.unravel_index(int(np.argmin(pairs.distance)), pairs.distance.shape)
    normal = pairs.normal[i, n]
    seg, s = int(pairs.segment[i, n]), float(pairs.s[i, n])
    jac = state.keypoint_jacobians
    j_p = (1.0 - s) * jac[SEGMENT_ENDPOINTS[seg, 0]] + s * jac[SEGMENT_ENDPOINTS[seg, 1]]
    human = float(normal @ pairs.v_obstacle[i, n])
    closing = float(-normal @ pairs.v_robot[i, n])
    evasion = float(np.abs(normal @ j_p) @ limits)
    if closing > tol:
        cause = "robot"
    elif human > tol:
        cause = "beyond_evasion" if human > evasion else "human"
    else:
        cause = "static"
    return ClosingSpeeds(cause, human, closing, evasion, float(pairs.distance[i, n]), int(i), int(n))
