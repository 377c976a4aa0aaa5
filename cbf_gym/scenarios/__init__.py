"""Scenarios: where the robots start, where they must reach, how the humans walk.

A :class:`Scenario` is plain, frozen data (no PyBullet). :func:`get_scenario` builds one by name
(:data:`SCENARIO_NAMES`); :mod:`~cbf_gym.scenarios.scripted` holds the scripted ones (``paper``,
``crossing``, ``dense``, seeded ``random``) and the humans' preset paths (:class:`HumanPath`);
:mod:`~cbf_gym.scenarios.tracks` reads recorded pedestrians (the four-column format),
:mod:`~cbf_gym.scenarios.pedestrians` places them in an episode (:class:`ReplayHuman`) and
:mod:`~cbf_gym.scenarios.replay` builds the seeded ``replay`` scenario, robots crossing a recorded crowd.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from cbf_gym.scenarios.scripted import (ARENA_HALF_SIZE, CLIPS, HUMAN_REACH, HUMAN_START_MARGIN, LOOP_MODES,
                                        MAX_RANDOM_HUMANS, ROBOT_CLEARANCE_RADIUS, TEST_SEEDS, TRAIN_SEEDS,
                                        HumanPath, HumanSpec, PathSet, RobotSpec, Scenario, crossing_scenario,
                                        dense_scenario, footprint_distance, make_random_scenario, orbit_waypoints,
                                        paper_scenario)
from cbf_gym.scenarios.circle import make_circle_crossing_scenario
from cbf_gym.scenarios.pedestrians import ReplayHuman, ReplayPath
from cbf_gym.scenarios.replay import ReplayInfo, cached_recording, make_replay_scenario
from cbf_gym.scenarios.tracks import PedestrianTrack, Recording, read_tracks

__all__ = ["RobotSpec", "HumanSpec", "Scenario", "HumanPath", "PathSet", "LOOP_MODES", "CLIPS", "ROBOT_CLEARANCE_RADIUS",
           "HUMAN_REACH", "HUMAN_START_MARGIN", "ARENA_HALF_SIZE", "TRAIN_SEEDS", "TEST_SEEDS", "MAX_RANDOM_HUMANS",
           "SCENARIO_NAMES", "paper_scenario", "crossing_scenario", "dense_scenario", "make_random_scenario",
           "footprint_distance", "orbit_waypoints", "get_scenario", "ReplayHuman", "ReplayPath", "PedestrianTrack",
           "Recording", "read_tracks", "ReplayInfo", "make_replay_scenario", "cached_recording",
           "make_circle_crossing_scenario", "SEEDED"]

_FIXED: dict[str, Callable[[], Scenario]] = {
    "paper": paper_scenario,
    "crossing": crossing_scenario,
    "dense": dense_scenario,
}
#: The seeded families: a scenario per seed.
SEEDED = ("random", "circle_crossing", "replay")
#: Names :func:`get_scenario` knows.
SCENARIO_NAMES = (*_FIXED, *SEEDED)


def get_scenario(name_or_scenario: str | Scenario, seed: int | None = None, **options: Any) -> Scenario:
    """The scenario named ``name_or_scenario`` (a :class:`Scenario` is returned as is).

    ``"random"`` needs ``seed`` and passes ``options`` (``n_robots``,
    ``n_humans``, ``human_cap``, ``d_min``, ``start_margin``) to
    :func:`make_random_scenario`. ``"replay"`` needs ``seed`` and either
    ``recordings`` (:class:`Recording` objects) or ``tracks`` (track file
    paths, read once per process while unchanged: :func:`cached_recording`),
    and passes the other ``options`` (``n_robots``, ``max_humans``,
    ``d_min``, ``duration``, ``start_margin``, ``dt``, ``max_tries``) to
    :func:`make_replay_scenario`. ``"circle_crossing"`` needs ``seed`` and passes
    ``options`` (``n_robots``, ``n_humans``, ``radius``, ``speed``, ``d_min``) to
    :func:`make_circle_crossing_scenario`. The fixed scenarios ignore ``seed`` and take
    no options. Unknown names raise ValueError listing the known ones.
    """
    if isinstance(name_or_scenario, Scenario):
        return name_or_scenario
    if name_or_scenario in SEEDED and seed is None:
        raise ValueError(f"scenario {name_or_scenario!r} needs a seed (e.g. one of TRAIN_SEEDS or TEST_SEEDS)")
    if name_or_scenario == "random":
        return make_random_scenario(seed, **options)
    if name_or_scenario == "replay":
        return make_replay_scenario(seed, _replay_recordings(options), **options)
    if name_or_scenario == "circle_crossing":
        return make_circle_crossing_scenario(seed, **options)
    if name_or_scenario in _FIXED:
        if options:
            raise ValueError(f"scenario {name_or_scenario!r} takes no options, got {sorted(options)}")
        return _FIXED[name_or_scenario]()
    raise ValueError(f"unknown scenario {name_or_scenario!r}; known scenarios: {', '.join(SCENARIO_NAMES)}")


def _replay_recordings(options: dict[str, Any]) -> tuple[Recording, ...]:
    """The recordings of a ``replay`` scenario, popped from ``options`` (``recordings`` or ``tracks``)."""
    recordings, tracks = options.pop("recordings", None), options.pop("tracks", None)
    if (recordings is None) == (tracks is None):
        raise ValueError("scenario 'replay' needs either recordings=[Recording, ...] or tracks=[FILE, ...], "
                         f"got {'both' if recordings is not None else 'neither'}")
    if recordings is not None:
        return (recordings,) if isinstance(recordings, Recording) else tuple(recordings)
    paths = (tracks,) if isinstance(tracks, (str, Path)) else tuple(tracks)
    return tuple(cached_recording(path) for path in paths)
