r"""How a robot treats people, beyond whether it touches them: the social metrics the field reports.

Per robot and episode, from per-step arrays (one entry per action, the state after it, as
:mod:`cbf_gym.metrics.episode`):

- ``intimate_share``, ``personal_share``, ``social_share``: the share of steps in which the nearest human's
  pelvis lies within 0.45 m, 0.45-1.2 m and 1.2-3.6 m of the robot's platform footprint, in the floor plane
  (HuNavSim's thresholds, Pérez-Higueras et al. 2023, after Hall's proxemics; HuNavSim measures centre to
  centre, our platform is 1 m long, so the distance is to the footprint);
- ``danger_share``: the share of steps in which the ground-truth gap to a human is below 0.2 m (CrowdNav's
  danger, Chen et al. 2019: "discomfort" closer than 0.2 m);
- ``path_length`` (m, the platform centre) and ``path_length_ratio``: the path over the straight line from
  the platform's start to where it ended (1: straight; undefined, None, when it did not move);
- ``path_irregularity``: the total turn of the platform's velocity direction per metre travelled (rad/m;
  SocNavBench's path irregularity, Biswas et al. 2022, in its per-metre form);
- ``jerk``: the mean magnitude of the platform's jerk, the third finite difference of its position over
  :math:`\Delta t^3` (m/s³);
- ``time_to_goal`` (s) is the spec's ``seconds_to_goal`` (:func:`cbf_gym.metrics.episode_metrics`).

A step with no human has no nearest one: it counts in no zone (the shares' denominator is every step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SocialConfig", "footprint_distances", "social_metrics", "SOCIAL_KEYS"]

#: The keys :func:`social_metrics` adds to a summary row.
SOCIAL_KEYS = ("intimate_share", "personal_share", "social_share", "danger_share", "path_length_ratio",
               "path_irregularity", "jerk")


@dataclass(frozen=True)
class SocialConfig:
    """The zones' limits (m; HuNavSim's) and CrowdNav's danger distance; the speed below which the platform has
    no heading (path irregularity)."""

    intimate: float = 0.45
    personal: float = 1.2
    social: float = 3.6
    danger: float = 0.2
    moving_speed: float = 0.05  # m/s

    def __post_init__(self) -> None:
        if not (0 < self.intimate < self.personal < self.social) or not (self.danger >= 0 and self.moving_speed >= 0):
            raise ValueError(f"SocialConfig: need 0 < intimate < personal < social and danger, moving_speed >= 0, "
                             f"got {self}")


def footprint_distances(points: np.ndarray, pose: np.ndarray, length: float, width: float) -> np.ndarray:
    """Floor-plane distances (m) of ``points`` (..., 2) to the rectangle ``length`` x ``width`` centred at
    ``pose`` = (x, y, theta) along its heading; 0 inside."""
    x, y, theta = (float(v) for v in pose)
    c, s = np.cos(theta), np.sin(theta)
    rel = np.asarray(points, dtype=float) - np.array([x, y])
    local = np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], axis=-1)
    outside = np.maximum(np.abs(local) - np.array([0.5 * length, 0.5 * width]), 0.0)
    return np.hypot(outside[..., 0], outside[..., 1])


def social_metrics(nearest: np.ndarray, gap_truth: np.ndarray, platform: np.ndarray, start: np.ndarray, dt: float,
                   cfg: SocialConfig = SocialConfig()) -> dict:
    """The social metrics of one robot-episode (module docstring).

    Args:
        nearest: Each step's distance (m) from the platform footprint to the nearest human's pelvis in the
            floor plane (:func:`footprint_distances`; inf with no human), shape (N,).
        gap_truth: Each step's ground-truth distance (m) to the nearest human (inf with none), shape (N,).
        platform: The platform centre (x, y) after every step (m), shape (N, 2).
        start: The platform centre at reset (x, y) (m).
        dt: Control period (s).
    """
    nearest = np.asarray(nearest, dtype=float).reshape(-1)
    gap = np.asarray(gap_truth, dtype=float).reshape(-1)
    n = max(nearest.size, 1)
    path = np.concatenate([np.asarray(start, dtype=float).reshape(1, 2), np.asarray(platform, dtype=float)])
    moves = np.diff(path, axis=0)
    lengths = np.hypot(moves[:, 0], moves[:, 1])
    length = float(lengths.sum())
    straight = float(np.hypot(*(path[-1] - path[0])))
    moving = lengths > cfg.moving_speed * dt
    headings = np.arctan2(moves[moving, 1], moves[moving, 0])
    turn = float(np.abs(np.angle(np.exp(1j * np.diff(headings)))).sum()) if headings.size > 1 else 0.0
    jerk = np.diff(path, n=3, axis=0) / dt ** 3 if len(path) >= 4 else np.zeros((0, 2))
    return {
        "intimate_share": float(np.count_nonzero(nearest < cfg.intimate) / n),
        "personal_share": float(np.count_nonzero((nearest >= cfg.intimate) & (nearest < cfg.personal)) / n),
        "social_share": float(np.count_nonzero((nearest >= cfg.personal) & (nearest < cfg.social)) / n),
        "danger_share": float(np.count_nonzero(gap < cfg.danger) / n),
        "path_length": length,
        "path_length_ratio": length / straight if straight > 1e-9 else None,
        "path_irregularity": turn / length if length > 1e-9 else 0.0,
        "jerk": float(np.hypot(jerk[:, 0], jerk[:, 1]).mean()) if len(jerk) else 0.0,
    }
