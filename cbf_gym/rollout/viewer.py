"""Interactive viewer: an agent on a scenario in PyBullet's GUI, with the shield's overlays as debug items.

    python -m cbf_gym.rollout.viewer --scenario paper --agent ours

The overlays are those of the videos (:mod:`envs.overlays`: every DCBF row
from robot point to obstacle point coloured by threat index, D_min around the
closest pair, status and intervention size, contacts). Each shown state
carries the decision taken on it: the viewer asks the agents for their
actions once per state, draws their shield steps, and applies the actions
when the episode moves on, so a paused episode shows the rows, the ring and
the status of the step about to be taken.

Keys (in the GUI window): ``space`` pause / run, ``n`` or the right arrow one
step while paused, ``r`` restart the episode, ``q`` or ``Esc`` quit; closing
the window quits too. Keys are read after each step and every :data:`POLL`
seconds, and a tap is kept even when it was pressed and released between
two reads (:class:`KeyReader`).

Speed: PyBullet's GUI answers each call between its frames (about one a
frame while it renders), so the GUI gets as few calls as possible. The env
computes in its DIRECT world and only poses the bodies of its GUI world
(``parallel_env(render_mode="human")``); the viewer moves its debug items
instead of re-creating them, re-issues only the changed ones and draws the
predicted paths and rings as dots, one call for all
(:class:`envs.overlays.DebugDrawing`); a step's posing and drawing run with
rendering paused (:func:`envs.overlays.rendering_paused`); the GUI's shadows
are off (3/4 of a frame with software OpenGL). About 30 GUI calls a step
instead of ~500; ``python -m benchmarks.bench_view`` measures the control
steps per second (``docs/benchmarks.md``).

It needs a display: without one (no ``$DISPLAY``, or no X server answering
on it) it stops with one ``viewer: error:`` line naming the ways out
(:mod:`envs.display`) before PyBullet is asked for a window, as it does for
a bad ``--agent`` or ``--scenario``. Headless frames come from
``python evaluate.py --video``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping

import pybullet as p

from envs.display import NoDisplayError, check_display
from envs.overlays import DebugDrawing, Overlay, rendering_paused

__all__ = ["KEYS", "KeyReader", "Viewer", "parse_args", "main"]

#: Key -> command; ``getKeyboardEvents`` reports keys by code (ASCII, or PyBullet's B3G_* codes).
KEYS = {ord(" "): "pause", ord("n"): "step", p.B3G_RIGHT_ARROW: "step", ord("r"): "restart", ord("q"): "quit",
        27: "quit"}
_HELP = "space: pause/run   n: step   r: restart   q: quit"
#: Seconds a running episode may fall behind and still catch up (steps back to back until on time again): on
#: software OpenGL the GUI has slow spells of a few steps; 0.5 s lost 0.4-0.8 s an episode (bench_view.py).
CATCH_UP = 2.0
#: Seconds between two reads of the keyboard while waiting for the next step. Each read waits for the GUI
#: thread (a frame, while it renders); a tap is kept however long between reads (:class:`KeyReader`).
POLL = 0.04


class KeyReader:
    """The commands of the keys tapped since the last read (``getKeyboardEvents``: key -> state flags).

    PyBullet flags a key ``KEY_WAS_TRIGGERED`` when it goes down and
    overwrites that with ``KEY_WAS_RELEASED`` when it comes up, so a tap whose
    press and release both fall between two reads shows as a release only.
    A release of a key this reader never saw down is therefore a tap too; a
    key held down counts once.
    """

    def __init__(self) -> None:
        self._down: set[int] = set()

    def commands(self, events: Mapping[int, int]) -> set[str]:
        """The commands of ``events`` (one ``getKeyboardEvents()`` result)."""
        tapped = set()
        for key, state in events.items():
            if state & p.KEY_WAS_TRIGGERED or (state & p.KEY_WAS_RELEASED and key not in self._down):
                tapped.add(key)
            if state & p.KEY_WAS_RELEASED:
                self._down.discard(key)
            elif state & p.KEY_IS_DOWN:
                self._down.add(key)
        return {KEYS[key] for key in tapped if key in KEYS}


class Viewer:
    """Agent ``agent`` on every robot of ``scenario`` (episode ``seed``) in PyBullet's GUI.

    :meth:`control_step` is one step of a running episode: the world applies
    the actions chosen on the shown state, the agents choose on the new one,
    the overlays move; :meth:`run` paces it with the keys. Build it only
    after :func:`parse_args` (or :func:`envs.display.check_display`) passed.
    ``gui=False`` runs the same viewer on PyBullet's DIRECT mode, where
    every debug call is a no-op: for tests, without a display.
    """

    def __init__(self, scenario: str = "paper", agent: str = "ours", seed: int = 0, gui: bool = True) -> None:
        from envs.mobile_cbf_v0 import parallel_env
        from envs.rendering import CAMERA

        self.agent_name, self.seed = agent, int(seed)
        random = scenario == "random"
        self.env = parallel_env(scenario=scenario, render_mode="human" if gui else None,
                                **({"scenario_seeds": [self.seed]} if random else {}))
        self._options = {"scenario_seed": self.seed} if random else None
        self.env.reset(seed=self.seed, options=self._options)  # opens the window
        #: The GUI's client (the env's display world; DIRECT mode without ``gui``: the env's own world).
        self.client = (self.env.display or self.env.world).client
        for flag in (p.COV_ENABLE_GUI, p.COV_ENABLE_SHADOWS):  # no side panels; shadows cost most of a frame
            p.configureDebugVisualizer(flag, 0, physicsClientId=self.client)
        p.resetDebugVisualizerCamera(CAMERA["distance"], CAMERA["yaw"], CAMERA["pitch"], CAMERA["target"],
                                     physicsClientId=self.client)
        self.drawing = DebugDrawing(self.client, camera=(CAMERA["distance"], CAMERA["yaw"], CAMERA["pitch"],
                                                         CAMERA["target"]))
        self.restart()

    def restart(self) -> None:
        """A new episode (the same seed, so the same episode) and the agents' first decision."""
        from agents import make_agent  # the rollout edge: it builds agents by name, like evaluate.py

        self.agents = {a: make_agent(self.agent_name, robot_index=i) for i, a in enumerate(self.env.possible_agents)}
        for i, agent in enumerate(self.agents.values()):
            agent.reset(seed=self.seed * 100 + i)  # the seeds of evaluate.py's episodes
        self._obs, self._infos = self.env.reset(seed=self.seed, options=self._options)
        self._decide()

    @property
    def over(self) -> bool:
        """Whether every robot is done."""
        return not self.env.agents

    @property
    def steps(self) -> int:
        """Control steps of this episode so far."""
        return self.env.world.step_count

    def _decide(self) -> None:
        """The agents' actions on the shown state, once, and their shield steps on the overlays."""
        self._actions = {a: self.agents[a].act(self._obs[a], self._infos[a]) for a in self.env.agents}
        for a in self.env.agents:
            if hasattr(self.agents[a].last, "qp"):
                self.env.show_shield(a, self.agents[a].last)

    def control_step(self, state: str = "running") -> None:
        """Apply the decision, decide on the new state and draw it, all with rendering paused (the GUI draws
        the new state in the frames after). Only the drawing once the episode is over."""
        with rendering_paused(self.client):
            if not self.over:
                self._obs, _, _, _, self._infos = self.env.step(self._actions)
                for a in self.env.possible_agents:
                    self.env.show_shield(a, None)
                if not self.over:
                    self._decide()
            self._draw(state)

    def redraw(self, state: str) -> None:
        """Draw the shown state again with status ``state`` (e.g. after a pause); rendering on afterwards."""
        with rendering_paused(self.client):
            self._draw(state)

    def _draw(self, state: str) -> None:
        if self.over:
            state = "episode over (r: restart)"
        line = (f"step {self.steps}  {state}   {_HELP}", (40, 40, 40))
        self.drawing.draw(Overlay(text=(line,)) + self.env.overlay())

    def run(self, speed: float = 1.0, until_over: bool = False) -> None:
        """Play until ``q``/``Esc`` or the window closes (``until_over``: or the episode ends, for
        ``benchmarks/bench_view.py``): a control step every ``dt / speed`` s of wall time while running (a
        slow step made up by the next ones, up to :data:`CATCH_UP` s behind), the keys read after each step
        and every :data:`POLL` s.

        A closed window (its close button, or ``Esc``, which PyBullet's GUI also handles itself) ends the
        loop quietly, also when it goes in the middle of a PyBullet call.
        """
        try:
            self._play(speed, until_over)
        except p.error:
            if p.isConnected(self.client):
                raise

    def _play(self, speed: float, until_over: bool) -> None:
        keys, paused = KeyReader(), False
        period = self.env.world_config.dt / speed
        self.redraw("running")
        due = time.perf_counter() + period
        while p.isConnected(self.client):
            now = time.perf_counter()
            if not (paused or self.over) and now >= due:  # the step first, the keys in the time left
                self.control_step("running")
                # A slow step is made up by the next ones (the episode keeps real time); a stall of more than
                # CATCH_UP seconds (the machine busy elsewhere) is not: no burst of steps after it.
                due = due + period if now - due < CATCH_UP else now + period
            commands = keys.commands(p.getKeyboardEvents(physicsClientId=self.client))
            if "quit" in commands:
                return
            if "restart" in commands:
                self.restart()
            if "pause" in commands:
                paused = not paused
            if commands & {"restart", "pause"}:
                self.redraw("paused" if paused else "running")
                due = time.perf_counter() + period
            elif paused and "step" in commands and not self.over:
                self.control_step("paused")
            if until_over and self.over:
                return
            wait = POLL if paused or self.over else due - time.perf_counter()
            if wait > 0:
                time.sleep(min(POLL, wait))

    def close(self) -> None:
        """Close the env and its window (idempotent)."""
        self.env.close()


def _parser() -> argparse.ArgumentParser:
    from cbf_gym.scenarios import SCENARIO_NAMES

    parser = argparse.ArgumentParser(prog="viewer", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="paper", help=f"one of {', '.join(SCENARIO_NAMES)} (default: paper)")
    parser.add_argument("--agent", default="ours", help="agent on every robot (default: ours)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed, x real time (default: 1)")
    return parser


def parse_args(argv: list[str] | None = None, environ: Mapping[str, str] | None = None) -> argparse.Namespace:
    """The viewer's arguments, every one checked (and the display) before any window opens: a bad one ends
    the process with one ``viewer: error: ...`` line and exit status 2."""
    from agents import make_agent
    from cbf_gym.scenarios import SCENARIO_NAMES

    parser = _parser()
    args = parser.parse_args(argv)
    if args.scenario not in SCENARIO_NAMES:
        parser.error(f"--scenario {args.scenario!r}: known scenarios: {', '.join(SCENARIO_NAMES)}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if not args.speed > 0:
        parser.error(f"--speed must be > 0, got {args.speed}")
    try:
        make_agent(args.agent, robot_index=0)
    except (ValueError, FileNotFoundError) as error:
        parser.error(f"--agent {args.agent!r}: {error}")
    try:
        check_display(environ)
    except NoDisplayError as error:
        parser.error(str(error))
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    viewer = Viewer(args.scenario, args.agent, args.seed)
    try:
        viewer.run(args.speed)
    finally:
        viewer.close()


if __name__ == "__main__":
    main()
