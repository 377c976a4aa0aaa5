"""Evaluate agents on scenarios and seeds: a results table and the paper's Figs. 7-9.

    python evaluate.py --scenario paper --agents paper,paper_d,dwa_apf --seeds 0 --out results/paper

Each agent drives every robot of the scenario (one agent instance per
robot), on the same scenario and seeds. Writes to ``--out``:

- ``summary.json``: one row per agent x seed x robot (the metrics of
  :func:`cbf_gym.metrics.episode_metrics`; human and robot-robot contacts
  apart, ``collision_human`` / ``collision_robot``; who caused a human
  contact, ``contact_robot_caused`` / ``contact_robot_speed``, from
  :func:`cbf_gym.metrics.contact_metrics`);
- ``summary.md``: the table aggregated over seeds (with a human contact, robot-caused contact rate and
  the largest robot approach speed at a contact), then the social metrics' (intimate, personal and
  social zone shares, danger share, path length ratio, path irregularity, jerk, steps below D_min by
  ground truth; a replayed scene's encounters and left-out entries; ``docs/crowds.md``);
- ``distances_robot_<i>.png``: each robot object's distance to the nearest
  human over time, one line per agent, D_min dashed (paper Figs. 7-8; first
  seed);
- ``goal_distance.png``: end-effector distance to the goal (paper Fig. 9);
- with ``--video``: ``<agent>.mp4`` (or ``.gif``, ``--video-format gif``) of
  the first seed, with the shield's overlays (:mod:`envs.overlays`: every
  DCBF row from robot point to obstacle point coloured by threat index,
  D_min around the closest pair, status and intervention size, contacts;
  ``--no-overlays`` for the bare scene), from ``--camera`` (``fixed``,
  ``top`` or ``follow:<robot>``) at ``--video-size`` (default 480x360).
  Each frame shows a state and the shield decision taken on it.

Episodes run on ``--executor pool`` (``--workers`` processes here) or ``ray``
(a local Ray of ``--workers`` CPUs, or the cluster at ``--address``), with the
same rows (:mod:`cbf_gym.rollout.executors`, ``docs/scale.md``).

Seeds: ``0``, ``0,3,7``, ``0-49`` (inclusive) or ``test:50`` / ``train:50``
(the first 50 seeds of the ``random`` scenario's test or train range).

Configs: ``--set SECTION.FIELD=VALUE`` (repeatable) and ``--preset NAME``
override the frozen configs (:mod:`cbf_gym.overrides`; sections world, robot,
shield, nominal, dwa, apf), e.g. ``--set world.d_min=0.6 --set shield.gamma=0.5``
or ``--preset paper-fit``. Every row of ``summary.json`` records the preset and
the overrides in force (``preset``, ``overrides``).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from cbf_gym.metrics import aggregate
from cbf_gym.overrides import PRESETS, Overrides, parse_overrides, valid_keys
from cbf_gym.rollout import (VideoOptions, episode_world, make_episode_agents, make_episode_env, parse_seeds,
                             run_episode, run_jobs)
from cbf_gym.scenarios import SCENARIO_NAMES, cached_recording

__all__ = ["make_episode_env", "make_episode_agents", "episode_world", "run_episode", "run_jobs", "parse_seeds",
           "evaluate", "main", "VideoOptions"]

DEFAULT_AGENTS = "paper,paper_d,ours,reactive,proximity,dwa_apf"
OBJECT_NAMES = ("platform", "link 1", "link 2", "link 3")


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def summary_table(rows: list[dict]) -> str:
    """Markdown table aggregated over seeds, per agent and robot."""
    header = ("| agent | robot | episodes | success | collision | with a human | robot-caused | "
              "robot speed at contact (max, m/s) | violation | "
              "mean steps to goal | min dist (model) | min dist (truth) | intervention | QP infeasible | "
              "step ms (median) | step ms (p99) |")
    lines = [header, "|" + "---|" * 16]
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    robots = sorted({r["robot"] for r in rows})
    for agent in agents:
        for robot in robots:
            sel = [r for r in rows if r["agent"] == agent and r["robot"] == robot]
            if not sel:
                continue
            g = aggregate(sel)
            lines.append(
                f"| {agent} | {robot} | {g['episodes']} | {_fmt(g['success_rate'], 2)} | "
                f"{_fmt(g['collision_rate'], 2)} | {_fmt(g['human_collision_rate'], 2)} | "
                f"{_fmt(g['robot_caused_contact_rate'], 2)} | {_fmt(g['contact_robot_speed_max'], 2)} | "
                f"{_fmt(g['violation_rate'], 2)} | "
                f"{_fmt(g['mean_steps_to_goal'], 1)} | {_fmt(g['min_distance'])} | "
                f"{_fmt(g['min_distance_truth'])} | {_fmt(g['intervention_rate'], 2)} | "
                f"{g['qp_infeasible_steps']} | {_fmt(g['step_time_ms_median'], 2)} | "
                f"{_fmt(g['step_time_ms_p99'], 2)} |")
    return "\n".join(lines) + "\n"


def social_table(rows: list[dict]) -> str:
    """Markdown table of the social metrics (:mod:`cbf_gym.metrics.social`), means over the robot-episodes of each
    agent; a replayed scene's encounters and left-out entries per robot-episode."""
    header = ("| agent | robot-episodes | intimate | personal | social | danger | path length ratio | "
              "path irregularity (rad/m) | jerk (m/s^3) | steps below D_min (truth) | humans seen | encounters | "
              "entries left out |")
    lines = [header, "|" + "---|" * 13]
    for agent in dict.fromkeys(r["agent"] for r in rows):
        g = aggregate([r for r in rows if r["agent"] == agent])
        cells = [_fmt(g[f"{k}_mean"], 3) for k in ("intimate_share", "personal_share", "social_share", "danger_share")]
        cells += [_fmt(g["path_length_ratio_mean"], 2), _fmt(g["path_irregularity_mean"], 2), _fmt(g["jerk_mean"], 1),
                  _fmt(g["violation_steps_truth_mean"], 1), _fmt(g["humans_seen_mean"], 1),
                  _fmt(g["encounters_mean"], 1), _fmt(g["suppressed_entries_mean"], 2)]
        lines.append(f"| {agent} | {g['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_traces(traces: dict[str, dict], out: Path, d_min: float, dt: float) -> list[Path]:
    """Figs. 7-9 from the traces of one seed: ``{agent: {robot_name: trace}}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    robots = list(next(iter(traces.values())).keys())
    for i, robot in enumerate(robots):
        fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
        for j, ax in enumerate(axes.flat):
            for agent, per_robot in traces.items():
                d = np.asarray(per_robot[robot]["distances"])
                if d.size:
                    ax.plot(np.arange(1, len(d) + 1), np.minimum(d[:, j], 5.0), label=agent)
            ax.axhline(d_min, color="k", linestyle="--", linewidth=1, label="D_min")
            ax.set_title(f"{robot}: {OBJECT_NAMES[j]}")
            ax.set_ylabel("distance to nearest human (m)")
            ax.grid(alpha=0.3)
        for ax in axes[1]:
            ax.set_xlabel(f"step (dt = {dt} s)")
        axes[0, 0].legend(fontsize=8)
        fig.tight_layout()
        path = out / f"distances_robot_{i}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    fig, axes = plt.subplots(1, len(robots), figsize=(5 * len(robots), 4), squeeze=False)
    for ax, robot in zip(axes[0], robots):
        for agent, per_robot in traces.items():
            g = per_robot[robot]["goal_distance"]
            ax.plot(np.arange(1, len(g) + 1), g, label=agent)
        ax.set_title(f"{robot}: end-effector distance to goal")
        ax.set_xlabel(f"step (dt = {dt} s)")
        ax.set_ylabel("m")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "goal_distance.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)
    return paths


def evaluate(agents: list[str], scenario: str, seeds: list[int], out: Path, workers: int = 1,
             max_steps: int | None = None, video: bool | VideoOptions = False, progress: bool = True,
             overrides: Overrides | None = None, executor: str = "pool", address: str | None = None,
             tracks: list[str] | None = None) -> list[dict]:
    """Run every agent x seed (with the configs of ``overrides``) on ``executor`` (:func:`run_jobs`), write the
    outputs, return the rows (``video``: of the first seed). ``tracks``: the recordings of scenario ``replay``."""
    from agents import make_agent

    if scenario not in SCENARIO_NAMES:
        raise ValueError(f"unknown scenario {scenario!r}; known scenarios: {', '.join(SCENARIO_NAMES)}")
    for name in agents:  # fail at once on an unknown name
        make_agent(name, overrides=overrides)
    out.mkdir(parents=True, exist_ok=True)
    video = VideoOptions() if video is True else (video or None)
    env_kwargs = {"tracks": list(tracks)} if tracks else {}
    jobs = [(a, scenario, s, max_steps, video if s == seeds[0] else None, overrides, env_kwargs)
            for a in agents for s in seeds]
    results = run_jobs(jobs, workers, progress, executor, address)
    rows = [row for res in results for row in res["rows"]]
    (out / "summary.json").write_text(json.dumps(rows, indent=1))
    (out / "summary.md").write_text(f"# {scenario}: {len(seeds)} seed(s)\n\n" + summary_table(rows)
                                    + "\n## How the robots treat people\n\n" + social_table(rows))
    first = {job[0]: res["trace"] for job, res in zip(jobs, results) if job[2] == seeds[0]}
    cfg = episode_world(max_steps, overrides)
    plot_traces(first, out, cfg.d_min, cfg.dt)
    if video:
        from envs.rendering import write_video

        for job, res in zip(jobs, results):
            if res.get("frames"):
                write_video(res["frames"], out / f"{job[0].replace(':', '_').replace('/', '_')}.{video.format}")
    return rows


def _checked(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[Overrides, list[str], list[int],
                                                                               VideoOptions | bool]:
    """Every argument checked before any worker starts, as ``train.py`` does: a bad one ends the process with
    one ``evaluate.py: error: ...`` line and exit status 2 (``parser.error``). Returns the overrides, the agent
    names, the seeds and the video options."""
    from agents import make_agent

    try:
        overrides = parse_overrides(args.overrides, args.preset)
    except ValueError as exc:
        parser.error(str(exc))
    if args.address and args.executor != "ray":
        parser.error("--address joins a Ray cluster: use it with --executor ray")
    if args.scenario not in SCENARIO_NAMES:
        parser.error(f"--scenario {args.scenario!r}: known scenarios: {', '.join(SCENARIO_NAMES)}")
    if args.scenario == "replay" and not args.tracks:
        parser.error("--scenario replay needs the recordings: --tracks FILE [--tracks FILE ...]")
    if args.tracks and args.scenario != "replay":
        parser.error(f"--tracks are the recordings of --scenario replay, not of {args.scenario!r}")
    for path in args.tracks:
        try:
            cached_recording(path)  # the file's own checks: a bad line is named here, before any worker
        except (ValueError, OSError) as exc:
            parser.error(f"--tracks: {exc}")
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        parser.error(f"--seeds: {exc}")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps must be a positive number of steps, got {args.max_steps}")
    try:
        episode_world(args.max_steps, overrides)  # the world every episode will run in (its own checks)
    except ValueError as exc:
        parser.error(str(exc))
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    if not agents:
        parser.error(f"--agents {args.agents!r}: no agent name")
    for name in agents:
        try:
            make_agent(name, overrides=overrides)
        except (ValueError, FileNotFoundError) as exc:
            parser.error(f"--agents: {exc}")
    try:
        video = VideoOptions(args.camera, args.video_size, not args.no_overlays, args.video_format) \
            if args.video else False
    except ValueError as error:
        parser.error(str(error))
    return overrides, agents, seeds, video


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="evaluate.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="paper", help=f"one of {', '.join(SCENARIO_NAMES)} (default: paper)")
    parser.add_argument("--agents", default=DEFAULT_AGENTS, help=f"comma-separated agent names (default: {DEFAULT_AGENTS})")
    parser.add_argument("--tracks", action="append", default=[], metavar="FILE",
                        help="--scenario replay: a recording in the four-column format (frame id x y; repeatable)")
    parser.add_argument("--seeds", default="0", help="seeds: 0 | 0,3 | 0-49 | test:50 | train:50 (default: 0)")
    parser.add_argument("--out", default="results/paper", help="output folder (default: results/paper)")
    parser.add_argument("--workers", type=int, default=1, help="episodes in parallel processes (default: 1)")
    parser.add_argument("--executor", default="pool", choices=("pool", "ray"),
                        help="where episodes run: pool (processes here) | ray (docs/scale.md) (default: pool)")
    parser.add_argument("--address", default=None,
                        help="--executor ray: join this cluster (auto | HOST:PORT) instead of a local Ray of --workers")
    parser.add_argument("--max-steps", type=int, default=None, help="episode limit (default: WorldConfig.max_steps)")
    parser.add_argument("--video", action="store_true", help="write a video per agent of the first seed")
    parser.add_argument("--camera", default="fixed", help="video camera: fixed | top | follow:<robot> (default: fixed)")
    parser.add_argument("--video-size", default="480x360", help="video frame size WIDTHxHEIGHT (default: 480x360)")
    parser.add_argument("--video-format", default="mp4", choices=("mp4", "gif"), help="video file (default: mp4)")
    parser.add_argument("--no-overlays", action="store_true", help="videos without the shield's overlays")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", dest="overrides",
                        help="override a config field (repeatable), e.g. world.dt=0.2; keys: "
                             + ", ".join(valid_keys()))
    parser.add_argument("--preset", default=None, choices=sorted(PRESETS),
                        help="a named set of --set overrides (applied first): " + "; ".join(
                            f"{k}: {' '.join(v)}" for k, v in PRESETS.items()))
    args = parser.parse_args(argv)
    overrides, agents, seeds, video = _checked(parser, args)
    out = Path(args.out)
    rows = evaluate(agents, args.scenario, seeds, out, workers=args.workers, max_steps=args.max_steps, video=video,
                    progress=not args.no_progress, overrides=overrides, executor=args.executor, address=args.address,
                    tracks=args.tracks)
    print((out / "summary.md").read_text())
    print(f"{len(rows)} rows; table, summary.json and plots in {out}{os.sep}")


if __name__ == "__main__":
    main()
