r"""Lost human tracks: hold the last known keypoints and age them, never read them as free space.

A perception system loses people: occlusions, a detector that misses a frame.
The keypoints a controller receives may then be missing (NaN) or flagged
invalid. :class:`HumanTracker` turns such a stream into tracks that are always
finite where anything is known:

- an observed keypoint (valid and finite) is taken as it is; its velocity is
  the observed one, or, when that is missing (the first frame after a loss),
  the displacement from the held position over the time since it was seen;
- a keypoint not observed this step keeps its **last known position**, does
  not move (velocity 0) and carries its **age** :math:`a`, the time since it
  was last observed (s);
- a keypoint never observed, of a human with other keypoints known, is put at
  the centroid of those, with the age of the oldest of them plus
  :math:`R / v_{lost}` (``lost_track_reach`` over ``lost_track_speed``), so its
  margin below covers a limb up to ``lost_track_reach`` from the centroid;
- a human never observed at all stays NaN and ``known`` is False for it: there
  is nowhere to put it (the shields then command the safe stop).

The shields (``shields/safety_shield.py``) turn an age into a distance margin,
:math:`m = v_{lost}\,a` with :math:`v_{lost}` = ``ShieldConfig.lost_track_speed``:
the human may have moved that far from where it was last seen, in any
direction. The DCBF row of a stale segment then uses the clearance
:math:`\max(d - m, 0)` and the worst-case velocity, :math:`v_{lost}` straight at
the robot (the rate at which the margin grows), so a lost track repels the
robot more, never less, the longer it stays lost
(:mod:`cbf_gym.shield.filter`, :class:`cbf_gym.core.obstacles.ObstacleSet`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from cbf_gym.core.obstacles import all_finite

__all__ = ["Tracks", "HumanTracker", "TrackedWorld"]


@dataclass(frozen=True)
class Tracks:
    """Human tracks at one step; ``H`` humans, ``K`` keypoints each.

    Attributes:
        keypoints: Held keypoint positions (m), shape (H, K, 3); finite for every
            keypoint of a ``known`` human, NaN for the others.
        velocity: Keypoint velocities (m/s), shape (H, K, 3); 0 for stale keypoints.
        valid: Observed this step, shape (H, K) bool.
        age: Time since each keypoint was last observed (s), shape (H, K); 0 when
            observed now, ``inf`` for a human never observed.
        known: Whether anything of human h was ever observed, shape (H,) bool.
    """

    keypoints: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray
    age: np.ndarray
    known: np.ndarray

    @property
    def n_stale(self) -> int:
        """Number of known humans with at least one keypoint not observed this step."""
        return int(np.count_nonzero(self.known & ~self.valid.all(axis=1)))

    @property
    def max_age(self) -> float:
        """Largest age of a known human's keypoint (s); 0 when every track is fresh."""
        ages = self.age[self.known]
        return float(ages.max()) if ages.size else 0.0


class HumanTracker:
    """Hold the last known keypoints of every human through missing or NaN observations.

    Args:
        lost_track_speed: :math:`v_{lost}` (m/s) of ``ShieldConfig``; only used to
            age never-observed keypoints (``lost_track_reach / lost_track_speed``).
        lost_track_reach: :math:`R` (m): a never-observed keypoint lies within this
            distance of the centroid of its human's known keypoints.

    One tracker follows one stream (one env); :meth:`reset` it at every episode.
    Humans are identified by ``ids`` (the world's stable identity of each human present; a human who left is
    no longer in the observation and its track is dropped, one who entered is new: nothing of it is known
    until it is observed). Without ``ids`` a human is its index, and a new count starts the tracks afresh.
    """

    def __init__(self, lost_track_speed: float = 2.0, lost_track_reach: float = 1.0) -> None:
        if not (np.isfinite(lost_track_speed) and lost_track_speed >= 0):
            raise ValueError(f"lost_track_speed={lost_track_speed!r}: must be a finite number >= 0 (m/s)")
        if not (np.isfinite(lost_track_reach) and lost_track_reach >= 0):
            raise ValueError(f"lost_track_reach={lost_track_reach!r}: must be a finite number >= 0 (m)")
        self.lost_track_speed = float(lost_track_speed)
        self.lost_track_reach = float(lost_track_reach)
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new episode)."""
        self._keypoints: np.ndarray | None = None
        self._last_seen: np.ndarray | None = None
        self._ids: np.ndarray | None = None

    def _held(self, shape: tuple[int, ...], ids: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The held keypoints and last-seen times in the rows of this observation's humans (new ones unknown)."""
        if self._keypoints is not None and ids is not None and self._ids is not None \
                and self._keypoints.shape[1:] == shape[1:]:
            if np.array_equal(ids, self._ids):
                return self._keypoints, self._last_seen
            held, last_seen = np.full(shape, np.nan), np.full(shape[:2], -np.inf)
            old = {int(i): row for row, i in enumerate(self._ids)}
            for row, i in enumerate(ids.tolist()):
                if i in old:
                    held[row], last_seen[row] = self._keypoints[old[i]], self._last_seen[old[i]]
            return held, last_seen
        if self._keypoints is None or self._keypoints.shape != shape:
            return np.full(shape, np.nan), np.full(shape[:2], -np.inf)
        return self._keypoints, self._last_seen

    def observe_all(self, time: float, keypoints: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Record an observation in which every keypoint (and velocity) was seen, valid and finite.

        The fast path of :meth:`update` for the usual step: the held
        keypoints become ``keypoints`` and every keypoint is seen at ``time``,
        exactly what :meth:`update` would store; the caller knows the tracks
        (the observation itself, age 0, everyone known) and skips building them.
        """
        kp = np.array(keypoints, dtype=float)  # a copy: the tracker owns what it holds
        self._keypoints = kp
        self._last_seen = np.full(kp.shape[:2], float(time))
        self._ids = None if ids is None else np.array(ids, dtype=np.int64)

    def update(self, time: float, keypoints: np.ndarray, velocity: np.ndarray,
               valid: np.ndarray | None = None, ids: np.ndarray | None = None) -> Tracks:
        """Tracks at ``time`` (s) from this step's observation.

        Args:
            time: Time of the observation (s), non-decreasing within an episode.
            keypoints: Observed keypoints (m), shape (H, K, 3); NaN where missing.
            velocity: Observed keypoint velocities (m/s), shape (H, K, 3); NaN where unknown.
            valid: Optional (H, K) mask of keypoints the sensor vouches for; a
                keypoint counts as observed only if valid and finite.
            ids: Optional (H,) stable identity of each human (the tracks follow it when humans come and go).
        """
        kp = np.asarray(keypoints, dtype=float)
        vel = np.asarray(velocity, dtype=float)
        if kp.ndim != 3 or kp.shape[-1] != 3 or vel.shape != kp.shape:
            raise ValueError(f"keypoints and velocity must have the same shape (H, K, 3), got {kp.shape}, "
                             f"{vel.shape}")
        h, k = kp.shape[:2]
        seen = np.all(np.isfinite(kp), axis=-1)
        if valid is not None:
            valid = np.asarray(valid, dtype=bool)
            if valid.shape != (h, k):
                raise ValueError(f"valid must have shape ({h}, {k}), got {valid.shape}")
            seen &= valid
        if ids is not None:
            ids = np.asarray(ids, dtype=np.int64)
            if ids.shape != (h,) or np.unique(ids).size != h:
                raise ValueError(f"ids must be ({h},) distinct identities, got {ids!r}")
        held, last_seen = self._held(kp.shape, ids)
        had = np.isfinite(last_seen)
        # Velocity of an observed keypoint: as observed, or from the held position after a loss.
        vel_ok = seen & np.all(np.isfinite(vel), axis=-1)
        since = np.where(had, time - last_seen, np.inf)
        with np.errstate(invalid="ignore", divide="ignore"):
            recovered = np.where((seen & had & (since > 0))[..., None], (kp - held) / since[..., None], 0.0)
        out_vel = np.where(vel_ok[..., None], vel, np.where(seen[..., None], recovered, 0.0))
        held = np.where(seen[..., None], kp, held)
        last_seen = np.where(seen, float(time), last_seen)
        self._keypoints, self._last_seen, self._ids = held, last_seen, ids
        age = np.where(np.isfinite(last_seen), time - last_seen, np.inf)
        known = np.isfinite(last_seen).any(axis=1)
        out_kp = held.copy()
        unseen = ~np.isfinite(last_seen) & known[:, None]
        if unseen.any():  # never-observed keypoints of partly known humans: centroid + reach
            extra = self.lost_track_reach / self.lost_track_speed if self.lost_track_speed > 0 else 0.0
            for i in np.flatnonzero(unseen.any(axis=1)):
                have = np.isfinite(last_seen[i])
                out_kp[i, ~have] = held[i, have].mean(axis=0)
                age[i, ~have] = age[i, have].max() + extra
        return Tracks(out_kp, out_vel, seen, age, known)


class TrackedWorld:
    """A controller's view of the world snapshots of one env, lost tracks held (:class:`HumanTracker`).

    Calling it with a snapshot (any dataclass with ``time``, ``human_keypoints``,
    ``human_velocity``, ``valid`` and ``age``, i.e. ``envs.world.WorldSnapshot``)
    returns ``(view, report)``: the snapshot itself when every keypoint and
    velocity was observed, else a copy with the held tracks and their ages and
    without the humans never observed; ``report`` holds ``lost_tracks``,
    ``unknown_humans`` and ``max_track_age`` (s). Each snapshot is tracked once
    (the agents of one step share it); :meth:`reset` at every episode.
    """

    def __init__(self, lost_track_speed: float = 2.0, lost_track_reach: float = 1.0) -> None:
        self.tracker = HumanTracker(lost_track_speed, lost_track_reach)
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self._source: Any = None
        self._view: tuple[Any, dict[str, Any]] | None = None

    def __call__(self, world: Any) -> tuple[Any, dict[str, Any]]:
        if world is self._source and self._view is not None:
            return self._view
        ids = getattr(world, "human_ids", None)
        if world.valid.all() and all_finite(world.human_keypoints, world.human_velocity):
            # Everything observed (the usual step): the view is the snapshot, nothing is stale or unknown.
            self.tracker.observe_all(world.time, world.human_keypoints, ids)
            self._source, self._view = world, (world, {"lost_tracks": 0, "unknown_humans": 0, "max_track_age": 0.0})
            return self._view
        tracks = self.tracker.update(world.time, world.human_keypoints, world.human_velocity, world.valid, ids)
        report = {"lost_tracks": tracks.n_stale, "unknown_humans": int(np.count_nonzero(~tracks.known)),
                  "max_track_age": tracks.max_age}
        view = world
        if not (tracks.valid.all() and tracks.known.all() and np.isfinite(world.human_velocity).all()):
            k = tracks.known  # a human never observed has no position to hold: left out (callers stop)
            changes = dict(human_keypoints=tracks.keypoints[k], human_velocity=tracks.velocity[k],
                           valid=tracks.valid[k], age=tracks.age[k])
            if ids is not None:
                changes["human_ids"] = np.asarray(ids)[k]
            view = replace(world, **changes)
        self._source, self._view = world, (view, report)
        return self._view
