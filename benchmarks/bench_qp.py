"""Time the safety QP (paper eq. 11) per backend, side by side in one run.

Problems are random but shaped like the shield's: per robot object a closest
and a threatened pair (8 DCBF rows, spec mode ``threat``), point Jacobians of
wheel scale (0.03 m/s per rad/s) and arm scale (0.4 m/s per rad/s), humans at
1 m/s, distances 0.4-1.5 m, and a reference action that violates at least one
row (so the fast path does not apply). A second set has 9 rows plus the DCLF
row (10 rows, with the slack delta).

Backends compared (all through :func:`cbf_gym.core.qp.solve_safety_qp` unless noted):

- ``piqp`` (qpsolvers + piqp, the default), ``daqp``, ``quadprog``, ``osqp``;
- ``piqp-dense``: our backend keeping a ``piqp.DenseSolver`` alive (``update``);
- ``raw piqp update``: piqp's own API alone, ``setup`` once then ``update`` +
  ``solve`` per problem, on the same scaled QP data (no wrapper at all);
- ``raw qpsolvers piqp`` / ``raw daqp``: the bare solver call on the same data;
- ``fast path``: a reference that meets every row (no solver call).

Prints median and p99 per solve (microseconds), the ratio to the default, and
the largest difference of the action to quadprog's; writes
``benchmarks/results/bench_qp.json``. Run: ``python -m benchmarks.bench_qp``.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


from cbf_gym.core.barriers import DistanceBarrier, GoalLyapunov, LinearConstraint  # noqa: E402
from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig  # noqa: E402
from cbf_gym.core.limits import action_bounds, action_weights  # noqa: E402
from cbf_gym.core.qp import SOLVER_OPTIONS, _Problem, solve_safety_qp  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "bench_qp.json")


@dataclass
class Case:
    nu_ref: np.ndarray
    barrier: LinearConstraint
    dclf: LinearConstraint | None
    qp_data: tuple[np.ndarray, ...]  # (P, c, G, h, lb, ub) of the scaled QP the wrapper builds
    fast_barrier: LinearConstraint  # the rows with h raised so that nu_ref meets them


def make_cases(rng: np.random.Generator, count: int, m: int, with_dclf: bool, cfg: ShieldConfig,
               robot: RobotConfig, dt: float) -> list[Case]:
    lower, upper = action_bounds(np.zeros(7), dt, robot)
    weights = action_weights(robot)
    limits = robot.action_limits
    cases: list[Case] = []
    while len(cases) < count:
        normal = rng.normal(size=(m, 3))
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        jac = np.concatenate([rng.normal(scale=0.03, size=(m, 3, 4)), rng.normal(scale=0.4, size=(m, 3, 7))], 2)
        v_h = rng.normal(size=(m, 3))
        v_h *= 1.0 / np.linalg.norm(v_h, axis=1, keepdims=True)  # 1 m/s walkers
        barrier = DistanceBarrier(rng.uniform(0.4, 1.5, m), normal, jac, v_h, WorldConfig().d_min).constraint(dt, cfg.gamma)
        direction = rng.normal(size=11)
        nu_ref = direction / np.abs(direction / limits).max()  # uniformly scaled to the limits (spec, eq. 7)
        if not (barrier.G @ nu_ref > barrier.h).any():
            continue
        dclf = None
        if with_dclf:
            e = rng.normal(size=3)
            dclf = GoalLyapunov(rng.uniform(0.1, 0.9), e / np.linalg.norm(e), rng.normal(scale=0.4, size=(3, 11)),
                                cfg.alpha).constraint(dt)
        captured: list[tuple[np.ndarray, ...]] = []

        def capture(*data: np.ndarray) -> None:
            captured.append(tuple(None if d is None else np.array(d) for d in data))
            return None

        _Problem(nu_ref, weights, lower, upper, barrier.G, barrier.h, dclf, cfg.beta).solve(capture, None)
        loose = LinearConstraint(barrier.G, np.maximum(barrier.h, barrier.G @ nu_ref + 1e-3))
        cases.append(Case(nu_ref, barrier, dclf, captured[0], loose))
    return cases


def time_pass(fn: Callable[[Case], np.ndarray | None], cases: list[Case]) -> tuple[list[float], list]:
    """One pass over ``cases``: per-call wall times (s) and outputs."""
    times, outs = [], []
    for case in cases:
        start = time.perf_counter()
        out = fn(case)
        times.append(time.perf_counter() - start)
        outs.append(out)
    return times, outs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--problems", type=int, default=300, help="problems per set")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved passes over each set")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=RESULTS)
    args = parser.parse_args()

    import piqp
    import daqp
    import qpsolvers

    cfg, robot, dt = ShieldConfig(), RobotConfig(), 0.1
    lower, upper = action_bounds(np.zeros(7), dt, robot)
    weights = action_weights(robot)
    rng = np.random.default_rng(args.seed)
    sets = {"8 rows": make_cases(rng, args.problems, 8, False, cfg, robot, dt),
            "9 rows + DCLF": make_cases(rng, args.problems, 9, True, cfg, robot, dt)}

    def wrapped(solver: str) -> Callable[[Case], np.ndarray]:
        def run(case: Case) -> np.ndarray:
            res = solve_safety_qp(case.nu_ref, weights, lower, upper, case.barrier, case.dclf, cfg.beta,
                                  cfg.relax_weight, solver=solver)
            return res.action
        return run

    def unscale(case: Case, x: np.ndarray | None) -> np.ndarray | None:
        return None if x is None else np.clip(x[:11] / weights, lower, upper)

    raw_piqp: dict[tuple[int, int], object] = {}

    def raw_piqp_update(case: Case) -> np.ndarray | None:
        P, c, G, h, lb, ub = case.qp_data
        key = G.shape
        solver = raw_piqp.get(key)
        if solver is None:  # set up once per size, outside the timed loop below (warm-up pass)
            solver = piqp.DenseSolver()
            for key_, value in SOLVER_OPTIONS["piqp"].items():
                setattr(solver.settings, key_, value)
            solver.setup(np.asfortranarray(P), c, None, None, np.asfortranarray(G), None, h, lb, ub)
            raw_piqp[key] = solver
        else:
            solver.update(c=c, G=np.asfortranarray(G), h_u=h, x_l=lb, x_u=ub)
        status = solver.solve()
        return unscale(case, solver.result.x) if status == piqp.PIQP_SOLVED else None

    def raw_qpsolvers_piqp(case: Case) -> np.ndarray | None:
        P, c, G, h, lb, ub = case.qp_data
        return unscale(case, qpsolvers.solve_qp(P, c, G, h, lb=lb, ub=ub, solver="piqp", **SOLVER_OPTIONS["piqp"]))

    def raw_daqp(case: Case) -> np.ndarray | None:
        P, c, G, h, lb, ub = case.qp_data
        n = c.shape[0]
        # daqp takes the box as its first n "simple bounds", then the general rows
        bupper = np.concatenate([ub, h])
        blower = np.concatenate([lb, np.full(h.shape[0], -1e30)])
        sense = np.zeros(n + h.shape[0], dtype=ctypes.c_int)
        x, _, flag, _ = daqp.solve(P, c, G, bupper, blower, sense)
        return unscale(case, x) if flag > 0 else None

    def fast_path(case: Case) -> np.ndarray:
        # the same rows, loosened so that the clipped reference meets them: no solver call
        return solve_safety_qp(case.nu_ref, weights, lower, upper, case.fast_barrier, None, cfg.beta,
                               cfg.relax_weight).action

    backends: dict[str, Callable[[Case], np.ndarray | None]] = {
        "piqp (qpsolvers, default)": wrapped("piqp"),
        "piqp-dense (update)": wrapped("piqp-dense"),
        "daqp": wrapped("daqp"),
        "quadprog": wrapped("quadprog"),
        "osqp": wrapped("osqp"),
        "raw piqp update (no wrapper)": raw_piqp_update,
        "raw qpsolvers piqp (no wrapper)": raw_qpsolvers_piqp,
        "raw daqp (no wrapper)": raw_daqp,
        "fast path (no rows violated)": fast_path,
    }
    report: dict[str, object] = {
        "python": sys.version.split()[0], "machine": platform.machine(), "processor": platform.processor(),
        "numpy": np.__version__, "qpsolvers": qpsolvers.__version__, "piqp": piqp.__version__,
        "problems_per_set": args.problems, "repeats": args.repeats, "sets": {},
    }
    for set_name, cases in sets.items():
        reference = [wrapped("quadprog")(c) for c in cases]
        rows = {}
        times: dict[str, list[float]] = {name: [] for name in backends}
        outputs: dict[str, list] = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for fn in backends.values():
                time_pass(fn, cases[:20])  # warm-up (imports, piqp setup of the raw solver)
            names = list(backends)
            for r in range(args.repeats):  # interleaved passes, rotating the order, so drift hits all alike
                for name in names[r % len(names):] + names[: r % len(names)]:
                    t, outputs[name] = time_pass(backends[name], cases)
                    times[name] += t
        for name in backends:
            us = np.array(times[name]) * 1e6
            # raw solvers see only the unrelaxed QP: they return None on an infeasible case (counted)
            solved = [(o, r) for o, r in zip(outputs[name], reference) if o is not None]
            diff = float("nan") if name.startswith("fast path") else max(float(np.abs(o - r).max())
                                                                         for o, r in solved)
            rows[name] = {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
                          "mean_us": float(us.mean()), "max_abs_diff_vs_quadprog": diff,
                          "no_solution": len(cases) - len(solved)}
        base = rows["piqp (qpsolvers, default)"]["median_us"]
        print(f"\n== {set_name}: {len(cases)} problems x {args.repeats} (reference violates >= 1 row) ==")
        print(f"{'backend':34s} {'median us':>10s} {'p99 us':>10s} {'ratio':>7s} {'max|d nu| vs quadprog':>22s} "
              f"{'no sol.':>8s}")
        for name, row in rows.items():
            row["ratio_to_default"] = row["median_us"] / base
            print(f"{name:34s} {row['median_us']:10.1f} {row['p99_us']:10.1f} {row['ratio_to_default']:7.2f} "
                  f"{row['max_abs_diff_vs_quadprog']:22.2e} {row['no_solution']:8d}")
        report["sets"][set_name] = rows  # type: ignore[index]
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
