"""Whether PyBullet's GUI can open a window here: checked before PyBullet is asked for one.

On Linux, ``pybullet.connect(pybullet.GUI)`` without a reachable X server
does not raise: PyBullet prints "cannot connect to X server" and ends the
whole Python process, before any line of the caller can react. So
``parallel_env(render_mode="human")`` and the viewer (:mod:`cbf_gym.rollout.viewer`)
call :func:`check_display` first, which raises :class:`NoDisplayError`
naming the problem and the ways out: a desktop session (or ``ssh -X``), a
virtual display (``Xvfb``), or headless frames (``render_mode="rgb_array"``).

The check asks the X server itself (``XOpenDisplay`` of libX11, the call
PyBullet makes), so a ``$DISPLAY`` that names no running server is caught
too. macOS and Windows open their own windows and are not checked.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from collections.abc import Mapping

__all__ = ["NoDisplayError", "check_display", "HOW_TO_GET_ONE"]

#: The ways to a display, quoted in every :class:`NoDisplayError`.
HOW_TO_GET_ONE = ("run on a desktop session (or ssh -X), or start a virtual display first: "
                  "`Xvfb :99 -screen 0 1280x1024x24 &` then `export DISPLAY=:99` (apt-get install xvfb; "
                  "or run under `xvfb-run -s '-screen 0 1280x1024x24' python ...`); without a window, "
                  "render_mode='rgb_array' or `python evaluate.py --video` give headless frames")


class NoDisplayError(RuntimeError):
    """PyBullet's GUI cannot open a window here (no display, or no X server answers)."""


def check_display(environ: Mapping[str, str] | None = None, platform: str | None = None,
                  probe: bool = True) -> None:
    """Raise :class:`NoDisplayError` unless PyBullet's GUI can open a window here.

    On Linux ``$DISPLAY`` must be set and, with ``probe``, an X server must
    accept a connection on it (``XOpenDisplay``; a missing libX11 is an
    error too: PyBullet's GUI needs it). ``environ`` and ``platform``
    default to this process's (``os.environ``, ``sys.platform``).
    """
    environ = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    if not platform.startswith("linux"):
        return
    display = environ.get("DISPLAY", "")
    if not display:
        raise NoDisplayError("no display: $DISPLAY is not set, so PyBullet's GUI cannot open a window; "
                             + HOW_TO_GET_ONE)
    if probe and not _x_server_answers(display):
        raise NoDisplayError(f"no display: no X server answers on DISPLAY={display!r}, so PyBullet's GUI "
                             "cannot open a window; " + HOW_TO_GET_ONE)


def _x_server_answers(display: str) -> bool:
    """Whether ``XOpenDisplay(display)`` succeeds (the connection is closed again at once)."""
    name = ctypes.util.find_library("X11")
    if name is None:
        return False
    try:
        x11 = ctypes.CDLL(name)
    except OSError:
        return False
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    connection = x11.XOpenDisplay(display.encode())
    if not connection:
        return False
    x11.XCloseDisplay(connection)
    return True
