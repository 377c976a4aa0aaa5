"""Passive safety (``ShieldConfig.passive``): a robot point close to a human never moves towards it.

A pincer the robot cannot escape: one human 0.2 m in front closing at 3 m/s, one 0.3 m behind closing at
1 m/s. No action keeps both DCBF rows (the platform does 1 m/s), so the QP is relaxed. Without passive rows
the relaxed answer backs away from the fast human, into the slow one; with them, no robot point within
D_min of a human moves towards it (checked on the rows' own geometry, recomputed here from the segments).
"""

from __future__ import annotations

import numpy as np
import pytest

from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import SEGMENT_ENDPOINTS, MobileManipulator, mecanum_jacobian, segment_point_jacobian
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.shield.filter import SafetyFilter

ROBOT = RobotConfig()
WORLD = WorldConfig()


def _pincer():
    state = MobileManipulator(ROBOT).forward(np.zeros(10))  # at the origin, facing +x; platform front face x = 0.4
    c = np.array([[0.6, 0.0, 0.0], [-0.7, 0.0, 0.0]])
    d = c + [0.0, 0.0, 1.6]
    v = np.array([[-3.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # both closing
    return state, ObstacleSet(c, d, v, v.copy(), np.array([0, 1]), np.full(2, BODY_HUMAN))


def _approach_speeds(state, obstacles, action):
    """Per robot segment and human: the speed at which the segment's closest point moves towards the human."""
    kp = state.keypoints
    out = []
    for seg, (a, b) in enumerate(SEGMENT_ENDPOINTS):
        for n in range(obstacles.size):
            res = segment_distance(kp[a], kp[b], obstacles.c[n], obstacles.d[n])
            if float(res.distance) >= WORLD.d_min:
                continue
            towards = (np.asarray(res.q) - np.asarray(res.p)) / float(res.distance)
            jac = segment_point_jacobian(state, np.array([seg]), np.array([float(res.s)]))[0]
            out.append(float(towards @ (jac @ action)))
    return np.array(out)


@pytest.mark.parametrize("mode", ["threat", "per_body_margin"])
def test_a_relaxed_pincer_never_drives_into_a_human_with_passive_rows(mode):
    state, obstacles = _pincer()
    nu_ref = np.zeros(11)
    plain = SafetyFilter(ShieldConfig(mode=mode, passive=False), ROBOT, WORLD)(state, obstacles, nu_ref)
    passive = SafetyFilter(ShieldConfig(mode=mode, passive=True), ROBOT, WORLD)(state, obstacles, nu_ref)
    assert plain.status == passive.status == "relaxed"
    assert _approach_speeds(state, obstacles, plain.action).max() > 0.05  # backs into the slow human
    assert _approach_speeds(state, obstacles, passive.action).max() <= 1e-6  # the QP's feasibility tolerance
    assert np.all(np.abs(passive.action) <= ROBOT.action_limits + 1e-9)


def test_passive_rows_leave_a_feasible_step_alone():
    """Far from everyone (no pair within D_min) the passive shield is the plain one."""
    state = MobileManipulator(ROBOT).forward(np.zeros(10))
    c = np.array([[3.0, 0.0, 0.0]])
    obstacles = ObstacleSet(c, c + [0.0, 0.0, 1.6], np.array([[-1.0, 0, 0]]), np.array([[-1.0, 0, 0]]),
                            np.array([0]), np.array([BODY_HUMAN]))
    nu_ref = np.linspace(-1, 1, 11) * ROBOT.action_limits
    a = SafetyFilter(ShieldConfig(mode="threat", passive=False), ROBOT, WORLD)(state, obstacles, nu_ref)
    b = SafetyFilter(ShieldConfig(mode="threat", passive=True), ROBOT, WORLD)(state, obstacles, nu_ref)
    np.testing.assert_array_equal(a.action, b.action)


def _shin_at_the_front_right_corner(sweep: float):
    """A shin 0.1 m in front of the platform's front face, 0.1 m inside its right side (y = -0.3), moving
    towards -y at ``sweep`` m/s; the platform at the origin facing +x."""
    state = MobileManipulator(ROBOT).forward(np.zeros(10))
    c = np.array([[0.5, -0.2, 0.0]])
    v = np.array([[0.0, -sweep, 0.0]])
    return state, ObstacleSet(c, c + [0.0, 0.0, 0.5], v, v.copy(), np.array([0]), np.array([BODY_HUMAN]))


@pytest.mark.parametrize("sweep, strafe_allowed", [(3.0, False), (0.0, True)])
def test_a_limb_that_can_reach_a_side_face_within_the_step_closes_that_face(sweep, strafe_allowed):
    """The pair's normal is the front face's (x): strafing towards -y is tangent to it. A shin sweeping at
    3 m/s reaches the right face within the 0.1 s step (the swinging feet of the robot-caused contacts of
    docs/safety.md), so the never-relaxed rows forbid any platform point moving out through it; a standing
    shin 0.1 m short of that face's plane leaves the strafe to the other rows. Backing away and the safe
    stop meet the rows either way, and the shield's answer keeps them."""
    state, obstacles = _shin_at_the_front_right_corner(sweep)
    twist_to_wheels = np.linalg.pinv(mecanum_jacobian(ROBOT))
    strafe, back = np.zeros(11), np.zeros(11)
    strafe[:4] = twist_to_wheels @ np.array([0.0, -0.5, 0.0])
    back[:4] = twist_to_wheels @ np.array([-0.5, 0.0, 0.0])
    shield = SafetyFilter(ShieldConfig(mode="per_body_margin", passive=True), ROBOT, WORLD)
    hard = shield.constraints(state, obstacles, strafe).hard
    assert bool(np.all(hard.G @ strafe <= 1e-12)) == strafe_allowed
    for action in (back, np.zeros(11), shield(state, obstacles, strafe).action):
        assert np.all(hard.G @ action <= 1e-9)
