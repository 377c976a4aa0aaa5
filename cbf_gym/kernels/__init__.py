"""The compiled (numba) twins of the hot path, one module per kernel family.

Each kernel is tested against an independent oracle (exact rational arithmetic, brute force, a general
solver, PyBullet) and against the readable numpy code it replaces (``tests/kernels/test_kernels.py`` and its
siblings). Nothing here imports the rest of the package but the plain-data tables (:mod:`cbf_gym.modes`).

- :mod:`~cbf_gym.kernels.segment`: segment-segment distance (eqs. 14-24), shared by the others;
- :mod:`~cbf_gym.kernels.rows`: pair geometry, threat index, row selection and DCBF rows of one robot step;
- :mod:`~cbf_gym.kernels.robot`: forward kinematics, Jacobians, the kinematics step and object distances of
  the robots;
- :mod:`~cbf_gym.kernels.se3`: the rotation logarithm, inlined into the env's observation kernel;
- :mod:`~cbf_gym.kernels.prediction`: the humans' predictor update and the route memory's replay;
- :mod:`~cbf_gym.kernels.search`: the look-ahead's predicted axes and its space-time search;
- :mod:`~cbf_gym.kernels.nominal`: the nominal end-effector controller (eqs. 5-7) of one robot;
- :mod:`~cbf_gym.kernels.paths`: the scripted humans' path states at one time;
- :mod:`~cbf_gym.kernels.crowd`: which neighbours a reactive crowd's HL humans can meet within their horizon;
- :mod:`~cbf_gym.kernels.statistics`: ``VecNormalize``'s observation step for one row (the rollout hosts');
- :mod:`~cbf_gym.kernels.cache`: numba's disk cache, keyed on the kernels' callees too.
"""
