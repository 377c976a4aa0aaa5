"""The safety QP (paper eq. 11-13) and the action bounds: fast path, optimality against independent
solvers, backend agreement, relaxation, injected failures, DCLF progress, validation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize, nnls

from cbf_gym.core.barriers import DistanceBarrier, GoalLyapunov, LinearConstraint
from cbf_gym.config import RobotConfig, ShieldConfig, WorldConfig
from cbf_gym.core.limits import ActionBounds, action_bounds, action_weights
from cbf_gym.core.qp import DaqpBackend, PiqpDenseBackend, QPResult, check_solution, solve_safety_qp

CFG = ShieldConfig()
ROBOT = RobotConfig()
DT = 0.1
W = action_weights(ROBOT)
LOWER, UPPER = action_bounds(np.zeros(7), DT, ROBOT)
BACKENDS = ["piqp", "daqp", "quadprog", "osqp", "piqp-dense", "daqp-direct"]
TOL = 1e-6

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # qpsolvers' sparse-conversion notes for osqp


def qp(nu_ref: np.ndarray, barrier: LinearConstraint | None = None, dclf: LinearConstraint | None = None,
       lower: np.ndarray = LOWER, upper: np.ndarray = UPPER, **kwargs: object) -> QPResult:
    return solve_safety_qp(nu_ref, W, lower, upper, barrier, dclf, CFG.beta, CFG.relax_weight, **kwargs)


def random_rows(rng: np.random.Generator, m: int = 8, margin: float = 0.05) -> tuple[LinearConstraint, np.ndarray]:
    """Realistic DCBF rows (random pairs, Jacobians of wheel/arm scale) that a known point satisfies."""
    normal = rng.normal(size=(m, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    jac = np.concatenate([rng.normal(scale=0.03, size=(m, 3, 4)), rng.normal(scale=0.5, size=(m, 3, 7))], axis=2)
    v_h = rng.normal(scale=1.0, size=(m, 3))
    d = rng.uniform(0.4, 1.5, m)
    con = DistanceBarrier(d, normal, jac, v_h, WorldConfig().d_min).constraint(DT, CFG.gamma)
    inside = rng.uniform(LOWER, UPPER) * 0.5  # make this point feasible with a margin
    h = np.maximum(con.h, con.G @ inside + margin)
    return LinearConstraint(con.G, h), inside


def violating_reference(rng: np.random.Generator, con: LinearConstraint) -> np.ndarray:
    for _ in range(1000):
        nu_ref = rng.uniform(LOWER, UPPER)
        if (con.G @ nu_ref > con.h).any():
            return nu_ref
    raise AssertionError("no violating reference found")


def objective(nu: np.ndarray, nu_ref: np.ndarray) -> float:
    return float(np.sum((W * (nu - nu_ref)) ** 2))


# --- bounds (cbf_gym.core.limits) ---------------------------------------------------------------------


def test_action_bounds_match_the_paper_limits_and_contain_zero() -> None:
    lo, hi = action_bounds(np.zeros(7), DT, ROBOT)
    np.testing.assert_allclose(hi[:4], 10.0)
    np.testing.assert_allclose(hi[4:], np.deg2rad([85, 85, 100, 75, 130, 135, 135]))
    np.testing.assert_allclose(lo, -hi)


def test_action_bounds_one_step_position_limit() -> None:
    q_lim = np.deg2rad([170, 120, 170, 120, 170, 120, 175])
    q = q_lim - 0.01  # 0.01 rad below every upper limit
    lo, hi = action_bounds(q, DT, ROBOT)
    np.testing.assert_allclose(hi[4:], 0.01 / DT)
    np.testing.assert_allclose(lo[4:], -np.deg2rad([85, 85, 100, 75, 130, 135, 135]))
    assert np.all(q + DT * hi[4:] <= q_lim + 1e-12)


def test_action_bounds_outside_limit_allow_only_return_and_zero() -> None:
    q_lim = np.deg2rad([170, 120, 170, 120, 170, 120, 175])
    q = np.zeros(7)
    q[1] = q_lim[1] + 0.02  # past the upper limit
    q[3] = -q_lim[3] - 0.02  # past the lower limit
    b = action_bounds(q, DT, ROBOT)
    assert b.upper[4 + 1] == 0.0 and b.lower[4 + 1] < 0.0
    assert b.lower[4 + 3] == 0.0 and b.upper[4 + 3] > 0.0
    assert np.all(b.lower <= 0.0) and np.all(b.upper >= 0.0)
    np.testing.assert_array_equal(b.safe_stop(), 0.0)
    assert isinstance(b, ActionBounds) and b.contains(np.zeros(11))


def test_action_bounds_validation() -> None:
    with pytest.raises(ValueError, match="q_arm"):
        action_bounds(np.zeros(6), DT)
    with pytest.raises(ValueError, match="q_arm"):
        action_bounds(np.full(7, np.nan), DT)
    with pytest.raises(ValueError, match="dt"):
        action_bounds(np.zeros(7), 0.0)


# --- fast path ----------------------------------------------------------------------------------


def test_no_rows_returns_reference() -> None:
    nu_ref = np.linspace(-1, 1, 11)
    res = qp(nu_ref)
    np.testing.assert_array_equal(res.action, nu_ref)
    assert res.status == "ok" and res.solver == "none" and res.solve_time == 0.0 and res.n_rows == 0


@pytest.mark.parametrize("solver", BACKENDS)
def test_inactive_rows_return_reference_fast_and_forced(solver: str) -> None:
    rng = np.random.default_rng(0)
    con, inside = random_rows(rng)
    fast = qp(inside, con, solver=solver)
    np.testing.assert_array_equal(fast.action, inside)
    assert fast.status == "ok" and fast.solver == "none" and not fast.active.any()
    forced = qp(inside, con, solver=solver, fast_path=False)
    assert forced.status == "ok" and forced.solver == solver and forced.solve_time > 0
    np.testing.assert_allclose(forced.action, inside, atol=1e-6)


def test_reference_outside_bounds_is_clipped() -> None:
    nu_ref = UPPER * 3.0
    nu_ref[0] = -40.0
    res = qp(nu_ref)
    np.testing.assert_array_equal(res.action, np.clip(nu_ref, LOWER, UPPER))
    forced = qp(nu_ref, LinearConstraint(np.zeros((1, 11)), np.ones(1)), fast_path=False)
    np.testing.assert_allclose(forced.action, np.clip(nu_ref, LOWER, UPPER), atol=1e-6)


# --- optimality ---------------------------------------------------------------------------------


def kkt_residual(nu: np.ndarray, nu_ref: np.ndarray, con: LinearConstraint, lo: np.ndarray, hi: np.ndarray,
                 tol: float = 1e-5) -> float:
    """Stationarity residual with non-negative multipliers on the active rows and bounds (NNLS)."""
    grad = 2 * W**2 * (nu - nu_ref)
    cols = [con.G[i] for i in np.nonzero(con.h - con.G @ nu <= tol)[0]]
    cols += [np.eye(11)[j] for j in np.nonzero(hi - nu <= tol)[0]]
    cols += [-np.eye(11)[j] for j in np.nonzero(nu - lo <= tol)[0]]
    if not cols:
        return float(np.linalg.norm(grad))
    _, res = nnls(np.array(cols).T, -grad)
    return float(res)


@pytest.mark.parametrize("seed", range(12))
def test_solution_matches_slsqp_and_kkt(seed: int) -> None:
    rng = np.random.default_rng(seed)
    con, inside = random_rows(rng)
    nu_ref = violating_reference(rng, con)
    res = qp(nu_ref, con)
    assert res.status == "ok"
    assert check_solution(res, con, TOL, LOWER, UPPER) == 0.0
    ref = minimize(objective, inside, args=(nu_ref,), method="SLSQP", bounds=list(zip(LOWER, UPPER)),
                   constraints=[{"type": "ineq", "fun": lambda x: con.h - con.G @ x, "jac": lambda x: -con.G}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    assert objective(res.action, nu_ref) <= objective(ref.x, nu_ref) + 1e-7
    np.testing.assert_allclose(res.action, ref.x, atol=1e-4)
    assert kkt_residual(res.action, nu_ref, con, LOWER, UPPER) < 1e-5
    assert res.active.any()
    np.testing.assert_array_equal(res.active, res.residual <= CFG.active_tol)
    np.testing.assert_array_equal(res.row_slack, 0.0)


@pytest.mark.parametrize("seed", range(8))
def test_backends_agree(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    con, _ = random_rows(rng)
    nu_ref = violating_reference(rng, con)
    actions = {}
    for solver in BACKENDS:
        res = qp(nu_ref, con, solver=solver)
        assert res.status == "ok", solver
        assert check_solution(res, con, TOL, LOWER, UPPER) == 0.0
        actions[solver] = res.action
    for solver, action in actions.items():
        np.testing.assert_allclose(action, actions["quadprog"], atol=1e-5, err_msg=solver)


def test_piqp_dense_backend_reuses_its_solver() -> None:
    backend = PiqpDenseBackend()
    rng = np.random.default_rng(7)
    for m in (8, 8, 6, 8):
        con, _ = random_rows(rng, m)
        nu_ref = violating_reference(rng, con)
        a = qp(nu_ref, con, solver=backend)
        b = qp(nu_ref, con, solver="quadprog")
        np.testing.assert_allclose(a.action, b.action, atol=1e-5)
    assert set(backend._solvers) == {(11, 8), (11, 6)}
    # an infeasible problem of a cached size, then a feasible one: the kept solver is not left broken
    con, _ = random_rows(rng, 8)
    bad = LinearConstraint(con.G, con.h - 10.0)
    assert qp(np.ones(11), bad, solver=backend).status == "relaxed"
    nu_ref = violating_reference(rng, con)
    np.testing.assert_allclose(qp(nu_ref, con, solver=backend).action, qp(nu_ref, con, solver="quadprog").action,
                               atol=1e-5)


# --- infeasible problems -------------------------------------------------------------------------


def min_violation(con: LinearConstraint, lo: np.ndarray, hi: np.ndarray) -> float:
    """Smallest ||max(0, G nu - h)||^2 over the box, by a general bounded minimiser."""
    def f(nu: np.ndarray) -> tuple[float, np.ndarray]:
        v = np.maximum(con.G @ nu - con.h, 0.0)
        return float(v @ v), 2 * con.G.T @ v

    best = minimize(f, np.zeros(11), jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                    options={"ftol": 1e-15, "gtol": 1e-12})
    return float(best.fun)


@pytest.mark.parametrize("solver", BACKENDS)
def test_opposite_rows_beyond_bounds_are_relaxed(solver: str) -> None:
    G = np.zeros((2, 11))
    G[0, 0], G[1, 0] = 1.0, -1.0  # nu_0 <= -15 and nu_0 >= 15, with |nu_0| <= 10
    con = LinearConstraint(G, np.array([-15.0, -15.0]))
    nu_ref = np.full(11, 0.3)
    res = qp(nu_ref, con, solver=solver)
    assert res.status == "relaxed"
    assert np.all(res.row_slack > 0)
    np.testing.assert_allclose(res.row_slack, [15.0, 15.0], atol=1e-4)
    assert float(res.row_slack @ res.row_slack) <= min_violation(con, LOWER, UPPER) + 1e-3
    assert np.all(res.action >= LOWER) and np.all(res.action <= UPPER)
    np.testing.assert_allclose(res.action[1:], nu_ref[1:], atol=1e-4)  # the other components are untouched
    np.testing.assert_allclose(res.residual, con.h - con.G @ res.action)
    assert check_solution(res, con) == pytest.approx(res.row_slack.max())


def test_row_beyond_bounds_is_relaxed_to_the_bound() -> None:
    G = np.zeros((1, 11))
    G[0, 4] = 1.0  # nu_4 <= -5 rad/s, beyond the 85 deg/s arm limit
    con = LinearConstraint(G, np.array([-5.0]))
    res = qp(np.zeros(11), con)
    assert res.status == "relaxed"
    assert res.action[4] == pytest.approx(LOWER[4], abs=1e-6)
    assert res.row_slack[0] == pytest.approx(5.0 + LOWER[4], abs=1e-5)


@pytest.mark.parametrize("seed", range(5))
def test_random_infeasible_rows_minimal_violation(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    con, _ = random_rows(rng, 10)
    h = con.h.copy()
    h[:5] = -np.abs(con.G[:5]) @ np.maximum(np.abs(LOWER), UPPER) - rng.uniform(0.01, 0.1, 5)  # unreachable
    con = LinearConstraint(con.G, h)
    res = qp(violating_reference(rng, con), con)
    assert res.status == "relaxed"
    assert np.all(res.row_slack[:5] > 0)
    best = min_violation(con, LOWER, UPPER)
    assert float(res.row_slack @ res.row_slack) == pytest.approx(best, rel=1e-3, abs=1e-6)


# --- injected failures ---------------------------------------------------------------------------


def raising_solver(*args: object) -> np.ndarray:
    raise RuntimeError("solver crashed")


def test_failing_solver_returns_safe_stop() -> None:
    rng = np.random.default_rng(5)
    con, _ = random_rows(rng)
    nu_ref = violating_reference(rng, con)
    for bad in (raising_solver, lambda *a: None, lambda P, c, *a: np.full(c.shape, np.nan)):
        res = qp(nu_ref, con, solver=bad)
        assert res.status == "failed"
        np.testing.assert_array_equal(res.action, 0.0)
        assert not np.allclose(res.action, nu_ref)


def test_failed_safe_stop_is_within_bounds_when_zero_is_not() -> None:
    lo, hi = LOWER.copy(), UPPER.copy()
    lo[2], hi[3] = 1.0, -0.5  # bounds that exclude 0 on two components
    G = np.zeros((1, 11))
    G[0, 0] = 1.0
    res = qp(np.full(11, 2.0), LinearConstraint(G, np.array([0.0])), lower=lo, upper=hi, solver=raising_solver)
    assert res.status == "failed"
    expected = np.zeros(11)
    expected[2], expected[3] = 1.0, -0.5
    np.testing.assert_array_equal(res.action, expected)


def test_solver_failing_once_gives_relaxed() -> None:
    calls = []

    def flaky(P: np.ndarray, c: np.ndarray, G: np.ndarray, h: np.ndarray, lb: np.ndarray,
              ub: np.ndarray) -> np.ndarray | None:
        calls.append(c.shape[0])
        if len(calls) == 1:
            return None
        import qpsolvers
        return qpsolvers.solve_qp(P, c, G, h, lb=lb, ub=ub, solver="quadprog")

    rng = np.random.default_rng(6)
    con, _ = random_rows(rng)
    nu_ref = violating_reference(rng, con)
    res = qp(nu_ref, con, solver=flaky)
    assert res.status == "relaxed" and calls == [11, 11 + con.n_rows]
    # the problem is feasible: the relaxed answer is the exact one up to O(1/relax_weight)
    np.testing.assert_allclose(res.action, qp(nu_ref, con).action, atol=1e-3)
    assert res.row_slack.max() < 1e-5


def test_solution_violating_rows_triggers_relaxation() -> None:
    rng = np.random.default_rng(8)
    con, _ = random_rows(rng)
    nu_ref = violating_reference(rng, con)
    calls = []

    def sloppy(P: np.ndarray, c: np.ndarray, *rest: np.ndarray) -> np.ndarray:
        calls.append(c.shape[0])
        return -c if len(calls) == 1 else np.zeros(c.shape[0])  # first: the unconstrained z_ref

    res = qp(nu_ref, con, solver=sloppy)
    assert len(calls) == 2 and res.status == "relaxed"


# --- DCLF ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_dclf_row_makes_progress(seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    jac = np.concatenate([rng.normal(scale=0.03, size=(3, 4)), rng.normal(scale=0.4, size=(3, 7))], axis=1)
    ee = rng.normal(size=3)
    target = ee + rng.uniform(0.2, 0.9) * (lambda v: v / np.linalg.norm(v))(rng.normal(size=3))
    lyap = GoalLyapunov.from_positions(ee, target, jac, CFG.alpha, radius=CFG.dclf_radius)
    assert lyap.active
    dclf = lyap.constraint(DT)
    res = qp(np.zeros(11), None, dclf)  # the reference stands still: only the DCLF asks for motion
    assert res.status == "ok" and res.solver == CFG.solver
    d_g = lyap.value()
    d_next = d_g + DT * lyap.jacobian() @ res.action  # linearised V_{k+1}
    assert d_next - d_g <= -CFG.alpha * d_g + res.slack + 1e-7
    assert res.slack >= 0.0
    assert d_next < d_g  # progress made
    # against the independent solution of the same QP in (nu, delta)
    def f(x: np.ndarray) -> float:
        return objective(x[:11], np.zeros(11)) + CFG.beta * x[11] ** 2

    ref = minimize(f, np.zeros(12), method="SLSQP", bounds=list(zip(LOWER, UPPER)) + [(0, None)],
                   constraints=[{"type": "ineq", "fun": lambda x: dclf.h[0] - dclf.G[0] @ x[:11] + x[11]}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert f(np.append(res.action, res.slack)) <= ref.fun + 1e-7


def test_dclf_met_by_reference_uses_fast_path() -> None:
    jac = np.zeros((3, 11))
    jac[0, 4] = 0.5
    lyap = GoalLyapunov(0.5, np.array([1.0, 0.0, 0.0]), jac, CFG.alpha)
    nu_ref = np.zeros(11)
    nu_ref[4] = LOWER[4]  # -1.48 rad/s: 0.1 * 0.5 * -1.48 = -0.074 > -alpha d_g = -0.1: not enough progress
    res = qp(nu_ref, None, lyap.constraint(DT))
    assert res.solver != "none"  # the joint limit caps progress: the slack carries the rest
    assert res.action[4] == pytest.approx(LOWER[4], abs=1e-6)
    assert res.slack == pytest.approx(0.05 * LOWER[4] + CFG.alpha * 0.5, abs=1e-6)
    jac[0, 4] = 1.0  # now -0.148 <= -0.1: the reference already makes enough progress
    res = qp(nu_ref, None, GoalLyapunov(0.5, np.array([1.0, 0.0, 0.0]), jac, CFG.alpha).constraint(DT))
    assert res.solver == "none" and res.slack == 0.0
    np.testing.assert_array_equal(res.action, nu_ref)


def test_inactive_dclf_is_ignored() -> None:
    lyap = GoalLyapunov(2.0, np.array([1.0, 0.0, 0.0]), np.ones((3, 11)), CFG.alpha, active=False)
    res = qp(np.full(11, 0.1), None, lyap.constraint(DT))
    assert res.solver == "none" and res.slack == 0.0


# --- validation ---------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_reference_raises(bad: float) -> None:
    nu_ref = np.zeros(11)
    nu_ref[3] = bad
    with pytest.raises(ValueError, match="nu_ref"):
        qp(nu_ref, random_rows(np.random.default_rng(0))[0], solver=raising_solver)


def test_bad_arguments_raise() -> None:
    con = LinearConstraint(np.zeros((1, 11)), np.zeros(1))
    with pytest.raises(ValueError, match="nu_ref"):
        qp(np.zeros(10), con)
    with pytest.raises(ValueError, match="weights"):
        solve_safety_qp(np.zeros(11), -W, LOWER, UPPER, con, None, 1.0, 1.0)
    with pytest.raises(ValueError, match="lower"):
        qp(np.zeros(11), con, lower=UPPER, upper=LOWER)
    with pytest.raises(ValueError, match="barrier"):
        qp(np.zeros(11), LinearConstraint(np.zeros((1, 5)), np.zeros(1)))
    with pytest.raises(ValueError, match="dclf"):
        qp(np.zeros(11), None, LinearConstraint(np.zeros((1, 5)), np.zeros(1)))
    with pytest.raises(ValueError, match="solver"):
        qp(np.ones(11), LinearConstraint(np.ones((1, 11)), -np.ones(1)), solver="no-such-solver")
    with pytest.raises(ValueError, match="beta"):
        solve_safety_qp(np.zeros(11), W, LOWER, UPPER, con, None, 0.0, 1.0)


# --- property test ------------------------------------------------------------------------------


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(seed=3_178_825_989, m=9, scale=7.0, bias=13.0, solver="piqp")
@example(seed=176_641, m=10, scale=9.0, bias=14.0, solver="daqp")
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(0, 10), scale=st.floats(0.01, 10.0),
       bias=st.floats(0.0, 20.0), solver=st.sampled_from(["piqp", "daqp", "quadprog"]))
def test_property_rows_hold_or_status_says_otherwise(seed: int, m: int, scale: float, bias: float,
                                                     solver: str) -> None:
    rng = np.random.default_rng(seed)
    G = rng.normal(scale=scale, size=(m, 11)) * (rng.random((m, 11)) < 0.7)
    h = scale * (rng.normal(size=m) - bias)  # large bias: rows that cannot all hold within the bounds
    con = LinearConstraint(G, h)
    q_arm = rng.uniform(-3.2, 3.2, 7)  # sometimes past the position limits
    lo, hi = action_bounds(q_arm, DT, ROBOT)
    nu_ref = rng.uniform(-15, 15, 11)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = qp(nu_ref, con, lower=lo, upper=hi, solver=solver)
    # On rows violated by 100 m/s and more at full speed (bias >= 13 at scale >= 7) the relaxed problem's slack
    # weight (1e6) makes it ill-conditioned and a backend may give up (seen: piqp at seed=3178825989, m=9,
    # scale=7, bias=13; daqp at seed=176641, m=10, scale=9, bias=14). Then the status says so and the action is
    # still within the bounds, never the raw reference; short of that, a working solver never ends in "failed".
    extreme = bias * scale >= 90
    assert res.status in (("ok", "relaxed", "failed") if extreme else ("ok", "relaxed"))
    assert np.all(res.action >= lo) and np.all(res.action <= hi)
    assert res.action.shape == (11,) and res.residual.shape == (m,) and res.n_rows == m
    if res.status == "ok":
        assert check_solution(res, con, TOL) == 0.0
        np.testing.assert_array_equal(res.row_slack, 0.0)
    else:
        np.testing.assert_allclose(res.row_slack, np.maximum(con.G @ res.action - con.h, 0.0))
        assert check_solution(res, LinearConstraint(G, h + res.row_slack), 1e-9) == 0.0


def test_daqp_direct_is_qpsolvers_daqp_without_the_layer() -> None:
    # The same daqp.solve call as qpsolvers' "daqp": the same solution to the bit, and quadprog's to 1e-9;
    # an infeasible problem is relaxed, as with any backend.
    rng = np.random.default_rng(11)
    for m in (1, 6, 8, 9):
        con, _ = random_rows(rng, m)
        nu_ref = violating_reference(rng, con)
        direct = qp(nu_ref, con, solver="daqp-direct")
        np.testing.assert_array_equal(direct.action, qp(nu_ref, con, solver="daqp").action)
        np.testing.assert_allclose(direct.action, qp(nu_ref, con, solver="quadprog").action, atol=1e-9)
    con, _ = random_rows(rng, 8)
    assert qp(np.ones(11), LinearConstraint(con.G, con.h - 10.0), solver=DaqpBackend()).status == "relaxed"
    assert ShieldConfig().solver == "daqp-direct"
