"""Reinforcement learning with the shield: the pieces of ``train.py`` that others import.

This subpackage is the RL edge of the project. Unlike the core math of
:mod:`cbf_gym` (which never imports the env), it imports :mod:`envs`,
:mod:`shields` and Stable-Baselines3: it is where they meet the learner. It
never imports :mod:`agents` (which imports it): where it needs an agent (a
residual's base controller, a flag's agent name) the caller hands in a builder
or a validator.

- :mod:`cbf_gym.rl.config`: the run config (``config.json``), its one owner, read by
  :class:`agents.sb3_agent.SB3Agent` and written by ``train.py``; :class:`~cbf_gym.rl.config.PolicySpec`;
  flag checks; the configs a training env is built from;
- :mod:`cbf_gym.rl.pipeline`: :class:`~cbf_gym.rl.pipeline.PolicyPipeline`, the policy's side of the env
  written once (hidden humans, egocentric layout, residual, action in [-1, 1]), run by training, the
  vector env and ``SB3Agent`` alike;
- :mod:`cbf_gym.rl.residual`: the residual controller and the shield's threat features (part of the pipeline);
- :mod:`cbf_gym.rl.wrappers`: Gymnasium wrappers of a training env (the pipeline, intervention penalty,
  episode statistics, cycled evaluation scenarios);
- :mod:`cbf_gym.rl.workers`: objects hosted in worker processes or in this one behind one call interface;
- :mod:`cbf_gym.rl.vec_env`: the vector envs of training, which step their first env in this process and
  the others in workers: :class:`~cbf_gym.rl.vec_env.HybridVecEnv` (single-agent) and
  :class:`~cbf_gym.rl.vec_env.SharedPolicyVecEnv`, one policy shared by all robots of PettingZoo envs
  (parameter sharing), one pipeline per robot;
- :mod:`cbf_gym.rl.sampling`: PPO whose rollouts are sampled in those vector envs' hosts, each with a copy
  of the policy (``train.py``'s default, ``--sampling hosts``);
- :mod:`cbf_gym.rl.callbacks`: SB3 callbacks (shield audit and its TensorBoard scalars, safety
  evaluation, checkpoints, human curriculum, progress bar);
- :mod:`cbf_gym.rl.io`: models, observation statistics, monitor files and the learning curve;
- :mod:`cbf_gym.rl.imitation`: behaviour cloning of a controller (``train.py --bc-teacher``);
- :mod:`cbf_gym.rl.rllib_env`: the RLlib multi-agent adapter and its shield audit (``train_rllib.py``).
"""
