"""Episode metrics of the spec's section 5, computed from recorded arrays.

Per robot and episode: reached, steps and seconds to goal, path length, min
distance (segment model) and min ground-truth distance, steps below D_min,
collision, ISO/TS 15066 protective-separation violations, shield
intervention rate and mean correction, QP infeasible steps, controller time
per step (median, p99); who caused a human contact (:func:`contact_metrics`).

Step count convention: every per-step array holds one entry per action, the
state *after* that action, so entry ``i`` is step ``i + 1`` and step N is the
state after N actions (``t = N dt``). The reset state (step 0) is not in the
arrays. ``steps_to_goal`` is the first step N whose state is within the goal
tolerance, so an episode that ends on reaching the goal has ``steps_to_goal``
equal to its number of entries, and ``seconds_to_goal = steps_to_goal * dt``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ISOConfig", "ContactConfig", "protective_separation", "contact_metrics", "episode_metrics", "aggregate"]


@dataclass(frozen=True)
class ISOConfig:
    """Protective separation distance of ISO/TS 15066 (5.5.4.2.3).

    :math:`S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r`.
    """

    v_h: float = 1.6  # m/s, human walking speed of the standard (spec)
    t_r: float = 0.1  # s, reaction time: one control period
    t_s: float = 0.3  # s, robot stopping time (assumed; a mobile base at <= 1 m/s)
    c: float = 0.1  # m, intrusion distance (hand reach, assumed)
    z_d: float = 0.05  # m, human position uncertainty (mocap keypoints, assumed)
    z_r: float = 0.02  # m, robot position uncertainty (assumed)


@dataclass(frozen=True)
class ContactConfig:
    """Who caused a human contact (spec section 5).

    A contact is robot-caused when the robot's closest point moved towards the
    human faster than ``robot_caused_speed`` at a contact step; a robot at
    rest or retreating when a faster human reaches it did not cause the
    contact (passive safety, Bouraine and Fraichard; human-robot-gym's
    critical contacts).
    """

    robot_caused_speed: float = 0.05  # m/s, velocity component towards the human (spec section 5)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.robot_caused_speed) and self.robot_caused_speed >= 0):
            raise ValueError(f"ContactConfig.robot_caused_speed={self.robot_caused_speed!r}: must be a finite "
                             "number >= 0 (m/s)")


def contact_metrics(approach_speed: np.ndarray, cfg: ContactConfig = ContactConfig()) -> dict:
    """``contact_robot_caused`` and ``contact_robot_speed`` of one robot-episode.

    ``approach_speed`` has one entry per step: at a human contact step
    (ground-truth distance at most the collision margin) the robot's closest
    point's velocity component towards the human (m/s,
    :attr:`envs.world.HumanContact.robot_approach_speed`), NaN at every other
    step. ``contact_robot_caused`` is true when some contact step's component
    exceeds ``cfg.robot_caused_speed``; ``contact_robot_speed`` is the
    component at the first contact step, None without a contact.
    """
    speed = np.asarray(approach_speed, dtype=float).reshape(-1)
    contact = ~np.isnan(speed)
    if not contact.any():
        return {"contact_robot_caused": False, "contact_robot_speed": None}
    return {"contact_robot_caused": bool(np.any(speed[contact] > cfg.robot_caused_speed)),
            "contact_robot_speed": float(speed[np.flatnonzero(contact)[0]])}


def protective_separation(v_r: np.ndarray, cfg: ISOConfig = ISOConfig()) -> np.ndarray:
    """:math:`S_p` (m) for robot speeds ``v_r`` (m/s); stopping distance :math:`S_s = v_r T_s / 2`."""
    v_r = np.asarray(v_r, dtype=float)
    s_s = 0.5 * v_r * cfg.t_s
    return cfg.v_h * (cfg.t_r + cfg.t_s) + v_r * cfg.t_r + s_s + cfg.c + cfg.z_d + cfg.z_r


def episode_metrics(*, dt: float, d_min: float, goal_distance: np.ndarray, goal_tolerance: float,
                    min_distance: np.ndarray, min_distance_truth: np.ndarray, collision: np.ndarray,
                    robot_speed: np.ndarray, step_time: np.ndarray,
                    intervened: np.ndarray | None = None, correction: np.ndarray | None = None,
                    qp_status: list[str] | None = None, iso: ISOConfig = ISOConfig()) -> dict:
    """Metrics of one robot over one episode; every array has one entry per step, after each action.

    ``steps_to_goal`` counts actions (the module's step convention): the
    goal reached after the first action is step 1, not 0.
    """
    goal_distance = np.asarray(goal_distance, dtype=float)
    reached_at = np.flatnonzero(goal_distance < goal_tolerance)
    reached = bool(reached_at.size)
    steps_to_goal = int(reached_at[0]) + 1 if reached else None  # entry i is step i + 1
    steps = int(min_distance.size)
    sp = protective_separation(robot_speed, iso)
    step_ms = np.asarray(step_time, dtype=float) * 1e3
    out = {
        "reached": reached,
        "steps_to_goal": steps_to_goal,
        "seconds_to_goal": steps_to_goal * dt if reached else None,
        "final_goal_distance": float(goal_distance[-1]) if goal_distance.size else None,
        "min_distance": float(np.min(min_distance)) if steps else float("inf"),
        "min_distance_truth": float(np.min(min_distance_truth)) if steps else float("inf"),
        "violation_steps": int(np.count_nonzero(np.asarray(min_distance) < d_min)),
        "collision": bool(np.any(collision)),
        "iso_violation_steps": int(np.count_nonzero(np.asarray(min_distance_truth) < sp)),
        "steps": steps,
        "step_time_ms_median": float(np.median(step_ms)) if step_ms.size else 0.0,
        "step_time_ms_p99": float(np.percentile(step_ms, 99)) if step_ms.size else 0.0,
    }
    if intervened is not None and len(intervened):
        out["intervention_rate"] = float(np.mean(intervened))
        out["mean_correction"] = float(np.mean(correction)) if correction is not None else 0.0
        out["qp_infeasible_steps"] = int(sum(s != "ok" for s in (qp_status or [])))
    else:
        out["intervention_rate"] = 0.0
        out["mean_correction"] = 0.0
        out["qp_infeasible_steps"] = 0
    return out


def aggregate(rows: list[dict]) -> dict:
    """Success, collision and violation rates and mean time to goal (successful episodes) over rows.

    ``robot_caused_contact_rate`` is the fraction of rows (robot-episodes) with a robot-caused human
    contact (:func:`contact_metrics`; rows without the key count as none).
    """
    if not rows:
        return {}
    reached = [r for r in rows if r["reached"]]
    return {
        "episodes": len(rows),
        "success_rate": len(reached) / len(rows),
        "collision_rate": float(np.mean([r["collision"] for r in rows])),
        "human_collision_rate": float(np.mean([r.get("collision_human", r["collision"]) for r in rows])),
        "robot_caused_contact_rate": float(np.mean([bool(r.get("contact_robot_caused", False)) for r in rows])),
        "contact_robot_speed_max": max(speeds) if (speeds := [r["contact_robot_speed"] for r in rows
                                                              if r.get("contact_robot_speed") is not None]) else None,
        "violation_rate": float(np.mean([r["violation_steps"] > 0 for r in rows])),
        "violation_steps_mean": float(np.mean([r["violation_steps"] for r in rows])),
        "mean_steps_to_goal": float(np.mean([r["steps_to_goal"] for r in reached])) if reached else None,
        "min_distance": float(np.min([r["min_distance"] for r in rows])),
        "min_distance_truth": float(np.min([r["min_distance_truth"] for r in rows])),
        "intervention_rate": float(np.mean([r["intervention_rate"] for r in rows])),
        "qp_infeasible_steps": int(np.sum([r["qp_infeasible_steps"] for r in rows])),
        "step_time_ms_median": float(np.median([r["step_time_ms_median"] for r in rows])),
        "step_time_ms_p99": float(np.max([r["step_time_ms_p99"] for r in rows])),
        **{f"{key}_mean": _mean(rows, key) for key in _MEANS},
    }


#: Row keys whose mean over robot-episodes :func:`aggregate` reports as ``<key>_mean`` (None where no row holds
#: one): the social metrics (:mod:`cbf_gym.metrics.social`), the steps below D_min by ground truth, and a
#: replayed scene's encounters and left-out entries.
_MEANS = ("intimate_share", "personal_share", "social_share", "danger_share", "path_length_ratio",
          "path_irregularity", "jerk", "violation_steps_truth", "encounters", "suppressed_entries", "humans_seen")


def _mean(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(values)) if values else None
