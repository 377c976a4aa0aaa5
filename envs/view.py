"""Interactive viewer: an agent on a scenario in PyBullet's GUI, with the shield's overlays as debug lines.

    python -m envs.view --scenario paper --agent ours

The overlays are those of the videos (:mod:`envs.overlays`: every DCBF row
from robot point to obstacle point coloured by threat index, D_min around the
closest pair, status and intervention size, contacts), drawn with
``addUserDebugLine`` / ``addUserDebugText`` on the state the actions are
chosen on, before the world steps.

Keys (in the GUI window): ``space`` pause / run, ``n`` or the right arrow one
step while paused, ``r`` restart the episode, ``q`` or ``Esc`` quit.

For local use: it needs a display. On Linux without ``$DISPLAY`` it stops
with a message naming the problem before PyBullet tries to open a window;
headless frames come from ``python evaluate.py --video``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Mapping

__all__ = ["check_display", "key_commands", "main", "KEYS"]

#: Key -> command; ``getKeyboardEvents`` reports keys by code (ASCII, or PyBullet's B3G_* codes).
KEYS = {ord(" "): "pause", ord("n"): "step", 65296: "step", ord("r"): "restart", ord("q"): "quit", 27: "quit"}
_TRIGGERED = 2  # pybullet.KEY_WAS_TRIGGERED
_HELP = "space: pause/run   n: step   r: restart   q: quit"


def check_display(environ: Mapping[str, str] | None = None, platform: str | None = None) -> None:
    """Raise ``ValueError`` when PyBullet's GUI cannot open a window here (Linux without ``$DISPLAY``)."""
    environ = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    if platform.startswith("linux") and not environ.get("DISPLAY"):
        raise ValueError("no display: $DISPLAY is not set, so PyBullet's GUI cannot open a window. The viewer "
                         "is for a desktop session (or ssh -X); on a headless machine render videos with "
                         "`python evaluate.py --video` instead")


def key_commands(events: Mapping[int, int]) -> set[str]:
    """The commands of the keys pressed since the last poll (``getKeyboardEvents()``: key -> state flags)."""
    return {KEYS[key] for key, state in events.items() if key in KEYS and state & _TRIGGERED}


def main(argv: list[str] | None = None) -> None:
    from cbf_gym.scenarios import SCENARIO_NAMES

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="paper", help=f"one of {', '.join(SCENARIO_NAMES)} (default: paper)")
    parser.add_argument("--agent", default="ours", help="agent on every robot (default: ours)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed, x real time (default: 1)")
    args = parser.parse_args(argv)
    try:
        check_display()
    except ValueError as error:
        raise SystemExit(f"envs.view: {error}") from None
    if args.speed <= 0:
        parser.error(f"--speed must be > 0, got {args.speed}")
    import pybullet as p

    from agents import make_agent  # an edge script, like evaluate.py: the env itself never imports an agent
    from cbf_gym.config import WorldConfig
    from envs.mobile_cbf_v0 import parallel_env
    from envs.overlays import Overlay, draw_debug
    from envs.rendering import CAMERA

    random = args.scenario == "random"
    env = parallel_env(scenario=args.scenario, world_config=WorldConfig(), render_mode="human",
                       **({"scenario_seeds": [args.seed]} if random else {}))
    options = {"scenario_seed": args.seed} if random else None
    client = env.world.client
    p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=client)
    p.resetDebugVisualizerCamera(CAMERA["distance"], CAMERA["yaw"], CAMERA["pitch"], CAMERA["target"],
                                 physicsClientId=client)

    def restart():
        agents = {a: make_agent(args.agent, robot_index=i) for i, a in enumerate(env.possible_agents)}
        for i, agent in enumerate(agents.values()):
            agent.reset(seed=args.seed * 100 + i)  # the seeds of evaluate.py's episodes
        return (agents, *env.reset(seed=args.seed, options=options))

    def draw(state: str, previous: list[int]) -> list[int]:
        text = Overlay(text=((f"step {env.world.step_count}  {state}   {_HELP}", (255, 255, 255)),))
        return draw_debug(client, env.overlay() + text, previous=previous)

    agents, obs, infos = restart()
    paused, period, items, shown = False, env.world_config.dt / args.speed, [], None
    try:
        while p.isConnected(client):
            commands = key_commands(p.getKeyboardEvents(physicsClientId=client))
            if "quit" in commands:
                break
            if "restart" in commands:
                agents, obs, infos = restart()
                shown = None
            paused ^= "pause" in commands
            if not env.agents or (paused and "step" not in commands):
                state = "episode over (r: restart)" if not env.agents else "paused"
                if shown != (state, env.world.step_count):  # redraw only when something changed
                    items, shown = draw(state, items), (state, env.world.step_count)
                time.sleep(0.03)
                continue
            start = time.perf_counter()
            actions = {a: agents[a].act(obs[a], infos[a]) for a in env.agents}
            for a in env.agents:
                if hasattr(agents[a].last, "qp"):
                    env.show_shield(a, agents[a].last)
            items, shown = draw("paused" if paused else "running", items), None  # the state the actions were chosen on
            time.sleep(max(0.0, period - (time.perf_counter() - start)))
            obs, _, _, _, infos = env.step(actions)
            for a in list(agents):
                env.show_shield(a, None)
    finally:
        env.close()


if __name__ == "__main__":
    main()
