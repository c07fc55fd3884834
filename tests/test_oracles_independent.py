"""Independent oracles (issue 31, item 2): the tube tightening, the set-membership update and the LMS step checked
against their definitions, computed here with scipy's LP solver and numpy from the model's matrices, never by
calling the function under test (SciPy and CVXPY test against independent references, not their own output).

* tube tightening: w_tilde_i = max_W [H_x]_i w, w_bar = max_i w_tilde_i, c_r = max_X0 (F + G K)_r x,
  lam = max_{j,i} max_X0 [H_x]_i A_cl(th_j) x, rho(th_bar) = max_i max_X0 [H_x]_i A_cl(th_bar) x,
  L_B = max_{i,e} max_X0 [H_x]_i sum_j e_j (A_j + B_j K) x over the vertices e of B = [-1/2, 1/2]^p,
  rho_t = min(lam, rho + eta L_B),
  a_f = min(1, min_{r: c_r > 0} min_{th_j} (f_r - F_r x_ref - G_r u_ss(th_j)) / c_r)   (core/design.py docstring);
* set membership: Theta_k = the bounding box of Theta_{k-1} ∩ {G_k th <= g_k}, with G_k = -H_w D(x, u),
  g_k = h_w - H_w (x+ - A0 x - B0 u - E0) written out from the model's matrices;
* LMS: th_k = clip(th + mu D' (x+ - A(th) x - B(th) u - E(th)), Theta_k), and on noiseless data it converges.
"""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from rlc_cli.core import design as D
from rlc_cli.core.models import AffineModel
from rlc_cli.uncertainty.point_estimate import LMSEstimator, lms_step
from rlc_cli.uncertainty.set_membership import SetMembership, box_intersect


# ------------------------------------------------------------------------------------------- the test's own algebra
def lp_max(c, H, h, bounds=(None, None)) -> float:
    """max c.x s.t. H x <= h (HiGHS), asserted solved."""
    res = linprog(-np.asarray(c, float), A_ub=H, b_ub=h, bounds=bounds, method="highs")
    assert res.status == 0, res.message
    return float(-res.fun)


def mat_of(M0, Ms, th):
    """M0 + sum_j th_j M_j (the affine parameter dependence, written out)."""
    return M0 + sum(t * Mj for t, Mj in zip(np.asarray(th, float), Ms))


def regressor(mod: AffineModel, x, u):
    """D(x, u): column j is A_j x + B_j u + E_j."""
    return np.column_stack([mod.A[j] @ x + mod.B[j] @ u + mod.E[j] for j in range(mod.A.shape[0])])


# HiGHS' default feasibility tolerance (1e-7) lets its optimum sit 1e-7 outside a row, as far as the comparison's
# atol: a row -2/3 th <= -9.93e-8 gave th >= 0 from HiGHS against the exact 1.49e-7 of box_intersect
TIGHT = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


def lp_box(lo, hi, G, g):
    """Bounding box of {lo <= th <= hi} ∩ {G th <= g} by 2p LPs; None when empty."""
    p = len(lo)
    bounds = list(zip(lo, hi))
    out_lo, out_hi = np.empty(p), np.empty(p)
    for j in range(p):
        e = np.zeros(p)
        e[j] = 1.0
        r1 = linprog(-e, A_ub=G, b_ub=g, bounds=bounds, method="highs", options=TIGHT)
        if r1.status == 2:
            return None
        assert r1.status == 0, r1.message
        r2 = linprog(e, A_ub=G, b_ub=g, bounds=bounds, method="highs", options=TIGHT)
        assert r2.status == 0, r2.message
        out_hi[j], out_lo[j] = -r1.fun, r2.fun
    return out_lo, out_hi


# ------------------------------------------------------------------------------------------- tube tightening
@pytest.fixture(scope="module")
def lc(tmp_path_factory):
    """The default experiment's LC controller (the altitude plant, p = 1) and its control problem."""
    from rlc_cli import runner as R
    from rlc_cli.compose import compose_config
    rc = compose_config([f"runner.cache_dir={tmp_path_factory.mktemp('c')}"])
    pr = R.control_problem(rc, plant := R.build_plant(rc)[0])
    ctl, design = R.build_controller(rc, plant, pr, None)[:2]
    return ctl, pr, design


def tube_truth(pr, K, H_x, theta_vertices):
    """w_tilde, c, lam_rows, L_B and a_f from their definitions (LPs over W and X0 = {H_x x <= 1})."""
    mod, cons = pr.model, pr.constraints
    one = np.ones(H_x.shape[0])
    w_t = np.array([lp_max(Hi, pr.W.H, pr.W.h) for Hi in H_x])
    FK = cons.F + cons.G @ K
    c = np.array([lp_max(r, H_x, one) for r in FK])
    lam_rows = np.array([max(lp_max(Hi @ (mat_of(mod.A0, mod.A, t) + mat_of(mod.B0, mod.B, t) @ K), H_x, one)
                             for t in theta_vertices) for Hi in H_x])
    p = mod.A.shape[0]
    cube = np.array(np.meshgrid(*[[-0.5, 0.5]] * p)).reshape(p, -1).T  # B = {e : ||e||_inf <= 1/2}, Köhler
    L_B = max(lp_max(Hi @ sum(e[j] * (mod.A[j] + mod.B[j] @ K) for j in range(p)), H_x, one)
              for Hi in H_x for e in cube)
    xr = pr.x_ref
    slack = np.full(len(cons.f), np.inf)
    for t in theta_vertices:
        B = mat_of(mod.B0, mod.B, t)
        u_ss = np.linalg.lstsq(B, xr - mat_of(mod.A0, mod.A, t) @ xr - mat_of(mod.E0, mod.E, t), rcond=None)[0]
        slack = np.minimum(slack, cons.f - cons.F @ xr - cons.G @ u_ss)
    pos = c > 1e-12
    a_f = min(1.0, float(np.min(slack[pos] / c[pos])))
    return {"w_tilde": w_t, "w_bar": float(w_t.max()), "c": c, "lam_rows": lam_rows, "L_B": L_B, "a_f": a_f}


def test_design_tube_constants_equal_their_lp_definitions(lc):
    """core/design.py `design_tube`, recomputed here (K, P, X0 given, so no SDP and no cache): w_tilde, w_bar, c,
    lam, L_B and a_f equal LPs over W and X0 written in this test. Catches a w_bar four times too small (issue 31:
    an unsound tube that no other test saw with the design store on), a wrong support direction or a dropped
    constraint row in c, a lam over the wrong vertices, a sign in L_B, a_f's min over the wrong rows."""
    ctl, pr, des0 = lc
    des = D.design_tube(pr.model, pr.constraints, pr.theta_vertices, pr.W, ctl.Q, ctl.R, pr.x_ref,
                        0.5 * (pr.theta_lo + pr.theta_hi), des0.lam, float(np.max(pr.theta_hi - pr.theta_lo)),
                        K=des0.K, P=des0.P, H_x=des0.H_x)
    t = tube_truth(pr, des.K, des.H_x, pr.theta_vertices)
    np.testing.assert_allclose(des.w_tilde, t["w_tilde"], rtol=1e-7, atol=1e-10)
    assert des.w_bar == pytest.approx(t["w_bar"], rel=1e-7)
    np.testing.assert_allclose(des.c, t["c"], rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(des.lam_rows, t["lam_rows"], rtol=1e-7, atol=1e-10)
    assert des.lam == pytest.approx(t["lam_rows"].max(), rel=1e-7)
    assert des.L_B == pytest.approx(t["L_B"], rel=1e-7, abs=1e-10)
    assert des.a_f == pytest.approx(t["a_f"], rel=1e-7)


@pytest.mark.parametrize("frac,pos", [(1.0, 0.5), (0.5, 0.1), (0.2, 0.9), (0.02, 0.5)])
def test_lc_controller_tube_inputs_equal_their_lp_definitions(lc, frac, pos):
    """What the LC controller puts into its QP (and hands its cvxpy oracle, which reads them from the controller):
    the per-row disturbance bound w (= w_bar for every row, rowwise off), the tightening c, the terminal a_f and the
    contraction rho_t(th_bar, eta) = min(lam, rho(th_bar) + eta L_B) equal the LPs of this test, for the design the
    runner served (cache or store included). Catches a stale or wrong cached design, the controller using
    w_tilde's min or a wrong row, rho_t with the Köhler term at the wrong th_bar or without eta L_B."""
    ctl, pr, des = lc
    t = tube_truth(pr, des.K, des.H_x, pr.theta_vertices)
    assert ctl.cfg.rho_mode == "min" and not ctl.cfg.rowwise
    np.testing.assert_allclose(ctl.w, np.full(des.H_x.shape[0], t["w_bar"]), rtol=1e-7)
    np.testing.assert_allclose(des.c, t["c"], rtol=1e-7, atol=1e-10)
    assert des.a_f == pytest.approx(t["a_f"], rel=1e-7)
    lo, hi = pr.theta_lo, pr.theta_hi
    eta = frac * (hi - lo)
    tb = lo + eta / 2 + pos * ((hi - lo) - eta)
    mod, K, H_x = pr.model, des.K, des.H_x
    Acl = mat_of(mod.A0, mod.A, tb) + mat_of(mod.B0, mod.B, tb) @ K
    rho = max(lp_max(Hi @ Acl, H_x, np.ones(len(H_x))) for Hi in H_x)
    kohler = rho + float(np.max(eta)) * t["L_B"]
    np.testing.assert_allclose(ctl.rho_t(tb, eta), np.full(len(H_x), min(float(t["lam_rows"].max()), kohler)),
                               rtol=1e-7)
    # on this plant rho(th_bar) = lam, so the min hides the Koehler term: check it alone (rho_mode=kohler)
    alone = copy.copy(ctl)
    alone.cfg, alone._rho_cache = ctl.cfg.model_copy(update={"rho_mode": "kohler"}), None
    np.testing.assert_allclose(alone.rho_t(tb, eta), np.full(len(H_x), kohler), rtol=1e-7)


@pytest.mark.parametrize("seed", range(2))
def test_lc_qp_equals_the_cvxpy_oracle_fed_with_the_lp_constants(lc, seed):
    """The LC QP the controller solves equals its cvxpy formulation (`cvxpy_oracle`, written apart from the QP
    assembly) when the oracle gets w, rho, c and a_f from this test's LPs instead of from the controller (in
    test_qp_oracle.py the oracle reads them from the controller under test, so a wrong constant there is a wrong
    constant in both): the same plan (v, x_bar) and optimum, and the QP's tube sizes s feasible for the fed oracle.
    Catches the QP's tube rows without the contraction rho (its s then breaks the oracle's rows); constraints that
    are not active at these interior optima are the next test's (the terminal scaling a_f binds in neither, and is
    checked against its LP definition above)."""
    import cvxpy as cp
    ctl, pr, des = lc
    t = tube_truth(pr, des.K, des.H_x, pr.theta_vertices)
    rng = np.random.default_rng(seed)
    x = np.array([rng.uniform(0.6, 1.0), rng.uniform(-0.3, 0.3)])
    lo, hi = pr.theta_lo, pr.theta_hi
    eta = rng.uniform(0.2, 1.0) * (hi - lo)
    tb = lo + eta / 2 + rng.uniform() * ((hi - lo) - eta)
    th_hat = tb + rng.uniform(-0.5, 0.5) * eta
    res = ctl.qp.solve(ctl.params_for(x, th_hat, tb, eta))
    mod, K, H_x = pr.model, des.K, des.H_x
    Acl = mat_of(mod.A0, mod.A, tb) + mat_of(mod.B0, mod.B, tb) @ K
    rho = min(float(t["lam_rows"].max()),
              max(lp_max(Hi @ Acl, H_x, np.ones(len(H_x))) for Hi in H_x) + float(np.max(eta)) * t["L_B"])
    fed = copy.copy(ctl)
    fed.w = np.full(len(H_x), t["w_bar"])
    fed.design = dataclasses.replace(des, c=t["c"], a_f=t["a_f"])
    fed.rho_t = lambda *_: np.full(len(H_x), rho)
    prob, var = fed.cvxpy_oracle(x, th_hat, tb, eta)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal" and res.solved, (prob.status, res.status)
    np.testing.assert_allclose(res.z[ctl.i_v:ctl.i_s], var["v"].value.reshape(-1), atol=1e-6)
    np.testing.assert_allclose(res.z[ctl.i_xb:ctl.i_v].reshape(-1, len(x)), var["xb"].value, atol=1e-6)
    # the tube sizes s have no cost (any feasible s is optimal): the QP's must be feasible in the fed oracle
    var["xh"].value, var["xb"].value = res.z[:ctl.i_xb].reshape(-1, len(x)), res.z[ctl.i_xb:ctl.i_v].reshape(-1, len(x))
    var["v"].value, var["s"].value = res.z[ctl.i_v:ctl.i_s].reshape(-1, 1), res.z[ctl.i_s:]
    assert max(float(np.max(np.atleast_1d(c.violation()))) for c in prob.constraints) < 1e-6
    assert prob.objective.value == pytest.approx(prob.value, abs=1e-6, rel=1e-6)


@pytest.mark.parametrize("height", [0.3, 1.3])
def test_lc_qp_feasibility_boundary_is_the_lp_fed_oracles(lc, height):
    """Where the tube constraints bind: the largest climb rate v* at which the controller's QP still has a plan
    (bisection, prior set) is the cvxpy oracle's, fed with this test's LP constants: the oracle has a plan at
    0.995 v* and none at 1.005 v*. Catches the assembled QP's disturbance bound halved (the interior optimum of the
    test above does not see it), a tightening c scaled down, a tube growth without w."""
    import cvxpy as cp
    ctl, pr, des = lc
    t = tube_truth(pr, des.K, des.H_x, pr.theta_vertices)
    lo, hi = pr.theta_lo, pr.theta_hi
    eta, tb = hi - lo, 0.5 * (lo + hi)

    def plans(v):
        return ctl.qp.solve(ctl.params_for(np.array([height, v]), tb, tb, eta)).solved
    a, b = 0.0, 20.0
    assert plans(a) and not plans(b)
    for _ in range(40):
        m = 0.5 * (a + b)
        a, b = (m, b) if plans(m) else (a, m)
    fed = copy.copy(ctl)
    fed.w = np.full(len(des.H_x), t["w_bar"])
    fed.design = dataclasses.replace(des, c=t["c"], a_f=t["a_f"])
    fed.rho_t = lambda *_: np.full(len(des.H_x), float(t["lam_rows"].max()))  # rho(th_bar) = lam on this plant
    assert ctl.rho_t(tb, eta) == pytest.approx(float(t["lam_rows"].max()), rel=1e-9)
    status = []
    for v in (0.995 * a, 1.005 * a):
        prob, _ = fed.cvxpy_oracle(np.array([height, v]), tb, tb, eta)
        prob.solve(solver=cp.CLARABEL)
        status.append(prob.status)
    assert status == ["optimal", "infeasible"], (a, status)


# ------------------------------------------------------------------------------------------- set membership
@st.composite
def box_and_rows(draw):
    p = draw(st.integers(1, 3))
    m = draw(st.integers(1, 6))
    ints = st.integers(-6, 6)
    lo = np.array([draw(st.integers(-4, 2)) for _ in range(p)], float)
    hi = lo + np.array([draw(st.integers(1, 5)) for _ in range(p)], float)
    G = np.array([[draw(ints) for _ in range(p)] for _ in range(m)], float) / 3.0
    if draw(st.booleans()):  # rows in one parameter each (the separable closed form's case)
        keep = np.array([draw(st.integers(0, p - 1)) for _ in range(m)])
        G = np.where(np.arange(p)[None, :] == keep[:, None], G, 0.0)
    inside = lo + np.array([draw(st.floats(0.0, 1.0)) for _ in range(p)]) * (hi - lo)
    slack = np.array([draw(st.floats(-2.0, 3.0)) for _ in range(m)])
    return lo, hi, G, G @ inside + slack


@settings(max_examples=200, deadline=None, derandomize=True)
@given(box_and_rows())
def test_box_intersect_is_the_bounding_box_of_the_intersection(case):
    """`box_intersect` (closed forms, dual simplex, and the HiGHS path) equals the bounding box of the box
    intersected with every row, by 2p LPs written here; empty exactly when the LPs are infeasible; half the cases
    have rows in one parameter each (the separable closed form). Catches a dropped or negated row, a closed form
    that swaps lo and hi or skips a parameter, a simplex stopping one pivot early."""
    lo, hi, G, g = case
    truth = lp_box(lo, hi, G, g)
    for method in ("auto", "lp"):
        a, b = box_intersect(lo, hi, G, g, method)
        if truth is None:
            assert np.any(a > b + 1e-9), (method, a, b)
            continue
        if np.any(truth[1] - truth[0] < 1e-7):  # (nearly) a point or a face: emptiness is a matter of round-off
            continue
        np.testing.assert_allclose(a, truth[0], atol=1e-7, err_msg=method)
        np.testing.assert_allclose(b, truth[1], atol=1e-7, err_msg=method)


def coupled_model(p: int, seed: int) -> AffineModel:
    rng = np.random.default_rng(seed)
    n = 3
    A0 = np.eye(n) + 0.1 * np.diag(np.ones(n - 1), 1)
    B0 = np.zeros((n, 1))
    B0[-1] = 0.1
    A = 0.05 * rng.uniform(-1, 1, size=(p, n, n))
    B = 0.05 * rng.uniform(0.2, 1.0, size=(p, n, 1))
    E = 0.02 * rng.uniform(-1, 1, size=(p, n))
    return AffineModel(A0, B0, 0.01 * np.ones(n), A, B, E)


@pytest.mark.parametrize("p,seed", [(1, 0), (2, 1), (3, 2)])
def test_set_membership_update_is_the_bounding_box_of_the_new_rows(p, seed):
    """`SetMembership.update` (box shape) along a trajectory: each new set equals the bounding box (2p LPs here)
    of the previous box intersected with the rows G_k th <= g_k of the transition, G_k = -H_w D(x, u) and
    g_k = h_w - H_w (x+ - A0 x - B0 u - E0) written out from the model's matrices; theta* stays inside and the set
    shrinks. Catches a skipped row of the update (issue 31: only the wind scenario's closed loop noticed), a sign
    error in the offset d or in G_k, an update against Theta_0 instead of Theta_{k-1}."""
    mod = coupled_model(p, seed)
    rng = np.random.default_rng(100 + seed)
    n = mod.A0.shape[0]
    Hw, hw = np.vstack([np.eye(n), -np.eye(n)]), np.full(2 * n, 0.01)
    theta = rng.uniform(0.4, 1.2, size=p)
    sm = SetMembership(mod, Hw, hw, np.full(p, 0.2), np.full(p, 1.4), shape="box")
    x = np.zeros(n)
    for k in range(60):
        u = rng.uniform(-1, 1, size=1)
        w = 0.01 * (rng.choice([-1.0, 1.0], size=n) if k % 3 == 0 else rng.uniform(-1, 1, size=n))
        x_next = mat_of(mod.A0, mod.A, theta) @ x + mat_of(mod.B0, mod.B, theta) @ u + mat_of(mod.E0, mod.E, theta) + w
        Gk = -Hw @ regressor(mod, x, u)
        gk = hw - Hw @ (x_next - mod.A0 @ x - mod.B0 @ u - mod.E0)
        prev_lo, prev_hi = sm.state.lo.copy(), sm.state.hi.copy()
        truth = lp_box(prev_lo, prev_hi, Gk, gk)
        assert truth is not None
        assert sm.update(x, u, x_next)
        np.testing.assert_allclose(sm.state.lo, truth[0], atol=1e-9, err_msg=f"k={k}")
        np.testing.assert_allclose(sm.state.hi, truth[1], atol=1e-9, err_msg=f"k={k}")
        assert np.all(theta >= sm.state.lo - 1e-9) and np.all(theta <= sm.state.hi + 1e-9)
        x = np.clip(x_next, -2, 2)
    assert np.max(sm.state.hi - sm.state.lo) < 0.9 * 1.2


def test_hypercube_update_is_the_written_out_rule():
    """The hypercube shape (the LC tube's): from the LP bounding box [lo', hi'] of Theta_{k-1} ∩ Delta_k,
    eta' = max(hi' - lo'); only when eta' < eta_{k-1}: eta_k = eta' and th_bar_k = clip((lo' + hi')/2,
    th_bar_{k-1} -+ (eta_{k-1} - eta_k)/2), else the set is kept. Catches a non-nested centre (no clip), the
    clip's half-width without the 1/2, a set that grows."""
    p, seed = 2, 3
    mod = coupled_model(p, seed)
    rng = np.random.default_rng(7)
    n = mod.A0.shape[0]
    Hw, hw = np.vstack([np.eye(n), -np.eye(n)]), np.full(2 * n, 0.01)
    theta = rng.uniform(0.4, 1.2, size=p)
    sm = SetMembership(mod, Hw, hw, np.full(p, 0.2), np.full(p, 1.4), shape="hypercube")
    x = np.zeros(n)
    shrunk = 0
    for _ in range(60):
        u = rng.uniform(-1, 1, size=1)
        w = 0.01 * rng.uniform(-1, 1, size=n)
        x_next = mat_of(mod.A0, mod.A, theta) @ x + mat_of(mod.B0, mod.B, theta) @ u + mat_of(mod.E0, mod.E, theta) + w
        Gk = -Hw @ regressor(mod, x, u)
        gk = hw - Hw @ (x_next - mod.A0 @ x - mod.B0 @ u - mod.E0)
        s = sm.state
        tb0, eta0 = s.theta_bar.copy(), s.eta
        lo1, hi1 = lp_box(s.lo, s.hi, Gk, gk)
        eta1 = float(np.max(hi1 - lo1))
        if eta1 < eta0:
            want_eta = eta1
            want_tb = np.clip((lo1 + hi1) / 2, tb0 - (eta0 - eta1) / 2, tb0 + (eta0 - eta1) / 2)
            shrunk += 1
        else:
            want_eta, want_tb = eta0, tb0
        assert sm.update(x, u, x_next)
        assert sm.state.eta == pytest.approx(want_eta, abs=1e-9)
        np.testing.assert_allclose(sm.state.theta_bar, want_tb, atol=1e-9)
        np.testing.assert_allclose(sm.state.lo, want_tb - want_eta / 2, atol=1e-9)
        assert np.all(np.abs(theta - sm.state.theta_bar) <= sm.state.eta / 2 + 1e-9)
        x = np.clip(x_next, -2, 2)
    assert shrunk >= 3


# ------------------------------------------------------------------------------------------- LMS
def test_lms_step_is_the_projected_gradient_formula():
    """`lms_step` and `LMSEstimator.update` equal th + mu D' (x+ - A(th) x - B(th) u - E(th)), clipped to the box,
    with D and the prediction written out here. Catches a flipped sign of the step (issue 31: the LMS tests did not
    see it), the error taken at the prior instead of th_hat, a missing projection."""
    rng = np.random.default_rng(5)
    for p in (1, 2, 3):
        mod = coupled_model(p, 10 + p)
        for _ in range(20):
            th = rng.uniform(0.3, 1.3, size=p)
            x, u, x_next = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 1), rng.uniform(-1, 1, 3)
            mu = rng.uniform(0.5, 20.0)
            lo, hi = np.full(p, 0.2), np.full(p, 1.4)
            err = x_next - (mat_of(mod.A0, mod.A, th) @ x + mat_of(mod.B0, mod.B, th) @ u
                            + mat_of(mod.E0, mod.E, th))
            want = np.clip(th + mu * regressor(mod, x, u).T @ err, lo, hi)
            np.testing.assert_allclose(lms_step(mod, th, mu, x, u, x_next, lo, hi), want, rtol=1e-12, atol=1e-14)
            est = LMSEstimator(mod, th, mu, sup_D2=1.0 / (2 * mu), policy="enforce")
            np.testing.assert_allclose(est.update(x, u, x_next, lo, hi), want, rtol=1e-12, atol=1e-14)


def test_lms_converges_on_noiseless_data():
    """Noiseless transitions from random (x, u) with mu below Lemma 4's bound (1/mu > sup ||D||^2, computed here):
    th_hat converges to theta* (to 1e-6 within 400 steps) from a start far from it. Catches a flipped sign (th_hat
    runs to the box's edge), an error taken with the wrong sign of the offset, a step that ignores the input part."""
    p = 2
    mod = coupled_model(p, 21)
    rng = np.random.default_rng(9)
    theta = np.array([0.9, 0.45])
    lo, hi = np.full(p, 0.0), np.full(p, 2.0)
    samples = [(rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 1)) for _ in range(400)]
    sup = max(np.linalg.norm(regressor(mod, x, u), 2) ** 2 for x, u in samples)
    est = LMSEstimator(mod, np.array([1.6, 1.5]), 0.9 / sup, sup, policy="enforce")
    for x, u in samples:
        x_next = mat_of(mod.A0, mod.A, theta) @ x + mat_of(mod.B0, mod.B, theta) @ u + mat_of(mod.E0, mod.E, theta)
        est.update(x, u, x_next, lo, hi)
    np.testing.assert_allclose(est.theta_hat, theta, atol=1e-6)
