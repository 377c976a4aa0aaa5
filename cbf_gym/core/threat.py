r"""Threat index from the human-robot relative velocity (paper Sec. 4.2, eqs. 25-31, 35).

For a pair (i, n), :math:`P` is the closest point on robot object :math:`i`
and :math:`Q` the closest point on human segment :math:`n` (from
:func:`cbf_gym.core.geometry.segment_distance`). With :math:`d = \|Q - P\|`, the
relative velocity of the robot seen from the human
:math:`v = V_r(P) - V_h(Q)` and :math:`\theta` the angle between :math:`v`
and :math:`Q - P`,

.. math::

    k_I = \frac{\|v\| \delta_t}{d \cos\theta}, \qquad
    k_A = \frac{D^{\min} - d \sin\theta}{D^{\min}}, \qquad
    k = \begin{cases} 0 & k_A < 0 \\ k_I (k_A + 1) & k_A \ge 0 \end{cases}
    \qquad \text{(eqs. 25-27).}

:math:`d\cos\theta / \|v\|` is the time to the closest approach of the
straight-line relative motion, so :math:`k_I` is the control period over that
time; :math:`d \sin\theta` is the miss distance of that motion. Per robot
object the largest index :math:`\bar k_i` picks the threatened pair (eqs.
28-29) and weighs the two DCBF rows by :math:`\lambda_D = 1/(\bar k + 1)`
(eq. 35).

Conventions fixed by the spec (section 3) where the paper is silent:

- receding (:math:`\cos\theta \le 0`) or no relative motion
  (:math:`\|v\| \le` ``v_tol``): :math:`k = 0`, not the paper's negative value;
- :math:`k` is capped at ``k_max`` (``ShieldConfig.k_max``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .geometry import _as_vectors, _broadcast_shape, _dot, _require_finite

__all__ = [
    "ThreatIndex",
    "PairSelection",
    "threat_index",
    "lambda_d",
    "select_pairs",
    "reduce_to_objects",
    "TOUCH_DISTANCE",
]

#: Distance (m) at or below which P and Q touch and :math:`\theta` is undefined.
TOUCH_DISTANCE = 1e-12

_BIG = np.finfo(np.float64).max  # stands in for +inf distances in argmin/argmax
_TINY = np.finfo(np.float64).tiny


class ThreatIndex(NamedTuple):
    """Threat index of pairs (eqs. 25-27); every field has the batch shape (...).

    Attributes:
        k: Threat index :math:`k`, dimensionless, in ``[0, k_max]``.
        k_i: Intensity :math:`k_I = \\|v\\| \\delta_t / (d\\cos\\theta)`, in ``[0, k_max]``;
            0 when the pair is not approaching, ``k_max`` when touching and moving.
        k_a: Angle term :math:`k_A = 1 - m / D^{\\min}` with :math:`m` the future miss
            distance: :math:`d \\sin\\theta` when approaching, :math:`d` otherwise
            (the closest approach is now). Finite for ``d_min > 0``.
    """

    k: np.ndarray
    k_i: np.ndarray
    k_a: np.ndarray


class PairSelection(NamedTuple):
    """Pairs chosen per robot object i (eqs. 24, 28-31, 35); every field has shape (I,).

    Attributes:
        closest: Obstacle segment n of the smallest distance (eq. 24); among equal
            distances the one with the largest k (eqs. 30-31). -1 if i has no valid pair.
        d_min: That distance :math:`d^{\\min}_i` in m (``inf`` without a valid pair).
        threatened: Obstacle segment n with :math:`k = \\bar k_i`, among those the
            closest (eqs. 28-29). Equals ``closest`` when every k of i is 0. -1 without
            a valid pair.
        k_bar: Largest threat index :math:`\\bar k_i` (0 without a valid pair).
        lambda_d: :math:`\\lambda_D = 1/(\\bar k_i + 1)` (eq. 35).
        d_threat: Distance :math:`\\underline{d}_i` of the threatened pair in m (eq. 29).
        has_pair: Whether object i has at least one valid pair.
    """

    closest: np.ndarray
    d_min: np.ndarray
    threatened: np.ndarray
    k_bar: np.ndarray
    lambda_d: np.ndarray
    d_threat: np.ndarray
    has_pair: np.ndarray


def _scalar(func: str, name: str, value: float, *, positive: bool) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{func}: argument {name!r} must be a real number, got {value!r}") from None
    ok = np.isfinite(x) and (x > 0 if positive else x >= 0)
    if not ok:
        raise ValueError(f"{func}: argument {name!r}={value!r} must be a finite number "
                         f"{'> 0' if positive else '>= 0'}")
    return x


def threat_index(p: ArrayLike, q: ArrayLike, v_robot: ArrayLike, v_human: ArrayLike, d_min: float,
                 dt: float, k_max: float = 1e6, *, v_tol: float = 1e-9, check: bool = True) -> ThreatIndex:
    r"""Threat index :math:`k` of robot point ``p`` and human point ``q`` (eqs. 25-27).

    Computed without trigonometry: with :math:`w = Q - P` and
    :math:`v = V_r - V_h`, :math:`d\cos\theta = v \cdot w / \|v\|`, so

    .. math::

        k_I = \frac{\|v\|^2 \delta_t}{v \cdot w}, \qquad
        d \sin\theta = \Big\| w - \frac{v \cdot w}{\|v\|^2} v \Big\|.

    Cases:

    - approaching (:math:`\|v\| >` ``v_tol`` and :math:`v \cdot w > 0`): the
      formulas above; :math:`k = 0` if the miss distance exceeds :math:`D^{\min}`
      (:math:`k_A < 0`).
    - receding (:math:`\cos\theta \le 0`) or at relative rest
      (:math:`\|v\| \le` ``v_tol``): :math:`k = k_I = 0`; :math:`k_A` uses the
      miss distance :math:`d` (the pair is as close now as it will get).
    - touching (:math:`d \le` :data:`TOUCH_DISTANCE`, direction undefined):
      any relative motion counts as approaching with the largest threat,
      :math:`k = k_I =` ``k_max``, :math:`k_A = 1`; at relative rest :math:`k = 0`.
    - ``d_min = 0``: only a miss distance of exactly 0 gives :math:`k_A \ge 0`
      (:math:`k_A = 1` there, :math:`-\infty` otherwise).

    Args:
        p: Closest point on the robot, m, shape (..., 3).
        q: Closest point on the human, m, shape (..., 3).
        v_robot: Velocity of ``p``, m/s, shape (..., 3).
        v_human: Velocity of ``q``, m/s, shape (..., 3).
        d_min: Safety distance :math:`D^{\min}` in m, >= 0.
        dt: Control period :math:`\delta_t` in s, > 0.
        k_max: Cap of ``k`` and ``k_i``, > 0 (``ShieldConfig.k_max``).
        v_tol: Relative speeds at or below this (m/s) count as rest.
        check: Validate the array inputs (``False`` for known-good float arrays).

    Returns:
        :class:`ThreatIndex` with the broadcast batch shape of the inputs.

    Raises:
        ValueError: an array is not numeric, not (..., 3), not broadcastable or
            holds NaN/inf, or a scalar is out of range; the message names it.
    """
    func = "threat_index"
    d_min = _scalar(func, "d_min", d_min, positive=False)
    dt = _scalar(func, "dt", dt, positive=True)
    k_max = _scalar(func, "k_max", k_max, positive=True)
    v_tol = _scalar(func, "v_tol", v_tol, positive=False)
    if check:
        args = {name: _as_vectors(func, name, x)
                for name, x in (("p", p), ("q", q), ("v_robot", v_robot), ("v_human", v_human))}
        _require_finite(func, **args)  # up front: NaN would read as "no threat" below
        _broadcast_shape(func, **args)
        p, q, v_robot, v_human = args.values()
    w = q - p
    v = v_robot - v_human
    vv = _dot(v, v)
    vw = _dot(v, w)  # shape of the whole batch
    d = np.sqrt(_dot(w, w))
    moving = vv > v_tol * v_tol
    touching = d <= TOUCH_DISTANCE
    approaching = moving & (vw > 0.0) & ~touching
    # Miss distance of the straight-line relative motion: d sin(theta) if approaching, else d
    # (proj = 0 leaves perp = w exactly, so the norm below is d there).
    proj = np.divide(vw, vv, out=np.zeros(vw.shape), where=approaching)
    perp = w - proj[..., None] * v
    miss = np.sqrt(_dot(perp, perp))
    if d_min >= _TINY:  # a subnormal D_min would overflow; it is 0 for every purpose
        k_a = 1.0 - miss / d_min
    else:
        k_a = np.where(miss > 0.0, -np.inf, 1.0)
    # k_I = |v|^2 dt / (v.w), the denominator floored so the cap applies without overflow.
    k_i = np.divide(vv * dt, np.maximum(vw, vv * (dt / k_max)), out=np.zeros(vw.shape), where=approaching)
    np.minimum(k_i, k_max, out=k_i)
    if touching.any():
        k_i[touching & moving] = k_max
    # k = k_I (k_A + 1) where k_A >= 0, else 0 (eq. 27).
    k = np.multiply(k_i, k_a + 1.0, out=np.zeros(vw.shape), where=k_a >= 0.0)
    k = np.minimum(k, k_max, out=k) if k.ndim else np.minimum(k, k_max)  # a scalar pair gives a scalar
    return ThreatIndex(k, k_i, k_a)


def lambda_d(k_bar: ArrayLike) -> np.ndarray:
    r"""Weight of the closest-pair row, :math:`\lambda_D = 1 / (\bar k + 1)` (eq. 35).

    Args:
        k_bar: Largest threat index per object, >= 0 (``inf`` gives 0).

    Returns:
        :math:`\lambda_D \in [0, 1]`, same shape as ``k_bar``; 1 without threat.
    """
    k_bar = np.asarray(k_bar, dtype=np.float64)
    if np.isnan(k_bar).any() or (k_bar < 0).any():
        raise ValueError(f"lambda_d: argument 'k_bar' must be >= 0 and not NaN, got {k_bar}")
    return 1.0 / (k_bar + 1.0)


def _pair_array(func: str, name: str, value: ArrayLike) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{func}: argument {name!r} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{func}: argument {name!r} must have shape (I, N), got {arr.shape}")
    return arr.astype(np.float64, copy=False)


def select_pairs(distance: ArrayLike, k: ArrayLike, valid: ArrayLike | None = None) -> PairSelection:
    r"""Closest and most threatening obstacle segment of every robot object (eqs. 24, 28-31).

    For object :math:`i` over its valid pairs :math:`n`:

    .. math::

        d^{\min}_i = \min_n d_{in}, \qquad
        \bar k_i = \max_n k_{in}, \qquad
        \underline{d}_i = \min\{d_{in} \mid k_{in} = \bar k_i\}, \qquad
        \lambda_{D,i} = \frac{1}{\bar k_i + 1}.

    ``closest`` realises :math:`d^{\min}_i`, ties going to the larger
    :math:`k` (eqs. 30-31); ``threatened`` realises :math:`\underline{d}_i`.
    Remaining ties go to the smallest index. When every :math:`k_{in}` is 0 the
    threatened pair is the closest pair (all pairs tie at :math:`\bar k = 0`),
    so the threat row (eq. 37) repeats the proximity row (eq. 36).

    Args:
        distance: Distances :math:`d_{in}` in m, shape (I, N); ``inf`` allowed.
        k: Threat indices :math:`k_{in} \ge 0`, shape (I, N).
        valid: Optional boolean mask (I, N) of the pairs that exist or are in
            range; other entries are ignored (they may hold NaN).

    Returns:
        :class:`PairSelection`, arrays of shape (I,). An object without a valid
        pair has ``closest = threatened = -1``, ``d_min = d_threat = inf``,
        ``k_bar = 0``, ``lambda_d = 1`` and ``has_pair = False``.

    Raises:
        ValueError: shapes are not (I, N) or differ, or a valid entry is NaN,
            or a valid ``k`` is negative; the message names the argument.
    """
    func = "select_pairs"
    dist = _pair_array(func, "distance", distance)
    kk = _pair_array(func, "k", k)
    if kk.shape != dist.shape:
        raise ValueError(f"{func}: argument 'k' of shape {kk.shape} differs from 'distance' {dist.shape}")
    if valid is None:
        return _select_all_pairs(dist, kk)
    else:
        mask = np.asarray(valid)
        if mask.dtype != np.bool_ or mask.shape != dist.shape:
            raise ValueError(f"{func}: argument 'valid' must be a boolean array of shape {dist.shape}, "
                             f"got {mask.dtype} {mask.shape}")
    if np.isnan(dist[mask]).any():
        raise ValueError(f"{func}: argument 'distance' contains NaN in a valid pair")
    kv = kk[mask]
    if np.isnan(kv).any() or (kv < 0).any():
        raise ValueError(f"{func}: argument 'k' must be >= 0 and not NaN in valid pairs")
    n_obj, n_seg = dist.shape
    if n_seg == 0:
        none, inf, zero = np.full(n_obj, -1), np.full(n_obj, np.inf), np.zeros(n_obj)
        return PairSelection(none, inf, none.copy(), zero, lambda_d(zero), inf.copy(), np.zeros(n_obj, bool))
    rows = np.arange(n_obj)
    has_pair = mask.any(axis=1)
    # Valid distances with inf mapped to the largest float, so +inf marks only invalid pairs.
    dm = np.where(mask, np.minimum(dist, _BIG), np.inf)
    km = np.where(mask, kk, -np.inf)
    at_min = mask & (dm == dm.min(axis=1, keepdims=True))
    closest = np.argmax(np.where(at_min, km, -np.inf), axis=1)  # eqs. 30-31: ties -> larger k
    k_bar = np.where(has_pair, km.max(axis=1), 0.0)  # eq. 28
    at_kbar = mask & (km == k_bar[:, None])
    threatened = np.argmin(np.where(at_kbar, dm, np.inf), axis=1)  # eq. 29: ties -> smaller d
    closest = np.where(has_pair, closest, -1)
    threatened = np.where(has_pair, threatened, -1)
    d_min = np.where(has_pair, dist[rows, np.maximum(closest, 0)], np.inf)
    d_threat = np.where(has_pair, dist[rows, np.maximum(threatened, 0)], np.inf)
    return PairSelection(closest, d_min, threatened, k_bar, lambda_d(k_bar), d_threat, has_pair)


def _select_all_pairs(dist: np.ndarray, kk: np.ndarray) -> PairSelection:
    """:func:`select_pairs` when every pair is valid: the same result without the mask (the per-step path)."""
    if np.isnan(dist).any():
        raise ValueError("select_pairs: argument 'distance' contains NaN in a valid pair")
    if not (kk >= 0).all():
        raise ValueError("select_pairs: argument 'k' must be >= 0 and not NaN in valid pairs")
    n_obj, n_seg = dist.shape
    if n_seg == 0:
        none, inf, zero = np.full(n_obj, -1), np.full(n_obj, np.inf), np.zeros(n_obj)
        return PairSelection(none, inf, none.copy(), zero, lambda_d(zero), inf.copy(), np.zeros(n_obj, bool))
    rows = np.arange(n_obj)
    dm = np.minimum(dist, _BIG)  # inf distances tie at the largest float, as with the mask
    at_min = dm == dm.min(axis=1, keepdims=True)
    closest = np.argmax(np.where(at_min, kk, -np.inf), axis=1)  # eqs. 30-31: ties -> larger k
    k_bar = kk.max(axis=1)  # eq. 28
    threatened = np.argmin(np.where(kk == k_bar[:, None], dm, np.inf), axis=1)  # eq. 29: ties -> smaller d
    return PairSelection(closest, dist[rows, closest], threatened, k_bar, 1.0 / (k_bar + 1.0),
                         dist[rows, threatened], np.ones(n_obj, dtype=bool))


def reduce_to_objects(distance: ArrayLike, segment_object: ArrayLike, n_objects: int) -> np.ndarray:
    r"""Robot segment that realises each (object, obstacle segment) distance.

    A robot object is a set of segments (the platform outline is its 4
    edges); its distance to obstacle segment :math:`n` is
    :math:`\min_{j \in \text{object}} d_{jn}` (eq. 24 restricted to one object).

    Args:
        distance: Distances :math:`d_{jn}` in m between robot segments j and
            obstacle segments n, shape (S, N).
        segment_object: Object index of every robot segment, ints in
            ``[0, n_objects)``, shape (S,), e.g. ``[0, 0, 0, 0, 1, 2, 3]``.
        n_objects: Number of robot objects.

    Returns:
        Robot segment indices, shape (n_objects, N), int: the segment of the
        object with the smallest distance to n (the smallest index on ties),
        -1 for an object that has no segment. Gather with
        ``distance[idx, np.arange(N)]``.

    Raises:
        ValueError: bad shapes, NaN distances or object indices out of range.
    """
    func = "reduce_to_objects"
    dist = _pair_array(func, "distance", distance)
    if np.isnan(dist).any():
        raise ValueError(f"{func}: argument 'distance' contains NaN")
    obj = np.asarray(segment_object)
    if obj.dtype.kind not in "iu" or obj.shape != dist.shape[:1]:
        raise ValueError(f"{func}: argument 'segment_object' must be ints of shape ({dist.shape[0]},), "
                         f"got {obj.dtype} {obj.shape}")
    if isinstance(n_objects, bool) or not isinstance(n_objects, (int, np.integer)) or n_objects < 1:
        raise ValueError(f"{func}: argument 'n_objects' must be a positive int, got {n_objects!r}")
    if obj.size and (obj.min() < 0 or obj.max() >= n_objects):
        raise ValueError(f"{func}: argument 'segment_object' has values outside [0, {n_objects})")
    if dist.shape[0] == 0:
        return np.full((n_objects, dist.shape[1]), -1, dtype=np.intp)
    member = obj[None, :] == np.arange(n_objects)[:, None]  # (O, S)
    # Members' distances capped at the largest float so a non-member (+inf) never wins a tie.
    masked = np.where(member[:, :, None], np.minimum(dist, _BIG)[None], np.inf)  # (O, S, N)
    best = masked.argmin(axis=1)
    return np.where(member.any(axis=1)[:, None], best, -1)
