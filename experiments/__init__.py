"""Studies behind the docs (run from the repository root as modules: ``python -m experiments.sensitivity``).

They import only public names of the package (:mod:`cbf_gym.rollout` for episodes and pools).
"""
