"""EHT's `unconstrained_first` (controllers/efficient_homothetic.py): the cost's unconstrained optimum with the
nominal-centre tube is taken only where it is feasible, and is then the QP's optimum. Checked against the assembled
QP (`unconstrained_first=false`, itself checked against the cvxpy oracle in test_assembled_tubes.py) at random
states and parameter sets, where the draws both hit and miss the shortcut. A killing test of `make mutate` (its
name, docs/mutation.md)."""
from pathlib import Path

import numpy as np
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.runner import build_controller, build_plant, control_problem


PLANTS = {"altitude": ["plant=quadrotor_altitude"],
          # bounded measurement noise (thesis sec. 2.9): alpha_0 = s0 > 0, so every constraint row sees alpha c
          "decoupled_noise": ["plant=quadrotor_decoupled", "plant.noise=true"]}


@pytest.fixture(scope="module", params=sorted(PLANTS))
def eht(request, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    out = {}
    for flag in ("true", "false"):
        rc = compose_config([*PLANTS[request.param], "controller=efficient_homothetic",
                             f"controller.unconstrained_first={flag}", f"runner.cache_dir={cache}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        out[flag] = build_controller(rc, plant, pr, Path(cache))[0]
    return out, pr


def _draws(pr, n, seed):
    """Random states in the middle half of the state box (where a plan often exists) and random sub-boxes of
    Theta_0, theta_hat anywhere in them."""
    rng = np.random.default_rng(seed)
    lo0, hi0 = np.asarray(pr.theta_lo, float), np.asarray(pr.theta_hi, float)
    xl, xu = (np.asarray(b, float) for b in pr.x_bounds)
    for _ in range(n):
        x = xl + (xu - xl) * rng.uniform(0.25, 0.75, size=xl.size)
        a, b = rng.uniform(size=lo0.size), rng.uniform(size=lo0.size)
        lo = lo0 + (hi0 - lo0) * np.minimum(a, b) * 0.5
        hi = hi0 - (hi0 - lo0) * (1 - np.maximum(a, b)) * 0.5
        yield x, lo + (hi - lo) * rng.uniform(size=lo0.size), lo, hi


def _point(qp_ctl, ctl) -> np.ndarray:
    """ctl's solution (x_hat, z, v, alpha) in the assembled QP's variables."""
    z = np.zeros(qp_ctl.n_var)
    z[qp_ctl.i_xh:qp_ctl.i_z] = np.asarray(ctl.v_xh.value).ravel()
    z[qp_ctl.i_z:qp_ctl.i_v] = np.asarray(ctl.v_z.value).ravel()
    z[qp_ctl.i_v:qp_ctl.i_al] = np.asarray(ctl.v_v.value).ravel()
    z[qp_ctl.i_al:] = np.asarray(ctl.v_al.value).ravel()
    return z


def _nominal_tube(c, pr, x, V, lo, hi):
    """The nominal centre z_0 = x, z_{l+1} = A(th_bar) z_l + B(th_bar)(K z_l + v_l) + E(th_bar) and its smallest
    dilations from the inclusion rows written out at every vertex of Theta_k (alpha_0 = s0, alpha >= 0)."""
    from rlc_cli.core.polytope import box_vertices
    mod, d = pr.model, c.design
    tb = 0.5 * (lo + hi)
    Z = [np.asarray(x, float)]
    for l in range(c.N):
        u = c.K @ Z[-1] + V[l]
        Z.append(mod.A_of(tb) @ Z[-1] + mod.B_of(tb) @ u + mod.E_of(tb))
    beta, al = c.beta(lo, hi), [c.s0]
    for l in range(c.N):
        u = c.K @ Z[l] + V[l]
        rows = [d.H_x @ (mod.A_of(t) @ Z[l] + mod.B_of(t) @ u + mod.E_of(t) - Z[l + 1]) + d.w_tilde
                for t in box_vertices(lo, hi).reshape(-1, c.p)]
        al.append(max(float(np.max(np.max(rows, axis=0) + beta * al[-1])), 0.0))
    return np.array(Z), np.array(al)


def _expected_shortcut(qp, pr, x, lo, hi):
    """From the assembled QP alone: the minimiser of its cost over (x_hat, v) with only the x_hat dynamics (a KKT
    solve), the nominal tube of that plan, and whether that point satisfies every row (None: within 1e-7 of the
    boundary, too close to call)."""
    D = qp._aqp.data(qp._last_prm)
    n, N = qp.n, qp.N
    keep = np.r_[qp.i_xh:qp.i_z, qp.i_v:qp.i_al]  # x_hat and v
    rows = slice(0, n * (N + 1))  # x_hat_0 = x_k and the theta_hat dynamics
    P, q = D.P.toarray()[np.ix_(keep, keep)], D.q[keep]
    Aeq, beq = D.A.toarray()[rows][:, keep], D.b[rows]
    k = len(keep)
    sol = np.linalg.solve(np.block([[P, Aeq.T], [Aeq, np.zeros((Aeq.shape[0], Aeq.shape[0]))]]),
                          np.concatenate([-q, beq]))[:k]
    V = sol[n * (N + 1):].reshape(N, qp.m_in)
    Z, al = _nominal_tube(qp, pr, x, V, lo, hi)
    z = np.zeros(qp.n_var)
    z[keep] = sol
    z[qp.i_z:qp.i_v], z[qp.i_al:] = Z.ravel(), al
    worst = float(np.max((D.G @ z - D.h_u) / (1.0 + np.abs(D.h_u))))
    return None if abs(worst) < 1e-7 else worst < 0


def test_the_shortcut_is_the_qp_optimum_where_it_is_taken(eht):
    """Over 80 draws: where the shortcut is taken its point satisfies every row and bound of the QP to 1e-9, its
    reported cost equals the point's QP cost and is never above the QP optimum's (PIQP stops within its tolerance
    above it), and the plans agree; where it is not, the step solved the QP itself and says so. Both happen."""
    ctls, pr = eht
    fast, qp = ctls["true"], ctls["false"]
    hit = miss = 0
    for x, th, lo, hi in _draws(pr, 80, seed=4):
        ok_f, ok_q = fast.solve_ht(x, th, lo, hi)[0], qp.solve_ht(x, th, lo, hi)[0]
        assert ok_f == ok_q, (x, lo, hi)
        if not ok_q:
            continue
        want = _expected_shortcut(qp, pr, x, lo, hi)  # taken exactly where the written-out check says so
        assert want is None or fast.last_unconstrained == want, (x, lo, hi, want)
        if not fast.last_unconstrained:
            miss += 1
            assert fast.ht.value == pytest.approx(qp.ht.value, rel=1e-9, abs=1e-9)
            continue
        hit += 1
        D = qp._aqp.data(qp._last_prm)
        z = _point(qp, fast)
        scale = 1.0 + np.abs(D.h_u).max()
        assert np.max(D.G @ z - D.h_u) <= 1e-9 * scale
        assert np.max(np.abs(D.A @ z - D.b)) <= 1e-9 * (1.0 + np.abs(D.b).max())
        assert np.all(z >= D.x_l - 1e-12)
        J = 0.5 * z @ D.P @ z + D.q @ z + fast._constant(np.atleast_1d(pr.model.steady_input(th, fast.x_ref)))
        assert fast.ht.value == pytest.approx(J, rel=1e-9, abs=1e-9)
        assert fast.ht.value <= qp.ht.value + 1e-9 * (1.0 + abs(qp.ht.value))
        assert fast.ht.value == pytest.approx(qp.ht.value, rel=1e-7, abs=1e-7)
        np.testing.assert_allclose(np.asarray(fast.v_v.value), np.asarray(qp.v_v.value), atol=1e-5)
    assert hit >= 10 and miss >= 5, (hit, miss)


def test_the_nominal_centre_tube_is_its_max_recursion_over_the_vertices(eht):
    """`tightest_tube` bounds the growth by sum_r |H_x D_r| (hi - lo) / 2; recomputed here at every vertex of
    Theta_k from the rows' definition (the same centres and inputs)."""
    ctls, pr = eht
    c = ctls["true"]
    rng = np.random.default_rng(5)
    for x, _, lo, hi in _draws(pr, 5, seed=6):
        V = rng.normal(scale=0.05, size=(c.N, c.m_in))
        a = c.tightest_tube(x, None, V, lo, hi)
        Z, ref = _nominal_tube(c, pr, x, V, lo, hi)
        np.testing.assert_allclose(a, ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c._tube_centres, Z, rtol=1e-12, atol=1e-12)
        Zc = c._tube_centres
        assert np.array_equal(c.tightest_tube(x, None, V, lo, hi), a)  # the step's second call: from the cache
        assert c._tube_centres is Zc
        V2 = V + 0.01
        np.testing.assert_allclose(c.tightest_tube(x, None, V2, lo, hi), _nominal_tube(c, pr, x, V2, lo, hi)[1],
                                   rtol=1e-12, atol=1e-12)  # and a new plan is not served from the cache


def test_the_shortcut_refuses_a_row_violated_by_1e_6(eht):
    """At a draw where the shortcut is taken, a terminal bound a_f lowered to 1e-6 below what its point needs (the
    constraint rows do not involve a_f) makes the same point infeasible: the shortcut must decline it, and take it
    with 1e-6 to spare; the same for the most binding constraint row's f."""
    from dataclasses import replace
    ctls, pr = eht
    c = ctls["true"]
    for x, th, lo, hi in _draws(pr, 40, seed=4):
        if c.solve_ht(x, th, lo, hi)[0] and c.last_unconstrained:
            break
    else:
        pytest.fail("no draw took the shortcut")
    Z, al, d = np.asarray(c.v_z.value), np.asarray(c.v_al.value), c.design
    need = float(np.max(d.H_x @ (Z[-1] - c.x_ref) + al[-1]))
    assert need <= d.a_f + 1e-9
    try:
        c.design = replace(d, a_f=need - 1e-6)
        assert not c._try_unconstrained(x, th, lo, hi)
        c.design = replace(d, a_f=need + 1e-6)
        assert c._try_unconstrained(x, th, lo, hi)
    finally:
        c.design = d
    # the same for the constraint rows: the most binding one's f moved to 1e-6 below / above what the point needs
    pr0, cons = c.problem, c.problem.constraints
    V = np.asarray(c.v_v.value)
    lhs = Z[:-1] @ c._FK.T + V @ cons.G.T + al[:-1, None] * d.c[None, :]
    i = int(np.argmax(np.max(lhs - cons.f, axis=0)))
    try:
        for shift, ok in ((-1e-6, False), (1e-6, True)):
            f = cons.f.copy()
            f[i] = float(np.max(lhs[:, i])) + shift
            c.problem = replace(pr0, constraints=replace(cons, f=f))
            assert c._try_unconstrained(x, th, lo, hi) == ok, shift
    finally:
        c.problem = pr0
