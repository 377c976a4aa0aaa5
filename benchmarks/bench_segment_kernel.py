"""The shared segment-distance kernel against the code before it: compile, load and per-call times, side by side.

Two code trees: ``before`` (``git archive`` of the ref ``--before``, e.g.
b937533, the commit before the shared kernel) and ``after`` (this checkout).
Each measurement runs in a fresh process in the tree's directory,
alternating before/after ``--rounds`` times, so a slow spell of a shared
machine hits both alike:

- ``compile``: import of ``cbf_gym.kernels.rows`` and ``cbf_gym.kernels.robot``,
  then building and resetting the paper env (its ground truth's first
  ``envs.shape_bounds.link_pair_bounds`` call compiles that kernel; the
  env's other kernels and PyBullet loading are the same in both trees),
  with an empty ``NUMBA_CACHE_DIR``;
- ``load``: the same with the cache the compile run left;
- per call (median of timeit blocks): ``pair_geometry`` (7 robot segments x
  45 obstacle segments, the paper's count), ``object_distances`` (2 robots x
  45) and ``link_pair_bounds`` (a robot's features against 3 humanoids').

Run: ``python -m benchmarks.bench_segment_kernel --before <ref>`` (about 2-4 min).
Results go to ``benchmarks/results/bench_segment_kernel.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

from benchmarks.common import machine, write_json  # noqa: E402

WORKER = r'''
import json, os, sys, time, timeit
t0 = time.perf_counter()
import numba
t1 = time.perf_counter()
import cbf_gym.kernels.rows as K
import cbf_gym.kernels.robot as rk
t2 = time.perf_counter()
import numpy as np
from envs.shape_bounds import link_pair_bounds
from envs.mobile_cbf_v0 import parallel_env
t3 = time.perf_counter()
env = parallel_env(scenario="paper")
env.reset(seed=0)  # the ground truth's first link_pair_bounds call compiles or loads it
t4 = time.perf_counter()
w = env.world
kp, humans = w.states[0].keypoints, w._human_now
out = {"numba import s": t1 - t0, "kernels import s": t2 - t1, "env build + reset s": t4 - t3}
if sys.argv[1] == "calls":
    rng = np.random.default_rng(0)
    c = kp[rng.integers(0, 8, 45)] + rng.normal(scale=0.5, size=(45, 3))
    d = c + rng.normal(scale=0.3, size=(45, 3))
    vc, vd = rng.normal(size=(45, 3)), rng.normal(size=(45, 3))
    kv = rng.normal(size=(8, 3))
    kps = np.stack([kp, kp + 0.5])
    calls = {
        "pair_geometry 7x45 us": lambda: K.pair_geometry(kp, kv, c, d, vc, vd, 0.5, 0.1, 1e6),
        "object_distances 2x7x45 us": lambda: rk.object_distances(kps, c, d),
        "link_pair_bounds robot x 3 humans us": lambda: link_pair_bounds(kp, w._robot_features, humans,
                                                                         w._human_features, np.inf),
    }
    for name, f in calls.items():
        f()
        number = 200
        out[name] = 1e6 * float(np.median(timeit.repeat(f, number=number, repeat=15))) / number
env.close()
print("RESULT" + json.dumps(out))
'''


def run(tree: str, mode: str, cache: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", WORKER, mode], cwd=tree, env=env, check=True, capture_output=True,
                         text=True).stdout
    return json.loads(out.split("RESULT", 1)[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--before", required=True, help="git ref of the code before the shared kernel")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    report = {"machine_start": machine(), "before": args.before, "rounds": args.rounds}
    results: dict[str, dict[str, list[float]]] = {"before": {}, "after": {}}
    with tempfile.TemporaryDirectory() as tmp:
        before = os.path.join(tmp, "before")
        os.makedirs(before)
        archive = subprocess.run(["git", "archive", args.before], cwd=ROOT, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", before], input=archive, check=True)
        trees = {"before": before, "after": ROOT}
        for r in range(args.rounds):
            for label in (("before", "after") if r % 2 == 0 else ("after", "before")):
                cache = os.path.join(tmp, f"cache-{label}-{r}")
                for mode, prefix in (("compile", "compile: "), ("load", "load: "), ("calls", "")):
                    res = run(trees[label], "calls" if mode == "calls" else "times", cache)
                    for key, value in res.items():
                        if mode == "calls" and not key.endswith(" us"):
                            continue
                        results[label].setdefault(prefix + key, []).append(value)
    import statistics

    table = {}
    print(f"\n{'':44s} {'before':>10s} {'after':>10s} {'after/before':>13s}")
    for key in results["after"]:
        b, a = statistics.median(results["before"][key]), statistics.median(results["after"][key])
        table[key] = {"before": b, "after": a, "ratio": a / b, "samples_before": results["before"][key],
                      "samples_after": results["after"][key]}
        print(f"{key:44s} {b:10.3f} {a:10.3f} {a / b:13.2f}")
    report["results"] = table
    report["machine_end"] = machine()
    print(write_json("bench_segment_kernel", report, args.out))


if __name__ == "__main__":
    main()
