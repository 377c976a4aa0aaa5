"""The interactive viewer (envs/view.py): the no-display error, its keys, its debug drawing (headless)."""

from __future__ import annotations

import pybullet
import pytest

from envs.view import check_display, key_commands, main


def test_no_display_is_a_clear_error():
    with pytest.raises(ValueError, match=r"\$DISPLAY is not set"):
        check_display({}, "linux")
    with pytest.raises(ValueError, match="DISPLAY"):
        check_display({"DISPLAY": ""}, "linux")
    check_display({"DISPLAY": ":0"}, "linux")
    check_display({}, "darwin")  # macOS and Windows open their own windows


def test_viewer_stops_before_pybullet_connects(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")

    def connect(*args, **kwargs):
        raise AssertionError("the viewer tried to connect to PyBullet without a display")

    monkeypatch.setattr(pybullet, "connect", connect)
    with pytest.raises(SystemExit, match=r"envs.view: no display: \$DISPLAY is not set"):
        main(["--scenario", "paper", "--agent", "ours"])


def test_keys():
    triggered, down = pybullet.KEY_WAS_TRIGGERED, pybullet.KEY_IS_DOWN
    assert key_commands({ord(" "): triggered}) == {"pause"}
    assert key_commands({ord("n"): triggered | down, pybullet.B3G_RIGHT_ARROW: triggered}) == {"step"}
    assert key_commands({ord("q"): triggered, ord("r"): triggered}) == {"quit", "restart"}
    assert key_commands({ord(" "): down, ord("x"): triggered}) == set()  # held, not pressed again; unbound


def test_debug_drawing_runs_headless():
    from agents import make_agent
    from cbf_gym.config import WorldConfig
    from envs.mobile_cbf_v0 import parallel_env
    from envs.overlays import draw_debug

    env = parallel_env(world_config=WorldConfig(max_steps=5))
    obs, infos = env.reset(seed=0)
    agent = make_agent("ours", robot_index=0)
    agent.reset(seed=0)
    agent.act(obs["robot_0"], infos["robot_0"])
    env.show_shield("robot_0", agent.last)
    items = draw_debug(env.world.client, env.overlay())
    items = draw_debug(env.world.client, env.overlay(), previous=items)  # replaces the last drawing
    env.close()
    assert len(items) >= 2 and all(isinstance(i, int) for i in items)  # (each -1 in DIRECT mode)
