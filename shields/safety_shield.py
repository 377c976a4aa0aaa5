"""Safety shields for the Gymnasium and the PettingZoo envs.

The policy's action is ``nu_ref``; the shield solves the core QP
(:class:`cbf_gym.safety_filter.SafetyFilter`) on the latest world snapshot and
steps the world with the safe action. Spaces are unchanged, so any agent or
SB3 policy runs through it as it is.

``info["shield"]`` (per agent in the parallel case) holds ``intervened``,
``correction`` (:math:`\\|W(\\nu-\\nu_{ref})\\|`), ``active_rows`` (number of
DCBF rows at their bound), ``rows`` (number of DCBF rows), ``slack``
(largest row slack of a relaxed solve, or the DCLF slack), ``status``
(``ok``, ``relaxed``, ``failed``), ``invalid_action`` (the policy's action
had NaN or inf and was replaced by the safe stop), ``action_clipped`` (the
policy's action exceeded the speed limits; the QP brings it within them),
``lost_tracks`` (humans with a keypoint not observed this step),
``unknown_humans`` (humans never observed: the reference is replaced by the
safe stop), ``max_track_age`` (s) and ``solve_time`` (s, the whole filter step).

A policy action with NaN or inf is never forwarded: the shield replaces it by
the safe stop (zero velocity) as the QP's reference, so the world still gets
the safest action near a stop, and flags it. A wrong shape raises
``ValueError``.

Lost human tracks (``envs/faults.py``, ``docs/safety.md``): the shield keeps a
:class:`cbf_gym.tracking.TrackedWorld` per env. A keypoint that is missing
(NaN) or flagged invalid keeps its last known position and ages; its segments
get the margin ``lost_track_speed`` x age, growing at ``lost_track_speed``
straight at the robot (:func:`cbf_gym.safety_filter.with_margin`). A lost
track is never read as free space.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from cbf_gym.config import SHIELD_MODES, ShieldConfig
from cbf_gym.safety_filter import FilterResult, SafetyFilter
from cbf_gym.tracking import TrackedWorld

__all__ = ["SafetyShield", "ParallelSafetyShield", "DEFAULT_MODE", "shield_config", "shield_info"]

#: The mode ``SafetyShield(env)`` uses: the paper's closest and most threatening pair per robot object *and per
#: nearby body*, each row's safe distance widened by its threat index (``cbf_gym.selection``). Not the paper's
#: ``threat`` (kept for the ``paper`` agent): it leaves a converging second human without a row. Evidence:
#: ``docs/design.md``, "Default shield mode: why it differs from the paper"; ``docs/safety.md``.
DEFAULT_MODE = "per_body_margin"


def shield_config(mode: str | None = None, **config: Any) -> ShieldConfig:
    """A :class:`ShieldConfig` for ``mode`` with overrides; unknown names are errors that list the known ones."""
    mode = DEFAULT_MODE if mode is None else mode
    if mode not in SHIELD_MODES:
        raise ValueError(f"unknown shield mode {mode!r}; known modes: {', '.join(SHIELD_MODES)}")
    known = {f.name for f in fields(ShieldConfig)}
    unknown = sorted(set(config) - known)
    if unknown:
        raise ValueError(f"unknown shield option(s) {unknown}; known options: {sorted(known)}")
    return replace(ShieldConfig(**config), mode=mode) if config else ShieldConfig(mode=mode)


def _reference(action: Any, size: int, who: str) -> tuple[np.ndarray, bool]:
    arr = np.asarray(action, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"action of {who}: expected shape ({size},), got {arr.shape}")
    if np.all(np.isfinite(arr)):
        return arr, False
    return np.zeros(size), True


def shield_info(result: FilterResult, invalid: bool, clipped: bool = False,
                tracks: dict[str, Any] | None = None) -> dict[str, Any]:
    qp = result.qp
    slack = float(qp.row_slack.max()) if qp.row_slack.size else 0.0
    tracks = tracks or {"lost_tracks": 0, "unknown_humans": 0, "max_track_age": 0.0}
    return {
        "intervened": bool(result.intervened or invalid or tracks["unknown_humans"]),
        "correction": result.correction,
        "active_rows": int(np.count_nonzero(qp.active)),
        "rows": int(qp.n_rows),
        "slack": max(slack, float(qp.slack)),
        "status": qp.status,
        "invalid_action": invalid,
        "action_clipped": bool(clipped),
        **tracks,
        "solve_time": result.time,
        "min_distance_model": result.min_distance,
    }


def _speed_bound(filt: SafetyFilter) -> np.ndarray:
    """The speed limits, float32 rounding of the env's Box bounds aside (a wrapper computes it once)."""
    return np.maximum(filt.limits, filt.limits.astype(np.float32))


def _filter_step(filt: SafetyFilter, tracked: TrackedWorld, info: dict, action: Any, size: int,
                 who: str, speed_bound: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    world, tracks = tracked(info["world"])
    i = info["robot_index"]
    nu_ref, invalid = _reference(action, size, who)
    bound = _speed_bound(filt) if speed_bound is None else speed_bound
    clipped = not invalid and bool(np.any(np.abs(nu_ref) > bound))  # beyond the limits
    if tracks["unknown_humans"]:
        nu_ref = np.zeros(size)  # someone is out there and was never seen: stop (the QP may still evade others)
    obstacles = world.obstacles(i, include_robots=filt.config.include_other_robots,
                                lost_track_speed=filt.config.lost_track_speed)
    result = filt(world.robots[i], obstacles, nu_ref, target=world.targets[i])
    return result.action, shield_info(result, invalid, clipped, tracks)


class SafetyShield(gym.Wrapper):
    """Project the learner's action of ``MobileCBF-v0`` through the DCBF QP.

    ``mode`` is one of :data:`cbf_gym.config.SHIELD_MODES` (default
    :data:`DEFAULT_MODE`); other keywords override :class:`ShieldConfig`.
    """

    def __init__(self, env: gym.Env, mode: str | None = None, **config: Any) -> None:
        super().__init__(env)
        self.config = shield_config(mode, **config)
        self.mode = self.config.mode
        base = env.unwrapped
        dt = base.parallel.world_config.dt
        self.filter = SafetyFilter(self.config, base.parallel.robot_config, dt)
        self.tracked = TrackedWorld(self.config.lost_track_speed, self.config.lost_track_reach)
        self._info: dict | None = None
        self._size = int(np.prod(env.action_space.shape))
        self._speed_bound = _speed_bound(self.filter)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.tracked.reset()
        self._info = info
        return obs, info

    def step(self, action: Any):
        if self._info is None:
            raise RuntimeError("SafetyShield.step() before reset()")
        safe, report = _filter_step(self.filter, self.tracked, self._info, action, self._size, "the policy",
                                    self._speed_bound)
        obs, reward, terminated, truncated, info = self.env.step(safe.astype(self.env.action_space.dtype))
        info = dict(info)
        info["shield"] = report
        info["safe_action"] = safe
        self._info = info
        return obs, reward, terminated, truncated, info


class ParallelSafetyShield(BaseParallelWrapper):
    """Project every live agent's action of the PettingZoo env through its robot's DCBF QP."""

    def __init__(self, env, mode: str | None = None, **config: Any) -> None:
        super().__init__(env)
        self.config = shield_config(mode, **config)
        self.mode = self.config.mode
        base = env.unwrapped
        self.filter = SafetyFilter(self.config, base.robot_config, base.world_config.dt)
        self.tracked = TrackedWorld(self.config.lost_track_speed, self.config.lost_track_reach)
        self._infos: dict[str, dict] = {}
        self._speed_bound = _speed_bound(self.filter)
        self._sizes = {agent: int(np.prod(env.action_space(agent).shape)) for agent in env.possible_agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.tracked.reset()
        self._infos = infos
        return obs, infos

    def step(self, actions: dict[str, Any]):
        if not self._infos:
            raise RuntimeError("ParallelSafetyShield.step() before reset()")
        safe, reports = {}, {}
        for agent, action in actions.items():
            size = self._sizes.get(agent)
            if size is None:
                size = int(np.prod(self.env.action_space(agent).shape))
            safe[agent], reports[agent] = _filter_step(self.filter, self.tracked, self._infos[agent], action, size,
                                                       agent, self._speed_bound)
        obs, rewards, terms, truncs, infos = self.env.step(safe)
        for agent in infos:
            if agent in reports:
                infos[agent] = dict(infos[agent], shield=reports[agent], safe_action=safe[agent])
        self._infos.update(infos)
        return obs, rewards, terms, truncs, infos
