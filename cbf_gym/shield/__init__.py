"""The shield: one step for every caller (:class:`Shield`), the mode's rows, the QP of each robot.

- :mod:`~cbf_gym.shield.step`: :class:`Shield`, the one shield step (world parameters, lost tracks, the
  safe stop, the filter, the report);
- :mod:`~cbf_gym.shield.filter`: :class:`SafetyFilter`, one robot's QP;
- :mod:`~cbf_gym.shield.selection`: which pairs get a row in each mode;
- :mod:`~cbf_gym.shield.tracking`: lost human tracks held and aged.
"""

from cbf_gym.shield.step import DEFAULT_MODE, SHIELD_NAMES, Shield, ShieldStep, shield_config, shield_report

__all__ = ["Shield", "ShieldStep", "shield_config", "shield_report", "DEFAULT_MODE", "SHIELD_NAMES"]
