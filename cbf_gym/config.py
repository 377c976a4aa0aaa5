"""Every default of the design spec (``SPEC.md``), in frozen dataclasses.

One source of truth: no module hard-codes a number that lives here. The
comment beside each field says where the value comes from ("paper" = Zeng et
al., Sensors 2025; "spec" = a decision of ``SPEC.md`` where the paper is silent).
Angles the paper gives in degrees are stored in degrees and converted once by
a property.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cbf_gym.modes import SHIELD_MODES  # the names of the one table of modes (re-exported)

__all__ = [
    "RobotConfig",
    "ShieldConfig",
    "PredictiveConfig",
    "NominalConfig",
    "DWAConfig",
    "APFConfig",
    "WorldConfig",
    "RewardConfig",
    "SHIELD_MODES",
    "world_parameter",
]



def world_parameter(name: str, given: object, world_value: object) -> object:
    """A component's ``name`` (``dt``, the robot's config, ...): the world's, or the one it was built with.

    ``given`` ``None``: the world's value, its one source. Both known and
    different: a ``ValueError`` naming both, since a controller tuned for one
    world must not silently drive another.
    """
    if given is None:
        return world_value
    if world_value is not None and given != world_value:
        raise ValueError(f"built for {name}={given!r} but runs in a world with {name}={world_value!r}; build it "
                         f"without {name} to take the world's")
    return given


def _require(condition: bool, name: str, value: object, what: str) -> None:
    if not condition:
        raise ValueError(f"{name}={value!r}: {what}")


@dataclass(frozen=True)
class RobotConfig:
    """Mecanum platform + KUKA LBR iiwa 14 R820 (paper Sec. 5.1, spec section 2)."""

    platform_length: float = 0.8  # m, body footprint along x (spec)
    platform_width: float = 0.6  # m, body footprint along y (spec)
    platform_height: float = 0.3  # m, top of the body; arm base at its centre (paper T_R^C)
    wheel_radius: float = 0.1  # m, r in J_c (spec)
    lx: float = 0.3  # m, wheel half-base along x (spec)
    ly: float = 0.25  # m, wheel half-base along y (spec)
    wheel_speed_limit: float = 10.0  # rad/s, |u_i| (paper Sec. 5.1)
    arm_speed_limits_deg: tuple[float, ...] = (85, 85, 100, 75, 130, 135, 135)  # deg/s (paper)
    arm_position_limits_deg: tuple[float, ...] = (170, 120, 170, 120, 170, 120, 175)  # +-deg (paper)
    flange_offset: float = 0.045  # m, joint 7 origin to the flange along link 7's z
    # (iiwa 14 R820 data sheet: joint 6 to flange 0.126 m; the URDF puts joint 7 0.081 m past joint 6)
    arm_link_radius: float = 0.07  # m, radius of the arm links' collision shapes (iiwa meshes, about)

    def __post_init__(self) -> None:
        for name in ("platform_length", "platform_width", "platform_height", "wheel_radius", "lx", "ly",
                     "wheel_speed_limit"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value > 0, name, value, "must be a positive finite number")
        _require(len(self.arm_speed_limits_deg) == 7, "arm_speed_limits_deg", self.arm_speed_limits_deg,
                 "needs 7 values")
        _require(len(self.arm_position_limits_deg) == 7, "arm_position_limits_deg",
                 self.arm_position_limits_deg, "needs 7 values")
        _require(all(v > 0 for v in self.arm_speed_limits_deg), "arm_speed_limits_deg",
                 self.arm_speed_limits_deg, "must be positive")

    @property
    def arm_speed_limits(self) -> np.ndarray:
        """Arm joint speed limits in rad/s, shape (7,)."""
        return np.deg2rad(np.asarray(self.arm_speed_limits_deg, dtype=float))

    @property
    def arm_position_limits(self) -> np.ndarray:
        """Symmetric arm joint position limits in rad, shape (7,)."""
        return np.deg2rad(np.asarray(self.arm_position_limits_deg, dtype=float))

    @property
    def action_limits(self) -> np.ndarray:
        """Limits of nu = (u, w): 4 wheel speeds then 7 arm joint speeds, shape (11,)."""
        return np.concatenate([np.full(4, self.wheel_speed_limit), self.arm_speed_limits])


#: Formulations of the predictive shield and the plans its rows are linearised along (cbf_gym.shield.predictive).
FORMULATIONS = ("horizon", "evasive", "search")
GUESSES = ("evasive", "reference", "plan", "plan_evasive")


@dataclass(frozen=True)
class PredictiveConfig:
    """The predictive shield's horizon (``cbf_gym.shield.predictive``, issue 14; ``ShieldConfig.predictive``).

    D_min, gamma, the limits and dt come from the world, ShieldConfig and RobotConfig, never from here.
    """

    formulation: str = "search"  # (c) the space-time search (cbf_gym.lookahead.search); (a) "horizon" QP; (b) "evasive"
    guess: str = "plan_evasive"  # plan the rows are linearised along (cbf_gym.shield.predictive; docs/design.md)
    blocks: tuple[int, ...] = (1, 2, 3, 6, 8)  # control steps per move block: 20 steps = 2 s at dt 0.1 (issue: >= 1.5 s)
    min_horizon: float = 1.5  # s, shortest horizon accepted (issue 14)
    dense_steps: int = 4  # rows at every step up to this one, then every `row_stride`-th (and the last)
    row_stride: int = 2
    later_weight: float = 0.2  # lambda: weight per step of a later block's reference tracking (block 0 weighs 1)
    velocity_tau: float = 0.3  # s, human velocity filter (prediction.py); about 3 steps
    limb_swing: float = 0.1  # m, limbs' reach beyond the keypoints' spread now (measured, docs/design.md)
    lateral_envelope: bool = False  # radius from the spread across the motion only (a moving human; train seeds: worse)
    envelope_growth: float = 0.1  # m/s, radius growth with look-ahead (turns, speed changes; assumed)
    max_turn_rate: float = 1.0  # rad/s, the prediction follows a turning velocity up to this rate (0: straight);
    # an orbit of radius 2 m at 1.8 m/s turns at 0.9 rad/s (cbf_gym.scenarios)
    lost_track_timeout: float = 0.5  # s, a track lost longer ends in a protective stop (issue 14)
    separation_scale: float = 0.5  # the horizon's rows keep this x D_min from the cylinders (train seeds: 0.5 beat 1)
    reaction_time: float = 0.0  # s, T_r of the speed-and-separation distance D_min + T_r v_close (0: off)
    row_distance: float = 1.5  # m, a (step, object, human) row is kept when its guess clearance is below this
    horizon_relax_scale: float = 0.1  # later rows scaled by this: their slack costs scale^2 of an applied row's
    evasive_margin: float = 0.15  # m, extra clearance of the evasive reference
    search_lookahead: int = 6  # "search": the reference heads for the chosen way's cell this many steps ahead
    search_separation: float = 0.5  # "search": wanted footprint-to-cylinder clearance, x D_min
    skeleton_rows: bool = True  # also apply today's one-step per_body_margin rows to the applied step
    arm_rows: bool = True  # horizon rows for arm links 1-3 (besides the platform)
    hold_arm_when_relaxed: bool = False  # an infeasible horizon: re-solve with the arm held still (issue 14 trace)
    plan_arm: bool = True  # later blocks plan the arm too; False: only the wheels (the arm holds still after step 1)
    route_memory: bool = True  # "search": walkers who repeat their routes predicted from their own past (prediction.py;
    # train:90 0.756 / 0.128 -> 0.783 / 0.078, validation 5000-5049 0.84 / 0.09 -> 0.86 / 0.05, docs/design.md)

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                raise ValueError(f"PredictiveConfig.{name}={getattr(self, name)!r}: {what}")

        need(self.formulation in FORMULATIONS, "formulation", f"known: {', '.join(FORMULATIONS)}")
        need(self.guess in GUESSES, "guess", f"known: {', '.join(GUESSES)}")
        blocks = tuple(self.blocks)
        need(len(blocks) >= 1 and all(isinstance(b, (int, np.integer)) and b >= 1 for b in blocks)
             and blocks[0] == 1, "blocks", "positive integers, the first 1 (the applied step)")
        object.__setattr__(self, "blocks", tuple(int(b) for b in blocks))
        need(math.isfinite(self.min_horizon) and self.min_horizon > 0, "min_horizon", "must be > 0 (s)")
        need(isinstance(self.dense_steps, int) and self.dense_steps >= 1, "dense_steps", "an integer >= 1")
        need(isinstance(self.row_stride, int) and self.row_stride >= 1, "row_stride", "an integer >= 1")
        need(isinstance(self.search_lookahead, int) and self.search_lookahead >= 1, "search_lookahead",
             "an integer >= 1")
        for name in ("later_weight", "velocity_tau", "limb_swing", "envelope_growth", "reaction_time",
                     "evasive_margin", "max_turn_rate", "separation_scale", "search_separation"):
            value = getattr(self, name)
            need(isinstance(value, (int, float)) and math.isfinite(value) and value >= 0, name, "a finite number >= 0")
        for name in ("lost_track_timeout", "row_distance"):
            value = getattr(self, name)
            need(isinstance(value, (int, float)) and math.isfinite(value) and value > 0, name, "a finite number > 0")
        need(0 < self.horizon_relax_scale <= 1, "horizon_relax_scale", "must lie in (0, 1]")
        need(isinstance(self.route_memory, (bool, np.bool_)), "route_memory", "must be True or False")

    @property
    def steps(self) -> int:
        """Horizon length N in control steps."""
        return int(sum(self.blocks))

    def checkpoints(self) -> np.ndarray:
        """Steps j (1..N) that get rows: every step up to ``dense_steps``, then every ``row_stride``-th and N."""
        n = self.steps
        steps = set(range(1, min(self.dense_steps, n) + 1)) | set(range(self.dense_steps, n + 1, self.row_stride))
        steps.add(n)
        return np.array(sorted(steps))


@dataclass(frozen=True)
class ShieldConfig:
    """DCBF/DCLF QP (paper eqs. 11-13, 32-40; spec section 3)."""

    mode: str = "threat"  # paper's "DCBF (D&V)"
    # m, D_min; None (default): the world's WorldConfig.d_min, its one source. A value that differs from the
    # world's is refused when the shield meets the world (cbf_gym.shield.Shield).
    d_min: float | None = None
    gamma: float = 0.3  # DCBF decay, in (0, 1] (spec)
    alpha: float = 0.2  # DCLF decay, in (0, 1] (spec)
    beta: float = 100.0  # weight of the DCLF slack delta^2 (spec)
    dclf_radius: float = 1.0  # m, DCLF active when d_g below this (spec: "near the target")
    use_dclf: bool = False  # a shield over a learned policy has no target model by default
    detection_distance: float = 2.0  # m, modes "all" and "per_body*" keep pairs/bodies closer than this (spec)
    threat_gamma_gain: float = 2.0  # "per_body_gamma": row decay gamma / (1 + gain k) (issue #8, docs/safety.md)
    threat_margin_gain: float = 0.5  # "per_body_margin": row margin min(gain k d, cap) (issue #8, docs/safety.md)
    threat_margin_cap: float = 0.15  # m, largest threat margin of "per_body_margin" (issue #8)
    include_other_robots: bool = True  # other robots' segments are moving obstacles (spec)
    # Passive safety (issue 14): every robot point closer than D_min to a human gets a row that is never
    # relaxed, n^T J_P nu >= 0: the robot may stop or retreat, never move towards that human, even when the QP
    # must be relaxed. A contact a faster human then forces is not robot-caused (docs/safety.md).
    passive: bool = False
    lost_track_speed: float = 2.0  # m/s, a lost human track's margin grows at this speed, straight at the robot
    # (ISO 13855's 1.6 m/s walking speed rounded up, above the 1.8 m/s of the fastest random human; docs/safety.md)
    lost_track_reach: float = 1.0  # m, a never-seen keypoint lies this close to its human's seen ones (docs/safety.md)
    k_max: float = 1e6  # cap of the threat index (spec: "a large finite value")
    relax_weight: float = 1e6  # weight of the per-row slack of the relaxed QP (spec)
    solver: str = "daqp-direct"  # QP backend; spec: "piqp" (docs/design.md, "Changes to the spec's defaults")
    active_tol: float = 1e-6  # a row is active when its residual is below this
    predictive: PredictiveConfig = field(default_factory=lambda: PredictiveConfig())  # mode "predictive"'s horizon

    def __post_init__(self) -> None:
        _require(self.mode in SHIELD_MODES, "mode", self.mode, f"known modes: {', '.join(SHIELD_MODES)}")
        _require(self.d_min is None or (math.isfinite(self.d_min) and self.d_min >= 0), "d_min", self.d_min,
                 "must be None (the world's) or a finite number >= 0")
        _require(0 < self.gamma <= 1, "gamma", self.gamma, "must lie in (0, 1]")
        _require(0 < self.alpha <= 1, "alpha", self.alpha, "must lie in (0, 1]")
        _require(self.beta > 0, "beta", self.beta, "must be > 0")
        _require(self.detection_distance > 0, "detection_distance", self.detection_distance, "must be > 0")
        _require(self.k_max > 0, "k_max", self.k_max, "must be > 0")
        for name in ("threat_gamma_gain", "threat_margin_gain", "threat_margin_cap"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value >= 0, name, value, "must be a finite number >= 0")
        _require(self.relax_weight > 0, "relax_weight", self.relax_weight, "must be > 0")
        _require(isinstance(self.predictive, PredictiveConfig), "predictive", self.predictive,
                 "must be a PredictiveConfig")
        for name in ("lost_track_speed", "lost_track_reach"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value >= 0, name, value, "must be a finite number >= 0")


@dataclass(frozen=True)
class NominalConfig:
    """Nominal end-effector controller (paper eqs. 5-7)."""

    k_s: float = 1.0  # gain K_s (spec)
    damping: float = 0.1  # damped pseudo-inverse of the limit-weighted J_e (spec: "damped"; see docs/design.md)
    orientation_weight: float = 1.0  # weight of the rotational part of the twist (1 = paper)

    def __post_init__(self) -> None:
        _require(math.isfinite(self.k_s) and self.k_s > 0, "k_s", self.k_s, "must be a positive finite number")
        for name in ("damping", "orientation_weight"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value >= 0, name, value, "must be a finite number >= 0")


@dataclass(frozen=True)
class DWAConfig:
    """Dynamic Window Approach for the platform (paper Sec. 5.1, ref. 41)."""

    horizon: int = 6  # rollout steps (paper)
    w_target: float = 0.70  # scoring weights (paper)
    w_velocity: float = 0.15
    w_obstacle: float = 0.05
    w_orientation: float = 0.05
    w_smoothness: float = 0.05
    samples_v: int = 7  # samples per axis of the dynamic window (spec is silent)
    samples_w: int = 5
    max_accel: float = 1.0  # m/s^2, window half-width on vx, vy (spec is silent)
    max_ang_accel: float = 2.0  # rad/s^2, window half-width on w
    obstacle_radius: float = 1.0  # m, obstacle cost influence (spec is silent)

    def __post_init__(self) -> None:
        for name in ("horizon", "samples_v", "samples_w"):
            value = getattr(self, name)
            _require(isinstance(value, int) and value >= 1, name, value, "must be an integer >= 1")
        for name in ("w_target", "w_velocity", "w_obstacle", "w_orientation", "w_smoothness"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value >= 0, name, value, "must be a finite number >= 0")
        for name in ("max_accel", "max_ang_accel", "obstacle_radius"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value > 0, name, value, "must be a positive finite number")


@dataclass(frozen=True)
class APFConfig:
    """Artificial potential field for the arm (paper Sec. 5.1)."""

    k_attract: float = 1.5  # target attraction (paper)
    k_repulse: float = 0.5  # human repulsion (paper)
    influence_radius: float = 1.0  # m, repulsion acts inside this (spec: "an influence radius")

    def __post_init__(self) -> None:
        for name in ("k_attract", "k_repulse"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value >= 0, name, value, "must be a finite number >= 0")
        _require(math.isfinite(self.influence_radius) and self.influence_radius > 0, "influence_radius",
                 self.influence_radius, "must be a positive finite number")


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms of the env (documented in ``envs/mobile_cbf_v0.py``)."""

    progress: float = 1.0  # per metre of end-effector distance gained
    success: float = 10.0  # bonus on reaching the target
    collision: float = -10.0  # penalty on a ground-truth contact
    cost: float = 0.0  # per step below D_min (0: cost is reported in info, not in the reward)
    time: float = -0.01  # per step
    # per unit of log(d + goal_tolerance) gained, d the end-effector distance (0: off). A potential-based
    # shaping term (docs/rl.md, round 7): it pays as much for the last half metre as for the metres before.
    precision: float = 0.0

    def __post_init__(self) -> None:
        for name in ("progress", "success", "collision", "cost", "time", "precision"):
            value = getattr(self, name)
            _require(isinstance(value, (int, float)) and math.isfinite(value), name, value, "must be a finite number")


@dataclass(frozen=True)
class WorldConfig:
    """The simulated world (spec section 2)."""

    dt: float = 0.1  # s, control period (spec)
    max_steps: int = 300  # episode limit, 30 s (spec)
    goal_tolerance: float = 0.05  # m, success radius of the end effector (spec)
    d_min: float = 0.5  # m, D_min (spec; the paper does not give it): cost, metrics and every shield's default
    human_scale: float = 0.25  # humanoid.urdf globalScaling (spec)
    max_humans_obs: int = 8  # humans in the observation, padded (spec: "a documented maximum")
    collision_margin: float = 0.0  # m, ground truth below this is a collision
    # every scripted human walks at its scenario speed times this (1: the scenario's; the paper scenario's
    # humans walk at 1.0 m/s, the paper's "about 1 m/s"; a knob of the robustness study, docs/reproduction.md)
    human_speed_scale: float = 1.0
    # the humans' feet (a toe keypoint and an ankle-to-toe segment each) in what the controllers see, beyond
    # the spec's 13 segments; off: the spec's skeleton (measured both ways: docs/design.md, "The humans' feet")
    human_feet: bool = False
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        _require(math.isfinite(self.dt) and self.dt > 0, "dt", self.dt, "must be > 0")
        _require(self.max_steps > 0, "max_steps", self.max_steps, "must be > 0")
        _require(self.d_min >= 0, "d_min", self.d_min, "must be >= 0")
        _require(self.goal_tolerance > 0, "goal_tolerance", self.goal_tolerance, "must be > 0")
        _require(isinstance(self.human_feet, bool), "human_feet", self.human_feet, "must be True or False")
        _require(math.isfinite(self.human_speed_scale) and self.human_speed_scale > 0, "human_speed_scale",
                 self.human_speed_scale, "must be a positive finite number")
