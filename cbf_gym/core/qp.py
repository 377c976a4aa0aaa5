r"""The safety QP of one robot and one control step (paper eqs. 11-13, spec section 3).

.. math::

    \min_{\nu, \delta}\ \|W(\nu - \nu_{ref})\|^2 + \beta \delta^2
    \quad \text{s.t.} \quad
    G_B \nu \le h_B \ \text{(DCBF, eq. 12)}, \quad
    G_V \nu - \delta \le h_V \ \text{(DCLF, eq. 13)}, \quad
    \delta \ge 0, \quad
    \nu_{lo} \le \nu \le \nu_{hi},

with :math:`W = \mathrm{diag}(w)` (``w = 1/limits``). :math:`\delta` exists
only when there is a DCLF row. The rows come as
:class:`~cbf_gym.core.barriers.LinearConstraint`; this module knows nothing about
what they mean.

Solution procedure (:func:`solve_safety_qp`):

1. Fast path: with a diagonal weight the minimiser over the box alone is
   :math:`\mathrm{clip}(\nu_{ref})`. If it meets every DCBF row and the DCLF
   row with :math:`\delta = 0`, it is the exact minimiser and is returned
   without calling a solver (status ``"ok"``).
2. Otherwise the QP is solved in scaled variables (:math:`z = W \nu`, the
   slacks scaled by the fourth roots of their weights), well conditioned
   whatever the limits and weights.
3. If the solver fails, reports infeasibility, or its answer violates a
   DCBF row by more than ``feasibility_tol``, the relaxed problem is solved:
   one slack :math:`\sigma_i \ge 0` per DCBF row, :math:`G_B \nu - \sigma
   \le h_B`, extra cost :math:`\rho \|\sigma\|^2` (``relax_weight``). It is
   always feasible (any point of the box is). Status ``"relaxed"``.
4. If that fails too, the safe stop (the point of the box closest to 0) is
   returned with status ``"failed"``; never the raw reference.

Every returned action lies within the bounds.

Backends: ``solver`` is a :mod:`qpsolvers` name (``"piqp"``, ``"daqp"``,
``"quadprog"``, ``"osqp"``, ...), a name registered with
:func:`register_backend` (``"piqp-dense"`` keeps a :class:`piqp.DenseSolver`
alive between calls; ``"daqp-direct"`` calls DAQP without the qpsolvers
layer), or any callable with the :class:`QPBackend` signature, which is how
tests inject a failing solver.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cbf_gym.core.barriers.barrier import LinearConstraint
from cbf_gym.config import ShieldConfig

__all__ = [
    "QPResult",
    "QPBackend",
    "PiqpDenseBackend",
    "DaqpBackend",
    "solve_safety_qp",
    "check_solution",
    "register_backend",
    "BACKENDS",
    "SOLVER_OPTIONS",
    "QP_STATUSES",
]

_DEFAULTS = ShieldConfig()

#: Statuses of :class:`QPResult`.
QP_STATUSES = ("ok", "relaxed", "failed")

#: Default options passed to :func:`qpsolvers.solve_qp` per backend. OSQP's own
#: tolerances (1e-3) are far looser than the rows' scale, so they are tightened
#: and the solution polished. Its Ruiz scaling is switched off: the problem is
#: already scaled (z = W nu), and with it the relaxed problem (slack weight
#: 1e6) runs into the iteration limit. The other backends' defaults are tight.
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    # PIQP stops on a duality gap of 1e-8 by default, which leaves up to ~1e-4 rad/s on actions at a
    # bound; 1e-10 costs about one interior-point iteration and brings it to ~1e-7 (bench_qp.py).
    "piqp": {"eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-10},
    "osqp": {"eps_abs": 1e-8, "eps_rel": 1e-8, "polishing": True, "scaling": 0, "max_iter": 20000,
             "raise_error": False},
}


class QPBackend(Protocol):
    r"""A QP solver: minimise :math:`\tfrac12 x^T P x + c^T x` s.t. :math:`G x \le h`, :math:`lb \le x \le ub`.

    ``P`` is dense (n, n), ``G`` dense (m, n) or ``None`` when m = 0; the
    return value is the solution (n,) or ``None`` when no solution was found.
    Exceptions are allowed and are treated like ``None``.
    """

    def __call__(self, P: np.ndarray, c: np.ndarray, G: np.ndarray | None, h: np.ndarray | None,
                 lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None: ...


def _qpsolvers_backend(name: str, options: Mapping[str, Any]) -> QPBackend:
    import qpsolvers

    if name in qpsolvers.dense_solvers or name not in qpsolvers.sparse_solvers:
        def solve(P: np.ndarray, c: np.ndarray, G: np.ndarray | None, h: np.ndarray | None,
                  lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None:
            return qpsolvers.solve_qp(P, c, G, h, lb=lb, ub=ub, solver=name, **options)
    else:  # sparse-only backends (osqp, ...): hand them CSC matrices instead of a conversion warning
        from scipy import sparse

        def solve(P: np.ndarray, c: np.ndarray, G: np.ndarray | None, h: np.ndarray | None,
                  lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None:
            G_sparse = None if G is None else sparse.csc_matrix(G)
            return qpsolvers.solve_qp(sparse.csc_matrix(P), c, G_sparse, h, lb=lb, ub=ub, solver=name, **options)

    solve.__name__ = name
    return solve


class PiqpDenseBackend:
    r"""PIQP's dense interior-point solver, set up once per problem size and then ``update``-d.

    Avoids the per-call construction of :func:`qpsolvers.solve_qp` (and of a
    new :class:`piqp.DenseSolver`). One solver is kept per (n, m) shape, since
    the number of DCBF rows varies from step to step. Not thread-safe.
    """

    __name__ = "piqp-dense"

    def __init__(self, **settings: Any) -> None:
        self.settings = {**SOLVER_OPTIONS["piqp"], **settings}
        self._solvers: dict[tuple[int, int], Any] = {}

    def __call__(self, P: np.ndarray, c: np.ndarray, G: np.ndarray | None, h: np.ndarray | None,
                 lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None:
        import piqp

        n = c.shape[0]
        if G is None:
            G, h = np.zeros((0, n)), np.zeros(0)
        key = (n, G.shape[0])
        P_f, G_f = np.asfortranarray(P), np.asfortranarray(G)
        solver = self._solvers.get(key)
        if solver is None:
            solver = piqp.DenseSolver()
            for name, value in self.settings.items():
                setattr(solver.settings, name, value)
            solver.setup(P_f, c, None, None, G_f, None, h, lb, ub)
            self._solvers[key] = solver
        else:
            solver.update(P=P_f, c=c, G=G_f, h_u=h, x_l=lb, x_u=ub)
        status = solver.solve()
        if status != piqp.PIQP_SOLVED:
            return None
        return np.array(solver.result.x)


class DaqpBackend:
    r"""DAQP's dual active-set solver (Arnström, Bemporad & Axehill 2022) called without :mod:`qpsolvers`.

    The same ``daqp.solve`` call as qpsolvers' ``"daqp"`` interface makes (the
    box as DAQP's simple bounds, then the rows :math:`G x \le h` with lower
    bound -1e30), so it returns the same solution, without qpsolvers'
    problem checks and conversions (their cost: ``docs/benchmarks.md``).
    An active-set method ends on an exact KKT point (to rounding), so
    ``QPResult.active`` is crisp. Registered as ``"daqp-direct"``.
    """

    __name__ = "daqp-direct"

    def __init__(self, **settings: Any) -> None:
        self.settings = dict(settings)

    @staticmethod
    def check_available() -> None:
        """``ValueError`` when the ``daqp`` package is missing (checked once, when the name is resolved)."""
        try:
            import daqp  # noqa: F401
        except ImportError:
            raise ValueError("solver='daqp-direct' needs the 'daqp' package (pip install daqp)") from None

    def __call__(self, P: np.ndarray, c: np.ndarray, G: np.ndarray | None, h: np.ndarray | None,
                 lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None:
        import daqp

        n = c.shape[0]
        if G is None:
            G, h = np.zeros((0, n)), np.zeros(0)
        m = G.shape[0]
        upper = np.concatenate([ub, h])
        lower = np.concatenate([lb, np.full(m, -1e30)])
        x, _, exitflag, _ = daqp.solve(P, c, G, upper, lower, np.zeros(n + m, dtype=np.intc), **self.settings)
        return x if exitflag > 0 else None


#: Named backends that are not plain :mod:`qpsolvers` names.
BACKENDS: dict[str, QPBackend] = {"piqp-dense": PiqpDenseBackend(), "daqp-direct": DaqpBackend()}


def register_backend(name: str, backend: QPBackend) -> None:
    """Make ``backend`` available as ``solve_safety_qp(..., solver=name)`` (and ``ShieldConfig.solver``)."""
    BACKENDS[name] = backend
    _CHECKED.discard(name)


_BACKEND_CACHE: dict[str, QPBackend] = {}
_CHECKED: set[str] = set()


def _resolve(solver: str | QPBackend, options: Mapping[str, Any] | None) -> tuple[QPBackend, str]:
    if callable(solver):
        return solver, getattr(solver, "__name__", type(solver).__name__)
    if solver in BACKENDS:
        backend = BACKENDS[solver]
        if solver not in _CHECKED:  # a missing package must not turn into "failed" at every step
            check = getattr(backend, "check_available", None)
            if check is not None:
                check()
            _CHECKED.add(solver)
        return backend, solver
    if solver not in _BACKEND_CACHE:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:  # a typo must not turn into "failed" at every step
            raise ValueError(f"solver={solver!r}: not installed; available: "
                             f"{sorted(qpsolvers.available_solvers) + sorted(BACKENDS)}")
    if options is not None:
        return _qpsolvers_backend(solver, options), solver
    backend = _BACKEND_CACHE.get(solver)
    if backend is None:
        backend = _qpsolvers_backend(solver, SOLVER_OPTIONS.get(solver, {}))
        _BACKEND_CACHE[solver] = backend
    return backend, solver


@dataclass(frozen=True)
class QPResult:
    r"""Outcome of :func:`solve_safety_qp`.

    Attributes:
        action: The action :math:`\nu` to apply, shape (n_nu,), always within the bounds.
        status: ``"ok"`` (all rows hold), ``"relaxed"`` (the per-row slack
            problem was solved; ``row_slack`` says by how much each row is
            violated) or ``"failed"`` (``action`` is the safe stop).
        active: DCBF rows with residual :math:`h - G\nu \le` ``active_tol``, shape (m,) bool.
        slack: DCLF slack :math:`\delta = \max(0, G_V \nu - h_V)` (m); 0 without a DCLF row.
        row_slack: Violation :math:`\max(0, G_B \nu - h_B)` of every DCBF row,
            shape (m,); zeros when ``status == "ok"``.
        residual: :math:`h_B - G_B \nu`, shape (m,) (>= 0 where a row holds).
        solve_time: Wall time spent in solver calls (s); 0 on the fast path.
        n_rows: Number of DCBF rows m.
        solver: Name of the backend used (``"none"`` on the fast path).
    """

    action: np.ndarray
    status: str
    active: np.ndarray
    slack: float
    row_slack: np.ndarray
    residual: np.ndarray
    solve_time: float
    n_rows: int
    solver: str

    @property
    def ok(self) -> bool:
        """Whether every row holds (status ``"ok"``)."""
        return self.status == "ok"


def _check_vector(name: str, value: Any, n: int | None) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim != 1 or (n is not None and array.shape[0] != n):
        raise ValueError(f"{name} must have shape ({'n_nu' if n is None else n},), got {array.shape}")
    # one dot product finds NaN/inf (it only overflows for |x| > 1e154: then check exactly)
    if not math.isfinite(array @ array) and not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or inf")
    return array


_min = np.minimum.reduce


def _check_rows(name: str, rows: LinearConstraint | None, n: int) -> LinearConstraint | None:
    if rows is None:
        return None
    if not isinstance(rows, LinearConstraint):
        raise ValueError(f"{name} must be a LinearConstraint or None, got {type(rows).__name__}")
    if rows.G.shape[1] != n:
        raise ValueError(f"{name} has {rows.G.shape[1]} columns for an action of size {n}")
    return rows if rows.G.shape[0] else None


def solve_safety_qp(nu_ref: np.ndarray, weights: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                    barrier: LinearConstraint | None = None, dclf: LinearConstraint | None = None,
                    beta: float = _DEFAULTS.beta, relax_weight: float = _DEFAULTS.relax_weight,
                    solver: str | QPBackend = _DEFAULTS.solver, active_tol: float = _DEFAULTS.active_tol,
                    *, feasibility_tol: float = 1e-6, fast_path: bool = True,
                    solver_options: Mapping[str, Any] | None = None, check: bool = True,
                    hard: LinearConstraint | None = None) -> QPResult:
    r"""Closest action to ``nu_ref`` that keeps every DCBF row (eq. 11), relaxed if it must be.

    Args:
        nu_ref: Reference action :math:`\bar\nu`, shape (n_nu,); must be finite.
        weights: Diagonal of :math:`W` (> 0), shape (n_nu,); the spec uses ``1/limits``.
        lower: Lower bounds of the action, shape (n_nu,).
        upper: Upper bounds, shape (n_nu,), ``lower <= upper``.
        barrier: DCBF rows :math:`G_B \nu \le h_B`, or ``None``.
        dclf: DCLF rows read as :math:`G_V \nu - \delta \le h_V` (the slack
            column is added here), or ``None`` / no rows when inactive.
        beta: Weight :math:`\beta > 0` of :math:`\delta^2`.
        relax_weight: Weight :math:`\rho > 0` of :math:`\|\sigma\|^2` in the relaxed problem.
        solver: Backend name or :class:`QPBackend` callable.
        active_tol: A row with residual at most this is reported active.
        feasibility_tol: Largest row violation accepted from a solver before
            falling back to the relaxed problem.
        fast_path: Return the clipped reference without a solver call when it
            is feasible (exact); ``False`` forces a solve (tests, benchmarks).
        solver_options: Options forwarded to :func:`qpsolvers.solve_qp`
            (default: :data:`SOLVER_OPTIONS` of the backend).
        hard: Rows :math:`G_H \nu \le h_H` that are never relaxed (passive
            safety: a robot point close to an obstacle never moves towards
            it), or ``None``. They hold in the ``ok`` and the ``relaxed``
            answer alike; the caller makes sure the safe stop meets them
            (:math:`h_H \ge 0`), and a solve that breaks them ends in the
            safe stop, ``failed``. The report's rows are the DCBF rows only.
        check: Validate the arguments. ``False`` (the safety filter, which
            built them this step) trusts them: float arrays of shape (n_nu,),
            finite, ``weights > 0``, ``lower <= upper``, the parameters in range
            and the rows :class:`LinearConstraint` of ``n_nu`` columns.

    Raises:
        ValueError: Non-finite ``nu_ref`` (or other argument), wrong shapes,
            ``lower > upper``, non-positive weights.
    """
    if check:
        w = _check_vector("weights", weights, None)
        n = w.shape[0]
        nu_ref = _check_vector("nu_ref", nu_ref, n)
        lo = _check_vector("lower", lower, n)
        hi = _check_vector("upper", upper, n)
        if not _min(w) > 0:
            raise ValueError("weights must be > 0")
        if not _min(hi - lo) >= 0:
            raise ValueError("lower must be <= upper componentwise")
        if not (0 < beta < math.inf and 0 < relax_weight < math.inf and active_tol >= 0 and feasibility_tol >= 0):
            raise ValueError(f"need finite beta > 0, relax_weight > 0, tolerances >= 0; got beta={beta!r}, "
                             f"relax_weight={relax_weight!r}, active_tol={active_tol!r}, "
                             f"feasibility_tol={feasibility_tol!r}")
        bar = _check_rows("barrier", barrier, n)
        lyap = _check_rows("dclf", dclf, n)
        firm = _check_rows("hard", hard, n)
    else:
        w, lo, hi = weights, lower, upper
        n = w.shape[0]
        bar = barrier if barrier is not None and barrier.G.shape[0] else None
        lyap = dclf if dclf is not None and dclf.G.shape[0] else None
        firm = hard if hard is not None and hard.G.shape[0] else None
    G_b = bar.G if bar is not None else np.zeros((0, n))
    h_b = bar.h if bar is not None else np.zeros(0)

    if fast_path:
        clipped = np.minimum(np.maximum(nu_ref, lo), hi)
        residual = h_b - G_b @ clipped
        if (bar is None or _min(residual) >= 0.0) and (lyap is None or _min(lyap.h - lyap.G @ clipped) >= 0.0) \
                and (firm is None or _min(firm.h - firm.G @ clipped) >= 0.0):
            return _result(clipped, residual, "ok", lyap, active_tol, 0.0, "none")

    def holds(rows: LinearConstraint | None, action: np.ndarray) -> bool:
        return rows is None or _min(rows.h - rows.G @ action) >= -feasibility_tol

    backend, name = _resolve(solver, solver_options)
    problem = _Problem(nu_ref, w, lo, hi, G_b, h_b, lyap, beta, firm)
    start = time.perf_counter()
    action = problem.solve(backend, relax_weight=None)
    solve_time = time.perf_counter() - start
    if action is not None:
        residual = h_b - G_b @ action
        if (bar is None or _min(residual) >= -feasibility_tol) and holds(firm, action):
            return _result(action, residual, "ok", lyap, active_tol, solve_time, name)
    start = time.perf_counter()
    action = problem.solve(backend, relax_weight=relax_weight)
    solve_time += time.perf_counter() - start
    status = "relaxed"
    if action is None or not holds(firm, action):
        action, status = np.minimum(np.maximum(np.zeros(n), lo), hi), "failed"  # the safe stop
    return _result(action, h_b - G_b @ action, status, lyap, active_tol, solve_time, name)


class _Problem:
    r"""The QP in scaled variables :math:`x = (z, [\delta'], [\sigma'])`.

    :math:`z = W \nu`, :math:`\delta' = \beta^{1/4}\delta`, :math:`\sigma' = \rho^{1/4}\sigma`, so that

    .. math::

        \tfrac12\big(\|z - z_{ref}\|^2 + \sqrt\beta\,\delta'^2 + \sqrt\rho\,\|\sigma'\|^2\big)
        = \tfrac12\big(\|W(\nu - \nu_{ref})\|^2 + \beta\delta^2 + \rho\|\sigma\|^2\big)

    (half of eq. 11's cost, same minimiser), with rows
    :math:`G W^{-1} z - \beta^{-1/4}\delta' \le h`. The fourth root splits a
    slack weight of 1e6 evenly between the Hessian and the rows: unscaled,
    quadprog declares large relaxed problems inconsistent; fully scaled
    (:math:`P = I`), PIQP fails on some. Slacks get a finite upper bound that
    no minimiser reaches, since some backends turn bounds into rows.
    """

    def __init__(self, nu_ref: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray, G_b: np.ndarray,
                 h_b: np.ndarray, lyap: LinearConstraint | None, beta: float,
                 hard: LinearConstraint | None = None) -> None:
        self.n = nu_ref.shape[0]
        self.w = w
        self.lo, self.hi = lo, hi
        self.z_ref = w * nu_ref
        self.G_b, self.h_b = G_b, h_b
        self.lyap = lyap
        self.beta = beta
        self.hard = hard  # rows without a slack, in every solve

    def _slack_cap(self, G: np.ndarray, h: np.ndarray) -> float:
        # sup over the box of max_i (G nu - h)_i, plus a margin: a bound no optimal slack reaches
        reach = np.maximum(np.abs(self.lo), np.abs(self.hi))  # largest |nu_j| in the box
        return float(max(0.0, (np.abs(G) @ reach - h).max()) + 1.0)

    def solve(self, backend: QPBackend, relax_weight: float | None) -> np.ndarray | None:
        n, m = self.n, self.G_b.shape[0]
        k = 0 if self.lyap is None else self.lyap.G.shape[0]
        s = m if relax_weight is not None else 0
        nd = 1 if k else 0
        nx = n + nd + s
        if nx == n and self.hard is not None:  # rows and hard rows, no slack
            G_all = np.vstack([self.G_b, self.hard.G]) / self.w
            return self._call(backend, np.eye(n), -self.z_ref, G_all, np.concatenate([self.h_b, self.hard.h]),
                              self.w * self.lo, self.w * self.hi)
        if nx == n:  # DCBF rows and bounds only (the common case): the same data, assembled in fewer steps
            G_only = self.G_b / self.w if m else None
            return self._call(backend, np.eye(n), -self.z_ref, G_only, self.h_b.copy() if m else None,
                              self.w * self.lo, self.w * self.hi)
        c = np.zeros(nx)
        c[:n] = -self.z_ref
        lb = np.zeros(nx)
        ub = np.empty(nx)
        lb[:n] = self.w * self.lo
        ub[:n] = self.w * self.hi
        G = np.zeros((m + k, nx))
        h = np.empty(m + k)
        G[:m, :n] = self.G_b / self.w
        h[:m] = self.h_b
        P = np.eye(nx)
        if k:
            assert self.lyap is not None
            scale = self.beta**0.25
            P[n, n] = scale * scale
            G[m:, :n] = self.lyap.G / self.w
            G[m:, n] = -1.0 / scale
            h[m:] = self.lyap.h
            ub[n] = scale * self._slack_cap(self.lyap.G, self.lyap.h)
        if s:
            assert relax_weight is not None
            scale = relax_weight**0.25
            slack = n + nd + np.arange(m)
            P[slack, slack] = scale * scale
            G[np.arange(m), slack] = -1.0 / scale
            ub[n + nd:] = scale * self._slack_cap(self.G_b, self.h_b)
        if self.hard is not None:
            G_h = np.zeros((self.hard.G.shape[0], nx))
            G_h[:, :n] = self.hard.G / self.w
            G, h = np.vstack([G, G_h]), np.concatenate([h, self.hard.h])
        rows = G.shape[0]
        return self._call(backend, P, c, G if rows else None, h if rows else None, lb, ub)

    def _call(self, backend: QPBackend, P: np.ndarray, c: np.ndarray, G: np.ndarray | None, h: np.ndarray | None,
              lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None:
        try:
            x = backend(P, c, G, h, lb, ub)
        except Exception:  # noqa: BLE001 - any solver error means "no solution"; the caller falls back
            return None
        if x is None:
            return None
        x = np.asarray(x, dtype=float)
        if x.shape != c.shape or not np.isfinite(x).all():
            return None
        n = self.n
        return np.minimum(np.maximum(x[:n] / self.w, self.lo), self.hi)


def _result(action: np.ndarray, residual: np.ndarray, status: str, lyap: LinearConstraint | None,
            active_tol: float, solve_time: float, solver: str) -> QPResult:
    row_slack = np.zeros(residual.shape[0]) if status == "ok" else np.maximum(-residual, 0.0)
    slack = 0.0 if lyap is None else max(0.0, -float(_min(lyap.h - lyap.G @ action)))
    return QPResult(action=action, status=status, active=residual <= active_tol, slack=slack,
                    row_slack=row_slack, residual=residual, solve_time=solve_time, n_rows=int(residual.shape[0]),
                    solver=solver)


def check_solution(result: QPResult, barrier: LinearConstraint | None, tol: float = 0.0,
                   lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> float:
    r"""Largest violation of ``barrier`` (and of the bounds, if given) by ``result.action`` beyond ``tol``.

    .. math::

        \max\big(0,\ \max_i (G\nu - h)_i - tol,\ \max_j (lo_j - \nu_j) - tol,\ \max_j (\nu_j - hi_j) - tol\big)

    0.0 means every row (and bound) holds within ``tol``.
    """
    nu = result.action
    worst = 0.0
    if barrier is not None and barrier.n_rows:
        worst = max(worst, float((barrier.G @ nu - barrier.h).max()) - tol)
    if lower is not None:
        worst = max(worst, float((np.asarray(lower) - nu).max()) - tol)
    if upper is not None:
        worst = max(worst, float((nu - np.asarray(upper)).max()) - tol)
    return max(0.0, worst)
