"""cbf-gym: threat-aware DCBF safety for mobile manipulators among humans.

The core package holds the paper's math (Zeng et al., Sensors 2025):
segment distances (:mod:`cbf_gym.core.geometry`), the threat index
(:mod:`cbf_gym.core.threat`), the robot's kinematics (:mod:`cbf_gym.core.kinematics`),
the DCBF/DCLF rows (:mod:`cbf_gym.core.barriers`), the QP (:mod:`cbf_gym.core.qp`),
the per-robot safety filter that joins them (:mod:`cbf_gym.shield.filter`)
and the scenarios (:mod:`cbf_gym.scenarios`).

Importing it registers the Gymnasium env ``MobileCBF-v0``; the env itself is
imported only when ``gymnasium.make`` builds it.
"""

from __future__ import annotations

from cbf_gym.registration import register_envs

__version__ = "0.1.0"

register_envs()

__all__ = ["__version__"]
