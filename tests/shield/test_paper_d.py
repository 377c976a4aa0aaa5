"""The paper's "DCBF (D)" (agent ``paper_d``, mode ``proximity_static``): humans static at the current moment.

A hand-built scene: the robot at rest, arm vertical, and one point human 0.8 m
straight out from the flange at the flange's height, either standing or
walking at 1 m/s straight at the flange. Link 3's closest point is the flange,
so its row has d = 0.8 m and n = (-1, 0, 0) by construction; the walking
human's drift is n^T V_h = 1 m/s, so the paper's D&V row is
h = gamma (d - D_min) - dt * 1 and the static D row h = gamma (d - D_min)
whether the human walks or not.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents import make_agent
from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.kinematics import MobileManipulator
from cbf_gym.modes import MODES
from cbf_gym.core.obstacles import BODY_HUMAN, BODY_ROBOT, ObstacleSet
from cbf_gym.shield.filter import SafetyFilter, pair_geometry, with_margin

WORLD = WorldConfig()
SHIELD = ShieldConfig(mode="proximity_static", passive=False)  # the paper's DCBF (D)
STATE = MobileManipulator(RobotConfig()).forward(np.zeros(10))
FLANGE = STATE.keypoints[-1]
GAP = 0.8  # m, human to flange


def _human(speed: float, kind: int = BODY_HUMAN) -> ObstacleSet:
    q = FLANGE + np.array([GAP, 0.0, 0.0])
    v = np.array([[-speed, 0.0, 0.0]])  # towards the flange
    return ObstacleSet(q[None], q[None], v, v.copy(), np.zeros(1, dtype=int), np.full(1, kind))


def _link3_rows(agent: str, obstacles: ObstacleSet, compiled: bool) -> tuple[np.ndarray, np.ndarray]:
    mode = make_agent(agent).shield.config.mode
    filt = SafetyFilter(ShieldConfig(mode=mode), RobotConfig(), WORLD, compiled=compiled)
    rows = filt.constraints(STATE, obstacles, np.zeros(11))
    barrier = rows.barrier
    link3 = rows.rows[:, 0] == 3
    return barrier.G[link3], barrier.h[link3]


def _pairs(filt: SafetyFilter, obstacles: ObstacleSet):
    """The pairs as :meth:`SafetyFilter.__call__` builds them (lost-track margins included)."""
    pairs = pair_geometry(STATE, obstacles, np.zeros(11), filt.d_min, filt.dt, SHIELD.k_max)
    return with_margin(pairs, obstacles, filt.d_min, filt.dt, SHIELD.k_max) if obstacles.has_margin else pairs


def test_paper_d_is_the_static_human_closest_pair_mode():
    agent = make_agent("paper_d")
    assert agent.name == "paper_d"
    mode = MODES[agent.shield.config.mode]
    assert mode.pairs == "closest" and mode.barrier == "distance" and mode.margin == "none"
    assert not mode.human_velocity
    assert MODES["proximity"].human_velocity and MODES["threat"].human_velocity  # ours and the paper's D&V


@pytest.mark.parametrize("compiled", [False, True])
def test_a_walking_human_changes_paper_rows_but_not_paper_d_rows(compiled):
    expected_static = SHIELD.gamma * (GAP - WORLD.d_min)
    expected_walking = expected_static - WORLD.dt * 1.0
    _, h_paper_static = _link3_rows("paper", _human(0.0), compiled)
    _, h_paper_walking = _link3_rows("paper", _human(1.0), compiled)
    g_static, h_static = _link3_rows("paper_d", _human(0.0), compiled)
    g_walking, h_walking = _link3_rows("paper_d", _human(1.0), compiled)
    np.testing.assert_allclose(h_paper_static, expected_static, atol=1e-9)
    np.testing.assert_allclose(h_paper_walking, expected_walking, atol=1e-9)
    assert h_static.shape == h_walking.shape == (1,)  # one row per object (eq. 36 only)
    np.testing.assert_allclose(h_static, expected_static, atol=1e-9)
    np.testing.assert_allclose(h_walking, expected_static, atol=1e-9)
    np.testing.assert_array_equal(g_walking, g_static)


@pytest.mark.parametrize("compiled", [False, True])
def test_paper_d_keeps_the_other_robots_velocity(compiled):
    # Only humans are static: a robot obstacle walking at the flange keeps its drift.
    _, h = _link3_rows("paper_d", _human(1.0, kind=BODY_ROBOT), compiled)
    np.testing.assert_allclose(h, SHIELD.gamma * (GAP - WORLD.d_min) - WORLD.dt * 1.0, atol=1e-9)


@pytest.mark.parametrize("compiled", [False, True])
def test_paper_d_keeps_a_lost_tracks_margin_growth(compiled):
    # A lost human's margin grows at 2 m/s: that, not its (stale) measured velocity, is its drift.
    base = _human(1.0)
    margin, rate = 0.1, 2.0
    lost = ObstacleSet(base.c, base.d, base.vc, base.vd, base.body, base.kind, np.array([margin]), np.array([rate]))
    _, h = _link3_rows("paper_d", lost, compiled)
    np.testing.assert_allclose(h, SHIELD.gamma * (GAP - margin - WORLD.d_min) - WORLD.dt * rate, atol=1e-9)


def test_a_mode_entry_refuses_a_non_bool_human_velocity():
    from cbf_gym.modes import ShieldMode

    with pytest.raises(ValueError, match="human_velocity must be a bool"):
        ShieldMode("bad", "closest", human_velocity=0)
