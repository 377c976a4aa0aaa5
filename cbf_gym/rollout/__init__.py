"""Rollouts, an edge of the package: episodes with agents on every robot, and where they run.

Unlike the layers below it, this package meets the env and the agents (imported when called):

- :mod:`~cbf_gym.rollout.episodes`: :func:`run_episode` (one episode, its metrics rows and traces),
  :func:`run_jobs` (a list of them), :func:`parse_seeds`;
- :mod:`~cbf_gym.rollout.executors`: where independent jobs run, a process pool or Ray;
- :mod:`~cbf_gym.rollout.viewer`: an episode played in PyBullet's GUI with the shield's overlays
  (``python -m cbf_gym.rollout.viewer``).
"""

from cbf_gym.rollout.episodes import (VideoOptions, episode_world, make_episode_agents, make_episode_env,
                                      parse_seeds, quiet_worker, run_episode, run_job, run_jobs)

__all__ = ["VideoOptions", "parse_seeds", "make_episode_env", "make_episode_agents", "episode_world", "run_episode",
           "run_job", "run_jobs", "quiet_worker"]
