"""The RL edge of cbf-gym: training plumbing for the learning libraries (unlike the core math, it meets the envs and shields)."""
