"""The interactive viewer (cbf_gym/rollout/viewer.py) and the display check (envs/display.py).

Headless: the viewer's loop runs on PyBullet's DIRECT mode (``Viewer(gui=False)``) with scripted keyboard
events; one test runs it in PyBullet's GUI on a private Xvfb, and is skipped where Xvfb is not installed.
"""

from __future__ import annotations

import re

import numpy as np
import pybullet
import pytest

from envs.display import NoDisplayError, check_display
from envs.overlays import DebugDrawing, Marker, Overlay, Polyline
from cbf_gym.rollout.viewer import KeyReader, Viewer, main
from tests.xvfb import run_on_display, virtual_display

TRIGGERED, DOWN, RELEASED = pybullet.KEY_WAS_TRIGGERED, pybullet.KEY_IS_DOWN, pybullet.KEY_WAS_RELEASED
SPACE, N, Q = ord(" "), ord("n"), ord("q")


def test_no_display_is_a_clear_error():
    for environ in ({}, {"DISPLAY": ""}):
        with pytest.raises(NoDisplayError, match=r"\$DISPLAY is not set.*Xvfb"):
            check_display(environ, "linux")
    assert issubclass(NoDisplayError, RuntimeError)
    check_display({"DISPLAY": ":0"}, "linux", probe=False)
    check_display({}, "darwin")  # macOS and Windows open their own windows
    check_display({}, "win32")


def test_a_display_without_an_x_server_is_a_clear_error():
    with pytest.raises(NoDisplayError, match=r"no X server answers on DISPLAY=':987'"):  # nothing serves :987
        check_display({"DISPLAY": ":987"}, "linux")


def _no_window(monkeypatch):
    """PyBullet must not be asked for a window: connect fails the test."""
    def connect(*args, **kwargs):
        raise AssertionError("PyBullet was asked to connect")

    monkeypatch.setattr(pybullet, "connect", connect)


def test_human_render_mode_without_a_display_raises_before_pybullet(monkeypatch):
    from envs.mobile_cbf_v0 import parallel_env

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    _no_window(monkeypatch)
    with pytest.raises(NoDisplayError, match=r"\$DISPLAY is not set"):
        parallel_env(render_mode="human")


@pytest.mark.parametrize("argv, message", [
    (["--agent", "nosuch"], "viewer: error: --agent 'nosuch': "),
    (["--scenario", "nosuch"], "viewer: error: --scenario 'nosuch': known scenarios: "),
    (["--speed", "0"], "viewer: error: --speed must be > 0, got 0.0"),
    (["--seed", "-1"], "viewer: error: --seed must be >= 0, got -1"),
    ([], r"viewer: error: no display: \$DISPLAY is not set"),
])
def test_bad_arguments_and_no_display_stop_before_the_window(monkeypatch, capsys, argv, message):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    _no_window(monkeypatch)
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert len([line for line in err.splitlines() if "error" in line]) == 1
    assert re.search(message, err), err


def test_key_reader_keeps_taps_between_reads():
    keys = KeyReader()
    assert keys.commands({SPACE: TRIGGERED | DOWN}) == {"pause"}
    assert keys.commands({SPACE: DOWN}) == set()  # held: counted once
    assert keys.commands({SPACE: RELEASED}) == set()  # the release of a press already counted
    assert keys.commands({N: RELEASED}) == {"step"}  # pressed and released between two reads: a tap
    assert keys.commands({Q: TRIGGERED | DOWN, ord("r"): TRIGGERED | DOWN}) == {"quit", "restart"}
    assert keys.commands({pybullet.B3G_RIGHT_ARROW: TRIGGERED, ord("x"): TRIGGERED}) == {"step"}  # x: unbound
    assert keys.commands({27: RELEASED}) == {"quit"}  # Esc


def _row(a, b, color=(255, 0, 0)) -> Polyline:
    return Polyline(np.array([a, b], dtype=float), color)


def test_debug_drawing_moves_its_items_and_skips_what_did_not_change():
    client = pybullet.connect(pybullet.DIRECT)
    try:
        square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
        path = np.c_[np.linspace(0.0, 4.0, 41), np.zeros(41), np.zeros(41)]
        rows = (_row([0, 0, 0], [1, 0, 0]), _row([0, 0, 0], [1, 0, 0]), _row([0, 1, 0], [1, 1, 0]))  # one twice
        big = Overlay(rows + (Polyline(path, (0, 200, 0)), Polyline(square, (0, 0, 255), closed=True)),
                      (Marker(np.zeros(3), (0, 255, 0), shape="cross"), Marker(np.ones(3), (0, 255, 0))),
                      text=(("a", (255, 255, 255)), ("b", (0, 0, 0))))
        small = Overlay(rows[:1], text=(("a", (255, 255, 255)),))
        drawing = DebugDrawing(client)
        # Lines: the two rows (the one given twice drawn once) and the cross; the path, the ring and the dot
        # marker are points, in two items (the dotted lines, the markers).
        assert drawing.draw(big) == (2 + 2, 0, 2)
        held = drawing.items
        assert held == 4 + 2 + 2 and drawing.calls == held
        assert drawing.draw(big) == (4, 0, 2) and drawing.calls == held  # nothing changed: no GUI call
        drawing.draw(small)
        assert drawing.shown == (1, 0, 1) and drawing.items == held  # the spare items parked, not removed
        assert drawing.calls == held + 3 + 2 + 1  # the three lines after the first (the same), the points, "b"
        drawing.draw(big)
        assert drawing.items == held  # and used again
        drawing.clear()
        assert drawing.items == 0
    finally:
        pybullet.disconnect(client)


def _scripted_keys(monkeypatch, script):
    """``getKeyboardEvents`` returns the events of ``script`` in turn, then nothing."""
    events = iter(script)
    monkeypatch.setattr(pybullet, "getKeyboardEvents", lambda **kwargs: next(events, {}))


def test_paused_viewer_steps_on_taps_and_keeps_the_shield_on_screen(monkeypatch):
    viewer = Viewer("paper", "ours", 0, gui=False)
    try:
        acted = []
        for agent in viewer.agents.values():
            act = agent.act
            agent.act = lambda obs, info, _act=act: acted.append(1) or _act(obs, info)
        # Paused at the first read; two taps of n (one pressed and released between reads), a held n, quit.
        _scripted_keys(monkeypatch, [{SPACE: TRIGGERED | DOWN}, {SPACE: RELEASED}, {N: RELEASED}, {N: TRIGGERED | DOWN},
                                     {N: DOWN}, {N: DOWN}, {N: RELEASED}, {}, {Q: TRIGGERED | DOWN}])
        viewer.run(speed=1e-3)  # a step every 100 s of running: every step here is a tap's
        assert viewer.steps == 2
        assert len(acted) == 2 * 2  # each shown state decided once, by each robot's agent
        overlay = viewer.env.overlay()
        status = [text for text, _ in overlay.text]
        assert any(t.startswith("robot_0: ") for t in status) and any(t.startswith("robot_1: ") for t in status)
        rows = [line for line in overlay.polylines if len(line.points) == 2]
        assert len(rows) > 2 and len(overlay.labels) == 2  # the DCBF rows, the robots' names
        lines, labels, lines_of_text = viewer.drawing.shown  # all drawn while paused, the viewer's own line first
        assert 0 < lines <= len(rows) and labels == 2 and lines_of_text == len(status) + 1
        calls = viewer.drawing.calls
        viewer.redraw("paused")
        assert viewer.drawing.calls == calls  # a paused redraw costs no GUI call
    finally:
        viewer.close()


def test_viewer_ends_quietly_when_the_window_goes(monkeypatch):
    viewer = Viewer("paper", "ours", 0, gui=False)

    def gone(**kwargs):
        pybullet.disconnect(viewer.client)
        raise pybullet.error("Not connected to physics server.")

    monkeypatch.setattr(pybullet, "getKeyboardEvents", gone)
    viewer.run()  # returns, no pybullet.error
    viewer.close()
    viewer.close()


def test_viewer_plays_in_the_gui_on_a_virtual_display():
    """In PyBullet's GUI (Xvfb, software OpenGL): real debug items, moved rather than re-created from one step
    to the next; a second human-mode env is told the GUI is taken; a window that goes away ends the loop
    quietly."""
    code = """
import pybullet as p
from cbf_gym.rollout.viewer import Viewer
viewer = Viewer("paper", "ours", 0)
viewer.control_step()
first = viewer.drawing.item_ids
for _ in range(5):
    viewer.control_step()
assert first and min(first) >= 0, first  # real items (DIRECT mode returns -1)
assert set(first) <= set(viewer.drawing.item_ids), sorted(set(first) - set(viewer.drawing.item_ids))  # moved
from envs.mobile_cbf_v0 import parallel_env
second = parallel_env(render_mode="human")
try:
    second.reset(seed=0)
    raise AssertionError("a second GUI opened")
except RuntimeError as error:
    assert "one GUI window per process" in str(error), error
second.close()
p.disconnect(viewer.client)
viewer.run()
viewer.close()
print("ok", viewer.steps, len(first))
"""
    with virtual_display() as display:
        done = run_on_display(display, code)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split()[-3:-1] == ["ok", "6"], done.stdout[-500:]
