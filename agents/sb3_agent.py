"""A saved Stable-Baselines3 policy behind the agent interface.

``train.py`` saves ``model.zip`` beside ``config.json``; the config says which
algorithm trained it and which shield mode it was trained through. The agent
normalises observations with the saved running statistics (``obs_norm.npz``,
when the model was trained with ``--normalize-obs``), maps the policy's
normalised action in [-1, 1] back to joint velocities and, when the model was
trained with a shield, evaluates it through the same shield, so a policy is
always judged as it was trained. A residual model (``train.py --residual``)
sees the nominal action in its observation and corrects it
(:mod:`cbf_gym.residual`).

Models committed under ``models/<name>/`` are known by name (``ppo``,
``ppo_shielded``, ...): see :data:`MODEL_NAMES`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import RobotConfig, world_parameter
from cbf_gym.shield import Shield, shield_config

__all__ = ["SB3Agent", "MODEL_NAMES", "MODELS_DIR", "load_model", "load_obs_norm"]

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
ALGOS = ("ppo", "sac")


def _discover() -> dict[str, Path]:
    if not MODELS_DIR.is_dir():
        return {}
    return {d.name: d / "model.zip" for d in sorted(MODELS_DIR.iterdir()) if (d / "model.zip").is_file()}


#: Committed models by name.
MODEL_NAMES: dict[str, Path] = _discover()


def _read_config(path: Path) -> dict[str, Any]:
    for candidate in (path.with_suffix(".json"), path.parent / "config.json"):
        if candidate.is_file():
            try:
                return json.loads(candidate.read_text())
            except ValueError as exc:
                raise ValueError(f"{candidate} (the config of {path}) is not valid JSON: {exc}") from None
    return {}


#: Loaded models by (path, modification time, algorithm): evaluate.py builds one agent per robot and episode.
_LOADED: dict[tuple[str, int, str], Any] = {}


def load_model(path: str | Path, algo: str | None = None):
    """Load an SB3 model; a missing or incompatible file is a ``ValueError`` naming the path."""
    path = Path(path)
    if path.suffix != ".zip" and path.with_suffix(".zip").is_file():
        path = path.with_suffix(".zip")
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise ValueError(f"SB3 model file not found: {path}")
    config = _read_config(path)
    algo = (algo or config.get("algo") or "ppo").lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r} for {path}; known: {', '.join(ALGOS)}")
    try:
        import torch
        from stable_baselines3 import PPO, SAC
    except ImportError as exc:  # pragma: no cover - the rl extra is missing
        raise ValueError("stable-baselines3 is not installed: pip install 'cbf-gym[rl]'") from exc
    # A policy this small runs fastest on one thread; more threads only contend with the simulation's numpy
    # and the other evaluation workers (median act() 13-30 ms with torch's default, 0.3 ms with one; docs/rl.md).
    torch.set_num_threads(1)
    cls = {"ppo": PPO, "sac": SAC}[algo]
    key = (str(path.resolve()), path.stat().st_mtime_ns, algo)
    if key not in _LOADED:
        try:
            _LOADED[key] = cls.load(str(path), device="cpu")
        except Exception as exc:
            raise ValueError(f"cannot load {path} as an SB3 {algo.upper()} model: {exc}") from exc
    return _LOADED[key], config, path


def load_obs_norm(path: Path, config: dict[str, Any]):
    """``normalise(obs)`` from the ``obs_norm.npz`` beside the model (identity when it was trained without)."""
    name = config.get("obs_norm")
    if not name:
        return lambda obs: obs
    file = path.parent / name
    if not file.is_file():
        raise ValueError(f"{path}: its config names observation statistics {file}, which is missing")
    with np.load(file) as data:
        mean, var = data["mean"].astype(np.float32), data["var"].astype(np.float32)
        clip, eps = float(data["clip"]), float(data["epsilon"])
    scale = 1.0 / np.sqrt(var + eps)
    return lambda obs: np.clip((obs - mean) * scale, -clip, clip).astype(np.float32)


class SB3Agent(Agent):
    """Deterministic SB3 policy; shielded at evaluation when it was trained shielded.

    The policy's action goes through the one shield step
    (:meth:`cbf_gym.shield.Shield.step`), as in training: lost tracks, the
    NaN guard and the unknown-human stop included. The limits are the world's.
    """

    def __init__(self, path: str | Path, robot_index: int = 0, algo: str | None = None,
                 shield: str | None = "auto", deterministic: bool = True, robot: RobotConfig | None = None) -> None:
        super().__init__(robot_index)
        self.model, self.config, self.path = load_model(path, algo)
        self.name = f"sb3:{self.path}"
        self.robot = robot  # None: the world's
        self.deterministic = deterministic
        self._obs_shape = self.model.observation_space.shape
        n_actions = (robot or RobotConfig()).action_limits.shape
        if self.model.action_space.shape != n_actions:
            raise ValueError(f"{self.path}: the model's actions have shape {self.model.action_space.shape}, "
                             f"the robot's {n_actions}")
        self.normalise = load_obs_norm(self.path, self.config)
        self.hide_humans = None
        if not self.config.get("observe_humans", True):
            from envs.mobile_cbf_v0 import hide_humans

            self.hide_humans = hide_humans
        mode = self.config.get("shield", "none") if shield == "auto" else (shield or "none")
        self.shield = Shield(shield_config(mode), robot) if mode and mode != "none" else None
        self.residual = None
        if self.config.get("residual"):
            from cbf_gym.residual import ResidualController

            self.residual = ResidualController(self.config["residual"], robot,
                                               fade=self.config.get("residual_fade", 0.0),
                                               features=self.config.get("threat_features", False),
                                               shield=self.shield)
        self.report: dict[str, Any] | None = None

    def reset(self, seed: int | None = None) -> None:
        if self.shield is not None:
            self.shield.reset()
        if self.residual is not None:
            self.residual.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        world = info.get("world")
        i = info.get("robot_index", self.robot_index)
        if self.hide_humans is not None:  # trained blind to the humans: evaluated so
            obs = self.hide_humans(obs, len(world.robots))
        if self.residual is not None:
            nominal = self.residual.nominal(world, i)
            obs = self.residual.observation(obs, nominal)
        if obs.shape != self._obs_shape:
            raise ValueError(f"{self.path}: the model expects observations of shape {self._obs_shape}, "
                             f"got {obs.shape} (a model trained on another env layout)")
        action, _ = self.model.predict(self.normalise(obs), deterministic=self.deterministic)
        if self.residual is not None:
            nu = self.residual.action(nominal, np.asarray(action, dtype=float), self.residual.goal_distance)
        else:
            robot = world_parameter("robot", self.robot, getattr(world, "robot_config", None)) or RobotConfig()
            nu = np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * robot.action_limits
        if self.shield is None:
            return nu
        step = self.shield.step(world, i, nu, who=self.name)
        self.last, self.report = step.result, step.report
        return step.action
