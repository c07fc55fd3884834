"""Ch. 3: RAEMPC vs REMPC on the bilinear brake (Algorithm 2 estimator, lifted economic QP, model switch)."""
import contextlib
from functools import cache

import numpy as np
import pytest
import rerun as rr
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rlc_cli.tasks.reproduce import _ch3_metrics, iterations_frame, run_all, steps_frame
from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.controllers.raempc import RAEMPC
from rlc_cli.plants.brake import BrakePlant
from rlc_cli.runner import build_controller, build_plant, control_problem, run_experiment
from rlc_cli.uncertainty.periodic import PeriodicEstimator

CAL = ["+experiment=raempc_brake", "logging.print_summary=false"]


def _ctl(*over):
    rc = compose_config([*CAL, *over])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    return build_controller(rc, plant, pr, None)[0], plant, rc


@cache
def _brake_plant():
    """The calibrated brake plant, built once for the estimator's examples (they read only its model; composing the
    config and building the controller for each of them was most of that test's time)."""
    plant, _ = build_plant(compose_config(CAL))
    return plant


# ------------------------------------------------------------------------------------------- estimator
@settings(max_examples=25, deadline=None)
@given(theta=st.lists(st.floats(-2.5, 4.3), min_size=5, max_size=5), seed=st.integers(0, 2 ** 31 - 1),
       law=st.sampled_from(["sign", "uniform"]))
def test_decoupled_estimator_radius_bounds_the_error_and_never_grows(theta, seed, law):
    """Lemma 14 / Fig. 3.6: |theta^i - c^i_j| <= z^i_j at every cycle and z^i_j non-increasing, for any true
    periodic parameter in Theta_0 and any noise in the bound (the brake under a random admissible input)."""
    plant = _brake_plant()
    est = PeriodicEstimator(plant.model, 5, 0.9, 3.5, 0.99, 1.0, 0.1, "decoupled")
    rng = np.random.default_rng(seed)
    x = np.array([0.0])
    z_prev = est.radii.copy()
    for k in range(200):
        u = np.array([rng.uniform(0, 30), 0.0]) if rng.random() < 0.3 else np.array([0.0, rng.uniform(0, 10)])
        v = 0.1 * rng.choice([-1, 1]) if law == "sign" else rng.uniform(-0.1, 0.1)
        x_next = plant.model.step(x, u, [theta[k % 5]]) + v
        est.update(k, x, u, x_next)
        x = np.clip(x_next, -10, 10)
        err = np.abs(np.array(theta) - est.centres[:, 0])
        assert np.all(err <= est.radii + 1e-9), (k, err, est.radii)
        assert np.all(est.radii <= z_prev + 1e-12)
        z_prev = est.radii.copy()


def test_estimator_gain_is_the_matrix_inversion_lemma_form():
    """(3.16): Sigma^-1 w' (I + w Sigma^-1 w')^-1 equals Sigma_{j+1}^-1 w' (sec. 3.4)."""
    rng = np.random.default_rng(3)
    S = np.eye(2) * 2.0 + 0.3
    w = rng.normal(size=(3, 2))
    lhs = np.linalg.inv(S) @ w.T @ np.linalg.inv(np.eye(3) + w @ np.linalg.inv(S) @ w.T)
    rhs = np.linalg.inv(S + w.T @ w) @ w.T
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)


# ------------------------------------------------------------------------------------------- the QP
def test_lifted_qp_equals_the_bilinear_dynamics_at_its_solution():
    ctl, plant, _ = _ctl()
    ctl.reset(np.array([0.0]), 0)
    for x_bar, k in ((0.0, 0), (1.7, 5), (2.3, 10)):
        ctl.theta_use = np.array([1.2, 3.0, 2.0, -0.5, -1.0])
        ctl.r_use = ctl.tube_radius(2.0)
        ok, status, _ = ctl.solve(x_bar, k)
        assert ok, status
        xb, u = ctl.plan_x, ctl.plan_u
        direct = [(1 - 0.15) * xb[t] - 0.01 * xb[t] * u[t, 0] + 0.05 * u[t, 1] + 0.3 * ctl.theta_use[(k + t) % 5]
                  for t in range(ctl.N)]
        np.testing.assert_allclose(xb[1:], direct, atol=1e-9)
        np.testing.assert_allclose(xb[1:], [plant.model.step([xb[t]], u[t], [ctl.theta_use[(k + t) % 5]])[0]
                                            for t in range(ctl.N)], atol=1e-9)
        assert np.all(u[:, 0] >= -1e-9) and np.all(u[:, 0] <= 30 + 1e-6) and np.all(u[:, 1] <= 10 + 1e-9)
        assert np.max(np.abs(xb[1:])) <= 10 - ctl.r_use + 1e-8  # the tightened set X_bar
        # complementarity at the optimum (the lifted QP of docs/design-notes.md, ch. 3): exact argument, numerically
        # up to the solver tolerance;
        # the last input only moves the uncosted x_bar_N, so there it is as loose as w_fuel u2^2 ~ eps
        assert np.max(u[:ctl.P, 0] * u[:ctl.P, 1]) < 1e-6
        assert np.max(np.minimum(0.01 * xb[:-1] * u[:, 0], 0.05 * u[:, 1])) < 1e-4


def test_tube_is_the_printed_omega():
    ctl, _, _ = _ctl()
    assert ctl.tube_radius(3.5) == pytest.approx(2 * 3.5 + 0.1 / 0.15)  # Omega_0 = [-7.667, 7.667]
    assert 10 - ctl.tube_radius(3.5) == pytest.approx(2.3333, abs=1e-4)


# ------------------------------------------------------------------------------------------- closed loop
@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """`rlc reproduce raempc --seeds 1 --format markdown -j 2` once, run where a user would run it (runs/ under the
    working directory): (that directory, the CLI result). Its calibrated (w = 0.05) REMPC and RAEMPC runs of seed 0
    are also ten_seeds' seed 0."""
    root = tmp_path_factory.mktemp("reproduce")
    with contextlib.chdir(root):
        r = CliRunner().invoke(app, ["reproduce", "raempc", "--seeds", "1", "--format", "markdown", "-j", "2"])
    return root, r


@pytest.fixture(scope="module", params=[3, pytest.param(10, marks=pytest.mark.slow)], ids=lambda n: f"{n}seeds")
def ten_seeds(tmp_path_factory, request, reproduction):
    """Both controllers over seeds 0..n-1 on the same noise: the paper's ten (make test-slow: the reproduction of
    its means) and three in the default suite (every per-seed check, and the direction of the result).

    Seed 0 of both is read from the CLI reproduction (its w = 0.05 jobs are +experiment=raempc_brake with the
    controller, the seed and plant.fuel_weight=0.05, the experiment's own weight: the same runs as CAL's), the other
    seeds are flown here: in this process for the default suite's four runs (a process pool's start-up cost more
    than it saved), in two for the slow suite's eighteen."""
    assert compose_config(CAL).plant.fuel_weight == 0.05  # CAL's runs are the reproduction's calibrated ones
    (rep,) = (reproduction[0] / "runs" / "reproduce" / "raempc").iterdir()
    out = {(ctl, 0): rep / f"w0.05_{ctl}_seed0" for ctl in ("rempc", "raempc")}
    root = tmp_path_factory.mktemp("ch3")
    jobs, keys = [], []
    for ctl in ("rempc", "raempc"):
        for s in range(1, request.param):
            jobs.append(([*CAL, f"controller={ctl}", f"seed={s}", "logging.rerun=false"], root / f"{ctl}{s}"))
            keys.append((ctl, s))
    dirs = run_all(jobs, 1 if request.param <= 3 else 2)
    out.update(zip(keys, dirs))
    return out


def test_ten_seeds_calibrated_reproduce_the_paper(ten_seeds):
    m = {k: _ch3_metrics(d) for k, d in ten_seeds.items()}
    seeds = sorted({s for _, s in m})
    mean = lambda ctl, key: np.mean([m[(ctl, s)][key] for s in seeds])  # noqa: E731
    if len(seeds) == 10:  # the paper's means are over its ten seeds
        assert mean("rempc", "e2") == pytest.approx(0.44, rel=0.2)
        assert mean("raempc", "e2") == pytest.approx(0.16, rel=0.4)
        assert mean("rempc", "pcost") == pytest.approx(72.1, rel=0.1)
        assert mean("raempc", "pcost") == pytest.approx(40.3, rel=0.1)
        assert mean("raempc", "pcost") / mean("rempc", "pcost") == pytest.approx(0.56, abs=0.1)
    else:  # fewer seeds: the direction of the result, adaptation lowers the periodic cost and the error
        assert mean("raempc", "pcost") < 0.8 * mean("rempc", "pcost")
        assert mean("raempc", "e2") < mean("rempc", "e2")
    for s in seeds:
        for i in (0, 1):  # the model switch needs data: the first two iterations are the same
            a, r = m[("raempc", s)][f"cost{i}"], m[("rempc", s)][f"cost{i}"]
            assert abs(a - r) <= 0.05 * r
        for ctl in ("rempc", "raempc"):
            assert m[(ctl, s)]["violations"] == 0 and m[(ctl, s)]["radius_breaches"] == 0
            assert m[(ctl, s)]["u1u2"] == 0.0 and m[(ctl, s)]["x_abs_max"] <= 10
            assert m[(ctl, s)]["z_increase"] <= 1e-12 and m[(ctl, s)]["fallbacks"] == 0


def test_same_noise_for_both_controllers_and_exact_bookkeeping(ten_seeds):
    a, r = steps_frame(ten_seeds[("raempc", 2)]), steps_frame(ten_seeds[("rempc", 2)])
    np.testing.assert_array_equal(a["w_v"].to_numpy(), r["w_v"].to_numpy())
    assert set(np.round(np.abs(a["w_v"]), 12)) == {0.1}  # +-v_max with a random sign
    assert len(a) == 200 and a["iteration"].max() == 39
    np.testing.assert_array_equal(a["theta_true_theta"].to_numpy()[:5], [1.0, 3.9, 2.8, -0.8, -1.9])
    # the state column obeys the plant's law with the logged inputs and noise
    th = a["theta_true_theta"].to_numpy()
    x, u1, u2, w = (a[c].to_numpy() for c in ("x_v", "u_brake", "u_engine", "w_v"))
    np.testing.assert_allclose(x[1:], 0.85 * x[:-1] - 0.01 * x[:-1] * u1[:-1] + 0.05 * u2[:-1] + 0.3 * th[:-1]
                               + w[:-1], atol=1e-12)
    # the stage cost column is the economic cost with w_fuel = 0.05, x_{-1} = x_0, across iteration boundaries
    xp = np.concatenate([[x[0]], x[:-1]])
    np.testing.assert_allclose(a["stage_cost"], (x - 6.154) ** 2 + 0.05 * u2 ** 2 + 1.5 * (x - xp) ** 2, atol=1e-12)
    it = iterations_frame(ten_seeds[("raempc", 2)])
    np.testing.assert_allclose(it["cost"], a.groupby("iteration")["stage_cost"].sum(), rtol=1e-12)
    assert it["z_max"].is_monotonic_decreasing and it["z_max"].iloc[-1] < 3.5
    assert it["switches"].iloc[-1] > 0


def test_literal_reading_breaks_the_radius_bound_and_the_audit_reports_it(tmp_path):
    """Reading (L) freezes the estimate on rejection; docs/design-notes.md (ch. 3) shows it violates |theta - c| <= z.
    The in_set audit must catch it (a check that can fail)."""
    rc = compose_config([*CAL, "uncertainty.reading=literal", "seed=0", "logging.rerun=false"])
    s = run_experiment(rc, tmp_path, quiet=True)
    assert s["consistency_losses"] > 0 and s["violations"] == 0


def test_recording_has_tube_periodic_parameters_and_complementarity(tmp_path):
    rc = compose_config([*CAL, "seed=1", "runner.iterations=6"])
    run_experiment(rc, tmp_path, quiet=True)
    store = rr.chunk.RrdReader(str(tmp_path / "recording.rrd")).stream().collect()
    df = store.reader(index="step", contents="/**").to_pandas()
    for path in ("/state/v", "/state/v/nominal", "/state/v/tube_lower", "/state/v/tube_upper", "/tube/radius",
                 "/input/brake", "/input/engine", "/input/complementarity", "/periodic/theta0/centre",
                 "/periodic/theta4/radius", "/parameter/theta/true", "/iteration/cost", "/iteration/z_max"):
        assert f"{path}:Scalars:scalars" in df.columns, path
    nom = np.array([v[0] for v in df["/state/v/nominal:Scalars:scalars"].dropna()])
    assert len(nom) == 30 and nom[0] == 0.0


# ------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("args,field", [
    (["+experiment=raempc_brake", "runner.reset=reset"], "runner.reset"),
    (["controller=raempc"], "plant"),
    (["+experiment=raempc_brake", "uncertainty=set_membership"], "uncertainty"),
    (["+experiment=raempc_brake", "controller=lambda_tube"], "controller"),
    (["+experiment=raempc_brake", "plant.prior_radius=1.0"], "plant.prior_radius"),
    (["+experiment=raempc_brake", "controller=raempc", "controller.oracle=true"], "controller.oracle"),
    (["+experiment=raempc_brake", "uncertainty.K_omega=1.5"], "uncertainty.K_omega"),
])
def test_bad_ch3_configs_exit_2_naming_the_field(tmp_path, monkeypatch, args, field):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", *args])
    assert r.exit_code == 2, r.output
    assert field in r.output
    assert not (tmp_path / "runs").exists()


def test_reproduce_cli_one_seed_markdown(reproduction):
    root, r = reproduction
    assert "| [w=0.05 calibrated] cost ratio RAEMPC / REMPC | 0.56 |" in r.output, r.output
    assert "FAIL (reported)" in r.output  # the printed weight misses the ratio, reported not judged
    assert r.exit_code in (0, 1)
    runs = list((root / "runs" / "reproduce" / "raempc").glob("*/w0.05_raempc_seed0/steps/iter-0039.parquet"))
    assert len(runs) == 1


def test_raempc_refuses_a_plant_without_bilinear_structure():
    _, plant, rc = _ctl()
    pr = control_problem(rc, plant)
    import dataclasses
    bad = dataclasses.replace(pr, model=dataclasses.replace(pr.model, meta={}))
    with pytest.raises(ValueError, match="bilinear"):
        RAEMPC(bad, rc.controller, None)
    assert isinstance(plant, BrakePlant)
