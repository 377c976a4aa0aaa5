r"""The one shield step: every policy's action goes through :meth:`Shield.step`.

A :class:`Shield` follows one env (one stream of world snapshots) and owns
the whole per-robot step, for every caller alike: the Gymnasium and
PettingZoo wrappers (:mod:`shields`), the DCBF agents (``paper``, ``ours``,
...), trained policies (:class:`agents.sb3_agent.SB3Agent`) and the residual
wrapper. Per robot and control step it

1. takes ``dt``, ``D_min`` and the robot's limits from the world it runs in
   (the snapshot's :class:`~cbf_gym.config.WorldConfig` and
   :class:`~cbf_gym.config.RobotConfig`); a shield built for another world
   raises a ``ValueError`` naming both values;
2. holds and ages lost human tracks (:class:`cbf_gym.shield.tracking.TrackedWorld`,
   once per snapshot, shared by the robots of the step);
3. checks the reference action: a wrong shape raises ``ValueError``; NaN or
   inf is replaced by the safe stop (zero velocity) as the QP's reference and
   flagged (``invalid_action``), never forwarded;
4. stops (reference 0) while a human is out there that was never observed
   (``unknown_humans``); the QP may still move the robot away from the others;
5. builds the obstacle set of the snapshot (humans with their lost-track
   margins, and by default the other robots);
6. solves the mode's QP (:class:`cbf_gym.shield.filter.SafetyFilter`);
7. reports it: :attr:`ShieldStep.report` is ``info["shield"]``.

``info["shield"]`` holds ``intervened``, ``correction``
(:math:`\|W(\nu-\nu_{ref})\|`), ``active_rows`` (DCBF rows at their bound),
``rows`` (DCBF rows), ``slack`` (largest row slack of a relaxed solve, or the
DCLF slack), ``status`` (``ok``, ``relaxed``, ``failed``), ``invalid_action``,
``action_clipped`` (the reference exceeded the speed limits; the QP brings it
within them), ``lost_tracks`` (humans with a keypoint not observed this
step), ``unknown_humans``, ``max_track_age`` (s), ``solve_time`` (s, the whole
step) and ``min_distance_model`` (m, segment model). The ``predictive`` mode
adds ``horizon_status`` (the status of every predicted step's rows),
``horizon_rows``, ``horizon_slack`` (m) and ``protective_stop`` (a track lost
longer than ``PredictiveConfig.lost_track_timeout``: the safe stop).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig, world_parameter
from cbf_gym.modes import DEFAULT_MODE, SHIELD_MODES, shield_mode
from cbf_gym.shield.filter import FilterResult, SafetyFilter
from cbf_gym.shield.tracking import TrackedWorld

__all__ = ["Shield", "ShieldStep", "shield_config", "shield_report", "DEFAULT_MODE", "SHIELD_NAMES"]

#: The names a shield is chosen by (``train.py --shield``, ``<agent>@<shield>``, a model's ``config.json``):
#: ``none`` (no shield), ``default`` (the product's shield) or a mode of :data:`cbf_gym.modes.MODES`.
SHIELD_NAMES = ("none", "default", *SHIELD_MODES)


def shield_config(mode: str | None = None, **config: Any) -> ShieldConfig:
    """The product's :class:`ShieldConfig` for ``mode`` (default :data:`DEFAULT_MODE`) with overrides.

    The shields built from it (``SafetyShield``, ``ParallelSafetyShield``, a
    trained model's, ``train.py``'s) are passive by default (``passive=True``:
    a robot point within D_min of a human never moves towards it, even when
    the QP is relaxed; ``docs/safety.md``); ``passive=False`` gives the mode's
    rows alone, as the paper's agents use them. Unknown modes and option names
    are ``ValueError``\\ s that list the known ones.
    """
    config.setdefault("passive", True)
    mode = DEFAULT_MODE if mode in (None, "default") else mode
    if mode not in SHIELD_MODES:
        raise ValueError(f"unknown shield mode {mode!r}; known modes: {', '.join(SHIELD_MODES)}")
    known = {f.name for f in fields(ShieldConfig)}
    unknown = sorted(set(config) - known)
    if unknown:
        raise ValueError(f"unknown shield option(s) {unknown}; known options: {sorted(known)}")
    return replace(ShieldConfig(**config), mode=mode)


_NO_TRACK_LOSS = {"lost_tracks": 0, "unknown_humans": 0, "max_track_age": 0.0}


def shield_report(result: FilterResult, invalid: bool = False, clipped: bool = False,
                  tracks: dict[str, Any] | None = None) -> dict[str, Any]:
    """``info["shield"]`` of one step (the keys listed in this module's docstring)."""
    qp = result.qp
    slack = float(qp.row_slack.max()) if qp.row_slack.size else 0.0
    tracks = tracks or _NO_TRACK_LOSS
    return {
        "intervened": bool(result.intervened or invalid or tracks["unknown_humans"]),
        "correction": result.correction,
        "active_rows": int(np.count_nonzero(qp.active)),
        "rows": int(qp.n_rows),
        "slack": max(slack, float(qp.slack)),
        "status": qp.status,
        "invalid_action": bool(invalid),
        "action_clipped": bool(clipped),
        **tracks,
        "solve_time": result.time,
        "min_distance_model": result.min_distance,
        **_horizon_report(result),
    }


def _horizon_report(result: FilterResult) -> dict[str, Any]:
    """The predictive mode's extra keys (:class:`cbf_gym.shield.predictive.PredictiveResult`); none for the others."""
    if not hasattr(result, "horizon_status"):
        return {}
    return {"horizon_status": result.horizon_status, "horizon_rows": result.horizon_rows,
            "horizon_slack": result.horizon_slack, "protective_stop": bool(result.protective_stop)}


def _make_filter(config: ShieldConfig, robot: RobotConfig | None, world: WorldConfig | None,
                 compiled: bool) -> SafetyFilter:
    """The mode's filter: :class:`SafetyFilter`, or the predictive shield for a horizon mode."""
    if shield_mode(config.mode).horizon:
        from cbf_gym.shield.predictive import PredictiveFilter

        return PredictiveFilter(config, robot, world, compiled=compiled)  # type: ignore[return-value]
    return SafetyFilter(config, robot, world, compiled=compiled)


@dataclass(frozen=True)
class ShieldStep:
    """What :meth:`Shield.step` decided: the action to apply, ``info["shield"]`` and the filter's result."""

    action: np.ndarray
    report: dict[str, Any]
    result: FilterResult


class Shield:
    """The shield of one env: tracks, world parameters and the DCBF QP of each robot's step.

    Args:
        config: The QP's settings (:func:`shield_config`); default the
            :data:`DEFAULT_MODE` shield.
        robot, world: The robot's limits and the world's ``dt`` and ``D_min``.
            ``None`` (the default, and what agents use): the world's own, read
            from the first snapshot (:attr:`envs.world.WorldSnapshot.config`).
            Given (the wrappers pass their env's): every snapshot must agree,
            else ``ValueError`` naming both values.
        compiled: The compiled kernels (default) or the numpy reference.

    :meth:`reset` at every episode.
    """

    def __init__(self, config: ShieldConfig | None = None, robot: RobotConfig | None = None,
                 world: WorldConfig | None = None, *, compiled: bool = True) -> None:
        self.config = config or shield_config()
        self.compiled = bool(compiled)
        self._horizon = shield_mode(self.config.mode).horizon  # the predictive mode: a stateful, predicting filter
        self.tracked = TrackedWorld(self.config.lost_track_speed, self.config.lost_track_reach)
        self._robot, self._world = robot, world
        self.filter: SafetyFilter | None = None
        self._bound: tuple[Any, Any] | None = None  # the (world, robot) config objects the filter was checked for
        if world is not None:
            self.filter = _make_filter(self.config, robot, world, self.compiled)

    @property
    def mode(self) -> str:
        return self.config.mode

    def reset(self) -> None:
        """Start an episode: forget every track (and, in the predictive mode, the humans' estimates and plans)."""
        self.tracked.reset()
        if self.filter is not None and self._horizon:
            self.filter.reset()

    # -- world parameters -------------------------------------------------------
    def bind(self, world: Any) -> SafetyFilter:
        """The filter for the world of snapshot ``world``; checks (once per config object) that they agree."""
        w_cfg = getattr(world, "config", None)
        r_cfg = getattr(world, "robot_config", None)
        if self.filter is not None and self._bound is not None and self._bound[0] is w_cfg \
                and self._bound[1] is r_cfg:
            return self.filter
        if w_cfg is None:  # a snapshot made by hand: only its dt is known
            w_cfg = self._world or WorldConfig(dt=float(world.dt))
        world_parameter("the snapshot's dt", float(world.dt), w_cfg.dt)
        if self._world is not None:
            for name in ("dt", "d_min"):
                world_parameter(name, getattr(self._world, name), getattr(w_cfg, name))
        robot = world_parameter("robot", self._robot, r_cfg) or RobotConfig()
        if self.filter is None or self.filter.world != w_cfg or self.filter.robot != robot:
            self.filter = _make_filter(self.config, robot, w_cfg, self.compiled)
        self._bound = (getattr(world, "config", None), r_cfg)
        return self.filter

    def view(self, world: Any) -> tuple[Any, dict[str, Any]]:
        """The snapshot as the shield sees it (lost tracks held and aged) and the track report."""
        return self.tracked(world)

    # -- the step ----------------------------------------------------------------
    def step(self, world: Any, robot_index: int, action: Any, *, who: str = "the policy") -> ShieldStep:
        """The safe action of robot ``robot_index`` for the reference ``action`` in snapshot ``world``.

        ``action`` is the policy's joint velocities (11,), in physical units;
        ``who`` names it in errors.
        """
        filt = self.bind(world)
        view, tracks = self.tracked(world)
        size = filt.limits.size
        nu_ref = np.asarray(action, dtype=float)
        if nu_ref.shape != (size,):
            raise ValueError(f"action of {who}: expected shape ({size},), got {nu_ref.shape}")
        invalid = not np.isfinite(nu_ref).all()
        if invalid:
            nu_ref = np.zeros(size)  # never forwarded: the safe stop is the QP's reference
        # Beyond the limits (float32 rounding of the env's Box bounds aside); the QP brings it within them.
        clipped = not invalid and bool(np.any(np.abs(nu_ref) > filt.speed_bound))
        if tracks["unknown_humans"]:
            nu_ref = np.zeros(size)  # someone is out there and was never seen: stop (the QP may still evade others)
        cfg = self.config
        obstacles = view.obstacles(robot_index, include_robots=cfg.include_other_robots,
                                   lost_track_speed=cfg.lost_track_speed)
        if self._horizon:  # the predictive mode: the humans as tracked, and which robot plans
            result = filt(view.robots[robot_index], obstacles, nu_ref, view.targets[robot_index],
                          (view.time, view.human_keypoints, view.human_velocity, view.age), robot_index)
        else:
            result = filt(view.robots[robot_index], obstacles, nu_ref, target=view.targets[robot_index])
        return ShieldStep(result.action, shield_report(result, invalid, clipped, tracks), result)
