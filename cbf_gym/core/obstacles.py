"""Moving obstacles as the controllers see them: segments with endpoint velocities.

A human is 13 skeleton segments; another robot is its 7 segments. The
velocity of a point ``Q = C + t (D - C)`` of a segment is
``(1 - t) Vc + t Vd`` (the endpoints' velocities, estimated by the world
from past observations only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ObstacleSet", "BODY_HUMAN", "BODY_ROBOT", "all_finite"]

#: Kinds of obstacle bodies.
BODY_HUMAN = 0
BODY_ROBOT = 1


def all_finite(*arrays: np.ndarray) -> bool:
    """Whether every element of ``arrays`` (float arrays: keypoints, velocities) is finite, with one sum each
    in the usual case: a finite sum has no NaN or inf in it; only an infinite or NaN sum (which overflow past
    1e308 also gives) is checked element by element."""
    return math.isfinite(sum(float(a.sum()) for a in arrays)) or all(bool(np.isfinite(a).all()) for a in arrays)


@dataclass(frozen=True)
class ObstacleSet:
    """M obstacle segments ``C -> D`` (m) with endpoint velocities ``Vc, Vd`` (m/s).

    ``body`` (M,) numbers the body each segment belongs to (unique per body
    within the set) and ``kind`` (M,) says whether that body is a human
    (:data:`BODY_HUMAN`) or a robot (:data:`BODY_ROBOT`).

    ``margin`` (M,) (m, default 0) is an extra clearance a segment must keep
    beyond D_min, and ``margin_rate`` (M,) (m/s, default 0) how fast that margin
    grows: the safety filter uses the clearance :math:`\\max(d - m, 0)` and adds
    the rate to the obstacle's approach speed along the normal. A lost human
    track gets :math:`m = v_{lost}\\,a` and rate :math:`v_{lost}` (age :math:`a`,
    :mod:`cbf_gym.shield.tracking`).
    """

    c: np.ndarray
    d: np.ndarray
    vc: np.ndarray
    vd: np.ndarray
    body: np.ndarray
    kind: np.ndarray
    margin: np.ndarray | None = None
    margin_rate: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = np.shape(self.c)[0] if np.ndim(self.c) == 2 else -1
        for name in ("c", "d", "vc", "vd"):
            arr = getattr(self, name)
            if np.shape(arr) != (m, 3):
                raise ValueError(f"ObstacleSet.{name} must have shape (M, 3) like 'c', got {np.shape(arr)}")
        for name in ("body", "kind"):
            if np.shape(getattr(self, name)) != (m,):
                raise ValueError(f"ObstacleSet.{name} must have shape ({m},), got {np.shape(getattr(self, name))}")
        for name in ("margin", "margin_rate"):
            value = getattr(self, name)
            if value is None:
                object.__setattr__(self, name, np.zeros(max(m, 0)))
                continue
            arr = np.asarray(value, dtype=float)
            if arr.shape != (m,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"ObstacleSet.{name} must be finite, >= 0, shape ({m},), got {arr!r}")
            object.__setattr__(self, name, arr)

    @classmethod
    def trusted(cls, c: np.ndarray, d: np.ndarray, vc: np.ndarray, vd: np.ndarray, body: np.ndarray,
                kind: np.ndarray, margin: np.ndarray | None = None,
                margin_rate: np.ndarray | None = None, *, has_margin: bool | None = None) -> ObstacleSet:
        """A set from arrays the caller built itself, without :meth:`__post_init__`'s checks.

        For the per-step hot path (``envs.world.WorldSnapshot``), whose arrays
        have the right shapes, dtypes and signs by construction; anything else
        builds an ``ObstacleSet(...)`` and is validated. ``margin`` and
        ``margin_rate`` default to zeros like the checked constructor; ``has_margin``, when the caller
        knows it, is :attr:`has_margin` (read-only arrays: it stays true).
        """
        m = c.shape[0]
        out = object.__new__(cls)
        for name, value in (("c", c), ("d", d), ("vc", vc), ("vd", vd), ("body", body), ("kind", kind),
                            ("margin", np.zeros(m) if margin is None else margin),
                            ("margin_rate", np.zeros(m) if margin_rate is None else margin_rate)):
            object.__setattr__(out, name, value)
        if has_margin is not None:
            out.__dict__["_has_margin"] = bool(has_margin)
        return out

    @property
    def size(self) -> int:
        return int(self.c.shape[0])

    @property
    def has_margin(self) -> bool:
        """Whether any segment has a margin or a margin rate (a lost track)."""
        known = self.__dict__.get("_has_margin")  # given to trusted()
        return known if known is not None else bool(self.margin.any() or self.margin_rate.any())

    @property
    def n_bodies(self) -> int:
        return int(np.unique(self.body).size)

    def velocity_at(self, index: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Velocity (m/s) of the points at parameter ``t`` on segments ``index``."""
        t = np.asarray(t)[..., None]
        return (1.0 - t) * self.vc[index] + t * self.vd[index]

    @staticmethod
    def empty() -> "ObstacleSet":
        z = np.zeros((0, 3))
        return ObstacleSet(z, z, z, z, np.zeros(0, dtype=int), np.zeros(0, dtype=int))

    @staticmethod
    def concatenate(sets: "list[ObstacleSet]") -> "ObstacleSet":
        """Join sets, renumbering bodies so they stay unique.

        A single non-empty set is returned as it is (renumbering it would not
        change it); the joined arrays of several sets are not re-validated.
        """
        sets = [s for s in sets if s.size]
        if not sets:
            return ObstacleSet.empty()
        if len(sets) == 1:
            return sets[0]
        offset, bodies = 0, []
        for s in sets:
            bodies.append(s.body + offset)
            offset += int(s.body.max()) + 1
        return ObstacleSet.trusted(
            np.concatenate([s.c for s in sets]),
            np.concatenate([s.d for s in sets]),
            np.concatenate([s.vc for s in sets]),
            np.concatenate([s.vd for s in sets]),
            np.concatenate(bodies),
            np.concatenate([s.kind for s in sets]),
            np.concatenate([s.margin for s in sets]),
            np.concatenate([s.margin_rate for s in sets]),
        )
