"""DCBF and DCLF rows of the safety QP (paper eqs. 8-13, 32-40).

Every barrier knows its value, its Jacobian with respect to the action and
its drift, and turns them into a :class:`LinearConstraint` ``G nu <= h``;
the QP (:mod:`cbf_gym.core.qp`) only ever sees those rows.
"""

from __future__ import annotations

from cbf_gym.core.barriers.barrier import Barrier, LinearConstraint
from cbf_gym.core.barriers.dcbf import BlendedBarrier, DistanceBarrier, TightenedBarrier
from cbf_gym.core.barriers.dclf import GoalLyapunov

__all__ = ["Barrier", "LinearConstraint", "DistanceBarrier", "TightenedBarrier", "BlendedBarrier", "GoalLyapunov"]
