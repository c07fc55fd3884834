"""HT (homothetic tube, vertex form): the conservatism ordering against LC, tube inclusion checked independently,
closed loop."""
import numpy as np
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.core.polytope import box_vertices
from rlc_cli.runner import build_controller, build_plant, control_problem, run_experiment


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    out = {}
    for name, extra in (("lambda_tube", []), ("homothetic_tube", []), ("efficient_homothetic", []),
                        ("eht_offline", ["controller.beta=offline"]), ("flexible_tube", [])):
        ctl = "efficient_homothetic" if name == "eht_offline" else name
        rc = compose_config([f"controller={ctl}", *extra, f"runner.cache_dir={cache}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        out[name] = build_controller(rc, plant, pr, cache)[0]
    return out, pr


def _cost(ctl, pr, xh, v, uss):
    J = 0.0
    for l in range(ctl.N):
        dx, du = xh[l] - pr.x_ref, ctl.K @ xh[l] + v[l] - uss
        J += dx @ ctl.Q @ dx + du @ ctl.R @ du
    dN = xh[-1] - pr.x_ref
    return J + dN @ ctl.Pf @ dN


CASES = [(np.array([0.4, 0.0]), 31.0, 27.03, 37.03), (np.array([1.2, -0.3]), 30.0, 28.0, 34.0),
         (np.array([0.8, 0.1]), 31.25, 31.0, 31.5), (np.array([0.3, 0.5]), 33.0, 30.0, 36.0)]


@pytest.mark.parametrize("name", ["homothetic_tube", "efficient_homothetic", "eht_offline"])
def test_cost_never_above_lc_and_the_tube_contains_every_successor(pair, name):
    """Conservatism ordering (docs/design-notes.md, "The RAMPC family") and tube inclusion checked independently
    of the method's algebra."""
    (ctls, pr) = pair
    lc, ht = ctls["lambda_tube"], ctls[name]
    mod, d = pr.model, ht.design
    for x, th_hat, lo, hi in CASES:
        lo_a, hi_a, th = np.array([lo]), np.array([hi]), np.array([th_hat])
        eta = hi_a - lo_a
        res = lc.qp.solve(lc.params_for(x, th, 0.5 * (lo_a + hi_a), eta))
        assert res.solved
        z = res.z
        xh_lc = z[lc.i_xh:lc.i_xb].reshape(lc.N + 1, lc.n)
        v_lc = z[lc.i_v:lc.i_s].reshape(lc.N, lc.m_in)
        ok, status, _ = ht.solve_ht(x, th, lo_a, hi_a)
        assert ok, status
        uss = mod.steady_input(th, pr.x_ref)
        J_lc = _cost(lc, pr, xh_lc, v_lc, uss)
        J_ht = _cost(ht, pr, np.asarray(ht.v_xh.value), np.asarray(ht.v_v.value), uss)
        assert J_ht <= J_lc + 1e-6 * (1 + J_lc), (x, J_ht, J_lc)
        # independent inclusion check: vertices of z_l + alpha_l X0, every theta vertex, every vertex of W
        Z, A, V = np.asarray(ht.v_z.value), np.asarray(ht.v_al.value), np.asarray(ht.v_v.value)
        W = box_vertices(*pr.W.bounding_box())
        assert np.max(d.H_x @ (x - Z[0])) <= A[0] + 1e-7
        worst = -np.inf
        for l in range(ht.N):
            for tv in box_vertices(lo_a, hi_a):
                for xv in Z[l] + A[l] * d.vertices:
                    u = ht.K @ xv + V[l]
                    nxt = mod.step(xv, u, tv)
                    for w in W:
                        worst = max(worst, float(np.max(d.H_x @ (nxt + w - Z[l + 1])) - A[l + 1]))
            # the constraints hold on the whole cross-section
            for xv in Z[l] + A[l] * d.vertices:
                assert np.min(pr.constraints.f - pr.constraints.F @ xv - pr.constraints.G @ (ht.K @ xv + V[l])) \
                    >= -1e-7
        assert worst <= 1e-7
        assert np.max(d.H_x @ (Z[-1] - pr.x_ref)) + A[-1] <= d.a_f + 1e-7


def test_ordering_ht_eht_online_eht_offline(pair):
    """HT <= EHT(online beta) <= EHT(offline lambda) at every case (same X0, K, data), costs up to solver tolerance."""
    (ctls, pr) = pair
    for x, th_hat, lo, hi in CASES:
        J = {}
        for name in ("homothetic_tube", "efficient_homothetic", "eht_offline"):
            c = ctls[name]
            ok, status, _ = c.solve_ht(x, np.array([th_hat]), np.array([lo]), np.array([hi]))
            assert ok, status
            J[name] = _cost(c, pr, np.asarray(c.v_xh.value), np.asarray(c.v_v.value),
                            pr.model.steady_input(np.array([th_hat]), pr.x_ref))
        tol = 1e-6 * (1 + J["eht_offline"])
        assert J["homothetic_tube"] <= J["efficient_homothetic"] + tol <= J["eht_offline"] + 2 * tol


def test_flexible_tube_cost_and_independent_inclusion(pair):
    """FT: never above LC (an LC plan gives FT offsets alpha_l = V x_bar_l + s_l with the multipliers' row sums
    <= lambda), and every vertex of {V x <= alpha_l}, under every theta vertex and W vertex, lands in the next tube."""
    from rlc_cli.core.polytope import Polytope
    (ctls, pr) = pair
    lc, ft = ctls["lambda_tube"], ctls["flexible_tube"]
    mod, d = pr.model, ft.design
    W = box_vertices(*pr.W.bounding_box())
    assert np.all(ft.Hc >= -1e-12) and np.all(ft.H0 + ft.Hr[0] * pr.theta_lo[0] >= -1e-9)
    np.testing.assert_allclose(ft.Hc @ d.H_x, pr.constraints.F + pr.constraints.G @ ft.K, atol=1e-8)
    for x, th_hat, lo, hi in CASES:
        lo_a, hi_a, th = np.array([lo]), np.array([hi]), np.array([th_hat])
        res = lc.qp.solve(lc.params_for(x, th, 0.5 * (lo_a + hi_a), hi_a - lo_a))
        ok, status, _ = ft.solve_ht(x, th, lo_a, hi_a)
        assert res.solved and ok, status
        uss = mod.steady_input(th, pr.x_ref)
        J_lc = _cost(lc, pr, res.z[lc.i_xh:lc.i_xb].reshape(lc.N + 1, lc.n),
                     res.z[lc.i_v:lc.i_s].reshape(lc.N, lc.m_in), uss)
        J_ft = _cost(ft, pr, np.asarray(ft.v_xh.value), np.asarray(ft.v_v.value), uss)
        assert J_ft <= J_lc + 1e-6 * (1 + J_lc)
        A, V = np.asarray(ft.v_al.value), np.asarray(ft.v_v.value)
        assert np.all(d.H_x @ x <= A[0] + 1e-7)
        for l in range(ft.N):
            verts = Polytope(d.H_x, A[l]).vertices()
            for tv in box_vertices(lo_a, hi_a):
                for xv in verts:
                    nxt = mod.step(xv, ft.K @ xv + V[l], tv)
                    for w in W:
                        assert np.max(d.H_x @ (nxt + w) - A[l + 1]) <= 1e-6
                for xv in verts:
                    assert np.min(pr.constraints.f - pr.constraints.F @ xv - pr.constraints.G @ (ft.K @ xv + V[l])) \
                        >= -1e-6


METHODS = ("lambda_tube", "homothetic_tube", "efficient_homothetic", "flexible_tube")
SHARED_SEEDS = 3


def _mass_drop_jobs(ctl, seeds, root, cache):
    """Altitude model, disturbances at the vertices of W, 60 steps, the default scenario (mass_drop: the unknown
    package mass, no release): adaptive over `seeds`, and robust (adapt=false) for seed 0 (the job "robust")."""
    base = ["plant.disturbance=vertex", "scenario=mass_drop", "runner.steps=60", "logging.rerun=false",
            "logging.print_summary=false", f"runner.cache_dir={cache}"]
    jobs = [([f"controller={ctl}", f"seed={s}", *base], root / f"{ctl}-s{s}") for s in seeds]
    if 0 in seeds:
        jobs.append(([f"controller={ctl}", "controller.adapt=false", "seed=0", *base], root / f"{ctl}-robust"))
    return jobs


def _fly(jobs):
    """In this process, one after the other: {"s0": summary, ..., "robust": summary} as run_experiment returns it
    (summary.json writes an unbounded learning.<p>.width_ratio as null)."""
    return {d.name.split("-", 1)[1]: run_experiment(compose_config(over), d, quiet=True) for over, d in jobs}


def _fly_pool(jobs):
    """In two processes (tasks.reproduce.run_all): the summaries from summary.json."""
    import json
    from rlc_cli.tasks.reproduce import run_all
    return {d.name.split("-", 1)[1]: json.loads((d / "summary.json").read_text()) for d in run_all(jobs, 2)}


@pytest.fixture(scope="session")
def shared_mass_drop_runs(tmp_path_factory):
    """Every method over seeds 0..2 and robust for seed 0, flown once: the three-seed closed-loop test and the
    four-methods test read the same runs (they used to fly the HT, EHT and FT seeds twice; the default scenario is
    mass_drop, so their configs were the same). {method: {"s0": summary, ..., "robust": ...}}. Session-scoped and
    named shared_* only so that tests/conftest.py runs its users as an xdist group of their own, apart from the
    `pair` tests (together they would make one long group)."""
    root = tmp_path_factory.mktemp("mass_drop")
    return {ctl: _fly(_mass_drop_jobs(ctl, range(SHARED_SEEDS), root, root / "cache")) for ctl in METHODS}


@pytest.mark.parametrize("ctl", ["homothetic_tube", "efficient_homothetic", "flexible_tube"])
def test_closed_loop_three_seeds_vertex_disturbances(shared_mass_drop_runs, ctl):
    for seed in range(3):
        s = shared_mass_drop_runs[ctl][f"s{seed}"]
        assert s["violations"] == 0 and s["infeasible"] == 0 and s["consistency_losses"] == 0, s["first_breach"]
        assert s["learning"]["inv_mass"]["width_ratio"] > 5
        if ctl == "homothetic_tube":
            # the assembled backend's reduced vertex form (c'): 2^p n_H tube rows per stage (the cvxpy oracle has
            # n_V times as many, 9192 rows; tests/test_assembled_ht.py)
            assert s["qp_size"] == [125, 792]


def test_ht_rejects_the_relinearised_hover_input(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "controller=homothetic_tube", "controller.hover_input=relinearised"])
    assert r.exit_code == 2 and "controller.hover_input" in r.output


def test_dual_and_vertex_forms_agree(tmp_path, pair):
    """The LP-dual form (2.30-2.32) and the vertex form give the same optimum (the cost is strictly convex in v)."""
    (ctls, pr) = pair
    rc = compose_config(["controller=homothetic_tube", "controller.form=dual",
                         f"runner.cache_dir={tmp_path / 'cache'}"])
    plant, _ = build_plant(rc)
    dual = build_controller(rc, plant, control_problem(rc, plant), tmp_path / "cache")[0]
    vert = ctls["homothetic_tube"]
    assert dual.qp_size[0] > 10 * vert.qp_size[0]  # the multipliers
    for x, th_hat, lo, hi in CASES:
        args = (x, np.array([th_hat]), np.array([lo]), np.array([hi]))
        assert vert.solve_ht(*args)[0] and dual.solve_ht(*args)[0]
        np.testing.assert_allclose(np.asarray(dual.v_v.value), np.asarray(vert.v_v.value), atol=1e-6)
        assert dual.ht.value == pytest.approx(vert.ht.value, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("args", [["controller=homothetic_tube"]])  # EHT, FT fly it: tests/test_direct_tubes.py
def test_vertex_methods_refuse_the_12_state_model_at_once(tmp_path, monkeypatch, args):
    import time
    monkeypatch.chdir(tmp_path)
    t0 = time.time()
    r = CliRunner().invoke(app, ["run", "plant=quadrotor", *args, "controller.lam=0.9", "runner.cache_dir=null"])
    assert r.exit_code == 2 and "vertices of X0" in r.output and time.time() - t0 < 20, r.output


@pytest.mark.parametrize("seeds", [3, pytest.param(10, marks=pytest.mark.slow)])
@pytest.mark.parametrize("ctl", METHODS)
def test_four_methods_ten_seeds_mass_without_release(tmp_path, shared_mass_drop_runs, ctl, seeds):
    """Altitude model, disturbances at the vertices of W, mass_drop without release, 10 seeds (make test-slow; 3 in
    the default suite): zero violations, zero infeasible solves, theta_true always in the set; also robust
    (adapt=false) for one seed. Seeds 0..2 and the robust run are shared_mass_drop_runs; the slow version flies seeds
    3..9 on top of them."""
    runs = dict(shared_mass_drop_runs[ctl])
    if seeds > SHARED_SEEDS:
        runs.update(_fly_pool(_mass_drop_jobs(ctl, range(SHARED_SEEDS, seeds), tmp_path, tmp_path / "cache")))
    assert sorted(runs) == sorted([f"s{s}" for s in range(seeds)] + ["robust"])
    for key, s in runs.items():
        assert s["violations"] == 0 and s["infeasible"] == 0 and s["consistency_losses"] == 0, (key, s["first_breach"])


@pytest.mark.parametrize("seeds", [1, pytest.param(3, marks=pytest.mark.slow)])
def test_flexible_tube_minmax_cost(tmp_path, monkeypatch, seeds):
    """FT with the min-max (LP) cost: the LP's epigraph bounds the worst stage cost over every cross-section (checked
    on the vertices), and the closed loop keeps the constraints; cost=minmax is refused for the other methods.

    The closed loop flies seed 0 in the default suite and seeds 0-2 in make test-slow: keeping the constraints is the
    recursive feasibility of the tube constraints (the quadratic-cost FT's rows, built here by the cvxpy backend),
    which holds for any cost and any disturbance sequence in W; one 60-step loop at the vertices of W checks that
    the LP's plans stay feasible and admissible (the quadratic FT flies three seeds in shared_mass_drop_runs)."""
    from rlc_cli.core.polytope import Polytope
    rc = compose_config(["controller=flexible_tube", "controller.cost=minmax", f"runner.cache_dir={tmp_path / 'c'}"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    ft = build_controller(rc, plant, pr, tmp_path / "c")[0]
    x = np.array([0.4, 0.0])
    ok, status, _ = ft.solve_ht(x, np.array([31.0]), np.array([27.03]), np.array([37.03]))
    assert ok, status
    t_var = next(v for v in ft.ht.variables() if v.shape == (ft.N + 1,) and v is not ft.v_al)
    SQ = np.sqrt(np.diag(ft.Q))
    A = np.asarray(ft.v_al.value)
    for l in range(ft.N + 1):
        worst = max(float(np.max(np.abs(SQ * (xv - pr.x_ref)))) for xv in Polytope(ft.design.H_x, A[l]).vertices())
        assert worst <= float(t_var.value[l]) + 1e-6
    for seed in range(seeds):
        rc = compose_config(["controller=flexible_tube", "controller.cost=minmax", f"seed={seed}",
                             "plant.disturbance=vertex", "runner.steps=60", "logging.rerun=false",
                             f"runner.cache_dir={tmp_path / 'c'}"])
        s = run_experiment(rc, tmp_path / f"mm{seed}", quiet=True)
        assert s["violations"] == 0 and s["infeasible"] == 0 and s["consistency_losses"] == 0
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "controller=lambda_tube", "controller.cost=minmax"])
    assert r.exit_code == 2 and "controller.cost" in r.output


def test_eht_nominal_centre_reading_is_the_lc_tube(tmp_path):
    """The second reading of thesis sec. 2.8 (centre = th_bar-nominal trajectory, lambda constant) is the LC tube with
    row-wise constants: the same optimum at every case."""
    cache = tmp_path / "c"
    built = {}
    for key, over in (("eht", ["controller=efficient_homothetic", "controller.reading=nominal_centre"]),
                      ("lc", ["controller=lambda_tube", "controller.rowwise=true", "controller.rho_mode=lambda"])):
        rc = compose_config([*over, f"runner.cache_dir={cache}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        built[key] = build_controller(rc, plant, pr, cache)[0]
    eht, lc = built["eht"], built["lc"]
    for x, th_hat, lo, hi in CASES:
        lo_a, hi_a, th = np.array([lo]), np.array([hi]), np.array([th_hat])
        res = lc.qp.solve(lc.params_for(x, th, 0.5 * (lo_a + hi_a), hi_a - lo_a))
        ok, status, _ = eht.solve_ht(x, th, lo_a, hi_a)
        assert res.solved and ok, status
        uss = pr.model.steady_input(th, pr.x_ref)
        J_lc = _cost(lc, pr, res.z[lc.i_xh:lc.i_xb].reshape(lc.N + 1, lc.n),
                     res.z[lc.i_v:lc.i_s].reshape(lc.N, lc.m_in), uss)
        J_e = _cost(eht, pr, np.asarray(eht.v_xh.value), np.asarray(eht.v_v.value), uss)
        assert J_e == pytest.approx(J_lc, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("ctl", ["lambda_tube", "homothetic_tube", "flexible_tube"])
def test_recording_draws_the_cross_sections_in_the_chosen_plane(tmp_path, ctl):
    import rerun as rr
    rc = compose_config([f"controller={ctl}", "runner.steps=12", "logging.tube_states=[z,z_dot]",
                         "logging.rerun_tube_every=4", f"runner.cache_dir={tmp_path / 'c'}"])
    run_experiment(rc, tmp_path / "run", quiet=True)
    store = rr.chunk.RrdReader(str(tmp_path / "run" / "recording.rrd")).stream().collect()
    df = store.reader(index="step", contents="/tube/sections").to_pandas()
    col = "/tube/sections:LineStrips2D:strips"
    assert col in df.columns
    secs = df.dropna(subset=[col]).sort_values("step")
    assert list(secs["step"]) == [0, 4, 8]
    strips = secs[col].iloc[0]
    assert len(strips) == 21  # one closed polygon per cross-section of the horizon (N = 20)
    first = np.asarray([np.asarray(p_, float) for p_ in strips[0]])
    assert first.shape[1] == 2 and np.allclose(first[0], first[-1])
