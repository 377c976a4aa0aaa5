"""The crowd pages' tables from ``evaluate.py`` results: both robots pooled, one row per agent and group.

    python -m experiments.crowd_tables experiments/results/replay/*/summary.json
    python -m experiments.crowd_tables DIR/scripted/*/summary.json DIR/reactive_blind/*/summary.json \\
        --label scripted --label reactive_blind --compare ours:reactive_blind-scripted

Each FILE is one group (labelled by ``--label``, in order, else by its parent folder's name); ``--pool`` adds a
row per agent over every group. Columns: robot-episodes; success; human contact (a ground-truth contact
with a human, with its 95 % Wilson interval); robot-caused contact (:func:`cbf_gym.metrics.contact_metrics`);
mean minimum distance to a human by ground truth (m); steps below D_min by ground truth per robot-episode;
the intimate and personal shares, path irregularity and jerk (:mod:`cbf_gym.metrics.social`).

``--compare AGENT:A-B`` prints the difference of AGENT's human-contact rate between groups A and B with
its 95 % interval (Newcombe's hybrid score interval from the two Wilson intervals): "A no worse than B
beyond noise" holds when the interval's lower end is at most 0.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["wilson", "newcombe", "crowd_rows", "markdown"]

_Z = 1.959963984540054  # the 97.5 % normal quantile

COLUMNS = ("group", "agent", "robot-episodes", "success", "human contact [95 % CI]", "robot-caused",
           "min distance, truth (m)", "steps below D_min, truth", "intimate", "personal", "irregularity (rad/m)",
           "jerk (m/s^3)")


def wilson(k: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion k / n."""
    if n <= 0:
        raise ValueError(f"n={n}: no trials")
    p = k / n
    centre = (p + _Z ** 2 / (2 * n)) / (1 + _Z ** 2 / n)
    half = _Z * math.sqrt(p * (1 - p) / n + _Z ** 2 / (4 * n * n)) / (1 + _Z ** 2 / n)
    return centre - half, centre + half


def newcombe(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float, float]:
    """p1 - p2 and its 95 % interval (Newcombe 1998, method 10: from the two Wilson intervals)."""
    p1, p2 = k1 / n1, k2 / n2
    (l1, u1), (l2, u2) = wilson(k1, n1), wilson(k2, n2)
    d = p1 - p2
    return d, d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


def crowd_rows(groups: dict[str, list[dict]], pool: bool = False) -> list[dict]:
    """One dict per (group, agent), agents in order of first appearance; with ``pool``, one per agent over all
    groups after them (group ``all``)."""
    order = list(dict.fromkeys(r["agent"] for rows in groups.values() for r in rows))
    if pool:
        groups = {**groups, "all": [r for rows in groups.values() for r in rows]}
    out = []
    for label, rows in groups.items():
        for agent in order:
            mine = [r for r in rows if r["agent"] == agent]
            if not mine:
                continue
            n = len(mine)
            contacts = sum(bool(r["collision_human"]) for r in mine)
            truth = np.array([r["min_distance_truth"] for r in mine], dtype=float)
            out.append({
                "group": label, "agent": agent, "episodes": n,
                "success": float(np.mean([bool(r["reached"]) for r in mine])),
                "human_contact": contacts / n, "human_contacts": contacts, "human_contact_ci": wilson(contacts, n),
                "robot_caused": float(np.mean([bool(r["contact_robot_caused"]) for r in mine])),
                "min_distance_truth": float(np.mean(truth[np.isfinite(truth)])) if np.isfinite(truth).any() else None,
                "violation_steps_truth": float(np.mean([r["violation_steps_truth"] for r in mine])),
                **{key: float(np.mean([r[key] for r in mine]))
                   for key in ("intimate_share", "personal_share", "path_irregularity", "jerk")},
            })
    return out


def markdown(rows: list[dict]) -> str:
    """The rows as a markdown table with :data:`COLUMNS`."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        lo, hi = r["human_contact_ci"]
        distance = "-" if r["min_distance_truth"] is None else f"{r['min_distance_truth']:.2f}"
        lines.append(f"| {r['group']} | {r['agent']} | {r['episodes']} | {r['success']:.2f} | "
                     f"{r['human_contact']:.3f} [{lo:.3f}, {hi:.3f}] | {r['robot_caused']:.3f} | {distance} | "
                     f"{r['violation_steps_truth']:.1f} | {r['intimate_share']:.3f} | {r['personal_share']:.3f} | "
                     f"{r['path_irregularity']:.2f} | {r['jerk']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", type=Path, help="summary.json files (a group each)")
    parser.add_argument("--label", action="append", default=[], help="a group's label, in the files' order")
    parser.add_argument("--pool", action="store_true", help="add a row per agent over every group")
    parser.add_argument("--compare", action="append", default=[], metavar="AGENT:A-B",
                        help="difference of AGENT's human-contact rate between groups A and B, with its 95 %% CI")
    args = parser.parse_args(argv)
    if args.label and len(args.label) != len(args.files):
        parser.error(f"{len(args.label)} --label for {len(args.files)} files")
    labels = args.label or [f.parent.name for f in args.files]
    groups: dict[str, list[dict]] = {}
    for label, path in zip(labels, args.files):
        groups.setdefault(label, []).extend(json.loads(path.read_text()))
    rows = crowd_rows(groups, pool=args.pool)
    print(markdown(rows))
    for spec in args.compare:
        try:
            agent, pair = spec.split(":")
            a, b = pair.split("-")
            ra, rb = ({(r["group"], r["agent"]): r for r in rows}[(g, agent)] for g in (a, b))
        except (ValueError, KeyError):
            parser.error(f"--compare {spec!r}: expected AGENT:A-B with groups of {list(groups)} and an agent in both")
        d, lo, hi = newcombe(ra["human_contacts"], ra["episodes"], rb["human_contacts"], rb["episodes"])
        print(f"\n{agent}: human contact {a} - {b} = {d:+.3f}, 95 % CI [{lo:+.3f}, {hi:+.3f}]")


if __name__ == "__main__":
    main()
