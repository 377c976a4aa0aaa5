"""Who causes the contacts of a hostile policy through the shield (the ``chase`` target).

    python -m experiments.chase_contacts --seeds test:50 --out experiments/results/chase_contacts.json

Every robot is driven by ``chase`` (platform and end effector at full speed at the nearest human's pelvis,
``agents/adversarial.py``) through the product's shield (``chase@default``: :func:`agents.make_agent` puts it
through :func:`cbf_gym.shield.shield_config`'s default, passive rows included), or the shield ``--shield``
names (``none``: unshielded), on the ``random`` scenarios of ``--seeds`` and the named scenarios. The episodes
run through :func:`cbf_gym.rollout.run_episode`, so the rows carry its metrics, among them
``contact_robot_caused`` (at the contact, the robot's closest point moved towards the human faster than
0.05 m/s).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cbf_gym.rollout import parse_seeds, run_episode

NAMED = ("paper", "crossing", "dense")


def episode(scenario: str, seed: int, shield: str, max_steps: int) -> list[dict]:
    """The rows of one episode of ``chase@<shield>`` on every robot (agents built and reset by ``run_episode``)."""
    return run_episode(f"chase@{shield}", scenario, seed, max_steps=max_steps)["rows"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="test:50", help="random-scenario seeds (evaluate.py's syntax)")
    parser.add_argument("--shield", default="default", help="the shield: default (the product's), none or a mode")
    parser.add_argument("--max-steps", type=int, default=150)
    parser.add_argument("--out", default="experiments/results/chase_contacts.json")
    args = parser.parse_args(argv)
    rows = [r for s in NAMED for r in episode(s, 0, args.shield, args.max_steps)]
    rows += [r for s in parse_seeds(args.seeds) for r in episode("random", s, args.shield, args.max_steps)]
    contact = [r for r in rows if r["collision_human"]]
    caused = [r for r in contact if r["contact_robot_caused"]]
    summary = {"shield": args.shield, "robot_episodes": len(rows), "human_contacts": len(contact),
               "robot_caused": len(caused), "robot_caused_speeds": [r["contact_robot_speed"] for r in caused]}
    print(json.dumps(summary, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1, default=str))


if __name__ == "__main__":
    main()
