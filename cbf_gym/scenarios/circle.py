r"""``circle_crossing``: CrowdNav's circle crossing (Chen et al., ICRA 2019), scaled to two mobile manipulators.

Humans start on a circle of radius :math:`r` (``WorldConfig.circle_radius``, 4 m; CrowdNav's) at random
angles, each position jittered by up to half a metre (CrowdNav's noise of :math:`\pm v_{pref}/2`), and walk to
the opposite point: straight there and back when scripted (a ``pingpong`` path between the two), by their
behaviour when reactive (:mod:`envs.crowd`: their first target is the opposite point). Two humans start at
least 1 m apart (CrowdNav: two radii plus the discomfort distance), and every human at least
``HUMAN_START_CLEARANCE`` beyond D_min from a robot's body at t = 0, as in the random scenarios.

The robots cross the circle: robot 0 starts just outside it at a random angle :math:`\varphi`, facing the
centre, with its end-effector target on the far side; robot 1 does the same at :math:`\varphi + \pi/2`, so
the two ways cross at the centre, at right angles, where the humans cross too. Starts lie
:data:`START_OUTSIDE` m outside the humans' circle, targets :data:`TARGET_INSIDE` m inside it (the way is
about 7.8 m for :math:`r` = 4 m, within the random scenarios' 3-8 m), target heights and tilts drawn as
theirs.

A seeded family like ``random``: the same seed gives the same scenario.
"""

from __future__ import annotations

import math

import numpy as np

from cbf_gym.scenarios.scripted import (_HUMAN_START_CLEARANCE, _RUN_ABOVE, _TARGET_TILT_MAX, _TARGET_Z_RANGE,
                                        HUMAN_REACH, HUMAN_START_MARGIN, HumanSpec, RobotSpec, Scenario,
                                        footprint_distance)

__all__ = ["make_circle_crossing_scenario", "START_OUTSIDE", "TARGET_INSIDE", "DEFAULT_HUMANS"]

#: Humans of a circle crossing when ``WorldConfig.n_humans`` is unset (CrowdNav's 5).
DEFAULT_HUMANS = 5
#: How far outside the humans' circle a robot starts, and how far inside it its target lies (m).
START_OUTSIDE, TARGET_INSIDE = 0.3, 0.7
_JITTER = 0.5  # m, a human's start is moved by up to half this in x and y (CrowdNav: +-v_pref / 2)
_HUMAN_SPACING = 1.0  # m, between two humans' starts (CrowdNav: 2 x 0.3 m radius + 0.2 m discomfort, rounded up)


def make_circle_crossing_scenario(seed: int, n_robots: int = 2, n_humans: int | None = None, radius: float = 4.0,
                                  speed: float = 1.0, d_min: float = 0.5) -> Scenario:
    """The circle crossing of ``seed`` (module docstring) with ``n_humans`` humans (None: 5) on a circle of
    ``radius`` m walking at ``speed`` m/s (scripted; reactive humans draw their own), ``n_robots`` (1 or 2)."""
    if n_robots not in (1, 2):
        raise ValueError(f"n_robots={n_robots!r}: a circle crossing has 1 or 2 robots")
    n_humans = DEFAULT_HUMANS if n_humans is None else int(n_humans)
    if n_humans < 0:
        raise ValueError(f"n_humans={n_humans!r}: must be >= 0")
    if not (math.isfinite(radius) and 2.0 <= radius <= 4.5):
        raise ValueError(f"circle radius={radius!r}: must lie in [2, 4.5] m (the robots cross inside the 10 m arena)")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"circle speed={speed!r}: must be a positive finite number (m/s)")
    rng = np.random.default_rng(seed)
    phi = float(rng.uniform(-math.pi, math.pi))
    robots = []
    for k in range(n_robots):
        angle = phi + k * math.pi / 2
        direction = np.array([math.cos(angle), math.sin(angle)])
        start = (radius + START_OUTSIDE) * direction
        target = -(radius - TARGET_INSIDE) * direction
        tilt, axis = rng.uniform(0.0, _TARGET_TILT_MAX), rng.uniform(-math.pi, math.pi)
        rotvec = (tilt * math.cos(axis), tilt * math.sin(axis), 0.0)
        z = rng.uniform(*_TARGET_Z_RANGE)
        robots.append(RobotSpec(start=(start[0], start[1], angle + math.pi),
                                target=(*rotvec, target[0], target[1], z)))
    clip = "run" if speed > _RUN_ABOVE else "walk"
    clearance = d_min + HUMAN_REACH[clip] + HUMAN_START_MARGIN
    humans: list[HumanSpec] = []
    starts: list[np.ndarray] = []
    for _ in range(1000 * max(n_humans, 1)):
        if len(humans) == n_humans:
            break
        angle = rng.uniform(-math.pi, math.pi)
        point = radius * np.array([math.cos(angle), math.sin(angle)]) + rng.uniform(-0.5, 0.5, 2) * _JITTER
        if any(np.linalg.norm(point - s) < _HUMAN_SPACING for s in starts):
            continue
        if any(np.linalg.norm(point - np.asarray(r.start[:2])) < _HUMAN_START_CLEARANCE
               or footprint_distance(point, r.start) < clearance for r in robots):
            continue
        goal = -point
        humans.append(HumanSpec(waypoints=(tuple(point), tuple(goal)), speed=speed, loop="pingpong", clip=clip))
        starts.append(point)
    if len(humans) < n_humans:
        raise ValueError(f"n_humans={n_humans}: cannot place that many humans on a {radius} m circle "
                         f"{_HUMAN_SPACING} m apart")
    return Scenario(f"circle_crossing-{int(seed)}", tuple(robots), tuple(humans))
