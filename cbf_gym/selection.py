"""Which (robot object, obstacle segment) pairs get a DCBF row, per shield mode.

Spec section 3, "Shield modes":

- ``threat`` (the paper's "DCBF (D&V)"): per robot object the closest pair
  (eq. 36) and the most threatening pair (eq. 37), 8 rows for 4 objects
  (one when they coincide);
- ``proximity`` ("DCBF (D)"): the closest pair only (eq. 36), 4 rows;
- ``blend``: the closest pair of every object (the caller blends it with the
  threatened pair's row, eqs. 32, 35);
- ``all``: every pair closer than the detection distance.

A selector maps the pair arrays of one step (distance and threat index, shape
(objects, M)) and the obstacles' body numbers (M,) to an (R, 2) integer array
of (object, obstacle segment) rows.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from cbf_gym.config import ShieldConfig
from cbf_gym.threat import select_pairs

__all__ = ["SELECTORS", "select_rows"]

Selector = Callable[[np.ndarray, np.ndarray, np.ndarray, ShieldConfig], np.ndarray]


def _closest(distance: np.ndarray, k: np.ndarray, body: np.ndarray, cfg: ShieldConfig) -> np.ndarray:
    sel = select_pairs(distance, k)
    return np.stack([np.arange(distance.shape[0]), sel.closest], axis=1)


def _threat(distance: np.ndarray, k: np.ndarray, body: np.ndarray, cfg: ShieldConfig) -> np.ndarray:
    sel = select_pairs(distance, k)
    objects = np.arange(distance.shape[0])
    closest = np.stack([objects, sel.closest], axis=1)
    threatened = np.stack([objects, sel.threatened], axis=1)[sel.threatened != sel.closest]
    return np.concatenate([closest, threatened], axis=0)


def _all(distance: np.ndarray, k: np.ndarray, body: np.ndarray, cfg: ShieldConfig) -> np.ndarray:
    i, n = np.nonzero(distance < cfg.detection_distance)
    return np.stack([i, n], axis=1)


#: Row selector of every shield mode.
SELECTORS: dict[str, Selector] = {"threat": _threat, "proximity": _closest, "blend": _closest, "all": _all}


def select_rows(distance: np.ndarray, k: np.ndarray, body: np.ndarray, cfg: ShieldConfig) -> np.ndarray:
    """(R, 2) array of (object, obstacle segment) pairs that get a DCBF row in ``cfg.mode``."""
    return SELECTORS[cfg.mode](distance, k, body, cfg)
