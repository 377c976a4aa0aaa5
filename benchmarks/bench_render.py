"""Frame time: TinyRenderer frames and their overlays, per camera and resolution.

Side by side in one run (interleaved passes, medians reported): for every
camera (``fixed``, ``top``, ``follow:0``) and size (320x240, 480x360,
640x480, 1280x720), on the states of the paper scenario with the ``ours``
agent on both robots (recorded once, then replayed):

- ``capture``: ``getCameraImage`` with the TinyRenderer (:func:`envs.rendering.capture`);
- ``overlay``: drawing the overlay of the step (both robots' shield steps,
  contacts, labels; built by :meth:`envs.mobile_cbf_v0.MobileCBFParallelEnv.overlay`)
  with :func:`envs.overlays.draw_overlay`.

Writes ``benchmarks/results/bench_render.json``.

Run: ``python -m benchmarks.bench_render`` (about 1 min; ``--quick``: fewer states and passes).
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.common import interleaved, machine, native_output_silenced, summary, write_json

from envs.overlays import draw_overlay
from envs.rendering import capture

CAMERAS = ("fixed", "top", "follow:0")
SIZES = ((320, 240), (480, 360), (640, 480), (1280, 720))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    from agents import make_agent
    from envs.mobile_cbf_v0 import parallel_env

    n_states, passes = (4, 2) if args.quick else (8, 3)
    with native_output_silenced():
        env = parallel_env(render_mode="rgb_array", render_overlays=True)
    obs, infos = env.reset(seed=0)
    agents = {a: make_agent("ours", robot_index=i) for i, a in enumerate(env.possible_agents)}
    for i, agent in enumerate(agents.values()):
        agent.reset(seed=i)
    # States every 5 steps; the world is re-posed to each by replaying it (kinematic, deterministic).
    history = []
    for step in range(5 * n_states):
        actions = {a: agents[a].act(obs[a], infos[a]) for a in env.agents}
        if step % 5 == 0:
            history.append((dict(actions), {a: agents[a].last for a in env.agents}))
        obs, _, _, _, infos = env.step(actions)
    results = {}
    for camera in CAMERAS:
        for size in SIZES:
            env.reset(seed=0)
            frames = []
            for k, (actions, lasts) in enumerate(history):
                for a, last in lasts.items():
                    env.show_shield(a, last)
                env.world.pose_bodies()
                frames.append((capture(env.world, camera, size), env.overlay()))
                for _ in range(5):
                    env.step(actions)  # any actions: only the frames' content changes
            times = interleaved({
                "capture": lambda item: capture(env.world, camera, size),
                "overlay": lambda item: draw_overlay(item[0].rgb, item[1], item[0].view, item[0].proj),
            }, frames, passes)
            key = f"{camera} {size[0]}x{size[1]}"
            results[key] = {name: summary(t) for name, t in times.items()}
            cap, ovl = (results[key][n]["median_us"] / 1e3 for n in ("capture", "overlay"))
            print(f"{key:>20}: capture {cap:7.1f} ms  overlay {ovl:5.2f} ms  ({100 * ovl / cap:4.1f} % of capture)")
    env.close()
    path = write_json("bench_render", {"machine": machine(), "states": n_states, "passes": passes,
                                       "results": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
