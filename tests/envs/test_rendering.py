"""Cameras, projection and overlays, checked against PyBullet's own segmentation mask (envs/rendering.py,
envs/overlays.py); frames are deterministic; bad camera and size arguments raise."""

from __future__ import annotations

import numpy as np
import pytest

from cbf_gym.config import WorldConfig
from envs.mobile_cbf_v0 import parallel_env
from envs.overlays import Marker, Overlay, Polyline, draw_overlay, shield_overlay, threat_color
from envs.rendering import Camera, capture, parse_camera, parse_size, project

SHORT = WorldConfig(max_steps=20)
CAMERAS = ["fixed", "top", "follow:0", "follow:1"]
SIZE = (160, 120)


@pytest.fixture(scope="module")
def world():
    """The paper scenario a few steps in (humans mid-stride, robots standing), bodies posed."""
    env = parallel_env(world_config=SHORT, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(7):
        env.step({a: np.zeros(11) for a in env.agents})
    env.world.pose_bodies()
    yield env.world
    env.close()


def _pixel(points, shot):
    uv, front = project(points, shot.view, shot.proj, shot.size)
    assert front.all()
    return np.floor(uv).astype(int)  # pixel (column, row) containing each point


@pytest.mark.parametrize("camera", CAMERAS)
def test_projected_robot_base_is_on_the_robots_pixels(world, camera):
    shot = capture(world, camera, SIZE)
    height = world.robot_config.platform_height
    for j, body in enumerate(world.robot_bodies):
        centre = np.r_[world.states[j].q[:2], height / 2]  # the middle of the platform box
        (u, v), = _pixel(centre, shot)
        assert 0 <= u < SIZE[0] and 0 <= v < SIZE[1]
        assert shot.segmentation[v, u] == body, f"{camera}: robot {j} base projects onto body {shot.segmentation[v, u]}"


@pytest.mark.parametrize("camera", CAMERAS)
def test_projected_human_torso_is_on_the_humans_pixels(world, camera):
    shot = capture(world, camera, SIZE)
    hits = 0
    for human in world.humans:
        kp = human.keypoints()
        torso = 0.5 * (kp[0] + kp[1])  # midway between the pelvis and chest keypoints: inside the torso
        (u, v), = _pixel(torso, shot)
        if not (0 <= u < SIZE[0] and 0 <= v < SIZE[1]):
            continue  # out of this camera's view (the follow cameras)
        hits += 1
        hit = shot.segmentation[v, u]
        assert hit == human.body, f"{camera}: a human's torso projects onto body {hit}"
    assert hits >= 1


def test_top_view_is_a_map_and_follow_centres_the_robot(world):
    shot = capture(world, "top", SIZE)
    rows, cols = np.nonzero(shot.segmentation == world.robot_bodies[0])
    # robot 0 stands at (-3, -3): left of the centre and below it in a map (+x right, +y up)
    assert cols.mean() < SIZE[0] / 2 and rows.mean() > SIZE[1] / 2
    for j in range(world.n_robots):
        shot = capture(world, f"follow:{j}", SIZE)
        rows, cols = np.nonzero(shot.segmentation == world.robot_bodies[j])
        assert rows.size > 0.02 * SIZE[0] * SIZE[1]  # close up
        assert abs(cols.mean() - SIZE[0] / 2) < 0.1 * SIZE[0]  # straight ahead


def test_drawn_marker_lands_on_the_body(world):
    shot = capture(world, "fixed", SIZE)
    body = world.robot_bodies[1]
    centre = np.r_[world.states[1].q[:2], world.robot_config.platform_height / 2]
    drawn = draw_overlay(shot.rgb, Overlay(markers=(Marker(centre, (255, 0, 255), 1),)), shot.view, shot.proj)
    changed = np.argwhere((drawn != shot.rgb).any(axis=2))
    assert changed.size
    on_body = shot.segmentation[changed[:, 0], changed[:, 1]] == body
    assert on_body.mean() > 0.5


def test_overlays_show_the_shield_rows():
    from agents import make_agent

    env = parallel_env(world_config=SHORT, render_mode="rgb_array", render_size=SIZE, render_overlays=True)
    obs, infos = env.reset(seed=0)
    agent = make_agent("ours", robot_index=0)
    agent.reset(seed=0)
    for _ in range(SHORT.max_steps):  # human 0 walks towards robot 0 from 2 m: DCBF rows within a few steps
        actions = {"robot_0": agent.act(obs["robot_0"], infos["robot_0"]), "robot_1": np.zeros(11)}
        env.show_shield("robot_0", agent.last)
        frame, bare = env.render(), env.render(overlays=False)
        if agent.last.rows.shape[0]:
            break
        obs, _, _, _, infos = env.step(actions)
    result = agent.last
    env.close()
    assert result.rows.shape[0] > 0
    pairs = result.pairs
    i, n = result.rows[:, 0], result.rows[:, 1]
    np.testing.assert_allclose(np.linalg.norm(pairs.p[i, n] - pairs.q[i, n], axis=1), pairs.distance[i, n],
                               atol=1e-9)
    overlay = shield_overlay(result, "robot_0", SHORT.d_min)
    from envs.overlays import _horizon_lines

    horizon = _horizon_lines(result)  # the default shield looks ahead: the humans' predicted paths and its own
    assert len(horizon) == result.human_paths.shape[0] + 1
    assert len(overlay.polylines) == result.rows.shape[0] + 1 + len(horizon)  # a line per row, the D_min ring
    assert overlay.text[0][0].startswith(f"robot_0: {result.qp.status}")
    assert (frame != bare).any()


def test_threat_colour_runs_green_to_red():
    assert threat_color(0.0) == (0, 220, 60)
    assert threat_color(0.2) == threat_color(5.0) == (255, 0, 60)
    reds = [threat_color(k)[0] - threat_color(k)[1] for k in np.linspace(0, 0.2, 9)]
    assert reds == sorted(reds)


def _episode_frames(camera: str, seed: int) -> list[np.ndarray]:
    from shields import ParallelSafetyShield

    env = ParallelSafetyShield(parallel_env(world_config=SHORT, render_mode="rgb_array", render_size=(64, 48),
                                            render_camera=camera, render_overlays=True))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    frames = [env.unwrapped.render()]
    for _ in range(4):
        env.step({a: rng.uniform(-1, 1, 11) for a in env.agents})
        frames.append(env.unwrapped.render())
    env.close()
    return frames


@pytest.mark.parametrize("camera", ["fixed", "follow:1"])
def test_frames_are_deterministic(camera):
    first, second = _episode_frames(camera, 3), _episode_frames(camera, 3)
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    assert not all(np.array_equal(a, b) for a, b in zip(first[1:], first[:-1]))  # the scene moves


@pytest.mark.parametrize("spec", ["side", "follow", "follow:", "follow:x", "follow:-1", "top:0", "", 3])
def test_bad_camera_raises(spec):
    with pytest.raises(ValueError, match="camera"):
        parse_camera(spec)


def test_camera_robot_must_exist():
    assert parse_camera("follow:1", n_robots=2) == Camera("follow", 1)
    with pytest.raises(ValueError, match="2 robots"):
        parse_camera("follow:2", n_robots=2)
    with pytest.raises(ValueError, match="2 robots"):
        parallel_env(world_config=SHORT, render_mode="rgb_array", render_camera="follow:2")


@pytest.mark.parametrize("spec", ["640", "640x", "x480", "640x480x3", "-640x480", "640.5x480", "8x8", "5000x100",
                                  (0, 10), (640,), (True, 48), (64.0, 48), None])
def test_bad_size_raises(spec):
    with pytest.raises(ValueError, match="size"):
        parse_size(spec)


def test_size_forms():
    assert parse_size("640x480") == parse_size((640, 480)) == parse_size("640X480") == (640, 480)


def test_env_render_rejects_a_bad_camera_and_size():
    with pytest.raises(ValueError, match="size"):
        parallel_env(world_config=SHORT, render_mode="rgb_array", render_size="big")
    env = parallel_env(world_config=SHORT, render_mode="rgb_array", render_size=(32, 24))
    env.reset(seed=0)
    try:
        with pytest.raises(ValueError, match="camera"):
            env.render(camera="under")
        assert env.render(camera="top").shape == (24, 32, 3)
    finally:
        env.close()


def test_overlay_geometry_is_checked():
    with pytest.raises(ValueError, match="shape"):
        Polyline(np.zeros((1, 3)), (0, 0, 0))
    with pytest.raises(ValueError, match="NaN"):
        Polyline(np.array([[0, 0, 0], [np.nan, 0, 0]]), (0, 0, 0))
    with pytest.raises(ValueError, match="colour"):
        Marker(np.zeros(3), (0, 0, 300))
    with pytest.raises(ValueError, match="shape"):
        Marker(np.zeros(3), (0, 0, 0), shape="star")


def test_evaluate_video_frames_show_the_shield(tmp_path):
    from cbf_gym.rollout import VideoOptions, run_episode
    from evaluate import evaluate

    opts = VideoOptions(camera="top", size=(64, 48))
    out = run_episode("ours", "paper", 0, max_steps=4, video=opts)
    bare = run_episode("ours", "paper", 0, max_steps=4, video=VideoOptions("top", (64, 48), overlays=False))
    assert len(out["frames"]) == 5 and out["frames"][0].shape == (48, 64, 3)  # 4 decisions and the final state
    assert all((a != b).any() for a, b in zip(out["frames"], bare["frames"]))
    evaluate(["ours"], "paper", [0], tmp_path, max_steps=3, video=VideoOptions("follow:1", (32, 24), format="gif"),
             progress=False)
    assert (tmp_path / "ours.gif").stat().st_size > 0
    with pytest.raises(ValueError, match="format"):
        VideoOptions(format="avi")
    with pytest.raises(ValueError, match="camera"):
        VideoOptions(camera="behind")


def test_contacts_are_marked_where_they_happen():
    from agents import make_agent

    env = parallel_env(world_config=WorldConfig(max_steps=80), render_mode="rgb_array", render_overlays=True)
    obs, infos = env.reset(seed=0)
    agents = {a: make_agent("nominal", robot_index=i) for i, a in enumerate(env.possible_agents)}
    contact = None
    while env.agents and contact is None:  # the nominal controller (no shield) walks into a human here
        obs, _, _, _, infos = env.step({a: agents[a].act(obs[a], infos[a]) for a in env.agents})
        contact = next((a for a, info in infos.items() if info["min_distance_truth"] <= 0), None)
    assert contact is not None
    i = infos[contact]["robot_index"]
    overlay = env.overlay()
    env.world.pose_bodies()
    shot = capture(env.world, "fixed", (320, 240))
    touch = env.world.human_contact(i)
    bodies = {env.world.robot_bodies[i], env.world.humans[touch.human].body}
    env.close()
    crosses = [m for m in overlay.markers if m.shape == "cross"]
    assert len(crosses) == 1 and any(text.startswith(f"{contact}: CONTACT") for text, _ in overlay.text)
    (u, v), = _pixel(crosses[0].position, shot)
    near = shot.segmentation[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]  # the touching point: robot or human
    assert bodies & set(near.ravel().tolist())


def test_gym_shield_puts_the_learners_step_on_the_frames():
    import gymnasium as gym

    import cbf_gym  # noqa: F401
    from shields import SafetyShield

    env = SafetyShield(gym.make("MobileCBF-v0", world_config=SHORT, render_mode="rgb_array", render_size=(32, 24),
                                render_overlays=True))
    env.reset(seed=0)
    env.step(np.zeros(11, dtype=np.float32))
    lines = [text for text, _ in env.unwrapped.parallel.overlay().text]
    frame = env.render()
    env.close()
    assert any(line.startswith("robot_0: ok") for line in lines)  # the learner, through SafetyShield
    assert any(line.startswith("robot_1: ") for line in lines)  # the co-agent, the paper controller
    assert frame.shape == (24, 32, 3)


def test_lookahead_overlay_draws_the_horizon():
    """The default shield's step (the look-ahead, agent ``ours``) carries its horizon: each human's predicted axis
    and the platform's planned path over T + 1 times, the path starting at the platform's centre, both drawn by
    ``shield_overlay``."""
    from agents import make_agent
    from envs.overlays import PLANNED_ROBOT, PREDICTED_HUMAN, shield_overlay
    from envs.mobile_cbf_v0 import parallel_env

    env = parallel_env(scenario="paper", world_config=WorldConfig(max_steps=5))
    obs, infos = env.reset(seed=0)
    agent = make_agent("ours", 0)
    agent.reset(0)
    for _ in range(3):
        actions = {a: np.zeros(11) for a in env.agents}
        actions["robot_0"] = agent.act(obs["robot_0"], infos["robot_0"])
        obs, _, _, _, infos = env.step(actions)
    result, state = agent.last, infos["robot_0"]["world"].robots[0]
    from cbf_gym.config import ShieldConfig

    horizon = ShieldConfig().lookahead.steps  # control steps looked ahead
    assert result.human_paths.shape == (len(env.unwrapped.world.humans), horizon + 1, 3)
    assert result.robot_path.shape == (horizon + 1, 3)
    # the path starts at the platform centre of the state the plan was made at (the step before this snapshot)
    assert np.linalg.norm(result.robot_path[0, :2] - state.keypoints[:4, :2].mean(axis=0)) < 0.15
    overlay = shield_overlay(result, "robot_0", 0.5)
    assert sum(line.color == PREDICTED_HUMAN for line in overlay.polylines) == len(env.unwrapped.world.humans)
    assert sum(line.color == PLANNED_ROBOT for line in overlay.polylines) == 1
    env.close()
