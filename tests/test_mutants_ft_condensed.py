"""FT's condensed backend (controllers/flexible_tube.py, `backend=condensed`): the QP over v solved by DAQP with exact
cutting planes on the smallest admissible alphas (core.condensed `max_affine_chain`, `chain_jacobians`,
`WorkingSetQP.solve_cuts`). Checked against the sparse QP it replaces (the assembled AffineQP, itself checked
against the cvxpy oracle in test_assembled_tubes.py) at random states and parameter sets where the constraints
bind, so the cuts are exercised, not only the unconstrained round. A killing test of `make mutate` (its name,
docs/mutation.md)."""
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.compose import compose_config
from rlc_cli.core.condensed import chain_jacobians, max_affine_chain
from rlc_cli.runner import build_controller, build_plant, control_problem


PLANTS = {"altitude": ["plant=quadrotor_altitude"],
          # bounded measurement noise (thesis sec. 2.9): the tube starts at V x_k + |V| n_bar
          "decoupled_noise": ["plant=quadrotor_decoupled", "plant.noise=true"]}


@pytest.fixture(scope="module", params=sorted(PLANTS))
def ft(request, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    out = {}
    for b in ("condensed", "assembled"):
        rc = compose_config([*PLANTS[request.param], "controller=flexible_tube", f"controller.backend={b}",
                             f"runner.cache_dir={cache}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        out[b] = build_controller(rc, plant, pr, Path(cache))[0]
    return out, pr


def _draws(pr, n, seed=1):
    """Random states over the state box and random sub-boxes of Theta_0 (theta_hat at their centres)."""
    rng = np.random.default_rng(seed)
    lo0, hi0 = np.asarray(pr.theta_lo, float), np.asarray(pr.theta_hi, float)
    xl, xu = (np.asarray(b, float) for b in pr.x_bounds)
    for _ in range(n):
        x = xl + (xu - xl) * rng.uniform(size=xl.size)
        a, b = rng.uniform(size=lo0.size), rng.uniform(size=lo0.size)
        lo = lo0 + (hi0 - lo0) * np.minimum(a, b) * 0.5
        hi = hi0 - (hi0 - lo0) * (1 - np.maximum(a, b)) * 0.5
        yield x, 0.5 * (lo + hi), lo, hi


def _full_point(asm, cond) -> np.ndarray:
    """A backend's solution (x_hat, v, its alphas) in the assembled QP's variables (cond: the condensed backend, or
    the assembled one itself)."""
    z = np.zeros(asm.n_var)
    z[asm.i_xh:asm.i_v] = np.asarray(cond.v_xh.value).ravel()
    z[asm.i_v:asm.i_al] = np.asarray(cond.v_v.value).ravel()
    al = np.asarray(cond.v_al.value)
    z[asm.i_al:] = (al[:, asm.vrows] if asm.nm is not None else al).ravel()
    return z


def test_condensed_solves_the_sparse_qp_where_the_rows_bind(ft):
    """At 60 random (x, Theta_k): both backends agree on feasibility; where solved, the condensed point (with the
    smallest alphas) satisfies every row of the sparse QP to 1e-9 and its cost is the sparse optimum's (never above
    it by more than 1e-9 relative; PIQP's own is within its tolerance above), and the plans agree to PIQP's accuracy.
    At least a fifth of the solved draws needed cuts (rounds >= 2), so the row generation is what is tested; none
    fell back to the sparse QP (which would hide a wrong cut), and where no row of the sparse optimum is within
    1e-6 of binding the first round (the unconstrained optimum) was the answer."""
    ctls, pr = ft
    c, a = ctls["condensed"], ctls["assembled"]
    solved = cut = free = 0
    for x, th, lo, hi in _draws(pr, 60):
        okc, oka = c.solve_ht(x, th, lo, hi)[0], a.solve_ht(x, th, lo, hi)[0]
        assert okc == oka, (x, lo, hi)
        assert not c.last_fallback and c._cut.last_rounds <= 8, c._cut.last_rounds
        if not okc:
            continue
        solved += 1
        cut += c._cut.last_rounds >= 2
        D = a._aqp.data(a._last_prm)
        slack = D.h_u - D.G @ _full_point(a, a)  # the sparse backend's own solution
        if np.min(slack / (1.0 + np.abs(D.h_u))) > 1e-6:
            free += 1
            assert c._cut.last_rounds == 1 and c._cut.last_rows == 0
        z = _full_point(a, c)
        scale = 1.0 + np.abs(D.h_u).max()
        assert np.max(D.G @ z - D.h_u) <= 1e-9 * scale
        assert np.max(np.abs(D.A @ z - D.b)) <= 1e-9 * (1.0 + np.abs(D.b).max())
        assert c.ht.value == pytest.approx(a.ht.value, rel=1e-7, abs=1e-7)
        assert c.ht.value <= a.ht.value + 1e-9 * (1.0 + abs(a.ht.value))
        np.testing.assert_allclose(np.asarray(c.v_v.value), np.asarray(a.v_v.value), atol=1e-5)
    assert solved >= 12 and cut >= solved / 5 and free >= 1, (solved, cut, free)


def test_condensed_falls_back_to_the_sparse_qp_when_the_cuts_do_not_close(ft):
    """With one round allowed the cuts cannot close where rows bind: the step solves the sparse QP instead (built
    on first need, then `qp`), with the same answer as the assembled backend."""
    ctls, pr = ft
    c, a = ctls["condensed"], ctls["assembled"]
    rounds = c._cut.max_rounds
    c._cut.max_rounds = 1
    try:
        for x, th, lo, hi in _draws(pr, 40, seed=2):
            if a.solve_ht(x, th, lo, hi)[0] and c.solve_ht(x, th, lo, hi)[0] and c.qp is not None:
                break
        else:
            pytest.fail("no draw needed the fallback")
        assert c.backend == "condensed"
        np.testing.assert_allclose(np.asarray(c.v_v.value), np.asarray(a.v_v.value), atol=1e-9)
        assert c.ht.value == pytest.approx(a.ht.value, rel=1e-9)  # two PIQP solvers of the same QP
    finally:
        c._cut.max_rounds = rounds


def test_condensed_refuses_negative_multipliers(ft):
    """The exactness needs H(th) >= 0 and H_c >= 0 (monotone rows); a design violating it is refused by name."""
    ctls, _ = ft
    c = ctls["condensed"]
    keep = c.Hc.copy()
    c.Hc[0, 0] = -0.5 * np.abs(c.Hc).max()
    try:
        with pytest.raises(ValueError, match="multipliers are not >= 0"):
            c._build_ht()
    finally:
        c.Hc[:] = keep
        c._build_ht()


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(1, 4), st.integers(1, 3), st.integers(1, 6), st.integers(1, 3), st.integers(0, 2 ** 31 - 1))
def test_max_affine_chain_pieces_are_supporting_lower_bounds(k, n_i, N, m, seed):
    """With Hs >= 0: the chain is the elementwise max recursion; at its own pieces the Jacobians reproduce it
    exactly at V (affine there), and the same pieces' affine function is <= the chain at any other V."""
    rng = np.random.default_rng(seed)
    Hs = rng.uniform(0, 0.6, size=(n_i, k, k))
    Bs, c0 = rng.normal(size=(n_i, k, m)), rng.normal(size=(n_i, k))
    a0 = rng.normal(size=k)

    def chain(V):
        return max_affine_chain(a0, Hs, np.einsum("ikm,lm->lik", Bs, V) + c0[None])

    V = rng.normal(size=(N, m))
    al, arg = chain(V)
    ref = [a0]
    for l in range(N):
        ref.append(np.max(Hs @ ref[-1] + Bs @ V[l] + c0, axis=0))
    np.testing.assert_allclose(al, np.array(ref), rtol=1e-12, atol=1e-12)
    M = chain_jacobians(Hs, Bs, arg, N)
    W = rng.normal(size=(N, m))
    al_w, _ = chain(W)
    for l in range(N + 1):
        const = al[l] - M[l] @ V.ravel()
        lin = M[l] @ W.ravel() + const
        assert np.all(lin <= al_w[l] + 1e-9 * (1 + np.abs(al_w[l]))), l
        eps = 1e-7 * rng.normal(size=(N, m))  # the pieces hold near V (generic ties excluded by the draw)
        np.testing.assert_allclose(chain(V + eps)[0][l], M[l] @ (V + eps).ravel() + const, atol=1e-9)


def _polyhedral(seed, n=6, rows=40):
    """A strictly convex QP over A y <= b whose unconstrained optimum violates some rows, the reference by DAQP on
    all rows, and `evaluate` for `solve_cuts` (affine rows: each row is its own cut), rows scaled by 1 + |b|."""
    import daqp
    rng = np.random.default_rng(seed)
    R = np.triu(rng.normal(size=(n, n))) + 3 * np.eye(n)
    H = R.T @ R
    f = rng.normal(size=n) * 10
    A = rng.normal(size=(rows, n))
    b = rng.uniform(0.5, 2.0, size=rows)
    sc = 1.0 + np.abs(b)
    ref, fval, flag, _ = daqp.solve(H, f, A, b, np.full(rows, -1e30), np.zeros(rows, dtype=np.int32))
    assert flag == 1

    def evaluate(y):
        phi = (A @ y - b) / sc
        return phi, lambda idx: (A[idx] / sc[idx, None], b[idx] / sc[idx])
    return np.asfortranarray(R), f, A, b, evaluate, ref, fval


@pytest.mark.parametrize("seed", range(6))
def test_solve_cuts_is_the_qp_optimum_and_keeps_its_working_set(seed):
    """On a polyhedral family the cut loop is row generation: its answer is DAQP's on all rows (to 1e-9), the
    active set is the reference's, a second solve of the same data starts from the kept rows and needs at most two
    rounds (round 0 and one with them), and the timing and iteration counts are those of the solves."""
    import time
    from rlc_cli.core.condensed import WorkingSetQP
    R, f, A, b, evaluate, ref, fval = _polyhedral(seed)
    ws = WorkingSetQP(A.shape[0], tol=1e-9, max_rounds=12)
    t0 = time.perf_counter()
    res = ws.solve_cuts(R, f, evaluate)
    wall = (time.perf_counter() - t0) * 1e3
    assert res.solved and res.status == "solved"
    np.testing.assert_allclose(res.z, ref, atol=1e-9)
    assert res.objective == pytest.approx(fval, rel=1e-9, abs=1e-9)
    assert 0.0 < res.solve_ms <= wall and res.iterations >= ws.last_rounds >= 2
    act = np.flatnonzero(A @ ref - b > -1e-9 * (1 + np.abs(b)))
    assert act.size and set(ws.active) == set(act) and set(act) <= set(ws.working)
    assert ws.last_rows >= act.size
    first = ws.last_rounds
    again = ws.solve_cuts(R, f, evaluate)
    np.testing.assert_allclose(again.z, ref, atol=1e-9)
    assert ws.last_rounds <= min(first, 2)
    cws = WorkingSetQP(A.shape[0], tol=1e-9, max_rounds=12)
    cold = cws.solve_cuts(R, f, evaluate, start=np.arange(A.shape[0]))
    np.testing.assert_allclose(cold.z, ref, atol=1e-9)
    assert cws.last_rounds == 2 and cws.last_rows == A.shape[0]  # every row from round 1: the full QP


def test_solve_cuts_reports_what_it_cannot_solve():
    """Too few rounds: status max_rounds, no point; contradictory rows: DAQP's infeasibility, no point."""
    from rlc_cli.core.condensed import WorkingSetQP
    R, f, A, b, evaluate, _, _ = _polyhedral(0)
    ws = WorkingSetQP(A.shape[0], tol=1e-9, max_rounds=1)
    res = ws.solve_cuts(R, f, evaluate)
    assert not res.solved and res.status == "max_rounds" and res.z is None and np.isnan(res.objective)
    A2, b2 = np.vstack([A[:1], -A[:1]]), np.array([-1.0, -1.0])  # a y <= -1 and a y >= 1

    def infeasible(y):
        return A2 @ y - b2, lambda idx: (A2[idx], b2[idx])
    res = WorkingSetQP(2, tol=1e-9).solve_cuts(R, f, infeasible)
    assert not res.solved and res.status == "primal_infeasible" and res.z is None


def _alpha_reference(c, pr, x, V, lo, hi):
    """FT's smallest alphas written from the definition at every vertex of the box Theta_k (all 2^p of them, no
    E-only reduction): alpha_0 = V x_k + |V| n_bar, alpha_{l+1} = max_i H(th^i) alpha_l + V B(th^i) v_l + V E(th^i) +
    w_tilde."""
    from rlc_cli.core.polytope import box_vertices
    mod, d = pr.model, c.design
    nb = np.zeros(c.n) if pr.noise is None else np.asarray(pr.noise, float)
    al = [d.H_x @ x + np.abs(d.H_x) @ nb]
    verts = box_vertices(lo, hi).reshape(-1, c.p)
    for l in range(c.N):
        al.append(np.max([(c.H0 + np.tensordot(t, c.Hr, axes=1)) @ al[-1] + d.H_x @ (mod.B_of(t) @ V[l] + mod.E_of(t))
                          + d.w_tilde for t in verts], axis=0))
    return np.array(al)


def test_condensed_alphas_are_the_smallest_admissible_ones(ft):
    """The tube the condensed backend reports is the max-recursion of the inclusion rows at every vertex of Theta_k,
    recomputed here from the multipliers; its per-Theta_k data are kept while the set is unchanged."""
    ctls, pr = ft
    c = ctls["condensed"]
    for x, th, lo, hi in _draws(pr, 20, seed=3):
        if c.solve_ht(x, th, lo, hi)[0]:
            ref = _alpha_reference(c, pr, np.asarray(x, float), np.asarray(c.v_v.value), lo, hi)
            np.testing.assert_allclose(np.asarray(c.v_al.value), ref, rtol=1e-10, atol=1e-10)
            data = c._tube_data(lo, hi)
            assert c._tube_data(lo.copy(), hi.copy()) is data and c._tube_data(lo, hi + 1e-3) is not data


@pytest.fixture(scope="module")
def ft_direct(tmp_path_factory):
    """FT on the 12-state plant in the wind scenario: the wind accelerations enter E only (the E-only reduction of
    assembled_tube.py, `e_spread`), the mass moves B."""
    cache = tmp_path_factory.mktemp("cache")
    out = {}
    for b in ("condensed", "assembled"):
        rc = compose_config(["plant=quadrotor", "scenario=wind", "controller=flexible_tube",
                             f"controller.backend={b}", f"runner.cache_dir={cache}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        out[b] = build_controller(rc, plant, pr, Path(cache))[0]
    return out, plant, pr


def test_condensed_on_the_direct_plant_with_e_only_parameters(ft_direct):
    """Six closed-loop steps: the condensed and sparse backends give the same inputs and cost, the condensed alphas
    are the full-vertex recursion (the E-only spread included), and no step falls back."""
    ctls, plant, pr = ft_direct
    c, a = ctls["condensed"], ctls["assembled"]
    assert c.e_only and c.nT < 2 ** c.p  # the reduction is in play
    x = np.asarray(plant.initial_state(), float)
    rng = np.random.default_rng(0)
    for ctl in (c, a):
        ctl.reset(x, 0)
    for k in range(6):
        dc, da = c.step(k, x), a.step(k, x)
        assert dc.info.solved and da.info.solved and not c.last_fallback
        np.testing.assert_allclose(dc.u, da.u, atol=1e-7 * (1 + np.abs(da.u).max()))
        assert dc.info.objective == pytest.approx(da.info.objective, rel=1e-7)
        lo, hi = dc.info.theta_lo, dc.info.theta_hi
        ref = _alpha_reference(c, pr, x, np.asarray(c.v_v.value), lo, hi)
        np.testing.assert_allclose(np.asarray(c.v_al.value), ref, rtol=1e-9, atol=1e-9)
        x, _ = plant.simulate(x, da.u, k * plant.dt, rng)


def test_condensed_qp_size_counts_the_inputs_and_every_row_of_the_cut_family(ft):
    """qp_size (the runs' `qp_size` column): the N m inputs, and N n_z stage rows plus n_H terminal rows."""
    ctls, pr = ft
    c = ctls["condensed"]
    N, m = c.N, pr.model.m
    rows = N * pr.constraints.F.shape[0] + c.design.H_x.shape[0]
    assert c.qp_size == (N * m, rows) and c._cut.n_rows == rows


def test_an_infeasible_family_is_proved_again_in_one_round():
    """The rows that proved a QP infeasible are the next solve's start: the same infeasible data take one round the
    second time, in both row generators (solve_factored: the LC tube's, solve_cuts: FT's)."""
    from rlc_cli.core.condensed import WorkingSetQP
    R, f, A, b, _, _, _ = _polyhedral(1)
    rows = A.shape[0]
    a = A[0]
    ay = float(a @ np.linalg.solve(R.T @ R, -f))  # a at the unconstrained optimum
    # a y <= ay + 1 (slack there) and a y >= ay + 2 (violated there): found one after the other, so the first solve
    # needs rounds 0, 1 and 2
    A2 = np.vstack([A, a, -a])
    b2 = np.concatenate([b, [ay + 1.0, -(ay + 2.0)]])

    def evaluate(y):
        return A2 @ y - b2, lambda idx: (A2[idx], b2[idx])
    ws = WorkingSetQP(rows + 2, tol=1e-9, max_rounds=12)
    first = ws.solve_cuts(R, f, evaluate)
    assert first.status == "primal_infeasible" and ws.last_rounds >= 3
    again = ws.solve_cuts(R, f, evaluate)
    assert again.status == "primal_infeasible" and ws.last_rounds == 2  # round 0, then the kept rows
    wf = WorkingSetQP(rows + 2, tol=1e-9, max_rounds=12)
    first = wf.solve_factored(R, np.ones(0), f, A2, b2)  # no trailing variables: H = R'R
    assert first.status == "primal_infeasible" and wf.last_rounds >= 2
    again = wf.solve_factored(R, np.ones(0), f, A2, b2)
    assert again.status == "primal_infeasible" and wf.last_rounds == 1
