"""Every agent finishes an episode of every named scenario; names are checked; each DCBF agent names its shield
settings; evaluate.py writes its outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dataclasses import fields, replace

from agents import AGENT_NAMES, make_agent
from cbf_gym.config import ShieldConfig
from cbf_gym.modes import SHIELD_MODES
from cbf_gym.overrides import parse_overrides
from cbf_gym.scenarios import SCENARIO_NAMES
from cbf_gym.shield import shield_config
from evaluate import main as evaluate_main
from cbf_gym.rollout import parse_seeds, run_episode

#: The agents by name (not a mode's name, a pattern or a model), each on every scenario; the agents named after
#: a mode and two ``@`` agents on one.
NAMED = [name for name in AGENT_NAMES if ":" not in name and "<" not in name and name not in SHIELD_MODES]
ONE_SCENARIO = [m for m in SHIELD_MODES if m not in NAMED] + ["chase@default", "nominal@threat"]


@pytest.fixture(scope="module")
def tracks(tmp_path_factory) -> list[str]:
    """A recording for scenario ``replay``: 20 s of 12 pedestrians crossing a 12 m scene on lanes 0.5 m apart,
    both ways, 1.6 s apart (built here: the tests need no recorded data)."""
    rows = []
    for k in range(12):
        y, sign, first = 0.5 * (k - 5.5), (1 if k % 2 else -1), 4 * k
        rows += [(10 * (first + n), k, sign * (-6.0 + 0.4 * n), y) for n in range(31)]
    path = tmp_path_factory.mktemp("tracks") / "lanes.txt"
    path.write_text("".join(f"{f}\t{i}\t{x:.2f}\t{y:.2f}\n" for f, i, x, y in rows))
    return [str(path)]


def _finishes(agent: str, scenario: str, tracks: list[str] | None = None) -> None:
    out = run_episode(agent, scenario, seed=10_000 if scenario == "random" else 0, max_steps=12,
                      env_kwargs={"tracks": tracks} if scenario == "replay" else None)
    rows = out["rows"]
    assert len(rows) == 2
    for row in rows:
        assert row["steps"] == 12 or row["reached"] or row["collision"]
        assert np.isfinite(row["min_distance"])


@pytest.mark.parametrize("scenario", SCENARIO_NAMES)
@pytest.mark.parametrize("agent", NAMED)
def test_every_agent_finishes_every_scenario(agent, scenario, tracks):
    _finishes(agent, scenario, tracks)


@pytest.mark.parametrize("agent", ONE_SCENARIO)
def test_every_mode_agent_and_shielded_agent_finishes_an_episode(agent):
    _finishes(agent, "dense")


def test_evaluate_s_default_agents_keep_their_names():
    for name in ("paper", "paper_d", "ours", "reactive", "proximity", "dwa_apf"):
        assert name in AGENT_NAMES and make_agent(name).name == name


# (mode, passive rows) each DCBF agent names, written out here as the paper and docs/safety.md define them.
SETTINGS = {"paper": ("threat", False), "paper_d": ("proximity_static", False), "proximity": ("proximity", False),
            "reactive": ("per_body_margin", True), "blend": ("blend", False), "all": ("all", False)}


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_each_dcbf_agent_names_its_settings(name):
    config = make_agent(name).shield.config
    assert (config.mode, config.passive, config.use_dclf) == (*SETTINGS[name], True)


def test_ours_is_the_default_shield_plus_the_dclf_row_and_nothing_else():
    ours, default = make_agent("ours").shield.config, shield_config("default")
    differ = {f.name for f in fields(ShieldConfig) if getattr(ours, f.name) != getattr(default, f.name)}
    assert differ == {"use_dclf"} and ours.use_dclf and not default.use_dclf
    assert ours.passive and ours.mode == default.mode == shield_config().mode


@pytest.mark.parametrize("mode", SHIELD_MODES)
def test_an_agent_named_after_a_mode_is_the_nominal_controller_through_it(mode):
    config = make_agent(mode).shield.config
    assert (config.mode, config.passive, config.use_dclf) == (mode, False, True)


def test_overrides_apply_on_top_of_each_agent_s_own_settings():
    ov = parse_overrides(["shield.gamma=0.7", "shield.passive=true"])
    for name in ("paper", "ours", "reactive"):
        own = make_agent(name).shield.config
        assert make_agent(name, overrides=ov).shield.config == replace(own, gamma=0.7, passive=True)
    through = make_agent("chase@threat", overrides=ov).shield.config  # the shield of @ too
    assert through == replace(shield_config("threat"), gamma=0.7, passive=True)


def test_dcbf_agents_hand_their_predictor_to_the_shield_only_when_given(monkeypatch):
    import agents.classical
    import agents.shielded

    seen = []

    class RecordingShield:
        def __init__(self, config=None, robot=None, world=None, **kwargs):
            seen.append(kwargs)
            self.config = config

    monkeypatch.setattr(agents.classical, "Shield", RecordingShield)
    monkeypatch.setattr(agents.shielded, "Shield", RecordingShield)
    predictor = object()
    make_agent("ours")
    make_agent("ours", predictor=predictor)
    make_agent("chase@default", predictor=predictor)
    assert seen[0] == {} and seen[1]["predictor"] is predictor and seen[2]["predictor"] is predictor
    with pytest.raises(ValueError, match="chase@default"):  # an unshielded agent has no shield to give it to
        make_agent("chase", predictor=predictor)


def test_unknown_agent_lists_known_names():
    with pytest.raises(ValueError, match="dwa_apf"):
        make_agent("bogus")


def test_a_trained_model_runs_through_the_shield_named_after_at():
    through = make_agent("ppo_reach@threat", robot_index=1)
    assert through.name == "ppo_reach@threat" and through.robot_index == 1 == through.policy.robot_index
    assert through.shield is not None and through.shield.config == shield_config("threat")
    assert make_agent("ppo_reach@default").shield.config == shield_config("default")
    assert make_agent("ppo_reach_shielded@none").shield is None
    trained = make_agent("ppo_reach_shielded")  # the shield it was trained with (its config.json: threat)
    assert trained.shield.config == shield_config("threat") and not hasattr(trained.policy, "shield")
    for bad, message in (("ppo_reach@nosuch", "unknown shield 'nosuch'"), ("paper@threat", "has its own QP"),
                         ("nosuch@threat", "unknown agent 'nosuch'")):
        with pytest.raises(ValueError, match=message):
            make_agent(bad)


def test_missing_model_names_the_path(tmp_path):
    path = tmp_path / "missing.zip"
    with pytest.raises(ValueError, match="missing.zip"):
        make_agent(f"sb3:{path}")


def test_parse_seeds():
    assert parse_seeds("0") == [0]
    assert parse_seeds("0,3") == [0, 3]
    assert parse_seeds("2-4") == [2, 3, 4]
    assert parse_seeds("test:3") == [10_000, 10_001, 10_002]
    with pytest.raises(ValueError):
        parse_seeds("dev:3")


def test_evaluate_writes_well_formed_outputs(tmp_path):
    out = tmp_path / "eval"
    evaluate_main(["--agents", "paper,nominal", "--seeds", "0", "--max-steps", "15", "--out", str(out),
                   "--no-progress"])
    rows = json.loads((out / "summary.json").read_text())
    assert len(rows) == 4
    keys = {"agent", "scenario", "seed", "robot", "reached", "steps_to_goal", "min_distance", "min_distance_truth",
            "violation_steps", "collision", "intervention_rate", "qp_infeasible_steps", "step_time_ms_median",
            "intimate_share", "personal_share", "social_share", "danger_share", "path_length_ratio",
            "path_irregularity", "jerk", "violation_steps_truth", "humans_seen", "suppressed_entries"}
    for row in rows:
        assert keys <= set(row)
    table = (out / "summary.md").read_text()
    assert "| paper | 0 |" in table and "| nominal | 1 |" in table and "How the robots treat people" in table
    for name in ("distances_robot_0.png", "distances_robot_1.png", "goal_distance.png"):
        assert (out / name).stat().st_size > 1000
    with pytest.raises(SystemExit):  # one line "evaluate.py: error: ..." naming the known ones (test_evaluate_args.py)
        evaluate_main(["--scenario", "nope", "--out", str(out), "--no-progress"])
