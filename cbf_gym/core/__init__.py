"""The paper's math (Zeng et al., Sensors 2025), each concept a module; nothing here imports the shield, the
look-ahead, the env or an agent.

- :mod:`~cbf_gym.core.geometry`: segment-segment distance, closed-form KKT (eqs. 14-24);
- :mod:`~cbf_gym.core.threat`: the threat index and the pair selection (eqs. 25-31);
- :mod:`~cbf_gym.core.se3`, :mod:`~cbf_gym.core.kinematics`: SE(3), the mecanum map (eqs. 1-2), the robot as
  one body and its Jacobians (eq. 6);
- :mod:`~cbf_gym.core.nominal`: the nominal end-effector controller (eqs. 5-7);
- :mod:`~cbf_gym.core.barriers`: the DCBF rows (eqs. 36-37, blend 32-35) and the DCLF row (eqs. 38-40);
- :mod:`~cbf_gym.core.obstacles`: the obstacle segments a robot keeps away from;
- :mod:`~cbf_gym.core.limits`, :mod:`~cbf_gym.core.qp`: the bounds and the QP (eq. 11).
"""
