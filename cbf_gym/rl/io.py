"""Models, observation statistics, monitor files and the learning curve of a training run.

A run folder holds ``model.zip`` (SB3), ``obs_norm.npz`` (``mean``, ``var``, ``clip``, ``epsilon`` of the
observation normalisation, when trained with it), ``config.json`` (:mod:`cbf_gym.rl.config`),
``monitor/*.monitor.csv``, ``progress.csv`` and ``learning_curve.png``.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cbf_gym.rl.config import read_run_config
from cbf_gym.rl.wrappers import INFO_KEYWORDS

__all__ = ["ALGOS", "OBS_NORM_FILE", "load_model", "save_obs_norm", "load_obs_norm", "load_obs_statistics",
           "set_obs_statistics", "init_from", "FixedRunningMeanStd", "fit_observation_statistics", "read_monitor", "episode_end_steps", "plot_learning_curve"]

ALGOS = ("ppo", "sac")
OBS_NORM_FILE = "obs_norm.npz"

#: Loaded models by (path, modification time, algorithm): evaluate.py builds one agent per robot and episode.
_LOADED: dict[tuple[str, int, str], Any] = {}


def load_model(path: str | Path, algo: str | None = None):
    """``(model, config, path)`` of an SB3 model file (or a run folder); a missing or incompatible file is a
    ``ValueError`` naming the path. The algorithm is ``algo``, else the run config's, else PPO."""
    path = Path(path)
    if path.suffix != ".zip" and path.with_suffix(".zip").is_file():
        path = path.with_suffix(".zip")
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise ValueError(f"SB3 model file not found: {path}")
    config = read_run_config(path)
    algo = (algo or config.get("algo") or "ppo").lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r} for {path}; known: {', '.join(ALGOS)}")
    try:
        import torch
        from stable_baselines3 import PPO, SAC
    except ImportError as exc:  # pragma: no cover - the rl extra is missing
        raise ValueError("stable-baselines3 is not installed: pip install 'cbf-gym[rl]'") from exc
    # A policy this small runs fastest on one thread; more only contend with the simulation and the other
    # evaluation workers (docs/benchmarks.md).
    torch.set_num_threads(1)
    cls = {"ppo": PPO, "sac": SAC}[algo]
    key = (str(path.resolve()), path.stat().st_mtime_ns, algo)
    if key not in _LOADED:
        try:
            _LOADED[key] = cls.load(str(path), device="cpu")
        except Exception as exc:
            raise ValueError(f"cannot load {path} as an SB3 {algo.upper()} model: {exc}") from exc
    return _LOADED[key], config, path


def save_obs_norm(folder: Path, env) -> str:
    """The observation statistics of a ``VecNormalize`` ``env`` to ``folder/obs_norm.npz``; returns the name."""
    rms = env.obs_rms
    np.savez(Path(folder) / OBS_NORM_FILE, mean=rms.mean, var=rms.var, clip=env.clip_obs, epsilon=env.epsilon)
    return OBS_NORM_FILE


def load_obs_norm(path: Path, config: dict[str, Any]) -> Callable[[np.ndarray], np.ndarray]:
    """``normalise(obs)`` from the statistics the run config names beside the model (identity without)."""
    name = config.get("obs_norm")
    if not name:
        return lambda obs: obs
    file = Path(path).parent / name
    if not file.is_file():
        raise ValueError(f"{path}: its config names observation statistics {file}, which is missing")
    with np.load(file) as data:
        mean, var = data["mean"].astype(np.float32), data["var"].astype(np.float32)
        clip, eps = float(data["clip"]), float(data["epsilon"])
    scale = 1.0 / np.sqrt(var + eps)
    return lambda obs: np.clip((obs - mean) * scale, -clip, clip).astype(np.float32)


def load_obs_statistics(env, file: Path, what: str = "") -> None:
    """A ``VecNormalize`` ``env`` takes the observation statistics of ``file``, which training then keeps
    refining (count 1e6: a fitted estimate, not the 1e-4 prior)."""
    with np.load(file) as data:
        if data["mean"].shape != env.obs_rms.mean.shape:
            raise ValueError(f"{what}{file} has {data['mean'].shape[0]} observation values, "
                             f"this env {env.obs_rms.mean.shape[0]}")
        set_obs_statistics(env, data["mean"], data["var"])


def set_obs_statistics(env, mean: np.ndarray, var: np.ndarray) -> None:
    """A ``VecNormalize`` ``env`` takes fitted observation statistics, which training then keeps refining
    (count 1e6: a fitted estimate, not the 1e-4 prior)."""
    env.obs_rms.mean, env.obs_rms.var = np.asarray(mean, dtype=float), np.asarray(var, dtype=float)
    env.obs_rms.count = 1e6


def init_from(model, env, path: Path) -> None:
    """``model`` takes the weights (and optimiser state) of the model file ``path`` and, when ``env`` is a
    normalising VecEnv, ``env`` the observation statistics beside it (``--init-model``)."""
    try:
        model.set_parameters(str(path), exact_match=True, device="cpu")
    except Exception as exc:
        raise ValueError(f"--init-model {path}: cannot start a {type(model).__name__} of this net and these "
                         f"spaces from it: {exc}") from exc
    if env is not None and (path.parent / OBS_NORM_FILE).is_file():
        load_obs_statistics(env, path.parent / OBS_NORM_FILE, what=f"--init-model {path}: ")


try:
    from stable_baselines3.common.running_mean_std import RunningMeanStd
except ImportError:  # pragma: no cover - the rl extra is missing: loading a model says so
    RunningMeanStd = object


class FixedRunningMeanStd(RunningMeanStd):
    """Observation statistics that training does not update (VecNormalize calls ``update`` on them)."""

    def __init__(self, fitted) -> None:
        super().__init__(shape=fitted.mean.shape)
        self.mean, self.var, self.count = fitted.mean.copy(), fitted.var.copy(), fitted.count

    def update(self, arr: np.ndarray) -> None:
        pass


def fit_observation_statistics(env, steps: int, seed: int) -> FixedRunningMeanStd:
    """Mean and variance of ``env``'s observations over ``steps`` robot steps of uniformly random actions
    (``env``: a VecEnv of its own, closed here, so nothing reaches the training monitor), fixed from then on.

    Fitted to a human curriculum's early stages instead, a human slot that is always padding there would
    get variance 0, and the first human seen in it would be clipped to +-``clip_obs``.
    """
    rms, rng = RunningMeanStd(shape=env.observation_space.shape), np.random.default_rng(seed)
    env.seed(seed)
    obs, seen = env.reset(), 0
    low, high = env.action_space.low, env.action_space.high
    while seen < steps:
        rms.update(obs)
        seen += len(obs)
        obs, _, _, _ = env.step(rng.uniform(low, high, size=(env.num_envs, *low.shape)).astype(np.float32))
    env.close()
    return FixedRunningMeanStd(rms)


def read_monitor(folder: Path) -> dict[str, np.ndarray]:
    """Episodes of every ``*.monitor.csv`` in ``folder``, in wall-clock order (columns r, l, t, ...)."""
    rows: list[dict[str, str]] = []
    for path in sorted(Path(folder).glob("*.monitor.csv")):
        with path.open() as f:
            f.readline()  # the JSON header
            rows.extend(csv.DictReader(f))
    rows.sort(key=lambda row: float(row["t"]))
    columns = ("r", "l", "t", *INFO_KEYWORDS)
    parse = {"is_success": lambda v: float(v == "True"), "l": int}
    return {c: np.array([parse.get(c, float)(row[c]) for row in rows]) for c in columns}


def episode_end_steps(out: Path, ep: dict[str, np.ndarray]) -> np.ndarray:
    """Training steps at each episode's end: its wall-clock time mapped through SB3's ``progress.csv``.

    (The sum of episode lengths would miss the black-death steps of parameter sharing.) Falls back to the
    cumulative episode lengths when ``progress.csv`` has fewer than two rows.
    """
    times, steps = [0.0], [0.0]
    if (Path(out) / "progress.csv").is_file():
        with (Path(out) / "progress.csv").open() as f:
            for row in csv.DictReader(f):
                if row.get("time/time_elapsed") and row.get("time/total_timesteps"):
                    times.append(float(row["time/time_elapsed"]))
                    steps.append(float(row["time/total_timesteps"]))
    if len(times) < 3:
        return np.cumsum(ep["l"]).astype(float)
    order = np.argsort(times)
    return np.interp(ep["t"], np.asarray(times)[order], np.asarray(steps)[order])


def plot_learning_curve(out: Path, title: str = "") -> Path:
    """Return, success rate, cost rate and final goal distance against steps: training (smoothed), evaluations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    ep = read_monitor(out / "monitor")
    steps = episode_end_steps(out, ep)
    window = max(1, len(steps) // 25)
    smooth = lambda x: np.convolve(x, np.ones(window) / window, mode="valid")  # noqa: E731
    train = {"episode return": ep["r"], "success rate": ep["is_success"],
             "cost rate (steps below D_min / steps)": ep["episode_cost"] / np.maximum(ep["l"], 1),
             "final goal distance (m)": ep["final_goal_distance"]}
    evals: dict[str, np.ndarray] = {}
    if (out / "evaluations.npz").is_file():
        data = np.load(out / "evaluations.npz")
        evals = {"t": data["timesteps"], "episode return": data["results"].mean(axis=1)}
        if data["successes"].size:
            evals["success rate"] = data["successes"].mean(axis=1)
        if (out / "evaluations_safety.npz").is_file():
            safety = np.load(out / "evaluations_safety.npz")
            evals["cost rate (steps below D_min / steps)"] = safety["cost_rate"]
            evals["final goal distance (m)"] = safety["final_goal_distance"]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for ax, (name, values) in zip(axes, train.items()):
        if len(values) >= window:
            ax.plot(steps[window - 1:], smooth(values), label=f"training (mean of {window} episodes)")
        if name in evals and len(evals[name]) == len(evals["t"]):
            ax.plot(evals["t"], evals[name], "o-", markersize=3, label="evaluation (held-out seeds)")
        ax.set_title(name)
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = out / "learning_curve.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
