"""A lost human track through the shield: the robot charging a standing human, the track lost mid-way.

    python -m experiments.lost_track

Robot 0 drives platform and end effector at the human's pelvis at full speed
(``agents.adversarial.ChaseAgent``) through ``ParallelSafetyShield`` (mode
``threat``); ``envs.faults.SensorFaults`` hides the human from the controllers
(NaN keypoints) in four ways: never (fresh track), for good from step 8,
from step 8 to step 20, and at random (20 % chance per step of a loss lasting
5 steps on average). The env's own distances stay ground truth. Writes
``experiments/results/lost_track.json`` and ``docs/figures/lost_track.png``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

STEPS = 60
CASES = {
    "fresh track": {},
    "lost for good at step 8": {"schedule": lambda step, h, k: [0] if step >= 8 else []},
    "lost at steps 8-20": {"schedule": lambda step, h, k: [0] if 8 <= step <= 20 else []},
    "random losses (20 %/step, ~5 steps)": {"dropout_prob": 0.2, "recover_prob": 0.2, "seed": 1},
}


def scenario():
    from cbf_gym.scenarios import HumanSpec, RobotSpec, Scenario

    return Scenario("standing", robots=[RobotSpec(start=(-2.0, -2.0, 0.0), target=(0, 0.97, 0, 3.0, 3.0, 1.0)),
                                        RobotSpec(start=(4.5, -4.5, np.pi / 2), target=(0, 0.97, 0, -3.0, 3.0, 1.0))],
                    humans=[HumanSpec(waypoints=[(0.0, 0.0), (0.0, 5.0)], speed=0.01)])


def run(faults: dict) -> dict[str, list]:
    from agents import make_agent
    from cbf_gym.config import WorldConfig
    from envs.faults import SensorFaults
    from envs.mobile_cbf_v0 import parallel_env
    from shields import ParallelSafetyShield

    env = ParallelSafetyShield(SensorFaults(parallel_env(scenario=scenario(), world_config=WorldConfig(max_steps=STEPS)),
                                            **faults), mode="threat")
    obs, infos = env.reset(seed=0)
    agents = {a: make_agent("chase", i) for i, a in enumerate(env.possible_agents)}
    out: dict[str, list] = {"distance": [], "truth": [], "age": [], "hidden": [], "status": [], "speed": []}
    while env.agents:
        obs, _, _, _, infos = env.step({a: agents[a].act(obs[a], infos[a]) for a in env.agents})
        info = infos.get("robot_0")
        if info is None:
            break
        out["distance"].append(info["min_distance"])
        out["truth"].append(info["min_distance_truth"])
        out["age"].append(info["shield"]["max_track_age"])
        out["hidden"].append(bool(info["sensor_faults"]["lost_humans"]))
        out["status"].append(info["shield"]["status"])
        out["speed"].append(float(np.linalg.norm(info["world"].robots[0].keypoint_jacobians[:4].mean(axis=0)
                                                 @ info["safe_action"])))
    env.close()
    return out


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cbf_gym.config import ShieldConfig, WorldConfig

    cfg = ShieldConfig()
    results = {name: run(faults) for name, faults in CASES.items()}
    summary = {name: {"min_distance": min(r["distance"]), "min_distance_truth": min(r["truth"]),
                      "final_distance": r["distance"][-1], "relaxed_steps": r["status"].count("relaxed"),
                      "hidden_steps": sum(r["hidden"]), "max_track_age": max(r["age"])} for name, r in results.items()}
    path = ROOT / "experiments/results/lost_track.json"
    path.write_text(json.dumps({"summary": summary, "traces": results, "lost_track_speed": cfg.lost_track_speed},
                               indent=1))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    t = np.arange(1, STEPS + 1)
    for name, r in results.items():
        line, = axes[0].plot(t[:len(r["distance"])], r["distance"], label=name)
        hidden = np.asarray(r["hidden"])
        axes[0].plot(t[:len(r["distance"])][hidden], np.asarray(r["distance"])[hidden], ".", color=line.get_color(),
                     ms=4)
        axes[1].plot(t[:len(r["age"])], cfg.lost_track_speed * np.asarray(r["age"]), label=name)
    axes[0].axhline(WorldConfig().d_min, color="k", ls="--", lw=1, label="D_min")
    axes[0].set_ylim(0, 4)
    axes[0].set_ylabel("robot 0 to the human, segment model (m)")
    axes[0].set_title("true distance (dots: the human is hidden from the shield)", fontsize=10)
    axes[1].set_ylabel("margin of the held track, lost_track_speed x age (m)")
    axes[1].set_title(f"lost-track margin ({cfg.lost_track_speed} m/s x time since seen)", fontsize=10)
    for ax in axes:
        ax.set_xlabel("step (dt = 0.1 s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ROOT / "docs/figures/lost_track.png", dpi=110)
    plt.close(fig)
    print("| case | min distance (m) | min truth (m) | final distance (m) | hidden steps | relaxed steps |")
    print("|---|---|---|---|---|---|")
    for name, s in summary.items():
        print(f"| {name} | {s['min_distance']:.3f} | {s['min_distance_truth']:.3f} | {s['final_distance']:.2f} | "
              f"{s['hidden_steps']} | {s['relaxed_steps']} |")


if __name__ == "__main__":
    main()
