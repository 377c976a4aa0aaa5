r"""Egocentric, permutation-invariant human features: the observation option ``observation="egocentric"``.

The default observation (``"keypoints"``, :mod:`envs.mobile_cbf_v0`) carries
every keypoint of up to ``max_humans_obs`` humans in scenario order, padded:
420 of 459 inputs for 8 humans, which no policy learned to use
(``docs/rl.md``). The egocentric layout replaces that block by what the
shield itself looks at: for each human, the closest pair between the robot's
segment model and the human's skeleton (the pair of eq. 24, its distance rate
and its threat index, eqs. 25-27), in the robot's platform frame. The humans
are sorted by that distance and the nearest :data:`SLOTS` kept, so the
features do not depend on the order, the number or the identity of the humans.

One slot (:data:`FEATURES` values), for human :math:`h` with closest pair
:math:`(P, Q)` (:math:`P` on robot object :math:`i`, :math:`Q` on the human),
:math:`d = \|P - Q\|`, :math:`n = (P - Q)/d`, :math:`v = V_r(P) - V_h(Q)`:

=====  ==========================================================================
index  content
=====  ==========================================================================
0      present flag (1.0; 0.0 for an empty slot)
1      :math:`d` (m), capped at :data:`envs.observation.DISTANCE_CAP`
2      distance rate :math:`\dot d = n \cdot v` (m/s; negative: closing)
3      threat index :math:`k` of the pair (eqs. 25-27), capped at :data:`THREAT_CAP`
4-6    :math:`Q - P` in the platform frame (m)
7-9    :math:`V_h(Q)` in the platform frame (m/s)
10-13  one-hot robot object :math:`i` of :math:`P` (platform, link 1-3)
=====  ==========================================================================

The robot's velocity is its last applied action (``snapshot.robot_velocity``)
through its keypoint Jacobians; a human's, the tracker's (past observations
only). A human whose track is lost (non-finite keypoints) is left out: the
shield, not the observation, holds lost tracks (:mod:`cbf_gym.shield.tracking`).
Empty slots are zeros with distance :data:`~envs.observation.DISTANCE_CAP`.

The env (``parallel_env(observation="egocentric")``), the training vector env
and :class:`agents.sb3_agent.SB3Agent` all build this layout with
:func:`egocentric_observation`, from the default one.
"""

from __future__ import annotations

import numpy as np

from cbf_gym.config import ShieldConfig
from cbf_gym.core.obstacles import BODY_HUMAN, ObstacleSet
from cbf_gym.core.pairs import pair_geometry
from envs.humans import skeleton_segments
from envs.observation import (DISTANCE_CAP, N_OBJECTS, OTHER, OWN, human_block_start, human_slots,
                              keypoints_size)

__all__ = ["OBSERVATIONS", "SLOTS", "FEATURES", "THREAT_CAP", "human_features", "egocentric_observation",
           "observation_size"]

#: Observation layouts of the env: every keypoint (default), or the egocentric features of this module.
OBSERVATIONS = ("keypoints", "egocentric")
#: Humans kept, nearest first.
SLOTS = 4
#: Values per human slot (the table of the module docstring).
FEATURES = 14
#: The threat index is capped here in the observation (the shield's cap, 1e6, would swamp a network).
THREAT_CAP = 10.0


def human_features(snapshot, robot_index: int, distance_cap: float = DISTANCE_CAP) -> np.ndarray:
    """The human slots of robot ``robot_index`` in ``snapshot``, shape (:data:`SLOTS`, :data:`FEATURES`);
    distances capped at ``distance_cap`` (default :data:`envs.observation.DISTANCE_CAP`)."""
    out = np.zeros((SLOTS, FEATURES))
    out[:, 1] = distance_cap
    kp, vel = snapshot.human_keypoints, snapshot.human_velocity
    if kp.shape[0] == 0:
        return out
    seen = np.isfinite(kp).all(axis=(1, 2)) & np.isfinite(vel).all(axis=(1, 2))
    humans = np.flatnonzero(seen)
    if humans.size == 0:
        return out
    state = snapshot.robots[robot_index]
    kp, vel = kp[humans], vel[humans]
    seg_a, seg_b = skeleton_segments(kp.shape[1]).T  # the spec's 13, or 15 with the feet
    h, n_seg = humans.size, seg_a.size
    segments = ObstacleSet.trusted(
        np.ascontiguousarray(kp[:, seg_a].reshape(-1, 3)), np.ascontiguousarray(kp[:, seg_b].reshape(-1, 3)),
        np.ascontiguousarray(vel[:, seg_a].reshape(-1, 3)), np.ascontiguousarray(vel[:, seg_b].reshape(-1, 3)),
        np.repeat(np.arange(h), n_seg), np.full(h * n_seg, BODY_HUMAN))
    config = snapshot.config
    # The pairs and threat index as the shield computes them, under the robot's last applied action.
    pairs = pair_geometry(state, segments, snapshot.robot_velocity[robot_index], float(config.d_min),
                          float(config.dt), ShieldConfig.k_max, compiled=True)
    distance, p, q, normal, v_robot, v_human, k = (pairs.distance, pairs.p, pairs.q, pairs.normal, pairs.v_robot,
                                                   pairs.v_obstacle, pairs.k)
    flat = distance.reshape(N_OBJECTS, h, n_seg).transpose(1, 0, 2).reshape(h, -1)  # (h, objects x segments)
    best = np.argmin(flat, axis=1)
    obj, seg = np.divmod(best, n_seg)
    col = np.arange(h) * n_seg + seg  # the pair's column in pair_geometry's (object, M) arrays
    dist = distance[obj, col]
    order = np.argsort(dist, kind="stable")[:SLOTS]
    obj, col, dist = obj[order], col[order], dist[order]
    th = state.q[2]
    cos, sin = np.cos(th), np.sin(th)
    rot = np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]])  # world -> platform frame
    m = order.size
    out[:m, 0] = 1.0
    out[:m, 1] = np.minimum(dist, distance_cap)
    out[:m, 2] = np.einsum("ij,ij->i", normal[obj, col], v_robot[obj, col] - v_human[obj, col])
    out[:m, 3] = np.minimum(k[obj, col], THREAT_CAP)
    out[:m, 4:7] = (q[obj, col] - p[obj, col]) @ rot.T
    out[:m, 7:10] = v_human[obj, col] @ rot.T
    out[np.arange(m), 10 + obj] = 1.0
    return out


def observation_size(n_robots: int, observation: str, max_humans: int) -> int:
    """Length of layout ``observation`` (one of :data:`OBSERVATIONS`) for ``n_robots`` robots, the keypoints
    layout holding ``max_humans`` human slots."""
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation={observation!r}: known layouts {', '.join(OBSERVATIONS)}")
    if observation == "keypoints":
        return keypoints_size(n_robots, max_humans)
    return OWN + OTHER * (n_robots - 1) + SLOTS * FEATURES + N_OBJECTS


def egocentric_observation(obs: np.ndarray, snapshot, robot_index: int) -> np.ndarray:
    """Robot ``robot_index``'s observation ``obs`` (the default layout) with its human block replaced by
    :func:`human_features` (own state, other robots and distances unchanged), float32."""
    obs = np.asarray(obs, dtype=np.float32)
    if obs.ndim != 1:
        raise ValueError(f"egocentric_observation: one robot's observation (1-D), got shape {obs.shape}")
    human_slots(obs.shape[-1], snapshot.n_robots, "egocentric_observation")  # raises on a foreign layout
    start = human_block_start(snapshot.n_robots)
    features = human_features(snapshot, robot_index)
    return np.concatenate([obs[:start], features.ravel().astype(np.float32), obs[obs.shape[-1] - N_OBJECTS:]])
