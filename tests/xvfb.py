"""A private virtual display for the few tests that need PyBullet's GUI, or a clean skip without Xvfb.

The suite stays headless: CI has no Xvfb, and a test that asks for
:func:`virtual_display` is skipped there. Where Xvfb is installed (with
Mesa's software OpenGL, ``apt-get install xvfb libgl1-mesa-dri``), it gets
its own X server on a display number the server picks itself
(``-displayfd``), stopped when the test ends. The GUI itself always runs in
a child process (:func:`run_on_display`): a PyBullet GUI that fails ends the
process it lives in.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@contextmanager
def virtual_display(size: str = "1024x768x24", timeout: float = 20.0) -> Iterator[str]:
    """``":N"``, the display of an Xvfb started for the block (skips the test when Xvfb is not installed)."""
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb libgl1-mesa-dri)")
    read, write = os.pipe()
    server = subprocess.Popen([exe, "-displayfd", str(write), "-screen", "0", size, "-nolisten", "tcp"],
                              pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    try:
        ready, _, _ = select.select([read], [], [], timeout)
        number = os.read(read, 64).decode().strip() if ready else ""
        if not number.isdigit():
            pytest.skip(f"Xvfb did not start within {timeout:g} s")
        yield f":{number}"
    finally:
        os.close(read)
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()


def run_on_display(display: str, code: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """Run Python ``code`` in a child process on X ``display`` (from the repository root)."""
    env = dict(os.environ, DISPLAY=display)
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)
