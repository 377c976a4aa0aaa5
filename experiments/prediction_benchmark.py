r"""The shield's human predictor on recorded pedestrians, under the trajectory-forecasting protocol (SPEC.md section 6).

    python -m experiments.prediction_benchmark --tracks FILE [FILE ...] --out DIR

**Protocol** (ETH/UCY, Social GAN's windows): every window of 20 consecutive
samples (0.4 s apart) in which a pedestrian is present throughout, one
window starting at every sample of every pedestrian (stride 1); the first
8 (3.2 s) are observed, the last 12 (4.8 s) predicted. ADE: the mean
distance between predicted and true positions over the 12 predicted
samples and all windows; FDE: the mean distance at the 12th (m). No window
sees another's samples, and nothing reads a window's future but the score.

**Models** (:data:`MODELS`):

- ``cv``: constant velocity from the last two observations,
  :math:`\hat p_{7+j} = p_7 + j\,(p_7 - p_6)` (Schoeller et al., RA-L 2020);
- ``shield``: the default shield's :class:`~cbf_gym.lookahead.prediction.HumanPredictor`
  with its default configuration (filtered velocity, turn rate, route memory),
  built by :func:`make_predictor` as the shield builds its own;
- ``shield_no_memory``: the same without the route memory;
- ``shield_no_turn``: the same with ``max_turn_rate`` 0 (straight lines).

**How the predictor is fed.** At the shield's own rate, the env's
``dt`` = 0.1 s: the 8 observed samples of a window are joined by the
tracks' PCHIP interpolant (:class:`cbf_gym.scenarios.tracks.PedestrianTrack`)
built from **those 8 samples only** (never the window's future), and the
predictor is updated at :math:`0, dt, \dots, 2.8` s (29 updates, a fresh
predictor per window: each window is one of the predictor's H humans, and the
predictor treats its humans independently). Each update gets what the env's
snapshot gives the shield: the position and its finite difference over the
last period (:math:`(p(t) - p(t - dt))/dt`; at the first update, the
interpolant's velocity), age 0. The prediction after the last update is
read at 0.4, 0.8, ..., 4.8 s: from its ``future`` (the route memory's axes,
the look-ahead's 20 steps) up to 2 s, from the model's extrapolation
(:meth:`~cbf_gym.lookahead.prediction.HumanPrediction.at`) beyond.

**The body.** A recorded track is a point; the predictor takes keypoints and
makes its cylinder's radius their horizontal spread about the pelvis plus
``limb_swing`` 0.1 m, growing at ``envelope_growth`` 0.1 m/s. By default
(``--body-spread 0``) the track is the pelvis alone: radius 0.1 m now,
0.3 m at 2 s. That disc is the margin the cylinder keeps for the axis
beyond the body's own spread, so "the true position lies inside the
predicted disc" reads "the whole walker stays inside the shield's cylinder"
(for a body whose spread stays what it is now). ``--body-spread S`` adds two
keypoints S across the direction of motion (a walker's spread: 0.37 m is the
median reach of the env's walking humans' keypoints from their pelvis, measured
on the paper scenario and random seeds 1-2, 30 s each): the radius grows by
S and the coverage then only asks that the walker's axis stays inside the
cylinder.

**Coverage** at the shield's look-ahead (2 s): the share of (window,
predicted sample at most 2 s ahead) whose true position lies inside the
predicted disc (centre and radius from the prediction); ``radius_2s``: the
mean predicted radius 2 s ahead.

Writes ``DIR/prediction.json`` (``{file name: {model: {"ade", "fde",
"windows", "coverage_2s", "radius_2s"}}}``, null for ``cv``'s coverage and
radius) and ``DIR/prediction.md`` (the table); ``docs/crowds.md`` discusses
the results on the UCY recordings.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from cbf_gym.scenarios.tracks import FRAME_DURATION, FRAME_STEP, PedestrianTrack, Recording, read_tracks

MODELS = ("cv", "shield", "shield_no_memory", "shield_no_turn")
OBSERVED = 8  # samples observed (3.2 s at 0.4 s)
PREDICTED = 12  # samples predicted (4.8 s)
PELVIS_HEIGHT = 0.9  # m, height given to a track's pelvis keypoint (the predictor reads only its top)
#: The constant-velocity model's published ADE (m): Schoeller et al., RA-L 2020.
PUBLISHED_CV_ADE = {"crowds_zara01.txt": 0.43, "crowds_zara02.txt": 0.32}


# -- windows ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Windows:
    """The protocol's windows of one recording, W of them.

    Attributes:
        ids: Each window's pedestrian id, shape (W,).
        starts: Each window's first sample time (s), shape (W,).
        positions: The window's samples (m), shape (W, observed + predicted, 2).
        step: Time between two samples (s).
        observed: Samples observed, the first ``observed`` of each window.
    """

    ids: np.ndarray
    starts: np.ndarray
    positions: np.ndarray
    step: float
    observed: int = OBSERVED

    @property
    def size(self) -> int:
        return int(self.ids.size)

    @property
    def past(self) -> np.ndarray:
        """The observed samples (W, observed, 2)."""
        return self.positions[:, :self.observed]

    @property
    def future(self) -> np.ndarray:
        """The samples to predict (W, predicted, 2)."""
        return self.positions[:, self.observed:]

    @property
    def ahead(self) -> np.ndarray:
        """Look-ahead times of the predicted samples after the last observed one (s), shape (predicted,)."""
        return self.step * np.arange(1, self.positions.shape[1] - self.observed + 1)


def windows(recording: Recording, observed: int = OBSERVED, predicted: int = PREDICTED) -> Windows:
    """Every window of ``observed + predicted`` consecutive samples of one pedestrian, one starting at each sample.

    A pedestrian with N samples gives ``max(0, N - observed - predicted + 1)`` windows (the reader has checked
    that its samples are consecutive). Ordered by pedestrian id, then start.
    """
    length = observed + predicted
    ids, starts, positions = [], [], []
    for track in recording.pedestrians:
        count = track.size - length + 1
        if count <= 0:
            continue
        ids.append(np.full(count, track.id))
        starts.append(track.times[:count])
        positions.append(np.lib.stride_tricks.sliding_window_view(track.positions, (length, 2))[:, 0])
    if not ids:
        return Windows(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, length, 2)), recording.step, observed)
    return Windows(np.concatenate(ids), np.concatenate(starts), np.concatenate(positions), recording.step, observed)


# -- models -------------------------------------------------------------------------------------------------
def constant_velocity(past: np.ndarray, steps: int) -> np.ndarray:
    r"""Positions (W, steps, 2) ahead of ``past`` (W, n, 2): :math:`p_{n-1} + j\,(p_{n-1} - p_{n-2})`, j = 1..steps."""
    last, delta = past[:, -1], past[:, -1] - past[:, -2]
    return last[:, None] + np.arange(1, steps + 1)[None, :, None] * delta[:, None]


#: Each shield model's settings of the predictor's config, over the product's defaults.
VARIANTS = {"shield": {}, "shield_no_memory": {"route_memory": False}, "shield_no_turn": {"max_turn_rate": 0.0}}


def _shield_config(model: str, overrides: dict | None = None):
    """The shield's config for ``model``: the product's default, ``overrides``, then the variant's setting."""
    from cbf_gym.shield import shield_config

    if model not in VARIANTS:
        raise ValueError(f"unknown shield model {model!r}; known: {', '.join(VARIANTS)}")
    config = shield_config("default")
    return replace(config, lookahead=replace(config.lookahead, **{**(overrides or {}), **VARIANTS[model]}))


def make_predictor(model: str, dt: float, overrides: dict | None = None):
    """The :class:`~cbf_gym.lookahead.prediction.HumanPredictor` of ``model`` at control period ``dt`` (s).

    Built from the shield's config as :class:`cbf_gym.shield.Shield` builds the default shield's own: the one
    place to change when that construction changes. ``overrides``: fields of the predictor's config
    (:class:`~cbf_gym.config.LookaheadConfig`, ``--set``), for findings; the benchmark's models are the defaults.
    """
    from cbf_gym.lookahead import HumanPredictor

    config = _shield_config(model, overrides)
    return HumanPredictor(dt, config.lookahead, config.lost_track_speed)


def shield_lookahead(dt: float) -> float:
    """The default shield's look-ahead (s): its steps at ``dt``."""
    return _shield_config("shield").lookahead.steps * dt


def _body(position: np.ndarray, velocity: np.ndarray, spread: float) -> np.ndarray:
    """Keypoints (H, K, 3) of point tracks (H, 2): the pelvis, and with ``spread`` > 0 two points across the motion."""
    pelvis = np.concatenate([position, np.full((len(position), 1), PELVIS_HEIGHT)], axis=1)[:, None]
    if spread <= 0:
        return pelvis
    speed = np.linalg.norm(velocity, axis=1, keepdims=True)
    heading = np.where(speed > 1e-9, velocity / np.maximum(speed, 1e-9), np.array([1.0, 0.0]))
    across = spread * np.stack([-heading[:, 1], heading[:, 0], np.zeros(len(position))], axis=1)[:, None]
    return np.concatenate([pelvis, pelvis + across, pelvis - across], axis=1)


def shield_forecast(model: str, past: np.ndarray, step: float, ahead: np.ndarray, dt: float,
                    body_spread: float = 0.0, overrides: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The predictor's axes (W, T, 2) and radii (W, T) at ``ahead`` (T,) s after the last of ``past`` (W, n, 2).

    ``past``: samples ``step`` s apart, fed at ``dt`` along their PCHIP interpolant (module docstring).
    """
    w, n = past.shape[:2]
    if abs(step / dt - round(step / dt)) > 1e-9:
        raise ValueError(f"dt={dt} s must divide the samples' step {step} s (the last update at the last sample)")
    if w == 0:
        return np.zeros((0, ahead.size, 2)), np.zeros((0, ahead.size))
    times = np.arange(n) * step
    feed = dt * np.arange(int(round(times[-1] / dt)) + 1)
    tracks = [PedestrianTrack(k, times, past[k]) for k in range(w)]
    position = np.stack([t.position(feed) for t in tracks], axis=1)  # (U, W, 2)
    velocity = np.empty_like(position)
    velocity[0] = np.stack([t.velocity(0.0) for t in tracks])
    velocity[1:] = np.diff(position, axis=0) / dt  # the snapshot's finite difference over one period
    predictor = make_predictor(model, dt, overrides)
    for time, p, v in zip(feed, position, velocity):
        keypoints = _body(p, v, body_spread)
        v3 = np.concatenate([v, np.zeros((w, 1))], axis=1)[:, None].repeat(keypoints.shape[1], axis=1)
        prediction = predictor.update(float(time), keypoints, v3, np.zeros(keypoints.shape[:2]))
    axes, radii = prediction.at(ahead)  # (T, W, 2), (T, W)
    if prediction.future is not None:
        future_axes, future_radii = prediction.future
        index = np.round(ahead / dt).astype(int) - 1  # ahead is on the dt grid: dt divides the step
        inside = index < future_axes.shape[0]
        axes[inside], radii[inside] = future_axes[index[inside]], future_radii[index[inside]]
    return axes.transpose(1, 0, 2), radii.T


# -- scores -------------------------------------------------------------------------------------------------
def score(predicted: np.ndarray, truth: np.ndarray, ahead: np.ndarray, radii: np.ndarray | None = None,
          lookahead: float = 2.0) -> dict:
    """ADE, FDE (m), the window count, and with ``radii`` the coverage and mean radius at ``lookahead`` (s).

    ``predicted``, ``truth``: (W, T, 2); ``radii``: (W, T); ``ahead``: (T,) s. Coverage: the share of
    (window, time ahead <= ``lookahead``) with the true position within the radius of the predicted one.
    Without windows every figure but the count is None.
    """
    error = np.linalg.norm(predicted - truth, axis=-1)
    out = {"ade": None, "fde": None, "windows": int(error.shape[0]), "coverage_2s": None, "radius_2s": None}
    if not error.size:
        return out
    out["ade"], out["fde"] = float(error.mean()), float(error[:, -1].mean())
    if radii is not None:
        near = ahead <= lookahead + 1e-9
        out["coverage_2s"] = float((error[:, near] <= radii[:, near]).mean())
        out["radius_2s"] = float(radii[:, int(np.flatnonzero(near)[-1])].mean())
    return out


def benchmark(recording: Recording, models: Sequence[str] = MODELS, dt: float = 0.1, body_spread: float = 0.0,
              overrides: dict | None = None) -> dict[str, dict]:
    """``{model: score}`` of one recording (:func:`score`); ``overrides`` go to every shield model's config."""
    win = windows(recording)
    out = {}
    for model in models:
        if model == "cv":
            out[model] = score(constant_velocity(win.past, win.ahead.size), win.future, win.ahead)
        else:
            axes, radii = shield_forecast(model, win.past, win.step, win.ahead, dt, body_spread, overrides)
            out[model] = score(axes, win.future, win.ahead, radii, shield_lookahead(dt))
    return out


def markdown(results: dict[str, dict[str, dict]], dt: float, body_spread: float, overrides: dict | None = None
             ) -> str:
    """The table of ``results`` ({file: {model: score}}), the published cv ADE beside ours."""
    def number(value: float | None, digits: int = 3) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    lines = [f"Prediction benchmark: windows of {OBSERVED} + {PREDICTED} samples at 0.4 s, stride 1; the "
             f"shield's predictor fed at dt = {dt} s, body spread {body_spread} m"
             + "".join(f", `{k}={v}`" for k, v in (overrides or {}).items())
             + " (`python -m experiments.prediction_benchmark`).", "",
             "| file | model | windows | ADE (m) | FDE (m) | coverage at 2 s | radius at 2 s (m) | published ADE |",
             "|---|---|---|---|---|---|---|---|"]
    for name, rows in results.items():
        for model, row in rows.items():
            published = PUBLISHED_CV_ADE.get(name) if model == "cv" else None
            lines.append(f"| {name} | `{model}` | {row['windows']} | {number(row['ade'])} | {number(row['fde'])} | "
                         f"{number(row['coverage_2s'])} | {number(row['radius_2s'])} | {number(published, 2)} |")
    lines += ["", "Published: the constant-velocity model, Schoeller et al., RA-L 2020 (ADE only)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, dict[str, dict]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tracks", nargs="+", type=Path, required=True, help="four-column track files")
    parser.add_argument("--out", type=Path, required=True, help="directory for prediction.json and prediction.md")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    parser.add_argument("--dt", type=float, default=0.1, help="rate the predictor is fed at (s): the env's dt")
    parser.add_argument("--body-spread", type=float, default=0.0,
                        help="keypoints' spread about the pelvis given to a point track (m); 0: the pelvis alone")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="overrides",
                        help="a field of the shield models' predictor config (a finding, not a benchmark model)")
    parser.add_argument("--frame-step", type=int, default=FRAME_STEP, help="frames between two samples")
    parser.add_argument("--frame-duration", type=float, default=FRAME_DURATION, help="duration of one step (s)")
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.overrides:
        name, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set {item!r}: expected FIELD=VALUE")
        try:
            overrides[name.strip()] = json.loads(value)
        except json.JSONDecodeError:
            parser.error(f"--set {item!r}: VALUE must be a number, true or false")
    results = {}
    for path in args.tracks:
        recording = read_tracks(path, args.frame_step, args.frame_duration)
        results[recording.name] = benchmark(recording, args.models, args.dt, args.body_spread, overrides)
        for model, row in results[recording.name].items():
            print(f"{recording.name} {model}: {row}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "prediction.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "prediction.md").write_text(markdown(results, args.dt, args.body_spread, overrides))
    return results


if __name__ == "__main__":
    main()
