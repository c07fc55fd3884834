"""One failure guard for everything the loop calls, readers that take only regular files of bounded depth and size,
and SIGTERM handled as Ctrl-C (issue 27 items 6 and 7, the signals finding; docs/outputs.md, "Guards, readers and
signals").

- A plant that raises, or returns a state or disturbance of the wrong shape, a scenario that raises, and a recorder
  that raises are each a named failed step (`plant_error`, `scenario_error`, `recorder_error`) with summary.json,
  meta.json FAILED, `rlc run` exit 1 and no traceback, exactly like a controller's exception (`controller_error`).
"""
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.plants.quadrotor_altitude import QuadrotorAltitude
from rlc_cli.runner import run_experiment
from rlc_cli.runner.loop import RunFailed
from rlc_cli.runner.recorders import Parquet

ENV = {"COLUMNS": "250"}
STEPS = 3


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], env=ENV)


def _no_traceback(r):
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.output


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


def _overrides(cache, iterations=2, *extra):
    return ["controller=nominal_mpc", f"runner.steps={STEPS}", f"runner.iterations={iterations}", "logging=minimal",
            "logging.print_summary=false", "runner.progress=never", f"runner.cache_dir={cache}", *extra]


def _files(d):
    return json.loads((d / "meta.json").read_text()), json.loads((d / "summary.json").read_text())


def _patch_at(monkeypatch, cls, name, gstep, replace):
    """`cls.name` calls `replace(orig, self, *args)` at its `gstep`-th call (from 0), the original otherwise."""
    orig = getattr(cls, name)
    count = {"n": -1}

    def method(self, *args):
        count["n"] += 1
        return replace(orig, self, *args) if count["n"] == gstep else orig(self, *args)
    monkeypatch.setattr(cls, name, method)


def _raise(exc):
    def replace(orig, self, *args):
        raise exc
    return replace


def _failed_at(d, kind, it, step, message):
    meta, summary = _files(d)
    assert meta["status"] == "FAILED" and meta["failure"]["kind"] == kind, meta
    assert summary["status"] == "FAILED" and summary["failure"]["kind"] == kind
    assert (summary["failure"]["iteration"], summary["failure"]["step"]) == (it, step)
    assert message in summary["failure"]["message"], summary["failure"]
    assert summary["first_breach"]["kind"].startswith(kind)
    iters = pq.read_table(d / "iterations.parquet").to_pydict()
    assert iters["status"][-1] == kind and len(iters["status"]) == it + 1
    last = pq.read_table(d / "steps" / f"iter-{it:04d}.parquet").to_pydict()
    assert last["solver_status"][-1] == kind and len(last["step"]) == step + 1 and last["violated"][-1]
    return meta, summary


# ----------------------------------------------------------------------------------------------- item 6: guards

def test_a_plant_whose_simulate_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, QuadrotorAltitude, "simulate", STEPS + 1, _raise(ValueError("rotor model diverged")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"plant_error at iteration 1 step 1: quadrotor_altitude.simulate raised "
                                        r"ValueError: rotor model diverged"):
        run_experiment(compose_config(_overrides(cache)), d, quiet=True)
    meta, _ = _failed_at(d, "plant_error", 1, 1, "rotor model diverged")
    assert meta["iterations_done"] == 1


@pytest.mark.parametrize("bad, said", [
    (lambda x, w: (x[:1], w), "simulate returned a state of shape (1,), expected (2,)"),
    (lambda x, w: (np.append(x, 0.0), w), "simulate returned a state of shape (3,), expected (2,)"),
    (lambda x, w: (x, w[:1]), "simulate returned a disturbance of shape (1,), expected (2,)"),
    (lambda x, w: x, "simulate returned"),  # not a (state, disturbance) pair
    (lambda x, w: (np.array(["a", "b"]), w), "simulate returned a state that is not numeric"),
])
def test_a_plant_that_returns_the_wrong_shape_is_a_named_failed_step(cache, tmp_path, monkeypatch, bad, said):
    _patch_at(monkeypatch, QuadrotorAltitude, "simulate", 1, lambda orig, self, *a: bad(*orig(self, *a)))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"plant_error at iteration 0 step 1"):
        run_experiment(compose_config(_overrides(cache)), d, quiet=True)
    _failed_at(d, "plant_error", 0, 1, said)


def test_a_plant_whose_theta_true_or_saturate_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, QuadrotorAltitude, "theta_true", 0, _raise(KeyError("mass")))
    with pytest.raises(RunFailed, match=r"plant_error at iteration 0 step 0: quadrotor_altitude.theta_true raised "
                                        r"KeyError"):
        run_experiment(compose_config(_overrides(cache)), tmp_path / "a", quiet=True)
    _failed_at(tmp_path / "a", "plant_error", 0, 0, "theta_true raised KeyError")
    monkeypatch.undo()
    # the loop's call at step 1 (the plant calls saturate in simulate too: step 0 made calls 0 and 1)
    _patch_at(monkeypatch, QuadrotorAltitude, "saturate", 2, lambda orig, self, u: np.zeros(3))
    with pytest.raises(RunFailed, match=r"plant_error at iteration 0 step 1: quadrotor_altitude.saturate returned "
                                        r"an input of shape \(3,\), expected \(1,\)"):
        run_experiment(compose_config(_overrides(cache)), tmp_path / "b", quiet=True)
    _failed_at(tmp_path / "b", "plant_error", 0, 1, "saturate returned")


def test_rlc_run_with_a_raising_plant_exits_1_without_a_traceback(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, QuadrotorAltitude, "simulate", 1, _raise(RuntimeError("boom")))
    d = tmp_path / "run"
    r = invoke("run", *_overrides(cache, 1), "logging.print_summary=true", f"hydra.run.dir={d}")
    _no_traceback(r)
    assert r.exit_code == 1, r.output
    assert "rlc: run FAILED: plant_error at iteration 0 step 1: quadrotor_altitude.simulate raised RuntimeError: " \
           "boom" in r.stderr, r.stderr
    assert (d / "summary.json").is_file() and _files(d)[0]["status"] == "FAILED"


def test_a_scenario_that_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch):
    from rlc_cli.scenarios.base import Scenario
    _patch_at(monkeypatch, Scenario, "events", 1, _raise(ZeroDivisionError("division by zero")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"scenario_error at iteration 0 step 1: mass_drop.events raised "
                                        r"ZeroDivisionError: division by zero"):
        run_experiment(compose_config(_overrides(cache, 2, "logging.rerun=true")), d, quiet=True)
    _failed_at(d, "scenario_error", 0, 1, "ZeroDivisionError")
    assert (d / "recording.rrd").is_file()


@pytest.mark.parametrize("method, it, step", [("step", 0, 1), ("iteration", 0, STEPS - 1)])
def test_a_recorder_that_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch, method, it, step):
    from rlc_cli.runner.recorders import Recording
    _patch_at(monkeypatch, Recording, method, 1 if method == "step" else 0, _raise(TypeError("bad entity")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=rf"recorder_error at iteration {it} step {step}: Recording.{method} raised "
                                        r"TypeError: bad entity"):
        run_experiment(compose_config(_overrides(cache, 2, "logging.rerun=true")), d, quiet=True)
    _failed_at(d, "recorder_error", it, step, "bad entity")


def test_the_parquet_recorder_failing_still_leaves_summary_json(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, Parquet, "iteration", 1, _raise(ValueError("schema mismatch")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"recorder_error at iteration 1 step 2: Parquet.iteration raised ValueError"):
        run_experiment(compose_config(_overrides(cache)), d, quiet=True)
    meta, summary = _files(d)
    assert meta["status"] == "FAILED" and summary["failure"]["kind"] == "recorder_error"
    assert summary["failure"]["iteration"] == 1

