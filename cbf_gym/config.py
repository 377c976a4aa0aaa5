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

from cbf_gym.modes import DEFAULT_MODE, SHIELD_MODES  # the one table of modes (names re-exported)

__all__ = [
    "RobotConfig",
    "ShieldConfig",
    "LookaheadConfig",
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


@dataclass(frozen=True)
class LookaheadConfig:
    """The look-ahead of mode ``lookahead`` (:mod:`cbf_gym.lookahead`; ``ShieldConfig.lookahead``): the humans'
    predictor and the search over the platform's ways.

    D_min, the limits and dt come from the world, ShieldConfig and RobotConfig, never from here. The values
    were chosen on TRAIN_SEEDS and validation seeds (``docs/design.md``; the record in ``docs/logs/``).
    """

    steps: int = 20  # control steps looked ahead: 2 s at dt 0.1 (the humans predicted, the ways searched)
    # -- the predictor (cbf_gym.lookahead.prediction)
    velocity_tau: float = 0.3  # s, time constant of the humans' velocity filter; about 3 steps
    limb_swing: float = 0.1  # m, limbs' reach beyond the keypoints' spread now (measured, docs/design.md)
    envelope_growth: float = 0.1  # m/s, radius growth with look-ahead (turns, speed changes; assumed)
    max_turn_rate: float = 1.0  # rad/s, the prediction follows a turning velocity up to this rate (0: straight);
    # an orbit of radius 2 m at 1.8 m/s turns at 0.9 rad/s (cbf_gym.scenarios)
    heading_speed: float = 0.2  # m/s, below this a human's heading (and so its turn rate) is not measured
    lost_track_timeout: float = 0.5  # s, a track lost longer ends in a protective stop (the safe stop)
    # -- the route memory: a walker who walked here before is predicted to do as it did then
    # (train:90 0.756 / 0.128 -> 0.783 / 0.078, validation 5000-5049 0.84 / 0.09 -> 0.86 / 0.05, docs/design.md)
    route_memory: bool = True
    route_match: float = 0.3  # m, a past axis this close to the axis now matches,
    route_away: float = 1.0  # m, if the axis went farther than this from here in between,
    route_lag: float = 2.0  # s, at least this long ago (and at least the look-ahead),
    route_cos: float = 0.9  # heading then along (cos above this) or against (below minus this) the heading now,
    route_speed: float = 0.3  # m/s, for a human walking faster than this
    # -- the search (cbf_gym.lookahead.search)
    search_separation: float = 0.5  # wanted footprint-to-cylinder clearance, x D_min
    search_lookahead: int = 6  # the reference heads for the chosen way's cell this many steps ahead
    search_tolerance: float = 0.02  # m, ends this close to the best worst clearance count as equally safe

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                raise ValueError(f"LookaheadConfig.{name}={getattr(self, name)!r}: {what}")

        for name in ("steps", "search_lookahead"):
            value = getattr(self, name)
            need(isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1, name,
                 "an integer >= 1")
        for name in ("velocity_tau", "limb_swing", "envelope_growth", "max_turn_rate", "heading_speed",
                     "route_match", "route_away", "route_lag", "route_speed", "search_separation",
                     "search_tolerance"):
            value = getattr(self, name)
            need(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                 and value >= 0, name, "a finite number >= 0")
        need(isinstance(self.lost_track_timeout, (int, float)) and math.isfinite(self.lost_track_timeout)
             and self.lost_track_timeout > 0, "lost_track_timeout", "a finite number > 0 (s)")
        need(isinstance(self.route_cos, (int, float)) and 0 <= self.route_cos <= 1, "route_cos", "must lie in [0, 1]")
        need(isinstance(self.route_memory, (bool, np.bool_)), "route_memory", "must be True or False")


@dataclass(frozen=True)
class ShieldConfig:
    """The shield: DCBF/DCLF QP (paper eqs. 11-13, 32-40; spec section 3). ``ShieldConfig()`` is the product's
    default shield (``docs/design.md``, "The default shield"); the paper's controller names its settings
    (``mode="threat", passive=False``, agent ``paper``)."""

    # the look-ahead search, then per_body_margin's rows with passive rows (cbf_gym.modes.DEFAULT_MODE; the
    # paper's "DCBF (D&V)" is mode "threat"; evidence: docs/design.md, "The default shield")
    mode: str = DEFAULT_MODE
    # m, D_min; None (default): the world's WorldConfig.d_min, its one source. A value that differs from the
    # world's is refused when the shield meets the world (cbf_gym.shield.Shield).
    d_min: float | None = None
    gamma: float = 0.3  # DCBF decay, in (0, 1] (spec)
    alpha: float = 0.2  # DCLF decay, in (0, 1] (spec)
    beta: float = 100.0  # weight of the DCLF slack delta^2 (spec)
    dclf_radius: float = 1.0  # m, DCLF active when d_g below this (spec: "near the target")
    use_dclf: bool = False  # a shield over a learned policy has no target model by default
    detection_distance: float = 2.0  # m, modes "all" and "per_body*" keep pairs/bodies closer than this (spec)
    threat_gamma_gain: float = 2.0  # "per_body_gamma": row decay gamma / (1 + gain k) (docs/safety.md)
    threat_margin_gain: float = 0.5  # "per_body_margin", "lookahead": row margin min(gain k d, cap) (docs/safety.md)
    threat_margin_cap: float = 0.15  # m, largest threat margin of "per_body_margin" and "lookahead"
    include_other_robots: bool = True  # other robots' segments are moving obstacles (spec)
    # Passive safety: every robot point closer than D_min to a human gets a row that is never relaxed,
    # n^T J_P nu >= 0: the robot may stop or retreat, never move towards that human, even when the QP must be
    # relaxed. A contact a faster human then forces is not robot-caused (docs/safety.md).
    passive: bool = True
    lost_track_speed: float = 2.0  # m/s, a lost human track's margin grows at this speed, straight at the robot
    # (ISO 13855's 1.6 m/s walking speed rounded up, above the 1.8 m/s of the fastest random human; docs/safety.md)
    lost_track_reach: float = 1.0  # m, a never-seen keypoint lies this close to its human's seen ones (docs/safety.md)
    k_max: float = 1e6  # cap of the threat index (spec: "a large finite value")
    relax_weight: float = 1e6  # weight of the per-row slack of the relaxed QP (spec)
    solver: str = "daqp-direct"  # QP backend; spec: "piqp" (docs/design.md, "Changes to the spec's defaults")
    active_tol: float = 1e-6  # a row is active when its residual is below this
    lookahead: LookaheadConfig = field(default_factory=lambda: LookaheadConfig())  # mode "lookahead"'s predictor, search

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
        _require(isinstance(self.lookahead, LookaheadConfig), "lookahead", self.lookahead,
                 "must be a LookaheadConfig")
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
    # m, ground truth (PyBullet's getClosestPoints) is searched up to this; farther reads as inf. train.py's envs
    # use d_min: what training reads of it is the collision (below collision_margin), and every distance below
    # D_min stays exact (docs/design.md, "Changes of behaviour on 2026-12-20")
    truth_range: float = 3.0
    # every scripted human walks at its scenario speed times this (1: the scenario's; the paper scenario's
    # humans walk at 1.0 m/s, the paper's "about 1 m/s"; a knob of the robustness study, docs/reproduction.md)
    human_speed_scale: float = 1.0
    # the humans' feet (a toe keypoint and an ankle-to-toe segment each) in what the controllers see, beyond
    # the spec's 13 segments; off: the spec's skeleton (measured both ways: docs/design.md, "The humans' feet")
    human_feet: bool = False
    # Reactive humans (envs/crowd.py; SPEC.md section 6). Read only when human_motion is "reactive": the defaults keep
    # today's scripted humans, who ignore the robots (spec section 2).
    human_motion: str = "scripted"  # "scripted": the scenario's preset paths; "reactive": navground pedestrians
    human_model: str = "hl"  # navground behaviour: HL (Guzzi et al. 2013), "orca", "hrvo", "social_force"
    # share of reactive humans who see the robots (0: CrowdNav's invisible robot, as the scripted humans; 1: all),
    # who they are drawn from the seed; every human_behaviour but "regular" sees them whatever this is
    robot_visibility: float = 0.0
    # people's behaviours towards the robots, after HuNavSim (envs/crowd.py): one name for every human, or a mix in
    # the scenario's order, e.g. "threatening:1,regular" (the first human threatening, the others regular)
    human_behaviour: str = "regular"
    human_speed: float | None = None  # m/s, every reactive human's desired speed; None: drawn as below
    human_speed_mean: float = 1.34  # m/s, desired speeds ~ N(mean, std) clipped to the range (pedsim, Arena-Rosnav)
    human_speed_std: float = 0.26  # m/s
    human_speed_range: tuple[float, float] = (0.5, 2.0)  # m/s
    human_radius: float = 0.3  # m, a reactive human's disc (CrowdNav's human radius)
    # A crowd's level of detail (envs/crowd.py): a reactive human walking its way farther than far_human_distance
    # from every robot's platform centre runs its behaviour every far_human_period control steps and holds the
    # command in between, as a navground agent whose control period is that long. 1: every human every step (exact)
    far_human_period: int = 1
    far_human_distance: float = 10.0  # m (HuNavSim's view distance); a reacting human plans every step anyway
    # m, a recorded pedestrian whose track begins closer than d_min + this to a robot (ground truth, whole bodies)
    # is left out of the episode (envs.world.World.suppressed_entries): nobody appears in a robot's face
    entry_margin: float = 0.5
    # the most humans a replayed scene holds (the pedestrians nearest the robots' ways; cbf_gym.scenarios.replay);
    # not the observation's K (max_humans_obs)
    max_scene_humans: int = 8
    # humans of scenario "random" (None: 1-8 drawn from the seed, as before) and "circle_crossing" (None: 5)
    n_humans: int | None = None
    circle_radius: float = 4.0  # m, the humans' circle of scenario "circle_crossing" (CrowdNav's)
    reward: RewardConfig = field(default_factory=RewardConfig)

    # The names of human_motion, human_model and human_behaviour (class constants, not fields).
    HUMAN_MOTIONS = ("scripted", "reactive")
    HUMAN_MODELS = ("hl", "orca", "hrvo", "social_force")
    HUMAN_BEHAVIOURS = ("regular", "impassive", "surprised", "scared", "curious", "threatening")

    def __post_init__(self) -> None:
        _require(math.isfinite(self.dt) and self.dt > 0, "dt", self.dt, "must be > 0")
        _require(self.max_steps > 0, "max_steps", self.max_steps, "must be > 0")
        _require(self.d_min >= 0, "d_min", self.d_min, "must be >= 0")
        _require(self.goal_tolerance > 0, "goal_tolerance", self.goal_tolerance, "must be > 0")
        _require(isinstance(self.truth_range, (int, float)) and math.isfinite(self.truth_range)
                 and self.truth_range > 0 and self.truth_range >= self.collision_margin, "truth_range",
                 self.truth_range, "must be a finite number > 0 and >= collision_margin (m)")
        _require(isinstance(self.human_feet, bool), "human_feet", self.human_feet, "must be True or False")
        _require(isinstance(self.entry_margin, (int, float)) and math.isfinite(self.entry_margin)
                 and self.entry_margin >= 0, "entry_margin", self.entry_margin, "must be a finite number >= 0 (m)")
        _require(isinstance(self.max_scene_humans, int) and not isinstance(self.max_scene_humans, bool)
                 and self.max_scene_humans >= 1, "max_scene_humans", self.max_scene_humans, "must be an integer >= 1")
        _require(self.n_humans is None or (isinstance(self.n_humans, int) and not isinstance(self.n_humans, bool)
                                           and self.n_humans >= 0), "n_humans", self.n_humans,
                 "must be None (drawn) or an integer >= 0")
        _require(isinstance(self.circle_radius, (int, float)) and math.isfinite(self.circle_radius)
                 and self.circle_radius > 0, "circle_radius", self.circle_radius, "must be a positive finite number (m)")
        _require(isinstance(self.max_humans_obs, int) and self.max_humans_obs >= 0, "max_humans_obs",
                 self.max_humans_obs, "must be an integer >= 0")
        _require(math.isfinite(self.human_speed_scale) and self.human_speed_scale > 0, "human_speed_scale",
                 self.human_speed_scale, "must be a positive finite number")
        _require(self.human_motion in self.HUMAN_MOTIONS, "human_motion", self.human_motion,
                 f"known motions: {', '.join(self.HUMAN_MOTIONS)}")
        _require(self.human_model in self.HUMAN_MODELS, "human_model", self.human_model,
                 f"known models: {', '.join(self.HUMAN_MODELS)}")
        _require(isinstance(self.robot_visibility, (int, float)) and not isinstance(self.robot_visibility, bool)
                 and 0.0 <= self.robot_visibility <= 1.0,
                 "robot_visibility", self.robot_visibility, "a share in [0, 1]")
        self._behaviour_mix(self.human_behaviour)
        _require(self.human_speed is None or (isinstance(self.human_speed, (int, float))
                                              and math.isfinite(self.human_speed) and self.human_speed > 0),
                 "human_speed", self.human_speed, "must be None (drawn) or a positive finite number (m/s)")
        _require(isinstance(self.human_speed_mean, (int, float)) and math.isfinite(self.human_speed_mean)
                 and self.human_speed_mean > 0, "human_speed_mean", self.human_speed_mean,
                 "must be a positive finite number (m/s)")
        _require(isinstance(self.human_speed_std, (int, float)) and math.isfinite(self.human_speed_std)
                 and self.human_speed_std >= 0, "human_speed_std", self.human_speed_std,
                 "must be a finite number >= 0 (m/s)")
        try:
            low, high = (float(v) for v in self.human_speed_range)
        except (TypeError, ValueError):
            low = high = math.nan
        _require(math.isfinite(low) and math.isfinite(high) and 0 < low <= high, "human_speed_range",
                 self.human_speed_range, "needs two finite speeds 0 < low <= high (m/s)")
        object.__setattr__(self, "human_speed_range", (low, high))
        _require(isinstance(self.human_radius, (int, float)) and math.isfinite(self.human_radius)
                 and self.human_radius > 0, "human_radius", self.human_radius, "must be a positive finite number (m)")
        _require(isinstance(self.far_human_period, int) and not isinstance(self.far_human_period, bool)
                 and self.far_human_period >= 1, "far_human_period", self.far_human_period,
                 "must be an integer >= 1 (control steps; 1: every step)")
        _require(isinstance(self.far_human_distance, (int, float)) and not isinstance(self.far_human_distance, bool)
                 and math.isfinite(self.far_human_distance) and self.far_human_distance > 0, "far_human_distance",
                 self.far_human_distance, "must be a positive finite number (m)")

    @classmethod
    def _behaviour_mix(cls, text: str) -> tuple[tuple[str, int | None], ...]:
        """``human_behaviour`` as ((name, count or None), ...); a ValueError naming the field otherwise.

        Items are comma-separated, ``name:count`` (the next ``count`` humans) or a bare ``name`` (every human
        left), at most one bare name and only last.
        """
        def fail(what: str) -> None:
            raise ValueError(f"human_behaviour={text!r}: {what}; known behaviours: {', '.join(cls.HUMAN_BEHAVIOURS)}")

        if not isinstance(text, str) or not text.strip():
            fail("needs a behaviour or a mix such as 'threatening:1,regular'")
        items: list[tuple[str, int | None]] = []
        parts = [part.strip() for part in text.split(",")]
        for i, part in enumerate(parts):
            name, colon, count = (s.strip() for s in part.partition(":"))
            if name not in cls.HUMAN_BEHAVIOURS:
                fail(f"unknown behaviour {name!r}")
            if not colon:
                if i != len(parts) - 1:
                    fail(f"the bare {name!r} (every human left) must come last")
                items.append((name, None))
                continue
            if not (count.isdigit() and int(count) > 0):
                fail(f"{part!r}: the count must be a positive integer")
            items.append((name, int(count)))
        return tuple(items)

    def human_behaviours(self, n_humans: int) -> tuple[str, ...]:
        """Each of ``n_humans``' behaviour, in the scenario's order: :attr:`human_behaviour` expanded.

        A ``name:count`` item takes the next ``count`` humans (cut at ``n_humans``: scenarios differ in size),
        a bare name every human left; humans past the mix are ``regular``.
        """
        out: list[str] = []
        for name, count in self._behaviour_mix(self.human_behaviour):
            out += [name] * (n_humans - len(out) if count is None else min(count, n_humans - len(out)))
        return tuple(out + ["regular"] * (n_humans - len(out)))
