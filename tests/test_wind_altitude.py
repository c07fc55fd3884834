"""The wind that the altitude loop feels (issue 17, docs/design-notes.md "Wind that the altitude loop feels"): in
mode=parameter the altitude plants learn theta = (eps_bar/m, wind_az) with E_2 = ZOH of e_vz, the default wind has a
-0.01 N downdraft, and every tube controller still validates and flies with it."""
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.config import ConfigError
from rlc_cli.runner import build_plant, control_problem, run_experiment
from rlc_cli.runner.build import preflight, set_shape
from rlc_cli.uncertainty.set_membership import SetMembership

QUIET = ["logging.parquet=true", "logging.rerun=false", "logging.print_summary=false", "runner.progress=never"]
A_WZ = -0.01 / 0.032  # the default downdraft over the true mass [m/s^2]


def _plant(*ovr):
    plant, _ = build_plant(compose_config(["scenario=wind", *ovr]))
    return plant


@pytest.mark.parametrize("plant", ["quadrotor_altitude", "quadrotor_decoupled"])
def test_the_altitude_loops_carry_the_vertical_wind_as_a_second_parameter(plant):
    p = _plant(f"plant={plant}")
    mod, pr = p.model, p.problem()
    assert mod.param_names == ("inv_mass", "wind_az") and mod.p == 2
    dt = p.dt
    np.testing.assert_allclose(mod.E[1], [dt ** 2 / 2, dt], rtol=1e-12)  # exact ZOH of e_vz
    np.testing.assert_allclose(mod.B[1], 0.0)  # wind_az does not scale the thrust
    np.testing.assert_allclose(p.theta_true(0.0), [1 / 0.032, A_WZ], rtol=1e-12)
    np.testing.assert_allclose(pr.theta_lo, [1 / 0.037, -0.5])
    np.testing.assert_allclose(pr.theta_hi, [1 / 0.027, 0.5])
    np.testing.assert_allclose(p.force(0.0), [0.01, 0.005, -0.01])


def test_the_altitude_truth_is_the_model_at_theta_star_plus_w():
    """The truth's transition is A x + th*_1 B_1 T + E_0 + th*_2 E_2 + w with w inside W (the wind is not in w)."""
    p = _plant("plant.disturbance=vertex")
    rng = np.random.default_rng(3)
    x = np.array([0.7, 0.2])
    for T in (0.0, 0.31, 0.6):
        xn, w = p.simulate(x, np.array([T]), 1.0, rng)
        np.testing.assert_allclose(xn - p.model.step(x, np.array([T]), p.theta_true(1.0)), w, atol=1e-14)
        np.testing.assert_allclose(np.abs(w), p.w_true, rtol=1e-12)  # a vertex of W, nothing more


@pytest.mark.parametrize("scenario", ["none", "mass_drop", "rotor_failure", "power_loss"])
def test_the_other_scenarios_keep_one_parameter(scenario):
    p, _ = build_plant(compose_config([f"scenario={scenario}"]))
    assert p.model.p == 1 and p.force(5.0).tolist() == [0.0, 0.0, 0.0]


def test_wind_as_a_disturbance_keeps_one_parameter_and_no_downdraft():
    p = _plant("scenario.mode=disturbance")
    assert p.model.param_names == ("inv_mass",)
    np.testing.assert_allclose(p.force(0.0), [0.01, 0.005, 0.0])


def test_the_direct_plant_keeps_its_horizontal_wind_and_refuses_a_vertical_one(tmp_path):
    p = _plant("plant=quadrotor")
    assert p.model.param_names == ("inv_mass", "wind_ax", "wind_ay")
    np.testing.assert_allclose(p.force(0.0), [0.01, 0.005, 0.0])
    rc = compose_config(["plant=quadrotor", "scenario=wind", "scenario.force=[0.01,0.0,-0.01]",
                         f"runner.cache_dir={tmp_path}"])
    with pytest.raises(ConfigError, match="scenario.force"):
        preflight(rc)


def test_shape_auto_is_the_box_and_the_hypercube_is_refused(tmp_path):
    rc = compose_config(["scenario=wind", "controller=flexible_tube", f"runner.cache_dir={tmp_path}"])
    plant, _ = build_plant(rc)
    assert set_shape(rc, control_problem(rc, plant)) == "box"  # prior widths 10.01 and 1
    with pytest.raises(ConfigError, match="uncertainty.shape"):
        preflight(compose_config(["scenario=wind", "controller=flexible_tube", "uncertainty.shape=hypercube",
                                  f"runner.cache_dir={tmp_path}"]))


def test_a_persistently_exciting_thrust_learns_the_downdraft_5x():
    """At hover only T th_1 + th_2 is identifiable (mass and downdraft look alike). A thrust that varies by +-0.1 N
    (300 transitions, square wave of period 2 s) separates them: wind_az ends >= 5x narrower, theta* always inside."""
    p = _plant()
    pr = p.problem()
    sm = SetMembership(pr.model, pr.W.H, pr.W.h, pr.theta_lo, pr.theta_hi, shape="box")
    rng = np.random.default_rng(0)
    x = np.array([0.8, 0.0])
    th = p.theta_true(0.0)
    for k in range(300):
        T = np.array([0.32 + 0.1 * np.sign(np.sin((k + 0.5) * 2 * np.pi / 20))])
        xn, _ = p.simulate(x, T, 0.0, rng)
        assert sm.update(x, T, xn)
        assert np.all(sm.state.lo <= th) and np.all(th <= sm.state.hi)
    ratio = (pr.theta_hi - pr.theta_lo) / (sm.state.hi - sm.state.lo)
    assert ratio[1] >= 5.0 and ratio[0] >= 5.0, ratio


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("wind_cache")  # one offline design serves every tube controller


def _run(tmp_path, cache, name, *ovr):
    out = tmp_path / name
    summary = run_experiment(compose_config(["scenario=wind", f"runner.cache_dir={cache}", *QUIET, *ovr]), out,
                             quiet=True)
    steps = pq.read_table(sorted((out / "steps").glob("iter-*.parquet"))[0]).to_pandas()
    return summary, steps, out


def test_the_headline_flexible_tube_learns_the_downdraft_5x(tmp_path, cache):
    """`rlc run scenario=wind controller=flexible_tube` as it is (150 steps, seed 0, the identification steps
    z_ref +- 0.2 m every 0.4 s): Theta_k(wind_az) contains wind_az* at every step and ends >= 5x narrower than its prior
    (measured 7.99x: [-0.3632, -0.2380]; theta_1 27.0x), 0 violations, 0 infeasible QPs; the wind estimate is in
    the summary and the steps, the reference in the steps."""
    s, df, out = _run(tmp_path, cache, "ft", "controller=flexible_tube")
    assert len(df) == 150
    for name in ("inv_mass", "wind_az"):
        assert (df[f"theta_lo_{name}"] <= df[f"theta_true_{name}"]).all()
        assert (df[f"theta_true_{name}"] <= df[f"theta_hi_{name}"]).all()
        assert np.all(np.diff(df[f"theta_hi_{name}"] - df[f"theta_lo_{name}"]) <= 1e-12)  # nested
    assert s["violations"] == 0 and s["infeasible"] == 0 and df["in_set"].all()
    assert s["theta_true"]["wind_az"] == pytest.approx(A_WZ)
    lo, hi = lo_w, hi_w = s["final_interval"]["wind_az"]
    assert lo <= A_WZ <= hi and 1.0 / (hi - lo) >= 5.0, (lo, hi)  # the prior's width is 1
    assert 1.0 / (hi - lo) == pytest.approx(7.99, abs=0.05)  # the measured narrowing (docs/design-notes.md)
    lo, hi = s["final_interval"]["inv_mass"]
    assert (1 / 0.027 - 1 / 0.037) / (hi - lo) > 20  # measured 27.0x
    assert "final_theta_hat" in s and "wind_az" in s["final_theta_hat"]
    assert json.loads((out / "summary.json").read_text())["final_interval"]["wind_az"] == \
        s["final_interval"]["wind_az"]
    np.testing.assert_allclose(df["ref_z"][:10], [1.0] * 4 + [0.6] * 4 + [1.0] * 2, rtol=1e-12)  # z_ref +- 0.2
    # the learning per parameter, each in its unit (issue 26): the old scalar mixed 1/kg with m/s^2 and always
    # reported the mass
    lr = json.loads((out / "summary.json").read_text())["learning"]
    assert (lr["wind_az"]["unit"], lr["inv_mass"]["unit"]) == ("m/s^2", "1/kg")
    assert lr["wind_az"]["width_ratio"] == pytest.approx(7.985, abs=0.01)
    assert lr["inv_mass"]["width_ratio"] == pytest.approx(27.03, abs=0.05)
    assert lr["wind_az"]["prior"] == [-0.5, 0.5] and lr["wind_az"]["final"] == [lo_w, hi_w]
    assert all(v["theta_true_inside"] and v["outside_steps"] == 0 for v in lr.values())
    from rlc_cli.analysis.compare import compare
    t, _ = compare(out, [])
    assert t["narrow[wind_az]"].iloc[0] == pytest.approx(lr["wind_az"]["width_ratio"], rel=1e-12)
    assert t["narrow[inv_mass]"].iloc[0] == pytest.approx(lr["inv_mass"]["width_ratio"], rel=1e-12)
    assert t["width[wind_az]"].iloc[0] == pytest.approx(hi_w - lo_w) and t["inside[wind_az]"].iloc[0] == "1/1"
    assert t.attrs["units"]["wind_az"] == "m/s^2"
    # the figures draw the set-point that was flown (the ref_z steps), not the problem's constant 0.8 m
    from rlc_cli.analysis import figures as F
    from rlc_cli.analysis.runs import find_runs
    data = F.load(find_runs(out))
    fig = F.render("trajectory", data)
    ax = next(a for a in fig.axes if a.get_ylabel() == "z [m]")
    (ref,) = [ln for ln in ax.get_lines() if ln.get_gid() == "reference"]
    np.testing.assert_allclose(ref.get_ydata(), df["ref_z"], rtol=0, atol=0)
    np.testing.assert_allclose(ref.get_xdata(), df["t"], rtol=0, atol=1e-12)
    assert not [ln for ln in ax.get_lines() if np.allclose(ln.get_ydata(), 0.8)]  # no constant 0.8 m line
    labels = [a.get_ylabel() for a in F.render("parameters", data).axes if a.get_ylabel()]
    assert labels[:2] == ["θ inv_mass [1/kg]", "θ wind_az [m/s²]"] and not [x for x in labels if "[-]" in x], labels


def test_the_hover_flight_learns_the_sum_only_and_the_robust_tube_pays_more(tmp_path, cache):
    """`scenario.manoeuvre=hover` (30 of its 150 steps): the take-off, then hover; at hover only T th_1 + th_2 is
    identifiable, so wind_az hardly narrows (150 steps: 1.29x), and the robust tube (no learning) pays more cost with a
    larger tube. No reference columns: the set-point is constant."""
    s, df, _ = _run(tmp_path, cache, "hover", "controller=flexible_tube", "scenario.manoeuvre=hover",
                    "runner.steps=30")
    assert s["violations"] == 0 and s["infeasible"] == 0 and df["in_set"].all()
    assert not [c for c in df.columns if c.startswith("ref_")]
    lo, hi = s["final_interval"]["wind_az"]
    assert lo <= A_WZ <= hi and 0.7 < hi - lo < 0.9  # measured 0.80 of the prior's 1
    lo, hi = s["final_interval"]["inv_mass"]
    assert hi - lo < 0.3 * (1 / 0.027 - 1 / 0.037)  # measured 2.4 of 10.0
    r, _, _ = _run(tmp_path, cache, "rt", "controller=robust_tube", "scenario.manoeuvre=hover", "runner.steps=30")
    assert r["violations"] == 0 and r["final_interval"]["wind_az"] == [-0.5, 0.5]
    # measured at 30 steps: cost 1.0778 against 1.0507, mean tube 0.65 against 0.21 (150 steps: 1.2538 / 1.0825)
    assert r["total_cost"] > 1.02 * s["total_cost"] and r["tube_mean"] > 2 * s["tube_mean"]


def test_the_hover_option_keeps_the_flight_of_before(tmp_path):
    """The decoupled wind golden run as recorded before the identification steps (tests/golden/data/
    decoupled_wind_hover.*, the sparse LC QP) is reproduced column by column with scenario.manoeuvre=hover."""
    from golden.cases import DATA, headline, is_timing, overrides, same
    want = pq.read_table(DATA / "decoupled_wind_hover.parquet")
    out = tmp_path / "run"
    over = [*overrides("decoupled_wind_sparse", tmp_path / "cache"), "scenario.manoeuvre=hover"]  # its QP form
    s = run_experiment(compose_config(over), out, quiet=True)
    got = pq.read_table(out / "steps" / "iter-0000.parquet")
    assert got.column_names == want.column_names
    bad = [c for c in want.column_names if not is_timing(c) and
           not same(got.column(c).to_pylist(), want.column(c).to_pylist())]
    assert not bad, bad
    head = json.loads((DATA / "decoupled_wind_hover.summary.json").read_text())
    mine = headline(json.loads(json.dumps(s, default=str)))
    assert not [k for k in head if not same(mine[k], head[k])]  # every recorded number (the file predates units)


TUBES = ["homothetic_tube", "lambda_tube", "flexible_tube", "efficient_homothetic", "robust_tube"]


@pytest.mark.parametrize("ctl", TUBES)
def test_every_tube_controller_validates_with_the_wind(cache, ctl):
    assert isinstance(preflight(compose_config(["scenario=wind", f"controller={ctl}", f"runner.cache_dir={cache}"])),
                      list)


def _flies(tmp_path, cache, ctl):
    out = tmp_path / ctl
    s = run_experiment(compose_config(["scenario=wind", f"controller={ctl}", "runner.steps=2",
                                       f"runner.cache_dir={cache}", *QUIET]), out, quiet=True)
    df = pq.read_table(sorted((out / "steps").glob("iter-*.parquet"))[0]).to_pandas()
    assert s["violations"] == 0 and s["infeasible"] == 0 and df["in_set"].all()
    assert set(s["final_interval"]) == {"inv_mass", "wind_az"}


def test_the_lambda_tube_flies_the_wind(tmp_path, cache):
    _flies(tmp_path, cache, "lambda_tube")  # FT and RT fly in the headline test


@pytest.mark.slow
@pytest.mark.parametrize("ctl", ["homothetic_tube", "efficient_homothetic"])
def test_the_homothetic_tubes_fly_the_wind(tmp_path, cache, ctl):
    _flies(tmp_path, cache, ctl)


def test_the_decoupled_plant_flies_the_downdraft(tmp_path, cache):
    s, df, _ = _run(tmp_path, cache, "dec", "plant=quadrotor_decoupled", "runner.steps=8")
    assert s["violations"] == 0 and df["in_set"].all()
    assert (df["theta_lo_wind_az"] <= A_WZ).all() and (A_WZ <= df["theta_hi_wind_az"]).all()


def test_the_recording_shows_the_wind_estimate_and_the_reference(tmp_path, cache):
    import rerun as rr
    out = tmp_path / "rec"
    run_experiment(compose_config(["scenario=wind", "controller=lambda_tube", "runner.steps=5",
                                   f"runner.cache_dir={cache}", "logging.rerun=true", "logging.parquet=false",
                                   "logging.print_summary=false", "runner.progress=never"]), out, quiet=True)
    store = rr.chunk.RrdReader(str(out / "recording.rrd")).stream().collect()
    par = store.reader(index="step", contents="/parameter/**").to_pandas()
    for k in ("true", "hat", "lower", "upper"):
        col = f"/parameter/wind_az/{k}:Scalars:scalars"
        assert col in par.columns, sorted(par.columns)
    true = [float(np.asarray(v).ravel()[0]) for v in par["/parameter/wind_az/true:Scalars:scalars"].dropna()]
    assert len(true) == 5 and np.allclose(true, A_WZ)
    ref = store.reader(index="step", contents="/state/z/reference").to_pandas()
    zr = [float(np.asarray(v).ravel()[0]) for v in ref["/state/z/reference:Scalars:scalars"].dropna()]
    assert zr == pytest.approx([1.0, 1.0, 1.0, 1.0, 0.6])  # the identification steps: z_ref + 0.2, then - 0.2
