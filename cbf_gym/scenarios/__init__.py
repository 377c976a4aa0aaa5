"""Scenarios: where the robots start, where they must reach, how the humans walk.

A :class:`Scenario` is plain, frozen data (no PyBullet). :func:`get_scenario` builds one by name
(:data:`SCENARIO_NAMES`); :mod:`~cbf_gym.scenarios.scripted` holds the scripted ones (``paper``,
``crossing``, ``dense``, seeded ``random``) and the humans' preset paths (:class:`HumanPath`);
:mod:`~cbf_gym.scenarios.tracks` reads recorded pedestrians (the four-column format) and
:mod:`~cbf_gym.scenarios.pedestrians` places them in an episode (:class:`ReplayHuman`).
"""

from __future__ import annotations

from typing import Any, Callable

from cbf_gym.scenarios.scripted import (ARENA_HALF_SIZE, CLIPS, HUMAN_REACH, HUMAN_START_MARGIN, LOOP_MODES,
                                        MAX_RANDOM_HUMANS, ROBOT_CLEARANCE_RADIUS, TEST_SEEDS, TRAIN_SEEDS,
                                        HumanPath, HumanSpec, RobotSpec, Scenario, crossing_scenario,
                                        dense_scenario, footprint_distance, make_random_scenario, orbit_waypoints,
                                        paper_scenario)
from cbf_gym.scenarios.pedestrians import ReplayHuman, ReplayPath
from cbf_gym.scenarios.tracks import PedestrianTrack, Recording, read_tracks

__all__ = ["RobotSpec", "HumanSpec", "Scenario", "HumanPath", "LOOP_MODES", "CLIPS", "ROBOT_CLEARANCE_RADIUS",
           "HUMAN_REACH", "HUMAN_START_MARGIN", "ARENA_HALF_SIZE", "TRAIN_SEEDS", "TEST_SEEDS", "MAX_RANDOM_HUMANS",
           "SCENARIO_NAMES", "paper_scenario", "crossing_scenario", "dense_scenario", "make_random_scenario",
           "footprint_distance", "orbit_waypoints", "get_scenario", "ReplayHuman", "ReplayPath", "PedestrianTrack",
           "Recording", "read_tracks"]

_FIXED: dict[str, Callable[[], Scenario]] = {
    "paper": paper_scenario,
    "crossing": crossing_scenario,
    "dense": dense_scenario,
}
#: Names :func:`get_scenario` knows.
SCENARIO_NAMES = (*_FIXED, "random")


def get_scenario(name_or_scenario: str | Scenario, seed: int | None = None, **options: Any) -> Scenario:
    """The scenario named ``name_or_scenario`` (a :class:`Scenario` is returned as is).

    ``"random"`` needs ``seed`` and passes ``options`` (``n_robots``,
    ``n_humans``, ``human_cap``, ``d_min``, ``start_margin``) to
    :func:`make_random_scenario`; the fixed scenarios ignore ``seed`` and take
    no options. Unknown names raise ValueError listing the
    known ones.
    """
    if isinstance(name_or_scenario, Scenario):
        return name_or_scenario
    if name_or_scenario == "random":
        if seed is None:
            raise ValueError("scenario 'random' needs a seed (e.g. one of TRAIN_SEEDS or TEST_SEEDS)")
        return make_random_scenario(seed, **options)
    if name_or_scenario in _FIXED:
        if options:
            raise ValueError(f"scenario {name_or_scenario!r} takes no options, got {sorted(options)}")
        return _FIXED[name_or_scenario]()
    raise ValueError(f"unknown scenario {name_or_scenario!r}; known scenarios: {', '.join(SCENARIO_NAMES)}")
