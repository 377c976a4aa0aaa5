r"""Closest points of two line segments, batched (paper Sec. 4.1, eqs. 14-24).

A robot link or platform edge :math:`\mathcal{A}\mathcal{B}` and a human
skeleton segment :math:`\mathcal{C}\mathcal{D}` are parametrised as

.. math::

    P(s) = \mathcal{A} + s(\mathcal{B} - \mathcal{A}), \qquad
    Q(t) = \mathcal{C} + t(\mathcal{D} - \mathcal{C}), \qquad s, t \in [0, 1]
    \qquad \text{(eqs. 14, 15)}

and their distance is the square root of the optimum of the convex program

.. math::

    \min_{s, t \in [0, 1]} f(s, t) = \|P(s) - Q(t)\|^2 \qquad \text{(eqs. 16, 17).}

The KKT system of its Lagrangian (eq. 18) is

.. math::

    \partial_s L &= 2 \overrightarrow{AB}^T(\overrightarrow{CA} + s\overrightarrow{AB}
        - t\overrightarrow{CD}) + \lambda_2 - \lambda_1 = 0 && \text{(eq. 19)} \\
    \partial_t L &= -2 \overrightarrow{CD}^T(\overrightarrow{CA} + s\overrightarrow{AB}
        - t\overrightarrow{CD}) + \lambda_4 - \lambda_3 = 0 && \text{(eq. 20)} \\
    s, t &\in [0, 1], \quad \lambda_j \ge 0, \quad
    \lambda_1 s = \lambda_2(s - 1) = \lambda_3 t = \lambda_4(t - 1) = 0
        && \text{(eqs. 21-23).}

Because :math:`f` is a convex quadratic in two variables, the KKT point has a
closed form (Ericson, *Real-Time Collision Detection*, Sec. 5.1.9): take the
stationary point of the two infinite lines, clamp :math:`s` to :math:`[0, 1]`,
take the best :math:`t` for it, and if that :math:`t` leaves :math:`[0, 1]`
clamp it and re-project :math:`s`. Since the box constraints act on one
variable each, (19)-(23) say exactly that each coordinate is the clamped 1-D
minimiser of :math:`f` given the other; the last step makes this true of
:math:`s` by construction and Ericson's argument shows it stays true of
:math:`t`. All pairs are solved at once with ``np.where``/``np.clip``: there is
no per-pair branch and no case analysis of the segments' relative pose (the
paper's point against refs. 22 and 28).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["SegmentDistance", "segment_distance", "ZERO_LENGTH_SQ", "PARALLEL_SIN_SQ"]

if hasattr(np, "vecdot"):  # numpy >= 2.0
    _dot = np.vecdot
else:  # pragma: no cover
    def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.einsum("...i,...i->...", x, y)

#: Squared length (m^2) below which a segment is treated as a point.
ZERO_LENGTH_SQ = 1e-30

#: Floor of :math:`\sin^2` of the lines' angle in the stationary point's denominator.
#: The rounding error of :math:`\|u\|^2\|v\|^2 - (u \cdot v)^2` is at most about
#: :math:`3 \times 10^{-15} \|u\|^2\|v\|^2`, under this floor.
PARALLEL_SIN_SQ = 1e-13

_TINY = np.finfo(np.float64).tiny
_min, _max = np.minimum, np.maximum


class SegmentDistance(NamedTuple):
    """Closest points of segment pairs; batch shape ``(...)`` is the broadcast of the inputs'.

    Attributes:
        distance: :math:`\\|P - Q\\| = \\sqrt{f^*}` in m, shape (...) (eq. 24 before the inf).
        s: Parameter of ``p`` on ``a -> b``, in [0, 1], shape (...).
        t: Parameter of ``q`` on ``c -> d``, in [0, 1], shape (...).
        p: Closest point :math:`P(s) = A + s(B - A)` in m, shape (..., 3).
        q: Closest point :math:`Q(t) = C + t(D - C)` in m, shape (..., 3).
    """

    distance: np.ndarray
    s: np.ndarray
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray


def _as_vectors(func: str, name: str, value: ArrayLike) -> np.ndarray:
    """``value`` as a float64 array of shape (..., 3), or ``ValueError`` naming ``name``.

    Finiteness is checked separately (:func:`_require_finite`), so callers can
    defer that scan to the failure path.
    """
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested sequences
        raise ValueError(f"{func}: argument {name!r} is not a numeric array ({exc})") from None
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{func}: argument {name!r} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{func}: argument {name!r} must have shape (..., 3), got {arr.shape}")
    return arr.astype(np.float64, copy=False)


def _require_finite(func: str, **arrays: np.ndarray) -> None:
    """``ValueError`` naming the first of ``arrays`` that holds NaN or inf."""
    for name, arr in arrays.items():
        if not np.isfinite(arr).all():
            what = "NaN" if np.isnan(arr).any() else "inf"
            raise ValueError(f"{func}: argument {name!r} contains {what}")


def _broadcast_shape(func: str, **arrays: np.ndarray) -> tuple[int, ...]:
    """Broadcast shape of ``arrays``, or ``ValueError`` naming the first argument that does not fit."""
    shape: tuple[int, ...] = ()
    seen: list[str] = []
    for name, arr in arrays.items():
        try:
            shape = np.broadcast_shapes(shape, arr.shape)
        except ValueError:
            raise ValueError(
                f"{func}: argument {name!r} of shape {arr.shape} does not broadcast against "
                f"{', '.join(repr(s) for s in seen)} (broadcast shape {shape})"
            ) from None
        seen.append(name)
    return shape


def segment_distance(a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike, *,
                     check: bool = True) -> SegmentDistance:
    r"""Closest points and distance of segments ``a -> b`` and ``c -> d`` (eqs. 14-24).

    With :math:`u = B - A`, :math:`v = D - C`, :math:`r = A - C` and the
    dot products :math:`\alpha = u \cdot u`, :math:`\beta = u \cdot v`,
    :math:`\gamma = u \cdot r`, :math:`\epsilon = v \cdot v`,
    :math:`\phi = v \cdot r`, the objective of eq. 17 is

    .. math::

        f(s, t) = \alpha s^2 - 2\beta s t + \epsilon t^2 + 2\gamma s - 2\phi t + r \cdot r,

    and each coordinate's minimiser given the other (eqs. 19, 20 with the
    multipliers of the active bound) is

    .. math::

        s(t) = \mathrm{clip}\Big(\frac{\beta t - \gamma}{\alpha}\Big), \qquad
        t(s) = \mathrm{clip}\Big(\frac{\beta s + \phi}{\epsilon}\Big).

    The solution starts from the lines' stationary point
    :math:`s_0 = \mathrm{clip}\big((\beta\phi - \gamma\epsilon) / (\alpha\epsilon - \beta^2)\big)`,
    then sets :math:`t = t(s_0)` and :math:`s = s(t)` (Ericson 5.1.9).

    Degenerate pairs get a minimiser too (it is not unique there): a
    zero-length segment (:math:`\alpha` or :math:`\epsilon` at most
    :data:`ZERO_LENGTH_SQ`) has parameter 0. For (near-)parallel segments,
    collinear overlap included, the denominator
    :math:`\alpha\epsilon - \beta^2 = \alpha\epsilon \sin^2` is floored at
    :data:`PARALLEL_SIN_SQ` :math:`\alpha\epsilon`, so :math:`s_0` goes to the
    end the numerator points to (any :math:`s_0` is exact for parallel
    lines); the residual of eqs. 19-20 stays below about :math:`2 \cdot`
    :data:`PARALLEL_SIN_SQ` :math:`\|u\|\|v\|` (m^2) and the distance error
    below :math:`\sqrt{\text{PARALLEL\_SIN\_SQ}}\,\|u\|` (0.3 um per metre of segment).

    Args:
        a: Start points of the first segments (robot), m, shape (..., 3).
        b: End points of the first segments, m, shape (..., 3).
        c: Start points of the second segments (human), m, shape (..., 3).
        d: End points of the second segments, m, shape (..., 3).
        check: Validate the inputs (numeric, last dimension 3, broadcastable,
            finite). The finiteness scan runs only if the result is not finite,
            so this is cheap; ``False`` skips it all for the
            per-step hot path, and the inputs must then already be finite float
            arrays of shape (..., 3) that broadcast.

    Returns:
        :class:`SegmentDistance` with the broadcast batch shape, e.g. robot
        segments of shape (R, 1, 3) against obstacle segments (1, H, 3) give
        ``distance`` (R, H) and ``p``, ``q`` (R, H, 3); a single pair gives
        scalars and points of shape (3,).

    Examples:
        >>> r = segment_distance([0, 0, 0], [1, 0, 0], [0.5, 1, -1], [0.5, 1, 1])
        >>> float(r.distance), float(r.s), float(r.t)
        (1.0, 0.5, 0.5)

    Raises:
        ValueError: (only with ``check=True``) an argument is not numeric, its
            last dimension is not 3, the shapes do not broadcast, or it
            contains NaN or inf; the message names the argument.
    """
    if not check:
        return _closest_points(a, b, c, d)
    func = "segment_distance"
    args = {name: _as_vectors(func, name, x) for name, x in (("a", a), ("b", b), ("c", c), ("d", d))}
    try:
        with np.errstate(all="ignore"):
            result = _closest_points(**args)
    except ValueError:
        _broadcast_shape(func, **args)  # names the argument that does not broadcast
        raise
    # Any NaN or inf input makes p or q, hence the distance, non-finite: scan only then.
    if not np.isfinite(result.distance).all():
        _require_finite(func, **args)
        raise ValueError(f"{func}: the distance overflowed (coordinates too large)")
    return result


def _closest_points(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> SegmentDistance:
    """The kernel of :func:`segment_distance`, without validation."""
    u = b - a
    v = d - c
    r = a - c
    alpha = _dot(u, u)
    eps = _dot(v, v)
    beta = _dot(u, v)
    gamma = _dot(u, r)
    phi = _dot(v, r)
    # Dividing by inf gives parameter 0 for a point without a branch.
    alpha_div = np.where(alpha > ZERO_LENGTH_SQ, alpha, np.inf)
    eps_div = np.where(eps > ZERO_LENGTH_SQ, eps, np.inf)
    alpha_eps = alpha * eps
    # Floored denominator: (near-)parallel lines get the end their numerator points to.
    denom = np.maximum(alpha_eps - beta * beta, PARALLEL_SIN_SQ * alpha_eps + _TINY)
    # np.minimum(np.maximum(x, 0), 1) is np.clip(x, 0, 1) without its Python wrapper (same values).
    s = _min(_max((beta * phi - gamma * eps) / denom, 0.0), 1.0)  # lines' stationary point, clamped
    t = _min(_max((beta * s + phi) / eps_div, 0.0), 1.0)  # best t for it, clamped
    s = _min(_max((beta * t - gamma) / alpha_div, 0.0), 1.0)  # re-projection onto the first segment
    p = s[..., None] * u
    p += a
    q = t[..., None] * v
    q += c
    diff = p - q
    distance = np.sqrt(_dot(diff, diff))
    return SegmentDistance(distance, s, t, p, q)
