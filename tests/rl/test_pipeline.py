"""The policy pipeline (cbf_gym.rl.pipeline): written once, so training and evaluation see and act alike."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import train  # noqa: E402
from agents import make_agent  # noqa: E402
from cbf_gym.config import RobotConfig, WorldConfig  # noqa: E402
from cbf_gym.rl.config import PolicySpec  # noqa: E402
from cbf_gym.rl.pipeline import PolicyPipeline  # noqa: E402
from cbf_gym.rl.wrappers import PolicyWrapper  # noqa: E402
from envs.mobile_cbf_v0 import parallel_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
LIMITS = RobotConfig().action_limits


def _first_step(**env_kwargs):
    env = parallel_env(scenario="random", scenario_seeds=[3], **env_kwargs)
    obs, infos = env.reset(seed=3, options={"scenario_seed": 3})
    env.close()
    return obs["robot_0"], infos["robot_0"]["world"]


def test_the_action_maps_the_unit_box_to_the_world_s_limits():
    obs, world = _first_step()
    pipeline = PolicyPipeline(PolicySpec())
    with pytest.raises(RuntimeError, match="before observe"):
        pipeline.action(np.zeros(11))
    np.testing.assert_array_equal(pipeline.observe(obs, world, 0), obs)  # nothing to change in the observation
    a = np.array([2.0, -3.0, 0.5, -0.25, 1.0, -1.0, 0.0, 0.1, -0.1, 0.75, np.float32(0.3)])
    expected = np.array([10.0, -10.0, 5.0, -2.5, LIMITS[4], -LIMITS[5], 0.0, 0.1 * LIMITS[7], -0.1 * LIMITS[8],
                         0.75 * LIMITS[9], float(np.float32(0.3)) * LIMITS[10]])  # 10 rad/s: the wheels' limit
    np.testing.assert_array_equal(pipeline.action(a), expected)


def test_a_blind_policy_sees_no_humans_and_the_shield_still_does():
    obs, world = _first_step()
    seen = PolicyPipeline(PolicySpec(observe_humans=False)).observe(obs, world, 0)
    # the layout (envs/mobile_cbf_v0.py): own 29 values, the other robot 10, 8 human slots of 52, 4 distances
    assert obs[39:39 + 52 * 8].any() and not seen[39:39 + 52 * 8].any()
    np.testing.assert_array_equal(seen[-4:], 5.0)
    np.testing.assert_array_equal(seen[:39], obs[:39])
    assert world.human_keypoints.shape[0] > 0  # the world (and so the shield) keeps them


def test_the_egocentric_layout_is_built_from_the_default_one_or_taken_as_given():
    keypoints, world = _first_step()
    egocentric, _ = _first_step(observation="egocentric")  # the env's own option
    pipeline = PolicyPipeline(PolicySpec(observation="egocentric"))
    np.testing.assert_array_equal(pipeline.observe(keypoints, world, 0), egocentric)
    np.testing.assert_array_equal(pipeline.observe(egocentric, world, 0), egocentric)


def test_a_residual_on_an_agent_needs_the_agent_s_builder():
    with pytest.raises(ValueError, match="residual base 'ours' needs its builder"):
        PolicyPipeline(PolicySpec(residual=0.5, residual_base="ours"))
    obs, world = _first_step()
    pipeline = PolicyPipeline(PolicySpec(residual=0.5, residual_base="ours"),
                              base=lambda i: make_agent("ours", robot_index=i))
    seen = pipeline.observe(obs, world, 0)
    ours = make_agent("ours").act(obs, {"world": world, "robot_index": 0})
    np.testing.assert_allclose(seen[-11:], ours / LIMITS, rtol=1e-6)  # the observation carries the base's action
    np.testing.assert_array_equal(pipeline.action(np.zeros(11)), np.clip(ours, -LIMITS, LIMITS))


@pytest.mark.parametrize("field, value, known", [("shield", "cbf", "default"), ("observation", "pixels", "egocentric"),
                                                 ("algo", "dqn", "sac")])
def test_a_policy_spec_names_a_bad_value_and_the_known_ones(field, value, known):
    with pytest.raises(ValueError, match=f"{value!r} unknown; known: .*{known}"):
        PolicySpec(**{field: value})


def test_the_rl_edge_never_imports_agents():
    """No module of cbf_gym/rl imports agents, at module level or inside a function (the package's layer)."""
    for path in sorted((ROOT / "cbf_gym" / "rl").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert name != "agents" and not name.startswith("agents."), f"{path.name} imports {name}"


# -- training (the wrapper, the vector env) and evaluation (SB3Agent) on the same episode ---------------------
SEED = 6
STEPS = 25
CASES = {"egocentric_residual_features_default": ["--observation", "egocentric", "--residual", "0.5",
                                                  "--threat-features", "--shield", "default"],
         "blind_threat": ["--no-observe-humans", "--shield", "threat"]}


def _record(pipeline: PolicyPipeline) -> dict[str, list]:
    """Every policy input and nu_ref of ``pipeline`` from now on (its methods wrapped on the instance)."""
    log: dict[str, list] = {"inputs": [], "nu_ref": []}
    observe, action = pipeline.observe, pipeline.action

    def observing(*args):
        log["inputs"].append(observe(*args))
        return log["inputs"][-1]

    def acting(*args):
        log["nu_ref"].append(action(*args))
        return log["nu_ref"][-1]

    pipeline.observe, pipeline.action = observing, acting
    return log


def _model(tmp_path: Path, flags: list[str]) -> tuple[Path, object]:
    """An untrained PPO of the flags' spaces, saved with its run config (no observation statistics)."""
    from stable_baselines3 import PPO

    args = train.parse_args([*flags, "--co-agent", "none", "--no-normalize-obs", "--max-steps", str(STEPS),
                             "--out", str(tmp_path)])
    env = train.make_vec_env(args, 1, [SEED], None)
    model = PPO("MlpPolicy", env, seed=0, device="cpu", policy_kwargs=dict(net_arch=[16], log_std_init=-1.0))
    model.save(str(tmp_path / "model.zip"))
    (tmp_path / "config.json").write_text(json.dumps({**vars(args), "obs_norm": None}))
    env.close()
    return tmp_path / "model.zip", args


def _evaluate(agent: str) -> dict[str, list]:
    """Robot 0's policy inputs and nu_ref with ``agent`` on both robots, in an evaluation env of the default
    layout (as evaluate.py builds it)."""
    penv = parallel_env(scenario="random", scenario_seeds=[SEED], world_config=WorldConfig(max_steps=STEPS))
    agents = {a: make_agent(agent, robot_index=i) for i, a in enumerate(penv.possible_agents)}
    log = _record(agents["robot_0"].policy.pipeline)
    obs, infos = penv.reset(seed=SEED, options={"scenario_seed": SEED})
    for agent in agents.values():
        agent.reset()
    while "robot_0" in penv.agents:
        obs, _, _, _, infos = penv.step({a: agents[a].act(obs[a], infos[a]) for a in penv.agents})
    penv.close()
    return log


def _assert_same(log: dict[str, list], evaluation: dict[str, list], shape: tuple[int, ...]) -> None:
    n = len(evaluation["nu_ref"])
    assert n > 10 and evaluation["inputs"][0].shape == shape and len(log["nu_ref"]) >= n
    for k in range(n):
        np.testing.assert_array_equal(log["inputs"][k], evaluation["inputs"][k], err_msg=f"input, step {k}")
        np.testing.assert_array_equal(log["nu_ref"][k], evaluation["nu_ref"][k], err_msg=f"nu_ref, step {k}")


@pytest.mark.parametrize("case", sorted(CASES))
def test_training_and_evaluation_give_the_policy_the_same_inputs_and_read_the_same_nu_ref(tmp_path, case):
    """Robot 0 on one episode, both robots driven by one policy: through train.py's shared-policy vector env
    (its shield) and through its single-agent wrapper (unshielded, robot 1 the model as its co-agent), against
    SB3Agent in an evaluation env of the default layout, through the same shield. The policy inputs and the
    joint velocities read from the policy's actions agree bit for bit.

    (The single-agent env runs unshielded here: ``shields.SafetyShield`` hands the world its safe action cast
    to float32, the parallel wrapper and the agents in float64, so a shielded single-agent episode drifts
    from evaluation by that rounding.)"""
    path, args = _model(tmp_path, CASES[case])
    model = make_agent(f"sb3:{path}").policy.model  # the one loaded model every agent of this path shares

    # train.py --multi-agent: SharedPolicyVecEnv, slot 0 is robot 0; through the policy's shield
    args.multi_agent = True
    venv = train.make_vec_env(args, 1, [SEED], None, evaluation=True)
    shared = _record(venv.pipelines[0])
    venv.seed(SEED)
    obs = venv.reset()
    for _ in range(STEPS):
        # one observation at a time, as an agent acts (torch's batched products round otherwise)
        actions = np.stack([model.predict(o, deterministic=True)[0] for o in obs])
        obs, _, dones, _ = venv.step(actions)
        if dones[0]:
            break
    venv.close()
    _assert_same(shared, _evaluate(f"sb3:{path}"), model.observation_space.shape)

    # train.py's single-agent env: the learner through PolicyWrapper, robot 1 the model as its co-agent
    args.multi_agent, args.shield, args.co_agent = False, "none", f"sb3:{path}@none"
    env = train.make_env(args, [SEED], None)()
    wrapper = env
    while not isinstance(wrapper, PolicyWrapper):
        wrapper = wrapper.env
    single = _record(wrapper.pipeline)
    obs, _ = env.reset(seed=SEED, options={"scenario_seed": SEED})
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    env.close()
    _assert_same(single, _evaluate(f"sb3:{path}@none"), model.observation_space.shape)
