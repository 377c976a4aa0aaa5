"""The observation layout of ``mobile_cbf_v0``: block sizes, the distance cap, the humans hidden.

One flat float32 vector per robot (the table of :mod:`envs.mobile_cbf_v0`),
in this order::

    own (OWN = 7 arm + 4 platform + 7 goal + 11 last action)
    other robots (OTHER = 10 each, n_robots - 1 of them)
    humans (HUMAN = 1 + 3 N_KEYPOINTS + 3 per slot, max_humans slots; the egocentric layout replaces this block)
    distances (N_OBJECTS = 4: platform, link 1-3; capped at DISTANCE_CAP)

The env that builds the vector (:mod:`envs.mobile_cbf_v0`), the egocentric
layout that replaces its human block (:mod:`envs.egocentric`) and every
policy pipeline that reads it (:func:`hide_humans`) take the sizes from here,
so neither env module imports the other's internals.
"""

from __future__ import annotations

import numpy as np

from cbf_gym.core.kinematics import SEGMENT_OBJECT
from envs.humans import SPEC_KEYPOINTS

__all__ = ["N_KEYPOINTS", "DISTANCE_CAP", "N_OBJECTS", "OWN", "OTHER", "HUMAN", "human_block_start",
           "keypoints_size", "human_slots", "hide_humans"]

#: Keypoints observed per human: the spec's 16 (the toes serve the shields, not the policy).
N_KEYPOINTS = SPEC_KEYPOINTS
#: Distances in the observation are capped here (m).
DISTANCE_CAP = 5.0
#: Robot objects with a distance at the end of the observation (platform, link 1-3).
N_OBJECTS = int(SEGMENT_OBJECT.max()) + 1
#: Own block: arm joints / limits (7), platform x, y, cos, sin (4), goal error (7), last action / limits (11).
OWN = 7 + 4 + 7 + 11
#: Per other robot: relative platform position (2), cos/sin of the relative heading (2), relative
#: end-effector position (3), platform velocity (3).
OTHER = 10
#: Per human slot: present flag, the keypoints (3 each), pelvis velocity (3).
HUMAN = 1 + 3 * N_KEYPOINTS + 3


def human_block_start(n_robots: int) -> int:
    """Index of the first value of the human block in the observation of ``n_robots`` robots."""
    return OWN + OTHER * (n_robots - 1)


def keypoints_size(n_robots: int, max_humans: int) -> int:
    """Length of the default (``"keypoints"``) observation of ``n_robots`` robots and ``max_humans`` slots."""
    return human_block_start(n_robots) + HUMAN * max_humans + N_OBJECTS


def human_slots(size: int, n_robots: int, what: str) -> int:
    """The number of human slots of a keypoints observation of ``size`` values; ``ValueError`` (prefixed
    ``what``) when ``size`` is no such layout for ``n_robots`` robots."""
    start = human_block_start(n_robots)
    slots, rest = divmod(size - start - N_OBJECTS, HUMAN)
    if slots < 0 or rest:
        raise ValueError(f"{what}: an observation of {size} values is not the keypoints layout of {n_robots} robots "
                         f"({start} + {HUMAN} per human slot + {N_OBJECTS})")
    return slots


def hide_humans(obs: np.ndarray, n_robots: int) -> np.ndarray:
    """A copy of ``obs`` (one observation or a batch, last axis the keypoints layout) as it would be with no
    human in the world: every human slot padding, every distance at :data:`DISTANCE_CAP`. The input of a
    policy that leaves the humans to a shield (``train.py --no-observe-humans``)."""
    obs = np.array(obs, dtype=np.float32, copy=True)
    start = human_block_start(n_robots)
    slots = human_slots(obs.shape[-1], n_robots, "hide_humans")
    obs[..., start:start + HUMAN * slots] = 0.0
    obs[..., obs.shape[-1] - N_OBJECTS:] = DISTANCE_CAP
    return obs
