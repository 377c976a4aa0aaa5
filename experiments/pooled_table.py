"""Per-agent table of an ``evaluate.py`` run, both robots pooled (the tables of ``docs/rl.md``).

    python -m experiments.pooled_table results/rl/summary.json
    python -m experiments.pooled_table results/rl/summary.json --agents nominal,paper,ppo_residual

Columns: robot-episodes; success (reached the target); collision (a
ground-truth contact with a human or a robot); violation (at least one step
closer than D_min to a human, segment model); steps below D_min per step;
ISO/TS 15066 violation (at least one step); median final goal distance;
mean episode length; and, where the agent had a QP, the share of steps it
intervened and of steps it was infeasible (relaxed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

__all__ = ["pooled_rows", "markdown"]

COLUMNS = ("agent", "episodes", "success", "collision", "violation", "steps below D_min / steps",
           "ISO/TS 15066 violation", "median final goal distance (m)", "mean episode steps",
           "intervention", "QP infeasible / steps")


def pooled_rows(rows: list[dict], agents: list[str] | None = None) -> list[dict]:
    """One dict per agent (in ``agents`` order, else first appearance) with the columns of :data:`COLUMNS`."""
    order = agents or list(dict.fromkeys(r["agent"] for r in rows))
    out = []
    for agent in order:
        mine = [r for r in rows if r["agent"] == agent]
        if not mine:
            raise ValueError(f"no rows of agent {agent!r}; agents present: {sorted({r['agent'] for r in rows})}")
        steps = np.array([r["steps"] for r in mine], dtype=float)
        out.append({
            "agent": agent,
            "episodes": len(mine),
            "success": np.mean([r["reached"] for r in mine]),
            "collision": np.mean([r["collision"] for r in mine]),
            "violation": np.mean([r["violation_steps"] > 0 for r in mine]),
            "steps below D_min / steps": sum(r["violation_steps"] for r in mine) / steps.sum(),
            "ISO/TS 15066 violation": np.mean([r["iso_violation_steps"] > 0 for r in mine]),
            "median final goal distance (m)": float(np.median([r["final_goal_distance"] for r in mine])),
            "mean episode steps": steps.mean(),
            "intervention": float(np.average([r["intervention_rate"] for r in mine], weights=steps)),
            "QP infeasible / steps": sum(r["qp_infeasible_steps"] for r in mine) / steps.sum(),
        })
    return out


def markdown(table: list[dict]) -> str:
    def fmt(key: str, value) -> str:
        if key in ("agent", "episodes"):
            return str(value)
        if key == "mean episode steps":
            return f"{value:.0f}"
        return f"{value:.3f}" if key.startswith(("steps below", "QP")) else f"{value:.2f}"

    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(fmt(k, row[k]) for k in COLUMNS) + " |" for row in table]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("summary", type=Path, help="summary.json written by evaluate.py")
    p.add_argument("--agents", default=None, help="comma-separated agents, in this order (default: all)")
    args = p.parse_args(argv)
    if not args.summary.is_file():
        p.error(f"{args.summary}: no such file (evaluate.py --out DIR writes DIR/summary.json)")
    rows = json.loads(args.summary.read_text())
    print(markdown(pooled_rows(rows, args.agents.split(",") if args.agents else None)))


if __name__ == "__main__":
    main()
