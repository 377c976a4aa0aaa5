"""A policy trained by ``train_rllib.py`` (an RLlib checkpoint) behind the agent interface.

``train_rllib.py --out RUN`` writes ``RUN/checkpoint/`` and ``RUN/config.json``;
the config says which shield mode the robots were trained through and how
agents map to RL modules (``shared``: one module ``shared``; ``separate``:
module ``robot_<i>`` for robot ``i``). The agent runs the module's
deterministic action (the Gaussian's mean), maps it from RLlib's normalised
[-1, 1] to the joint limits (RLlib's ``normalize_actions``, as in training)
and, when the policy was trained shielded, passes it through the same shield
step (:meth:`cbf_gym.shield.Shield.step`), as :class:`agents.sb3_agent.SB3Agent`
does: a policy is judged as it was trained.

    python evaluate.py --agents rllib:runs/rllib_shared --seeds test:20
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Agent
from cbf_gym.config import RobotConfig
from cbf_gym.rl.config import PolicySpec
from cbf_gym.rl.pipeline import PolicyPipeline

__all__ = ["RLlibAgent", "load_module"]

#: Loaded RL modules by (module folder, modification time): evaluate.py builds one agent per robot and episode.
_LOADED: dict[tuple[str, int], Any] = {}


def _paths(path: str | Path) -> tuple[Path, dict[str, Any]]:
    """The checkpoint folder and the run's config (``{}`` when the checkpoint has none beside it)."""
    path = Path(path)
    checkpoint = path / "checkpoint" if (path / "checkpoint").is_dir() else path
    if not (checkpoint / "learner_group").is_dir():
        raise ValueError(f"no RLlib checkpoint at {path} (expected {checkpoint}/learner_group/; "
                         f"train one with train_rllib.py --out {path})")
    for candidate in (checkpoint.parent / "config.json", checkpoint / "config.json"):
        if candidate.is_file():
            return checkpoint, json.loads(candidate.read_text())
    return checkpoint, {}


def load_module(checkpoint: Path, module_id: str):
    """The RL module ``module_id`` of an RLlib algorithm checkpoint (torch, on the CPU, one thread)."""
    folder = checkpoint / "learner_group" / "learner" / "rl_module" / module_id
    if not folder.is_dir():
        known = sorted(p.name for p in folder.parent.iterdir() if p.is_dir()) if folder.parent.is_dir() else []
        raise ValueError(f"{checkpoint}: no RL module {module_id!r} (modules: {', '.join(known) or 'none'})")
    try:
        import torch
        from ray.rllib.core.rl_module.rl_module import RLModule
    except ImportError as exc:  # pragma: no cover - the ray extra is missing
        raise ValueError("RLlib is not installed: pip install 'cbf-gym[ray]'") from exc
    torch.set_num_threads(1)  # a small MLP: one thread is fastest beside the simulation (docs/rl.md)
    key = (str(folder.resolve()), folder.stat().st_mtime_ns)
    if key not in _LOADED:
        _LOADED[key] = RLModule.from_checkpoint(str(folder))
    return _LOADED[key]


class RLlibAgent(Agent):
    """Deterministic RLlib policy for robot ``robot_index``; no shield of its own (see the module docstring)."""

    def __init__(self, path: str | Path, robot_index: int = 0, robot: RobotConfig | None = None) -> None:
        super().__init__(robot_index)
        self.checkpoint, self.config = _paths(path)
        self.name = f"rllib:{path}"
        shared = self.config.get("policies", "shared") == "shared"
        self.module_id = "shared" if shared else f"robot_{robot_index}"
        self.module = load_module(self.checkpoint, self.module_id)
        try:
            spec = PolicySpec(shield=self.config.get("shield", "none"))
        except ValueError as exc:
            raise ValueError(f"{path}: its config.json: {exc}") from None
        self.pipeline = PolicyPipeline(spec, robot)

    @property
    def trained_shield(self) -> str:
        """The shield it was trained through (a name of :data:`cbf_gym.shield.SHIELD_NAMES`; ``none``: unshielded)."""
        return self.pipeline.spec.shield

    def reset(self, seed: int | None = None) -> None:
        self.pipeline.reset()

    def policy_action(self, observation: np.ndarray) -> np.ndarray:
        """The module's deterministic action for one observation, in RLlib's normalised [-1, 1]."""
        import torch

        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32)[None])
        with torch.no_grad():
            out = self.module.forward_inference({"obs": obs})
            dist = self.module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
            action = dist.to_deterministic().sample()
        return action[0].numpy().astype(float)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        obs = self.pipeline.observe(observation, info.get("world"), info.get("robot_index", self.robot_index))
        return self.pipeline.action(self.policy_action(obs))
