"""Row selection per shield mode (cbf_gym/shield/selection.py) and the two-human pincer that the paper's selection leaks.

Reference values come from brute-force loops over pairs, or from the
geometry of the constructed scene (worked out in the comments).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cbf_gym  # noqa: F401  (registers MobileCBF-v0)
from cbf_gym.core.barriers import DistanceBarrier, TightenedBarrier
from cbf_gym.config import SHIELD_MODES, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import MobileManipulator, integrate
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.shield.filter import SafetyFilter
from cbf_gym.shield.selection import SELECTORS, body_pairs, row_tightening, select_rows
from shields import DEFAULT_MODE, SafetyShield

ROBOT = RobotConfig()
MODEL = MobileManipulator(ROBOT)
DT = 0.1
D_MIN = WorldConfig().d_min
PER_BODY_MODES = ("per_body", "per_body_gamma", "per_body_margin")


# -- selectors on random pair arrays, against brute force ------------------------------------------


def _random_pairs(seed: int, n_obj: int = 4, bodies: tuple[int, ...] = (13, 13, 7)):
    rng = np.random.default_rng(seed)
    m = sum(bodies)
    distance = rng.uniform(0.0, 3.0, (n_obj, m))
    distance[:, 3] = distance[:, 4]  # a distance tie inside body 0
    k = np.where(rng.random((n_obj, m)) < 0.5, 0.0, rng.uniform(0.0, 2.0, (n_obj, m)))
    k[:, 6] = k[:, 7]  # a threat tie
    body = np.repeat(np.arange(len(bodies)), bodies)
    perm = rng.permutation(m)  # bodies need not be contiguous
    return distance[:, perm], k[:, perm], body[perm]


@pytest.mark.parametrize("seed", range(5))
def test_body_pairs_match_brute_force(seed):
    distance, k, body = _random_pairs(seed)
    got = body_pairs(distance, k, body)
    assert got.bodies.tolist() == [0, 1, 2]
    for i in range(distance.shape[0]):
        for j, b in enumerate(got.bodies):
            cols = [n for n in range(body.size) if body[n] == b]
            closest = min(cols, key=lambda n: (distance[i, n], -k[i, n], n))  # eqs. 24, 30-31
            threatened = min(cols, key=lambda n: (-k[i, n], distance[i, n], n))  # eqs. 28-29
            assert got.closest[i, j] == closest
            assert got.threatened[i, j] == threatened
            assert got.distance[i, j] == distance[i, closest]


@pytest.mark.parametrize("mode", PER_BODY_MODES)
@pytest.mark.parametrize("seed", range(3))
def test_per_body_rows_are_closest_and_threatened_of_every_near_body(mode, seed):
    distance, k, body = _random_pairs(seed)
    cfg = ShieldConfig(mode=mode)
    rows = select_rows(distance, k, body, cfg)
    expected = set()
    for i in range(distance.shape[0]):
        for b in np.unique(body):
            cols = [n for n in range(body.size) if body[n] == b]
            closest = min(cols, key=lambda n: (distance[i, n], -k[i, n], n))
            if distance[i, closest] >= cfg.detection_distance:
                continue
            expected.add((i, closest))
            expected.add((i, min(cols, key=lambda n: (-k[i, n], distance[i, n], n))))
    assert {tuple(r) for r in rows.tolist()} == expected
    assert len(rows) == len(expected)  # no duplicate rows
    assert np.all(np.diff(rows[:, 0]) >= 0)  # object-major, like the other modes


def test_per_body_without_threat_is_one_row_per_near_body():
    distance, _, body = _random_pairs(7)
    rows = select_rows(distance, np.zeros_like(distance), body, ShieldConfig(mode="per_body"))
    near = sum(len({b for n, b in enumerate(body) if distance[i, n] < 2.0}) for i in range(4))
    assert len(rows) == near


def test_per_body_no_obstacles_and_every_mode_has_a_selector():
    from cbf_gym.modes import MODES, PAIR_CODES

    assert set(SELECTORS) == set(PAIR_CODES)
    assert {m.pairs for m in MODES.values()} <= set(SELECTORS) and set(MODES) == set(SHIELD_MODES)
    empty = np.zeros((4, 0))
    assert select_rows(empty, empty, np.zeros(0, dtype=int), ShieldConfig(mode="per_body")).shape == (0, 2)


def test_row_tightening():
    k = np.array([0.0, 0.25, 2.0])
    d = np.array([1.0, 0.8, 0.6])
    assert row_tightening(k, d, ShieldConfig(mode="threat")) is None
    margin, scale = row_tightening(k, d, ShieldConfig(mode="per_body_gamma", threat_gamma_gain=2.0))
    np.testing.assert_allclose(margin, 0.0)
    np.testing.assert_allclose(scale, [1.0, 1.0 / 1.5, 1.0 / 5.0])  # 1 / (1 + 2 k)
    margin, scale = row_tightening(k, d, ShieldConfig(mode="per_body_margin", threat_margin_gain=0.5,
                                                      threat_margin_cap=0.15))
    np.testing.assert_allclose(margin, [0.0, 0.5 * 0.25 * 0.8, 0.15])  # min(0.5 k d, 0.15)
    np.testing.assert_allclose(scale, 1.0)


def test_tightened_barrier_row():
    # One pair 0.9 m away along x; P moves with the first action component at 1 m/s along -x (away).
    jac = np.zeros((1, 3, 11))
    jac[0, 0, 0] = -1.0
    args = (np.array([0.9]), np.array([[-1.0, 0.0, 0.0]]), jac, np.array([[-0.5, 0.0, 0.0]]), 0.5)
    plain = DistanceBarrier(*args).constraint(DT, 0.3)
    same = TightenedBarrier(*args, np.zeros(1), np.ones(1)).constraint(DT, 0.3)
    np.testing.assert_allclose(same.G, plain.G)
    np.testing.assert_allclose(same.h, plain.h)
    tight = TightenedBarrier(*args, np.array([0.1]), np.array([0.5])).constraint(DT, 0.3)
    # h = gamma s (d - D_min - m) - dt n.V_h = 0.3 * 0.5 * (0.9 - 0.5 - 0.1) - 0.1 * 0.5 = 0.045 - 0.05
    np.testing.assert_allclose(tight.h, [0.3 * 0.5 * 0.3 - 0.05])
    np.testing.assert_allclose(tight.G, plain.G)
    with pytest.raises(ValueError, match="decay_scale"):
        TightenedBarrier(*args, np.zeros(1), np.array([0.0]))
    with pytest.raises(ValueError, match="margin"):
        TightenedBarrier(*args, np.array([-0.1]), np.ones(1))


# -- the pincer: two humans converging on one platform from opposite sides --------------------------
#
# The robot stands at the origin (platform 0.8 x 0.6 m, arm vertical) and wants to stay (nu_ref = 0).
# Two humans, each a vertical 1.7 m line (legs and torso), walk towards each other along y = 0.5 m, just
# beside the platform's left edge (y = 0.3): human 0 from x = 1.6 at 0.8 m/s, human 1 from x = -1.7 at
# 0.6 m/s. Human 0 is both nearer (1.2 m to the front-left corner (0.4, 0.3) vs 1.3 m from human 1 to the
# rear-left corner) and faster, so for every robot object it is the closest (eq. 36) and the most
# threatening (eq. 37, k = 2 |v| dt / d: 0.13 vs 0.09) pair: the paper keeps no row for human 1. Dodging
# human 0 along its normal (mostly -x) drives the robot towards human 1. Keeping both in the QP leaves
# only the escape to -y, away from the humans' line.


def _pincer(pos: np.ndarray, vel: np.ndarray) -> ObstacleSet:
    feet, hip, head = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.9]), np.array([0.0, 0.0, 1.7])
    xyz = np.c_[pos, np.zeros(len(pos))]
    c = np.concatenate([[p + feet, p + hip] for p in xyz])
    d = np.concatenate([[p + hip, p + head] for p in xyz])
    v = np.repeat(np.c_[vel, np.zeros(len(vel))], 2, axis=0)
    return ObstacleSet(c, d, v, v.copy(), np.repeat(np.arange(len(pos)), 2), np.full(len(c), BODY_HUMAN))


PINCER_POS = np.array([[1.6, 0.5], [-1.7, 0.5]])
PINCER_VEL = np.array([[-0.8, 0.0], [0.6, 0.0]])


def _segment_model_distance(q: np.ndarray, obstacles: ObstacleSet) -> np.ndarray:
    """Distance of the robot at q to each human, from the robot's 7 segments (m), shape (2,)."""
    a, b = MODEL.forward(q).segments()
    d = segment_distance(a[:, None], b[:, None], obstacles.c[None], obstacles.d[None]).distance
    return np.array([d[:, obstacles.body == h].min() for h in (0, 1)])


def _rowed_bodies(mode: str) -> set[int]:
    obstacles = _pincer(PINCER_POS, PINCER_VEL)
    res = SafetyFilter(ShieldConfig(mode=mode), ROBOT, WorldConfig(dt=DT))(MODEL.forward(np.zeros(10)), obstacles, np.zeros(11))
    return set(obstacles.body[res.rows[:, 1]].tolist())


def _integrate_pincer(mode: str, steps: int = 40) -> tuple[np.ndarray, list[str]]:
    filt = SafetyFilter(ShieldConfig(mode=mode), ROBOT, WorldConfig(dt=DT))
    q, pos = np.zeros(10), PINCER_POS.copy()
    closest, status = np.full(2, np.inf), []
    for _ in range(steps):  # 4 s: the humans pass each other beside the platform
        res = filt(MODEL.forward(q), _pincer(pos, PINCER_VEL), np.zeros(11))
        status.append(res.status)
        q = integrate(q, res.action, DT, ROBOT)
        pos = pos + DT * PINCER_VEL  # constant velocity: the finite difference is exact
        closest = np.minimum(closest, _segment_model_distance(q, _pincer(pos, PINCER_VEL)))
    return closest, status


# Linearisation margin: the distance is 1-Lipschitz with curvature at most 1/d, so its first-order
# prediction over one period errs by at most |dx|^2 / (2 d) for a relative displacement dx. Here
# |dx| <= (1.0 m/s platform + 0.8 m/s human) * 0.1 s = 0.18 m at d = D_min: 0.18^2 / 1.0 = 0.032 m.
LINEARISATION_MARGIN = (1.8 * DT) ** 2 / (2 * D_MIN)


def test_pincer_threat_leaves_one_human_without_a_row():
    assert _rowed_bodies("threat") == {0}
    assert _rowed_bodies("proximity") == {0}


@pytest.mark.parametrize("mode", ("all",) + PER_BODY_MODES)
def test_pincer_complete_modes_constrain_both_humans(mode):
    assert _rowed_bodies(mode) == {0, 1}


def test_pincer_threat_lets_the_unconstrained_human_in():
    closest, _ = _integrate_pincer("threat")
    assert closest.min() < D_MIN  # dodging human 0 walks into human 1


@pytest.mark.parametrize("mode", PER_BODY_MODES + ("all",))
def test_pincer_complete_modes_keep_d_min(mode):
    closest, status = _integrate_pincer(mode)
    assert status.count("ok") == len(status)  # the escape to -y is feasible all along
    assert closest.min() >= D_MIN - LINEARISATION_MARGIN


# -- the default shield ------------------------------------------------------------------------------


def test_safety_shield_uses_the_default_mode():
    env = SafetyShield(gym.make("MobileCBF-v0", co_agent=None, world_config=WorldConfig(max_steps=5)))
    try:
        assert env.mode == DEFAULT_MODE
        assert env.filter.config.mode == DEFAULT_MODE
        from cbf_gym.modes import shield_mode

        assert shield_mode(DEFAULT_MODE).pairs == "per_body"  # complete: no nearby body left without a row
    finally:
        env.close()


def test_paper_agent_keeps_the_paper_mode():
    from agents import make_agent

    assert make_agent("paper").shield.mode == "threat"
    assert make_agent("ours").shield.mode == DEFAULT_MODE
