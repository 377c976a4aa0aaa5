"""The shield's step per robot on states recorded from the paper scenario, by stage, against the alternatives.

One episode of the ``paper`` scenario is run with the ``paper`` agent on both
robots; every robot step is recorded (its :class:`~cbf_gym.core.kinematics.RobotState`,
the :class:`~cbf_gym.core.obstacles.ObstacleSet` of ``info["world"].obstacles(i)``,
the nominal action ``DCBFAgent.reference`` and the target). On those steps,
side by side in one run:

1. **Stages** of :class:`~cbf_gym.shield.filter.SafetyFilter` (the ``threat``
   shield of ``shields.ParallelSafetyShield``, and the paper agent's filter with
   the DCLF row), for the numpy reference (``compiled=False``) and the
   compiled path (:mod:`cbf_gym.kernels.rows`, the default) interleaved in one
   run: segment distances (numpy's batched kernel), pair geometry (distances
   + reduction to the 4 robot objects + threat index), threat index (numpy),
   row selection, rows (DCBF/DCLF rows and bounds), QP, and the whole step;
   the two paths' results are compared on every step.
2. **Distances**: the batched kernel against the paper-style route, program
   (16) solved pair by pair with a general solver (``scipy.optimize.minimize``,
   L-BFGS-B with the analytic gradient, as the paper did with ``fmincon``), on
   a subset of the steps; and against PyBullet's ``getClosestPoints`` between
   the robot's and the obstacles' collision shapes (whole bodies, as the
   ground truth did before this benchmark existed) and the branch-and-bound
   ground truth of :meth:`envs.world.World.ground_truth`, measured on the live
   world at every recorded step.
3. **QP backends** on the recorded QPs that need a solver (the clipped
   reference violates a row): ``piqp`` (qpsolvers), ``piqp-dense`` (a
   ``piqp.DenseSolver`` kept alive, ``update``), ``daqp`` (qpsolvers),
   ``daqp-direct`` (DAQP without qpsolvers), ``quadprog``, ``osqp``; actions
   compared to quadprog's.

Prints medians and p99 per call (us) and the ratios; writes
``benchmarks/results/bench_shield.json``.

Run: ``python -m benchmarks.bench_shield`` (about 1-2 min; ``--quick``: a
100-step episode, fewer passes, about 20 s).
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from benchmarks.common import ROOT, RobotStep, interleaved, machine, record_paper_episode, summary, write_json

from cbf_gym.config import ShieldConfig, WorldConfig
from cbf_gym.core.geometry import segment_distance
from cbf_gym.core.kinematics import SEGMENT_ENDPOINTS
from cbf_gym.core.limits import action_bounds
from cbf_gym.core.qp import solve_safety_qp
from cbf_gym.core.pairs import pair_geometry
from cbf_gym.shield.filter import SafetyFilter
from cbf_gym.shield.rows import StepRows, dclf_row, dcbf_rows
from cbf_gym.shield.selection import select_rows
from cbf_gym.core.threat import threat_index

BACKENDS = ("piqp", "piqp-dense", "daqp", "daqp-direct", "quadprog", "osqp")
_A, _B = SEGMENT_ENDPOINTS[:, 0], SEGMENT_ENDPOINTS[:, 1]


# -- distances ---------------------------------------------------------------------------------------------
def kernel_distances(step: RobotStep) -> np.ndarray:
    """All 7 x M segment distances of one robot step in one call (what the shield computes)."""
    kp, ob = step.state.keypoints, step.obstacles
    return segment_distance(kp[_A][:, None], kp[_B][:, None], ob.c[None], ob.d[None], check=False).distance


def scipy_distances(step: RobotStep) -> np.ndarray:
    """Program (16) pair by pair: min ||A + s(B-A) - C - t(D-C)||^2 over [0, 1]^2 with L-BFGS-B."""
    from scipy.optimize import minimize

    kp, ob = step.state.keypoints, step.obstacles
    a, b = kp[_A], kp[_B]
    out = np.empty((a.shape[0], ob.size))
    for i in range(a.shape[0]):
        for n in range(ob.size):
            u, v, r = b[i] - a[i], ob.d[n] - ob.c[n], a[i] - ob.c[n]

            def f(x, u=u, v=v, r=r):
                g = r + x[0] * u - x[1] * v
                return g @ g, np.array([2.0 * (u @ g), -2.0 * (v @ g)])

            sol = minimize(f, (0.5, 0.5), jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0), (0.0, 1.0)],
                           options={"ftol": 1e-14, "gtol": 1e-10, "maxiter": 200})
            out[i, n] = math.sqrt(max(float(sol.fun), 0.0))
    return out


def live_distance_timings(repeats: int):
    """An ``on_step`` hook timing, on the live world, the kernel vs PyBullet's queries for one robot."""
    import pybullet as p

    times: dict[str, list[float]] = {"segment kernel (7 x M pairs)": [],
                                     "getClosestPoints, whole bodies": [],
                                     "ground truth, branch and bound": []}
    names = list(times)
    counter = [0]

    def on_step(world, step: RobotStep) -> None:
        i, state, obstacles = step.robot_index, step.state, step.obstacles
        body = world.robot_bodies[i]
        others = [h.body for h in world.humans] + [b for j, b in enumerate(world.robot_bodies) if j != i]

        def kernel() -> None:
            kp = state.keypoints
            segment_distance(kp[_A][:, None], kp[_B][:, None], obstacles.c[None], obstacles.d[None], check=False)

        def whole_bodies() -> None:
            for other in others:
                min((pt[8] for pt in p.getClosestPoints(body, other, 3.0, physicsClientId=world.client)),
                    default=np.inf)

        def branch_and_bound() -> None:
            world.ground_truth(i)

        fns = {names[0]: kernel, names[1]: whole_bodies, names[2]: branch_and_bound}
        for r in range(repeats):
            order = names[(counter[0] + r) % 3:] + names[: (counter[0] + r) % 3]
            for name in order:
                start = time.perf_counter()
                fns[name]()
                times[name].append(time.perf_counter() - start)
        counter[0] += 1

    return on_step, times


# -- the filter's stages -------------------------------------------------------------------------------------
PATHS = ("numpy", "compiled")


def _rows(filt: SafetyFilter, st: RobotStep, pairs, rows) -> tuple:
    """The rows stage of one recorded step: the mode's DCBF rows, the bounds and the DCLF row (the filter's
    row families, :mod:`cbf_gym.shield.rows`)."""
    step = StepRows(st.state, st.obstacles, pairs, rows, st.nu_ref, st.target, filt.config, filt.mode, filt.d_min,
                    filt.dt, filt.compiled)
    return dcbf_rows(step), action_bounds(st.state.q[3:], filt.dt, filt.robot), dclf_row(step)


def stage_methods(cfg: ShieldConfig, steps: list[RobotStep]):
    """The stages of the numpy reference and of the compiled path, keyed ``"<path>: <stage>"``, and their items.

    An item holds one recorded step and what each path's earlier stages made of
    it, so every stage is timed on its own real input. The QP stage (the same
    code on both paths) is the filter's own call, without re-validation.
    """
    filters = {path: SafetyFilter(cfg, compiled=path == "compiled") for path in PATHS}
    dt = filters["numpy"].dt
    items = []
    for st in steps:
        item = {"step": st}
        for path, filt in filters.items():
            pairs = pair_geometry(st.state, st.obstacles, st.nu_ref, WorldConfig().d_min, dt, cfg.k_max,
                                  compiled=filt.compiled)
            rows = select_rows(pairs.distance, pairs.k, st.obstacles.body, cfg, compiled=filt.compiled)
            item[path] = (pairs, rows, *_rows(filt, st, pairs, rows))
        items.append(item)

    def stages(path: str) -> dict:
        filt = filters[path]

        def qp(item):
            st, (_, _, barrier, (lo, hi), dclf) = item["step"], item[path]
            return solve_safety_qp(st.nu_ref, filt.weights, lo, hi, barrier, dclf, cfg.beta, cfg.relax_weight,
                                   cfg.solver, cfg.active_tol, check=False)

        out = {
            "pair geometry": lambda item: pair_geometry(item["step"].state, item["step"].obstacles,
                                                        item["step"].nu_ref, WorldConfig().d_min, dt, cfg.k_max,
                                                        compiled=filt.compiled),
            "selection": lambda item: select_rows(item[path][0].distance, item[path][0].k,
                                                  item["step"].obstacles.body, cfg, compiled=filt.compiled),
            "rows": lambda item: _rows(filt, item["step"], item[path][0], item[path][1]),
            "qp": qp,
            "step (total)": lambda item: filt(item["step"].state, item["step"].obstacles, item["step"].nu_ref,
                                              item["step"].target),
        }
        if path == "numpy":  # the compiled pair geometry fuses these two
            pairs_of = lambda item: item["numpy"][0]  # noqa: E731
            out = {"segment distances": lambda item: kernel_distances(item["step"]), **out,
                   "threat index": lambda item: threat_index(pairs_of(item).p, pairs_of(item).q,
                                                             pairs_of(item).v_robot, pairs_of(item).v_obstacle,
                                                             WorldConfig().d_min, dt, cfg.k_max, check=False)}
        return {f"{path}: {name}": fn for name, fn in out.items()}

    return {**stages("numpy"), **stages("compiled")}, items, filters


def compare_paths(filters: dict[str, SafetyFilter], steps: list[RobotStep]) -> dict:
    """How the numpy and the compiled path's results differ over the recorded steps (0 = bit for bit)."""
    diff = {"action_max_abs": 0.0, "residual_max_abs": 0.0, "object_distance_max_abs": 0.0, "k_bar_max_abs": 0.0,
            "rows_differ": 0, "status_differs": 0, "steps": len(steps)}
    for st in steps:
        a, b = (filters[p](st.state, st.obstacles, st.nu_ref, st.target) for p in PATHS)
        diff["action_max_abs"] = max(diff["action_max_abs"], float(np.abs(a.action - b.action).max()))
        diff["object_distance_max_abs"] = max(diff["object_distance_max_abs"],
                                              float(np.abs(a.object_distance - b.object_distance).max()))
        diff["k_bar_max_abs"] = max(diff["k_bar_max_abs"], float(np.abs(a.k_bar - b.k_bar).max()))
        diff["rows_differ"] += not np.array_equal(a.rows, b.rows)
        diff["status_differs"] += a.status != b.status
        if a.qp.residual.shape == b.qp.residual.shape and a.qp.residual.size:
            diff["residual_max_abs"] = max(diff["residual_max_abs"], float(np.abs(a.qp.residual - b.qp.residual).max()))
    return diff


def recorded_qps(filt: SafetyFilter, steps: list[RobotStep]) -> list[tuple]:
    """The QPs of the recorded steps that need a solver: (nu_ref, lower, upper, barrier, dclf)."""
    cfg, dt = filt.config, filt.dt
    qps = []
    for st in steps:
        pairs = pair_geometry(st.state, st.obstacles, st.nu_ref, WorldConfig().d_min, dt, cfg.k_max)
        rows = select_rows(pairs.distance, pairs.k, st.obstacles.body, cfg)
        barrier, (lo, hi), dclf = _rows(filt, st, pairs, rows)
        if solve_safety_qp(st.nu_ref, filt.weights, lo, hi, barrier, dclf, cfg.beta, cfg.relax_weight,
                           "quadprog").solver != "none":
            qps.append((st.nu_ref, lo, hi, barrier, dclf))
    return qps


def qp_backends(filt: SafetyFilter, qps: list[tuple], passes: int) -> dict[str, dict]:
    cfg = filt.config

    def runner(name: str):
        def run(qp):
            nu_ref, lo, hi, barrier, dclf = qp
            return solve_safety_qp(nu_ref, filt.weights, lo, hi, barrier, dclf, cfg.beta, cfg.relax_weight, name,
                                   cfg.active_tol)
        return run

    methods = {name: runner(name) for name in BACKENDS}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = {name: [fn(qp) for qp in qps] for name, fn in methods.items()}
        times = interleaved(methods, qps, passes)
    reference = results["quadprog"]
    out = {}
    for name in BACKENDS:
        res = results[name]
        out[name] = {**summary(times[name]),
                     "max_abs_diff_vs_quadprog": max((float(np.abs(r.action - q.action).max())
                                                      for r, q in zip(res, reference)), default=0.0),
                     "status_differs_from_quadprog": sum(r.status != q.status for r, q in zip(res, reference)),
                     "relaxed": sum(r.status == "relaxed" for r in res),
                     "failed": sum(r.status == "failed" for r in res)}
    return out


def kernel_load_times() -> dict[str, float]:
    """Seconds to import :mod:`cbf_gym.kernels.rows` in a fresh process: compiling (empty cache) and from the cache."""
    import subprocess
    import sys
    import tempfile

    code = ("import time; t = time.perf_counter(); import numba; t1 = time.perf_counter(); "
            "import cbf_gym.kernels.rows; print(t1 - t, time.perf_counter() - t1)")
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        for label in ("compile (empty cache)", "load (cached)"):  # the second run finds the first one's cache
            env = {**__import__("os").environ, "NUMBA_CACHE_DIR": cache}
            numba_s, kernels_s = map(float, subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT,
                                                            check=True, capture_output=True, text=True).stdout.split())
            out[f"kernels {label} s"] = kernels_s
            out["numba import s"] = numba_s
    return out


def print_table(title: str, rows: dict[str, dict], base: str | None = None, extra: tuple[str, ...] = ()) -> None:
    print(f"\n== {title} ==")
    head = f"{'':38s} {'median us':>10s} {'p99 us':>10s}"
    if base:
        head += f" {'x ' + base[:14]:>17s}"
    for key in extra:
        head += f" {key:>14s}"
    print(head)
    for name, row in rows.items():
        line = f"{name:38s} {row['median_us']:10.1f} {row['p99_us']:10.1f}"
        if base:
            line += f" {row['median_us'] / rows[base]['median_us']:17.2f}"
        for key in extra:
            value = row.get(key)
            line += f" {value:14.3g}" if isinstance(value, float) else f" {value!s:>14s}"
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a 100-step episode, fewer passes (about 20 s)")
    parser.add_argument("--passes", type=int, default=None, help="interleaved passes over the recorded steps")
    parser.add_argument("--scipy-steps", type=int, default=None, help="robot steps timed with the scipy route")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    passes = args.passes or (3 if args.quick else 7)
    scipy_steps = args.scipy_steps or (3 if args.quick else 12)
    started = time.time()
    report: dict = {"machine_start": machine(), "quick": args.quick, "passes": passes}

    on_step, live = live_distance_timings(repeats=1 if args.quick else 3)
    steps = record_paper_episode(max_steps=100 if args.quick else None, on_step=on_step)
    n_obstacles = sorted({st.obstacles.size for st in steps})
    print(f"recorded {len(steps)} robot steps of the paper scenario (obstacle segments per robot: {n_obstacles}; "
          f"7 robot segments)")
    report["robot_steps"] = len(steps)
    report["obstacle_segments"] = n_obstacles

    # 1. Stages, for the shield and for the paper agent's filter (with the DCLF row).
    report["stages"] = {}
    configs = {"threat shield": ShieldConfig(mode="threat", passive=False),
               "paper agent (threat + DCLF)": ShieldConfig(mode="threat", passive=False, use_dclf=True)}
    for label, cfg in configs.items():
        methods, items, filters = stage_methods(cfg, steps)
        cpu: dict[str, list[float]] = {}
        times = interleaved(methods, items, passes, cpu=cpu)
        rows = {name: summary(t) for name, t in times.items()}
        for name, row in rows.items():
            row["cpu_median_us"] = float(np.median(cpu[name]) * 1e6)
            row["cpu_p99_us"] = float(np.percentile(cpu[name], 99) * 1e6)
        filt = filters["compiled"]
        solved = sum(filt(st.state, st.obstacles, st.nu_ref, st.target).qp.solver != "none" for st in steps)
        rows["compiled: step (total)"]["qp_solved_fraction"] = solved / len(steps)
        speedup = rows["numpy: step (total)"]["median_us"] / rows["compiled: step (total)"]["median_us"]
        agreement = compare_paths(filters, steps)
        print_table(f"{label}, solver {cfg.solver!r}: per robot step ({len(steps)} steps x {passes} passes; "
                    f"a solver runs on {solved / len(steps):.0%} of them)", rows, base="compiled: step (total)",
                    extra=("cpu_median_us", "cpu_p99_us"))
        print(f"compiled step: {speedup:.2f}x faster than the numpy reference; the two paths' results differ by "
              f"{agreement}")
        report["stages"][label] = {"solver": cfg.solver, "stages": rows, "compiled_speedup": speedup,
                                   "compiled_vs_numpy": agreement}

    report["kernel_load"] = kernel_load_times()
    print("\ncompiled kernels, import in a fresh process: " +
          ", ".join(f"{k} {v:.2f}" for k, v in report["kernel_load"].items()))

    # 2a. Distances: kernel vs program (16) pair by pair with scipy, on evenly spaced steps.
    subset = [steps[k] for k in np.linspace(0, len(steps) - 1, scipy_steps).round().astype(int)]
    times = interleaved({"segment kernel": kernel_distances, "scipy L-BFGS-B pair by pair": scipy_distances},
                        subset, passes=1, warmup=0)
    agree = max(float(np.abs(scipy_distances(st) - kernel_distances(st)).max()) for st in subset[:2])
    dist_rows = {name: summary(t) for name, t in times.items()}
    kernel_us = dist_rows["segment kernel"]["median_us"]
    scipy_us = dist_rows["scipy L-BFGS-B pair by pair"]["median_us"]
    shield_rows = report["stages"]["threat shield"]["stages"]
    step_us = shield_rows["compiled: step (total)"]["median_us"]
    numpy_step_us = shield_rows["numpy: step (total)"]["median_us"]
    # The paper-style step: program (16) pair by pair with scipy, and the rest of the numpy reference step.
    paper_style_step = scipy_us + numpy_step_us - shield_rows["numpy: segment distances"]["median_us"]
    print_table(f"distances of one robot step ({7 * steps[0].obstacles.size} pairs), {len(subset)} steps; "
                f"max |d_scipy - d_kernel| = {agree:.1e} m", dist_rows, base="segment kernel")
    print(f"paper-style shield step (scipy distances + the rest of the numpy step): {paper_style_step / 1e3:.1f} ms "
          f"= {paper_style_step / step_us:.0f} x our compiled step ({step_us:.0f} us), "
          f"{paper_style_step / numpy_step_us:.0f} x the numpy step ({numpy_step_us:.0f} us); distances alone "
          f"{scipy_us / kernel_us:.0f} x numpy's batched kernel")
    report["distances_vs_scipy"] = {"rows": dist_rows, "max_abs_diff_m": agree,
                                    "kernel_speedup": scipy_us / kernel_us,
                                    "paper_style_step_us": paper_style_step,
                                    "step_speedup": paper_style_step / step_us,
                                    "numpy_step_speedup": paper_style_step / numpy_step_us}

    # 2b. Distances: kernel vs PyBullet's queries, on the live world at every recorded step.
    live_rows = {name: summary(t) for name, t in live.items()}
    print_table("distances of one robot step on the live world: segment model vs PyBullet collision shapes",
                live_rows, base="segment kernel (7 x M pairs)")
    report["distances_vs_pybullet"] = live_rows

    # 3. QP backends on the recorded QPs that need a solver.
    report["qp_backends"] = {}
    for label, cfg in configs.items():
        filt = SafetyFilter(cfg)
        qps = recorded_qps(filt, steps)
        rows = qp_backends(filt, qps, passes)
        fastest = min(rows, key=lambda n: rows[n]["median_us"])
        print_table(f"QP backends, {label}: {len(qps)} recorded QPs that need a solver", rows, base=fastest,
                    extra=("max_abs_diff_vs_quadprog", "status_differs_from_quadprog", "relaxed"))
        report["qp_backends"][label] = {"qps": len(qps), "rows": rows, "fastest": fastest}
    agreeing = [n for n in BACKENDS if all(r["rows"][n]["status_differs_from_quadprog"] == 0
                                           and r["rows"][n]["max_abs_diff_vs_quadprog"] < 1e-5
                                           and r["rows"][n]["failed"] == 0
                                           for r in report["qp_backends"].values())]
    choice = min(agreeing, key=lambda n: sum(r["rows"][n]["median_us"] for r in report["qp_backends"].values()))
    print(f"\nfastest backend that agrees with quadprog on every recorded QP: {choice!r} "
          f"(ShieldConfig.solver default: {ShieldConfig().solver!r})")
    report["fastest_agreeing_backend"] = choice
    report["default_solver"] = ShieldConfig().solver
    report["machine_end"] = {"load_average_1_5_15": list(__import__("os").getloadavg())}
    report["seconds"] = time.time() - started
    print(f"wrote {write_json('bench_shield', report, args.out)} ({report['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
