"""Reactive humans (envs/crowd.py): navground pedestrians who see the robots or not, and
HuNavSim's behaviours towards them, on hand-built scenes. Headless, no PyBullet.

Every scene has one robot standing at the origin, heading +x (its front point 1.1 m ahead is (1.1, 0)), and
humans at a fixed desired speed. Distances are centre to centre in the floor plane; a human sees the robot as
the platform's circumscribed disc, 0.5 m (half the 0.8 x 0.6 m diagonal), and is a disc of 0.3 m itself, so
a human who avoids the robot keeps their centres at least 0.8 m apart.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("navground")

from navground import core  # noqa: E402

from cbf_gym.config import WorldConfig  # noqa: E402
from cbf_gym.overrides import parse_overrides  # noqa: E402
from envs.crowd import PeopleConfig, ReactiveCrowd, desired_speeds, visible_humans  # noqa: E402
from tests.oracles import fan_approach  # noqa: E402

ROBOT = np.array([[0.0, 0.0, 0.0]])  # standing at the origin, heading +x
STILL = np.zeros((1, 2))
RADII = 0.3 + 0.5  # human disc + the platform's circumscribed disc (m)
PEOPLE = PeopleConfig()


def reactive(**fields) -> WorldConfig:
    return WorldConfig(human_motion="reactive", **fields)


def walk(world: WorldConfig, starts, goals, steps: int, robots=ROBOT, robot_velocities=STILL, seed: int = 0,
         arm_points=None):
    """(positions, velocities, headings, reacting) over ``steps``, each (steps + 1, N, ...), index 0 the start;
    reacting[t] is what the step that led to t decided."""
    crowd = ReactiveCrowd(world, starts, seed, targets=goals)
    states = [crowd.state()]
    for _ in range(steps):
        states.append(crowd.step(robots, robot_velocities, arm_points=arm_points))
    return tuple(np.array([getattr(s, name) for s in states]) for name in ("position", "velocity", "heading",
                                                                             "reacting"))


def norms(xy: np.ndarray) -> np.ndarray:
    return np.hypot(xy[..., 0], xy[..., 1])


# --------------------------------------------------------------------------- seeing the robot or not

def test_an_hl_human_walking_head_on_passes_a_standing_robot_only_when_it_sees_it():
    # Tried on bare navground before the crowd existed: HL at 1.3 m/s straight at the robot's centre passed it at
    # 0.07 m hidden, 0.80 m shown.
    for visibility, check in ((0.0, lambda d: d < 0.1), (1.0, lambda d: d >= RADII - 0.01)):
        positions, *_ = walk(reactive(robot_visibility=visibility, human_speed=1.3), [[-6.0, 0.0]], [[6.0, 0.0]], 120)
        closest = norms(positions[:, 0]).min()
        assert check(closest), (visibility, closest)
        assert positions[:, 0, 0].max() > 4.0  # it got past either way


@pytest.mark.parametrize("model", WorldConfig.HUMAN_MODELS)
def test_every_model_walks_through_a_hidden_robot_and_round_a_shown_one(model):
    # 5 cm off the line (ORCA and the social force stall when exactly head-on at a standing obstacle).
    hidden, *_ = walk(reactive(human_model=model, robot_visibility=0.0, human_speed=1.3), [[-6.0, 0.05]],
                      [[6.0, 0.05]], 120)
    shown, *_ = walk(reactive(human_model=model, robot_visibility=1.0, human_speed=1.3), [[-6.0, 0.05]],
                     [[6.0, 0.05]], 120)
    assert norms(hidden[:, 0]).min() < 0.1
    if model == "social_force":  # soft forces: it gives way, but its disc enters the robot's
        assert norms(shown[:, 0]).min() > 0.3
    else:
        assert norms(shown[:, 0]).min() >= RADII - 0.01
    assert shown[:, 0, 0].max() > 4.0


def test_the_visibility_share_picks_a_nested_seeded_subset():
    for n in (1, 3, 8, 16):
        previous = np.zeros(n, dtype=bool)
        for share in np.linspace(0.0, 1.0, 11):
            sees = visible_humans(share, n, seed=4)
            assert sees.sum() == math.floor(share * n + 0.5)
            assert np.all(sees[previous])  # a larger share only adds seers
            previous = sees
    assert np.array_equal(visible_humans(0.5, 8, 4), visible_humans(0.5, 8, 4))
    assert len({tuple(visible_humans(0.5, 8, seed)) for seed in range(20)}) > 1


def test_every_behaviour_but_regular_sees_the_robot_whatever_the_share():
    world = reactive(robot_visibility=0.0, human_behaviour="impassive:1,surprised:1,scared:1,curious:1,"
                                                          "threatening:1,regular")
    crowd = ReactiveCrowd(world, np.arange(14.0).reshape(7, 2), seed=0)
    assert crowd.behaviours == ("impassive", "surprised", "scared", "curious", "threatening", "regular", "regular")
    assert crowd.sees_robots.tolist() == [True] * 5 + [False] * 2


def test_an_impassive_human_sees_the_robot_as_a_static_obstacle():
    # Its command is navground's with the robot as a static disc where it stands, ignoring the robot's velocity.
    world = reactive(human_behaviour="impassive", robot_visibility=0.0, human_speed=1.3)
    crowd = ReactiveCrowd(world, [[-2.0, 0.1]], seed=0, targets=[[6.0, 0.1]], headings=[0.0])
    moving = np.array([[-1.0, 0.0]])
    got = crowd.step(ROBOT, moving).velocity[0]
    oracle = core.Behavior.make_type("HL")
    oracle.kinematics = core.Kinematics.make_type("Omni")
    oracle.kinematics.max_speed = PEOPLE.threatening_speed
    oracle.radius, oracle.optimal_speed = 0.3, 1.3
    oracle.position, oracle.velocity, oracle.orientation = (-2.0, 0.1), (0.0, 0.0), 0.0
    oracle.target = core.Target.Point((6.0, 0.1), PEOPLE.target_tolerance)
    oracle.environment_state.static_obstacles = [core.Disc((0.0, 0.0), 0.5)]
    assert np.allclose(got, oracle.compute_cmd(0.1, core.Frame.absolute).velocity, atol=1e-6)
    positions, *_ = walk(world, [[-6.0, 0.05]], [[6.0, 0.05]], 120)
    assert norms(positions[:, 0]).min() >= RADII - 0.01


def test_the_arm_is_seen_as_discs_moving_with_the_platform():
    # Walking along y = 1: 1 m from the platform's centre, clear of its disc, but through an arm point at (0, 1).
    world = reactive(robot_visibility=1.0, human_speed=1.3)
    without, *_ = walk(world, [[-6.0, 1.0]], [[6.0, 1.0]], 120)
    with_arm, *_ = walk(world, [[-6.0, 1.0]], [[6.0, 1.0]], 120, arm_points=[[[0.0, 1.0]]])
    arm = np.array([0.0, 1.0])
    assert norms(without[:, 0] - arm).min() < 0.1
    assert norms(with_arm[:, 0] - arm).min() >= 0.3 + 0.07 - 0.01  # human disc + RobotConfig.arm_link_radius


# --------------------------------------------------------------------------- HuNavSim's behaviours

def test_a_surprised_human_stops_within_4_m_and_faces_the_robot():
    for start, goal in (((-6.0, 0.5), (6.0, 0.5)), ((-3.0, -5.0), (-3.0, 5.0))):  # towards it; across its front
        positions, velocities, headings, reacting = walk(reactive(human_behaviour="surprised", human_speed=1.3),
                                                         [start], [goal], 60)
        distance, speed = norms(positions[:, 0]), norms(velocities[:, 0])
        first = int(np.argmax(reacting[:, 0]))
        assert first > 0 and distance[first - 1] <= PEOPLE.surprised_distance < distance[first - 2]
        assert np.all(speed[first - 2::-1][:5] > 1.2)  # walked at its speed up to there
        assert np.all(speed[first:] == 0.0) and np.all(positions[first:, 0] == positions[first, 0])
        bearing = math.atan2(-positions[-1, 0, 1], -positions[-1, 0, 0])
        assert abs(math.remainder(headings[-1, 0] - bearing, 2 * math.pi)) < 1e-6
        turns = np.abs(np.remainder(np.diff(headings[first - 1:, 0]) + math.pi, 2 * math.pi) - math.pi)
        assert np.all(turns <= PEOPLE.look_rate * 0.1 + 1e-9)  # turning at up to pi rad/s


def test_a_scared_human_within_3_m_walks_at_most_06_m_s_and_never_nearer():
    # Its target lies straight behind the robot: it slides round it instead.
    positions, velocities, _, reacting = walk(reactive(human_behaviour="scared", human_speed=1.3), [[-5.0, 0.3]],
                                              [[5.0, 0.3]], 400)
    distance, speed = norms(positions[:, 0]), norms(velocities[:, 0])
    scared = reacting[1:, 0]
    assert scared.sum() > 50
    assert np.all(distance[:-1][scared] <= PEOPLE.scared_distance)  # it reacts within 3 m only
    assert np.all(speed[1:][scared] <= PEOPLE.scared_speed + 1e-9)
    assert np.all(np.diff(distance)[scared] >= -1e-9)
    assert distance.min() > PEOPLE.scared_distance - 1.3 * 0.1 - 1e-9  # one step at its speed from 3 m, no nearer
    assert positions[-1, 0, 0] > 1.0  # and it got round


def test_a_curious_human_approaches_and_stops_15_m_from_a_standing_robot():
    positions, velocities, headings, reacting = walk(reactive(human_behaviour="curious", human_speed=1.3),
                                                     [[-6.0, 2.0]], [[6.0, 2.0]], 300)
    distance, speed = norms(positions[:, 0]), norms(velocities[:, 0])
    assert reacting[1:, 0].all()  # within 10 m from the start
    assert distance[-1] == pytest.approx(PEOPLE.curious_stop_distance, abs=0.05) and speed[-1] == 0.0
    peak = int(np.argmax(speed))
    assert speed[peak] <= 1.3 * distance[0] / PEOPLE.curious_distance + 0.01  # its speed times d / 10 m
    assert np.all(np.diff(speed[peak:]) <= 1e-9)  # slower as it nears
    assert abs(math.remainder(headings[-1, 0] - math.atan2(-positions[-1, 0, 1], -positions[-1, 0, 0]),
                              2 * math.pi)) < 1e-6


def test_a_threatening_human_within_4_m_runs_at_2_m_s_to_the_point_1_1_m_in_front_of_the_robot():
    front = np.array([PEOPLE.threatening_front, 0.0])
    for start in ((3.0, 2.0), (-3.0, 1.0)):  # ahead of the robot; behind it (round it)
        positions, velocities, headings, reacting = walk(reactive(human_behaviour="threatening", human_speed=1.0),
                                                         [start], [[6.0, 6.0]], 80)
        speed = norms(velocities[:, 0])
        assert reacting[1:, 0].all()
        assert speed.max() == pytest.approx(PEOPLE.threatening_speed, abs=0.01)  # not its own 1.0 m/s
        assert norms(positions[-1, 0] - front) < 0.06 and speed[-1] < PEOPLE.standing_speed
        assert headings[-1, 0] == pytest.approx(math.pi, abs=1e-3)  # facing the robot
        assert norms(positions[:, 0]).min() >= RADII - 0.01  # round the robot, not through it
    # Ahead of it the way is clear: straight for the point at 2 m/s once up to speed.
    positions, velocities, *_ = walk(reactive(human_behaviour="threatening"), [[3.0, 2.0]], [[6.0, 6.0]], 10)
    way = front - positions[3:-1, 0]
    v = velocities[4:, 0]
    assert np.all(np.sum(v * way, axis=1) >= 0.99 * norms(v) * norms(way))
    assert np.all(norms(v) >= 1.9)


def test_behaviours_act_only_within_their_distance():
    # 8.5-9.6 m from the robot: only the curious one (10 m) reacts.
    world = reactive(human_behaviour="surprised:1,scared:1,curious:1,threatening:1", human_speed=1.3)
    crowd = ReactiveCrowd(world, [[-6.0, 6.0], [-6.0, 7.0], [-6.0, 6.5], [-6.0, 7.5]], seed=0,
                          targets=[[8.0, 6.0], [8.0, 7.0], [8.0, 6.5], [8.0, 7.5]])
    state = crowd.step(ROBOT, STILL)
    assert state.reacting.tolist() == [False, False, True, False]


# --------------------------------------------------------------------------- seeds, speeds, targets

def test_the_same_seed_gives_the_same_crowd_and_another_seed_another():
    def run(seed):
        world = reactive(robot_visibility=0.5, human_behaviour="scared:2,regular")
        crowd = ReactiveCrowd(world, np.random.default_rng(1).uniform(-4, 4, (8, 2)), seed)
        poses, out = np.array([[2.0, -1.0, 0.5], [-2.0, 2.0, -1.0]]), []
        for t in range(150):
            poses[:, :2] += 0.05 * np.array([[1.0, 0.3], [-0.2, -1.0]])
            out.append(crowd.step(poses, np.array([[0.5, 0.15], [-0.1, -0.5]])).position)
        return np.array(out), crowd.speeds

    (a, speeds_a), (b, speeds_b), (c, speeds_c) = run(7), run(7), run(8)
    assert np.array_equal(a, b) and np.array_equal(speeds_a, speeds_b)
    assert not np.array_equal(a, c) and not np.array_equal(speeds_a, speeds_c)


def test_desired_speeds_are_drawn_from_n_1_34_0_26_clipped_or_fixed():
    speeds = desired_speeds(reactive(), 4000, seed=0)
    assert speeds.min() >= 0.5 and speeds.max() <= 2.0 and speeds.max() > 1.9
    assert speeds.mean() == pytest.approx(1.34, abs=0.02) and speeds.std() == pytest.approx(0.26, abs=0.02)
    assert np.all(desired_speeds(reactive(human_speed=0.9), 5, seed=0) == 0.9)
    assert np.array_equal(desired_speeds(reactive(), 3, seed=2), desired_speeds(reactive(), 8, seed=2)[:3])


def test_a_human_at_its_target_walks_to_a_new_one_in_the_scene():
    world = reactive(human_speed=1.5)
    crowd = ReactiveCrowd(world, [[0.0, 0.0]], seed=3, targets=[[2.0, 0.0]], bounds=((-3.0, -3.0), (3.0, 3.0)))
    seen = [crowd.targets[0]]
    for _ in range(200):
        before = crowd.targets[0]
        position = crowd.step(np.zeros((0, 3)), np.zeros((0, 2))).position[0]
        if not np.array_equal(crowd.targets[0], before):
            assert norms(position - before) <= PEOPLE.target_tolerance
            assert norms(crowd.targets[0] - position) >= PEOPLE.min_target_distance
            seen.append(crowd.targets[0])
    assert len(seen) >= 4
    assert np.all(np.abs(np.array(seen[1:])) <= 3.0 - PEOPLE.target_margin)


def test_the_heading_follows_the_velocity_and_the_distance_walked_integrates_the_speed():
    world = reactive(human_speed=1.2, robot_visibility=1.0)
    crowd = ReactiveCrowd(world, [[-4.0, 0.2], [3.0, 3.0]], seed=5)
    walked = np.zeros(2)
    for _ in range(50):
        s = crowd.step(ROBOT, STILL)
        walked += norms(s.velocity) * world.dt
        moving = norms(s.velocity) >= PEOPLE.standing_speed
        assert np.allclose(s.heading[moving], np.arctan2(s.velocity[moving, 1], s.velocity[moving, 0]))
    assert np.allclose(s.distance, walked)
    assert ReactiveCrowd(world, np.zeros((0, 2)), seed=0).step(ROBOT, STILL).position.shape == (0, 2)


# --------------------------------------------------------------------------- the level of detail

class _Logged:
    """A navground behaviour that logs every ``compute_cmd`` (the step, the human, the period it was asked for)."""

    def __init__(self, behaviour, log: list, k: int, clock: list) -> None:
        object.__setattr__(self, "_parts", (behaviour, log, k, clock))

    def __getattr__(self, name):
        return getattr(self._parts[0], name)

    def __setattr__(self, name, value):
        setattr(self._parts[0], name, value)

    def compute_cmd(self, dt, frame):
        behaviour, log, k, clock = self._parts
        log.append((clock[0], k, dt))
        return behaviour.compute_cmd(dt, frame)


def logged(crowd: ReactiveCrowd) -> tuple[list, list]:
    log, clock = [], [0]
    crowd._behaviour_objects = [_Logged(b, log, k, clock) for k, b in enumerate(crowd._behaviour_objects)]
    return log, clock


def test_with_every_human_near_a_robot_the_level_of_detail_changes_nothing():
    def run(period):
        world = reactive(robot_visibility=0.5, human_behaviour="scared:2,curious:1,regular", far_human_period=period,
                         far_human_distance=50.0)
        crowd = ReactiveCrowd(world, np.random.default_rng(1).uniform(-4, 4, (8, 2)), seed=3)
        poses, out = np.array([[2.0, -1.0, 0.5], [-2.0, 2.0, -1.0]]), []
        for _ in range(120):
            poses[:, :2] += 0.05 * np.array([[1.0, 0.3], [-0.2, -1.0]])
            s = crowd.step(poses, np.array([[0.5, 0.15], [-0.1, -0.5]]))
            out.append(np.concatenate([s.position, s.velocity, s.heading[:, None]], axis=1))
        return np.array(out)

    assert np.array_equal(run(1), run(5))


def test_a_far_human_runs_its_behaviour_once_per_period_and_holds_the_command():
    period, steps, n = 4, 60, 6
    world = reactive(human_speed=1.2, far_human_period=period, robot_visibility=1.0)
    crowd = ReactiveCrowd(world, np.random.default_rng(2).uniform(-3, 3, (n, 2)), seed=4)
    log, clock = logged(crowd)
    far_robot, still = np.array([[40.0, 0.0, 0.0]]), np.zeros((1, 2))
    states, draws = [crowd.state()], set()
    for t in range(steps):
        clock[0] = t
        targets = crowd.targets
        states.append(crowd.step(far_robot, still))
        draws |= {(t, k) for k in np.flatnonzero(np.any(crowd.targets != targets, axis=1))}
    for k in range(n):
        expected, due = {}, 0  # the steps it runs its behaviour at -> the steps it holds the command
        for t in range(steps):
            if t >= due:
                expected[t] = 1 + k % period if t == 0 else period
                due = t + expected[t]
            if (t, k) in draws:  # a new target: it runs again the next step
                due = t + 1
        ran = {step: dt for step, human, dt in log if human == k}
        assert set(ran) == set(expected), k
        assert all(ran[t] == pytest.approx(expected[t] * world.dt) for t in ran)
        velocity = np.array([s.velocity[k] for s in states[1:]])
        for t in range(1, steps):
            if t not in ran:  # the command held: the same velocity, the position moved by it
                assert np.array_equal(velocity[t], velocity[t - 1])
                assert np.allclose(states[t + 1].position[k] - states[t].position[k], velocity[t] * world.dt,
                                   atol=1e-12)
    assert draws and len(log) < 0.4 * n * steps  # new targets were drawn; about a period's share of the steps


@pytest.mark.parametrize("period", [1, 4])
def test_each_step_the_others_see_every_human_where_it_is_and_as_it_moves(period):
    # The neighbours' velocities are set only where they changed (a held command keeps its velocity): at
    # every step navground gets each human's position and velocity as they are (in its float32).
    world = reactive(human_speed=1.2, far_human_period=period, far_human_distance=3.0, robot_visibility=1.0)
    crowd = ReactiveCrowd(world, np.random.default_rng(5).uniform(-4, 4, (7, 2)), seed=2)
    robot = np.array([[0.0, 0.0, 0.0]])
    held = 0
    for t in range(80):
        robot[0, 0] = -6.0 + 0.15 * t  # walks through the crowd: humans go from far to near and back
        before = crowd.state()
        after = crowd.step(robot, np.array([[1.5, 0.0]]))
        held += int(np.sum(np.all(after.velocity == before.velocity, axis=1) & np.any(after.velocity != 0, axis=1)))
        for k, neighbour in enumerate(crowd._human_neighbours):  # set at the step's start, from `before`
            assert np.array_equal(np.asarray(neighbour.velocity), before.velocity[k].astype(np.float32)), (t, k)
            assert np.array_equal(np.asarray(neighbour.position), before.position[k].astype(np.float32)), (t, k)
    assert held > 0 or period == 1  # with the level of detail, commands were held (the skipped updates ran)


def test_a_far_human_runs_its_behaviour_every_step_once_it_comes_within_the_distance():
    world = reactive(human_speed=1.0, far_human_period=10, far_human_distance=4.0, robot_visibility=1.0)
    crowd = ReactiveCrowd(world, [[-12.0, 0.3]], seed=0, targets=[[12.0, 0.3]], bounds=((-14, -5), (14, 5)))
    log, clock = logged(crowd)
    robot = np.array([[0.0, 0.0, 0.0]])
    near_steps = []
    for t in range(150):
        clock[0] = t
        if norms(crowd.state().position[0] - robot[0, :2]) <= 4.0:
            near_steps.append(t)
        crowd.step(robot, STILL)
    ran = {step: dt for step, _, dt in log}
    assert len(near_steps) > 20 and set(near_steps) <= set(ran)
    assert all(ran[t] == pytest.approx(world.dt) for t in near_steps)
    far_steps = set(range(150)) - set(near_steps)
    assert len(set(ran) & far_steps) < 0.2 * len(far_steps)  # while far, once per 10 steps


# --------------------------------------------------------------------------- HL's neighbours within reach

def free_distances(behaviour, position, speed, neighbours) -> np.ndarray:
    """navground's own free distance of an HL human at ``position`` walking at ``speed``, all round it (the
    headings -pi + i 2 pi / resolution)."""
    behaviour.position = position
    behaviour.environment_state.neighbors = neighbours
    return np.asarray(behaviour.get_collision_distance(False, speed))


def command(behaviour, position, neighbours) -> np.ndarray:
    """HL's command for a human at ``position`` among ``neighbours``, from rest."""
    behaviour.position = position
    behaviour.environment_state.neighbors = neighbours
    behaviour.actuated_twist = core.Twist2((0.0, 0.0), 0.0, core.Frame.absolute)
    return np.asarray(behaviour.compute_cmd(0.1, core.Frame.absolute).velocity)


def reach_scene(seed: int):
    """A random generator, six HL humans and the standing robot (the neighbour arrays built by a first step),
    and the headings navground's free distances sample (the sector round the orientation, 0: resolution + 1)."""
    rng = np.random.default_rng(seed)
    crowd = ReactiveCrowd(reactive(), rng.uniform(-3, 3, (6, 2)), seed=1, bounds=((-40, -40), (40, 40)))
    crowd.step(ROBOT, STILL)
    b = crowd._behaviour_objects[0]
    return rng, crowd, -b.aperture + np.arange(b.resolution + 1) * (2 * b.aperture / b.resolution)


def placed_walker(crowd, rng, k: int, headings):
    """Human k placed 3-20 m from its target any way round: its position, the way to its target (rad) and which
    of ``headings`` HL tries (within 1.6 rad of that way)."""
    position = crowd.targets[k] + rng.uniform(3.0, 20.0) * np.array([math.cos(a := rng.uniform(-3, 3)),
                                                                    math.sin(a)])
    to_goal = crowd.targets[k] - position
    way = math.atan2(to_goal[1], to_goal[0])
    return position, way, np.abs((headings - way + math.pi) % (2 * math.pi) - math.pi) < 1.6


def test_hl_walks_the_same_without_the_neighbours_out_of_its_reach():
    # Neighbours placed about the reach, s g = H c (1 + u) with u in [-0.05, 0.05] (c the fastest the gap can close
    # over the headings HL tries, within 1.6 rad of the way to the target), moving any way or straight at the
    # human, some in front and some behind: HL's command and navground's free distances along the headings it
    # tries are the same bit for bit with every neighbour and with those ReactiveCrowd._reachable keeps. One
    # coming straight at the human along a heading in the cone, just inside the reach, is met within the
    # horizon there (the reach is tight); one whose gap cannot close is left out at any distance; some inside that
    # reach are left out as they cannot be met along any heading in the cone (kernels.crowd._may_meet).
    rng, crowd, headings = reach_scene(4)
    horizon, cone = crowd._horizon, 1.6
    behaviours = crowd._behaviour_objects
    dropped = tight = never = sideways = 0
    for trial in range(80):
        points, velocities, neighbours = np.zeros((7, 2)), np.zeros((7, 2)), []
        k = trial % 6
        s = float(crowd.speeds[k])
        points[k], way, tried = placed_walker(crowd, rng, k, headings)
        in_cone = headings[tried]
        u = rng.uniform(-0.05, 0.05, 7)
        for j in range(7):
            if j == k:
                continue
            straight = j % 2 == 1
            bearing = rng.choice(in_cone) if straight else rng.uniform(-math.pi, math.pi)
            e = np.array([math.cos(bearing), math.sin(bearing)])
            speed = rng.uniform(0.0, 2.0)
            velocity = -speed * e if straight else speed * np.array([math.cos(b := rng.uniform(-3, 3)), math.sin(b)])
            off = abs((bearing - way + math.pi) % (2 * math.pi) - math.pi)  # angle from the way to the goal
            nearest = 1.0 if off <= cone else math.cos(off - cone)
            closing = s * nearest - e @ velocity
            gap = horizon * (1 + u[j]) * closing / s if closing > 0.05 else rng.uniform(1.0, 12.0)
            radius = crowd._objects[j].radius
            points[j] = points[k] + (gap + crowd.world.human_radius + radius) * e
            velocities[j] = velocity
            neighbours.append((j, core.Neighbor(points[j], radius, velocity, 0), straight, closing, bearing))
        reach = crowd._reachable(points[:6], velocities[:6], points[6:], velocities[6:])[0][k]
        behaviour = behaviours[k]
        every, kept = [nb for _, nb, *_ in neighbours], [nb for j, nb, *_ in neighbours if reach[j]]
        assert np.array_equal(command(behaviour, points[k], every), command(behaviour, points[k], kept)), trial
        assert np.array_equal(free_distances(behaviour, points[k], s, every)[tried],
                              free_distances(behaviour, points[k], s, kept)[tried]), trial
        for j, nb, straight, closing, bearing in neighbours:
            dropped += int(not reach[j])
            if closing <= 0.05:
                never += int(not reach[j])
            elif not straight and u[j] < -0.01:
                sideways += int(not reach[j])
            elif straight and u[j] < -0.01:
                assert reach[j]
                alone = free_distances(behaviour, points[k], s, [nb])
                assert alone[np.argmin(np.abs(headings - bearing))] < horizon
                tight += 1
    assert dropped > 100 and tight > 50 and never > 15 and sideways > 10


def test_hl_walks_the_same_without_the_neighbours_it_cannot_meet_along_a_heading_it_tries():
    # Neighbours placed about the fan's bound: moving any way, at the distance along a random bearing where their
    # closest approach to the human walking within H / s along a heading in the cone is the touching distance plus
    # u in [-5, 5] cm, over the headings HL tries (navground's bound) or over the whole cone (the kernel's).
    # HL's command and free distances are the same bit for bit with every neighbour and with those kept; a
    # neighbour HL's headings meet by more than 1 cm is kept and met there; most of those the cone misses by
    # more than 3 cm are left out (the bound is tight).
    rng, crowd, headings = reach_scene(8)
    horizon, cone = crowd._horizon, 1.6
    behaviours = crowd._behaviour_objects
    kept_met = tight = loose = 0
    for trial in range(120):
        points, velocities, neighbours = np.zeros((7, 2)), np.zeros((7, 2)), []
        k = trial % 6
        s = float(crowd.speeds[k])
        points[k], way, tried = placed_walker(crowd, rng, k, headings)
        fan = headings[tried] if trial % 2 else way + np.linspace(-cone, cone, 1601)
        duration = horizon / s
        for j in range(7):
            if j == k:
                continue
            touching = crowd._object_margin[j]
            bearing, u = rng.uniform(-math.pi, math.pi), rng.uniform(-0.05, 0.05)
            e = np.array([math.cos(bearing), math.sin(bearing)])
            velocity = rng.uniform(0.0, 2.0) * np.array([math.cos(c := rng.uniform(-3, 3)), math.sin(c)])
            near, far = touching + crowd._stopping[k] + 0.05, touching + (s + 2.0) * duration + 1.0
            if fan_approach(near * e, velocity, s, duration, fan) > touching + u:
                continue  # not met even at the stopping gap: no bound along this bearing
            for _ in range(50):  # the distance at which the closest approach is touching + u
                mid = (near + far) / 2
                near, far = (mid, far) if fan_approach(mid * e, velocity, s, duration, fan) <= touching + u else (
                    near, mid)
            points[j], velocities[j] = points[k] + near * e, velocity
            neighbours.append((j, core.Neighbor(points[j], crowd._objects[j].radius, velocity, 0), u))
        reach = crowd._reachable(points[:6], velocities[:6], points[6:], velocities[6:])[0][k]
        behaviour = behaviours[k]
        every, kept = [nb for _, nb, _ in neighbours], [nb for j, nb, _ in neighbours if reach[j]]
        assert np.array_equal(command(behaviour, points[k], every), command(behaviour, points[k], kept)), trial
        assert np.array_equal(free_distances(behaviour, points[k], s, every)[tried],
                              free_distances(behaviour, points[k], s, kept)[tried]), trial
        for j, nb, u in neighbours:
            if trial % 2 and u < -0.01:  # met along a heading HL tries
                assert reach[j], trial
                assert free_distances(behaviour, points[k], s, [nb])[tried].min() < horizon
                kept_met += 1
            elif not trial % 2 and u > 0.03:
                tight += int(not reach[j])
                loose += int(reach[j])
    assert kept_met > 80 and tight > 30 and loose < tight / 4


def test_the_cut_changes_no_crowd_and_drops_most_far_neighbours():
    # The same crowd bit for bit with HL given every neighbour and only those within reach: humans near and far
    # from two moving robots, some seeing them as moving neighbours, some as static discs, some not at all.
    def run(cut):
        world = reactive(robot_visibility=0.5, human_behaviour="impassive:3,scared:1,regular")
        rng = np.random.default_rng(2)
        starts = np.concatenate([rng.uniform(-4, 4, (8, 2)), rng.uniform(-4, 4, (8, 2)) + (20.0, 0.0)])
        crowd = ReactiveCrowd(world, starts, seed=5, bounds=((-6, -6), (26, 6)))
        crowd._cut = cut
        kept, every = [0], [0]
        reachable = crowd._reachable

        def counted(*args):
            out = reachable(*args)
            every[0] += out[0].size - len(out[0])  # each human and the others
            kept[0] += int(out[0].sum())
            return out

        crowd._reachable = counted
        poses, out = np.array([[2.0, -1.0, 0.5], [-2.0, 2.0, -1.0]]), []
        arm = np.zeros((2, 2, 2))
        for _ in range(150):
            poses[:, :2] += 0.05 * np.array([[1.0, 0.3], [-0.2, -1.0]])
            arm[:] = poses[:, None, :2] + np.array([[0.4, 0.0], [0.7, 0.1]])
            s = crowd.step(poses, np.array([[0.5, 0.15], [-0.1, -0.5]]), arm_points=arm)
            out.append(np.concatenate([s.position, s.velocity, s.heading[:, None], s.reacting[:, None]], axis=1))
        return np.array(out), kept[0] / max(every[0], 1)

    (with_cut, share), (without, _) = run(True), run(False)
    assert np.array_equal(with_cut.view(np.int64), without.view(np.int64))
    assert share < 0.6  # the far group and the near one out of each other's reach (most of the time)


def test_hl_humans_walk_the_same_whether_navground_is_told_their_velocity_or_not():
    # The crowd leaves an HL human's own velocity unset (HL relaxes from its last command): the same crowd bit
    # for bit as when it is set each step, with scared humans (whose velocity is not their command) and held
    # commands (the level of detail).
    def run(set_velocity):
        world = reactive(robot_visibility=0.5, human_behaviour="scared:3,impassive:2,regular", far_human_period=3,
                         far_human_distance=4.0)
        crowd = ReactiveCrowd(world, np.random.default_rng(7).uniform(-5, 5, (10, 2)), seed=4)
        crowd._set_velocity = set_velocity
        poses, out = np.array([[-3.0, 0.0, 0.0]]), []
        for _ in range(150):
            poses[0, 0] += 0.04
            s = crowd.step(poses, np.array([[0.4, 0.0]]))
            out.append(np.concatenate([s.position, s.velocity, s.heading[:, None]], axis=1))
        return np.array(out)

    assert np.array_equal(run(False).view(np.int64), run(True).view(np.int64))

# --------------------------------------------------------------------------- options

@pytest.mark.parametrize("fields, field", [
    (dict(human_behaviour="polite"), "human_behaviour"),
    (dict(human_behaviour="regular,threatening:1"), "human_behaviour"),
    (dict(human_behaviour="threatening:0,regular"), "human_behaviour"),
    (dict(human_behaviour=""), "human_behaviour"),
    (dict(human_model="boids"), "human_model"),
    (dict(human_motion="replayed"), "human_motion"),
    (dict(robot_visibility=1.2), "robot_visibility"),
    (dict(robot_visibility=-0.1), "robot_visibility"),
    (dict(human_speed=-1.0), "human_speed"),
    (dict(human_speed_mean=-1.34), "human_speed_mean"),
    (dict(human_speed_std=-0.1), "human_speed_std"),
    (dict(human_speed_range=(-0.5, 2.0)), "human_speed_range"),
    (dict(human_speed_range=(2.0, 0.5)), "human_speed_range"),
    (dict(human_radius=0.0), "human_radius"),
    (dict(far_human_period=0), "far_human_period"),
    (dict(far_human_period=2.5), "far_human_period"),
    (dict(far_human_period=True), "far_human_period"),
    (dict(far_human_distance=0.0), "far_human_distance"),
    (dict(far_human_distance=math.inf), "far_human_distance"),
])
def test_invalid_options_raise_value_errors_naming_the_field(fields, field):
    with pytest.raises(ValueError, match=f"^{field}="):
        WorldConfig(**fields)


def test_unknown_names_are_listed():
    with pytest.raises(ValueError, match="known behaviours: regular, impassive, surprised, scared, curious, "
                                         "threatening"):
        WorldConfig(human_behaviour="polite")
    with pytest.raises(ValueError, match="known models: hl, orca, hrvo, social_force"):
        WorldConfig(human_model="boids")


def test_a_mix_names_the_first_humans_and_the_rest():
    assert WorldConfig(human_behaviour="threatening:1,regular").human_behaviours(3) == (
        "threatening", "regular", "regular")
    assert WorldConfig(human_behaviour="scared").human_behaviours(2) == ("scared", "scared")
    assert WorldConfig(human_behaviour="curious:2,surprised:1").human_behaviours(5) == (
        "curious", "curious", "surprised", "regular", "regular")
    assert WorldConfig(human_behaviour="threatening:3,impassive").human_behaviours(2) == (
        "threatening", "threatening")  # cut at the scenario's humans
    assert WorldConfig().human_behaviours(0) == ()


def test_the_options_are_set_through_set_and_default_to_todays_scripted_humans():
    world = parse_overrides(["world.human_motion=reactive", "world.human_model=orca",
                             "world.human_behaviour=threatening:1,regular", "world.robot_visibility=0.5",
                             "world.human_speed_range=0.6,1.8", "world.human_speed=none"]).apply("world")
    assert (world.human_motion, world.human_model, world.human_behaviour, world.robot_visibility) == (
        "reactive", "orca", "threatening:1,regular", 0.5)
    assert world.human_speed_range == (0.6, 1.8) and world.human_speed is None
    with pytest.raises(ValueError, match="robot_visibility"):
        parse_overrides(["world.robot_visibility=2"])
    default = WorldConfig()
    assert (default.human_motion, default.human_behaviour, default.robot_visibility) == ("scripted", "regular", 0.0)
