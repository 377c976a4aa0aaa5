"""The viewer's speed: control steps per second of wall time, with the overlays, in PyBullet's GUI.

On a virtual display (Xvfb) with Mesa's software OpenGL (llvmpipe), as a
machine without a GPU has it: without ``$DISPLAY`` (or with ``--xvfb``) the
script starts its own Xvfb, and it records the renderer (``glxinfo -B``).
The scene is the viewer's default, ``python -m cbf_gym.rollout.viewer --scenario paper
--agent ours``: the paper scenario, ``ours`` on both robots, every overlay
(the rows, D_min rings, the predicted paths, labels, status lines).

Measured in one run, one after the other (one process holds one GUI), each
through the viewer's own loop (:meth:`cbf_gym.rollout.viewer.Viewer.run`: keys read,
world stepped and overlays moved with rendering paused, the GUI drawing in
between), over the whole episode:

- ``real_time``: ``--speed 1``, a step every dt = 0.1 s: the control steps
  per second reached (10 is real time; a slow step is made up by the next
  ones, :data:`cbf_gym.rollout.viewer.CATCH_UP`) and the spread of the intervals.
- ``as_fast_as_possible``: ``--speed 1000``: steps back to back, each
  followed by a key read (which the GUI answers after the frame it is
  drawing): how many steps per second the viewer can show.
- ``before``: the viewer's drawing before it kept its items, on
  ``--before-steps`` steps: every debug item removed and re-created each
  step with rendering on and the GUI's shadows on (the defaults then); each
  such step takes tens of seconds, so only a few are timed.

Wall time on a shared 2-core machine: PyBullet's GUI threads hand commands
over by busy-waiting, so other processes on the cores show in the tails;
the load average is recorded before and after.

Writes ``benchmarks/results/bench_view.json``.

Run: ``python -m benchmarks.bench_view`` (about 3 min on Xvfb; ``--before-steps 0`` skips the old drawing).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import time
from contextlib import contextmanager
from collections.abc import Iterator

import numpy as np

from benchmarks.common import machine, native_output_silenced, write_json


@contextmanager
def display(force_xvfb: bool) -> Iterator[str]:
    """``$DISPLAY``, or a private Xvfb (1280x1024x24) for the block."""
    if os.environ.get("DISPLAY") and not force_xvfb:
        yield os.environ["DISPLAY"]
        return
    exe = shutil.which("Xvfb")
    if exe is None:
        raise SystemExit("bench_view: no $DISPLAY and no Xvfb (apt-get install xvfb libgl1-mesa-dri mesa-utils)")
    read, write = os.pipe()
    server = subprocess.Popen([exe, "-displayfd", str(write), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                              pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    try:
        name = ":" + os.read(read, 64).decode().strip()
        saved = os.environ.get("DISPLAY")
        os.environ["DISPLAY"] = name
        yield name
    finally:
        os.close(read)
        server.terminate()
        server.wait(timeout=10)
        if saved is None:
            os.environ.pop("DISPLAY", None)
        else:
            os.environ["DISPLAY"] = saved


def renderer() -> list[str]:
    """The OpenGL renderer of ``$DISPLAY`` as ``glxinfo -B`` reports it (empty without mesa-utils)."""
    try:
        out = subprocess.run(["glxinfo", "-B"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line.strip() for line in out.splitlines() if "renderer string" in line or "Device:" in line]


def step_summary(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"steps": int(ms.size), "wall_s": float(ms.sum() / 1e3), "steps_per_s": float(ms.size / (ms.sum() / 1e3)),
            "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def recreate(client: int, overlay, previous: list[int]) -> list[int]:
    """The viewer's drawing before :class:`envs.overlays.DebugDrawing`: remove every item, add every one anew."""
    import pybullet as p

    from envs.overlays import _segments

    for item in previous:
        p.removeUserDebugItem(item, physicsClientId=client)
    ids = [p.addUserDebugLine(list(a), list(b), [c / 255.0 for c in color], lineWidth=width, physicsClientId=client)
           for a, b, color, width in _segments(overlay)]
    ids += [p.addUserDebugText(label.text, label.position.tolist(), [c / 255.0 for c in label.color], textSize=1.2,
                               physicsClientId=client) for label in overlay.labels]
    ids += [p.addUserDebugText(text, [-4.0, 4.5, 2.5 - 0.3 * row], [c / 255.0 for c in color], textSize=1.2,
                               physicsClientId=client) for row, (text, color) in enumerate(overlay.text)]
    return ids


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before-steps", type=int, default=3, help="steps timed with the old drawing (default: 3)")
    parser.add_argument("--xvfb", action="store_true", help="start a private Xvfb even when $DISPLAY is set")
    parser.add_argument("--out", default=None, help="JSON path (default: benchmarks/results/bench_view.json)")
    args = parser.parse_args()
    import pybullet as p

    from envs.overlays import Overlay
    from cbf_gym.rollout.viewer import Viewer

    with display(args.xvfb) as name:
        result = {"machine": machine(), "display": name, "renderer": renderer()}
        with native_output_silenced():
            viewer = Viewer("paper", "ours", 0)
        dt = viewer.env.world_config.dt
        try:
            step, starts = viewer.control_step, []

            def timed_step(state: str = "running") -> None:
                starts.append(time.perf_counter())
                step(state)

            viewer.control_step = timed_step  # the loop's own steps, their start times kept
            for name, speed in (("real_time", 1.0), ("as_fast_as_possible", 1000.0)):
                viewer.restart()
                starts.clear()
                start = time.perf_counter()
                viewer.run(speed, until_over=True)
                wall = time.perf_counter() - start
                gaps = np.diff(starts)
                result[name] = {"speed": speed, "steps": viewer.steps, "wall_s": wall,
                                "steps_per_s": viewer.steps / wall, "real_time_steps_per_s": 1.0 / dt,
                                "interval_median_ms": float(np.median(gaps) * 1e3),
                                "interval_p90_ms": float(np.percentile(gaps, 90) * 1e3),
                                "interval_max_ms": float(gaps.max() * 1e3),
                                "intervals_over_1.5dt": int((gaps > 1.5 * dt).sum())}
                print(f"{name}: {viewer.steps / wall:.2f} control steps/s over {viewer.steps} steps "
                      f"(real time: {1 / dt:.0f})", flush=True)
            viewer.control_step = step
            calls = viewer.drawing.calls
            viewer.restart()
            for _ in range(20):
                viewer.control_step()
            result["debug_calls_per_step"] = (viewer.drawing.calls - calls) / 20
            result["debug_items_held"] = viewer.drawing.items
            result["window"] = list(p.getDebugVisualizerCamera(physicsClientId=viewer.client)[:2])

            if args.before_steps > 0:
                viewer.restart()
                viewer.drawing.clear()
                p.configureDebugVisualizer(p.COV_ENABLE_SHADOWS, 1, physicsClientId=viewer.client)
                items, times = [], []
                for _ in range(args.before_steps):
                    start = time.perf_counter()
                    viewer.env.step(viewer._actions)
                    viewer._decide()
                    text = Overlay(text=((f"step {viewer.steps}  running", (255, 255, 255)),))
                    items = recreate(viewer.client, text + viewer.env.overlay(), items)
                    times.append(time.perf_counter() - start)
                    print(f"before: step {len(times)}: {times[-1]:.1f} s ({len(items)} items)", flush=True)
                result["before"] = step_summary(times) | {"items_last_step": len(items)}
                result["speedup_real_time"] = result["real_time"]["steps_per_s"] / result["before"]["steps_per_s"]
                print(f"before: {result['before']['steps_per_s']:.3f} control steps/s; at real time the viewer now "
                      f"plays {result['speedup_real_time']:.0f}x as many")
        finally:
            viewer.close()
        result["load_average_after"] = list(os.getloadavg())
    print("wrote", write_json("bench_view", result, args.out))


if __name__ == "__main__":
    main()
