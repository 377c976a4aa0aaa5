"""Sensor faults: lost human tracks in what the controllers see (``docs/safety.md``).

:class:`SensorFaults` wraps the PettingZoo env and corrupts the
:class:`~envs.world.WorldSnapshot` handed to the controllers in
``info[agent]["world"]``, as a perception system that loses people would:

- a *lost* human: all its keypoints are NaN and ``valid`` is False;
- a *missing keypoint* (occlusion flicker): that keypoint alone is NaN;
- the velocity of a keypoint is NaN while it is hidden and on the first step
  it is seen again (a finite difference needs two consecutive observations).

Which humans and keypoints are hidden comes from a random process (from
step 1 on: tracks are acquired at reset) or a deterministic ``schedule``.
What the env itself measures (``info["cost"]``, ``info["distances"]``,
``info["min_distance_truth"]``, rewards) stays ground truth, and the
observation vectors are left as they are: only the controllers' snapshot is
corrupted. ``info[agent]["sensor_faults"]`` reports ``lost_humans`` (indices)
and ``hidden_keypoints`` (count).

A raw NaN snapshot is not an obstacle set
(:meth:`~envs.world.WorldSnapshot.human_obstacles` raises): consumers hold the
lost tracks with :class:`cbf_gym.shield.tracking.HumanTracker`, as the shields do.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any, Union

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

__all__ = ["SensorFaults", "Schedule"]

#: ``schedule(step, n_humans, n_keypoints)`` -> hidden mask (H, K) or indices of lost humans;
#: or a mapping ``{step: indices of lost humans}`` (steps not in it: nothing hidden).
Schedule = Union[Callable[[int, int, int], Any], Mapping[int, Iterable[int]]]


class SensorFaults(BaseParallelWrapper):
    """Hide humans (or single keypoints) from the controllers' world snapshot.

    Args:
        env: The ``mobile_cbf_v0`` ParallelEnv (or a wrapper of it).
        dropout_prob: Per step, the probability that a tracked human is lost.
        recover_prob: Per step, the probability that a lost human is found again
            (mean loss ``1 / recover_prob`` steps).
        keypoint_prob: Per step, the probability that a single keypoint of a
            tracked human is missing.
        schedule: Deterministic faults instead of (or on top of) the random ones.
        seed: Seed of the fault process; ``reset(seed=s)`` reseeds it from ``(seed, s)``.
    """

    def __init__(self, env: Any, dropout_prob: float = 0.0, recover_prob: float = 0.2, keypoint_prob: float = 0.0,
                 schedule: Schedule | None = None, seed: int | None = None) -> None:
        super().__init__(env)
        for name, value in (("dropout_prob", dropout_prob), ("recover_prob", recover_prob),
                            ("keypoint_prob", keypoint_prob)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}={value!r}: must lie in [0, 1]")
        if schedule is not None and not (callable(schedule) or isinstance(schedule, Mapping)):
            raise ValueError(f"schedule must be a callable or a mapping, got {type(schedule).__name__}")
        self.dropout_prob = float(dropout_prob)
        self.recover_prob = float(recover_prob)
        self.keypoint_prob = float(keypoint_prob)
        self.schedule = schedule
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self._lost = np.zeros(0, dtype=bool)
        self._hidden_before = np.zeros((0, 0), dtype=bool)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.rng = np.random.default_rng([0 if self.seed is None else int(self.seed), int(seed)])
        self._lost = np.zeros(0, dtype=bool)
        self._hidden_before = np.zeros((0, 0), dtype=bool)
        return obs, self._corrupt(infos)

    def step(self, actions: dict[str, Any]):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return obs, rewards, terms, truncs, self._corrupt(infos)

    # -- the faults ---------------------------------------------------------------
    def _hidden(self, step: int, h: int, k: int) -> np.ndarray:
        if self._lost.shape != (h,):
            self._lost = np.zeros(h, dtype=bool)
        hidden = np.zeros((h, k), dtype=bool)
        if step > 0 and h:
            found = self.rng.random(h) < self.recover_prob
            lose = self.rng.random(h) < self.dropout_prob
            self._lost = np.where(self._lost, ~found, lose)
            hidden |= self._lost[:, None]
            if self.keypoint_prob > 0:
                hidden |= self.rng.random((h, k)) < self.keypoint_prob
        if self.schedule is not None:
            hidden |= self._scheduled(step, h, k)
        return hidden

    def _scheduled(self, step: int, h: int, k: int) -> np.ndarray:
        value = self.schedule.get(step, ()) if isinstance(self.schedule, Mapping) else self.schedule(step, h, k)
        mask = np.zeros((h, k), dtype=bool)
        if value is None:
            return mask
        arr = np.asarray(value)
        if arr.dtype == bool and arr.ndim == 2:
            if arr.shape != (h, k):
                raise ValueError(f"schedule mask at step {step} must have shape ({h}, {k}), got {arr.shape}")
            return arr
        idx = arr.astype(int).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= h):
            raise ValueError(f"schedule at step {step}: human indices {idx.tolist()} out of range for {h} humans")
        mask[idx] = True
        return mask

    def _corrupt(self, infos: dict[str, dict]) -> dict[str, dict]:
        if not infos:
            return infos
        world = next(iter(infos.values()))["world"]
        h, k = world.human_keypoints.shape[:2]
        hidden = self._hidden(world.step, h, k)
        before = self._hidden_before if self._hidden_before.shape == (h, k) else np.zeros((h, k), dtype=bool)
        self._hidden_before = hidden
        report = {"lost_humans": np.flatnonzero(hidden.all(axis=1)).tolist() if k else [],
                  "hidden_keypoints": int(np.count_nonzero(hidden))}
        view = world
        if hidden.any() or before.any():
            keypoints = world.human_keypoints.copy()
            keypoints[hidden] = np.nan
            velocity = world.human_velocity.copy()
            velocity[hidden | before] = np.nan
            view = replace(world, human_keypoints=keypoints, human_velocity=velocity, valid=world.valid & ~hidden)
        return {agent: dict(info, world=view, sensor_faults=report) for agent, info in infos.items()}
