"""The shield: one step for every caller (:class:`Shield`) and each robot's QP.

- :mod:`~cbf_gym.shield.step`: :class:`Shield`, the one shield step (world parameters, lost tracks, the
  humans' prediction, the safe stop, the filter, the report);
- :mod:`~cbf_gym.shield.filter`: :class:`SafetyFilter`, one robot's QP: reference, row families, one solve;
- :mod:`~cbf_gym.shield.rows`: the row families (the mode's DCBF rows, the passive rows, the DCLF row);
- :mod:`~cbf_gym.shield.selection`: which pairs get a row in each mode;
- :mod:`~cbf_gym.shield.tracking`: lost human tracks held and aged.

The modes themselves are one table of plain data, :data:`cbf_gym.modes.MODES`.
"""

from cbf_gym.shield.filter import FilterResult, SafetyFilter
from cbf_gym.shield.step import DEFAULT_MODE, SHIELD_NAMES, Shield, ShieldStep, shield_config, shield_report

__all__ = ["Shield", "ShieldStep", "SafetyFilter", "FilterResult", "shield_config", "shield_report", "DEFAULT_MODE",
           "SHIELD_NAMES"]
