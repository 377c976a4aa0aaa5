"""Rollouts: run agents on scenarios and seeds, one episode or a pool of them (the edge of the package).

:func:`run_episode` plays one episode with an agent on every robot and returns the metrics rows of
:func:`cbf_gym.metrics.episode_metrics` and the traces; :func:`run_jobs` runs a list of episodes in
spawned processes. ``evaluate.py`` and the studies under ``experiments/`` build on them. Like
``train.py`` and :mod:`cbf_gym.rl`, this module meets the env and the agents (imported when called),
unlike the core math of :mod:`cbf_gym`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cbf_gym.config import WorldConfig
from cbf_gym.metrics import ContactConfig, contact_metrics, episode_metrics
from cbf_gym.metrics.social import footprint_distances, social_metrics
from cbf_gym.overrides import Overrides
from cbf_gym.scenarios import TEST_SEEDS, TRAIN_SEEDS

__all__ = ["VideoOptions", "parse_seeds", "make_episode_env", "make_episode_agents", "episode_world", "run_episode",
           "run_job", "run_jobs", "quiet_worker"]


@dataclass(frozen=True)
class VideoOptions:
    """How ``--video`` renders: camera (``fixed``, ``top``, ``follow:<i>``), size (w, h), overlays, file format."""

    camera: str = "fixed"
    size: tuple[int, int] = (480, 360)
    overlays: bool = True
    format: str = "mp4"

    def __post_init__(self) -> None:
        from envs.rendering import parse_camera, parse_size

        object.__setattr__(self, "camera", str(parse_camera(self.camera)))
        object.__setattr__(self, "size", parse_size(self.size))
        if self.format not in ("mp4", "gif"):
            raise ValueError(f"video format {self.format!r}: use mp4 or gif")


def parse_seeds(text: str) -> list[int]:
    """``"0"``, ``"0,3"``, ``"0-49"`` (inclusive), ``"test:50"``, ``"train:20"`` -> list of seeds.

    Seeds are non-negative integers. Anything else raises ``ValueError``
    naming ``text`` and the bad part: a non-number (``"abc"``), a descending
    range (``"5-2"``), an unknown range name, a count that is not a positive
    integer, or no seed at all.
    """
    text = text.strip()
    if ":" in text:
        which, count = (part.strip() for part in text.split(":", 1))
        ranges = {"test": TEST_SEEDS, "train": TRAIN_SEEDS}
        if which not in ranges:
            raise ValueError(f"seeds {text!r}: unknown seed range {which!r}; use test:N or train:N")
        if not count.isdigit() or int(count) < 1:
            raise ValueError(f"seeds {text!r}: the N of {which}:N must be a positive integer, got {count!r}")
        return list(ranges[which][: int(count)])
    seeds: list[int] = []
    for part in (part.strip() for part in text.split(",")):
        lo, dash, hi = part.partition("-")
        if part.isdigit():
            seeds.append(int(part))
        elif dash and lo.strip().isdigit() and hi.strip().isdigit():
            if int(lo) > int(hi):
                raise ValueError(f"seeds {text!r}: the range {part!r} runs backwards; write LO-HI with LO <= HI")
            seeds.extend(range(int(lo), int(hi) + 1))
        elif part:
            raise ValueError(f"seeds {text!r}: {part!r} is not a seed; use N, N,M, LO-HI (inclusive), test:N or "
                             "train:N with non-negative integers")
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    return seeds


def make_episode_env(scenario: str, seed: int, world_config: WorldConfig, **kwargs: Any):
    """The parallel env of one evaluation episode and the ``reset`` options that pin its scenario.

    For a seeded family (``random``, ``circle_crossing``, ``replay``: :data:`cbf_gym.scenarios.SEEDED`) the
    seed is also the scenario seed, so episode ``seed`` is the same world for every agent. ``kwargs`` go to
    :func:`envs.mobile_cbf_v0.parallel_env` (``tracks=[FILE, ...]`` for ``replay``).
    """
    from cbf_gym.scenarios import SEEDED
    from envs.mobile_cbf_v0 import parallel_env

    options = None
    if scenario in SEEDED:
        kwargs.setdefault("scenario_seeds", [seed])
        options = {"scenario_seed": seed}
    return parallel_env(scenario=scenario, world_config=world_config, **kwargs), options


def make_episode_agents(agent_name: str, names: list[str], seed: int, overrides: Overrides | None = None) -> dict:
    """One ``agent_name`` agent per robot (built from ``overrides``' configs), each reset with its own seed."""
    from agents import make_agent

    agents = {a: make_agent(agent_name, robot_index=i, overrides=overrides) for i, a in enumerate(names)}
    for i, a in enumerate(names):
        agents[a].reset(seed=seed * 100 + i)
    return agents


def episode_world(max_steps: int | None = None, overrides: Overrides | None = None) -> WorldConfig:
    """The world of an evaluation episode: the defaults, ``max_steps`` if given, then the ``world`` overrides."""
    config = WorldConfig(max_steps=max_steps) if max_steps else WorldConfig()
    return overrides.apply("world", config) if overrides else config


def run_episode(agent_name: str, scenario: str, seed: int, max_steps: int | None = None,
                video: bool | VideoOptions = False, env_kwargs: dict | None = None, agents: dict | None = None,
                contact: ContactConfig = ContactConfig(), overrides: Overrides | None = None) -> dict[str, Any]:
    """Run one episode with ``agent_name`` on every robot; metrics rows and traces.

    ``agents`` (``{robot name: Agent}``, already reset) replaces the agents built from ``agent_name``
    (which then only labels the rows). ``overrides`` (``--set``) shape the world, the robot and the agents;
    every row records them (``preset``, ``overrides``); ``env_kwargs`` go to the env (``tracks`` for ``replay``).
    Every row holds the spec's metrics (:func:`cbf_gym.metrics.episode_metrics`), the social ones
    (:func:`cbf_gym.metrics.social.social_metrics`), ``violation_steps_truth`` (steps closer than D_min to a human by
    ground truth), ``humans_seen`` (distinct humans in the scene over the episode), ``suppressed_entries``
    (recorded pedestrians left out for entering too close) and, for a replayed scene, ``recording`` and
    ``encounters`` (the robot's, :class:`cbf_gym.scenarios.ReplayInfo`). At every human contact step (ground truth at most the collision
    margin) the world's closest points give the robot's approach speed (:meth:`envs.world.World.human_contact`),
    reduced to ``contact_robot_caused`` / ``contact_robot_speed`` by :func:`cbf_gym.metrics.contact_metrics`.

    ``video`` (True: :class:`VideoOptions` defaults) renders a frame of every state before the step
    (with the agents' shield steps on it when ``overlays``) and the final state: ``frames``.
    """
    config = episode_world(max_steps, overrides)
    env_kwargs = dict(env_kwargs or {})
    if overrides and overrides.section("robot"):
        env_kwargs.setdefault("robot_config", overrides.apply("robot"))
    opts = (VideoOptions() if video is True else video) or None
    render = {} if opts is None else dict(render_mode="rgb_array", render_camera=opts.camera,
                                          render_size=opts.size, render_overlays=opts.overlays)
    env, options = make_episode_env(scenario, seed, config, **render, **env_kwargs)
    record = (overrides or Overrides()).record()
    try:
        names = list(env.possible_agents)
        if agents is None:
            agents = make_episode_agents(agent_name, names, seed, overrides)
        obs, infos = env.reset(seed=seed, options=options)
        trace = {a: {k: [] for k in ("distances", "min_distance", "min_distance_truth", "robot_distance_truth", "goal_distance",
                                     "collision", "platform_xy", "robot_speed", "step_time", "intervened",
                                     "correction", "status", "approach_speed", "nearest")} for a in names}
        starts = {a: infos[a]["world"].robots[infos[a]["robot_index"]].q[:2].copy() for a in names}
        robot_cfg = env.robot_config
        seen: set[int] = set()
        frames = []
        while env.agents:
            actions = {}
            for a in env.agents:
                start = time.perf_counter()
                actions[a] = agents[a].act(obs[a], infos[a])
                trace[a]["step_time"].append(time.perf_counter() - start)
                last = agents[a].last
                if last is not None and hasattr(last, "qp"):
                    trace[a]["intervened"].append(bool(last.intervened))
                    trace[a]["correction"].append(float(last.correction))
                    trace[a]["status"].append(last.qp.status)
                    if opts is not None:
                        env.show_shield(a, last)
            if opts is not None:
                frames.append(env.render())  # the state the actions were chosen on, and their shield steps
                for a in names:
                    env.show_shield(a, None)
            obs, _, _, _, infos = env.step(actions)
            for a, info in infos.items():
                world = info["world"]
                i = info["robot_index"]
                state = world.robots[i]
                tr = trace[a]
                tr["distances"].append(info["distances"].tolist())
                tr["min_distance"].append(info["min_distance"])
                tr["min_distance_truth"].append(info["min_distance_truth"])
                tr["robot_distance_truth"].append(info["min_distance_robot_truth"])
                tr["goal_distance"].append(info["goal_distance"])
                tr["collision"].append(info["collision"])
                speed = np.nan
                if info["min_distance_truth"] <= config.collision_margin:  # a human contact (not a robot-robot one)
                    touch = env.world.human_contact(i)
                    speed = touch.robot_approach_speed if touch is not None else np.nan
                tr["approach_speed"].append(speed)
                tr["platform_xy"].append(state.q[:2].tolist())
                pelvis = world.human_keypoints[:, 0, :2]
                tr["nearest"].append(float(footprint_distances(pelvis, state.q[:3], robot_cfg.platform_length,
                                                               robot_cfg.platform_width).min()) if len(pelvis)
                                     else np.inf)
                seen.update(world.human_ids.tolist())
                tr["robot_speed"].append(float(np.linalg.norm(state.keypoint_jacobians @ world.robot_velocity[i],
                                                              axis=1).max()))
        if opts is not None:
            frames.append(env.render())  # the final state
        rows = []
        for i, a in enumerate(names):
            tr = trace[a]
            metrics = episode_metrics(
                dt=config.dt, d_min=config.d_min, goal_distance=np.asarray(tr["goal_distance"]),
                goal_tolerance=config.goal_tolerance, min_distance=np.asarray(tr["min_distance"]),
                min_distance_truth=np.asarray(tr["min_distance_truth"]), collision=np.asarray(tr["collision"]),
                robot_speed=np.asarray(tr["robot_speed"]),
                step_time=np.asarray(tr["step_time"]), intervened=tr["intervened"] or None,
                correction=np.asarray(tr["correction"]) if tr["correction"] else None, qp_status=tr["status"])
            robot_truth = np.asarray(tr["robot_distance_truth"])
            metrics["min_distance_robot_truth"] = float(robot_truth.min()) if robot_truth.size else float("inf")
            metrics["collision_robot"] = bool(np.any(robot_truth <= config.collision_margin))
            metrics["collision_human"] = bool(np.any(np.asarray(tr["min_distance_truth"]) <= config.collision_margin))
            metrics.update(contact_metrics(np.asarray(tr["approach_speed"]), contact))
            truth = np.asarray(tr["min_distance_truth"])
            metrics["violation_steps_truth"] = int(np.count_nonzero(truth < config.d_min))
            metrics.update(social_metrics(np.asarray(tr["nearest"]), truth, np.asarray(tr["platform_xy"]).reshape(-1, 2),
                                          starts[a], config.dt))
            metrics["humans_seen"] = len(seen)
            metrics["suppressed_entries"] = int(env.world.suppressed_entries)
            info_ = env.scenario.info
            if info_ is not None and hasattr(info_, "robot_encounters"):
                metrics["recording"] = info_.recording
                metrics["encounters"] = int(info_.robot_encounters[i])
            rows.append({"agent": agent_name, "scenario": scenario, "seed": seed, "robot": i, **metrics, **record})
        return {"rows": rows, "trace": trace, "frames": frames}
    finally:
        env.close()


def run_job(args: tuple) -> dict:
    """One job of :func:`run_jobs`, ``(agent, scenario, seed, max_steps, video, overrides[, env_kwargs])``: a
    module function that pickles to pool workers and Ray tasks."""
    agent, scenario, seed, max_steps, video, overrides, *rest = args
    out = run_episode(agent, scenario, seed, max_steps=max_steps, video=video or False, overrides=overrides,
                      env_kwargs=rest[0] if rest else None)
    if not video:
        out.pop("frames")
    return out


def run_jobs(jobs: list[tuple], workers: int = 1, progress: bool = True, executor: str = "pool",
             address: str | None = None) -> list[dict]:
    """Episodes ``(agent, scenario, seed, max_steps, video, overrides)``, in order, on ``executor``.

    The one job map of ``evaluate.py`` and the sweeps (``experiments/sensitivity.py``): each episode's result is
    :func:`run_episode`'s, without the frames unless ``video``. ``executor`` (:mod:`cbf_gym.rollout.executors`): ``pool``,
    ``workers`` spawned processes; ``ray``, a local Ray of ``workers`` CPUs or the cluster at ``address``.
    """
    from tqdm import tqdm

    from cbf_gym.rollout.executors import make_executor

    results = []
    with make_executor(executor, workers, address) as runner, \
            tqdm(total=len(jobs), desc="episodes", disable=not progress) as bar:
        for res in runner.imap(run_job, jobs):
            results.append(res)
            bar.update()
    return results


def quiet_worker() -> None:
    """Process-pool initializer: PyBullet prints URDF warnings for every humanoid it loads (C level, to
    stdout); a worker's stdout goes to /dev/null so the log stays readable."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
