r"""One robot's safety QP for one control step: the reference, the row families, one solve.

:meth:`SafetyFilter.__call__` reads as its three steps:

1. **reference**: in a look-ahead mode (``lookahead``, the default) the space-time search over the
   humans' predicted 2 s steers the platform's reference along the clearest way when the reference's own
   path would come within the wanted separation of one
   (:func:`cbf_gym.lookahead.search.search_reference`); in the other modes the reference is the action
   asked for;
2. **rows**: the pairs' geometry and threat index (:func:`cbf_gym.core.pairs.pair_geometry`, lost-track
   margins applied), the pairs the mode selects (:mod:`cbf_gym.shield.selection`), then every row family
   of :data:`cbf_gym.shield.rows.ROW_FAMILIES` (the mode's DCBF rows, the passive rows, the DCLF row);
3. **one solve**: the QP of eq. 11 with those rows inside the box bounds
   (:func:`cbf_gym.core.limits.action_bounds`; :func:`cbf_gym.core.qp.solve_safety_qp`).

The mode's entry of the one table :data:`cbf_gym.modes.MODES` decides steps 1-2; nothing here dispatches on
a mode's name. The robot velocity in the threat index is the velocity the reference would give
(``J_P nu_ref``), so a policy that means to drive into a human is seen as a threat before it moves.

Pair geometry, selection and the DCBF rows run as compiled kernels (:mod:`cbf_gym.kernels.rows`, numba)
unless ``SafetyFilter(..., compiled=False)``; the numpy functions are the readable reference they are tested
against (the same numbers, ``tests/kernels/test_kernels.py``).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.barriers import LinearConstraint
from cbf_gym.core.kinematics import RobotState
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.obstacles import ObstacleSet
from cbf_gym.core.pairs import N_OBJECTS, PairGeometry, compiled_kernels, pair_geometry, with_margin
from cbf_gym.core.qp import QPResult, solve_safety_qp
from cbf_gym.lookahead.prediction import HumanPrediction
from cbf_gym.lookahead.search import SearchResult, search_reference
from cbf_gym.modes import CUTOFF_PAIRS, shield_mode
from cbf_gym.shield.rows import ROW_FAMILIES, RowFamily, StepRows
from cbf_gym.shield.selection import select_rows

__all__ = ["FilterResult", "SafetyFilter", "StepConstraints", "resolve_d_min", "PairGeometry", "pair_geometry",
           "with_margin"]


class StepConstraints(NamedTuple):
    """The rows of one step (:meth:`SafetyFilter.constraints`): ``pairs`` (None without obstacles), the selected
    pairs ``rows`` (R, 2), the stacked rows of the families that relax by a slack (``barrier``), that never
    relax (``hard``) and the goal row (``dclf``); ``object_distance`` (4,) (segment model, before any lost-track
    margin) and ``k_bar`` (4,)."""

    pairs: PairGeometry | None
    rows: np.ndarray
    barrier: LinearConstraint | None
    hard: LinearConstraint | None
    dclf: LinearConstraint | None
    object_distance: np.ndarray
    k_bar: np.ndarray


@dataclass(frozen=True)
class FilterResult:
    r"""What one safety-filter step decided.

    ``nu_ref`` is the action asked for (the safe stop when the shield stopped); ``reference`` the one the QP
    projected (the look-ahead's, when it steered). ``rows`` (R, 2) holds the (object, obstacle segment) pair
    of every DCBF row (for ``blend``, the closest pair of the object), ``object_distance`` (4,) the
    segment-model distance of each robot object to the nearest obstacle, ``k_bar`` (4,) the largest threat
    index per object. With a detection distance (``near``, ``per_body*``) the bodies beyond it are not computed
    (:attr:`SafetyFilter.reach`): ``min_distance`` stays exact, but an object whose nearest body was left
    out reads ``inf`` in ``object_distance``, and their pairs' threat is 0. ``correction`` is :math:`\|W(\nu - \nu_{ref})\|`. ``pairs`` is the step's
    :class:`~cbf_gym.core.pairs.PairGeometry` as the rows saw it (after any lost-track margin), so
    ``pairs.p[i, n]``, ``pairs.q[i, n]`` and ``pairs.k[i, n]`` of a row ``(i, n)`` are its points and threat
    index (what the video overlays draw); ``None`` when there were no obstacles. In a look-ahead mode
    ``prediction`` is the humans' prediction the search read and ``search`` its outcome;
    ``protective_stop`` says the step was the safe stop of a track lost past the timeout.
    """

    action: np.ndarray
    nu_ref: np.ndarray
    qp: QPResult
    rows: np.ndarray
    object_distance: np.ndarray
    k_bar: np.ndarray
    correction: float
    intervened: bool
    time: float
    pairs: PairGeometry | None = None
    reference: np.ndarray | None = None
    prediction: HumanPrediction | None = field(default=None, repr=False)
    search: SearchResult | None = None
    protective_stop: bool = False
    state: RobotState | None = field(default=None, repr=False, compare=False)  # for drawing the look-ahead
    dt: float = 0.1  # s, the look-ahead's step (for drawing)
    lookahead_steps: int = 0  # the look-ahead's steps (for drawing)

    @property
    def status(self) -> str:
        return self.qp.status

    @property
    def min_distance(self) -> float:
        return min(self.object_distance.tolist(), default=math.inf)  # 4 numbers: no numpy reduction

    @property
    def steered(self) -> bool:
        """Whether the look-ahead search replaced the reference's platform motion this step."""
        return self.search is not None and self.search.active

    @property
    def human_paths(self) -> np.ndarray | None:
        """The humans' predicted axes (H, T + 1, 3) at the look-ahead times 0, dt, ..., T dt (for drawing)."""
        return self._drawn[0]

    @property
    def robot_path(self) -> np.ndarray | None:
        """The platform centre over the look-ahead (T + 1, 3): along the search's way when it steered, else the
        applied action held (linearised); for drawing."""
        return self._drawn[1]

    @functools.cached_property
    def _drawn(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        if self.prediction is None or self.state is None or not self.lookahead_steps:
            return None, None
        prediction, state, steps = self.prediction, self.state, self.lookahead_steps
        times = self.dt * np.arange(steps + 1)
        if prediction.future is not None and prediction.future[0].shape[0] == steps:  # what the search saw
            axes = np.concatenate([prediction.centre[None], prediction.future[0]])
        else:
            axes, _ = prediction.at(times)  # (T + 1, H, 2)
        height = np.broadcast_to(0.5 * prediction.top, (times.size, prediction.size))[..., None]
        human_paths = np.concatenate([axes, height], axis=-1).transpose(1, 0, 2)
        centre = state.keypoints[:4].mean(axis=0)
        if self.steered:
            way = self.search.path
            robot_path = np.concatenate([way, np.full((len(way), 1), centre[2])], axis=1)
        else:
            step = (state.keypoint_jacobians[:4].mean(axis=0) @ self.action) * self.dt  # the platform centre's move
            robot_path = centre + np.arange(steps + 1)[:, None] * step
        return human_paths, robot_path


def resolve_d_min(config: ShieldConfig, world: WorldConfig) -> float:
    """D_min of a shield in ``world``: the world's, the one source (``config.d_min`` may only repeat it)."""
    if config.d_min is not None and config.d_min != world.d_min:
        raise ValueError(f"ShieldConfig.d_min={config.d_min!r} differs from the world's WorldConfig.d_min="
                         f"{world.d_min!r}: set D_min once, in the world (WorldConfig(d_min=...)), and leave "
                         "ShieldConfig.d_min at None")
    return float(world.d_min)


class SafetyFilter:
    """Project a reference action through the DCBF QP of one robot (eq. 11), in the mode of ``config``.

    ``world`` gives the control period ``dt`` and ``d_min`` (the world the filter runs in:
    :class:`~cbf_gym.config.WorldConfig`, its one source; ``config.d_min`` may only repeat it), ``robot`` the
    limits; ``families`` the row families (default :data:`~cbf_gym.shield.rows.ROW_FAMILIES`).

    ``compiled`` (default) runs pair geometry, selection and rows as the kernels of
    :mod:`cbf_gym.kernels.rows`; ``False`` runs the numpy reference (the same numbers, slower;
    ``benchmarks/bench_shield.py``). The first compiled step of a process loads the kernels from numba's disk
    cache, or compiles them once when the cache is empty (times: ``docs/benchmarks.md``).
    """

    def __init__(self, config: ShieldConfig | None = None, robot: RobotConfig | None = None,
                 world: WorldConfig | None = None, *, compiled: bool = True,
                 families: tuple[RowFamily, ...] = ROW_FAMILIES) -> None:
        if world is not None and not isinstance(world, WorldConfig):
            raise ValueError(f"world must be a WorldConfig (its dt and d_min), got {world!r}")
        self.config = config or ShieldConfig()
        self.robot = robot or RobotConfig()
        self.world = world or WorldConfig()
        self.mode = shield_mode(self.config.mode)
        self.dt = float(self.world.dt)
        self.d_min = resolve_d_min(self.config, self.world)
        self.limits = self.robot.action_limits
        self.weights = 1.0 / self.limits
        #: The speed limits a reference may reach before it counts as clipped (the env's float32 Box rounding aside).
        self.speed_bound = np.maximum(self.limits, self.limits.astype(np.float32))
        self.speed_bound_list = self.speed_bound.tolist()
        self.compiled = bool(compiled)
        self.families = tuple(families)
        #: Bodies provably this far (m) cannot get a row: the pair selections with a detection distance keep
        #: only closer bodies, and the passive rows pairs closer than D_min; their pairs are not computed
        #: (:func:`~cbf_gym.core.pairs.pair_geometry`'s ``reach``). ``inf`` for the selections without one.
        self.reach = max(float(self.config.detection_distance), self.d_min) if self.mode.pairs in CUTOFF_PAIRS \
            else np.inf

    # -- 1. the reference ------------------------------------------------------------------------------------
    def reference(self, state: RobotState, nu_ref: np.ndarray, prediction: HumanPrediction | None
                  ) -> tuple[np.ndarray, SearchResult | None]:
        """The reference the rows project: in a look-ahead mode, ``nu_ref`` steered by the search over
        ``prediction`` (required there); else ``nu_ref`` itself. Also the search's outcome (or None)."""
        if not self.mode.lookahead:
            return nu_ref, None
        if prediction is None:
            raise ValueError(f"shield mode {self.mode.name!r} looks ahead: its step needs the humans' prediction "
                             "(cbf_gym.lookahead.prediction.HumanPrediction; Shield.step builds it)")
        look = self.config.lookahead
        return search_reference(state, prediction, nu_ref, self.robot, look.steps, self.dt,
                                look.search_separation * self.d_min, look.search_lookahead, look.search_tolerance)

    # -- 2. the rows -----------------------------------------------------------------------------------------
    def constraints(self, state: RobotState, obstacles: ObstacleSet, reference: np.ndarray,
                    target: np.ndarray | None = None) -> StepConstraints:
        """Pair geometry, the pairs the mode selects and every row family's rows, stacked by how they relax."""
        cfg = self.config
        pairs, rows, nearest = None, np.zeros((0, 2), dtype=int), np.inf
        object_distance, k_bar = np.full(N_OBJECTS, np.inf), np.zeros(N_OBJECTS)
        if obstacles.size and self.compiled:  # the four lines below in one call
            f64, o = np.float64, obstacles  # the kernel's one signature: float64 and int64 (no copy when they are)
            *fields, rows, object_distance, k_bar, nearest = compiled_kernels().step_pairs(
                np.asarray(state.keypoints, f64), state.keypoint_jacobians @ reference, np.asarray(o.c, f64),
                np.asarray(o.d, f64), np.asarray(o.vc, f64), np.asarray(o.vd, f64), np.asarray(o.body, np.int64),
                np.asarray(o.margin, f64), np.asarray(o.margin_rate, f64), o.has_margin, self.d_min, self.dt,
                float(cfg.k_max), self.reach, self.mode.pair_code, float(cfg.detection_distance))
            pairs = PairGeometry(*fields)
        elif obstacles.size:
            pairs = pair_geometry(state, obstacles, reference, self.d_min, self.dt, cfg.k_max, reach=self.reach)
            object_distance = pairs.distance.min(axis=1)  # the segment model, before any lost-track margin
            if obstacles.has_margin:
                pairs = with_margin(pairs, obstacles, self.d_min, self.dt, cfg.k_max)
            rows = select_rows(pairs.distance, pairs.k, obstacles.body, cfg)
            k_bar = pairs.k.max(axis=1)
            nearest = float(pairs.distance.min())
        step = StepRows(state, obstacles, pairs, rows, reference, target, cfg, self.mode, self.d_min, self.dt,
                        self.compiled, nearest)
        stacked: dict[str, list[LinearConstraint]] = {"slack": [], "never": [], "goal": []}
        for family in self.families:
            built = family.rows(step)
            if built is not None and built.G.shape[0]:
                stacked[family.relax].append(built)
        barrier, hard, dclf = (_stack(stacked[k]) for k in ("slack", "never", "goal"))
        return StepConstraints(pairs, rows, barrier, hard, dclf, object_distance, k_bar)

    # -- the step --------------------------------------------------------------------------------------------
    def __call__(self, state: RobotState, obstacles: ObstacleSet, nu_ref: np.ndarray,
                 target: np.ndarray | None = None, prediction: HumanPrediction | None = None) -> FilterResult:
        """Safe action for ``state`` among ``obstacles`` closest to ``nu_ref``: reference, rows, one solve.

        ``target`` (4x4 pose) enables the DCLF row when ``config.use_dclf``; ``prediction`` (the humans
        predicted ahead, :class:`~cbf_gym.shield.step.Shield` builds it) is what a look-ahead mode searches.
        ``nu_ref`` must be finite (the shield replaces a non-finite policy action by the safe stop first).
        """
        start = time.perf_counter()
        nu_ref = self._check(nu_ref)
        reference, search = self.reference(state, nu_ref, prediction)
        c = self.constraints(state, obstacles, reference, target)
        bounds = action_bounds(state.q[3:], self.dt, self.robot)
        cfg = self.config
        qp = solve_safety_qp(reference, self.weights, bounds.lower, bounds.upper, c.barrier, c.dclf,
                             beta=cfg.beta, relax_weight=cfg.relax_weight, solver=cfg.solver,
                             active_tol=cfg.active_tol, check=False, hard=c.hard)  # built or checked here
        return self._result(qp, nu_ref, reference, c, start, state, prediction, search)

    def stop(self, state: RobotState, obstacles: ObstacleSet, target: np.ndarray | None = None,
             prediction: HumanPrediction | None = None) -> FilterResult:
        """The protective stop: the safe stop (:meth:`~cbf_gym.core.limits.ActionBounds.safe_stop`), no solve;
        the rows say whether it meets them (status ``ok``) or not (``relaxed``, with the rows' slack)."""
        start = time.perf_counter()
        nu_ref = np.zeros(self.limits.size)
        c = self.constraints(state, obstacles, nu_ref, target)
        action = action_bounds(state.q[3:], self.dt, self.robot).safe_stop()
        residual = c.barrier.residual(action) if c.barrier is not None else np.zeros(0)
        status = "ok" if residual.size == 0 or residual.min() >= 0 else "relaxed"
        row_slack = np.maximum(-residual, 0.0) if status != "ok" else np.zeros_like(residual)
        qp = QPResult(action, status, residual <= self.config.active_tol, 0.0, row_slack, residual, 0.0,
                      residual.size, "stop")
        return self._result(qp, nu_ref, nu_ref, c, start, state, prediction, None, stopped=True)

    def _check(self, nu_ref: np.ndarray) -> np.ndarray:
        nu_ref = np.asarray(nu_ref, dtype=float)
        if nu_ref.shape != (self.limits.size,):
            raise ValueError(f"nu_ref must have shape ({self.limits.size},), got {nu_ref.shape}")
        if not all(map(math.isfinite, nu_ref.tolist())):  # 11 numbers: Python floats beat numpy's calls
            raise ValueError(f"nu_ref contains NaN or inf: {nu_ref}")
        return nu_ref

    def _result(self, qp: QPResult, nu_ref: np.ndarray, reference: np.ndarray, c: StepConstraints, start: float,
                state: RobotState, prediction: HumanPrediction | None, search: SearchResult | None,
                stopped: bool = False) -> FilterResult:
        weighted = self.weights * (qp.action - nu_ref)
        correction = math.sqrt(weighted.dot(weighted))  # np.linalg.norm's own formula, without its overhead
        return FilterResult(qp.action, nu_ref, qp, c.rows, c.object_distance, c.k_bar, correction,
                            intervened=correction > 1e-6 or stopped, time=time.perf_counter() - start,
                            pairs=c.pairs, reference=reference, prediction=prediction, search=search,
                            protective_stop=stopped, state=state, dt=self.dt,
                            lookahead_steps=self.config.lookahead.steps if self.mode.lookahead else 0)


def _stack(parts: list[LinearConstraint]) -> LinearConstraint | None:
    """One constraint of ``parts``' rows (None for none; a single part as it is)."""
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    return LinearConstraint.trusted(np.concatenate([p.G for p in parts]), np.concatenate([p.h for p in parts]))

