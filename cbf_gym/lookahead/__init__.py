"""The look-ahead: the humans predicted 2 s ahead and the search for the platform's clearest way.

- :mod:`~cbf_gym.lookahead.prediction`: :class:`HumanPredictor`, each human a vertical cylinder on its
  filtered pelvis velocity and turn rate, with the route memory;
- :mod:`~cbf_gym.lookahead.search`: :func:`search_reference`, the max-min search over a lattice of the
  platform's positions that steers the reference when its own path comes too close.
"""
