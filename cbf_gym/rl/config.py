"""The run config, ``config.json``: written by ``train.py``, read by :class:`agents.sb3_agent.SB3Agent`.

One owner of the format. A run's record holds every training flag (``--kebab-case`` as ``snake_case``),
the ``--set`` / ``--preset`` overrides (``preset``, ``overrides``) and :func:`run_record`'s extras
(``env_steps``, ``wall_time_s``, ``steps_per_second``, ``checkpoint``, ``observation_shape``, ``action``,
``obs_norm``, ``versions``, ``shield_audit``, ``final_eval``). What an agent needs to act as it was
trained is :class:`PolicySpec` (the input of :class:`cbf_gym.rl.pipeline.PolicyPipeline`). Also here:
the checks on the training flags (:func:`check_args`; the agent names are checked by the caller's
validator, as this edge does not import :mod:`agents`) and the configs every training env is built from
(:func:`world_config`, :func:`env_kwargs`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from cbf_gym.config import RewardConfig, WorldConfig
from cbf_gym.overrides import Overrides, parse_overrides
from cbf_gym.scenarios import SCENARIO_NAMES, SEEDED, TEST_SEEDS, TRAIN_SEEDS, cached_recording
from cbf_gym.shield import SHIELD_NAMES
from envs.egocentric import OBSERVATIONS

__all__ = ["CONFIG_FILE", "ALGOS", "SHIELDS", "OBSERVATIONS", "PolicySpec", "read_run_config", "write_run_config", "run_record",
           "check_args", "overrides", "world_config", "env_kwargs", "train_seeds", "eval_seeds",
           "fixed_observation_statistics"]

CONFIG_FILE = "config.json"
ALGOS = ("ppo", "sac")
#: ``train.py --shield``: ``none``, ``default`` (the product's shield) or a mode (:data:`cbf_gym.shield.SHIELD_NAMES`).
SHIELDS = SHIELD_NAMES


@dataclass(frozen=True)
class PolicySpec:
    """What a saved policy needs at evaluation to act as it was trained (the keys of the run config).

    A ``ValueError`` names a field whose value is not one of the known ones.
    """

    algo: str = "ppo"
    shield: str = "none"  # the shield it was trained through, as train.py --shield names it (SHIELDS); "none"
    obs_norm: str | None = None  # file of the observation statistics beside the model; None: raw observations
    observe_humans: bool = True  # False: trained (and so evaluated) blind to the humans
    residual: float = 0.0  # > 0: the policy corrects the nominal controller by this x its action x limits
    residual_fade: float = 0.0  # the correction fades to 0 within this distance of the target (m); older runs: 0
    threat_features: bool = False  # the residual's observation carries the shield's closest obstacles
    residual_base: str = "nominal"  # the controller the residual corrects: eq. 7, or an agent's name (ours)
    observation: str = "keypoints"  # the observation layout it saw (envs.egocentric.OBSERVATIONS)

    def __post_init__(self) -> None:
        for name, known in (("algo", ALGOS), ("shield", SHIELDS), ("observation", OBSERVATIONS)):
            if getattr(self, name) not in known:
                raise ValueError(f"policy {name} {getattr(self, name)!r} unknown; known: {', '.join(known)}")
        for name in ("residual", "residual_fade"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"policy {name} {value!r}: must be a finite number >= 0")

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> PolicySpec:
        """The spec of a run config (or of ``vars(args)`` of ``train.py``'s flags); absent or null keys keep
        their defaults (older runs)."""
        return cls(**{f.name: record[f.name] for f in fields(cls) if record.get(f.name) is not None})


def read_run_config(model: str | Path) -> dict[str, Any]:
    """The record beside ``model`` (``<model>.json``, else ``config.json`` in its folder; ``{}`` without)."""
    model = Path(model)
    for candidate in (model.with_suffix(".json"), model.parent / CONFIG_FILE):
        if candidate.is_file():
            try:
                return json.loads(candidate.read_text())
            except ValueError as exc:
                raise ValueError(f"{candidate} (the config of {model}) is not valid JSON: {exc}") from None
    return {}


def write_run_config(folder: str | Path, record: dict[str, Any]) -> Path:
    path = Path(folder) / CONFIG_FILE
    path.write_text(json.dumps(record, indent=1))
    return path


def run_record(args, *, env_steps: int, wall: float, observation_shape: tuple[int, ...], obs_norm: str | None,
               checkpoint: bool = False, shield_audit: dict | None = None, final_eval: dict | None = None,
               behaviour_cloning: dict | None = None) -> dict:
    """The run config of a training run with flags ``args`` (an ``argparse.Namespace``)."""
    import stable_baselines3
    import torch

    action = (f"residual: {args.residual_base} + {args.residual} x min(1, d_goal / {args.residual_fade} m) x [-1, 1] x limits"
              if args.residual else "normalised to [-1, 1]")
    record = {**vars(args), **overrides(args).record(), "env_steps": int(env_steps), "wall_time_s": round(wall, 1),
              "steps_per_second": round(env_steps / max(wall, 1e-9), 1), "checkpoint": checkpoint,
              "observation_shape": list(observation_shape), "action": action, "obs_norm": obs_norm,
              "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}}
    if behaviour_cloning is not None:
        record["behaviour_cloning"] = behaviour_cloning
    if shield_audit is not None:
        record["shield_audit"] = shield_audit
    if final_eval is not None:
        record["final_eval"] = {**final_eval, "seeds": eval_seeds(args)}
    return record


# ---------------------------------------------------------------------------------------------- the flags
def _is_positive(text: str) -> bool:
    try:
        return math.isfinite(float(text)) and float(text) > 0
    except ValueError:
        return False


def check_args(args, check_agent: Callable[[str], Any] | None = None):
    """Check ``train.py``'s flags; normalise ``init_model`` (a file), ``human_curriculum`` (a (start, end)
    pair) and ``out``. Raises ``ValueError`` with the message for the user.

    ``check_agent(name)`` raises ``ValueError`` for an unknown agent name (``train.py`` passes
    ``agents.make_agent``); it checks ``--co-agent``, ``--bc-teacher`` and ``--residual-base``. Without
    it those names are left to the run to check (this edge does not import :mod:`agents`).
    """

    def agent(flag: str, name: str) -> None:
        if check_agent is None:
            return
        try:
            check_agent(name)
        except ValueError as exc:
            raise ValueError(f"{flag}: {exc}") from None
    parse_overrides(args.overrides, args.preset)
    if args.algo not in ALGOS:
        raise ValueError(f"unknown algorithm {args.algo!r}; known: {', '.join(ALGOS)}")
    if args.shield not in SHIELDS:
        raise ValueError(f"unknown shield {args.shield!r}; known: {', '.join(SHIELDS)}")
    if args.scenario not in SCENARIO_NAMES:
        raise ValueError(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIO_NAMES)}")
    tracks = getattr(args, "tracks", None) or []
    if args.scenario == "replay" and not tracks:
        raise ValueError("--scenario replay needs the recordings: --tracks FILE [--tracks FILE ...]")
    if tracks and args.scenario != "replay":
        raise ValueError(f"--tracks are the recordings of --scenario replay, not of {args.scenario!r}")
    for path in tracks:
        try:
            cached_recording(path)
        except (ValueError, OSError) as exc:
            raise ValueError(f"--tracks: {exc}") from None
    if args.co_agent != "none":
        agent("--co-agent", args.co_agent)
    if args.checkpoint_freq < 0:
        raise ValueError("--checkpoint-freq must be >= 0 (0: save only at the end)")
    if args.init_model:
        path = Path(args.init_model)
        path = path / "model.zip" if path.is_dir() else path
        if not path.is_file():
            raise ValueError(f"--init-model: model file not found: {path}")
        args.init_model = str(path)
    if args.human_cap is not None:
        if args.human_cap < 0:
            raise ValueError(f"--human-cap {args.human_cap}: must be >= 0")
        if args.human_curriculum:
            raise ValueError("--human-cap and --human-curriculum both set the training humans; give one")
        if args.scenario != "random":
            raise ValueError(f"--human-cap needs --scenario random (scenario {args.scenario!r} is fixed)")
    if args.human_curriculum and not isinstance(args.human_curriculum, tuple):
        try:
            start, end = (int(v) for v in args.human_curriculum.split(","))
        except ValueError:
            start = end = -1
        if not 0 <= start < end:
            raise ValueError(f"--human-curriculum {args.human_curriculum!r}: START,END with 0 <= START < END, "
                             "e.g. 300000,900000")
        args.human_curriculum = (start, end)
        if args.scenario != "random":
            raise ValueError(f"--human-curriculum needs --scenario random (scenario {args.scenario!r} is fixed)")
    if fixed_observation_statistics(args) and args.obs_stats_steps < 1:
        raise ValueError("--obs-stats-steps must be >= 1 with --human-curriculum or --human-cap and --normalize-obs")
    for name in ("timesteps", "n_envs", "max_steps", "batch_size", "n_steps", "eval_episodes", "torch_threads"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
    if not (math.isfinite(args.residual) and args.residual >= 0):
        raise ValueError(f"--residual {args.residual!r} must be a finite number >= 0 (0: no residual)")
    if args.observation != "keypoints" and not args.observe_humans:
        raise ValueError(f"--observation {args.observation} shows the humans; it contradicts --no-observe-humans")
    if args.bc_teacher:
        agent("--bc-teacher", args.bc_teacher)
        if args.algo != "ppo" or args.residual or args.init_model:
            raise ValueError("--bc-teacher warm-starts a PPO policy of the whole command (not with --residual "
                             "or --init-model)")
        if args.normalize_reward:
            raise ValueError("--bc-teacher fits the critic to raw returns: give --no-normalize-reward")
        if args.bc_steps < 1 or args.bc_epochs < 1:
            raise ValueError("--bc-steps and --bc-epochs must be >= 1")
        if not (math.isfinite(args.bc_noise) and args.bc_noise >= 0):
            raise ValueError(f"--bc-noise {args.bc_noise!r} must be a finite number >= 0")
    if args.residual_base != "nominal":
        if not args.residual:
            raise ValueError("--residual-base needs --residual (the base is what the residual corrects)")
        agent("--residual-base", args.residual_base)
    if args.threat_features and not args.residual:
        raise ValueError("--threat-features needs --residual (the features come with the residual's observation)")
    if args.threat_features and not args.observe_humans:
        raise ValueError("--threat-features shows the humans to the policy; it contradicts --no-observe-humans")
    if not (math.isfinite(args.residual_fade) and args.residual_fade >= 0):
        raise ValueError(f"--residual-fade {args.residual_fade!r} must be a finite number >= 0 (m; 0: no fade)")
    ent = args.sac_ent_coef
    if not (ent == "auto" or (ent.startswith("auto_") and _is_positive(ent[5:])) or _is_positive(ent)):
        raise ValueError(f"--sac-ent-coef {ent!r}: a number > 0, 'auto' or 'auto_<initial value > 0>'")
    if not all(x.strip().isdigit() for x in args.net.split(",")):
        raise ValueError(f"--net {args.net!r}: comma-separated layer sizes, e.g. 128,128")
    if args.out is None:
        args.out = f"runs/{args.algo}_{args.shield}_{args.seed}"
    return args


def overrides(args) -> Overrides:
    """The ``--preset`` and ``--set`` overrides of ``args``."""
    return parse_overrides(getattr(args, "overrides", ()), getattr(args, "preset", None))


def world_config(args) -> WorldConfig:
    """The task's flags, then the ``world`` section of ``--set`` / ``--preset``; ground truth searched up to
    D_min unless ``--set world.truth_range`` says otherwise (training reads of it only the collision: the same
    observations, rewards and costs, without the exact distances of everything within 3 m)."""
    reward = RewardConfig(progress=args.reward_progress, success=args.reward_success,
                          collision=args.reward_collision, cost=args.reward_cost, time=args.reward_time,
                          precision=args.reward_precision)
    ov = overrides(args)
    world = ov.apply("world", WorldConfig(max_steps=args.max_steps, goal_tolerance=args.goal_tolerance, reward=reward))
    if "truth_range" not in ov.section("world"):
        world = replace(world, truth_range=max(world.d_min, world.collision_margin, 1e-3))
    return world


def env_kwargs(args) -> dict[str, Any]:
    """The configs every training and evaluation env is built from: world, robot (from ``--set``), the track
    files of scenario ``replay``."""
    ov = overrides(args)
    kwargs: dict[str, Any] = {"world_config": world_config(args), "observation": args.observation}
    if ov.section("robot"):
        kwargs["robot_config"] = ov.apply("robot")
    if getattr(args, "tracks", None):
        kwargs["tracks"] = list(args.tracks)
    return kwargs


def train_seeds(args) -> list[int]:
    """A seeded family (``random``, ``circle_crossing``, ``replay``) trains on :data:`TRAIN_SEEDS`; a fixed scenario
    is its one scenario."""
    return list(TRAIN_SEEDS) if args.scenario in SEEDED else [0]


def eval_seeds(args) -> list[int]:
    """The last ``--eval-episodes`` test seeds: held out from training, disjoint from ``evaluate.py --seeds test:N``."""
    return list(TEST_SEEDS[-args.eval_episodes:]) if args.scenario in SEEDED else [0]


def fixed_observation_statistics(args) -> bool:
    """Whether training fits the observation statistics once: when the policy sees the humans but training
    hides some of them (``--human-cap``, ``--human-curriculum``)."""
    return bool((args.human_curriculum or args.human_cap is not None) and args.observe_humans
                and args.normalize_obs)
