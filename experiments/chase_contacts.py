"""Who causes the contacts of a hostile policy through the shield (issue 14: the ``chase`` target).

    python -m experiments.chase_contacts --seeds test:50 --out experiments/results/chase_contacts.json

Every robot is driven by ``chase`` (platform and end effector at full speed at the nearest human's pelvis,
``agents/adversarial.py``) through the product's shield (:func:`cbf_gym.shield.shield_config`: the default
mode with passive rows) or ``--shield none``, on the ``random`` scenarios of ``--seeds`` and the named
scenarios. The episodes run through :func:`evaluate.run_episode`, so the rows carry its metrics, among them
``contact_robot_caused`` (at the contact, the robot's closest point moved towards the human faster than
0.05 m/s).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from agents.adversarial import ChaseAgent
from agents.base import Agent
from cbf_gym.shield import Shield, shield_config
from cbf_gym.rollout import parse_seeds, run_episode

NAMED = ("paper", "crossing", "dense")


class ShieldedChase(Agent):
    """``chase`` through the one shield step (``mode``; ``none``: unshielded)."""

    def __init__(self, robot_index: int, mode: str) -> None:
        super().__init__(robot_index)
        self.policy = ChaseAgent(robot_index)
        self.shield = None if mode == "none" else Shield(shield_config(mode))
        self.name = f"chase@{mode}"

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)
        if self.shield is not None:
            self.shield.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        nu = self.policy.act(observation, info)
        if self.shield is None:
            return nu
        step = self.shield.step(info["world"], info["robot_index"], nu, who=self.name)
        self.last = step.result
        return step.action


def episode(scenario: str, seed: int, mode: str, max_steps: int) -> list[dict]:
    agents = {f"robot_{i}": ShieldedChase(i, mode) for i in range(2)}
    for agent in agents.values():
        agent.reset(seed)
    return run_episode(f"chase@{mode}", scenario, seed, max_steps=max_steps, agents=agents)["rows"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="test:50", help="random-scenario seeds (evaluate.py's syntax)")
    parser.add_argument("--shield", default=None, help="shield mode (default: the product's), or none")
    parser.add_argument("--max-steps", type=int, default=150)
    parser.add_argument("--out", default="experiments/results/chase_contacts.json")
    args = parser.parse_args(argv)
    mode = args.shield or shield_config().mode
    rows = [r for s in NAMED for r in episode(s, 0, mode, args.max_steps)]
    rows += [r for s in parse_seeds(args.seeds) for r in episode("random", s, mode, args.max_steps)]
    contact = [r for r in rows if r["collision_human"]]
    caused = [r for r in contact if r["contact_robot_caused"]]
    summary = {"shield": mode, "robot_episodes": len(rows), "human_contacts": len(contact),
               "robot_caused": len(caused), "robot_caused_speeds": [r["contact_robot_speed"] for r in caused]}
    print(json.dumps(summary, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1, default=str))


if __name__ == "__main__":
    main()
