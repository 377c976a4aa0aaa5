"""The look-ahead: the humans predicted 2 s ahead and the search for the platform's clearest way.

- :mod:`~cbf_gym.lookahead.prediction`: :class:`HumanPredictor`, each human a vertical cylinder on its
  filtered pelvis velocity and turn rate (:class:`HumanPrediction`);
- :mod:`~cbf_gym.lookahead.route_memory`: :class:`RouteMemory`, a walker who walked here before is
  predicted to walk on as it did then;
- :mod:`~cbf_gym.lookahead.search`: :func:`search_reference`, the max-min search over a lattice of the
  platform's positions that steers the reference when its own path comes too close.
"""

from cbf_gym.lookahead.prediction import PELVIS, HumanPrediction, HumanPredictor
from cbf_gym.lookahead.route_memory import RouteMemory
from cbf_gym.lookahead.search import SearchResult, search_reference

__all__ = ["HumanPrediction", "HumanPredictor", "PELVIS", "RouteMemory", "SearchResult", "search_reference"]
