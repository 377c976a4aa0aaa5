"""SB3 callbacks of ``train.py``: the shield audit (and its TensorBoard scalars), the safety evaluation,
checkpoints, the human curriculum, a plain progress bar and the CSV beside TensorBoard."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnv

from cbf_gym.scenarios import MAX_RANDOM_HUMANS

__all__ = ["FiniteActions", "ShieldAudit", "SafetyEvalCallback", "Checkpoint", "HumanCurriculum", "TqdmProgress", "ProgressCSV"]


class FiniteActions(BaseCallback):
    """Stops training with a clear error when the policy's actions are not finite (its parameters diverged).

    ``train.py`` turns torch's own check of every distribution off while it trains (``unchecked_distributions``,
    a sixth of SB3's rollout loop); this check of the sampled actions costs one ``isfinite`` per vector step. The shield would have made the
    NaN action a safe stop, so the step taken with it was safe; the ones after would train on nothing.
    """

    def _on_step(self) -> bool:
        actions = self.locals["actions"]
        if not np.isfinite(actions).all():
            raise FloatingPointError(f"the policy's actions are not finite at step {self.num_timesteps}: its "
                                     "parameters diverged (try a lower --learning-rate or --max-grad-norm)")
        return True


class ShieldAudit(BaseCallback):
    """Counts the shield's QP statuses during training and checks every applied action is the shield's.

    ``applied_action`` (what the world applied, :func:`cbf_gym.rl.wrappers.light_info`) must equal
    ``info["safe_action"]`` at every step; ``unsafe_applied`` counts the steps where it did not.
    At every rollout's end the logger (CSV, TensorBoard) gets the rates since the last one:
    ``shield/intervention_rate``, ``shield/relaxed_rate`` (QP status ``relaxed`` or ``failed``) and
    ``shield/cost_rate`` (steps closer than D_min to a human), per robot step.
    """

    def __init__(self) -> None:
        super().__init__()
        self.status: dict[str, int] = {}
        self.steps = self.intervened = self.unsafe_applied = 0
        self.correction = 0.0
        self._window = np.zeros(4)  # steps, intervened, relaxed, cost since the last record

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            report = info.get("shield")
            if report is None:  # a black-death slot
                continue
            self.steps += 1
            self.status[report["status"]] = self.status.get(report["status"], 0) + 1
            self.intervened += bool(report["intervened"])
            self.correction += report["correction"]
            applied, safe = info["applied_action"], info["safe_action"]
            # np.allclose(applied, safe, atol=1e-6), at a tenth of its cost per step
            self.unsafe_applied += not bool((np.abs(applied - safe) <= 1e-6 + 1e-5 * np.abs(safe)).all())
            self._window += (1, bool(report["intervened"]), report["status"] != "ok", float(info.get("cost", 0)))
        return True

    def _on_rollout_end(self) -> None:
        steps = max(self._window[0], 1)
        for name, value in zip(("intervention_rate", "relaxed_rate", "cost_rate"), self._window[1:] / steps):
            self.logger.record(f"shield/{name}", float(value))
        self._window[:] = 0

    def summary(self) -> dict[str, Any]:
        return {"steps": self.steps, "status": self.status, "unsafe_applied": self.unsafe_applied,
                "intervention_rate": self.intervened / max(self.steps, 1),
                "mean_correction": self.correction / max(self.steps, 1)}


class SafetyEvalCallback(EvalCallback):
    """SB3's EvalCallback, also recording each evaluation's cost rate and final goal distance (episode means).

    They go to ``evaluations_safety.npz`` (``timesteps``, ``cost_rate``, ``final_goal_distance``) and to the
    logger as ``eval/cost_rate`` and ``eval/final_goal_distance``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.safety: dict[str, list[float]] = {"cost_rate": [], "final_goal_distance": []}
        self._episodes: dict[str, list[float]] = {}

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info = locals_["info"]
        if locals_["done"] and "episode" in info:  # a real episode end (not a black-death one)
            self._episodes["cost_rate"].append(info["episode_cost"] / max(info["episode"]["l"], 1))
            self._episodes["final_goal_distance"].append(info["final_goal_distance"])

    def _on_step(self) -> bool:
        n = len(self.evaluations_timesteps)
        self._episodes = {k: [] for k in self.safety}
        keep_going = super()._on_step()
        if len(self.evaluations_timesteps) > n:
            for key, values in self._episodes.items():
                self.safety[key].append(float(np.mean(values)) if values else float("nan"))
                self.logger.record(f"eval/{key}", self.safety[key][-1])
            np.savez(Path(self.log_path).parent / "evaluations_safety.npz", timesteps=self.evaluations_timesteps,
                     **{k: np.asarray(v) for k, v in self.safety.items()})
        return keep_going

    def final(self) -> dict[str, Any] | None:
        """The last evaluation: timesteps, mean return, success rate and the safety means (``None``: none yet)."""
        if not self.evaluations_results:
            return None
        return {"timesteps": int(self.evaluations_timesteps[-1]),
                "mean_return": float(np.mean(self.evaluations_results[-1])),
                "success_rate": (float(np.mean(self.evaluations_successes[-1]))
                                 if self.evaluations_successes else None),
                **{k: v[-1] for k, v in self.safety.items()}}


class Checkpoint(BaseCallback):
    """Every ``freq`` steps, ``save(model, checkpoint=True)``, so that a run stopped early leaves a model that
    loads and evaluates like a finished one."""

    def __init__(self, freq: int, save: Callable[..., Any]) -> None:
        super().__init__()
        self.freq, self.save, self.next = freq, save, freq

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.next:
            self.next += self.freq
            self.save(self.model, checkpoint=True)
        return True


class HumanCurriculum(BaseCallback):
    """Random training scenarios have no humans until step START; then they keep at most 1, 2, ... 8 of their
    humans, one more every (END - START) / 8 steps; from step END on, all of them. The evaluation env is never
    capped."""

    def __init__(self, start: int, end: int) -> None:
        super().__init__()
        self.start, self.end, self.cap = start, end, -1

    def cap_at(self, t: int) -> int | None:
        if t >= self.end:
            return None
        if t < self.start:
            return 0
        return 1 + MAX_RANDOM_HUMANS * (t - self.start) // (self.end - self.start)

    def apply(self, env: VecEnv, t: int) -> None:
        """Set the cap for step ``t`` (call it before SB3's first reset, at step 0)."""
        cap = self.cap_at(t)
        if cap != self.cap:
            env.env_method("set_human_cap", cap)
            self.cap = cap

    def _on_step(self) -> bool:
        self.apply(self.training_env, self.model.num_timesteps)
        self.logger.record("train/human_cap", MAX_RANDOM_HUMANS if self.cap is None else self.cap)
        return True


class TqdmProgress(BaseCallback):
    """Plain-tqdm progress bar, used when SB3's own (tqdm + rich) cannot be, because rich is missing."""

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.locals["total_timesteps"] - self.model.num_timesteps, unit="step",
                        mininterval=5.0)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class ProgressCSV(BaseCallback):
    """Adds a CSV output (``progress.csv``) to the logger SB3 built from the model's ``tensorboard_log`` and
    ``verbose``, so the scalars go to TensorBoard, stdout and CSV alike."""

    def __init__(self, folder: str | Path) -> None:
        super().__init__()
        self.folder = Path(folder)

    def _on_training_start(self) -> None:
        from stable_baselines3.common.logger import CSVOutputFormat

        self.model.logger.output_formats.append(CSVOutputFormat(str(self.folder / "progress.csv")))

    def _on_step(self) -> bool:
        return True
