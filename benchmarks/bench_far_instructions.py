"""The instructions a human beyond every robot's detection distance costs per shielded step, counted by callgrind.

    python -m benchmarks.bench_far_instructions                      # this checkout
    python -m benchmarks.bench_far_instructions --against /tmp/base  # and another checkout, the same scenes

On this shared 2-core VM wall time swings 2-3.5x with the host, so ``bench_crowd_scale.py``'s microseconds per
far human can be read only in a fast spell. Instruction counts do not swing. This script runs
:func:`benchmarks.bench_crowd_scale.far_humans`' scenes (the default shield on both robots, 3 humans, and 3 + 32
far ones) under valgrind's callgrind: 60 steps, then callgrind counts the next 40 (``--instr-atstart=no``,
switched on and off by ``callgrind_control``). A far human's count is the difference over 32 x 40. The
configurations: scripted far humans, reactive ones who see the robots (``REACTIVE``), and with ``--lod`` the
crowd's level of detail at P = 2.

Beside each count stand the instructions of ``memset``: callgrind counts its ``rep stosb`` once per byte,
so they weigh far less in time than in the count (the shield's pair kernel zero-fills its outputs for far
humans' segments too), and the count without them is the better guide to time. A count becomes microseconds
only beside a fast spell's timing of one configuration (``docs/benchmarks.md``).

Needs valgrind (``apt install valgrind``). Each scene runs once natively first (it fills numba's caches, which
callgrind would compile slowly), then under callgrind, about 1-3 min. Writes
``benchmarks/results/bench_far_instructions.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

from benchmarks.bench_crowd_scale import FAR, REACTIVE, REACTIVE_LOD2
from benchmarks.common import ROOT, machine, write_json

#: Steps before counting (the env warm, the shield's memories full) and steps counted.
WARM, COUNTED = 60, 40
CONFIGS = {"scripted": {}, "reactive": REACTIVE, "reactive, far_human_period 2": REACTIVE_LOD2}

#: The scene in one process, run in the checkout measured (so it works in older checkouts too): argv far humans,
#: the world's fields as JSON, and whether callgrind counts (``1``) or the run only fills numba's caches.
_CHILD = """
import json, os, subprocess, sys
from benchmarks.bench_crowd_scale import _actions, _env
far, fields, counted = int(sys.argv[1]), json.loads(sys.argv[2]), sys.argv[3] == "1"
env = _env(3, True, {warm} + {counted}, far=far, **fields)
actions = _actions({warm} + {counted} + 10)
env.reset(seed=0)
def step(k):
    env.step({{a: actions[k, j] for j, a in enumerate(env.possible_agents)}})
for k in range({warm}):
    step(k)
toggle = lambda state: subprocess.run(["callgrind_control", "-i", state, str(os.getpid())], check=True,
                                      capture_output=True)
if counted:
    toggle("on")
for k in range({warm}, {warm} + {counted}):
    step(k)
if counted:
    toggle("off")
""".format(warm=WARM, counted=COUNTED)


def count(tree: str, far: int, fields: dict) -> dict[str, int]:
    """Instructions of :data:`COUNTED` steps of the scene with ``far`` far humans in checkout ``tree``: all, and
    ``memset``'s."""
    env = {**os.environ, "PYTHONPATH": tree}
    argv = [sys.executable, "-c", _CHILD, str(far), json.dumps(fields)]
    subprocess.run(argv + ["0"], cwd=tree, env=env, check=True, capture_output=True)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "callgrind.out")
        run = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
                              *argv, "1"], cwd=tree, env=env, capture_output=True, text=True)
        collected = re.search(r"Collected : (\d+)", run.stderr)
        if run.returncode != 0 or collected is None:
            raise RuntimeError(f"callgrind in {tree} failed:\n{run.stderr[-2000:]}")
        listing = subprocess.run(["callgrind_annotate", "--inclusive=no", "--threshold=100", out],
                                 capture_output=True, text=True, check=True).stdout
    memset = sum(int(m.group(1).replace(",", "")) for m in re.finditer(r"^\s*([\d,]+) .*memset", listing, re.M))
    return {"instructions": int(collected.group(1)), "memset": memset}


def per_far_human(tree: str, fields: dict) -> dict[str, float]:
    """Instructions per far human per step in ``tree``: all, memset's, and without memset's."""
    near, with_far = count(tree, 0, fields), count(tree, FAR, fields)
    scale = FAR * COUNTED
    total = (with_far["instructions"] - near["instructions"]) / scale
    memset = (with_far["memset"] - near["memset"]) / scale
    return {"per far human": total, "memset": memset, "without memset": total - memset,
            "3 humans, per step": near["instructions"] / COUNTED}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", default=None, help="another checkout, counted the same way (the commit before)")
    parser.add_argument("--lod", action="store_true", help="also the level of detail at far_human_period 2")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/bench_far_instructions.json)")
    args = parser.parse_args()
    missing = [tool for tool in ("valgrind", "callgrind_control", "callgrind_annotate") if shutil.which(tool) is None]
    if missing:
        sys.exit(f"bench_far_instructions needs valgrind's tools, not found: {', '.join(missing)} "
                 "(e.g. apt install valgrind)")
    trees = {"this": ROOT, **({"against": os.path.abspath(args.against)} if args.against else {})}
    configs = [c for c in CONFIGS if args.lod or "period" not in c]
    rows: dict[str, dict[str, dict[str, float]]] = {}
    print(f"instructions per far human per step ({FAR} far humans, {COUNTED} steps counted after {WARM}):")
    print(f"{'configuration':30s} {'tree':8s} {'all':>9s} {'memset':>9s} {'without':>9s}")
    for c in configs:
        rows[c] = {}
        for t, tree in trees.items():
            row = rows[c][t] = per_far_human(tree, CONFIGS[c])
            print(f"{c:30s} {t:8s} {row['per far human']:9.0f} {row['memset']:9.0f} {row['without memset']:9.0f}",
                  flush=True)
    if "reactive" in rows and "scripted" in rows:
        for t in trees:
            ratio = rows["reactive"][t]["without memset"] / rows["scripted"][t]["without memset"]
            print(f"reactive / scripted, without memset ({t}): {ratio:.2f}")
    commits = {t: subprocess.run(["git", "-C", tree, "rev-parse", "--short", "HEAD"], capture_output=True,
                                 text=True).stdout.strip() for t, tree in trees.items()}
    path = write_json("bench_far_instructions", {"machine": machine(), "trees": trees, "commits": commits,
                                                 "far": FAR, "warm": WARM, "counted": COUNTED,
                                                 "per_far_human": rows}, args.out)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
