"""Safety shields for the Gymnasium and the PettingZoo envs.

The policy's action is the reference; the shield projects it with the one
shield step, :meth:`cbf_gym.shield.Shield.step` (lost tracks, the NaN guard,
the unknown-human stop, the mode's DCBF QP and the report), on the latest
world snapshot and steps the world with the safe action. Spaces are
unchanged, so any agent or SB3 policy runs through it as it is. ``dt``,
``D_min`` and the limits are the wrapped env's.

``info["shield"]`` (per agent in the parallel case) is the step's report (the
keys are listed in :mod:`cbf_gym.shield.step`; no wall-clock times unless
``report_timing=True``, so that the same seed gives the same ``info``);
``info["safe_action"]`` the action applied. A policy action with NaN or inf is never forwarded: the safe
stop becomes the QP's reference and the report flags it. A wrong shape raises
``ValueError``.
The env's rendered frames show each step when it draws overlays
(``render_overlays=True``, :meth:`envs.mobile_cbf_v0.MobileCBFParallelEnv.show_shield`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from pettingzoo.utils.wrappers import BaseParallelWrapper

from cbf_gym.shield import DEFAULT_MODE, Shield, shield_config, shield_report

__all__ = ["SafetyShield", "ParallelSafetyShield", "DEFAULT_MODE", "shield_config", "shield_report"]


class SafetyShield(gym.Wrapper):
    """Project the learner's action of ``MobileCBF-v0`` through the DCBF QP.

    ``mode`` is a shield of :data:`cbf_gym.shield.SHIELD_NAMES` but ``none`` (default: the product's,
    ``ShieldConfig()``); other keywords override :class:`~cbf_gym.config.ShieldConfig`'s fields;
    ``report_timing`` adds the step's wall time to the report (``solve_time``).
    """

    def __init__(self, env: gym.Env, mode: str | None = None, *, report_timing: bool = False, **config: Any) -> None:
        super().__init__(env)
        self.config = shield_config(mode, **config)
        self.mode = self.config.mode
        base = env.unwrapped.parallel
        self.shield = Shield(self.config, base.robot_config, base.world_config, report_timing=report_timing)
        self.filter = self.shield.filter
        self._info: dict | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.shield.reset()
        self._info = info
        return obs, info

    def step(self, action: Any):
        if self._info is None:
            raise RuntimeError("SafetyShield.step() before reset()")
        step = self.shield.step(self._info["world"], self._info["robot_index"], action, who="the policy")
        obs, reward, terminated, truncated, info = self.env.step(step.action.astype(self.env.action_space.dtype))
        _show(self.env.unwrapped, f"robot_{self._info['robot_index']}", step.result)
        info = dict(info, shield=step.report, safe_action=step.action)
        self._info = info
        return obs, reward, terminated, truncated, info


class ParallelSafetyShield(BaseParallelWrapper):
    """Project every live agent's action of the PettingZoo env through its robot's DCBF QP (arguments as
    :class:`SafetyShield`'s)."""

    def __init__(self, env, mode: str | None = None, *, report_timing: bool = False, **config: Any) -> None:
        super().__init__(env)
        self.config = shield_config(mode, **config)
        self.mode = self.config.mode
        base = env.unwrapped
        self.shield = Shield(self.config, base.robot_config, base.world_config, report_timing=report_timing)
        self.filter = self.shield.filter
        self._infos: dict[str, dict] = {}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.shield.reset()
        self._infos = infos
        return obs, infos

    def step(self, actions: dict[str, Any]):
        if not self._infos:
            raise RuntimeError("ParallelSafetyShield.step() before reset()")
        safe, reports, steps = {}, {}, {}
        for agent, action in actions.items():
            info = self._infos[agent]
            step = steps[agent] = self.shield.step(info["world"], info["robot_index"], action, who=agent)
            safe[agent], reports[agent] = step.action, step.report
        obs, rewards, terms, truncs, infos = self.env.step(safe)
        for agent, step in steps.items():
            _show(self.env.unwrapped, agent, step.result)
        for agent in infos:
            if agent in reports:
                infos[agent] = dict(infos[agent], shield=reports[agent], safe_action=safe[agent])
        self._infos.update(infos)
        return obs, rewards, terms, truncs, infos


def _show(base: Any, agent: str, result: Any) -> None:
    """Hand the step to the env's frame overlays (a dict entry; an env without them is left alone)."""
    show = getattr(base, "show_shield", None)
    if show is not None:
        show(agent, result)
