"""Training throughput: the env pipeline of ``train.py`` with and without the shield, and SB3's own cost per step.

Side by side in one run:

1. **Env steps per second** of one training env exactly as ``train.py`` builds
   it (``make_env``: MobileCBF-v0 -> shield -> stats -> actions in [-1, 1] ->
   Monitor), random actions, resets included, for the shield off and in
   :data:`shields.DEFAULT_MODE`, with the co-robot standing still
   (``--co-agent none``) and driven by the paper controller. Timed in
   interleaved blocks (the order rotates), so a slow spell of the shared
   machine hits every configuration alike.
2. **SB3's cost per env step** (ms): PPO (rollout bookkeeping and the update,
   amortised over ``--n-steps``) and SAC (one gradient step per env step), on a
   constant-time fake env with MobileCBF's spaces, the nets and batch sizes of
   ``train.py``'s defaults, one torch thread.

Prints steps/s and ratios, and the predicted training steps/s
(1 / (env time + SB3 time)); writes ``benchmarks/results/bench_train.json``.
Run: ``python -m benchmarks.bench_train``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from benchmarks.common import machine, native_output_silenced, write_json


def env_steps_per_second(blocks: int, block: int, max_steps: int) -> dict[str, float]:
    import train
    from cbf_gym.rl.config import train_seeds
    from shields import DEFAULT_MODE

    configs = {f"shield {shield}, co-agent {co}": (shield, co) for co in ("none", "paper")
               for shield in ("none", DEFAULT_MODE)}
    envs, rngs = {}, {}
    with native_output_silenced():
        for name, (shield, co) in configs.items():
            args = train.parse_args(["--shield", shield, "--co-agent", co, "--max-steps", str(max_steps)])
            envs[name] = train.make_env(args, train_seeds(args), None)()
            envs[name].reset(seed=0)
            rngs[name] = np.random.default_rng(0)
    elapsed = {name: 0.0 for name in configs}
    names = list(configs)
    with native_output_silenced():
        for b in range(blocks):
            for name in names[b % len(names):] + names[:b % len(names)]:
                env, rng = envs[name], rngs[name]
                start = time.perf_counter()
                for _ in range(block):
                    _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 11).astype(np.float32))
                    if terminated or truncated:
                        env.reset()
                elapsed[name] += time.perf_counter() - start
    for env in envs.values():
        env.close()
    return {name: blocks * block / t for name, t in elapsed.items()}


class FakeEnv(gym.Env):
    """MobileCBF's spaces (459 observations, 11 actions in [-1, 1]); nearly free steps."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (459,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (11,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.standard_normal(459).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        return self.np_random.standard_normal(459).astype(np.float32), 0.0, False, self.t >= 150, {}


def sb3_ms_per_step(ppo_steps: int, sac_steps: int) -> dict[str, float]:
    import torch
    from stable_baselines3 import PPO, SAC

    import train

    torch.set_num_threads(1)
    a = train.parse_args([])
    net = [int(x) for x in a.net.split(",")]
    fake = FakeEnv()
    start = time.perf_counter()
    fake.reset(seed=0)
    for _ in range(2000):
        fake.step(None)
    fake_ms = (time.perf_counter() - start) / 2000 * 1e3
    models = {
        "ppo": (PPO("MlpPolicy", FakeEnv(), n_steps=a.n_steps, batch_size=a.batch_size, n_epochs=a.n_epochs,
                    policy_kwargs=dict(net_arch=dict(pi=net, vf=net)), device="cpu", seed=0), ppo_steps),
        "sac": (SAC("MlpPolicy", FakeEnv(), batch_size=a.batch_size, learning_starts=0, buffer_size=10_000,
                    policy_kwargs=dict(net_arch=net), device="cpu", seed=0), sac_steps),
    }
    out = {}
    for name, (model, steps) in models.items():
        start = time.perf_counter()
        model.learn(steps)
        out[name] = (time.perf_counter() - start) / steps * 1e3 - fake_ms
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--blocks", type=int, default=12, help="interleaved blocks per env configuration")
    p.add_argument("--block", type=int, default=100, help="env steps per block")
    p.add_argument("--max-steps", type=int, default=150, help="episode limit of the envs")
    p.add_argument("--ppo-steps", type=int, default=4096, help="PPO env steps timed (two updates by default)")
    p.add_argument("--sac-steps", type=int, default=500, help="SAC env steps timed")
    p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/bench_train.json)")
    args = p.parse_args()

    env = env_steps_per_second(args.blocks, args.block, args.max_steps)
    base = next(iter(env.values()))
    print(f"{'training env (train.make_env)':45s} {'steps/s':>8s} {'ms/step':>8s} {'ratio':>6s}")
    for name, sps in env.items():
        print(f"{name:45s} {sps:8.1f} {1e3 / sps:8.2f} {base / sps:6.2f}")
    sb3 = sb3_ms_per_step(args.ppo_steps, args.sac_steps)
    print(f"\nSB3 cost per env step (fake env, one torch thread): "
          + ", ".join(f"{k.upper()} {v:.2f} ms" for k, v in sb3.items()))
    predicted = {f"{algo}, {name}": 1e3 / (1e3 / sps + ms) for algo, ms in sb3.items() for name, sps in env.items()}
    print("\npredicted training steps/s (one env):")
    for name, sps in predicted.items():
        print(f"  {name:55s} {sps:7.1f}")
    path = write_json("bench_train", {"machine": machine(), "args": vars(args), "env_steps_per_second": env,
                                      "sb3_ms_per_env_step": sb3, "predicted_training_steps_per_second": predicted},
                      args.out)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
