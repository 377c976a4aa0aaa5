"""What an episode is scored by: the spec's per-robot metrics and their aggregates, and who closed a gap.

- :mod:`~cbf_gym.metrics.episode`: :func:`episode_metrics`, :func:`contact_metrics`, :func:`aggregate`;
- :mod:`~cbf_gym.metrics.violations`: the cause of a step below D_min (:func:`closing_speeds`).
"""

from cbf_gym.metrics.episode import (ContactConfig, ISOConfig, aggregate, contact_metrics, episode_metrics,
                                     protective_separation)

__all__ = ["ISOConfig", "ContactConfig", "protective_separation", "contact_metrics", "episode_metrics", "aggregate"]
