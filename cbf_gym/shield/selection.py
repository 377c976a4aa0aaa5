"""Which (robot object, obstacle segment) pairs get a DCBF row, and each row's threat tightening.

A mode's entry in :data:`cbf_gym.modes.MODES` names its pair selection and its
margin; this module holds the numpy reference of each (the compiled kernels
of :mod:`cbf_gym.kernels.rows` read the same entry). Spec section 3, "Shield modes":

- ``threat`` (the paper's "DCBF (D&V)"): per robot object the closest pair
  (eq. 36) and the most threatening pair (eq. 37), 8 rows for 4 objects
  (one when they coincide);
- ``proximity`` ("DCBF (D)"): the closest pair only (eq. 36), 4 rows;
- ``blend``: the closest pair of every object (the caller blends it with the
  threatened pair's row, eqs. 32, 35);
- ``all``: every pair closer than the detection distance;
- ``per_body``: eqs. 36 and 37 applied per obstacle *body* instead of over
  all bodies at once: per robot object and per body (a human, another robot)
  whose nearest segment is within the detection distance, the closest pair of
  that body and its most threatening pair. The paper's two rows per object can
  both land on one of two humans converging at once, leaving the other with no
  row at all (``docs/logs/2026-12-safety-studies.md``, "Leak of the paper's pair selection");
  here every nearby body is constrained, and the QP grows with the bodies
  nearby, not with all pairs;
- ``per_body_gamma``, ``per_body_margin``: the rows of ``per_body``, each
  tightened by its own threat index (:func:`row_tightening`): a slower decay
  rate, or a larger safe distance, for the pairs that approach fastest.

A selector maps the pair arrays of one step (distance and threat index, shape
(objects, M)) and the obstacles' body numbers (M,) to an (R, 2) integer array
of (object, obstacle segment) rows.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from cbf_gym.config import ShieldConfig
from cbf_gym.modes import shield_mode
from cbf_gym.core.threat import select_pairs

__all__ = ["SELECTORS", "BodyPairs", "body_pairs", "select_rows", "row_tightening"]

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


class BodyPairs(NamedTuple):
    """Closest and most threatening pair of every (robot object, obstacle body), shape (I, B).

    ``bodies`` (B,) are the body numbers in increasing order; ``closest`` and
    ``threatened`` index obstacle segments (columns of ``distance``);
    ``distance`` is the object's distance to the body (its closest pair).
    """

    bodies: np.ndarray
    closest: np.ndarray
    threatened: np.ndarray
    distance: np.ndarray


def body_pairs(distance: np.ndarray, k: np.ndarray, body: np.ndarray) -> BodyPairs:
    r"""Eqs. 24 and 28-31 per obstacle body: for object :math:`i` and body :math:`b`,

    .. math::

        n^D_{ib} = \arg\min_{n \in b} d_{in}, \qquad
        n^V_{ib} = \arg\min \{ d_{in} \mid n \in b,\ k_{in} = \max_{m \in b} k_{im} \},

    closest-pair ties going to the larger :math:`k` (eqs. 30-31), then to the
    smallest index, as in :func:`cbf_gym.core.threat.select_pairs`. Vectorised: the
    segments are grouped by body once (stable sort) and every group is reduced
    with ``np.minimum.reduceat``; no loop over pairs or bodies.

    Args:
        distance: :math:`d_{in}` in m, shape (I, M), finite.
        k: Threat indices :math:`k_{in} \ge 0`, shape (I, M).
        body: Body number of every obstacle segment, ints, shape (M,).
    """
    body = np.asarray(body)
    order = np.argsort(body, kind="stable")
    sorted_body = body[order]
    starts = np.flatnonzero(np.r_[True, sorted_body[1:] != sorted_body[:-1]])
    counts = np.diff(np.r_[starts, sorted_body.size])
    dist, kk = distance[:, order], k[:, order]
    index = np.broadcast_to(np.arange(sorted_body.size), dist.shape)

    def first_min(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
        # Per body: argmin of primary, ties to the smallest secondary, then to the smallest index.
        best = np.repeat(np.minimum.reduceat(primary, starts, axis=1), counts, axis=1)
        second = np.where(primary == best, secondary, np.inf)
        best2 = np.repeat(np.minimum.reduceat(second, starts, axis=1), counts, axis=1)
        return order[np.minimum.reduceat(np.where(second == best2, index, sorted_body.size), starts, axis=1)]

    closest = first_min(dist, -kk)
    threatened = first_min(-kk, dist)
    return BodyPairs(sorted_body[starts], closest, threatened, np.minimum.reduceat(dist, starts, axis=1))


def _per_body(distance: np.ndarray, k: np.ndarray, body: np.ndarray, cfg: ShieldConfig) -> np.ndarray:
    if distance.shape[1] == 0:
        return np.zeros((0, 2), dtype=int)
    pairs = body_pairs(distance, k, body)
    near = pairs.distance < cfg.detection_distance
    obj = np.nonzero(near)[0]
    closest = np.stack([obj, pairs.closest[near]], axis=1)
    second = pairs.threatened[near] != pairs.closest[near]
    threatened = np.stack([obj[second], pairs.threatened[near][second]], axis=1)
    rows = np.concatenate([closest, threatened], axis=0)
    return rows[np.argsort(rows[:, 0], kind="stable")]


#: Row selector of every pair selection of :data:`cbf_gym.modes.PAIR_CODES`.
SELECTORS: dict[str, Selector] = {"closest": _closest, "closest_threatened": _threat, "near": _all,
                                  "per_body": _per_body}


def select_rows(distance: np.ndarray, k: np.ndarray, body: np.ndarray, cfg: ShieldConfig, *,
                compiled: bool = False) -> np.ndarray:
    """(R, 2) array of (object, obstacle segment) pairs that get a DCBF row in ``cfg.mode`` (its ``pairs``).

    ``compiled=True`` selects the same rows in one call of
    :func:`cbf_gym.kernels.rows.select_rows` (``distance`` and ``k`` must then be
    finite float64 arrays, as the safety filter's are).
    """
    mode = shield_mode(cfg.mode)
    if compiled:
        from cbf_gym.kernels import rows as _kernels

        return _kernels.select_rows(distance, k, np.asarray(body, dtype=np.int64), mode.pair_code,
                                    float(cfg.detection_distance))
    return SELECTORS[mode.pairs](distance, k, body, cfg)


def row_tightening(k: np.ndarray, distance: np.ndarray, cfg: ShieldConfig) -> tuple[np.ndarray, np.ndarray] | None:
    r"""Margin :math:`m_r` (m) and decay factor :math:`s_r` of every row, or ``None`` for untightened modes.

    For a row with threat index :math:`k_r` and distance :math:`d_r`
    (:class:`cbf_gym.core.barriers.TightenedBarrier`):

    - margin ``threat_decay`` (mode ``per_body_gamma``): :math:`s_r = 1 / (1 + g_\gamma k_r)` with
      :math:`g_\gamma` = ``cfg.threat_gamma_gain``: the decay rate of eq. 9
      falls with the threat, so a fast-approaching obstacle is given way to
      earlier (:math:`k = 0`: the paper's row);
    - margin ``threat_margin`` (mode ``per_body_margin``): :math:`m_r = \min(g_m k_r d_r, m_{max})` with
      :math:`g_m` = ``cfg.threat_margin_gain``, :math:`m_{max}` =
      ``cfg.threat_margin_cap``. Since :math:`k_I d = \|v\| \delta_t / \cos\theta`,
      :math:`k d` is about the relative approach of one or two control
      periods (head on, :math:`k d = 2 \|v\| \delta_t`, so the default
      :math:`g_m = 0.5` gives :math:`m = \|v\| \delta_t`): the margin covers
      one period of unmodelled motion of the pairs that approach, and is 0
      for the others.

    Args:
        k: Threat index of every row, shape (R,).
        distance: Distance of every row, shape (R,) (m).
        cfg: ``mode``, ``threat_gamma_gain``, ``threat_margin_gain``, ``threat_margin_cap``.
    """
    margin = shield_mode(cfg.mode).margin
    if margin == "threat_decay":
        return np.zeros_like(distance), 1.0 / (1.0 + cfg.threat_gamma_gain * k)
    if margin == "threat_margin":
        return np.minimum(cfg.threat_margin_gain * k * distance, cfg.threat_margin_cap), np.ones_like(distance)
    return None
