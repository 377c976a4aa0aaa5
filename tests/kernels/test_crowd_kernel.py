"""HL's reach (cbf_gym/kernels/crowd.py) against a brute-force minimum over the fan of headings.

``_may_meet`` decides whether a walker at the origin, at speed s along any heading within the cone, comes within R
of a moving point within T. The oracle samples 4,001 headings and takes each one's closest approach in closed form
(a point against a segment), so a sampled distance at most R is a real meeting, and the sampling misses the true
minimum by at most s T times half the headings' spacing. tests/envs/test_crowd.py checks the whole reach against
navground's own free distances.
"""

from __future__ import annotations

import math

import numpy as np

from cbf_gym.kernels.crowd import _may_meet
from tests.oracles import fan_approach

CONE = 1.61  # HL's 1.6 rad with the reach's slack
HEADINGS = np.linspace(-CONE, CONE, 4001)


def closest_approach(d, v, radius, speed, duration, way):
    """The sampled fan's closest approach less ``radius`` (m), and how far above the true one it can be."""
    gap = fan_approach(d, v, speed, duration, way + HEADINGS) - radius
    return gap, speed * duration * (HEADINGS[1] - HEADINGS[0]) / 2


def scene(rng, kind):
    """A random point (d, v), radius, speed, duration and way to the goal; ``kind`` picks a hard case."""
    speed, duration, radius = rng.uniform(0.3, 2.0), rng.uniform(0.5, 10.0), rng.uniform(0.2, 1.0)
    way = rng.uniform(-math.pi, math.pi)
    d = rng.uniform(-8.0, 8.0, 2)
    v = rng.uniform(-2.5, 2.5, 2)
    if kind == 1:  # standing
        v[:] = 0.0
    elif kind == 2:  # as fast as the walker: f and h linear in t
        v *= speed / np.hypot(*v)
    elif kind == 3:  # walking the walker's way, slower or faster (the arc sweeps past it, or it pulls ahead)
        v = rng.uniform(0.2, 1.8) * speed * np.array([math.cos(way), math.sin(way)]) + rng.normal(0.0, 0.1, 2)
    elif kind == 4:  # near an end of the arc, crossing it
        end = way + rng.choice([-1.0, 1.0]) * (CONE + rng.normal(0.0, 0.2))
        t = rng.uniform(0.2, 1.0) * duration
        v = rng.uniform(-1.5, 1.5, 2)
        d = speed * t * np.array([math.cos(end), math.sin(end)]) - v * t + rng.normal(0.0, radius, 2)
    return d, v, radius, speed, duration, way


def test_may_meet_is_the_brute_force_minimum_over_the_fan():
    rng = np.random.default_rng(11)
    met = missed = loose = 0
    kept_by_kind, decided_near = np.zeros(5, dtype=int), 0
    for trial in range(2500):
        kind = trial % 5
        d, v, radius, speed, duration, way = scene(rng, kind)
        if np.hypot(*d) <= radius * 1.01:  # the kernel's precondition: not touching at the start
            continue
        keep = _may_meet(d[0], d[1], v[0], v[1], radius, speed, duration, math.cos(way), math.sin(way),
                         math.cos(CONE), math.sin(CONE))
        gap, error = closest_approach(d, v, radius, speed, duration, way)
        kept_by_kind[kind] += keep
        if gap <= 0.0:  # a sampled meeting is a meeting: never left out
            met += 1
            missed += not keep
        elif gap > error + 1e-9:  # no meeting at all: never kept
            loose += keep
        else:
            decided_near += 1
    assert missed == 0 and loose == 0
    assert met > 500 and np.all(kept_by_kind > 50) and decided_near < 50


def test_may_meet_leaves_out_a_faster_walker_behind_that_cannot_catch_up():
    # Behind the walker on its line, 3 m back, walking its way at 1.3 m/s against its 1 m/s: it gains 1.5 m in the
    # 5 s, so it stays 1.5 m off (the walker cannot turn back: the cone ends 1.61 rad off its way). The cone test
    # keeps it (turned square, the walker would close at 1.34 m/s) and so does the full circle (walking straight
    # back the walker would meet it); the fan does not. 3 m ahead, walking its way at 0.5 m/s, it is met (the
    # walker catches up); 3 m behind, walking away, it is not; behind and walking past at 2 m/s, it is.
    s, T, R, cos, sin = 1.0, 5.0, 0.6, math.cos(CONE), math.sin(CONE)
    for d, v, met in (((-3.0, 0.0), (1.3, 0.0), False), ((3.0, 0.0), (0.5, 0.0), True),
                      ((-3.0, 0.0), (-0.5, 0.0), False), ((-3.0, 0.2), (2.0, 0.0), True)):
        d, v = np.array(d), np.array(v)
        assert _may_meet(d[0], d[1], v[0], v[1], R, s, T, 1.0, 0.0, cos, sin) == met
        assert (closest_approach(d, v, R, s, T, 0.0)[0] <= 0.0) == met
    d, v = np.array([-3.0, 0.0]), np.array([1.3, 0.0])
    closing = s * math.cos(math.pi - CONE) + 1.3  # the cone test's fastest closing, turned as far as HL turns
    assert s * (3.0 - R) <= T * s * closing  # kept by the cone test
    assert min(np.hypot(*(d + v * t)) - (R + s * t) for t in np.linspace(0.0, T, 501)) <= 0.0  # and the circle
