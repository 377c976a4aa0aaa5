"""Segment distances of one control step: batched closed form vs. per-pair solvers.

The paper's pair count: 7 robot segments (4 platform edges, links 1-3) against
45 human segments (3 humans x 15 skeleton segments), i.e. 315 pairs a step.
Three ways to get them, timed side by side in one run:

- ``kernel``: :func:`cbf_gym.core.geometry.segment_distance`, all pairs in one call
  (with and without input validation);
- ``scipy``: program (16) solved pair by pair with ``scipy.optimize.minimize``
  (bounded L-BFGS-B and SLSQP, analytic gradient), the general-solver route the
  paper took with MATLAB's ``fmincon``;
- ``python``: the same closed form as the kernel in a plain Python loop.

All three must agree. Results go to ``benchmarks/results/bench_distance.json``.

Run: ``python -m benchmarks.bench_distance`` (about 10-30 s).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
import timeit

import numpy as np
import scipy
from scipy.optimize import minimize

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

from cbf_gym.config import RobotConfig  # noqa: E402
from cbf_gym.core.geometry import segment_distance  # noqa: E402

# 15 skeleton segments between 16 joints (indices into HUMAN_JOINTS).
HUMAN_JOINTS = np.array([
    [0.0, 0.0, 1.0],  # 0 pelvis
    [0.0, 0.0, 1.35],  # 1 chest
    [0.0, 0.0, 1.5],  # 2 neck
    [0.0, 0.0, 1.72],  # 3 head top
    [0.0, 0.2, 1.45],  # 4 left shoulder
    [0.0, -0.2, 1.45],  # 5 right shoulder
    [0.05, 0.28, 1.18],  # 6 left elbow
    [0.05, -0.28, 1.18],  # 7 right elbow
    [0.25, 0.3, 1.05],  # 8 left wrist
    [0.25, -0.3, 1.05],  # 9 right wrist
    [0.0, 0.1, 0.95],  # 10 left hip
    [0.0, -0.1, 0.95],  # 11 right hip
    [0.05, 0.1, 0.5],  # 12 left knee
    [0.0, -0.1, 0.5],  # 13 right knee
    [0.0, 0.1, 0.05],  # 14 left ankle
    [-0.05, -0.1, 0.05],  # 15 right ankle
])
HUMAN_SEGMENTS = [(0, 1), (1, 2), (2, 3), (2, 4), (2, 5), (4, 6), (6, 8), (5, 7), (7, 9),
                  (0, 10), (0, 11), (10, 12), (12, 14), (11, 13), (13, 15)]


def scene(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Robot segments (7, 3) x2 and human segments (45, 3) x2 of a plausible step, m."""
    cfg = RobotConfig()
    x, y, heading = rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi)
    hl, hw, z = cfg.platform_length / 2, cfg.platform_width / 2, cfg.platform_height / 2
    corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    rot = np.array([[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]])
    corners = np.column_stack([corners @ rot.T + (x, y), np.full(4, z)])
    # Arm: joint 2 above the base, then links of 0.42 m, 0.40 m and 0.126 m (iiwa 14 R820).
    joints = [np.array([x, y, cfg.platform_height + 0.36])]
    for length in (0.42, 0.40, 0.126):
        direction = rng.normal(size=3) + (0.0, 0.0, 1.5)
        joints.append(joints[-1] + length * direction / np.linalg.norm(direction))
    a = np.vstack([corners, joints[:3]])
    b = np.vstack([np.roll(corners, -1, axis=0), joints[1:]])
    humans_c, humans_d = [], []
    for _ in range(3):
        angle, dist, yaw = rng.uniform(0, 2 * math.pi), rng.uniform(0.5, 3.0), rng.uniform(-math.pi, math.pi)
        cy, sy = math.cos(yaw), math.sin(yaw)
        body = HUMAN_JOINTS @ np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]).T
        body = body + (x + dist * math.cos(angle), y + dist * math.sin(angle), 0.0)
        body = body + rng.normal(scale=0.02, size=body.shape)  # pose jitter
        humans_c.append(body[[i for i, _ in HUMAN_SEGMENTS]])
        humans_d.append(body[[j for _, j in HUMAN_SEGMENTS]])
    return a, b, np.vstack(humans_c), np.vstack(humans_d)


def closed_form_python(a, b, c, d) -> float:
    """The kernel's closed form (Ericson 5.1.9) for one pair, plain Python floats."""
    u = [b[i] - a[i] for i in range(3)]
    v = [d[i] - c[i] for i in range(3)]
    r = [a[i] - c[i] for i in range(3)]
    alpha = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    eps = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    beta = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    gamma = u[0] * r[0] + u[1] * r[1] + u[2] * r[2]
    phi = v[0] * r[0] + v[1] * r[1] + v[2] * r[2]
    denom = max(alpha * eps - beta * beta, 1e-13 * alpha * eps)
    s = min(max((beta * phi - gamma * eps) / denom, 0.0), 1.0) if denom > 0 else 0.0
    t = min(max((beta * s + phi) / eps, 0.0), 1.0) if eps > 1e-30 else 0.0
    s = min(max((beta * t - gamma) / alpha, 0.0), 1.0) if alpha > 1e-30 else 0.0
    g = [r[i] + s * u[i] - t * v[i] for i in range(3)]
    return math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])


def python_loop(a, b, c, d) -> np.ndarray:
    al, bl, cl, dl = a.tolist(), b.tolist(), c.tolist(), d.tolist()
    return np.array([[closed_form_python(al[i], bl[i], cl[n], dl[n]) for n in range(len(cl))]
                     for i in range(len(al))])


def scipy_loop(a, b, c, d, method: str) -> np.ndarray:
    out = np.empty((a.shape[0], c.shape[0]))
    for i in range(a.shape[0]):
        for n in range(c.shape[0]):
            u, v, r = b[i] - a[i], d[n] - c[n], a[i] - c[n]

            def f(x, u=u, v=v, r=r):
                g = r + x[0] * u - x[1] * v
                return g @ g, np.array([2.0 * (u @ g), -2.0 * (v @ g)])

            sol = minimize(f, (0.5, 0.5), jac=True, method=method, bounds=[(0.0, 1.0), (0.0, 1.0)],
                           options={"ftol": 1e-14, "maxiter": 200} if method == "SLSQP"
                           else {"ftol": 1e-14, "gtol": 1e-10, "maxiter": 200})
            out[i, n] = math.sqrt(max(sol.fun, 0.0))
    return out


def per_call(fns: dict[str, object], budget: float, rounds: int = 7) -> dict[str, float]:
    """Best time per call in s of each function, measured in interleaved rounds.

    Each round times every function once for about ``budget / rounds`` s, so a
    slow spell of a shared machine hits all of them alike; the minimum over the
    rounds is reported.
    """
    number = {}
    for name, fn in fns.items():
        start = time.perf_counter()
        fn()
        once = max(time.perf_counter() - start, 1e-7)
        number[name] = max(1, int(budget / rounds / once))
    best = {name: math.inf for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            best[name] = min(best[name], timeit.timeit(fn, number=number[name]) / number[name])
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="scene seed")
    parser.add_argument("--scenes", type=int, default=3, help="scenes checked for agreement")
    parser.add_argument("--budget", type=float, default=3.0, help="seconds of timing per method")
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "bench_distance.json"))
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    scenes = [scene(rng) for _ in range(args.scenes)]
    a, b, c, d = scenes[0]
    pairs = a.shape[0] * c.shape[0]
    A, B, C, D = a[:, None], b[:, None], c[None], d[None]

    # Agreement on every scene.
    agree: dict[str, float] = {"scipy_L-BFGS-B": 0.0, "scipy_SLSQP": 0.0, "python": 0.0}
    min_distance = np.inf
    for sa, sb, sc, sd in scenes:
        ref = segment_distance(sa[:, None], sb[:, None], sc[None], sd[None]).distance
        min_distance = min(min_distance, float(ref.min()))
        agree["python"] = max(agree["python"], float(np.abs(python_loop(sa, sb, sc, sd) - ref).max()))
        for method in ("L-BFGS-B", "SLSQP"):
            err = float(np.abs(scipy_loop(sa, sb, sc, sd, method) - ref).max())
            agree[f"scipy_{method}"] = max(agree[f"scipy_{method}"], err)

    timings = per_call({
        "kernel": lambda: segment_distance(A, B, C, D),
        "kernel_check_false": lambda: segment_distance(A, B, C, D, check=False),
        "python": lambda: python_loop(a, b, c, d),
        "scipy_L-BFGS-B": lambda: scipy_loop(a, b, c, d, "L-BFGS-B"),
        "scipy_SLSQP": lambda: scipy_loop(a, b, c, d, "SLSQP"),
    }, budget=args.budget)
    base = timings["kernel"]
    print(f"segment distances, {a.shape[0]} robot x {c.shape[0]} human segments = {pairs} pairs per step")
    print(f"{'method':<22}{'per call':>14}{'per pair':>12}{'x kernel':>11}{'max |d - kernel| (m)':>24}")
    for name, sec in timings.items():
        err = agree.get(name, 0.0)
        print(f"{name:<22}{sec * 1e6:>11.1f} us{sec / pairs * 1e6:>9.3f} us{sec / base:>11.1f}{err:>24.2e}")
    ok = agree["python"] < 1e-12 and max(agree["scipy_L-BFGS-B"], agree["scipy_SLSQP"]) < 1e-5
    print(f"agreement: {'OK' if ok else 'FAILED'} over {args.scenes} scenes (closest pair {min_distance:.3f} m)")

    result = {
        "benchmark": "segment_distance",
        "pairs": pairs,
        "robot_segments": int(a.shape[0]),
        "obstacle_segments": int(c.shape[0]),
        "seconds_per_call": timings,
        "ratio_to_kernel": {k: v / base for k, v in timings.items()},
        "max_abs_difference_m": agree,
        "agree": ok,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "cpu_count": os.cpu_count(),
        },
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(result, fh, indent=2)
    print(f"wrote {args.out}")
    if not ok:
        sys.exit(1)


if __name__ == "__main__":
    main()
