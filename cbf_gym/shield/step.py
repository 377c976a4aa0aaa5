r"""The one shield step: every policy's action goes through :meth:`Shield.step`.

A :class:`Shield` follows one env (one stream of world snapshots) and owns the whole per-robot step, for
every caller alike: the Gymnasium and PettingZoo wrappers (:mod:`shields`), the DCBF agents (``paper``,
``ours``, ...) and any agent put through a shield (``agents.make_agent("<agent>@<shield>")``, trained
policies among them). Per robot and control step it

1. takes ``dt``, ``D_min`` and the robot's limits from the world it runs in (the snapshot's
   :class:`~cbf_gym.config.WorldConfig` and :class:`~cbf_gym.config.RobotConfig`); a shield built for
   another world raises a ``ValueError`` naming both values;
2. holds and ages lost human tracks (:class:`cbf_gym.shield.tracking.TrackedWorld`, once per snapshot,
   shared by the robots of the step) and, in a look-ahead mode, predicts the humans (its
   :class:`~cbf_gym.lookahead.prediction.HumanPredictor`, once per snapshot);
3. decides the safe stop, in this one place: a reference of the wrong shape raises ``ValueError``; NaN or
   inf is replaced by the safe stop (zero velocity) as the QP's reference and flagged (``invalid_action``),
   never forwarded; a human out there that was never observed stops it too (``unknown_humans``; the QP may
   still move the robot away from the others); a track lost longer than
   ``LookaheadConfig.lost_track_timeout`` ends in the protective stop (the safe stop, no solve:
   ``protective_stop``);
4. builds the obstacle set of the snapshot (humans with their lost-track margins, and by default the other
   robots) and runs the robot's :class:`~cbf_gym.shield.filter.SafetyFilter` (reference, rows, one solve);
5. reports it: :attr:`ShieldStep.report` is ``info["shield"]``.

``info["shield"]`` holds ``intervened``, ``correction`` (:math:`\|W(\nu-\nu_{ref})\|`), ``active_rows``
(DCBF rows at their bound), ``rows`` (DCBF rows), ``slack`` (largest row slack of a relaxed solve, or the
DCLF slack), ``status`` (``ok``, ``relaxed``, ``failed``), ``invalid_action``, ``action_clipped`` (the
reference exceeded the speed limits; the QP brings it within them), ``lost_tracks`` (humans with a keypoint
not observed this step), ``unknown_humans``, ``max_track_age`` (s) and ``min_distance_model`` (m, segment
model). A look-ahead mode adds ``search_steered`` (the search replaced the reference's platform motion),
``search_shortfall`` (m: how far the chosen way's worst predicted clearance falls short of the wanted
separation; 0 when it keeps it) and ``protective_stop``. Wall-clock times stay out of it (the same seed
gives the same report); ``report_timing=True`` adds ``solve_time`` (s, the whole step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig, world_parameter
from cbf_gym.lookahead.prediction import HumanPrediction, HumanPredictor
from cbf_gym.modes import DEFAULT_MODE, SHIELD_MODES, shield_mode
from cbf_gym.shield.filter import FilterResult, SafetyFilter
from cbf_gym.shield.tracking import TrackedWorld

__all__ = ["Shield", "ShieldStep", "shield_config", "shield_report", "DEFAULT_MODE", "SHIELD_NAMES"]

#: The names a shield is chosen by (``train.py --shield``, ``<agent>@<shield>``, a model's ``config.json``):
#: ``none`` (no shield), ``default`` (the product's shield, ``ShieldConfig()``) or a mode of
#: :data:`cbf_gym.modes.MODES` (the default shield's settings in that mode).
SHIELD_NAMES = ("none", "default", *SHIELD_MODES)


def shield_config(name: str | None = None, **options: Any) -> ShieldConfig:
    """The :class:`ShieldConfig` called ``name`` (:data:`SHIELD_NAMES` but ``none``; None: ``default``), with
    ``options`` overriding its fields. Unknown names and options are ``ValueError``\\ s that list the known ones.
    """
    if name not in (None, "default") and name not in SHIELD_MODES:
        known = ", ".join(n for n in SHIELD_NAMES if n != "none")
        raise ValueError(f"unknown shield {name!r}; known shields: {known}")
    known_fields = {f.name for f in fields(ShieldConfig)}
    unknown = sorted(set(options) - known_fields)
    if unknown:
        raise ValueError(f"unknown shield option(s) {unknown}; known options: {sorted(known_fields)}")
    config = ShieldConfig(**options)
    return config if name in (None, "default") else replace(config, mode=name)


_NO_TRACK_LOSS = {"lost_tracks": 0, "unknown_humans": 0, "max_track_age": 0.0}


def shield_report(result: FilterResult, invalid: bool = False, clipped: bool = False,
                  tracks: dict[str, Any] | None = None, timing: bool = False) -> dict[str, Any]:
    """``info["shield"]`` of one step (the keys listed in this module's docstring)."""
    qp = result.qp
    slack = max(qp.row_slack.tolist(), default=0.0)  # a few rows: no numpy reduction
    tracks = tracks or _NO_TRACK_LOSS
    report = {
        "intervened": bool(result.intervened or invalid or tracks["unknown_humans"]),
        "correction": result.correction,
        "active_rows": int(np.count_nonzero(qp.active)),
        "rows": int(qp.n_rows),
        "slack": max(slack, float(qp.slack)),
        "status": qp.status,
        "invalid_action": bool(invalid),
        "action_clipped": bool(clipped),
        **tracks,
        "min_distance_model": result.min_distance,
    }
    if result.lookahead_steps:  # a look-ahead mode
        search = result.search
        report.update(search_steered=result.steered,
                      search_shortfall=max(0.0, search.separation - search.clearance) if result.steered else 0.0,
                      protective_stop=bool(result.protective_stop))
    if timing:
        report["solve_time"] = result.time
    return report


@dataclass(frozen=True)
class ShieldStep:
    """What :meth:`Shield.step` decided: the action to apply, ``info["shield"]`` and the filter's result."""

    action: np.ndarray
    report: dict[str, Any]
    result: FilterResult


class Shield:
    """The shield of one env: tracks, world parameters, the humans' prediction and each robot's QP.

    Args:
        config: The shield's settings; default ``ShieldConfig()``, the product's shield.
        robot, world: The robot's limits and the world's ``dt`` and ``D_min``. ``None`` (the default, and
            what agents use): the world's own, read from the first snapshot
            (:attr:`envs.world.WorldSnapshot.config`). Given (the wrappers pass their env's): every
            snapshot must agree, else ``ValueError`` naming both values.
        predictor: In a look-ahead mode, the humans' predictor (an object with ``dt``, ``reset()`` and
            ``update(time, keypoints, velocity, age, ids=None) -> HumanPrediction``, e.g. a study's subclass of
            :class:`~cbf_gym.lookahead.prediction.HumanPredictor`); ``None``: one built from
            ``config.lookahead`` with the world's ``dt``.
        compiled: The compiled kernels (default) or the numpy reference.
        report_timing: Put the step's wall time in the report (``solve_time``); off, so that the same seed
            gives the same ``info``.

    :meth:`reset` at every episode.
    """

    def __init__(self, config: ShieldConfig | None = None, robot: RobotConfig | None = None,
                 world: WorldConfig | None = None, *, predictor: Any = None, compiled: bool = True,
                 report_timing: bool = False) -> None:
        self.config = config or ShieldConfig()
        if not isinstance(self.config, ShieldConfig):
            raise ValueError(f"config must be a ShieldConfig, got {self.config!r}")
        self.compiled = bool(compiled)
        self.report_timing = bool(report_timing)
        self.tracked = TrackedWorld(self.config.lost_track_speed, self.config.lost_track_reach)
        self._robot, self._world = robot, world
        self.filter: SafetyFilter | None = None
        self._bound: tuple[Any, Any] | None = None  # the (world, robot) config objects the filter was checked for
        self._lookahead = shield_mode(self.config.mode).lookahead
        if predictor is not None and not self._lookahead:
            raise ValueError(f"a predictor was given, but shield mode {self.config.mode!r} does not look ahead")
        self.predictor = predictor
        self._own_predictor = predictor is None
        if world is not None:
            self.filter = self._make_filter(robot, world)

    @property
    def mode(self) -> str:
        return self.config.mode

    def reset(self) -> None:
        """Start an episode: forget every track and the humans' estimates."""
        self.tracked.reset()
        if self.predictor is not None:
            self.predictor.reset()

    # -- world parameters -------------------------------------------------------
    def _make_filter(self, robot: RobotConfig | None, world: WorldConfig) -> SafetyFilter:
        filt = SafetyFilter(self.config, robot, world, compiled=self.compiled)
        if self._lookahead:
            if self._own_predictor:
                if self.predictor is None or self.predictor.dt != filt.dt:
                    self.predictor = HumanPredictor(filt.dt, self.config.lookahead, self.config.lost_track_speed)
            else:
                world_parameter("the predictor's dt", float(self.predictor.dt), filt.dt)
        return filt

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
            self.filter = self._make_filter(robot, w_cfg)
        self._bound = (getattr(world, "config", None), r_cfg)
        return self.filter

    def view(self, world: Any) -> tuple[Any, dict[str, Any]]:
        """The snapshot as the shield sees it (lost tracks held and aged) and the track report."""
        return self.tracked(world)

    def predict(self, view: Any) -> HumanPrediction | None:
        """The humans of the tracked ``view`` predicted ahead (a look-ahead mode; None otherwise), once per
        snapshot (the robots of one step share it)."""
        if not self._lookahead:
            return None
        if not np.shape(view.human_keypoints)[0]:
            look = self.config.lookahead
            return HumanPrediction.empty(look.envelope_growth, look.lost_track_timeout)
        return self.predictor.update(view.time, view.human_keypoints, view.human_velocity, view.age,
                                     ids=getattr(view, "human_ids", None))

    # -- the step ----------------------------------------------------------------
    def step(self, world: Any, robot_index: int, action: Any, *, who: str = "the policy") -> ShieldStep:
        """The safe action of robot ``robot_index`` for the reference ``action`` in snapshot ``world``.

        ``action`` is the policy's joint velocities (11,), in physical units; ``who`` names it in errors.
        """
        filt = self.bind(world)
        view, tracks = self.tracked(world)
        size = filt.limits.size
        nu_ref = np.asarray(action, dtype=float)
        if nu_ref.shape != (size,):
            raise ValueError(f"action of {who}: expected shape ({size},), got {nu_ref.shape}")
        values = nu_ref.tolist()  # 11 numbers: Python floats beat a numpy call each
        invalid = not all(map(math.isfinite, values))
        # Beyond the limits (float32 rounding of the env's Box bounds aside); the QP brings it within them.
        clipped = not invalid and any(abs(v) > bound for v, bound in zip(values, filt.speed_bound_list))
        if invalid or tracks["unknown_humans"]:
            nu_ref = np.zeros(size)  # the safe stop as the QP's reference (it may still evade the others)
        prediction = self.predict(view)
        cfg = self.config
        obstacles = view.obstacles(robot_index, include_robots=cfg.include_other_robots,
                                   lost_track_speed=cfg.lost_track_speed)
        state, target = view.robots[robot_index], view.targets[robot_index]
        if prediction is not None and prediction.timed_out:  # a track lost past the timeout: the protective stop
            result = filt.stop(state, obstacles, target, prediction)
        else:
            result = filt(state, obstacles, nu_ref, target, prediction)
        return ShieldStep(result.action, shield_report(result, invalid, clipped, tracks, self.report_timing),
                          result)
