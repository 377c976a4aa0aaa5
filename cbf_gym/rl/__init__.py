"""Reinforcement learning with the shield: the pieces of ``train.py`` that others import.

This subpackage is the RL edge of the project. Unlike the core math of
:mod:`cbf_gym` (which never imports the env), it imports :mod:`envs`,
:mod:`shields` and Stable-Baselines3: it is where they meet the learner.

- :mod:`cbf_gym.rl.config`: the run config (``config.json``), its one owner, read by
  :class:`agents.sb3_agent.SB3Agent` and written by ``train.py``; flag checks; the configs a
  training env is built from;
- :mod:`cbf_gym.rl.wrappers`: Gymnasium wrappers of a training env (intervention penalty, residual
  action, hidden humans, episode statistics, cycled evaluation scenarios);
- :mod:`cbf_gym.rl.vec_env`: :class:`~cbf_gym.rl.vec_env.SharedPolicyVecEnv`, one policy shared by
  all robots of PettingZoo envs (parameter sharing);
- :mod:`cbf_gym.rl.callbacks`: SB3 callbacks (shield audit and its TensorBoard scalars, safety
  evaluation, checkpoints, human curriculum, progress bar);
- :mod:`cbf_gym.rl.io`: models, observation statistics, monitor files and the learning curve;
- :mod:`cbf_gym.rl.imitation`: behaviour cloning of a controller (``train.py --bc-teacher``);
- :mod:`cbf_gym.rl.rllib_env`: the RLlib multi-agent adapter and its shield audit (``train_rllib.py``).
"""
