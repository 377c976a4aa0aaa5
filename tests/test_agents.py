"""Every agent finishes an episode of every named scenario; names are checked; evaluate.py writes its outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents import AGENT_NAMES, make_agent
from cbf_gym.scenarios import SCENARIO_NAMES
from evaluate import main as evaluate_main
from cbf_gym.rollout import parse_seeds, run_episode

CLASSICAL = [name for name in AGENT_NAMES if ":" not in name]


@pytest.mark.parametrize("scenario", SCENARIO_NAMES)
@pytest.mark.parametrize("agent", CLASSICAL)
def test_every_agent_finishes_every_scenario(agent, scenario):
    out = run_episode(agent, scenario, seed=10_000 if scenario == "random" else 0, max_steps=12)
    rows = out["rows"]
    assert len(rows) == 2
    for row in rows:
        assert row["steps"] == 12 or row["reached"] or row["collision"]
        assert np.isfinite(row["min_distance"])


def test_unknown_agent_lists_known_names():
    with pytest.raises(ValueError, match="dwa_apf"):
        make_agent("bogus")


def test_a_trained_model_runs_through_the_shield_named_after_at():
    from shields import shield_config

    through = make_agent("ppo_reach@threat", robot_index=1)
    assert through.name == "ppo_reach@threat" and through.robot_index == 1
    assert through.shield is not None and through.shield.config == shield_config("threat")
    assert make_agent("ppo_reach_shielded@none").shield is None
    assert make_agent("ppo_reach_shielded").shield is not None  # the shield it was trained with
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
            "violation_steps", "collision", "intervention_rate", "qp_infeasible_steps", "step_time_ms_median"}
    for row in rows:
        assert keys <= set(row)
    table = (out / "summary.md").read_text()
    assert "| paper | 0 |" in table and "| nominal | 1 |" in table
    for name in ("distances_robot_0.png", "distances_robot_1.png", "goal_distance.png"):
        assert (out / name).stat().st_size > 1000
    with pytest.raises(ValueError, match="paper"):
        evaluate_main(["--scenario", "nope", "--out", str(out), "--no-progress"])
