"""PyBullet world and the PettingZoo / Gymnasium envs of cbf-gym."""
