"""core/incremental.py (dissertation ch. 4, the offline incremental-stabilisability LMI) against what the test
computes itself: the grid as a product, the contraction by the matrix square roots of P, the LMI's guarantee at
every design point, the constants from P and K, and two systems whose optimum is known in closed form. A killing
test of `make mutate` (its name, docs/mutation.md)."""
import numpy as np
import pytest
from scipy.linalg import sqrtm

from rlc_cli.core.incremental import contraction, design, grid, solve_lmi


def test_grid_is_the_product_of_the_axes_in_order():
    g = grid([[0, 1], 2.5, np.array([-1.0, 0.0, 1.0])])
    assert len(g) == 6 and g[0] == (0.0, 2.5, -1.0) and g[-1] == (1.0, 2.5, 1.0)
    assert all(isinstance(v, float) for v in g[1]) and g[1] == (0.0, 2.5, 0.0)


def test_contraction_is_the_worst_weighted_norm_over_the_points():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 3))
    P = M @ M.T + 3 * np.eye(3)
    K = rng.normal(size=(1, 3))
    pts = [(0.1,), (0.7,), (-0.4,)]

    def jac(a):
        return np.array([[1, a, 0], [0, 1, a], [a, 0, 0.5]]), np.array([[0.0], [a], [1.0]])
    Ph = np.real(sqrtm(P))
    want = max(np.linalg.norm(Ph @ (jac(*p)[0] + jac(*p)[1] @ K) @ np.linalg.inv(Ph), 2) for p in pts)
    assert contraction(P, K, jac, pts) == pytest.approx(want, rel=1e-10)
    assert contraction(P, K, jac, pts[1:2]) == pytest.approx(
        np.linalg.norm(Ph @ (jac(0.7)[0] + jac(0.7)[1] @ K) @ np.linalg.inv(Ph), 2), rel=1e-10)


def _double_integrator(a):
    """x+ = [[1, a], [0, 1]] x + [[0], [1]] u: one input, a parameter-dependent coupling."""
    return np.array([[1.0, a], [0.0, 1.0]]), np.array([[0.0], [1.0]])


def test_the_lmi_holds_at_every_design_point_and_its_constants_are_those_of_p_and_k():
    """Every design point: ||P^{1/2}(A + B K)P^{-1/2}|| <= rho (the LMI's meaning), lambda_max(P) <= 1 (X >= I);
    c, kappa_max, lam_max and the counts from P and K as defined; rho_verified is the contraction on the finer
    grid, and at the design points it is at most rho."""
    pts = grid([[0.05, 0.1, 0.15]])
    fine = grid([np.linspace(0.05, 0.15, 7)])
    d = design(_double_integrator, pts, fine, rho=0.9, bounds=[1.0, 2.0])
    assert d.status == "optimal" and d.design_points == 3 and d.verify_points == 7 and d.rho == 0.9
    assert contraction(d.P, d.K, _double_integrator, pts) <= 0.9 + 1e-6
    assert d.rho_verified == pytest.approx(contraction(d.P, d.K, _double_integrator, fine), rel=1e-12)
    assert d.rho_verified >= contraction(d.P, d.K, _double_integrator, pts) - 1e-12
    Pi = np.linalg.inv(d.P)
    np.testing.assert_allclose(d.c, np.sqrt(np.diag(Pi)), rtol=1e-12)
    assert d.kappa_max == pytest.approx(float(np.sqrt((d.K @ Pi @ d.K.T).max())), rel=1e-12)
    assert d.lam_max == pytest.approx(float(np.linalg.eigvalsh(d.P).max()), rel=1e-12) and d.lam_max <= 1 + 1e-6
    np.testing.assert_allclose(d.P, d.P.T, atol=0)
    js = d.to_json()
    assert js["P"] == d.P.tolist() and js["K"] == d.K.tolist() and js["c"] == d.c.tolist()
    assert (js["rho"], js["rho_verified"], js["kappa_max"], js["lambda_max_P"], js["status"], js["design_points"],
            js["verify_points"]) == (0.9, d.rho_verified, d.kappa_max, d.lam_max, "optimal", 3, 7)


def test_a_fully_actuated_system_needs_no_tightening_beyond_the_scale():
    """B = I: K = -A makes A + B K = 0, so X = I (P = I) is feasible and, with X >= I, optimal: the objective
    sum X_ii / b_i^2 is at its floor, c = 1 per state."""
    def jac(a):
        return np.array([[1.2, a], [0.0, 0.8]]), np.eye(2)
    P, K, status = solve_lmi(jac, grid([[0.3]]), rho=0.5, bounds=[2.0, 3.0])
    assert status == "optimal"
    np.testing.assert_allclose(P, np.eye(2), atol=1e-5)
    assert contraction(P, K, jac, [(0.3,)]) <= 0.5 + 1e-6


def test_the_input_weight_picks_the_smallest_gain():
    """x+ = 0.5 x + u with rho = 0.9: every K in [-1.4, 0.4] contracts and X = 1 for all of them; the input term
    w c_u^2 with [[c_u^2, Y], [Y, X]] >= 0 (c_u^2 >= K^2 X) then picks K = 0."""
    def jac():
        return np.array([[0.5]]), np.array([[1.0]])
    P, K, _ = solve_lmi(jac, [()], rho=0.9, bounds=[1.0], input_weight=1.0)
    assert abs(float(K[0, 0])) <= 1e-4 and float(P[0, 0]) == pytest.approx(1.0, abs=1e-5)


def test_an_infeasible_lmi_is_refused_with_its_rho_and_points():
    """An unstable mode no input reaches cannot contract: design raises, naming rho and the point count."""
    def jac(a):
        return np.array([[1.5, 0.0], [0.0, a]]), np.array([[0.0], [1.0]])
    P, K, status = solve_lmi(jac, grid([[0.5, 0.6]]), rho=0.9, bounds=[1.0, 1.0])
    assert P is None and K is None and "infeasible" in status
    with pytest.raises(ValueError, match=r"rho = 0.9 on 2 points"):
        design(jac, grid([[0.5, 0.6]]), grid([[0.5]]), rho=0.9, bounds=[1.0, 1.0])


def test_the_bounds_weight_the_tightening_they_divide():
    """The objective sum (P^{-1})_ii / b_i^2: a loose bound on a state lets its tightening c_i grow relative to the
    other's, so swapping the bounds swaps which c is the larger."""
    pts = grid([[0.05, 0.15]])
    a = design(_double_integrator, pts, pts, rho=0.9, bounds=[1.0, 10.0])
    b = design(_double_integrator, pts, pts, rho=0.9, bounds=[10.0, 1.0])
    assert a.c[0] / a.c[1] < b.c[0] / b.c[1]
    ra = float(np.sum(np.diag(np.linalg.inv(a.P)) / np.array([1.0, 10.0]) ** 2))
    rb = float(np.sum(np.diag(np.linalg.inv(b.P)) / np.array([1.0, 10.0]) ** 2))
    assert ra <= rb + 1e-6  # a minimises this objective, b another: b's P is no better for a's


def _chain3(a):
    """A three-state chain with one input at its end: P has three distinct eigenvalues."""
    return np.array([[1.0, a, 0.0], [0.0, 1.0, a], [0.0, 0.0, 1.0]]), np.array([[0.0], [0.0], [1.0]])


def test_the_contraction_binds_and_the_constants_hold_in_three_states():
    """Where X = I cannot contract (an under-actuated chain), the LMI is active at the optimum: the contraction at
    the design points reaches rho (not a tighter rate), and lam_max is P's largest eigenvalue of three."""
    pts = grid([[0.1, 0.2]])
    d = design(_chain3, pts, pts, rho=0.95, bounds=[1.0, 1.0, 1.0])
    assert contraction(d.P, d.K, _chain3, pts) == pytest.approx(0.95, abs=2e-3)
    ev = np.linalg.eigvalsh(d.P)
    assert d.lam_max == pytest.approx(float(ev.max()), rel=1e-12) and ev.max() - ev.min() > 1e-3


def _oracle_sdp(jac, points, rho, bounds, input_weight=0.0):
    """The design's SDP written here from its definition (module docstring of core/incremental.py): X = X' >= I,
    [[rho^2 X, (A X + B Y)'], [A X + B Y, X]] >= 0 per point, min sum X_ii / b_i^2 (+ w tr(T), [[T, Y], [Y', X]]
    >= 0). Returns (P = X^-1, optimal value)."""
    import cvxpy as cp
    A0, B0 = jac(*points[0])
    n, m = B0.shape
    X, Y = cp.Variable((n, n), PSD=True), cp.Variable((m, n))
    cons = [X - np.eye(n) >> 0]
    for pt in points:
        A, B = jac(*pt)
        Z = cp.Variable((2 * n, 2 * n), PSD=True)  # the block matrix, symmetric by construction
        cons += [Z[:n, :n] == rho ** 2 * X, Z[n:, :n] == A @ X + B @ Y, Z[n:, n:] == X]
    obj = sum(X[i, i] / float(b) ** 2 for i, b in enumerate(bounds))
    if input_weight:
        W = cp.Variable((m + n, m + n), PSD=True)
        cons += [W[m:, m:] == X, W[:m, m:] == Y]
        obj = obj + input_weight * cp.trace(W[:m, :m])
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver="CLARABEL")
    return np.linalg.inv(X.value), prob.value


@pytest.mark.parametrize("weight", [0.0, 0.5])
def test_the_design_is_the_optimum_of_the_sdp_written_from_its_definition(weight):
    """The chain's design against the test's own SDP: the same optimal value and P (to solver accuracy), with
    design's defaults (no input weight) and with one."""
    pts = grid([[0.1, 0.2]])
    bounds = [1.0, 2.0, 4.0]
    P_ref, val = _oracle_sdp(_chain3, pts, 0.95, bounds, weight)
    d = design(_chain3, pts, pts, rho=0.95, bounds=bounds, **({"input_weight": weight} if weight else {}))
    Pi = np.linalg.inv(d.P)
    got = float(np.sum(np.diag(Pi) / np.array(bounds) ** 2))
    if weight:
        got += weight * float(np.trace(d.K @ Pi @ d.K.T))  # T = K X K' at the optimum (a Schur complement)
    assert got == pytest.approx(val, rel=1e-4)
    np.testing.assert_allclose(d.P, P_ref, rtol=2e-3, atol=2e-4)
