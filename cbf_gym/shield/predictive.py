r"""The predictive shield (issue 14): DCBF rows over a horizon, humans predicted forward.

A one-step DCBF (eqs. 36-37) only pushes along the current normal: against a
human faster than the platform it ends in a relaxed full-speed retreat that
the human still catches. Here the shield looks :math:`N \Delta t \ge 1.5` s
ahead (Zeng, Zhang & Sreenath 2021, MPC with DCBF constraints), with the
humans as cylinders moving at their filtered velocities
(:mod:`cbf_gym.lookahead.prediction`). Three formulations (``PredictiveConfig.formulation``,
compared in ``docs/logs/2026-12-design-changes.md``, "Predictive shield: formulations compared"
and "the space-time search"):

``"search"`` (c, the default and the product's shield): the one-step shield
(``per_body_margin`` rows) with its platform reference steered along the way
that stays clearest of the predicted cylinders over the horizon, found by a
max-min search over a lattice of the platform's positions
(:func:`cbf_gym.lookahead.search.search_reference`), whenever the reference's own
path comes closer than ``search_separation`` x D_min to one.

``"horizon"`` (a): a condensed horizon QP with move-blocking. The decision is
:math:`x = (\nu_0, \dots, \nu_{B-1})`, one action per block of
``blocks`` control steps (``(1, 2, 3, 6, 8)``: 5 x 11 variables for 20
steps, 2 s). The robot's kinematics are **linearised at the current state**:
a keypoint after :math:`j` steps is :math:`p_j = p_0 + J_p D_j(x)` with
:math:`D_j = \Delta t \sum_{i<j} \nu_{b(i)}` and :math:`J_p` the coupled
point Jacobian now (``RobotState.keypoint_jacobians``; the platform's yaw
enters through it, but the yaw change over the horizon is not fed back into
:math:`J_p`). For every checkpoint step :math:`j`, robot object :math:`i`
(platform box, arm links 1-3) and human :math:`h` within ``row_distance``,
with the distance :math:`d_j` linearised along a guess plan
(``guess``) with normal :math:`n_j` and closest robot point :math:`P_j`:

.. math::

    d_j^g + n_j^T J_{P_j} (D_j(x) - D_j^g) - r_h(t_j) - D_s \ge (1-\gamma)^j (d_0 - r_h(0) - D_s),

the DCBF of eq. 9 unrolled over :math:`j` steps (step 1 is the one-step row),
:math:`D_s = D_{min} + T_r \max(0, v_h \cdot n)` (speed and separation,
ISO/TS 15066 style, ``reaction_time``; 0: off). Wheel and joint speed
limits bound every block; every later block is also bounded so that the
joints stay within their position limits over the whole horizon (a box:
:math:`|q + t w| \le \bar q` for all :math:`t \le N\Delta t` by convexity). Cost:
:math:`\|W(\nu_0 - \nu_{ref})\|^2 + \sum_{b \ge 1} \lambda n_b \|W(\nu_b - \nu_{ref})\|^2`.
Only :math:`\nu_0` is applied. ``skeleton_rows`` adds the one-step
``per_body_margin`` rows of today's shield (the full skeleton, finite
differences) on :math:`\nu_0`, so the applied step keeps every row of today's
shield as well.

``"evasive"`` (b): the one-step shield (``per_body_margin`` rows) with an
evasive reference: for every human whose predicted closest approach to the
platform (constant velocities, within the horizon) comes closer than the
clearance :math:`R`, the platform's reference velocity gets a sideways
component along the miss vector that opens the miss distance to :math:`R`
by the time of closest approach (:func:`evasive_reference`).

``guess = "evasive"`` linearises (a) along the plan of (b), which fixes the
side on which to pass a human (the homotopy) before the QP; ``"reference"``
along the reference held constant; ``"plan"`` along the previous step's plan,
shifted by one step; ``"plan_evasive"`` along the previous plan while its
horizon held, else along (b)'s plan (a new way round when the old one failed).

Statuses, as today's shield: ``ok`` only when every row of the **applied**
step holds (the skeleton rows and the horizon's step-1 rows); ``relaxed``
with the slack of every applied row otherwise; ``failed``: the safe stop.
The horizon's own status (all rows of all steps) is reported beside it
(``horizon_status``). An infeasible horizon is solved relaxed, its later
rows' slack weighted less (``horizon_relax_scale``), and flagged. A track
lost longer than ``lost_track_timeout`` ends in a protective stop (the safe
stop, flagged ``protective_stop``).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from cbf_gym.core.barriers import LinearConstraint
from cbf_gym.config import FORMULATIONS, GUESSES, PredictiveConfig, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.kinematics import RobotState, mecanum_pinv
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.obstacles import ObstacleSet
from cbf_gym.lookahead.prediction import HumanPrediction, HumanPredictor
from cbf_gym.core.qp import QPResult, solve_safety_qp
from cbf_gym.shield.filter import FilterResult, SafetyFilter
from cbf_gym.lookahead.search import search_reference

__all__ = ["PredictiveConfig", "PredictiveResult", "PredictiveFilter", "evasive_reference", "horizon_rows",
           "FORMULATIONS", "GUESSES"]

_ARM_SEGMENTS = np.array([[4, 5], [5, 6], [6, 7]])  # keypoints of arm links 1-3 (kinematics.SEGMENT_ENDPOINTS)
_PLATFORM_CORNERS = (0, 1, 2, 3)  # fl, fr, rr, rl


@dataclass(frozen=True)
class PredictiveResult(FilterResult):
    """A :class:`FilterResult` (its ``qp`` is the applied step's) plus the horizon's outcome."""

    horizon_status: str = "ok"  # status of the whole horizon's rows ("ok", "relaxed", "failed")
    horizon_rows: int = 0  # rows of all predicted steps
    horizon_slack: float = 0.0  # largest slack of a horizon row (m)
    protective_stop: bool = False  # a track was lost longer than the timeout: the safe stop
    plan: np.ndarray | None = field(default=None, repr=False)  # (B, 11) the blocks' actions
    # What the horizon saw, for drawing (envs/overlays.py), computed when first read (the shield's step does
    # not pay for it): ``drawing()`` -> (human_paths, robot_path).
    drawing: Callable[[], tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False, compare=False)

    @property
    def human_paths(self) -> np.ndarray | None:
        """The humans' predicted axes (H, T + 1, 3) at the look-ahead times 0, dt, ..., T dt."""
        return self._drawn[0]

    @property
    def robot_path(self) -> np.ndarray | None:
        """The platform centre along the plan (T + 1, 3) (linearised), or along the search's way when it steered."""
        return self._drawn[1]

    @functools.cached_property
    def _drawn(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        return (None, None) if self.drawing is None else self.drawing()


# -- geometry ---------------------------------------------------------------------------------------------
def _platform_frame(keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Platform centre (2,), axes (2, 2) (rows: body x, body y in the world) and half extents (2,) from its corners."""
    fl, fr, rl = keypoints[0, :2], keypoints[1, :2], keypoints[3, :2]
    ex, ey = fl - rl, fl - fr
    hx, hy = 0.5 * np.linalg.norm(ex), 0.5 * np.linalg.norm(ey)
    centre = keypoints[:4, :2].mean(axis=0)
    return centre, np.stack([ex / (2 * hx), ey / (2 * hy)]), np.array([hx, hy])


def _box_distance(centre: np.ndarray, axes: np.ndarray, half: np.ndarray, points: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Signed distance of points (..., 2) to the platform box; normal (..., 2) and closest box point in local coords.

    Outside: :math:`\|c - P\|`, normal :math:`(P - c)/d`; inside: :math:`\max_i (|p_i| - h_i)` (< 0),
    normal :math:`-\mathrm{sign}(p_i) a_i` of the nearest face, so that moving the box by
    :math:`\delta` changes the distance by :math:`n^T \delta` in both cases.
    ``centre`` broadcasts against ``points``.
    """
    local = (points - centre) @ axes.T  # (..., 2)
    clipped = np.clip(local, -half, half)
    gap = local - clipped
    outside_d = np.linalg.norm(gap, axis=-1)
    excess = np.abs(local) - half
    face = np.argmax(excess, axis=-1)
    inside = outside_d <= 1e-9
    sign = np.where(np.take_along_axis(local, face[..., None], -1)[..., 0] >= 0, 1.0, -1.0)
    d = np.where(inside, np.take_along_axis(excess, face[..., None], -1)[..., 0], outside_d)
    n_local_out = -gap / np.maximum(outside_d, 1e-12)[..., None]
    n_local_in = -sign[..., None] * np.eye(2)[face]
    n_local = np.where(inside[..., None], n_local_in, n_local_out)
    on_face = np.where(np.arange(2) == face[..., None], sign[..., None] * half, local)  # inside: onto the face
    closest = np.where(inside[..., None], on_face, clipped)
    return d, n_local @ axes, closest


def _platform_point_jacobian(jac: np.ndarray, closest: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Jacobians (..., 2, 11) of platform points at local coordinates ``closest`` (..., 2): corners interpolated."""
    alpha = (half[1] - closest[..., 1]) / (2 * half[1])
    beta = (half[0] - closest[..., 0]) / (2 * half[0])
    jfl, jfr, jrl = jac[0, :2], jac[1, :2], jac[3, :2]
    return jfl + alpha[..., None, None] * (jfr - jfl) + beta[..., None, None] * (jrl - jfl)


def _pair_rows(keypoints: np.ndarray, jac: np.ndarray, centre_h: np.ndarray, arm: bool
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance (T, H, O), normal (T, H, O, 2) and point Jacobian (T, H, O, 2, 11) of robot objects to human axes.

    ``keypoints`` (T, 8, 3): the robot along a plan; ``centre_h`` (T, H, 2). Objects, all in the floor plane
    (the human is a vertical cylinder): the platform box (signed distance), then, with ``arm``, links 1-3
    projected onto the floor (a lower bound of their 3-D distance to the axis: conservative for an arm above
    a head).
    """
    t_count, h = centre_h.shape[:2]
    n_obj = 4 if arm else 1
    dist = np.empty((t_count, h, n_obj))
    normal = np.zeros((t_count, h, n_obj, 2))
    pjac = np.zeros((t_count, h, n_obj, 2, jac.shape[-1]))
    _, axes, half = _platform_frame(keypoints[0])
    centres = keypoints[:, :4, :2].mean(axis=1)  # (T, 2): the box translated along the plan (yaw held)
    d, n, closest = _box_distance(centres[:, None], axes, half, centre_h)
    dist[..., 0] = d
    normal[..., 0, :] = n
    pjac[..., 0, :, :] = _platform_point_jacobian(jac, closest, half)
    if arm:
        a = keypoints[:, _ARM_SEGMENTS[:, 0], :2][:, None]  # (T, 1, 3, 2)
        u = keypoints[:, _ARM_SEGMENTS[:, 1], :2][:, None] - a
        rel = centre_h[:, :, None] - a  # (T, H, 3, 2)
        uu = (u * u).sum(axis=-1)
        s = np.clip(np.where(uu > 1e-12, (rel * u).sum(axis=-1) / np.maximum(uu, 1e-12), 0.0), 0.0, 1.0)
        diff = s[..., None] * u - rel  # closest arm point minus the axis
        dd = np.sqrt((diff * diff).sum(axis=-1))
        normal[..., 1:, :] = np.where((dd > 1e-9)[..., None], diff / np.maximum(dd, 1e-12)[..., None],
                                      np.array([1.0, 0.0]))
        dist[..., 1:] = dd
        ja, jb = jac[_ARM_SEGMENTS[:, 0], :2], jac[_ARM_SEGMENTS[:, 1], :2]  # (3, 2, 11)
        pjac[..., 1:, :, :] = (1.0 - s)[..., None, None] * ja + s[..., None, None] * jb
    return dist, normal, pjac


def horizon_rows(state: RobotState, prediction: HumanPrediction, guess: np.ndarray, cfg: PredictiveConfig,
                 d_min: float, gamma: float, dt: float, *, compiled: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""DCBF rows :math:`G x \le h` of the horizon (module docstring) and the step of every row.

    Args:
        state: The robot now (keypoints, coupled Jacobians).
        prediction: The humans as cylinders.
        guess: Action of every control step along which the rows are linearised, shape (N, 11).
        cfg: Blocks, checkpoints, pruning, separation.
        d_min, gamma, dt: :math:`D_{min}`, the DCBF decay and the control period.

    Returns:
        ``G`` (R, 11 B), ``h`` (R,) and ``step`` (R,) (1..N), rows ordered by (step, human, object).

    ``compiled=True`` computes the same with :func:`cbf_gym.kernels.horizon.horizon_rows` (numba).
    """
    n_nu = state.keypoint_jacobians.shape[-1]
    nb = len(cfg.blocks)
    if prediction.size == 0:
        return np.zeros((0, n_nu * nb)), np.zeros(0), np.zeros(0, dtype=int)
    steps, counts = _layout(cfg)
    jac = state.keypoint_jacobians
    disp_g = dt * np.cumsum(guess, axis=0)[steps - 1]  # (T, 11): D_j along the guess
    centre_h, radius_h = prediction.at(np.concatenate([[0.0], steps * dt]))
    if compiled:
        from cbf_gym.kernels import horizon as _predictive_kernels

        f64 = np.float64
        G, rhs, t_idx = _predictive_kernels.horizon_rows(
            np.asarray(state.keypoints, f64), np.asarray(jac, f64), disp_g, counts, steps.astype(f64), centre_h,
            radius_h, np.asarray(prediction.velocity, f64), float(d_min), float(gamma), float(dt),
            float(cfg.reaction_time), float(cfg.row_distance), bool(cfg.arm_rows))
        return G, rhs, steps[t_idx]
    kp = state.keypoints[None] + np.einsum("kab,tb->tka", jac, disp_g)  # (T, 8, 3)
    kp_all = np.concatenate([state.keypoints[None], kp], axis=0)
    dist, normal, pjac = _pair_rows(kp_all, jac, centre_h, cfg.arm_rows)
    closing = np.maximum(0.0, np.einsum("thoa,ha->tho", normal, prediction.velocity))
    sep = d_min + cfg.reaction_time * closing  # (T+1, H, O)
    h0 = dist[0] - radius_h[0][:, None] - sep[0]  # (H, O) the barrier now
    dist, normal, pjac, sep = dist[1:], normal[1:], pjac[1:], sep[1:]
    clearance = dist - radius_h[1:][..., None] - sep  # (T, H, O) along the guess
    keep = clearance < cfg.row_distance
    if not keep.any():
        return np.zeros((0, n_nu * nb)), np.zeros(0), np.zeros(0, dtype=int)
    t_idx, h_idx, o_idx = np.nonzero(keep)
    g_point = np.einsum("ra,rab->rb", normal[t_idx, h_idx, o_idx], pjac[t_idx, h_idx, o_idx])  # (R, 11): dd/dD
    decay = (1.0 - gamma) ** steps[t_idx]
    # clearance_g + g (D(x) - D_g) >= decay h0  <=>  -g D(x) <= clearance_g - g D_g - decay h0
    rhs = clearance[t_idx, h_idx, o_idx] - np.einsum("rb,rb->r", g_point, disp_g[t_idx]) - decay * h0[h_idx, o_idx]
    G = -(dt * counts[t_idx][:, :, None] * g_point[:, None, :]).reshape(t_idx.size, nb * n_nu)
    return G, rhs, steps[t_idx]


@functools.lru_cache(maxsize=32)
def _layout(cfg: PredictiveConfig) -> tuple[np.ndarray, np.ndarray]:
    """Checkpoint steps (T,) and ``counts[t, b]``, the control steps before checkpoint t in block b (T, B)."""
    steps = cfg.checkpoints()
    nb = len(cfg.blocks)
    block_of_step = np.repeat(np.arange(nb), cfg.blocks)  # (N,) block of action i
    counts = np.stack([np.bincount(block_of_step[:j], minlength=nb) for j in steps]).astype(float)
    for a in (steps, counts):
        a.flags.writeable = False
    return steps, counts


# -- the evasive reference (b) ------------------------------------------------------------------------------
def evasive_reference(state: RobotState, prediction: HumanPrediction, nu_ref: np.ndarray, robot: RobotConfig,
                      horizon: float, d_min: float, margin: float, dt: float, reaction_time: float = 0.0,
                      sides: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""``nu_ref`` with the platform turned aside from every human it would pass too close to; and the sides.

    Relative to human :math:`h` (axis :math:`c_h`, velocity :math:`v_h`), the platform centre :math:`c_r`
    moving at its reference velocity :math:`v_r` is closest at :math:`t^* = -r \cdot v / \|v\|^2`
    (:math:`r = c_r - c_h`, :math:`v = v_r - v_h`), missing by the signed offset :math:`m = \sigma\, r \cdot l`
    along the left normal :math:`l` of :math:`v`, on side :math:`\sigma = \pm 1`. The side is chosen once per
    encounter (the sign of :math:`r \cdot l`; left when on the line) and kept while :math:`0 < t^* \le T`
    (``sides``, returned for the next step), so the robot does not swing between the two ways round. If
    :math:`m < R` (:math:`R = D_s + r_h(t^*) + \rho_r` + ``margin``, :math:`\rho_r` the robot's horizontal
    reach from its centre), the platform's velocity along :math:`\sigma l` is raised to
    :math:`(R - m)/\max(t^*, \Delta t)`. The sum over humans is capped at the platform's top speed and has
    priority over the reference's own platform motion when the wheels saturate; the arm's reference is
    unchanged.

    Returns:
        The evasive reference (11,) and the side of every human (H,) (0: no encounter).
    """
    h = prediction.size
    sides = np.zeros(h) if sides is None or np.shape(sides) != (h,) else np.asarray(sides, dtype=float)
    if h == 0:
        return nu_ref, sides
    jac = state.keypoint_jacobians
    centre = state.keypoints[:4, :2].mean(axis=0)
    v_r = jac[:4, :2].mean(axis=0) @ nu_ref
    reach = float(np.sqrt(((state.keypoints[:, :2] - centre) ** 2).sum(axis=1).max()))
    r = centre - prediction.centre  # (H, 2)
    # the encounter as the robot would meet it standing still (the human's own path: a retreat only delays
    # a faster human) and as it would meet it following the reference; the earlier one counts
    t_star, left = np.full(h, np.inf), np.zeros((h, 2))
    for v in (-prediction.velocity, v_r - prediction.velocity):
        vv = (v * v).sum(axis=1)
        t = np.where(vv > 1e-6, -(r * v).sum(axis=1) / np.maximum(vv, 1e-12), np.inf)
        t = np.where(t > 0, t, np.inf)
        earlier = t < t_star
        t_star = np.where(earlier, t, t_star)
        left = np.where(earlier[:, None], np.stack([-v[:, 1], v[:, 0]], axis=1) / np.sqrt(np.maximum(vv, 1e-12))[:, None],
                        left)
    active = t_star <= horizon
    offset = (r * left).sum(axis=1)
    chosen = np.where(offset >= 0, 1.0, -1.0)
    sides = np.where(active, np.where(sides != 0, sides, chosen), 0.0)
    dist = np.sqrt((r * r).sum(axis=1))
    closing = np.maximum(0.0, (prediction.velocity * r).sum(axis=1) / np.maximum(dist, 1e-9))
    clearance = (d_min + reaction_time * closing + prediction.radius + prediction.growth * np.minimum(t_star, horizon)
                 + reach + margin)
    miss = sides * offset
    need = active & (miss < clearance)
    if not need.any():
        return nu_ref, sides
    direction = sides[:, None] * left  # (H, 2)
    wanted = (clearance - miss) / np.maximum(np.where(need, t_star, 1.0), dt)
    extra = np.maximum(0.0, wanted - (direction @ v_r))
    v_e = (np.where(need, extra, 0.0)[:, None] * direction).sum(axis=0)
    top = robot.wheel_speed_limit * robot.wheel_radius
    norm = float(np.sqrt(v_e @ v_e))
    if norm > top:
        v_e *= top / norm
    theta = float(state.q[2])
    c, s = math.cos(theta), math.sin(theta)
    body = np.array([c * v_e[0] + s * v_e[1], -s * v_e[0] + c * v_e[1], 0.0])  # R(theta)^T v_e, no turn
    u_e = mecanum_pinv(robot) @ body
    limit = robot.wheel_speed_limit
    peak_e = float(np.abs(u_e).max())
    if peak_e > limit:
        u_e *= limit / peak_e
    u_ref = nu_ref[:4]
    # the largest share of the reference's wheel speeds that fits beside the evasion: per wheel, u_e + lam u_ref
    # within +-limit; lam in [0, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(u_ref > 0, (limit - u_e) / u_ref, np.where(u_ref < 0, (-limit - u_e) / u_ref, np.inf))
    lam = float(np.clip(room.min(), 0.0, 1.0))
    out = np.array(nu_ref, dtype=float)
    out[:4] = u_e + lam * u_ref
    return out, sides


# -- the filter -------------------------------------------------------------------------------------------
class PredictiveFilter:
    """The predictive shield: a :class:`HumanPredictor` and the horizon solve of every robot of one env.

    Built like :class:`~cbf_gym.shield.filter.SafetyFilter` (``config``,
    ``robot``, ``world``: dt and D_min from the world), the horizon from
    ``config.predictive``. ``__call__(state, obstacles, nu_ref, target, humans,
    robot_index)`` takes what ``SafetyFilter`` takes plus ``humans``, the
    tracked world view's ``(time, keypoints, velocity, age)`` (the predictor
    updates once per snapshot, shared by the robots of the step), and the
    robot's index (its last plan is kept per robot); it returns a
    :class:`PredictiveResult`. :meth:`reset` at every episode.
    """

    def __init__(self, config: ShieldConfig | None = None, robot: RobotConfig | None = None,
                 world: WorldConfig | None = None, *, compiled: bool = True) -> None:
        base = config or ShieldConfig(mode="predictive")
        self.config = base
        self.one_step = SafetyFilter(base, robot, world, compiled=compiled)  # the mode's rows on the applied step
        self.robot, self.world = self.one_step.robot, self.one_step.world
        self.dt, self.d_min = self.one_step.dt, self.one_step.d_min
        self.compiled = self.one_step.compiled
        self.predictive = p = base.predictive
        horizon = p.steps * self.dt
        if horizon < p.min_horizon - 1e-9:
            raise ValueError(f"PredictiveConfig.blocks={p.blocks!r}: horizon {horizon:.2f} s at dt {self.dt} s is "
                             f"shorter than min_horizon={p.min_horizon} s")
        self.horizon = horizon
        self.predictor = HumanPredictor(self.dt, p.velocity_tau, p.limb_swing, p.envelope_growth,
                                        base.lost_track_speed, p.lost_track_timeout,
                                        moving_speed=0.3 if p.lateral_envelope else math.inf,
                                        max_turn_rate=p.max_turn_rate,
                                        route_steps=p.steps if p.route_memory and p.formulation == "search" else 0)
        self.limits = self.one_step.limits
        self.weights = self.one_step.weights
        self.speed_bound = self.one_step.speed_bound
        nb = len(p.blocks)
        scale = np.sqrt(np.concatenate([[1.0], p.later_weight * np.asarray(p.blocks[1:], float)]))
        self._stack_weights = np.concatenate([self.weights * max(s, 1e-3) for s in scale])
        n_nu = self.limits.size
        block_cols = np.arange(n_nu) if p.plan_arm else np.arange(4)  # later blocks: every joint, or the wheels
        self._cols = np.concatenate([np.arange(n_nu)] + [b * n_nu + block_cols for b in range(1, nb)])
        self._nb = nb
        self.reset()

    def reset(self) -> None:
        """A new episode: forget the humans' estimates and the last plan."""
        self.predictor.reset()
        self._plans: dict[int, np.ndarray] = {}
        self._sides: dict[int, np.ndarray] = {}
        self._feasible: dict[int, bool] = {}  # whether the robot's last horizon held (guess "plan_evasive")

    # -- pieces ------------------------------------------------------------------------------------------
    def _skeleton(self, state: RobotState, obstacles: ObstacleSet, nu_ref: np.ndarray):
        """Today's one-step rows (``per_body_margin``, and the passive rows) on the skeleton: the one-step
        filter's own :meth:`~cbf_gym.shield.filter.SafetyFilter.constraints`."""
        c = self.one_step.constraints(state, obstacles, nu_ref)
        return c.barrier, c.hard, c.rows, c.object_distance, c.k_bar, c.pairs

    def _evasive(self, state: RobotState, prediction: HumanPrediction, nu_ref: np.ndarray, robot_index: int
                 ) -> np.ndarray:
        """:func:`evasive_reference`, keeping each human's side from step to step (per robot)."""
        p = self.predictive
        nu, self._sides[robot_index] = evasive_reference(state, prediction, nu_ref, self.robot, self.horizon,
                                                         self.d_min, p.evasive_margin, self.dt, p.reaction_time,
                                                         self._sides.get(robot_index))
        return nu

    def _object_distance(self, state: RobotState, obstacles: ObstacleSet) -> np.ndarray:
        """Each robot object's segment-model distance to the nearest obstacle (the report's, without rows)."""
        from cbf_gym.shield.filter import N_OBJECTS, pair_geometry

        if not obstacles.size:
            return np.full(N_OBJECTS, np.inf)
        return pair_geometry(state, obstacles, np.zeros(self.limits.size), self.d_min, self.dt,
                             self.config.k_max).distance.min(axis=1)

    def _guess(self, state: RobotState, prediction: HumanPrediction, nu_ref: np.ndarray, robot_index: int
               ) -> np.ndarray:
        """The action of every step along which the rows are linearised (``PredictiveConfig.guess``), (N, 11)."""
        p = self.predictive
        n = p.steps
        plan = self._plans.get(robot_index)
        feasible = self._feasible.get(robot_index, False)
        if plan is not None and (p.guess == "plan" or (p.guess == "plan_evasive" and feasible)):
            per_step = np.repeat(plan, p.blocks, axis=0)
            return np.concatenate([per_step[1:], per_step[-1:]], axis=0)  # the last plan, one step on
        if p.guess in ("evasive", "plan_evasive"):
            nu = self._evasive(state, prediction, nu_ref, robot_index)
        else:
            nu = nu_ref
        return np.repeat(np.clip(nu, -self.limits, self.limits)[None], n, axis=0)

    def _later_bounds(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of a later block: speed limits, and the joints within their position limits up to the horizon."""
        q_lim = self.robot.arm_position_limits
        lo, hi = -self.limits.copy(), self.limits.copy()
        lo[4:] = np.minimum(np.maximum(lo[4:], (-q_lim - q_arm) / self.horizon), 0.0)
        hi[4:] = np.maximum(np.minimum(hi[4:], (q_lim - q_arm) / self.horizon), 0.0)
        return lo, hi

    # -- the step ----------------------------------------------------------------------------------------
    def __call__(self, state: RobotState, obstacles: ObstacleSet, nu_ref: np.ndarray, target: np.ndarray | None = None,
                 humans: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None, robot_index: int = 0
                 ) -> PredictiveResult:
        start = time.perf_counter()
        nu_ref = np.asarray(nu_ref, dtype=float)
        n_nu = self.limits.size
        if nu_ref.shape != (n_nu,) or not np.isfinite(nu_ref).all():
            raise ValueError(f"nu_ref must be a finite array of shape ({n_nu},), got {nu_ref!r}")
        p, cfg = self.predictive, self.config
        if humans is not None and np.shape(humans[1])[0]:
            prediction = self.predictor.update(*humans)
        else:
            prediction = HumanPrediction.empty(p.envelope_growth, p.lost_track_timeout)
        stop = prediction.timed_out
        if stop:
            nu_ref = np.zeros(n_nu)
        lower, upper = action_bounds(state.q[3:], self.dt, self.robot)
        reference = nu_ref
        one_step = p.formulation in ("evasive", "search")  # a one-step QP with a reference of its own
        searched = None
        if p.formulation == "evasive" and not stop:
            reference = self._evasive(state, prediction, nu_ref, robot_index)
        elif p.formulation == "search" and not stop:
            separation = p.search_separation * self.d_min
            reference, searched = search_reference(state, prediction, nu_ref, self.robot, p.steps, self.dt,
                                                   separation, p.search_lookahead)
        skeleton, hard, rows, object_distance, k_bar, pairs = (
            self._skeleton(state, obstacles, reference) if p.skeleton_rows
            else (None, None, np.zeros((0, 2), int), np.full(4, np.inf), np.zeros(4), None))
        dclf = self.one_step._dclf(state, target)
        nb = self._nb
        if one_step:
            G_h, h_h, step_h = np.zeros((0, n_nu)), np.zeros(0), np.zeros(0, dtype=int)
            guess = None
        else:
            guess = self._guess(state, prediction, nu_ref, robot_index)
            G_h, h_h, step_h = horizon_rows(state, prediction, guess, p, p.separation_scale * self.d_min, cfg.gamma,
                                            self.dt,
                                            compiled=self.one_step.compiled)
            if not p.skeleton_rows:
                object_distance = self._object_distance(state, obstacles)
        # stacked problem: x = (nu_0, ..., nu_{B-1}); the one-step formulations have one block
        width = n_nu if one_step else n_nu * nb
        G_parts, h_parts, applied = [], [], []
        if skeleton is not None and skeleton.G.shape[0]:
            G_parts.append(skeleton.G if width == n_nu else np.pad(skeleton.G, ((0, 0), (0, width - n_nu))))
            h_parts.append(skeleton.h)
            applied.append(np.ones(skeleton.G.shape[0], dtype=bool))
        if h_h.size:
            # the horizon's rows are predictions: with the skeleton rows on the applied step (today's rows, the
            # real geometry) every horizon row is cheaper to relax than they are, so an infeasible horizon never
            # buys itself a violation of the applied step's rows; without them, step 1 is the applied step
            first = (step_h == 1) & (not p.skeleton_rows)
            scale = np.where(first, 1.0, p.horizon_relax_scale)
            G_parts.append(G_h * scale[:, None])
            h_parts.append(h_h * scale)
            applied.append(first)
        G = np.concatenate(G_parts) if G_parts else np.zeros((0, width))
        h = np.concatenate(h_parts) if h_parts else np.zeros(0)
        applied_mask = np.concatenate(applied) if applied else np.zeros(0, dtype=bool)
        lyap = None
        if dclf is not None:
            lyap = LinearConstraint.trusted(dclf.G if width == n_nu else np.pad(dclf.G, ((0, 0), (0, width - n_nu))),
                                            dclf.h)
        if width == n_nu:
            ref_x, w_x, lo_x, hi_x = reference, self.weights, lower, upper
        else:
            lo_l, hi_l = self._later_bounds(state.q[3:])
            cols = self._cols
            ref_x = np.tile(reference, nb)[cols]
            w_x = self._stack_weights[cols]
            lo_x = np.concatenate([lower] + [lo_l] * (nb - 1))[cols]
            hi_x = np.concatenate([upper] + [hi_l] * (nb - 1))[cols]
            G = G[:, cols]
            if lyap is not None:
                lyap = LinearConstraint.trusted(lyap.G[:, cols], lyap.h)
            width = cols.size
        barrier = LinearConstraint.trusted(G, h) if G.shape[0] else None
        if hard is not None:  # passive rows: on the applied step, never relaxed
            G_hard = np.pad(hard.G, ((0, 0), (0, n_nu * nb - n_nu))) if width != n_nu else hard.G
            hard = LinearConstraint.trusted(G_hard[:, self._cols] if width != n_nu else G_hard, hard.h)
        if stop:
            x = np.minimum(np.maximum(np.zeros(width), lo_x), hi_x)
            residual = h - G @ x
            qp = QPResult(x, "ok" if residual.size == 0 or residual.min() >= 0 else "relaxed",
                          residual <= cfg.active_tol, 0.0, np.maximum(-residual, 0), residual, 0.0, residual.size,
                          "stop")
        else:
            qp = solve_safety_qp(ref_x, w_x, lo_x, hi_x, barrier, lyap, beta=cfg.beta, relax_weight=cfg.relax_weight,
                                 solver=cfg.solver, active_tol=cfg.active_tol, check=False, hard=hard)
            if p.hold_arm_when_relaxed and qp.status == "relaxed":
                # no admissible plan: keep the arm still (0 is inside its bounds) and let the platform evade
                arm = np.zeros(width, dtype=bool)
                arm[4:n_nu] = True
                if p.plan_arm and width > n_nu:
                    arm[n_nu:] = np.tile(np.arange(n_nu) >= 4, nb - 1)
                held = solve_safety_qp(ref_x, w_x, np.where(arm, 0.0, lo_x), np.where(arm, 0.0, hi_x), barrier, lyap,
                                       beta=cfg.beta, relax_weight=cfg.relax_weight, solver=cfg.solver,
                                       active_tol=cfg.active_tol, check=False, hard=hard)
                if held.status != "failed":
                    qp = held
        x = qp.action
        action = x[:n_nu].copy()
        planned = not one_step
        if planned:
            full = np.zeros(nb * n_nu)
            full[self._cols] = x
            self._plans[robot_index] = full.reshape(nb, n_nu)
            self._feasible[robot_index] = qp.status == "ok"
        # the applied step's rows, unscaled (scale 1 for them), and its status
        res_applied = qp.residual[applied_mask] if qp.residual.size else np.zeros(0)
        row_slack = np.maximum(-res_applied, 0.0)
        if qp.status == "failed":
            status = "failed"
        else:
            status = "ok" if (row_slack.size == 0 or row_slack.max() <= 1e-6) else "relaxed"
        horizon_res = qp.residual[~applied_mask] / p.horizon_relax_scale if qp.residual.size else np.zeros(0)
        horizon_slack = float(np.maximum(-horizon_res, 0.0).max()) if horizon_res.size else 0.0
        if searched is not None and searched.active:  # "search": the chosen way's shortfall of the separation
            horizon_slack = max(0.0, separation - searched.clearance)
        horizon_status = "failed" if qp.status == "failed" else (
            "ok" if horizon_slack <= 1e-6 and status == "ok" else "relaxed")
        applied_qp = QPResult(action=action, status=status, active=res_applied <= cfg.active_tol, slack=qp.slack,
                              row_slack=row_slack if status != "ok" else np.zeros_like(row_slack),
                              residual=res_applied, solve_time=qp.solve_time, n_rows=int(res_applied.size),
                              solver=qp.solver)
        weighted = self.weights * (action - nu_ref)
        correction = math.sqrt(weighted.dot(weighted))
        plan = self._plans[robot_index] if planned else None
        # drawn over the whole horizon: the plan, or the applied action held (the one-step formulations); the
        # way the search chose instead when it steered
        drawn_plan = plan if plan is not None else np.repeat(action[None], nb, axis=0)
        steered = searched is not None and searched.active

        def drawing() -> tuple[np.ndarray, np.ndarray]:
            human_paths, robot_path = self._paths(state, prediction, drawn_plan)
            if steered:
                way = searched.path
                robot_path = np.concatenate([way, np.full((len(way), 1), robot_path[0, 2])], axis=1)
            return human_paths, robot_path

        return PredictiveResult(action, nu_ref, applied_qp, rows, object_distance, k_bar, correction,
                                intervened=correction > 1e-6 or stop, time=time.perf_counter() - start,
                                pairs=pairs, horizon_status=horizon_status, horizon_rows=int(h_h.size),
                                horizon_slack=horizon_slack, protective_stop=stop, plan=plan, drawing=drawing)

    def _paths(self, state: RobotState, prediction: HumanPrediction, plan: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """The humans' predicted axes and the platform centre along ``plan`` (blocks of actions), for drawing."""
        steps = np.repeat(np.arange(plan.shape[0]), self.predictive.blocks[:plan.shape[0]])  # block of each step
        times = self.dt * np.arange(steps.size + 1)
        if prediction.future is not None and prediction.future[0].shape[0] == times.size - 1:  # what the search saw
            axes = np.concatenate([prediction.centre[None], prediction.future[0]])
        else:
            axes, _ = prediction.at(times)  # (T + 1, H, 2)
        height = np.broadcast_to(0.5 * prediction.top, (times.size, prediction.size))[..., None]
        human_paths = np.concatenate([axes, height], axis=-1).transpose(1, 0, 2)
        centre_jac = state.keypoint_jacobians[:4].mean(axis=0)  # the platform centre's velocity map (3, 11)
        moves = (plan[steps] @ centre_jac.T) * self.dt  # (T, 3)
        robot_path = state.keypoints[:4].mean(axis=0) + np.concatenate([np.zeros((1, 3)), np.cumsum(moves, axis=0)])
        return human_paths, robot_path
