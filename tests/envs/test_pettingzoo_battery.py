"""PettingZoo's own test battery on ``mobile_cbf_v0``: the bare parallel env and the shielded one.

``parallel_api_test``, ``parallel_seed_test``, ``max_cycles_test`` (on the module itself:
``parallel_env(max_cycles=)`` and ``env(max_cycles=)``) and ``render_test``, each on the bare env and on
``shields.ParallelSafetyShield(parallel_env())``, with short episodes (``max_cycles``). ``render_test`` opens
the human mode's window, so it runs in a child process on a private Xvfb and is skipped where Xvfb is not
installed; the rgb_array frames it checks are also checked here headless.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
from pettingzoo.test import max_cycles_test, parallel_api_test, parallel_seed_test
from pettingzoo.test.render_test import collect_render_results
from pettingzoo.utils.conversions import parallel_to_aec

from cbf_gym.config import WorldConfig
from envs import mobile_cbf_v0
from shields import ParallelSafetyShield
from tests.xvfb import run_on_display, virtual_display

STEPS = 12  # the episodes' step limit here


def _shielded_parallel_env(**kwargs) -> ParallelSafetyShield:
    return ParallelSafetyShield(mobile_cbf_v0.parallel_env(**kwargs))


#: What max_cycles_test takes: a module with ``parallel_env`` and ``env`` (the AEC one).
SHIELDED = types.SimpleNamespace(parallel_env=_shielded_parallel_env,
                                 env=lambda **kwargs: parallel_to_aec(_shielded_parallel_env(**kwargs)))
MODULES = {"bare": mobile_cbf_v0, "shielded": SHIELDED}


@pytest.mark.parametrize("kind", MODULES)
def test_parallel_api(kind):
    env = MODULES[kind].parallel_env(max_cycles=STEPS)
    try:
        parallel_api_test(env, num_cycles=STEPS + 5)  # the episodes run into the step limit
    finally:
        env.close()


@pytest.mark.parametrize("kind", MODULES)
def test_parallel_seed(kind):
    """Two envs, one seed: the same observations, rewards, ends and infos, step by step."""
    parallel_seed_test(lambda: MODULES[kind].parallel_env(max_cycles=STEPS), num_cycles=STEPS)


@pytest.mark.parametrize("kind", MODULES)
def test_max_cycles(kind):
    max_cycles_test(MODULES[kind])


def test_max_cycles_is_the_step_limit_of_world_config():
    env = mobile_cbf_v0.parallel_env(max_cycles=5)
    try:
        assert env.world_config.max_steps == 5
        env.reset(seed=0)
        for step in range(1, 6):
            _, _, terminations, truncations, _ = env.step({a: np.zeros(11) for a in env.agents})
            assert not any(terminations.values())
            assert all(truncations.values()) == (step == 5)
        assert env.agents == []
    finally:
        env.close()
    same = mobile_cbf_v0.parallel_env(max_cycles=7, world_config=WorldConfig(max_steps=7, d_min=0.6))
    assert (same.world_config.max_steps, same.world_config.d_min) == (7, 0.6)
    same.close()
    with pytest.raises(ValueError, match=r"max_cycles=7 and world_config.max_steps=300 are two step limits"):
        mobile_cbf_v0.parallel_env(max_cycles=7, world_config=WorldConfig())
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match=rf"max_cycles={bad!r}: the step limit must be a positive integer"):
            mobile_cbf_v0.parallel_env(max_cycles=bad)


@pytest.mark.parametrize("kind", MODULES)
def test_rgb_array_frames_of_render_test(kind):
    """render_test's rgb_array half, headless: five frames of the AEC env as it plays."""
    env = MODULES[kind].env(render_mode="rgb_array", max_cycles=STEPS, render_size=(96, 64))
    try:
        frames = collect_render_results(env)
    finally:
        env.close()
    assert len(frames) == 5
    for frame in frames:
        assert isinstance(frame, np.ndarray) and frame.shape == (64, 96, 3) and frame.dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])  # the scene moved


def test_render_test_on_a_virtual_display():
    """The whole render_test, human mode included (PyBullet's GUI on Xvfb), on both envs, in one child process:
    PyBullet opens one GUI per process, and render_test closes each env before it makes the next."""
    code = """
from pettingzoo.test import render_test
from pettingzoo.utils.conversions import parallel_to_aec
from envs import mobile_cbf_v0
from shields import ParallelSafetyShield

kwargs = dict(max_cycles=12, render_size=(96, 64))
render_test(lambda render_mode: mobile_cbf_v0.env(render_mode=render_mode, **kwargs))
render_test(lambda render_mode: parallel_to_aec(ParallelSafetyShield(mobile_cbf_v0.parallel_env(
    render_mode=render_mode, **kwargs))))
print("render_test passed twice")
"""
    with virtual_display() as display:
        done = run_on_display(display, code)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "render_test passed twice" in done.stdout
