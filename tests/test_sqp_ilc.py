"""Ch. 2 through the runner: `rlc run +experiment=sqp_ilc_msd` (100 iterations) and `rlc reproduce sqp_ilc`."""
import json

import numpy as np
import pandas as pd
import pytest
import rerun as rr
from typer.testing import CliRunner

from rlc_cli.tasks.reproduce import _ch2_iterate, iterations_frame, steps_frame
from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.plants.mass_spring import A_TRUE, B_TRUE, C_OUT, simulate
from rlc_cli.runner import run_experiment

EXP = ["+experiment=sqp_ilc_msd", "logging.print_summary=false"]


def json_status(d) -> str:
    return json.loads((d / "meta.json").read_text())["status"]


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """`rlc reproduce sqp_ilc --format csv` once: its table, and its one run (the same +experiment=sqp_ilc_msd
    100-iteration run that `rlc run +experiment=sqp_ilc_msd` makes), which the other tests read."""
    root = tmp_path_factory.mktemp("sqp")
    r = CliRunner().invoke(app, ["reproduce", "sqp_ilc", "--format", "csv", "--runs-dir", str(root)])
    assert r.exit_code == 0, r.output
    (d,) = root.glob("sqp_ilc/*/sqp_ilc_msd")
    return d, r.output


@pytest.fixture(scope="module")
def full_run(reproduction):
    d, _ = reproduction
    return d, json.loads((d / "summary.json").read_text())


def test_hundred_iterations_reach_the_paper_numbers(full_run):
    d, summary = full_run
    it = iterations_frame(d)
    assert len(it) == 100 and it["j"].iloc[-1] == 100
    x = _ch2_iterate(d, 100)
    # T* as the reproduction computed it (time_optimal_reference(), its reproduction.json row), not computed a second
    # time here; tests/test_sqp_ilc_core.py checks the function itself
    rows = json.loads((d.parent / "reproduction.json").read_text())["rows"]
    (T_star,) = [r["measured"] for r in rows if r["quantity"] == "computed time-optimal duration T* [s]"]
    assert T_star == pytest.approx(0.3583, rel=0.01)
    assert 0.349 <= x["T"] <= 0.371
    assert x["theta"] < 0.01
    assert abs(x["y40"] - 1) <= 0.2 + 1e-9 and abs(x["y80"]) <= 0.2 + 1e-9
    assert x["u_abs_max"] <= 40 + 1e-12
    assert 0.61 <= 1 - x["T"] / 1.0 <= 0.66
    assert 0 <= (x["T"] - T_star) / T_star <= 0.03
    assert summary["violations"] == 0 and (it["flags"] == "").all()


def test_iterate_replays_on_the_true_plant(full_run):
    """The logged final input, simulated again on the true plant, gives the reported waypoint outputs."""
    d, _ = full_run
    x = _ch2_iterate(d, 100)
    df = pd.read_parquet(d / "steps" / f"iter-{x['iteration']:04d}.parquet")
    df = df[df["trial"] == df["trial"].max()]
    _, y = simulate(A_TRUE, B_TRUE, C_OUT, df["u_u"].to_numpy(), df["u_tau"].to_numpy())
    assert y[40] == pytest.approx(x["y40"], abs=1e-12) and y[80] == pytest.approx(x["y80"], abs=1e-12)
    np.testing.assert_allclose(df["x_p2"].to_numpy(), y[:80], atol=1e-12)


def test_trials_iterations_and_costs_in_the_parquet(full_run):
    d, summary = full_run
    df, it = steps_frame(d), iterations_frame(d)
    assert "trial" in df.columns and set(df["step"]) == set(range(80))
    # iteration 0: the Step-0 experiment at the 1 s trial, then the restoration line search (theta(x_0) = 0.8)
    first = df[df["iteration"] == 0]
    assert it["trials"].iloc[0] == first["trial"].nunique() == it["restoration_trials"].iloc[0] + 1
    assert it["kind"].iloc[0] == "restoration"
    t0 = first[first["trial"] == 0]
    np.testing.assert_allclose(t0["u_tau"], 1 / 80) and np.testing.assert_allclose(t0["u_u"], 0.0)
    # the time axis accumulates the sample periods; the stage cost is tau^2 and sums to J per trial
    one = df[(df["iteration"] == 5) & (df["trial"] == 0)]
    np.testing.assert_allclose(one["t"].to_numpy(), np.concatenate([[0], np.cumsum(one["u_tau"])[:-1]]), atol=1e-14)
    np.testing.assert_allclose(one["stage_cost"], one["u_tau"] ** 2, rtol=1e-15)
    assert one["stage_cost"].sum() == pytest.approx(it["J_trial"].iloc[5], rel=1e-12)
    assert set(it["kind"]) <= {"accepted", "rejected_filter", "rejected_ratio", "restoration", "converged"}
    assert summary["trials"] == int(it["trials"].sum()) == df.groupby(["iteration", "trial"]).ngroups
    # a rejected iteration keeps the iterate; an accepted one moves to its trial point
    acc = it[it["kind"] == "accepted"]
    np.testing.assert_allclose(acc["T"], acc["T_trial"], rtol=1e-12)
    rej = it.index[it["kind"] == "rejected_filter"]
    for i in rej[rej > 0]:
        assert it["T"].iloc[i] == it["T"].iloc[i - 1]
    # no feasible point ever entered the filter, and the filter only grows
    assert it["filter_size"].is_monotonic_increasing


def test_recording_shows_trial_filter_and_step_kinds(full_run):
    d, _ = full_run
    store = rr.chunk.RrdReader(str(d / "recording.rrd")).stream().collect()
    it_df = store.reader(index="iteration", contents="/**").to_pandas()
    cols = set(it_df.columns)
    for c in ("/trial/output:LineStrips2D:strips", "/trial/input:LineStrips2D:strips", "/trial/tau:Points2D:positions",
              "/trial/windows:Boxes2D:half_sizes", "/filter:Points2D:positions", "/iteration/T:Scalars:scalars",
              "/iteration/theta:Scalars:scalars", "/iteration/Delta:Scalars:scalars",
              "/iteration/filter_size:Scalars:scalars"):
        assert c in cols, c
    T = [v[0] for v in it_df["/iteration/T:Scalars:scalars"].dropna()]
    assert len(T) == 100 and T[-1] == pytest.approx(iterations_frame(d)["T"].iloc[-1])
    logs = store.reader(index="step", contents="/log").to_pandas()
    text = " ".join(str(t) for t in logs["/log:TextLog:text"])
    assert "kind=restoration" in text and "kind=accepted" in text and "kind=rejected_filter" in text
    steps = store.reader(index="step", contents="/output/**").to_pandas()
    assert "/output/y:Scalars:scalars" in steps.columns


def test_linf_trust_region_variant_runs(tmp_path):
    rc = compose_config([*EXP, "controller.tr_norm=inf", "runner.iterations=12", "logging.rerun=false"])
    s = run_experiment(rc, tmp_path, quiet=True)
    it = iterations_frame(tmp_path)
    assert s["violations"] == 0 and it["T"].iloc[-1] < 0.6 and (it["flags"] == "").all()


@pytest.mark.parametrize("args,field", [
    (["+experiment=sqp_ilc_msd", "runner.steps=50"], "runner.steps"),
    (["+experiment=sqp_ilc_msd", "runner.reset=continuous"], "runner.reset"),
    (["+experiment=sqp_ilc_msd", "controller=lambda_tube"], "controller"),
    (["+experiment=sqp_ilc_msd", "uncertainty=set_membership"], "uncertainty"),
    (["+experiment=sqp_ilc_msd", "controller.tr_norm=3"], "controller.tr_norm"),
    (["+experiment=sqp_ilc_msd", "controller.gamma1=0.05"], "controller.gamma1"),
    (["+experiment=sqp_ilc_msd", "plant.waypoints=[[40,1.0],[90,0.0]]"], "plant.waypoints"),
    (["controller=sqp_ilc"], "plant: sqp_ilc is written for the mass_spring_damper plant"),
])
def test_bad_ch2_configs_exit_2_naming_the_field(tmp_path, monkeypatch, args, field):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", *args])
    assert r.exit_code == 2, r.output
    assert field in r.output
    assert not (tmp_path / "runs").exists()


def test_reproduce_sqp_ilc_passes(reproduction):
    d, output = reproduction
    assert (d / "recording.rrd").is_file() and json_status(d) == "COMPLETED"
    table = pd.read_csv(__import__("io").StringIO(output))
    req = table[table["required"]]
    assert req["passed"].all() and len(req) >= 10
    dur = table[table["quantity"].str.startswith("trial duration")]["measured"].iloc[0]
    assert 0.349 <= dur <= 0.371
