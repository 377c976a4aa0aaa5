"""``--set SECTION.FIELD=VALUE`` and ``--preset`` (cbf_gym/overrides.py): parsing, validation, the record."""

from __future__ import annotations

import json

import pytest

from agents import make_agent
from cbf_gym.config import NominalConfig, RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.overrides import PRESETS, SECTIONS, Overrides, from_record, parse_overrides, valid_keys


def test_set_round_trips_every_type():
    o = parse_overrides(["world.dt=0.2", "world.max_steps=40", "shield.use_dclf=true", "shield.solver=piqp",
                         "robot.arm_speed_limits_deg=80,80,90,70,120,130,130", "nominal.k_s=2"])
    assert o.apply("world") == WorldConfig(dt=0.2, max_steps=40)
    assert o.apply("shield") == ShieldConfig(use_dclf=True, solver="piqp")
    assert o.apply("robot") == RobotConfig(arm_speed_limits_deg=(80.0, 80.0, 90.0, 70.0, 120.0, 130.0, 130.0))
    assert o.apply("nominal") == NominalConfig(k_s=2.0)
    assert o.apply("dwa") == SECTIONS["dwa"]()  # untouched sections keep their defaults
    record = json.loads(json.dumps(o.record()))  # what summary.json / config.json store
    assert record["preset"] is None and record["overrides"]["world.dt"] == 0.2
    assert from_record(record) == o


def test_a_later_item_wins_and_none_parses_for_optional_fields():
    o = parse_overrides(["world.dt=0.2", "world.dt=0.05"])
    assert o.apply("world").dt == 0.05 and len(o.values) == 1
    assert not parse_overrides([]) and parse_overrides([]).apply("world") == WorldConfig()


def test_overrides_apply_over_a_given_base():
    base = ShieldConfig(use_dclf=True, gamma=0.25)
    assert parse_overrides(["shield.alpha=0.4"]).apply("shield", base) == ShieldConfig(use_dclf=True, gamma=0.25,
                                                                                          alpha=0.4)


@pytest.mark.parametrize("item, message", [
    ("nosuch.dt=0.1", "unknown section 'nosuch'; valid sections: world, robot, shield"),
    ("world.nosuch=1", "unknown field 'nosuch' of world; valid keys: world.dt, world.max_steps"),
    ("world.dt", "expected SECTION.FIELD=VALUE"),
    ("shield.d_min=0.6", "use world.d_min"),
    ("shield.mode=threat", "not a key"),
])
def test_unknown_keys_are_refused_with_the_valid_ones(item, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_overrides([item])


@pytest.mark.parametrize("item, message", [
    ("world.dt=fast", "world.dt='fast': not a valid float"),
    ("world.dt=-0.1", "dt=-0.1: must be > 0"),
    ("world.dt=nan", "world.dt='nan': not a valid float"),
    ("world.max_steps=1.5", "world.max_steps='1.5': not a valid int"),
    ("shield.gamma=1.5", "gamma=1.5: must lie in"),
    ("shield.use_dclf=maybe", "shield.use_dclf='maybe': not a valid bool"),
    ("robot.wheel_radius=0", "wheel_radius=0.0: must be a positive"),
    ("robot.arm_speed_limits_deg=1,2", "arm_speed_limits_deg"),
    ("nominal.k_s=-2", "k_s=-2.0"),
    ("dwa.horizon=0", "horizon=0"),
    ("apf.influence_radius=0", "influence_radius=0.0"),
    ("world.human_speed_scale=0", "human_speed_scale=0.0"),
])
def test_bad_values_are_refused_naming_them(item, message):
    with pytest.raises(ValueError, match=message):
        parse_overrides([item])


def test_every_valid_key_is_a_field_of_its_section():
    import dataclasses

    keys = valid_keys()
    assert "world.d_min" in keys and "shield.gamma" in keys and "shield.d_min" not in keys
    assert "shield.lookahead.route_memory" in keys and "shield.lookahead" not in keys  # a nested config's fields
    for key in keys:
        section, name, *sub = key.split(".")
        fields = {f.name: f for f in dataclasses.fields(SECTIONS[section])}
        assert name in fields
        if sub:
            assert sub == [s.name for s in dataclasses.fields(getattr(SECTIONS[section](), name)) if s.name == sub[0]]


def test_a_nested_config_is_set_through_its_parent_and_checked_by_its_own_dataclass():
    o = parse_overrides(["shield.lookahead.route_memory=false", "shield.lookahead.search_lookahead=8",
                         "shield.gamma=0.4"])
    shield = o.apply("shield")
    assert shield.gamma == 0.4 and not shield.lookahead.route_memory and shield.lookahead.search_lookahead == 8
    assert shield.lookahead.steps == type(shield.lookahead)().steps  # the rest stays the default
    with pytest.raises(ValueError, match="search_lookahead"):
        parse_overrides(["shield.lookahead.search_lookahead=0"])
    with pytest.raises(ValueError, match="unknown field 'lookahead.nope'"):
        parse_overrides(["shield.lookahead.nope=1"])


def test_presets_load_and_are_recorded():
    with pytest.raises(ValueError, match="unknown preset 'nosuch'; known presets: paper-fit"):
        parse_overrides([], "nosuch")
    o = parse_overrides(["shield.alpha=0.3"], "paper-fit")
    assert o.preset == "paper-fit"
    for item in PRESETS["paper-fit"]:
        key, value = item.split("=")
        assert o.as_dict()[key] == float(value)
    assert o.record()["overrides"]["shield.alpha"] == 0.3


def test_agents_are_built_from_the_overrides():
    o = parse_overrides(["shield.gamma=0.45", "nominal.k_s=3", "robot.wheel_radius=0.12", "dwa.horizon=4"])
    for name in ("paper", "paper_d", "proximity"):
        agent = make_agent(name, overrides=o)
        assert agent.shield.config.gamma == 0.45 and agent.shield.config.use_dclf  # over the agent's own base
        assert agent.nominal.k_s == 3.0 and agent.robot.wheel_radius == 0.12
    assert make_agent("paper_d", overrides=o).shield.config.mode == "proximity_static"
    dwa = make_agent("dwa_apf", overrides=o)
    assert dwa.dwa.horizon == 4 and dwa.robot.wheel_radius == 0.12
    assert make_agent("paper", overrides=Overrides()).shield.config == make_agent("paper").shield.config


def test_evaluate_records_the_preset_and_reaches_the_world_and_agents(tmp_path):
    from evaluate import main as evaluate_main

    out = tmp_path / "fit"
    evaluate_main(["--agents", "paper_d", "--seeds", "0", "--max-steps", "3", "--out", str(out), "--no-progress",
                   "--preset", "paper-fit", "--set", "world.d_min=0.65"])
    rows = json.loads((out / "summary.json").read_text())
    assert len(rows) == 2
    for row in rows:
        assert row["preset"] == "paper-fit"
        assert row["overrides"]["world.dt"] == 0.2 and row["overrides"]["world.d_min"] == 0.65
        assert row["seconds_to_goal"] is None or row["seconds_to_goal"] == pytest.approx(0.2 * row["steps_to_goal"])
        assert row["steps"] == 3


def test_evaluate_rejects_a_bad_override(capsys):
    from evaluate import main as evaluate_main

    with pytest.raises(SystemExit):
        evaluate_main(["--set", "world.nosuch=1"])
    assert "valid keys: world.dt" in capsys.readouterr().err


def test_a_world_override_reaches_the_episode():
    from cbf_gym.rollout import run_episode

    rows = run_episode("nominal", "paper", 0, max_steps=2, overrides=parse_overrides(["world.dt=0.05"]))["rows"]
    assert rows[0]["overrides"] == {"world.dt": 0.05}
    assert rows[0]["path_length"] <= 2 * 0.05 * 10.0 * RobotConfig().wheel_radius * 2 + 1e-9  # 2 steps at <= 2 m/s


def test_train_parses_the_overrides_into_its_world_shield_and_record():
    import train
    from cbf_gym.rl.config import env_kwargs, overrides, world_config

    args = train.parse_args(["--max-steps", "50", "--preset", "paper-fit", "--set", "world.max_steps=60",
                             "--set", "shield.gamma=0.4", "--out", "/tmp/unused"])
    world = world_config(args)
    assert world.max_steps == 60 and world.dt == 0.2  # --set wins over the flag
    assert world.truth_range == world.d_min  # training's ground truth: contacts and distances below D_min
    kept = train.parse_args(["--set", "world.truth_range=3.0", "--out", "/tmp/unused"])
    assert world_config(kept).truth_range == 3.0
    assert env_kwargs(args)["robot_config"].wheel_radius == 0.2
    assert overrides(args).section("shield") == {"gamma": 0.4}
    assert overrides(args).record()["preset"] == "paper-fit"
    with pytest.raises(SystemExit):
        train.parse_args(["--set", "shield.nosuch=1"])
