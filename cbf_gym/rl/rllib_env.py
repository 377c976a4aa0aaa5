"""The project's adapter from a PettingZoo ``ParallelEnv`` to RLlib's multi-agent env API.

RLlib's own ``ParallelPettingZooEnv`` sets ``terminateds["__all__"]`` from the
terminations alone and ``truncateds["__all__"]`` from the truncations alone.
When one robot terminates (goal or contact) on the step the other is
truncated (time limit), neither is true, RLlib steps the finished env again
and the env raises ``step() called on a finished episode``. Here the episode
ends when every agent is done *either way*:

.. math::

    \\mathrm{all} = \\bigwedge_{a} (\\mathrm{terminated}_a \\lor \\mathrm{truncated}_a),

set in both dicts, while each agent keeps its own flags (a truncated robot's
value still bootstraps; a terminated one's does not).

The heavy ``info["world"]`` snapshot is dropped from each agent's info (RLlib
keeps infos in its episodes and ships them between processes), and
``applied_action``, what the world applied to that robot, is kept in its
place so a callback can audit that it equals the shield's ``safe_action``
(:class:`ShieldAudit`, as ``train.py``'s).
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    from ray.rllib.callbacks.callbacks import RLlibCallback
    from ray.rllib.env.multi_agent_env import MultiAgentEnv
except ImportError as exc:  # pragma: no cover - the ray extra is missing
    raise ImportError("the RLlib adapter needs RLlib: pip install 'cbf-gym[ray]'") from exc

__all__ = ["RLlibMultiAgentEnv", "all_done", "light_info", "ShieldAudit"]


def all_done(terminateds: dict[str, bool], truncateds: dict[str, bool], agents: list[str]) -> bool:
    """True when every agent of ``agents`` is terminated or truncated (this step or before)."""
    return all(terminateds.get(a, False) or truncateds.get(a, False) for a in agents)


def light_info(info: dict[str, Any]) -> dict[str, Any]:
    """``info`` without the world snapshot, plus ``applied_action`` (the robot's applied joint velocities)."""
    info = dict(info)
    world = info.pop("world", None)
    if world is not None:
        info["applied_action"] = np.asarray(world.robot_velocity[info["robot_index"]], dtype=np.float64).copy()
    return info


class RLlibMultiAgentEnv(MultiAgentEnv):
    """A PettingZoo ``ParallelEnv`` (e.g. ``ParallelSafetyShield(parallel_env())``) as an RLlib ``MultiAgentEnv``.

    Observations arrive for the live agents only; an agent done (either way)
    gets no further observation, and the episode ends, ``__all__`` true in
    both dicts, once every agent is done. Spaces are the wrapped env's.
    """

    def __init__(self, env: Any) -> None:
        super().__init__()
        self.env = env
        self.possible_agents = list(env.possible_agents)
        self.agents = list(self.possible_agents)
        self.observation_spaces = {a: env.observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: env.action_space(a) for a in self.possible_agents}
        self._done: dict[str, bool] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        self._done = {a: False for a in self.possible_agents}
        return obs, {a: light_info(i) for a, i in infos.items()}

    def step(self, action_dict: dict[str, Any]):
        if all(self._done.values()):
            raise RuntimeError("RLlibMultiAgentEnv.step() on an ended episode; call reset()")
        live = set(self.env.agents)
        obs, rewards, terms, truncs, infos = self.env.step({a: x for a, x in action_dict.items() if a in live})
        terminateds = {a: bool(terms[a]) for a in terms}
        truncateds = {a: bool(truncs[a]) for a in truncs}
        for a in self.possible_agents:
            self._done[a] |= terminateds.get(a, False) or truncateds.get(a, False)
        done = all(self._done.values())
        terminateds["__all__"] = truncateds["__all__"] = done
        self.agents = [] if done else list(self.env.agents)
        return obs, rewards, terminateds, truncateds, {a: light_info(i) for a, i in infos.items()}

    def render(self):
        return self.env.render()

    def close(self) -> None:
        self.env.close()


class ShieldAudit(RLlibCallback):
    """RLlib callback: every applied action must be the shield's (``train.py``'s audit, under RLlib).

    Per env step and agent with a shield report it logs, summed over the
    env runners and the run (per iteration; ``train_rllib.py`` adds them up): ``shield_steps``, ``shield_intervened`` and
    ``shield_unsafe_applied`` (the world applied anything but
    ``info["safe_action"]``; must stay 0), and ``shield_status_<status>``.
    """

    def on_episode_step(self, *, episode, metrics_logger=None, **kwargs: Any) -> None:
        if metrics_logger is None:
            return
        steps = intervened = unsafe = 0
        status: dict[str, int] = {}
        for infos in episode.get_infos(-1).values():  # the agents that stepped on the last env step
            if not infos or "shield" not in infos:
                continue
            report = infos["shield"]
            steps += 1
            intervened += bool(report["intervened"])
            unsafe += not np.allclose(infos["applied_action"], infos["safe_action"], atol=1e-6)
            status[report["status"]] = status.get(report["status"], 0) + 1
        if steps:
            metrics_logger.log_value("shield_steps", steps, reduce="sum", clear_on_reduce=True)
            metrics_logger.log_value("shield_intervened", intervened, reduce="sum", clear_on_reduce=True)
            metrics_logger.log_value("shield_unsafe_applied", unsafe, reduce="sum", clear_on_reduce=True)
            for name, count in status.items():
                metrics_logger.log_value(f"shield_status_{name}", count, reduce="sum", clear_on_reduce=True)
