"""The QPs the controllers solve (assembled by hand for PIQP) equal independent cvxpy formulations."""
import cvxpy as cp
import numpy as np
import pytest

from rlc_cli.runner import build_controller, build_plant, control_problem


@pytest.fixture
def lc(altitude_lc):
    return altitude_lc


@pytest.mark.parametrize("seed", range(6))
def test_lambda_tube_qp_equals_cvxpy_oracle(lc, seed):
    ctl, pr = lc
    rng = np.random.default_rng(seed)
    x = np.array([rng.uniform(0.55, 1.05), rng.uniform(-0.4, 0.4)])
    lo, hi = pr.theta_lo[0], pr.theta_hi[0]
    eta = rng.uniform(0.2, 1.0) * (hi - lo)
    tb = np.array([rng.uniform(lo + eta / 2, hi - eta / 2)])
    th_hat = np.array([rng.uniform(tb[0] - eta / 2, tb[0] + eta / 2)])
    prm = ctl.params_for(x, th_hat, tb, eta)
    res = ctl.qp.solve(prm)
    prob, var = ctl.cvxpy_oracle(x, th_hat, tb, eta)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    assert res.solved, res.status
    z = res.z
    v = z[ctl.i_v:ctl.i_s]
    np.testing.assert_allclose(v, var["v"].value.reshape(-1), atol=1e-6)
    xb = z[ctl.i_xb:ctl.i_v].reshape(-1, 2)
    np.testing.assert_allclose(xb, var["xb"].value, atol=1e-6)
    # same optimum: the oracle's objective at our solution equals its own optimum
    var["xh"].value = z[:ctl.i_xb].reshape(-1, 2)
    var["xb"].value, var["v"].value, var["s"].value = xb, v.reshape(-1, 1), z[ctl.i_s:]
    assert prob.objective.value == pytest.approx(prob.value, abs=1e-6, rel=1e-6)


def test_lambda_tube_qp_infeasible_far_outside(lc):
    ctl, pr = lc
    prm = ctl.params_for(np.array([1.45, 6.0]), pr.theta_lo, 0.5 * (pr.theta_lo + pr.theta_hi),
                         float(pr.theta_hi[0] - pr.theta_lo[0]))
    assert not ctl.qp.solve(prm).solved


def test_nominal_mpc_qp_equals_cvxpy(tmp_path):
    from rlc_cli.compose import compose_config
    rc = compose_config(["controller=nominal_mpc", "runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    ctl, _, _ = build_controller(rc, plant, pr, None)
    mod, cons, N = pr.model, pr.constraints, ctl.N
    rng = np.random.default_rng(0)
    for _ in range(4):
        x0 = np.array([rng.uniform(0.3, 1.3), rng.uniform(-1, 1)])
        dec = ctl.step(0, x0)
        X, U = cp.Variable((N + 1, 2)), cp.Variable((N, 1))
        th = ctl.theta
        uss = mod.steady_input(th, pr.x_ref)
        Lq, Lr, Lp = (np.linalg.cholesky(M).T for M in (ctl.Q, ctl.R, ctl.Pf))
        cost = cp.sum_squares(Lp @ (X[N] - pr.x_ref))
        cs = [X[0] == x0]
        for l in range(N):
            cost += cp.sum_squares(Lq @ (X[l] - pr.x_ref)) + cp.sum_squares(Lr @ (U[l] - uss))
            cs.append(X[l + 1] == mod.A_of(th) @ X[l] + mod.B_of(th) @ U[l] + mod.E_of(th))
            cs.append(cons.G[4:] @ U[l] <= cons.f[4:])
            if l > 0:
                cs.append(cons.F[:4] @ X[l] <= cons.f[:4])
        cs.append(cons.F[:4] @ X[N] <= cons.f[:4])
        prob = cp.Problem(cp.Minimize(cost), cs)
        prob.solve(solver=cp.CLARABEL)
        assert dec.info.solved
        np.testing.assert_allclose(dec.u, U.value[0], atol=1e-6)


@pytest.mark.parametrize("N", [5, pytest.param(20, marks=pytest.mark.slow)])
def test_direct_lambda_tube_stage_ordered_multistage_qp_equals_cvxpy_oracle(tmp_path, N):
    """The 12-state LC QP goes to PIQP stage by stage with the multistage KKT (AffineQP order/kkt); its solution,
    mapped back, is the cvxpy oracle's (wind, a learned set inside the prior).

    make test flies horizon 5, make test-slow the default 20 as well: every stage block of the QP (x_hat_l, x_bar_l,
    v_l, s_l and their rows), the stage order and the KKT solver (chosen by n >= 8), the condensed form (auto's
    choice at N = 5 too) and the infeasible QP at the prior are the same at N = 5 (measured), and the sparse QP's
    setup (an assembly per parameter, each O(N)) and the oracle cost about a third (2.8 vs 8 s CPU at load 3)."""
    from rlc_cli.compose import compose_config
    rc = compose_config(["plant=quadrotor", "scenario=wind", "controller=lambda_tube", f"controller.horizon={N}",
                         f"runner.cache_dir={tmp_path}"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    ctl, _, _ = build_controller(rc, plant, pr, None)
    assert ctl.qp.order is not None and ctl.n == 12 and ctl.N == N
    x = plant.initial_state()
    tb = np.array([31.2, 0.3, 0.15])
    eta = np.array([0.6, 0.1, 0.1])
    th_hat = tb + np.array([0.1, -0.02, 0.01])
    res = ctl.qp.solve(ctl.params_for(x, th_hat, tb, eta))
    assert res.solved, res.status
    prob, var = ctl.cvxpy_oracle(x, th_hat, tb, eta)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == "optimal"
    v = res.z[ctl.i_v:ctl.i_s].reshape(ctl.N, ctl.m_in)
    np.testing.assert_allclose(v, var["v"].value, atol=2e-5)
    var["xh"].value = res.z[:ctl.i_xb].reshape(-1, ctl.n)
    var["xb"].value = res.z[ctl.i_xb:ctl.i_v].reshape(-1, ctl.n)
    var["v"].value, var["s"].value = v, res.z[ctl.i_s:]
    assert prob.objective.value == pytest.approx(prob.value, abs=1e-5, rel=1e-6)
    # the condensed form (the default: V only, the rows as cutting planes) solves the same QP, by its numpy
    # reference and by the compiled kernel (docs/kernels.md)
    assert ctl.qp_form == "condensed"
    prm = ctl.params_for(x, th_hat, tb, eta)
    cond = ctl._solve_condensed(prm)
    assert cond.solved, cond.status
    np.testing.assert_allclose(cond.z[ctl.i_v:ctl.i_s].reshape(ctl.N, ctl.m_in), v, atol=1e-6)
    np.testing.assert_allclose(cond.z[:ctl.i_v], res.z[:ctl.i_v], atol=1e-5)  # x_hat, x_bar (PIQP eps 1e-8)
    assert cond.objective == pytest.approx(res.objective, rel=1e-7)
    assert ctl._ws.last_rows < ctl._ws.n_rows / 5  # it got there on a fraction of the rows
    ker = ctl._solve_kernel(prm)
    assert ker is not None and ker.solved
    np.testing.assert_allclose(ker.z, cond.z, rtol=0, atol=1e-11)
    assert ker.objective == pytest.approx(cond.objective, rel=1e-12)
    # at the prior, at rest, the tube cannot fit (s_inf > a_f): every form says infeasible
    mid = 0.5 * (pr.theta_lo + pr.theta_hi)
    prm0 = ctl.params_for(pr.x_ref, mid, mid, pr.theta_hi - pr.theta_lo)
    assert not ctl.qp.solve(prm0).solved
    bad = ctl._solve_condensed(prm0)
    assert not bad.solved and bad.status == "primal_infeasible"
    bad = ctl._solve_kernel(prm0)
    assert not bad.solved and bad.status == "primal_infeasible"


@pytest.mark.parametrize("hover", ["rigorous", "relinearised"])
def test_condensed_lambda_tube_equals_sparse_on_the_altitude_loop(tmp_path, hover):
    """controller.qp_form=condensed on the 2-state loop: the same v, x and objective as the sparse PIQP QP over
    random states and sets (both hover-input forms), and the same verdict where the QP is infeasible."""
    from rlc_cli.compose import compose_config
    rc = compose_config(["controller.qp_form=condensed", f"controller.hover_input={hover}",
                         f"runner.cache_dir={tmp_path}"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    ctl, _, _ = build_controller(rc, plant, pr, tmp_path)
    assert ctl.qp_form == "condensed" and ctl.qp_size == (ctl.N * ctl.m_in, ctl.N * pr.constraints.F.shape[0] + ctl.n_H)
    from rlc_cli.runner.build import ControllerView
    assert ControllerView.of(ctl).qp_size == list(ctl.qp_size) and ctl._qp is None  # the runner never builds it
    rng = np.random.default_rng(7)
    lo, hi = pr.theta_lo[0], pr.theta_hi[0]
    verdicts = []
    for _ in range(12):
        x = np.array([rng.uniform(0.3, 1.4), rng.uniform(-1.5, 1.5)])
        eta = rng.uniform(0.05, 1.0) * (hi - lo)
        tb = np.array([rng.uniform(lo + eta / 2, hi - eta / 2)])
        th_hat = np.array([rng.uniform(tb[0] - eta / 2, tb[0] + eta / 2)])
        prm = ctl.params_for(x, th_hat, tb, eta)
        sp_, cd, ker = ctl.qp.solve(prm), ctl._solve_condensed(prm), ctl._solve_kernel(prm)
        assert sp_.solved == cd.solved == ker.solved, (x, eta, sp_.status, cd.status, ker.status)
        verdicts.append(cd.solved)
        if cd.solved:
            np.testing.assert_allclose(cd.z[:ctl.i_s], sp_.z[:ctl.i_s], atol=1e-6)
            assert cd.objective == pytest.approx(sp_.objective, rel=1e-6, abs=1e-8)
            np.testing.assert_allclose(ker.z, cd.z, rtol=0, atol=1e-11)
    assert any(verdicts)


@pytest.mark.parametrize("N", [1, 2, 7, 20])
def test_affine_chain_is_the_simulated_prediction(N):
    """x_l = a_l + Gam_l V equals the recursion x_{l+1} = A x_l + B v_l + E for random V, one chain or two batched."""
    from rlc_cli.core.condensed import affine_chain
    rng = np.random.default_rng(N)
    n, m = 5, 2
    A, B, E = rng.normal(size=(2, n, n)) * 0.5, rng.normal(size=(2, n, m)), rng.normal(size=(2, n))
    x0, V = rng.normal(size=n), rng.normal(size=N * m)
    Gam2, a2 = affine_chain(A, B, E, x0, N)
    for c in range(2):
        Gam, a = affine_chain(A[c], B[c], E[c], x0, N)
        assert Gam.shape == (N + 1, n, N * m) and a.shape == (N + 1, n)
        np.testing.assert_array_equal(Gam, Gam2[c])
        np.testing.assert_array_equal(a, a2[c])
        x = x0
        for l in range(N + 1):
            np.testing.assert_allclose(a[l] + Gam[l] @ V, x, rtol=1e-12, atol=1e-12)
            if l < N:
                x = A[c] @ x + B[c] @ V[l * m:(l + 1) * m] + E[c]


def test_working_set_qp_is_exact():
    """Row generation gives the full QP's solution (random strictly convex QPs with many redundant rows), starting
    from no rows or from a stale working set, and proves infeasibility where the full QP is infeasible."""
    import daqp
    from rlc_cli.core.condensed import INF, WorkingSetQP
    rng = np.random.default_rng(11)
    for _ in range(20):
        n, r = int(rng.integers(3, 12)), int(rng.integers(20, 200))
        L = rng.normal(size=(n, n))
        H = L @ L.T + 0.1 * np.eye(n)
        f = rng.normal(size=n) * 5
        A = rng.normal(size=(r, n))
        b = rng.uniform(0.1, 2.0, r)
        lo, hi = np.full(n, -INF), np.full(n, INF)
        lo[0] = -0.5  # one simple bound
        full = daqp.solve(H, f, A, np.concatenate([hi, b]), np.concatenate([lo, np.full(r, -INF)]),
                          np.zeros(n + r, dtype=np.int32))
        assert full[2] == 1
        ws = WorkingSetQP(r, tol=1e-10)
        rows, resid = (lambda idx, A=A, b=b: (A[idx], b[idx])), (lambda y, A=A, b=b: A @ y - b)
        for start in (np.zeros(0, int), rng.choice(r, 5, replace=False)):
            res = ws.solve(H, f, lo, hi, rows, resid, start=start)
            assert res.solved
            np.testing.assert_allclose(res.z, full[0], atol=1e-7)
            assert res.objective == pytest.approx(full[1], rel=1e-8, abs=1e-10)
            assert np.all(A @ res.z <= b + 1e-9)
    # infeasible: x_0 >= 1 and x_0 <= -1 among many slack rows
    n, r = 4, 60
    A = np.vstack([rng.normal(size=(r - 2, n)), -np.eye(n)[:1], np.eye(n)[:1]])
    b = np.concatenate([np.full(r - 2, 50.0), [-1.0, -1.0]])
    res = WorkingSetQP(r).solve(np.eye(n), np.zeros(n), np.full(n, -INF), np.full(n, INF),
                                lambda idx: (A[idx], b[idx]), lambda y: A @ y - b)
    assert not res.solved and res.status == "primal_infeasible"


def test_affine_qp_order_returns_the_same_solution_and_data():
    """A permuted AffineQP (any order, either KKT solver) solves the same QP: z and data() in the assembly's order."""
    import scipy.sparse as sp
    from rlc_cli.core.qp import AffineQP, QPData
    rng = np.random.default_rng(3)
    n, me, mi = 8, 3, 10
    L = rng.normal(size=(n, n))
    P0 = L @ L.T + np.eye(n)
    A0, G0 = rng.normal(size=(me, n)), rng.normal(size=(mi, n))

    def assemble(prm):
        return QPData(P=sp.csc_matrix(P0), q=rng_q + prm[0] * np.ones(n), A=sp.csc_matrix(A0 * (1 + prm[1])),
                      b=np.ones(me), G=sp.csc_matrix(G0), h_u=np.ones(mi) + prm[0], x_l=np.full(n, -5.0),
                      x_u=np.full(n, 5.0))
    rng_q = rng.normal(size=n)
    plain = AffineQP(assemble, 2)
    order = rng.permutation(n)
    perm = AffineQP(assemble, 2, order=order, kkt="sparse_ldlt")
    for prm in (np.zeros(2), np.array([0.3, -0.2])):
        a, b = plain.solve(prm), perm.solve(prm)
        assert a.solved and b.solved
        np.testing.assert_allclose(a.z, b.z, atol=1e-7)
        da, db = plain.data(prm), perm.data(prm)
        for name in ("P", "A", "G"):
            np.testing.assert_allclose(getattr(da, name).toarray(), getattr(db, name).toarray(), atol=1e-12)
        np.testing.assert_allclose(da.q, db.q)
    with pytest.raises(ValueError, match="permutation"):
        AffineQP(assemble, 2, order=[0, 0, 1, 2, 3, 4, 5, 6])
