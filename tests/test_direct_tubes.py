"""FT and EHT on the 12-state direct quadrotor (plant=quadrotor; docs/design-notes.md, "The direct matrix").

Neither method needs X0's vertices: FT's multipliers are LPs per facet (per block of the product X0), EHT's online
beta is a support function (per block). The default suite reads the flights of tests/conftest.py's
shared_direct_mass_drop (LC, EHT, FT on mass_drop, seed 0, the package released at 2 s of 4 s; test_direct_matrix
checks the release) before the release: until then the truth is the no-release mass_drop's, so those 20 steps are
the no-release flight (seed 0, the LC tube as the baseline of the conservatism ordering), and it checks the planned
tubes of those controllers independently; the full matrix (mass_drop and wind, seeds 0-2, the default 150 steps, no
release) is `make test-slow`.
"""
import json

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import HalfspaceIntersection

from rlc_cli.analysis.compare import compare
from rlc_cli.compose import compose_config
from rlc_cli.core.polytope import Polytope, box_vertices, product_blocks
from rlc_cli.runner import build_controller, build_plant, control_problem, run_experiment
from rlc_cli.tasks.reproduce import steps_frame

METHODS = ("lambda_tube", "efficient_homothetic", "flexible_tube")


def _fly(root, scenario, ctl, seed, steps, cache):
    d = root / f"{scenario}-{ctl}-{seed}"
    run_experiment(compose_config(["plant=quadrotor", f"scenario={scenario}", f"controller={ctl}", f"seed={seed}",
                                   f"runner.steps={steps}", f"runner.cache_dir={cache}", "logging.rerun=false",
                                   "logging.print_summary=false"]), d, quiet=True)
    return d


def _check_steps(df, names, d):
    """No violated step, theta* in Theta_k at every step, every QP solved after the prior step."""
    assert int(df["violated"].sum()) == 0, d
    for name in names:  # theta* in Theta_k at every step
        th = df[f"theta_true_{name}"]
        assert ((df[f"theta_lo_{name}"] <= th + 1e-12) & (th <= df[f"theta_hi_{name}"] + 1e-12)).all(), (d, name)
    assert df["solved"].iloc[1:].all(), d  # the prior step may be infeasible (stationary tube 1.9 > a_f = 1)


def _check_run(d, names):
    sm = json.loads((d / "summary.json").read_text())
    df = steps_frame(d)
    assert sm["violations"] == 0, d
    _check_steps(df, names, d)
    return sm, df


def _before_release(shared, c):
    """The steps of shared_direct_mass_drop's run `c` before the release, with the premise that makes them the
    no-release flight asserted: theta* = 1/m is the 32 g vehicle's at every one of them."""
    df = steps_frame(shared.runs[c])
    pre = df[df["t"] < shared.at - 1e-9]
    assert len(pre) == round(shared.at / 0.1) == 20, (c, len(pre))
    np.testing.assert_allclose(pre["theta_true_inv_mass"], 1 / 0.032, rtol=1e-12)
    return pre


def test_ft_and_eht_fly_mass_drop_without_violations(shared_direct_mass_drop):
    """EHT and FT on the no-release mass_drop flight (its first 2 s; learning and the climb take less: measured
    width 6.5 % of the prior and x_z = 0.79 at step 19 for both, 6.3-6.5 % and 0.80 at step 39 of the 40-step
    no-release flight): no violation, theta* in Theta_k, every QP solved after the prior step, the set narrowed to
    a fifth of the prior and the vehicle at the reference. No violation over the whole flight with the release
    either (summary.json)."""
    for c in ("efficient_homothetic", "flexible_tube"):
        sm = json.loads((shared_direct_mass_drop.runs[c] / "summary.json").read_text())
        assert sm["violations"] == 0, c
        df = _before_release(shared_direct_mass_drop, c)
        _check_steps(df, ["inv_mass"], c)
        assert df["theta_hi_inv_mass"].iloc[-1] - df["theta_lo_inv_mass"].iloc[-1] < 0.2 * (1 / 0.027 - 1 / 0.037)
        assert abs(df["x_z"].iloc[-1] - 0.8) < 0.1


def _ordering(root, scenarios):
    """Per scenario, from the parquet logs as `rlc compare` reads them: {method: (mean tube size, mean cost)}."""
    table, _ = compare(root)
    out = {}
    for sc in scenarios:
        t = table[table["scenario"] == sc].set_index("controller")
        out[sc] = {c: (float(t.loc[c, "tube_size"]), float(t.loc[c, "cost"])) for c in METHODS}
    return out


def _ordered(o, c):
    """The thesis' ordering: tube size and cost of c <= LC's. EHT's cost ties LC's where no tube constraint is
    active along the run (both then plan the theta_hat-optimal inputs; measured per run within 5e-7 relative, either
    side, from the solvers' tolerances): the cost compares to 1e-5 relative."""
    (t, j), (t_lc, j_lc) = o[c], o["lambda_tube"]
    return t <= t_lc and j <= j_lc * (1 + 1e-5)


def test_conservatism_ordering_single_seed(shared_direct_mass_drop):
    """The ordering on the no-release flight (the steps before the release; a run's tube size and cost as
    rlc_cli/analysis/compare.py's run_metrics computes them from its step table: the mean of tube_s_mean, the sum of
    stage_cost), and from the parquet logs as `rlc compare` reads them on the whole flight, the release included
    (as make test-slow's matrix checks it)."""
    o = {}
    for c in METHODS:
        df = _before_release(shared_direct_mass_drop, c)
        o[c] = (float(np.nanmean(df["tube_s_mean"].to_numpy(float))), float(df["stage_cost"].sum()))
    for c in ("efficient_homothetic", "flexible_tube"):
        assert _ordered(o, c), o
    root = shared_direct_mass_drop.runs["lambda_tube"].parent
    o = _ordering(root, ["mass_drop"])["mass_drop"]
    for c in ("efficient_homothetic", "flexible_tube"):
        assert _ordered(o, c), o


@pytest.mark.slow
def test_direct_matrix_three_seeds(tmp_path):
    """mass_drop and wind, seeds 0-2, 150 steps: zero violations, theta* in Theta_k, and the thesis' ordering of the
    mean tube size and the cost (EHT <= LC, FT <= LC) per scenario."""
    names = {"mass_drop": ["inv_mass"], "wind": ["inv_mass", "wind_ax", "wind_ay"]}
    for sc in names:
        for c in METHODS:
            for s in range(3):
                _check_run(_fly(tmp_path, sc, c, s, 150, tmp_path / "cache"), names[sc])
    for sc, o in _ordering(tmp_path, list(names)).items():
        for c in ("efficient_homothetic", "flexible_tube"):
            assert _ordered(o, c), (sc, o)


# ---------------------------------------------------------------------------------------------- tube inclusion
def _controller(tmp_path, scenario, ctl, horizon=None):
    rc = compose_config(["plant=quadrotor", f"scenario={scenario}", f"controller={ctl}",
                         *([f"controller.horizon={horizon}"] if horizon else []), f"runner.cache_dir={tmp_path}"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    return build_controller(rc, plant, pr, tmp_path)[0], pr, plant


def _block_vertices(Hb, hb):
    """Vertices of {Hb x <= hb} (dimension 1-4) by qhull around its Chebyshev centre; a set without interior must be
    a single point (FT's first cross-section {V x <= V x_k} of the facets whose alphas are eliminated), checked by
    its bounding box."""
    n = Hb.shape[1]
    nrm = np.linalg.norm(Hb, axis=1)
    res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.c_[Hb, nrm], b_ub=hb, bounds=[(None, None)] * n + [(0, None)],
                  method="highs")
    assert res.status == 0
    if res.x[-1] <= 1e-9:
        box = Polytope(Hb, hb).bounding_box()
        assert np.all(box[1] - box[0] <= 1e-7), box
        return res.x[:n][None, :]
    if n == 1:
        a = Hb[:, 0]
        return np.array([[np.min(hb[a > 0] / a[a > 0])], [np.max(hb[a < 0] / a[a < 0])]])
    return HalfspaceIntersection(np.c_[Hb, -hb], res.x[:n]).intersections


def _inclusion_excess(ctl, pr, lo, hi, sections):
    """The largest excess of (A_cl(th) x + B(th) v_l + E(th) + w) over the next cross-section, over every vertex x of
    each block of the cross-section l, every vertex th of Theta_k and w of W's block; and of the constraints over
    the cross-sections (sum over blocks of the per-block maxima). `sections(l, b)` = (vertices of block b of X_l,
    (H_b, h_b) of block b of X_{l+1})."""
    mod, d, K = pr.model, ctl.design, ctl.K
    blocks = product_blocks(Polytope(d.H_x, np.ones(d.H_x.shape[0])))
    wlo, whi = pr.W.bounding_box()
    V = np.asarray(ctl.v_v.value)
    cons = pr.constraints
    FK = cons.F + cons.G @ K
    worst, worst_c = -np.inf, -np.inf
    for l in range(ctl.N):
        sup = np.zeros(FK.shape[0])
        for b, (S, _, _) in enumerate(blocks):
            pts, (Hn, hn) = sections(l, b)
            sup += (FK[:, S] @ pts.T).max(axis=1)
            for th in box_vertices(lo, hi):
                Acl = mod.A_of(th) + mod.B_of(th) @ K
                off = np.delete(Acl[S], S, axis=1)
                assert np.abs(off).max(initial=0.0) <= 1e-12  # A_cl block diagonal: the per-block check is exact
                c = (mod.B_of(th) @ V[l] + mod.E_of(th))[S]
                nxt = pts @ Acl[np.ix_(S, S)].T + c
                for w in box_vertices(wlo[S], whi[S]):
                    worst = max(worst, float(np.max((nxt + w) @ Hn.T - hn[None, :])))
        worst_c = max(worst_c, float(np.max(sup + cons.G @ V[l] - cons.f)))
    return worst, worst_c


def _sample_steps(tmp_path, scenario, ctl_name, check, steps=12, every=3, horizon=None):
    """Fly the controller in closed loop (the plant's truth, seed 0) and check the planned tube every few steps."""
    ctl, pr, plant = _controller(tmp_path, scenario, ctl_name, horizon)
    assert horizon is None or ctl.N == horizon
    x = plant.initial_state()
    rng = np.random.default_rng(0)
    checked = 0
    for k in range(steps):
        dec = ctl.step(k, x)
        if dec.info.solved and k % every == 0:
            check(ctl, pr, dec.info.theta_lo, dec.info.theta_hi)
            checked += 1
        x, _ = plant.simulate(x, dec.u, k * plant.dt, rng)
    assert checked >= steps // every - 1


def _check_eht(ctl, pr, lo, hi):
    """EHT's cross-sections z_l + alpha_l X0 (X0 = product of blocks: the block's vertices scaled and shifted)."""
    d = ctl.design
    blocks = product_blocks(Polytope(d.H_x, np.ones(d.H_x.shape[0])))
    Z, al = np.asarray(ctl.v_z.value), np.asarray(ctl.v_al.value)

    def sections(l, b):
        S, R, Vb = blocks[b]
        Hb = d.H_x[np.ix_(R, S)]
        return Z[l][S] + al[l] * Vb, (Hb, al[l + 1] + Hb @ Z[l + 1][S])
    worst, worst_c = _inclusion_excess(ctl, pr, lo, hi, sections)
    assert worst <= 1e-7 and worst_c <= 1e-7, (worst, worst_c)


def _check_ft(ctl, pr, lo, hi):
    """FT's cross-sections {V x <= alpha_l}: per block {V_b x_b <= alpha_l[R_b]} (its vertices by qhull)."""
    d = ctl.design
    blocks = product_blocks(Polytope(d.H_x, np.ones(d.H_x.shape[0])))
    A = np.asarray(ctl.v_al.value)

    def sections(l, b):
        S, R, _ = blocks[b]
        Hb = d.H_x[np.ix_(R, S)]
        return _block_vertices(Hb, A[l][R]), (Hb, A[l + 1][R])
    worst, worst_c = _inclusion_excess(ctl, pr, lo, hi, sections)
    assert worst <= 1e-7 and worst_c <= 1e-7, (worst, worst_c)


@pytest.mark.parametrize("scenario,horizon", [("mass_drop", 5), pytest.param("mass_drop", None, marks=pytest.mark.slow),
                                              pytest.param("wind", None, marks=pytest.mark.slow)])
@pytest.mark.parametrize("ctl,check", [("efficient_homothetic", _check_eht), ("flexible_tube", _check_ft)])
def test_planned_tubes_contain_every_successor_per_block(tmp_path, scenario, horizon, ctl, check):
    """The independent inclusion check of tests/test_tube_inclusion.py on 12 states, per block: X0 is the product of
    the blocks (z, vz), (y, vy, roll, p), (x, vx, pitch, q), (yaw, r), A_cl(th) is block diagonal for the mass and
    wind models (asserted at every vertex of Theta_k), W is a box and EHT's cross-sections z + alpha X0, FT's
    {V x <= alpha} are products of their blocks, so the image of a cross-section under (th, w) is the product of the
    blocks' images and lies in the next cross-section iff every block's does: checking every vertex of each block
    under every vertex of Theta_k and of W's block is exact (bilinear in (x, th), affine in w). The constraints are
    checked on the whole cross-section by the support of the product (the sum of the blocks' maxima). Sampled over
    the steps of a closed-loop run.

    make test checks mass_drop at horizon 5, make test-slow at the default 20 (and wind): every stage l -> l + 1
    is written by the same code at any horizon and each is checked, so N = 5 checks the rows of every kind (the
    first, middle and last stage's) while the setup (an assembly per parameter, each O(N)) and the check cost a
    third (EHT 1.9 vs 6.2 s CPU, FT 1.4 vs 3.4 s, measured; 11 and 12 of the 12 steps solved at N = 5)."""
    _sample_steps(tmp_path, scenario, ctl, check, horizon=horizon)


@pytest.mark.parametrize("ctl", ["efficient_homothetic", "flexible_tube"])
def test_reduced_assembled_qp_matches_the_cvxpy_oracle_on_wind(tmp_path, ctl):
    """The assembled QP on the direct wind model writes the inclusion at 2 vertices (the E-only wind_ax, wind_ay as a
    per-row spread) and a facet row no parameter moves once (controllers/assembled_tube.py); the cvxpy oracle writes
    all 8 vertices and every row. Same plan and objective at N = 5 on states and sets of a closed-loop run."""
    base = ["plant=quadrotor", "scenario=wind", f"controller={ctl}", "controller.horizon=5",
            f"runner.cache_dir={tmp_path}"]
    ctls = {}
    for be in ("assembled", "cvxpy"):
        rc = compose_config([*base, f"controller.backend={be}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        ctls[be] = build_controller(rc, plant, pr, tmp_path)[0]
    a, o = ctls["assembled"], ctls["cvxpy"]
    assert a.nT == 2 and a.e_only == [1, 2] and a.qp_size[1] < o.qp_size[1] / 2
    x = plant.initial_state()
    rng = np.random.default_rng(0)
    compared = 0
    for k in range(8):
        dec = a.step(k, x)
        lo, hi, th = dec.info.theta_lo, dec.info.theta_hi, dec.info.theta_hat
        if dec.info.solved:
            ok, _, _ = o.solve_ht(x, th, lo, hi)
            assert ok
            np.testing.assert_allclose(np.asarray(o.v_v.value), np.asarray(a.v_v.value), atol=1e-5)
            assert float(o.ht.value) == pytest.approx(float(a.ht.value), rel=1e-6, abs=1e-6)
            compared += 1
        x, _ = plant.simulate(x, dec.u, k * plant.dt, rng)
    assert compared >= 6
