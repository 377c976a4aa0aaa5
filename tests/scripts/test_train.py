"""train.py: tiny training runs of every algorithm with the shield on and off, parameter sharing, the shield audit."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import train  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from agents import make_agent  # noqa: E402
from cbf_gym.rl.callbacks import HumanCurriculum  # noqa: E402
from cbf_gym.rl.vec_env import SharedPolicyVecEnv  # noqa: E402
from cbf_gym.rollout import run_episode  # noqa: E402
from cbf_gym.config import WorldConfig  # noqa: E402
from cbf_gym.core.qp import QP_STATUSES, check_solution  # noqa: E402
from cbf_gym.shield.filter import SafetyFilter  # noqa: E402
from cbf_gym.scenarios import RobotSpec, Scenario, paper_scenario  # noqa: E402

TINY = ["--timesteps", "64", "--n-steps", "32", "--batch-size", "32", "--learning-starts", "16", "--net", "16",
        "--max-steps", "20", "--n-envs", "1", "--eval-freq", "0", "--no-progress"]


def _train(tmp_path, *flags: str, callbacks=None) -> tuple[dict, str]:
    out = str(tmp_path / "run")
    config = train.main([*TINY, *flags, "--out", out], callbacks=callbacks)
    return config, out


class InfoRecorder(BaseCallback):
    """Every training step's info (of every VecEnv slot)."""

    def __init__(self) -> None:
        super().__init__()
        self.infos: list[dict] = []

    def _on_step(self) -> bool:
        self.infos.extend(self.locals["infos"])
        return True


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_unshielded_training_saves_a_loadable_model(tmp_path, algo):
    config, out = _train(tmp_path, "--algo", algo, "--shield", "none", "--co-agent", "none")
    assert config["env_steps"] >= 64 and config["algo"] == algo
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["shield"] == "none" and saved["steps_per_second"] > 0
    assert (tmp_path / "run" / "monitor" / "0.monitor.csv").is_file()
    agent = make_agent(f"sb3:{out}/model.zip")
    assert agent.shield is None
    rows = run_episode(f"sb3:{out}/model.zip", "random", 10_000, max_steps=5)["rows"]
    assert len(rows) == 2 and all(r["seed"] == 10_000 for r in rows)
    with pytest.raises(ValueError, match="model.zip"):  # an observation of another env layout
        agent.act(np.zeros(10, np.float32), {})
    (tmp_path / "run" / "obs_norm.npz").unlink()
    with pytest.raises(ValueError, match="obs_norm.npz"):
        make_agent(f"sb3:{out}/model.zip")


class RecordingFilter(SafetyFilter):
    """The shield's filter, keeping every step's result and its DCBF rows."""

    log: list = []

    def _barrier(self, *args):
        self._rows = super()._barrier(*args)
        return self._rows

    def __call__(self, *args, **kwargs):
        self._rows = None
        result = super().__call__(*args, **kwargs)
        RecordingFilter.log.append((result, self._rows))
        return result


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_shielded_training_applies_only_safe_actions(tmp_path, monkeypatch, algo):
    import cbf_gym.shield.step

    RecordingFilter.log = []
    monkeypatch.setattr(cbf_gym.shield.step, "SafetyFilter", RecordingFilter)
    recorder = InfoRecorder()
    # the dense scenario (8 humans) and a random early policy: the shield has work to do
    config, out = _train(tmp_path, "--algo", algo, "--shield", "threat", "--scenario", "dense", "--co-agent", "none",
                         "--max-steps", "40", callbacks=[recorder])
    infos, log = recorder.infos, RecordingFilter.log
    assert len(infos) == len(log) == config["env_steps"]
    assert sum(r.intervened for r, _ in log) > 0
    for info, (result, rows) in zip(infos, log):
        status = info["shield"]["status"]
        assert status in QP_STATUSES and status == result.status
        applied = info["applied_action"]  # what the world applied (its snapshot's robot velocity)
        np.testing.assert_allclose(applied, info["safe_action"], atol=1e-6)
        np.testing.assert_allclose(info["safe_action"], result.action)
        if status == "ok" and rows is not None:
            assert np.max(rows.G @ applied - rows.h) <= 1e-6
            assert check_solution(result.qp, rows, tol=1e-9) == 0.0
    audit = config["shield_audit"]
    assert audit["unsafe_applied"] == 0 and audit["steps"] == len(infos)
    assert sum(audit["status"].values()) == len(infos)
    agent = make_agent(f"sb3:{out}")  # a folder holding model.zip
    assert agent.shield is not None and agent.shield.config.mode == "threat"
    rows = run_episode(f"sb3:{out}/model.zip", "random", 10_001, max_steps=5)["rows"]
    assert len(rows) == 2


def test_multi_agent_training(tmp_path):
    """Through the product's shield, named as train.py records it; the model evaluates through the same."""
    from cbf_gym.shield import shield_config

    config, out = _train(tmp_path, "--algo", "ppo", "--shield", "default", "--multi-agent", "--eval-freq", "32",
                         "--eval-episodes", "2", "--max-steps", "10")
    assert config["multi_agent"] and config["shield_audit"]["unsafe_applied"] == 0
    assert config["shield"] == json.loads((tmp_path / "run" / "config.json").read_text())["shield"] == "default"
    assert make_agent(f"sb3:{out}").shield.config == shield_config("default")
    assert (tmp_path / "run" / "evaluations.npz").is_file()
    assert (tmp_path / "run" / "learning_curve.png").is_file()
    rows = run_episode(f"sb3:{out}/model.zip", "paper", 0, max_steps=3)["rows"]
    assert len(rows) == 2


def _one_robot_at_its_target() -> Scenario:
    """The paper's scenario, robot 0's target moved to where its end effector starts (it succeeds at once)."""
    from envs.mobile_cbf_v0 import parallel_env

    scenario = paper_scenario()
    env = parallel_env(scenario=scenario)
    _, infos = env.reset(seed=0)
    ee = infos["robot_0"]["world"].robots[0].ee_pose[:3, 3]
    env.close()
    robots = (RobotSpec(scenario.robots[0].start, (0.0, 0.0, 0.0, *ee)), scenario.robots[1])
    return Scenario("robot-0-done", robots, scenario.humans)


def test_shared_policy_vec_env_meets_sb3_expectations():
    """Shapes, dones, terminal observations, black death and the second ``done`` that closes it."""
    from envs.mobile_cbf_v0 import parallel_env

    scenario = _one_robot_at_its_target()
    make = functools.partial(parallel_env, scenario=scenario, world_config=WorldConfig(max_steps=5))
    venv = SharedPolicyVecEnv([make, make])
    assert venv.num_envs == 4 and venv.action_space.shape == (11,)
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (4,) + venv.observation_space.shape and obs.dtype == np.float32
    assert venv.get_attr("render_mode") == [None] * 4
    zero = np.zeros((4, 11), np.float32)
    obs, rewards, dones, infos = venv.step(zero)
    assert obs.shape == (4, 459) and rewards.shape == (4,) and dones.dtype == bool and len(infos) == 4
    # robot 0 of each env reached its target: done once, its episode reported, black death from now on
    np.testing.assert_array_equal(dones, [True, False, True, False])
    for s in (0, 2):
        assert infos[s]["is_success"] and infos[s]["episode"]["l"] == 1 and not infos[s]["TimeLimit.truncated"]
        assert infos[s]["terminal_observation"].shape == (459,)
        np.testing.assert_array_equal(obs[s], 0.0)
    for _ in range(3):
        obs, rewards, dones, infos = venv.step(zero)
        assert not dones.any() and rewards[0] == rewards[2] == 0.0
        np.testing.assert_array_equal(obs[[0, 2]], 0.0)
    obs, rewards, dones, infos = venv.step(zero)  # max_steps: robot 1 truncated, every env restarts
    assert dones.all()
    for s in (1, 3):
        assert infos[s]["TimeLimit.truncated"] and not infos[s]["is_success"] and infos[s]["episode"]["l"] == 5
    for s in (0, 2):  # the black-death pseudo-episode ends without statistics
        assert "episode" not in infos[s] and "is_success" not in infos[s]
        np.testing.assert_array_equal(infos[s]["terminal_observation"], 0.0)
    assert np.all(np.abs(obs).sum(axis=1) > 0)  # fresh episodes
    from stable_baselines3.common.monitor import Monitor

    assert venv.env_is_wrapped(Monitor) == [True] * 4  # episodes are counted by info["episode"], as with Monitor
    venv.close()


@pytest.mark.parametrize("residual", ["0", "0.5"])
def test_single_agent_pipeline_passes_sb3_check_env(tmp_path, residual):
    from stable_baselines3.common.env_checker import check_env

    args = train.parse_args([*TINY, "--co-agent", "none", "--residual", residual, "--out", str(tmp_path)])
    env = train.make_env(args, [0, 1], None)()
    assert env.action_space.low.min() == -1.0 and env.action_space.high.max() == 1.0
    check_env(env, warn=False)
    env.close()


@pytest.mark.parametrize("flag, value, known", [("--algo", "dqn", "ppo, sac"), ("--shield", "cbf", "threat"),
                                                ("--scenario", "maze", "paper")])
def test_unknown_names_fail_listing_the_known_ones(capsys, flag, value, known):
    with pytest.raises(SystemExit):
        train.parse_args([flag, value])
    err = capsys.readouterr().err
    assert value in err and known in err


def test_default_shield_is_the_products_default_shield(capsys):
    from cbf_gym.shield import SHIELD_NAMES

    assert train.parse_args([]).shield == "default"
    with pytest.raises(SystemExit):
        train.parse_args(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "(default: default)" in help_text and ", ".join(SHIELD_NAMES) in help_text


def test_committed_models_act_by_name():
    """Every ``models/<name>/model.zip`` loads by name and acts on a real observation (through its shield)."""
    from agents.sb3_agent import MODEL_NAMES
    from envs.mobile_cbf_v0 import parallel_env

    if not MODEL_NAMES:
        pytest.skip("no committed models")
    env = parallel_env(scenario="paper", world_config=WorldConfig(max_steps=5))
    obs, infos = env.reset(seed=0)
    for name in MODEL_NAMES:
        agent = make_agent(name, robot_index=1)
        action = agent.act(obs["robot_1"], infos["robot_1"])
        assert action.shape == (11,) and np.all(np.isfinite(action))
        assert np.all(np.abs(action) <= env.robot_config.action_limits + 1e-9)  # the world's limits
        assert (agent.shield is None) == (agent.policy.config["shield"] == "none")
    env.close()


def test_bad_model_files_name_the_path(tmp_path):
    missing = tmp_path / "nothing" / "model.zip"
    with pytest.raises(ValueError, match=str(missing)):
        make_agent(f"sb3:{missing}")
    corrupt = tmp_path / "corrupt" / "model.zip"
    corrupt.parent.mkdir()
    corrupt.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=str(corrupt)):
        make_agent(f"sb3:{corrupt}")
    unknown = tmp_path / "weird"
    unknown.mkdir()
    (unknown / "model.zip").write_bytes(b"x")
    (unknown / "config.json").write_text(json.dumps({"algo": "dqn"}))
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'"):
        make_agent(f"sb3:{unknown}/model.zip")


# ---------------------------------------------------------------------------------------------- residual policies
def test_residual_controller_adds_a_bounded_correction_to_the_nominal_action():
    from cbf_gym.rl.residual import ResidualController

    ctrl = ResidualController(0.5)
    lim = ctrl.limits
    nominal = np.linspace(-1.0, 1.0, lim.size) * lim
    np.testing.assert_array_equal(ctrl.action(nominal, np.zeros(lim.size)), nominal)
    faded = ResidualController(0.5, fade=0.4)  # the correction fades to zero at the target
    np.testing.assert_array_equal(faded.action(nominal, np.ones(lim.size), goal_distance=0.0), nominal)
    np.testing.assert_allclose(faded.action(nominal, np.full(lim.size, 0.4), goal_distance=0.1),
                               np.clip(nominal + 0.25 * 0.2 * lim, -lim, lim))
    np.testing.assert_allclose(faded.action(nominal, np.full(lim.size, 0.4), goal_distance=3.0),
                               ctrl.action(nominal, np.full(lim.size, 0.4)))
    with pytest.raises(ValueError, match="fade"):
        ResidualController(0.5, fade=-1.0)
    a = np.full(lim.size, 0.4)
    np.testing.assert_allclose(ctrl.action(nominal, a), np.clip(nominal + 0.2 * lim, -lim, lim))
    np.testing.assert_allclose(ctrl.action(nominal, np.full(lim.size, 7.0)),  # the policy's action is clipped first
                               np.clip(nominal + 0.5 * lim, -lim, lim))
    assert np.isnan(ctrl.action(nominal, np.full(lim.size, np.nan))).all()  # passed on for the shield to flag
    with pytest.raises(ValueError, match="shape"):
        ctrl.action(nominal, np.zeros(3))
    obs = ctrl.observation(np.ones(4, np.float32), nominal)
    assert obs.dtype == np.float32 and obs.shape == (4 + lim.size,)
    np.testing.assert_allclose(obs[4:], nominal / lim, rtol=1e-6)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="residual scale"):
            ResidualController(bad)


def test_bad_residual_flag_fails_at_once(capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--residual", "-0.5"])
    assert "--residual" in capsys.readouterr().err


@pytest.mark.parametrize("algo, flags", [("ppo", ("--shield", "none", "--co-agent", "none")),
                                         ("sac", ("--shield", "threat", "--co-agent", "none")),
                                         ("ppo", ("--shield", "threat", "--multi-agent"))])
def test_residual_training_runs_and_its_zero_policy_is_the_nominal_controller(tmp_path, algo, flags):
    from agents.sb3_agent import load_model

    config, out = _train(tmp_path, "--algo", algo, "--residual", "0.5", *flags)
    assert config["residual"] == 0.5 and config["observation_shape"] == [459 + 11]
    if "--shield" in flags and "threat" in flags:
        assert config["shield_audit"]["unsafe_applied"] == 0
    agent = make_agent(f"sb3:{out}")
    assert agent.policy.residual is not None and agent.policy.residual.scale == 0.5
    # With the policy's action forced to zero, the residual agent is the nominal controller, step for step
    # (unshielded: compared with the nominal agent itself).
    model, _, _ = load_model(f"{out}/model.zip")
    model.predict = lambda obs, deterministic=True: (np.zeros(11, np.float32), None)
    if agent.shield is None:
        ours = run_episode(f"sb3:{out}/model.zip", "paper", 0, max_steps=40)["rows"]
        ref = run_episode("nominal", "paper", 0, max_steps=40)["rows"]
        for a, b in zip(ours, ref):
            assert a["final_goal_distance"] == b["final_goal_distance"] and a["path_length"] == b["path_length"]
    else:
        rows = run_episode(f"sb3:{out}/model.zip", "paper", 0, max_steps=5)["rows"]
        assert len(rows) == 2


def test_checkpoints_load_like_a_finished_model(tmp_path):
    """A run stopped after a checkpoint leaves model, statistics and config that evaluate.py can use."""
    seen = []

    class AfterCheckpoint(BaseCallback):
        def _on_step(self) -> bool:
            path = tmp_path / "run" / "config.json"
            if self.model.num_timesteps == 48 and path.is_file():
                seen.append(json.loads(path.read_text()))
                agent = make_agent(f"sb3:{tmp_path / 'run'}")
                assert agent.policy.residual is not None
            return True

    config, out = _train(tmp_path, "--algo", "ppo", "--shield", "none", "--co-agent", "none", "--residual", "0.5",
                         "--checkpoint-freq", "32", callbacks=[AfterCheckpoint()])
    assert len(seen) == 1 and seen[0]["checkpoint"] and 32 <= seen[0]["env_steps"] < 48
    assert not config["checkpoint"] and config["env_steps"] >= 64


def test_threat_features_match_a_pair_by_pair_computation():
    """Closest pair per object by brute force over every (robot segment, obstacle segment) pair."""
    from cbf_gym.core.geometry import segment_distance
    from cbf_gym.core.kinematics import SEGMENT_ENDPOINTS, SEGMENT_OBJECT
    from cbf_gym.rl.residual import threat_features
    from envs.mobile_cbf_v0 import parallel_env

    env = parallel_env(scenario="dense")
    obs, infos = env.reset(seed=0)
    for _ in range(15):
        obs, _, _, _, infos = env.step({a: np.zeros(11) for a in env.agents})
    world = infos["robot_0"]["world"]
    state = world.robots[0]
    nu = np.linspace(-1.0, 1.0, 11)  # any reference velocity
    from cbf_gym.shield import Shield

    feats = threat_features(Shield(), world, 0, nu).reshape(4, 6)
    obstacles = world.obstacles(0, include_robots=True)
    kp, kv = state.keypoints, state.keypoint_jacobians @ nu
    yaw = state.q[2]
    for obj in range(4):
        best = None
        for seg in np.flatnonzero(SEGMENT_OBJECT == obj):
            a, b = kp[SEGMENT_ENDPOINTS[seg, 0]], kp[SEGMENT_ENDPOINTS[seg, 1]]
            for n in range(obstacles.size):
                r = segment_distance(a, b, obstacles.c[n], obstacles.d[n])
                if best is None or float(r.distance) < best[0]:
                    best = (float(r.distance), seg, n, r)
        d, seg, n, r = best
        normal = (np.asarray(r.p) - np.asarray(r.q)) / d
        s_ = float(r.s)
        v_r = (1 - s_) * kv[SEGMENT_ENDPOINTS[seg, 0]] + s_ * kv[SEGMENT_ENDPOINTS[seg, 1]]
        v_h = obstacles.velocity_at(np.array([n]), np.array([float(r.t)]))[0]
        rot = np.array([[np.cos(yaw), np.sin(yaw), 0], [-np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        np.testing.assert_allclose(feats[obj, 0], min(d, 5.0), atol=1e-9)
        np.testing.assert_allclose(feats[obj, 1:4], rot @ normal, atol=1e-5)
        np.testing.assert_allclose(feats[obj, 4], normal @ (v_r - v_h), atol=1e-5)
        assert feats[obj, 5] >= 0
    env.close()


def test_threat_features_need_the_residual(capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--threat-features"])
    assert "--threat-features needs --residual" in capsys.readouterr().err


def test_residual_training_with_threat_features(tmp_path):
    config, out = _train(tmp_path, "--algo", "ppo", "--shield", "none", "--multi-agent", "--residual", "1",
                         "--threat-features")
    assert config["observation_shape"] == [459 + 11 + 24]
    rows = run_episode(f"sb3:{out}/model.zip", "paper", 0, max_steps=5)["rows"]
    assert len(rows) == 2


def test_sac_with_state_dependent_exploration_starts_near_its_mean(tmp_path):
    config, out = _train(tmp_path, "--algo", "sac", "--shield", "none", "--co-agent", "none", "--residual", "1",
                         "--use-sde", "--log-std-init", "-3", "--sac-ent-coef", "auto_0.1")
    from agents.sb3_agent import load_model

    model, _, _ = load_model(f"{out}/model.zip")
    assert model.use_sde and config["sac_ent_coef"] == "auto_0.1"
    rows = run_episode(f"sb3:{out}/model.zip", "paper", 0, max_steps=5)["rows"]
    assert len(rows) == 2


@pytest.mark.parametrize("value", ["zero", "-1", "auto_x", "auto_-2"])
def test_bad_sac_entropy_coefficient_fails_at_once(capsys, value):
    with pytest.raises(SystemExit):
        train.parse_args(["--sac-ent-coef", value])
    assert "--sac-ent-coef" in capsys.readouterr().err


class HumanCounter(BaseCallback):
    """At every step, the curriculum's cap and the number of humans in each training world."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[int, int | None, int]] = []

    def _on_step(self) -> bool:
        env = self.training_env.venv if hasattr(self.training_env, "venv") else self.training_env
        worlds = (env.get_attr("world") if isinstance(env, SharedPolicyVecEnv)
                  else [p.world for p in env.get_attr("parallel")])
        caps = (env.get_attr("human_cap") if isinstance(env, SharedPolicyVecEnv)
                else [p.human_cap for p in env.get_attr("parallel")])
        for world, cap in zip(worlds, caps):
            self.seen.append((self.model.num_timesteps, cap, len(world.scenario.humans)))
        return True


@pytest.mark.parametrize("flags", [[], ["--multi-agent"]], ids=["single", "multi-agent"])
def test_human_curriculum_caps_the_training_humans(tmp_path, flags):
    counter = HumanCounter()
    _train(tmp_path, "--algo", "ppo", "--shield", "none", "--co-agent", "none", "--human-curriculum", "20,52",
           "--obs-stats-steps", "40", "--timesteps", "96", "--max-steps", "3", *flags, callbacks=[counter])
    curriculum = HumanCurriculum(20, 52)
    for t, cap, humans in counter.seen:
        assert cap == curriculum.cap_at(t)
        if cap is not None:  # caps only grow, so a world reset under an earlier cap has no more humans
            assert humans <= cap
    assert counter.seen[0][1] == 0 and counter.seen[0][2] == 0  # no humans at first
    assert {cap for _, cap, _ in counter.seen} == {0, *range(1, 9), None}  # every stage, in one run
    assert [HumanCurriculum(10, 90).cap_at(t) for t in (0, 9, 10, 19, 20, 79, 80, 89, 90)] == \
        [0, 0, 1, 1, 2, 7, 8, 8, None]


def test_bad_human_curriculum_fails_at_once(capsys):
    for flags, message in ((["--human-curriculum=-1,5"], "0 <= START < END"),
                           (["--human-curriculum", "50,20"], "0 <= START < END"),
                           (["--human-curriculum", "1000"], "START,END"),
                           (["--human-curriculum", "10,20", "--scenario", "paper"], "needs --scenario random")):
        with pytest.raises(SystemExit):
            train.parse_args(flags)
        assert message in capsys.readouterr().err


def test_curriculum_fits_fixed_observation_statistics_on_the_whole_distribution(tmp_path):
    flags = ["--algo", "ppo", "--shield", "none", "--multi-agent", "--human-curriculum", "1000,2000",
             "--obs-stats-steps", "600"]
    _, out = _train(tmp_path, *flags)
    saved = np.load(f"{out}/obs_norm.npz")
    fitted = train.fit_observation_statistics(train.parse_args([*TINY, *flags]), 600)
    np.testing.assert_array_equal(saved["mean"], fitted.mean)  # training (all of it without humans) left them
    np.testing.assert_array_equal(saved["var"], fitted.var)
    # layout (envs/mobile_cbf_v0.py): own 29 values, the other robot 10, then human slot 0 (presence, keypoints)
    assert saved["var"][39] > 0 and saved["var"][40:52].min() > 0  # humans seen, though training had none
    lines = (tmp_path / "run" / "monitor" / "0.monitor.csv").read_text().splitlines()[2:]
    assert all(float(line.split(",")[1]) <= 20 for line in lines)  # no fitting episode in the monitor


class ObservationRecorder(BaseCallback):
    """Every observation the policy got, and the number of humans in each training world."""

    def __init__(self) -> None:
        super().__init__()
        self.obs: list[np.ndarray] = []
        self.humans: list[int] = []

    def _on_step(self) -> bool:
        self.obs.append(np.array(self.locals["new_obs"]))
        env = self.training_env.venv if hasattr(self.training_env, "venv") else self.training_env
        worlds = (env.get_attr("world") if isinstance(env, SharedPolicyVecEnv)
                  else [p.world for p in env.get_attr("parallel")])
        self.humans.extend(len(w.scenario.humans) for w in worlds)
        return True


@pytest.mark.parametrize("flags", [[], ["--multi-agent"]], ids=["single", "multi-agent"])
def test_a_policy_blind_to_the_humans_never_sees_them(tmp_path, flags):
    from envs.mobile_cbf_v0 import DISTANCE_CAP

    recorder = ObservationRecorder()
    _, out = _train(tmp_path, "--algo", "ppo", "--shield", "threat", "--co-agent", "none", "--no-observe-humans",
                    "--no-normalize-obs", *flags, callbacks=[recorder])
    obs = np.concatenate(recorder.obs)
    assert min(recorder.humans) > 0  # the worlds had humans
    assert not obs[:, 39:39 + 52 * 8].any() and (obs[:, -4:] == DISTANCE_CAP).all()
    agent = make_agent(f"sb3:{out}/model.zip")
    assert agent.policy.config["observe_humans"] is False
    from envs.mobile_cbf_v0 import hide_humans, parallel_env

    world_env = parallel_env(scenario="random", scenario_seeds=[10_003])
    try:
        seen, infos = world_env.reset(seed=0)
        info = infos["robot_0"]
        hidden = hide_humans(seen["robot_0"], 2)
        np.testing.assert_array_equal(agent.act(seen["robot_0"], info), agent.act(hidden, info))
    finally:
        world_env.close()


def test_human_cap_limits_the_training_humans(tmp_path):
    recorder = ObservationRecorder()
    _train(tmp_path, "--algo", "ppo", "--shield", "none", "--multi-agent", "--human-cap", "1", "--obs-stats-steps",
           "40", callbacks=[recorder])
    assert set(recorder.humans) == {1}  # every train seed 0-39 has at least one human
    for flags, message in ((["--human-cap", "-1"], "must be >= 0"),
                           (["--human-cap", "1", "--human-curriculum", "1,2"], "give one"),
                           (["--human-cap", "0", "--scenario", "paper"], "needs --scenario random"),
                           (["--no-observe-humans", "--residual", "1", "--threat-features"], "contradicts")):
        with pytest.raises(SystemExit):
            train.parse_args(flags)


def test_init_model_starts_from_the_weights_and_statistics(tmp_path):
    _, out = _train(tmp_path, "--algo", "ppo", "--shield", "none", "--co-agent", "none")
    second = str(tmp_path / "again")
    train.main([*TINY, "--algo", "ppo", "--shield", "threat", "--co-agent", "none", "--init-model", out,
                "--learning-rate", "0", "--out", second])
    from stable_baselines3 import PPO

    a, b = PPO.load(f"{out}/model.zip").policy.state_dict(), PPO.load(f"{second}/model.zip").policy.state_dict()
    for name in a:  # learning rate 0: the weights it started from
        np.testing.assert_array_equal(a[name].numpy(), b[name].numpy())
    stats_a, stats_b = np.load(f"{out}/obs_norm.npz"), np.load(f"{second}/obs_norm.npz")
    np.testing.assert_allclose(stats_b["mean"], stats_a["mean"], atol=0.05 * np.sqrt(stats_a["var"]).max() + 1e-6)
    with pytest.raises(SystemExit):
        train.parse_args(["--init-model", str(tmp_path / "missing.zip")])
    with pytest.raises(ValueError, match="--init-model"):  # another net
        train.main([*TINY, "--algo", "ppo", "--shield", "none", "--co-agent", "none", "--init-model", out,
                    "--net", "8", "--out", str(tmp_path / "other")])


def test_a_trained_model_loads_through_sb3_agent_with_its_statistics(tmp_path):
    """A few hundred steps of train.py, then SB3Agent: the saved observation statistics normalise its input
    (computed here from obs_norm.npz by hand), and the shield's rates reach the CSV and TensorBoard logs."""
    import csv

    from agents.sb3_agent import SB3Agent
    from cbf_gym.config import RobotConfig
    from envs.mobile_cbf_v0 import parallel_env

    _, out = _train(tmp_path, "--algo", "ppo", "--shield", "threat", "--co-agent", "none", "--timesteps", "320",
                    "--n-steps", "64", "--batch-size", "64")
    stats = np.load(f"{out}/obs_norm.npz")
    assert np.abs(stats["mean"]).max() > 0 and stats["var"].min() > 0  # fitted during training, not the prior
    agent = SB3Agent(out)  # the policy alone: no shield
    env = parallel_env(scenario="paper", world_config=WorldConfig(max_steps=5))
    try:
        obs, infos = env.reset(seed=0)
        normalised = np.clip((obs["robot_0"] - stats["mean"]) / np.sqrt(stats["var"] + float(stats["epsilon"])),
                             -float(stats["clip"]), float(stats["clip"])).astype(np.float32)
        action, _ = agent.model.predict(normalised, deterministic=True)
        np.testing.assert_allclose(agent.act(obs["robot_0"], infos["robot_0"]),
                                   np.clip(action, -1, 1) * RobotConfig().action_limits, rtol=1e-5, atol=1e-6)
    finally:
        env.close()
    with open(f"{out}/progress.csv") as f:
        header = next(csv.reader(f))
    assert {"shield/intervention_rate", "shield/relaxed_rate", "shield/cost_rate"} <= set(header)
    assert list((tmp_path / "run" / "tensorboard").rglob("events.out.tfevents.*"))


def test_behaviour_cloning_warm_start_on_the_egocentric_layout(tmp_path):
    """``--bc-teacher ours --observation egocentric``: the clone (out/bc) and the fine-tuned model load through
    SB3Agent, which builds the egocentric layout from the env's default one, and act within the limits."""
    from agents.sb3_agent import SB3Agent
    from envs.mobile_cbf_v0 import parallel_env

    config, out = _train(tmp_path, "--multi-agent", "--observation", "egocentric", "--bc-teacher", "ours",
                         "--bc-steps", "30", "--bc-epochs", "2", "--bc-noise", "0.1", "--no-normalize-reward")
    bc = config["behaviour_cloning"]
    assert bc["teacher"] == "ours" and bc["rows"] >= 30 and config["observation_shape"] == [99]
    env = parallel_env(scenario="random", scenario_seeds=[3])
    try:
        obs, infos = env.reset(seed=3)
        for model in (f"{out}/model.zip", f"{out}/bc/model.zip"):
            agent = SB3Agent(model, robot_index=0)
            assert agent.pipeline.spec.observation == "egocentric"
            action = agent.act(obs["robot_0"], infos["robot_0"])
            assert action.shape == (11,) and np.all(np.abs(action) <= env.limits + 1e-9)
    finally:
        env.close()


@pytest.mark.parametrize("flags, message", [
    (["--bc-teacher", "ours"], "--no-normalize-reward"),
    (["--bc-teacher", "nobody", "--no-normalize-reward"], "--bc-teacher"),
    (["--bc-teacher", "ours", "--residual", "0.5", "--no-normalize-reward"], "not with --residual"),
    (["--observation", "egocentric", "--no-observe-humans"], "contradicts"),
])
def test_bad_warm_start_flags_fail_at_once(capsys, flags, message):
    with pytest.raises(SystemExit):
        train.parse_args(flags)
    assert message in capsys.readouterr().err


def test_zero_residual_on_ours_is_ours_step_for_step(tmp_path):
    """``--residual-base ours``: with the policy's action forced to zero, the model through a one-step shield
    with ours's rows is the agent ``ours``, step for step (ours's action already satisfies those rows). Through
    the default shield it is not: its search steers a reference again, and ours's steered action, held over
    the horizon, may still come within the separation of a predicted human."""
    from agents.sb3_agent import load_model

    config, out = _train(tmp_path, "--multi-agent", "--observation", "egocentric", "--residual", "0.5",
                         "--residual-base", "ours", "--shield", "per_body_margin")
    assert config["residual_base"] == "ours" and config["observation_shape"] == [99 + 11]
    model, _, _ = load_model(f"{out}/model.zip")
    model.predict = lambda obs, deterministic=True: (np.zeros(11, np.float32), None)
    got = run_episode(f"sb3:{out}/model.zip", "paper", 0, max_steps=40)["rows"]
    ref = run_episode("ours", "paper", 0, max_steps=40)["rows"]
    for a, b in zip(got, ref):
        assert a["final_goal_distance"] == pytest.approx(b["final_goal_distance"], abs=1e-6)
        assert a["path_length"] == pytest.approx(b["path_length"], abs=1e-6)


def test_residual_base_needs_the_residual_and_a_known_agent(capsys):
    for flags, message in ((["--residual-base", "ours"], "needs --residual"),
                           (["--residual", "0.5", "--residual-base", "nobody"], "--residual-base")):
        with pytest.raises(SystemExit):
            train.parse_args(flags)
        assert message in capsys.readouterr().err


def test_training_ground_truth_to_d_min_leaves_the_learning_problem_as_it_was():
    """300 steps of a random scene through train.py's env (default shield, paper co-robot), ground truth searched
    to D_min (training's) and to 3 m (evaluation's): the same observations, rewards, terminations, costs, applied
    actions and shield reports, and the same ground truth wherever it is below D_min."""
    runs = []
    for extra in ([], ["--set", "world.truth_range=3.0"]):
        args = train.parse_args(["--scenario", "random", "--out", "/tmp/unused", *extra])
        env = train.make_env(args, [7, 8, 9], None)()
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=3)
        steps = [obs]
        for _ in range(300):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 11).astype(np.float32))
            steps.append((obs, reward, terminated, truncated, info["cost"], info["applied_action"],
                          info["shield"], info["min_distance_truth"]))
            if terminated or truncated:
                steps.append(env.reset()[0])
        env.close()
        runs.append(steps)
    d_min = WorldConfig().d_min
    near = 0
    for a, b in zip(*runs):
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b)
            continue
        for x, y in zip(a[:7], b[:7]):
            assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y
        assert a[7] == (b[7] if b[7] < d_min else np.inf)
        near += b[7] < d_min
    assert near > 0  # the comparison saw distances below D_min


class DivergedPolicy(BaseCallback):
    """Sets every policy parameter to NaN after a few steps: a policy whose training diverged."""

    def _on_step(self) -> bool:
        if self.num_timesteps == 8:
            import torch

            with torch.no_grad():
                for parameter in self.model.policy.parameters():
                    parameter.fill_(float("nan"))
        return True


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_a_diverged_policy_stops_training_with_a_clear_error(tmp_path, algo):
    # train.py turns torch's distribution checks off; the NaN actions are caught at the next step instead
    with pytest.raises(FloatingPointError, match="actions are not finite.*diverged"):
        _train(tmp_path, "--algo", algo, "--co-agent", "none", callbacks=[DivergedPolicy()])
