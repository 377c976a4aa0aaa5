"""How robust is each claim of the paper's Sec. 5 to the parameters the paper leaves open?

    python -m experiments.sensitivity                    # the study: docs/reproduction.md, "How robust each claim is"
    python -m experiments.sensitivity --design fit       # the search that chose the preset paper-fit

The paper gives no wheel radius, control period, D_min, gamma or K_s, and
says only "about" of the humans' speed. On the paper scenario (seed 0) this
runs ``paper`` (D&V), ``paper_d`` (the paper's D) and ``dwa_apf`` at every
point of a design over those six parameters (``--set`` keys, :data:`PARAMS`)
and checks the paper's claims at each point (:func:`claims`):

- ``dv_keeps_dmin``: with D&V no robot object comes closer than D_min to a
  human (segment model, both robots);
- ``r0_sooner``: robot 0 reaches its target with both, sooner with D&V;
- ``r1_same``: robot 1 reaches with both, within ``--same-steps`` steps;
- ``dv_safer``: D&V's closest approach (both robots) is farther than D's;
- ``dwa_fails``: DWA+APF gets a robot stuck (no reach) or below D_min;
- ``pattern``: the first four together (the paper's Sec. 5 pattern).

Designs: ``study`` (default), one parameter at a time at 0.9, 1 and 1.1 times
its value around the spec defaults and around ``paper-fit``, plus two 3 x 3
factorials around ``paper-fit`` (gamma x dt, wheel radius x human speed);
``fit`` and ``fit-local``, the second and third passes of the preset's search
(``paper`` and ``paper_d`` only; :data:`FIT_GRID`, :data:`FIT_LOCAL_GRID`).
Episodes run through ``evaluate.py``'s job map (:func:`cbf_gym.rollout.run_jobs`),
``--workers 1`` by default (the machine is shared); ``--executor ray`` (with
``--address`` for a cluster) runs them on Ray (``docs/scale.md``). Writes ``--out`` (JSON:
every point's rows and claims, the fractions) and, for ``study``, heat maps
in ``--figures``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path
from typing import Any

from cbf_gym.overrides import PRESETS, parse_overrides
from cbf_gym.rollout import run_jobs

ROOT = Path(__file__).resolve().parents[1]

#: The parameters the paper leaves open, by short name: their --set key.
PARAMS: dict[str, str] = {
    "wheel_radius": "robot.wheel_radius",
    "dt": "world.dt",
    "human_speed": "world.human_speed_scale",
    "gamma": "shield.gamma",
    "k_s": "nominal.k_s",
    "d_min": "world.d_min",
}
#: The spec's defaults of those parameters (cbf_gym.config).
SPEC = {"wheel_radius": 0.1, "dt": 0.1, "human_speed": 1.0, "gamma": 0.3, "k_s": 1.0, "d_min": 0.5}
CLAIMS = ("dv_keeps_dmin", "r0_sooner", "r1_same", "dv_safer", "dwa_fails", "pattern")
AGENTS = ("paper", "paper_d", "dwa_apf")
SCALES = (0.9, 1.0, 1.1)


def preset_point(name: str) -> dict[str, float]:
    """The values of :data:`PARAMS` under preset ``name`` (the spec's where it sets none)."""
    values = parse_overrides([], name).as_dict()
    return {p: float(values.get(key, SPEC[p])) for p, key in PARAMS.items()}


def _round(x: float) -> float:
    return round(x, 6)


def one_at_a_time(base: dict[str, float], label: str) -> list[dict[str, Any]]:
    """``base`` and, for every parameter, its value times 0.9 and 1.1 (the others at ``base``)."""
    points = [{"design": label, "varied": None, "values": dict(base)}]
    for p in PARAMS:
        for scale in SCALES:
            if scale != 1.0:
                points.append({"design": label, "varied": p, "values": {**base, p: _round(base[p] * scale)}})
    return points


def factorial(base: dict[str, float], a: str, b: str, label: str) -> list[dict[str, Any]]:
    """The 3 x 3 grid of parameters ``a`` x ``b`` at 0.9, 1, 1.1 times ``base`` (the others at ``base``)."""
    return [{"design": label, "varied": f"{a}x{b}", "values": {**base, a: _round(base[a] * sa), b: _round(base[b] * sb)}}
            for sa, sb in itertools.product(SCALES, SCALES)]


def study_design() -> list[dict[str, Any]]:
    fit = preset_point("paper-fit")
    return (one_at_a_time(SPEC, "spec") + one_at_a_time(fit, "paper-fit")
            + factorial(fit, "gamma", "dt", "paper-fit") + factorial(fit, "wheel_radius", "human_speed", "paper-fit"))


#: The preset's search grid, around the first probe point (r 0.15 m, dt 0.2 s, gamma 0.5, K_s 2), humans at the
#: paper's 1 m/s. A first pass (dt 0.1-0.2 x gamma 0.2-0.5 x D_min 0.5-0.7 at r 0.15, K_s 2) found D colliding or
#: arriving before D&V everywhere; this is the wider second pass.
FIT_GRID = {"wheel_radius": (0.125, 0.15, 0.2), "dt": (0.15, 0.2), "gamma": (0.3, 0.5, 0.7), "k_s": (1.0, 2.0, 3.0),
            "d_min": (0.5, 0.6, 0.7)}
#: The third pass, around the second's best point (r 0.2 m, dt 0.2 s, gamma 0.7, K_s 1, D_min 0.6 m).
FIT_LOCAL_GRID = {"wheel_radius": (0.18, 0.2, 0.22), "dt": (0.18, 0.2, 0.22), "gamma": (0.6, 0.7, 0.8), "k_s": (1.0,),
                  "d_min": (0.55, 0.6, 0.65)}
#: The paper's step counts (Sec. 5): robot 0 with D&V and with D, robot 1 with both.
PAPER_STEPS = {"dv0": 60, "d0": 80, "r1": 78}


def fit_design(grid: dict[str, tuple[float, ...]] = FIT_GRID, label: str = "fit") -> list[dict[str, Any]]:
    """The preset's search: every point of ``grid`` (the other parameters at the spec's)."""
    names = list(grid)
    return [{"design": label, "varied": " x ".join(names), "values": {**SPEC, **dict(zip(names, combo))}}
            for combo in itertools.product(*grid.values())]


def fit_score(point: dict[str, Any]) -> float | None:
    """How far a point is from the paper's step pattern, if its claims hold (``None`` otherwise).

    The relative errors of robot 0's D&V / D step ratio (paper 60 / 80) and of robot 1's D&V / D ratio
    (paper 1), summed: smaller is closer. Only points where D&V keeps D_min for robot 0 (no step below it, no
    contact) and both agents bring both robots home count.
    """
    dv, d = point["rows"]["paper"], point["rows"]["paper_d"]
    if not all(r["reached"] for r in dv + d) or dv[0]["violation_steps"] or dv[0]["collision"]:
        return None
    ratio0 = dv[0]["steps_to_goal"] / d[0]["steps_to_goal"]
    ratio1 = dv[1]["steps_to_goal"] / d[1]["steps_to_goal"]
    return abs(ratio0 / (PAPER_STEPS["dv0"] / PAPER_STEPS["d0"]) - 1.0) + abs(ratio1 - 1.0)


def overrides_of(values: dict[str, float]):
    return parse_overrides([f"{PARAMS[p]}={v}" for p, v in values.items()])


def _unique(points: list[dict[str, Any]]) -> list[tuple]:
    keys = []
    for point in points:
        key = tuple(sorted(point["values"].items()))
        if key not in keys:
            keys.append(key)
    return keys


def claims(rows: dict[str, list[dict]], d_min: float, same_steps: int) -> dict[str, bool | None]:
    """The paper's claims at one point, from each agent's two rows (robot 0, robot 1); ``None``: not run."""
    dv, d, dwa = rows.get("paper"), rows.get("paper_d"), rows.get("dwa_apf")
    out: dict[str, bool | None] = dict.fromkeys(CLAIMS)
    if dv is not None:
        out["dv_keeps_dmin"] = all(r["violation_steps"] == 0 and not r["collision"] for r in dv)
    if dv is not None and d is not None:
        out["r0_sooner"] = bool(dv[0]["reached"] and d[0]["reached"] and dv[0]["steps_to_goal"] < d[0]["steps_to_goal"])
        out["r1_same"] = bool(dv[1]["reached"] and d[1]["reached"]
                              and abs(dv[1]["steps_to_goal"] - d[1]["steps_to_goal"]) <= same_steps)
        out["dv_safer"] = min(r["min_distance"] for r in dv) > min(r["min_distance"] for r in d)
        out["pattern"] = all(out[c] for c in ("dv_keeps_dmin", "r0_sooner", "r1_same", "dv_safer"))
    if dwa is not None:
        out["dwa_fails"] = any((not r["reached"]) or r["violation_steps"] > 0 for r in dwa)
    return out


def _summary(row: dict) -> dict[str, Any]:
    keys = ("robot", "reached", "steps_to_goal", "collision", "collision_human", "min_distance", "min_distance_truth",
            "violation_steps", "steps")
    return {k: row[k] for k in keys}


def run(points: list[dict[str, Any]], agents: tuple[str, ...], workers: int, same_steps: int,
        progress: bool = True, executor: str = "pool", address: str | None = None) -> dict[str, Any]:
    """Every unique point x agent once; the claims at every point of the design; the fractions."""
    owners = [(key, a) for key in _unique(points) for a in agents]
    jobs = [(a, "paper", 0, None, False, overrides_of(dict(key))) for key, a in owners]
    start = time.time()
    results = run_jobs(jobs, workers, progress, executor, address)
    wall = time.time() - start
    by_key: dict[tuple, dict[str, list[dict]]] = {}
    for (key, a), res in zip(owners, results):
        by_key.setdefault(key, {})[a] = [_summary(r) for r in res["rows"]]
    table = []
    for point in points:
        key = tuple(sorted(point["values"].items()))
        rows = by_key[key]
        table.append({**point, "rows": rows, "claims": claims(rows, point["values"]["d_min"], same_steps)})
    return {"agents": list(agents), "same_steps": same_steps, "episodes": len(jobs), "wall_time_s": round(wall, 1),
            "points": table, "fractions": fractions(table)}


def fractions(table: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per design (``spec``, ``paper-fit``, ...) and over all: the fraction of unique points where each claim holds."""
    out = {}
    for design in [*dict.fromkeys(p["design"] for p in table), "all"]:
        sel, seen = [], set()
        for p in table:
            key = tuple(sorted(p["values"].items()))
            if (design == "all" or p["design"] == design) and key not in seen:
                seen.add(key)
                sel.append(p)
        out[design] = {"points": len(sel), **{c: (sum(bool(p["claims"][c]) for p in sel) / len(sel)
                                                   if all(p["claims"][c] is not None for p in sel) else None)
                                              for c in CLAIMS}}
    return out


def heat_maps(result: dict[str, Any], figures: Path) -> list[Path]:
    """One-at-a-time maps (claim x parameter value) per base, and the factorials' pattern maps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    figures.mkdir(parents=True, exist_ok=True)
    paths = []
    table = result["points"]
    for base in ("spec", "paper-fit"):
        pts = [p for p in table if p["design"] == base and (p["varied"] in PARAMS or p["varied"] is None)]
        if not pts:
            continue
        center = next(p for p in pts if p["varied"] is None)
        cols = []
        for param in PARAMS:
            row = sorted([p for p in pts if p["varied"] == param] + [center], key=lambda p: p["values"][param])
            cols += [(param, p) for p in row]
        grid = np.array([[float(bool(p["claims"][c])) for _, p in cols] for c in CLAIMS])
        fig, ax = plt.subplots(figsize=(12, 3.6))
        ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
        ax.set_yticks(range(len(CLAIMS)), CLAIMS)
        ax.set_xticks(range(len(cols)), [f"{p['values'][param]:g}" for param, p in cols], fontsize=8)
        for k, param in enumerate(PARAMS):
            if k:
                ax.axvline(3 * k - 0.5, color="k", linewidth=1)
            ax.text(3 * k + 1, -0.6, param, ha="center", va="bottom", fontsize=9)
        ax.set_title(f"Claims of the paper's Sec. 5 (green: holds), one parameter at a time around {base}", pad=18)
        fig.tight_layout()
        path = figures / f"sensitivity_oat_{base}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    for pair in sorted({p["varied"] for p in table if p["varied"] and "x" in p["varied"] and p["design"] != "fit"}):
        a, b = pair.split("x")
        pts = [p for p in table if p["varied"] == pair]
        va, vb = sorted({p["values"][a] for p in pts}), sorted({p["values"][b] for p in pts})
        fig, axes = plt.subplots(1, len(CLAIMS), figsize=(3 * len(CLAIMS), 3))
        for ax, c in zip(axes, CLAIMS):
            grid = np.full((len(vb), len(va)), np.nan)
            for p in pts:
                grid[vb.index(p["values"][b]), va.index(p["values"][a])] = float(bool(p["claims"][c]))
            ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, origin="lower")
            ax.set_xticks(range(len(va)), [f"{v:g}" for v in va])
            ax.set_yticks(range(len(vb)), [f"{v:g}" for v in vb])
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            ax.set_title(c, fontsize=9)
        fig.suptitle(f"around paper-fit: {a} x {b} (green: the claim holds)")
        fig.tight_layout()
        path = figures / f"sensitivity_{a}_x_{b}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def markdown(result: dict[str, Any]) -> str:
    """The fractions as a markdown table."""
    lines = ["| design | points | " + " | ".join(CLAIMS) + " |", "|" + "---|" * (len(CLAIMS) + 2)]
    for design, f in result["fractions"].items():
        cells = ["-" if f[c] is None else f"{f[c]:.2f}" for c in CLAIMS]
        lines.append(f"| {design} | {f['points']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--design", default="study", choices=("study", "fit", "fit-local"))
    p.add_argument("--workers", type=int, default=1, help="episodes in parallel processes (default 1: shared machine)")
    p.add_argument("--executor", default="pool", choices=("pool", "ray"), help="pool | ray (docs/scale.md)")
    p.add_argument("--address", default=None, help="--executor ray: join this cluster (auto | HOST:PORT)")
    p.add_argument("--same-steps", type=int, default=2, help="robot 1 'same step' tolerance (steps)")
    p.add_argument("--out", type=Path, default=None,
                   help="JSON (default: experiments/results/sensitivity.json, or paper_fit_search.json for fit)")
    p.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--plot-only", action="store_true", help="redraw the heat maps from --out's JSON, run nothing")
    args = p.parse_args(argv)
    if args.design.startswith("fit"):
        local = args.design == "fit-local"
        points, agents = fit_design(FIT_LOCAL_GRID if local else FIT_GRID, args.design), ("paper", "paper_d")
        out = args.out or ROOT / "experiments" / "results" / f"paper_fit_search{'_local' if local else ''}.json"
    else:
        points, agents = study_design(), AGENTS
        out = args.out or ROOT / "experiments" / "results" / "sensitivity.json"
    if args.plot_only:
        heat_maps(json.loads(out.read_text()), args.figures)
        return
    result = run(points, agents, args.workers, args.same_steps, progress=not args.no_progress,
                 executor=args.executor, address=args.address)
    result.update(design=args.design, params=PARAMS, spec=SPEC, presets={k: list(v) for k, v in PRESETS.items()})
    if args.design.startswith("fit"):
        scored = [(fit_score(p), p) for p in result["points"]]
        result["ranking"] = [{"score": round(score, 4), "values": p["values"], "claims": p["claims"],
                              "steps": {a: [r["steps_to_goal"] for r in rows] for a, rows in p["rows"].items()}}
                             for score, p in sorted((x for x in scored if x[0] is not None), key=lambda x: x[0])]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    if args.design == "study":
        heat_maps(result, args.figures)
    print(markdown(result))
    print(f"{result['episodes']} episodes in {result['wall_time_s']} s; {out}")


if __name__ == "__main__":
    main()
