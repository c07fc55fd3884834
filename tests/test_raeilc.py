"""Ch. 4: the cart-pendulum, the offline LMI design, the partitioned adaptation, the tube NLP and a short closed loop
of RAEILC and its comparator (the 10-iteration x 3-seed reproduction is `slow`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.controllers.raeilc import tube_constants
from rlc_cli.controllers.shrinking_tube_nlp import NLPConstants, ShrinkingTubeNLP
from rlc_cli.core.incremental import contraction
from rlc_cli.plants import cart_pendulum as cp
from rlc_cli.uncertainty.partitioned import PartitionedSet, _windows, approximation_error

L_THETA = 0.3170


@pytest.fixture(scope="module")
def consts():
    return tube_constants(0.9, (0.15, 0.5), 2.5, 5.0, 0.001, model=cp.CartPendulumModel.create())


# ------------------------------------------------------------------------------------------------ plant
def test_plant_matches_printed_model():
    x = np.array([0.1, -0.3, 2.0, 1.5])
    u = 2.0
    th = cp.theta_true(x[3])
    s, c = np.sin(x[0]), np.cos(x[0])
    D = 8 - c ** 2
    want = x + 0.04 * np.array([x[1], (39.2 * s - 0.2 * x[1] - c * x[1] ** 2 * s + c * u) / D, x[3],
                                (9.8 * s * c - 0.05 * c * x[1] + 2 * u - 2 * x[1] ** 2 * s) / D]) \
        + 0.04 * np.array([0, -c * x[3] / D, 0, -2 * x[3] / D]) * th
    np.testing.assert_allclose(cp.step(x, [u], th), want, atol=1e-15)
    np.testing.assert_allclose(cp.theta_true([0.0, 2.0, 2.5]), [0.9, 0.95440, 1.07413], atol=1e-5)
    assert cp.theta_lipschitz() == pytest.approx(L_THETA, abs=1e-4)
    # ||G|| <= 0.012778 |p_dot|, attained at phi = 0
    for phi in (0.0, 0.3, -0.5):
        g = np.linalg.norm(cp.G(np.array([phi, 0.0, 0.0, 2.0])))
        assert g <= cp.g_norm_bound(2.0) + 1e-15
    assert cp.g_norm_bound(1.0) == pytest.approx(0.012778, abs=1e-6)


def test_ball_noise_is_in_the_ball():
    rng = np.random.default_rng(0)
    d = np.array([cp.ball_noise(rng, 0.001) for _ in range(2000)])
    r = np.linalg.norm(d, axis=1)
    assert r.max() <= 0.001 + 1e-15
    assert np.quantile(r, 0.5) == pytest.approx(0.001 * 0.5 ** 0.25, rel=0.1)  # uniform in volume: r ~ U^{1/4}


# ------------------------------------------------------------------------------------------------ LMI design
def test_lmi_design_constants(consts):
    d = consts.design
    assert d.rho_verified <= 0.9 + 1e-5
    assert d.lam_max == pytest.approx(1.0, abs=1e-6)  # the scale X >= I is active
    np.testing.assert_allclose(d.c, [2.882, 15.305, 30.784], rtol=2e-3)  # calibrated LMI (docs/design-notes.md)
    assert consts.w_d == pytest.approx(1e-3, rel=1e-6)
    assert consts.g_P == pytest.approx(5.8e-4, rel=0.01)
    assert consts.L_f_x == pytest.approx(1.28, abs=0.01)
    assert d.kappa_max > 1000  # why literal input tightening (H1) cannot move the cart


def test_lmi_contraction_holds_on_random_samples(consts):
    """The claim ||P^1/2 (A + B K) P^-1/2|| <= rho holds off the 108 design points, and so does the incremental
    (nonlinear) contraction along the feedback for random pairs in the region."""
    rng = np.random.default_rng(1)
    d = consts.design
    jac = lambda phi, dphi, dp, u, th: cp.reduced_jacobians([phi, dphi, dp], u, th)  # noqa: E731
    lo, hi = np.array([-0.15, -0.5, -2.5, -5, 0.01]), np.array([0.15, 0.5, 2.5, 5, 1.99])
    pts = [tuple(rng.uniform(lo, hi)) for _ in range(400)]
    assert contraction(d.P, d.K, jac, pts) <= 0.9 + 1e-4
    Ph = np.linalg.cholesky(d.P).T
    worst = 0.0
    for _ in range(300):
        yb = rng.uniform(lo[:3] * 0.8, hi[:3] * 0.8)
        y = yb + rng.uniform(-1, 1, 3) * np.array([0.01, 0.03, 0.1])
        ub, th = rng.uniform(-4, 4), rng.uniform(0.01, 1.99)
        u = ub + float(d.K[0] @ (y - yb))
        num = np.linalg.norm(Ph @ (cp.reduced_step(y, [u], th) - cp.reduced_step(yb, [ub], th)))
        worst = max(worst, num / np.linalg.norm(Ph @ (y - yb)))
    assert worst <= 0.9 + 1e-3


# ------------------------------------------------------------------------------------------------ adaptation
def _set(n=100, **kw):
    edges = np.linspace(-2.5, 2.5, n + 1)
    return PartitionedSet(edges=edges, axis=3, centre0=1.0, radius0=0.99, L_theta=L_THETA, K_omega=0.95, beta=0.01,
                          noise=0.001, M_w=approximation_error(edges, L_THETA, cp.g_norm_bound), **kw)


def test_comparator_disturbance_bound_and_windows():
    assert approximation_error(np.array([-2.5, 2.5]), L_THETA, cp.g_norm_bound)[0] == pytest.approx(0.0506, abs=1e-4)
    assert _windows(np.array([3, 3, 4, 3, 3, 3, 5]), 3) == [(0, 1), (3, 5)]


def _trajectory(seed: int, v0: float, steps: int = 60, K=None):
    """True-plant transitions with noise: cruising at v0 under u = v0 + K (y - (0, 0, v0)) with the LMI gain
    (plus a small random input, so the data excite), or (K None) open loop from upright with gentle inputs."""
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 0.0, v0])
    X, U = [x], []
    for _ in range(steps):
        if K is None:
            u = np.clip(0.5 * rng.standard_normal() + 40 * x[0] + 10 * x[1], -5, 5)
        else:
            u = np.clip(v0 + float(K @ (x[[0, 1, 3]] - [0, 0, v0])) + 0.2 * rng.standard_normal(), -5, 5)
        x = cp.step(x, [u], float(cp.theta_true(x[3]))) + cp.ball_noise(rng, 0.001)
        X.append(x)
        U.append([u])
    return np.array(X), np.array(U)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), v0=st.floats(-2.3, 2.3), interp=st.sampled_from(["regularised", "printed"]))
def test_estimator_keeps_theta_in_the_set(seed, v0, interp):
    """theta(p_dot) in Theta^j(p_dot) on a fine grid after learning from noisy true data (Lemma 28-30)."""
    s = _set(interpolation=interp)
    for it in range(2):
        X, U = _trajectory(seed + it, v0)
        s.update(X, U, lambda x, u: x + cp.F(x, u), lambda x, u: cp.G(x))
        v = np.linspace(-2.5, 2.5, 5001)
        c, z = s.ball(v)
        assert np.all(np.abs(cp.theta_true(v) - c) <= z + 1e-12)
        assert np.all(np.abs(cp.theta_true(s.mid) - s.centre) <= s.radius + 1e-12)  # the cell balls too
        assert np.all(s.radius <= 0.99 + 1e-12)


def test_learning_shrinks_the_visited_cells_and_the_comparator_does_not_shrink(consts):
    X, U = _trajectory(3, 2.0, steps=80, K=consts.design.K[0])
    assert np.ptp(X[:, 3]) < 0.2  # it cruises
    s = _set()
    s.update(X, U, lambda x, u: x + cp.F(x, u), lambda x, u: cp.G(x))
    visited = np.unique(s.cell_of(X[:-1, 3]))
    assert s.radius[visited].min() < 0.8  # cruising cells learn
    assert s.empty_intersections == 0
    one = _set(n=1, propagate=False)
    one.update(X, U, lambda x, u: x + cp.F(x, u), lambda x, u: cp.G(x))
    assert abs(one.radius[0] - 0.99) / 0.99 < 0.01  # dissertation sec. 4.5: the single partition never shrinks


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_regularised_interpolation_contains_every_cell_and_is_lipschitz(data):
    n = 20
    s = _set(n=n)
    lo = np.array(data.draw(st.lists(st.floats(0.1, 1.0), min_size=n, max_size=n)))
    w = np.array(data.draw(st.lists(st.floats(0.01, 0.9), min_size=n, max_size=n)))
    s.lo, s.hi = lo, np.minimum(lo + w, 1.99)
    for mode in ("const", "smooth"):
        s.centre_mode = mode
        s._build()
        _, dz = s.knot_slopes()
        assert dz <= L_THETA + 1e-9
        for i in range(n):  # Lemma 30: on cell i the set function contains the cell's interval
            v = np.linspace(s.edges[i], s.edges[i + 1], 11)
            c, z = s.ball(v)
            assert np.all(c - z <= s.lo[i] + 1e-12) and np.all(c + z >= s.hi[i] - 1e-12)


def test_propagation_only_intersects():
    s = _set(n=10)
    s.lo[4], s.hi[4] = 0.95, 1.0
    before_lo, before_hi = s.lo.copy(), s.hi.copy()
    s._propagate(4)
    m = np.abs(s.mid - s.mid[4]) + s.width[4]
    assert np.all(s.lo >= before_lo - 1e-15) and np.all(s.hi <= before_hi + 1e-15)
    np.testing.assert_allclose(s.hi[np.arange(10) != 4], np.minimum(1.99, 1.0 + L_THETA * m)[np.arange(10) != 4])


# ------------------------------------------------------------------------------------------------ the NLP
@pytest.mark.parametrize("interp", ["lookup", "hat"])
def test_nlp_plan_satisfies_its_tube_and_matches_the_numpy_model(consts, interp):
    d = consts.design
    k = NLPConstants(P=d.P, c=d.c, b=consts.bounds, u_max=5.0, w_d=consts.w_d, knot_lo=-2.5, knot_hi=2.5,
                     n_knots=11, terminal_trace=float(np.trace(np.linalg.inv(d.P))) / 5)
    nlp = ShrinkingTubeNLP(k, cp.CartPendulumModel.terms, expand=interp == "hat", interp=interp)
    N = 30
    cK = np.linspace(0.95, 1.05, 11)
    zK = np.full(11, 0.5)
    r = nlp.solve(N, np.zeros(3), cK, zK, 0.93, 100.0, np.zeros(N), np.zeros((N, 3)), np.zeros(N))
    assert r["ok"], r["status"]
    y, s, u = r["y"], r["s"], r["u"]
    for j in range(N):  # re-simulate nominal and tube with the numpy model
        c = np.interp(y[j, 2], np.linspace(-2.5, 2.5, 11), cK)
        np.testing.assert_allclose(y[j + 1], cp.reduced_step(y[j], [u[j]], c), atol=1e-7)
        g = 0.04 * y[j, 2] * np.array([0.0, -np.cos(y[j, 0]) / (8 - np.cos(y[j, 0]) ** 2),
                                        -2 / (8 - np.cos(y[j, 0]) ** 2)])
        assert s[j + 1] == pytest.approx(0.93 * s[j] + 0.5 * np.sqrt(g @ d.P @ g + 1e-12) + consts.w_d, abs=1e-8)
    assert np.all(np.abs(u) + 100.0 * s[:-1] <= 5 + 1e-6)
    assert np.all(np.abs(y[1:]) + d.c[None, :] * s[1:, None] <= consts.bounds[None, :] + 1e-6)
    assert y[:, 2].max() > 0.3  # it moves the cart (the economic objective)


# ------------------------------------------------------------------------------------------------ closed loop
def _run(tmp_path: Path, name: str, *overrides: str) -> Path:
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import run_experiment
    rc = compose_config(["+experiment=raeilc_cartpole", "runner.steps=50", *overrides])
    run_experiment(rc, tmp_path / name, quiet=True)
    return tmp_path / name


def test_raeilc_short_closed_loop(tmp_path):
    """2 iterations of a 2 s batch (n_t = 51): no violation, theta in Theta^j at every step and on the fine grid,
    the visited cells shrink, the files say so (parquet, sets, recording)."""
    d = _run(tmp_path, "raeilc", "runner.iterations=2", "seed=1")
    it = pd.read_parquet(d / "iterations.parquet")
    steps = pd.concat([pd.read_parquet(f) for f in sorted((d / "steps").glob("iter-*.parquet"))])
    assert len(steps) == 100 and it["violations"].sum() == 0 and steps["in_set"].all()
    assert (it["set_audit_margin"] >= 0).all()
    assert np.abs(steps["u_u"]).max() <= 5 + 1e-7
    assert (it["rho_tot_next"] < 1).all()
    assert it["z_min"].iloc[-1] < 0.99 - 1e-3  # learning happened (a 2 s batch barely cruises)
    # the cost is -0.04 sum p_dot + V_f(x_50), recomputed from the step table and the final state
    for j in (0, 1):
        sj = steps[steps["iteration"] == j]
        vf = it["x_final_phi"][j] ** 2 + it["x_final_phi_dot"][j] ** 2 + it["x_final_p_dot"][j] ** 2
        assert it["cost"][j] == pytest.approx(-0.04 * sj["x_p_dot"].sum() + vf, abs=1e-9)
    sets = pd.read_parquet(d / "sets" / "iter-0001.parquet")
    assert {"knot_v", "knot_c", "knot_z", "cell_lo", "cell_hi"} <= set(sets.columns)
    design = json.loads((d / "design.json").read_text())
    assert design["rho_verified"] <= 0.9 + 1e-5 and design["input_headroom"] == 100.0
    import rerun as rr
    store = rr.chunk.RrdReader(str(d / "recording.rrd")).stream().collect()
    world = store.reader(index="step", contents="/world/**").to_pandas()
    for c in ("/world/cart:Boxes3D:centers", "/world/rod:LineStrips3D:strips", "/world/bob:Points3D:positions",
              "/world/force:Arrows3D:vectors"):
        assert c in world.columns, c
    bob = world.dropna(subset=["/world/bob:Points3D:positions"]).sort_values("step")
    assert len(bob) == 100
    pos = np.array([np.asarray(v[0]) for v in bob["/world/bob:Points3D:positions"]])
    want = np.column_stack([steps["x_p"] - 2 * np.sin(steps["x_phi"]), np.zeros(100), 0.3 + 2 * np.cos(steps["x_phi"])])
    np.testing.assert_allclose(pos, want, atol=1e-5)
    drag = store.reader(index="iteration", contents="/drag/**").to_pandas()
    for c in ("/drag/cells:Boxes2D:centers", "/drag/upper:LineStrips2D:strips", "/drag/truth:LineStrips2D:strips"):
        assert c in drag.columns, c


def test_comparator_short_closed_loop(tmp_path):
    d = _run(tmp_path, "cmp", "controller=adaptive_mpc_shrinking", "runner.iterations=1", "seed=1",
             "logging.rerun=false")
    it = pd.read_parquet(d / "iterations.parquet")
    assert it["violations"].sum() == 0
    assert abs(it["z_mean"].iloc[0] - 0.99) < 0.0099
    assert it["x_final_p"].iloc[0] > 0.3  # it moves (2 s: first the backward swing, then forward)


@pytest.mark.parametrize("override, field", [
    (["controller=adaptive_mpc_shrinking", "controller.q_tube=true"], "controller.q_tube"),
    (["plant=quadrotor_altitude"], "plant"),
    (["plant.prior_radius=0.05"], "plant.prior_radius"),
    (["controller.input_headroom=-1"], "controller.input_headroom"),
])
def test_bad_configs_exit_2_naming_the_field(override, field):
    p = subprocess.run([sys.executable, "-c", "from rlc_cli.cli import main; main()", "run",
                        "+experiment=raeilc_cartpole", *override], capture_output=True, text=True)
    assert p.returncode == 2, p.stderr[-2000:]
    assert field in p.stderr + p.stdout


@pytest.mark.slow
def test_reproduce_raeilc_full(tmp_path):
    """`rlc reproduce raeilc`: 3 seeds x 10 iterations of RAEILC, 3 x 3 of the comparator (about 20 min on 2 cores);
    every required row (the issue's acceptance) passes."""
    from rlc_cli.tasks.reproduce import all_required_pass, reproduce
    rows, _ = reproduce("raeilc", tmp_path, seeds=3, jobs=2)
    failed = [(r.quantity, r.measured) for r in rows if r.required and not r.passed]
    assert all_required_pass(rows), failed
