"""A non-finite state, input or parameter, or a controller exception, is a named failure of the step, never
"0 violations" (docs/outputs.md: "Failed steps").

The plant is the default `quadrotor_altitude` with its `simulate` (or `theta_true`) patched to return NaN at a chosen
step; the controllers are `nominal_mpc` (which used to finish COMPLETED with 0 violations over NaN states) and
`lambda_tube` (which used to die with `LinAlgError: SVD did not converge`).
"""
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.controllers.nominal_mpc import NominalMPC
from rlc_cli.core.contracts import Decision, StepInfo
from rlc_cli.plants.quadrotor_altitude import QuadrotorAltitude
from rlc_cli.runner import run_experiment
from rlc_cli.runner.loop import RunFailed
from rlc_cli.sinks.record import StepColumns, StepRecord

STEPS = 3


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One design cache for the module (the lambda_tube design is computed once)."""
    return tmp_path_factory.mktemp("cache")


def _overrides(cache, controller, iterations=2):
    return [f"controller={controller}", f"runner.steps={STEPS}", f"runner.iterations={iterations}", "logging=minimal",
            "logging.print_summary=false", "runner.progress=never", f"runner.cache_dir={cache}"]


def nan_after(monkeypatch, gstep: int, index: int = 1, value=np.nan):
    """The plant's state entry `index` becomes `value` after global step `gstep` (counted over the run)."""
    orig = QuadrotorAltitude.simulate
    count = {"n": -1}

    def simulate(self, x, u, t, rng):
        count["n"] += 1
        x_next, w = orig(self, x, u, t, rng)
        if count["n"] == gstep:
            x_next = np.array(x_next, float)
            x_next[index] = value
        return x_next, w
    monkeypatch.setattr(QuadrotorAltitude, "simulate", simulate)


def _files(d):
    steps = [pq.read_table(f).to_pydict() for f in sorted((d / "steps").glob("iter-*.parquet"))]
    return (json.loads((d / "meta.json").read_text()), json.loads((d / "summary.json").read_text()),
            pq.read_table(d / "iterations.parquet").to_pydict(), steps)


@pytest.mark.parametrize("controller", ["nominal_mpc", "lambda_tube"])
def test_a_nan_state_fails_the_step_and_keeps_every_finished_iteration(cache, tmp_path, monkeypatch, controller):
    nan_after(monkeypatch, gstep=STEPS + 1)  # iteration 1, step 1: x_2 is NaN
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"nonfinite_state at iteration 1 step 1: the state after step 1 is not "
                                        r"finite \(z_dot = nan\)"):
        run_experiment(compose_config(_overrides(cache, controller)), d, quiet=True)
    meta, summary, iters, steps = _files(d)
    assert meta["status"] == "FAILED" and meta["failure"]["kind"] == "nonfinite_state"
    assert meta["iterations_done"] == 1 and "nonfinite_state at iteration 1 step 1" in meta["error"]
    assert summary["status"] == "FAILED"
    assert {k: summary["failure"][k] for k in ("kind", "iteration", "step")} == \
        {"kind": "nonfinite_state", "iteration": 1, "step": 1}
    assert iters["status"] == ["completed", "nonfinite_state"] and iters["steps"] == [STEPS, 2]
    assert [len(s["step"]) for s in steps] == [STEPS, 2]  # iteration 0 whole, iteration 1 up to the failed step
    assert steps[0]["solver_status"] == ["solved"] * STEPS and not any(steps[0]["violated"])
    assert steps[1]["solver_status"][-1] == "nonfinite_state" and steps[1]["violated"] == [False, True]
    assert summary["violations"] == 1 and iters["violations"] == [0, 1]  # the failed step counts, once
    assert summary["first_breach"]["kind"].startswith("nonfinite_state")
    assert summary["first_breach"]["iteration"] == 1 and summary["first_breach"]["step"] == 1


def test_rlc_run_names_the_failure_and_exits_1(cache, tmp_path, monkeypatch):
    nan_after(monkeypatch, gstep=1, index=0, value=np.inf)
    d = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", *_overrides(cache, "nominal_mpc", 1), "logging.print_summary=true",
                                 f"hydra.run.dir={d}"], env={"COLUMNS": "250"})
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and not isinstance(r.exception, (ValueError, RunFailed))
    assert "rlc: run FAILED: nonfinite_state at iteration 0 step 1: the state after step 1 is not finite (z = inf)" \
        in r.stderr
    assert "run failed" in r.stdout and "constraint violations" in r.stdout  # the summary says so
    assert json.loads((d / "meta.json").read_text())["status"] == "FAILED"
    r = CliRunner().invoke(app, ["ls", str(tmp_path), "--plain"])
    assert r.exit_code == 0 and r.stdout.splitlines()[1].split("\t")[1] == "FAILED", r.output
    r = CliRunner().invoke(app, ["show", str(d)], env={"COLUMNS": "250"})
    assert r.exit_code == 0 and "nonfinite_state" in r.stdout, r.output


@settings(max_examples=4, deadline=None)
@given(gstep=st.integers(0, 2 * STEPS - 1), index=st.integers(0, 1), value=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_the_failure_is_at_the_step_that_made_the_state_non_finite(cache, tmp_path_factory, gstep, index, value):
    """Wherever the state breaks, the rows up to that step are kept, and the failed one is last and violated."""
    tmp = tmp_path_factory.mktemp("h")
    mp = pytest.MonkeyPatch()
    try:
        nan_after(mp, gstep=gstep, index=index, value=value)
        with pytest.raises(RunFailed) as e:
            run_experiment(compose_config(_overrides(cache, "nominal_mpc")), tmp / "run", quiet=True)
    finally:
        mp.undo()
    it, k = divmod(gstep, STEPS)
    assert (e.value.failure["iteration"], e.value.failure["step"]) == (it, k)
    _, summary, iters, steps = _files(tmp / "run")
    assert [len(s["step"]) for s in steps] == [STEPS] * it + [k + 1]
    assert steps[-1]["violated"][-1] and steps[-1]["solver_status"][-1] == "nonfinite_state"
    assert summary["violations"] >= 1 and iters["status"][-1] == "nonfinite_state"


def test_a_nan_true_parameter_fails_at_step_0(cache, tmp_path, monkeypatch):
    monkeypatch.setattr(QuadrotorAltitude, "theta_true", lambda self, t: np.array([np.nan]))
    with pytest.raises(RunFailed, match="nonfinite_parameter at iteration 0 step 0: the true parameter is not "
                                        r"finite \(inv_mass = nan\)"):
        run_experiment(compose_config(_overrides(cache, "lambda_tube")), tmp_path / "run", quiet=True)
    _, summary, _, steps = _files(tmp_path / "run")
    assert len(steps) == 1 and steps[0]["solver_status"] == ["nonfinite_parameter"] and summary["violations"] == 1


def test_a_non_finite_input_fails_the_step(cache, tmp_path, monkeypatch):
    orig = NominalMPC.step
    monkeypatch.setattr(NominalMPC, "step", lambda self, k, x: Decision(np.array([np.nan]), {}) if k == 2
                        else orig(self, k, x))
    with pytest.raises(RunFailed, match=r"nonfinite_input at iteration 0 step 2: the input is not finite "
                                        r"\(thrust = nan\)"):
        run_experiment(compose_config(_overrides(cache, "nominal_mpc")), tmp_path / "run", quiet=True)


def test_a_controller_exception_is_a_failed_step_with_its_message(cache, tmp_path, monkeypatch):
    orig = NominalMPC.step

    def step(self, k, x):
        if k == 1:
            raise np.linalg.LinAlgError("SVD did not converge [/bold]")
        return orig(self, k, x)
    monkeypatch.setattr(NominalMPC, "step", step)
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"controller_error at iteration 0 step 1: nominal_mpc.step raised "
                                        r"LinAlgError: SVD did not converge \[/bold\]"):
        run_experiment(compose_config(_overrides(cache, "nominal_mpc")), d, quiet=True)
    meta, summary, iters, steps = _files(d)
    assert meta["status"] == "FAILED" and summary["failure"]["kind"] == "controller_error"
    assert steps[0]["solver_status"] == ["solved", "controller_error"] and steps[0]["solved"] == [True, False]
    r = CliRunner().invoke(app, ["show", str(d)], env={"COLUMNS": "250"})  # the message is text, not markup
    assert r.exit_code == 0 and "SVD did not converge [/bold]" in r.stdout, r.output


def test_a_tube_method_falls_back_when_its_step_raises(cache, tmp_path, monkeypatch):
    """lambda_tube declares `Fallback` (core/contracts.py): its step raising gives the no-solution input, the row
    names the error, and the run completes (a method without one fails, as above)."""
    from rlc_cli.controllers.lambda_tube import LambdaTube
    orig = LambdaTube._solve
    calls = {"n": 0}

    def solve(self, prm):
        calls["n"] += 1
        if calls["n"] == 2:
            raise ValueError("KKT factorisation failed")
        return orig(self, prm)
    monkeypatch.setattr(LambdaTube, "_solve", solve)
    d = tmp_path / "run"
    run_experiment(compose_config(_overrides(cache, "lambda_tube", iterations=1)), d, quiet=True)
    meta, summary, iters, steps = _files(d)
    assert meta["status"] == "COMPLETED" and "failure" not in summary
    status = steps[0]["solver_status"]
    assert status[1] == "controller_error_fallback: lambda_tube.step raised ValueError: KKT factorisation failed"
    assert steps[0]["solved"][1] is False and all(s != status[1] for s in status[:1] + status[2:])
    assert np.isfinite(np.asarray(steps[0]["u_thrust"], float)).all()


def _record(margins) -> StepRecord:
    z = np.zeros(2)
    info = StepInfo(theta_lo=np.zeros(1), theta_hi=np.ones(1), theta_hat=np.full(1, 0.5), status="solved")
    return StepRecord(0, 0, 0.0, 0, z, z, np.zeros(1), np.zeros(1), z, np.full(1, 0.5), info, 0.0,
                      np.asarray(margins, float), z)


@pytest.mark.parametrize("margins, violated", [([0.2, 0.1], False), ([0.2, -1e-8], False), ([0.2, -2e-7], True),
                                               ([0.2, np.nan], True), ([np.nan], True), ([-np.inf], True)])
def test_a_nan_margin_is_a_violation(margins, violated):
    cols = StepColumns(("z", "z_dot"), ("thrust",), ("inv_mass",), ("z", "z_dot"))
    assert cols.row("r", _record(margins))["violated"] is violated
