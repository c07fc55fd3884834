"""HT's assembled backend (the reduced vertex form (c') through core.qp.AffineQP, `controller.backend=assembled`, the
default) against the cvxpy oracle (`controller.backend=cvxpy`, the full vertex form): on sampled steps of a real
closed loop both solve the same QP (objective, first input and plan within tight tolerance; the assembled solution
satisfies every row of the full vertex form), and a closed loop on the assembled backend keeps every constraint with
theta* inside every Theta_k."""
import numpy as np
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.config import ConfigError
from rlc_cli.core.polytope import box_vertices
from rlc_cli.runner import build_controller, build_plant, control_problem, run_experiment

# (overrides, closed-loop steps, every how many steps the oracle is asked); wind: p = 2 (4 vertices of Theta_k)
CASES = {"mass_drop": ([], 60, 4), "wind": (["scenario=wind"], 16, 5)}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    out = {}

    def get(case):
        if case not in out:
            pair = {}
            for backend in ("assembled", "cvxpy"):
                rc = compose_config([*CASES[case][0], "controller=homothetic_tube", f"controller.backend={backend}",
                                     "plant.disturbance=vertex", f"runner.cache_dir={cache}"])
                plant, _ = build_plant(rc)
                pr = control_problem(rc, plant)
                pair[backend] = build_controller(rc, plant, pr, cache)[0]
            out[case] = (pair, plant, pr)
        return out[case]
    return get


def _states(ctl, plant, steps):
    """The assembled controller's own closed loop: (x, theta_hat, lo, hi) the QP saw at every step."""
    x = np.asarray(plant.initial_state(), float)
    rng = np.random.default_rng(7)
    ctl.reset(x, 0)
    out = []
    for k in range(steps):
        dec = ctl.step(k, x)
        i = dec.info
        V = np.asarray(ctl.v_v.value).copy() if i.solved else None
        out.append((x.copy(), i.theta_hat.copy(), i.theta_lo.copy(), i.theta_hi.copy(), dec, V))
        x, _ = plant.simulate(x, dec.u, k * plant.dt, rng)
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_assembled_solution_is_the_cvxpy_oracle_on_a_real_run(case, built):
    """At sampled steps of the assembled closed loop the cvxpy oracle solves the same (x_k, theta_hat, Theta_k): the
    objectives agree to 1e-7 relative, the first inputs and the planned v to 1e-7 of the input range, the nominal
    plans (x_pred) and reported tubes to 1e-7; the assembled QP has n_V times fewer tube rows."""
    (ctls, plant, pr) = built(case)
    a, c = ctls["assembled"], ctls["cvxpy"]
    assert a.backend == "assembled" and c.backend == "cvxpy"
    d = a.design
    nH, nV, nz = d.H_x.shape[0], np.asarray(d.vertices).shape[0], pr.constraints.F.shape[0]
    assert a.qp_size[1] - c.qp_size[1] == a.N * 2 ** a.p * nH * (1 - nV)  # only the rows of (c) are collapsed
    assert a.qp_size[1] == a.n * (a.N + 1) + 2 * nH + a.N * (nz + 2 ** a.p * nH)
    u_range = np.asarray(pr.u_bounds[1], float) - np.asarray(pr.u_bounds[0], float)
    _, steps, every = CASES[case]
    compared = 0
    for k, (x, th, lo, hi, dec, V) in enumerate(_states(a, plant, steps)):
        if k % every:
            continue
        ok, status, _ = c.solve_ht(x, th, lo, hi)
        assert ok == dec.info.solved, (k, status, dec.info.status)
        if not ok:
            continue
        compared += 1
        J = float(c.ht.value)
        assert dec.info.objective == pytest.approx(J, rel=1e-7, abs=1e-10), k
        u0_cvx = a.K @ x + np.asarray(c.v_v.value)[0]
        assert np.all(np.abs(dec.u - u0_cvx) <= 1e-7 * u_range), (k, dec.u, u0_cvx)
        np.testing.assert_allclose(V, np.asarray(c.v_v.value), atol=1e-7 * u_range.max())
        tube = c.tightest_tube(x, None, np.asarray(c.v_v.value), lo, hi)
        np.testing.assert_allclose(dec.info.tube_s, tube, atol=1e-7 * (1 + np.abs(tube).max()))
        np.testing.assert_allclose(dec.info.x_pred, c._tube_centres, atol=1e-7 * (1 + np.abs(c._tube_centres).max()))
    assert compared >= 3


def test_assembled_solution_satisfies_every_row_of_the_full_vertex_form(built):
    """The assembled (x_hat, z, v, alpha), put into the cvxpy variables, satisfies every constraint of the full vertex
    form (n_V rows per (l, th^i, h)) to solver tolerance and reaches the cvxpy optimum: (c') is the same feasible
    set, not a relaxation that happens to agree on u."""
    (ctls, plant, pr) = built("mass_drop")
    a, c = ctls["assembled"], ctls["cvxpy"]
    for x, th, lo, hi in ((np.array([0.8, 0.1]), np.array([31.25]), np.array([29.0]), np.array([33.5])),
                          (np.array([0.4, 0.0]), np.array([31.0]), np.array([27.03]), np.array([37.03]))):
        assert a.solve_ht(x, th, lo, hi)[0] and c.solve_ht(x, th, lo, hi)[0]
        J_cvx = float(c.ht.value)
        for var, hold in ((c.v_xh, a.v_xh), (c.v_z, a.v_z), (c.v_v, a.v_v), (c.v_al, a.v_al)):
            var.value = np.asarray(hold.value).reshape(var.shape)
        worst = max(float(np.max(con.violation())) for con in c.ht.constraints)
        assert worst <= 1e-7
        assert c.ht.objective.value == pytest.approx(J_cvx, rel=1e-7)
        assert a.ht.value == pytest.approx(J_cvx, rel=1e-7)


def test_vertex_beta_is_the_support_of_the_vertex_successors(built):
    """beta^i_h = max over the vertices x^j of X0 of [H_x A_cl(th^i) x^j]_h, computed here row by row."""
    (ctls, plant, pr) = built("wind")
    a = ctls["assembled"]
    mod, d = pr.model, a.design
    lo, hi = np.asarray(pr.theta_lo, float) * 0.9 + 0.1 * np.asarray(pr.theta_hi, float), np.asarray(pr.theta_hi)
    B = a.vertex_beta(lo, hi)
    thv = box_vertices(lo, hi).reshape(-1, a.p)
    assert B.shape == (thv.shape[0], d.H_x.shape[0])
    for i, th in enumerate(thv):
        Acl = mod.A_of(th) + mod.B_of(th) @ a.K
        for h in range(d.H_x.shape[0]):
            want = max(float(d.H_x[h] @ Acl @ xj) for xj in np.asarray(d.vertices))
            assert B[i, h] == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_closed_loop_keeps_the_constraints_with_theta_star_in_every_set(tmp_path):
    """Altitude with the mass drop, disturbances at the vertices of W, the assembled backend: no violation, every QP
    solved, the true parameter inside Theta_k at every step, and the set narrows."""
    rc = compose_config(["controller=homothetic_tube", "plant.disturbance=vertex", "runner.steps=150",
                         "logging.parquet=false", "logging.rerun=false", f"runner.cache_dir={tmp_path / 'cache'}"])
    assert rc.controller.resolved_backend == "assembled"
    rows: list = []
    summ = run_experiment(rc, tmp_path / "run", quiet=True, trace=rows)
    assert summ["qp_size"][1] < 1000  # the reduced form ran (the full vertex form has 9192 rows)
    assert summ["violations"] == 0 and summ["infeasible"] == 0, summ["first_breach"]
    assert summ["sme_infeasible"] == 0 and summ["consistency_losses"] == 0
    assert len(rows) == 150 and all(r["solved"] for r in rows)
    for r in rows:
        assert r["theta_lo_inv_mass"] - 1e-9 <= r["theta_true_inv_mass"] <= r["theta_hi_inv_mass"] + 1e-9, r["step"]
        assert r["in_set"]
    assert rows[-1]["theta_width"] < 0.5 * rows[0]["theta_width"]


def test_backend_field_is_validated_and_resolved():
    assert compose_config(["controller=homothetic_tube"]).controller.resolved_backend == "assembled"
    assert compose_config(["controller=homothetic_tube", "controller.form=dual"]).controller.resolved_backend == \
        "cvxpy"
    with pytest.raises(ConfigError, match="backend"):
        compose_config(["controller=homothetic_tube", "controller.form=dual", "controller.backend=assembled"])
    with pytest.raises(ConfigError, match="controller.backend"):
        compose_config(["controller=homothetic_tube", "controller.backend=osqp"])
