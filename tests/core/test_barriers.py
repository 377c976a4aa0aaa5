"""DCBF/DCLF rows (paper eqs. 8-13, 32-40): hand-derived values, Taylor checks, blending, validation."""

from __future__ import annotations

import numpy as np
import pytest

from cbf_gym.core.barriers import Barrier, BlendedBarrier, DistanceBarrier, GoalLyapunov, LinearConstraint

DT, GAMMA, D_MIN = 0.1, 0.3, 0.5


def two_pairs() -> dict[str, np.ndarray]:
    """Two pairs whose rows are worked out by hand in ``test_two_pair_rows_by_hand``."""
    jac = np.zeros((2, 3, 11))
    jac[0, 0, 0] = 0.5  # pair 0: point moves along x with nu_0
    jac[0, 1, 4] = 2.0
    jac[1, 0, 0] = 0.5  # pair 1: x with nu_0, y with nu_4, z with nu_5
    jac[1, 1, 4] = 2.0
    jac[1, 2, 5] = 1.0
    return {
        "distance": np.array([1.0, 0.8]),
        "normal": np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8]]),
        "jacobian": jac,
        "obstacle_velocity": np.array([[0.2, 0.0, 0.0], [0.0, -1.0, 0.5]]),
    }


def test_two_pair_rows_by_hand() -> None:
    p = two_pairs()
    con = DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN).constraint(
        DT, GAMMA)
    # pair 0: n^T J_P = 0.5 e_0; n^T V_h = 0.2; h = 0.3 (1.0 - 0.5) - 0.1 * 0.2 = 0.13
    # pair 1: n^T J_P = 0.6 * 2 e_4 + 0.8 * 1 e_5; n^T V_h = -0.6 + 0.4 = -0.2; h = 0.3 * 0.3 + 0.02 = 0.11
    G = np.zeros((2, 11))
    G[0, 0] = -0.05
    G[1, 4] = -0.12
    G[1, 5] = -0.08
    np.testing.assert_allclose(con.G, G, atol=1e-15)
    np.testing.assert_allclose(con.h, [0.13, 0.11], atol=1e-15)
    assert con.n_rows == 2 and con.n_vars == 11


def test_barrier_value_jacobian_drift() -> None:
    p = two_pairs()
    bar = DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN)
    assert isinstance(bar, Barrier)
    np.testing.assert_allclose(bar.value(), [0.5, 0.3])
    assert bar.jacobian().shape == (2, 11)
    np.testing.assert_allclose(bar.drift(), [0.2, -0.2])


def _planar_point(config: np.ndarray, length: float) -> np.ndarray:
    """A point on a link of a base that translates (nu_0 -> x, nu_1 -> y) and turns (nu_4 -> angle)."""
    x, y, angle = config
    return np.array([x + length * np.cos(angle), y + length * np.sin(angle), 0.7])


def _planar_jacobian(config: np.ndarray, length: float, scale_x: float, scale_y: float) -> np.ndarray:
    angle = config[2]
    jac = np.zeros((3, 11))
    jac[0, 0] = scale_x
    jac[1, 1] = scale_y
    jac[0, 4] = -length * np.sin(angle)
    jac[1, 4] = length * np.cos(angle)
    return jac


@pytest.mark.parametrize("seed", range(5))
def test_row_is_first_order_taylor_of_true_distance(seed: int) -> None:
    """d_k - G nu - (gamma B - h) is the first-order prediction of the true distance one step ahead."""
    rng = np.random.default_rng(seed)
    length, sx, sy = 0.6, 0.025, 0.03
    config = np.array([rng.normal(), rng.normal(), rng.uniform(-np.pi, np.pi)])
    nu = rng.uniform(-3, 3, size=11)
    config_rate = np.array([sx * nu[0], sy * nu[1], nu[4]])
    q0 = _planar_point(config, length) + rng.normal(size=3)  # obstacle point, moving linearly
    v_h = rng.normal(size=3)

    def true_distance(t: float) -> float:
        return float(np.linalg.norm(_planar_point(config + t * config_rate, length) - (q0 + t * v_h)))

    p0 = _planar_point(config, length)
    d0 = float(np.linalg.norm(p0 - q0))
    normal = (p0 - q0) / d0
    jac = _planar_jacobian(config, length, sx, sy)
    bar = DistanceBarrier([d0], normal[None], jac[None], v_h[None], D_MIN)

    def predicted(dt: float) -> float:
        con = bar.constraint(dt, GAMMA)
        # row: -dt J_B nu <= gamma B - dt b  =>  d_{k+1} ~= d_k + dt (J_B nu - b) = d_k - G nu - (gamma B - h)
        return d0 - float(con.G[0] @ nu) - (GAMMA * (d0 - D_MIN) - float(con.h[0]))

    # derivative: central difference of the true distance vs the row's rate
    eps = 1e-6
    fd_rate = (true_distance(eps) - true_distance(-eps)) / (2 * eps)
    assert (predicted(1e-3) - d0) / 1e-3 == pytest.approx(fd_rate, abs=1e-6)
    # first order: the error shrinks like dt^2
    err = [abs(predicted(h) - true_distance(h)) for h in (1e-2, 5e-3)]
    assert err[1] <= err[0] / 4 * 1.2 + 1e-12


def _blend_parts(seed: int = 0) -> tuple[DistanceBarrier, DistanceBarrier]:
    rng = np.random.default_rng(seed)
    m = 4

    def rows() -> DistanceBarrier:
        n = rng.normal(size=(m, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return DistanceBarrier(rng.uniform(0.2, 2.0, m), n, rng.normal(size=(m, 3, 11)), rng.normal(size=(m, 3)),
                               D_MIN)

    return rows(), rows()


def test_blend_k_zero_is_closest_row() -> None:
    closest, threat = _blend_parts()
    blend = BlendedBarrier(closest, threat, np.zeros(4)).constraint(DT, GAMMA)
    ref = closest.constraint(DT, GAMMA)
    np.testing.assert_array_equal(blend.G, ref.G)
    np.testing.assert_array_equal(blend.h, ref.h)


def test_blend_large_k_approaches_threat_row() -> None:
    closest, threat = _blend_parts(1)
    ref = threat.constraint(DT, GAMMA)
    gaps = []
    for k in (1e2, 1e4, 1e6):
        blend = BlendedBarrier(closest, threat, np.full(4, k)).constraint(DT, GAMMA)
        gaps.append(max(np.abs(blend.G - ref.G).max(), np.abs(blend.h - ref.h).max()))
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 1e-5


def test_blend_is_lambda_weighted_rows() -> None:
    closest, threat = _blend_parts(2)
    k = np.array([0.0, 1.0, 3.0, 9.0])
    lam = np.array([1.0, 0.5, 0.25, 0.1])  # 1 / (k + 1), eq. 35
    blend = BlendedBarrier(closest, threat, k)
    np.testing.assert_allclose(blend.lambda_d, lam)
    rd, rv, rb = closest.constraint(DT, GAMMA), threat.constraint(DT, GAMMA), blend.constraint(DT, GAMMA)
    np.testing.assert_allclose(rb.G, lam[:, None] * rd.G + (1 - lam)[:, None] * rv.G, atol=1e-14)
    np.testing.assert_allclose(rb.h, lam * rd.h + (1 - lam) * rv.h, atol=1e-14)


def test_empty_barrier_gives_no_rows() -> None:
    con = DistanceBarrier(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 11)), np.zeros((0, 3)), D_MIN).constraint(
        DT, GAMMA)
    assert con.G.shape == (0, 11) and con.h.shape == (0,)


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"distance": np.array([np.nan, 0.8])}, "distance"),
        ({"distance": np.array([1.0, np.inf])}, "distance"),
        ({"distance": np.array([1.0, -0.1])}, "distance"),
        ({"normal": np.zeros((2, 2))}, "normal"),
        ({"normal": np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])}, "normal"),
        ({"normal": np.array([[np.nan, 0.0, 0.0], [0.0, 1.0, 0.0]])}, "normal"),
        ({"jacobian": np.zeros((2, 11))}, "jacobian"),
        ({"jacobian": np.full((2, 3, 11), np.inf)}, "jacobian"),
        ({"obstacle_velocity": np.zeros((3, 3))}, "obstacle_velocity"),
        ({"obstacle_velocity": np.array([[np.nan, 0, 0], [0, 0, 0]])}, "obstacle_velocity"),
    ],
)
def test_distance_barrier_rejects_bad_arrays(change: dict[str, np.ndarray], name: str) -> None:
    p = two_pairs() | change
    with pytest.raises(ValueError, match=name):
        DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN)


def test_zero_normal_is_accepted_for_touching_pair() -> None:
    p = two_pairs()
    p["distance"][1] = 0.0
    p["normal"][1] = 0.0
    con = DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN).constraint(
        DT, GAMMA)
    np.testing.assert_array_equal(con.G[1], 0.0)
    assert con.h[1] == pytest.approx(-GAMMA * D_MIN)  # unsatisfiable: the QP must relax it
    p["normal"][1] = [0.0, 0.1, 0.0]  # e.g. (P - Q) / max(d, 1e-12) at d = 1e-13
    p["distance"][1] = 1e-13
    DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN)
    p["distance"][1] = 0.1  # not touching: the same normal is an error
    with pytest.raises(ValueError, match="normal"):
        DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN)


@pytest.mark.parametrize("d_min", [-0.1, np.nan, np.inf])
def test_distance_barrier_rejects_bad_d_min(d_min: float) -> None:
    p = two_pairs()
    with pytest.raises(ValueError, match="d_min"):
        DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], d_min)


@pytest.mark.parametrize(("dt", "gamma", "name"), [(0.0, 0.3, "dt"), (-0.1, 0.3, "dt"), (np.nan, 0.3, "dt"),
                                                   (0.1, 0.0, "gamma"), (0.1, 1.5, "gamma"),
                                                   (0.1, np.nan, "gamma")])
def test_constraint_rejects_bad_dt_gamma(dt: float, gamma: float, name: str) -> None:
    p = two_pairs()
    bar = DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN)
    with pytest.raises(ValueError, match=name):
        bar.constraint(dt, gamma)


def test_gamma_one_is_allowed() -> None:
    p = two_pairs()
    con = DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN).constraint(
        DT, 1.0)
    np.testing.assert_allclose(con.h, [0.5 - 0.02, 0.3 + 0.02])


def test_blend_rejects_bad_k_bar_and_mismatched_rows() -> None:
    closest, threat = _blend_parts()
    with pytest.raises(ValueError, match="k_bar"):
        BlendedBarrier(closest, threat, np.array([0.0, -1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="k_bar"):
        BlendedBarrier(closest, threat, np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="k_bar"):
        BlendedBarrier(closest, threat, np.zeros(3))
    p = two_pairs()
    two = DistanceBarrier(p["distance"], p["normal"], p["jacobian"], p["obstacle_velocity"], D_MIN)
    with pytest.raises(ValueError, match="same rows"):
        BlendedBarrier(closest, two, np.zeros(4))


# --- DCLF (eqs. 38-40 with the spec's V = d_g) -----------------------------------------------------


def test_goal_lyapunov_row_by_hand() -> None:
    jac = np.zeros((3, 11))
    jac[0, 0] = 0.025
    jac[2, 6] = 0.8
    e = np.array([0.6, 0.0, 0.8])
    con = GoalLyapunov(0.5, e, jac, alpha=0.2).constraint(DT)
    # dt e^T J = 0.1 * (0.6 * 0.025 e_0 + 0.8 * 0.8 e_6); h = -alpha d_g = -0.1
    G = np.zeros((1, 11))
    G[0, 0] = 0.0015
    G[0, 6] = 0.064
    np.testing.assert_allclose(con.G, G, atol=1e-15)
    np.testing.assert_allclose(con.h, [-0.1])


def test_goal_lyapunov_from_positions_and_radius() -> None:
    rng = np.random.default_rng(3)
    jac = rng.normal(size=(3, 11))
    target = np.array([1.0, 2.0, 1.0])
    ee = target + np.array([0.3, 0.0, 0.4])
    lyap = GoalLyapunov.from_positions(ee, target, jac, 0.2, radius=1.0)
    assert lyap.active and lyap.value() == pytest.approx(0.5)
    np.testing.assert_allclose(lyap.direction, [0.6, 0.0, 0.8])
    # e is the gradient of d_g wrt the ee position: finite differences
    eps = 1e-7
    grad = [(np.linalg.norm(ee + eps * np.eye(3)[i] - target) - 0.5) / eps for i in range(3)]
    np.testing.assert_allclose(lyap.direction, grad, atol=1e-6)
    far = GoalLyapunov.from_positions(ee, target, jac, 0.2, radius=0.4)
    assert not far.active and far.constraint(DT).n_rows == 0
    at_goal = GoalLyapunov.from_positions(target, target, jac, 0.2)
    con = at_goal.constraint(DT)
    np.testing.assert_array_equal(con.G, 0.0)
    assert con.h[0] == 0.0  # -delta <= 0: trivially met


@pytest.mark.parametrize("alpha", [0.0, 1.2, np.nan])
def test_goal_lyapunov_rejects_bad_alpha(alpha: float) -> None:
    with pytest.raises(ValueError, match="alpha"):
        GoalLyapunov(0.5, np.array([1.0, 0, 0]), np.zeros((3, 11)), alpha)


def test_goal_lyapunov_rejects_bad_inputs() -> None:
    with pytest.raises(ValueError, match="distance"):
        GoalLyapunov(np.nan, np.array([1.0, 0, 0]), np.zeros((3, 11)), 0.2)
    with pytest.raises(ValueError, match="direction"):
        GoalLyapunov(0.5, np.array([1.0, 1.0, 0]), np.zeros((3, 11)), 0.2)
    with pytest.raises(ValueError, match="jacobian"):
        GoalLyapunov(0.5, np.array([1.0, 0, 0]), np.zeros((11, 3)), 0.2)
    with pytest.raises(ValueError, match="dt"):
        GoalLyapunov(0.5, np.array([1.0, 0, 0]), np.zeros((3, 11)), 0.2).constraint(0.0)


# --- LinearConstraint ------------------------------------------------------------------------------


def test_linear_constraint_validates_and_stacks() -> None:
    with pytest.raises(ValueError, match="h must"):
        LinearConstraint(np.zeros((2, 11)), np.zeros(3))
    with pytest.raises(ValueError, match="G must"):
        LinearConstraint(np.zeros(11), np.zeros(1))
    with pytest.raises(ValueError, match="finite"):
        LinearConstraint(np.full((1, 11), np.nan), np.zeros(1))
    with pytest.raises(ValueError, match="labels"):
        LinearConstraint(np.zeros((2, 11)), np.zeros(2), ("a",))
    a = LinearConstraint(np.eye(11)[:2], np.array([1.0, 2.0]), ("a0", "a1"))
    b = LinearConstraint(-np.eye(11)[:1], np.array([3.0]), ("b0",))
    both = LinearConstraint.stack([a, None, b])
    assert both.n_rows == 3 and both.labels == ("a0", "a1", "b0")
    nu = np.zeros(11)
    nu[0] = 1.5
    np.testing.assert_allclose(both.residual(nu), [-0.5, 2.0, 4.5])
    assert both.violation(nu) == pytest.approx(0.5)
    assert LinearConstraint.stack([], n_vars=11).n_rows == 0
    with pytest.raises(ValueError, match="column"):
        LinearConstraint.stack([a, LinearConstraint(np.zeros((1, 3)), np.zeros(1))])
