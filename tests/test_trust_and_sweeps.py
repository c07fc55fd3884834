"""Issue 27 items 3 and 5 (docs/outputs.md, "Resume trusts only the installation; a sweep is checked whole").

Resume: what a received run may name (a `_target_`, an import path read through `load_target` such as `plant.F`, a
`hydra.searchpath`, a `runner.cache_dir` outside the run) is decided from this installation's conf/ and registry
alone, wherever the run writes it (config.yaml, overrides.yaml, hydra.yaml); the same value in both of the run's
files no longer vouches for itself. Each refusal: exit 2, nothing imported, no file of the run changed.

Sweeps: every job is checked before the first flies: every value of every axis (also past 4096 combinations),
job directories distinct and inside the sweep directory, hydra.launcher.n_jobs >= 1, the progress total the
product's size, and after Ctrl-C no further job is launched.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from rlc_cli.cli import resume
from rlc_cli.cli import app

ENV = {"COLUMNS": "250"}
SMALL = ["runner.steps=2", "logging=minimal", "logging.rerun=false", "logging.print_summary=false",
         "controller=nominal_mpc"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], env=ENV)


def _no_traceback(r):
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.output


def _snapshot(d: Path) -> dict:
    return {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}


# ------------------------------------------------------------------------------------- resume trusts the install
@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A finished run of 2 iterations x 2 steps without a cache (nothing outside the run)."""
    d = tmp_path_factory.mktemp("src") / "run"
    r = invoke("run", *SMALL, "runner.iterations=2", "runner.cache_dir=null", f"hydra.run.dir={d}")
    assert r.exit_code == 0, r.output
    return d


def _interrupt(d: Path) -> Path:
    """`d` as if it had stopped after iteration 0: resume has an iteration to fly."""
    (d / "steps" / "iter-0001.parquet").unlink()
    (d / "summary.json").unlink()
    meta = {**json.loads((d / "meta.json").read_text()), "status": "FAILED", "iterations_done": 1}
    (d / "meta.json").write_text(json.dumps(meta))
    return d


def _evil_module(tmp_path: Path, monkeypatch) -> Path:
    """A module `evil_target` on sys.path (a class Plant, a function F) that leaves the returned file when
    imported."""
    marker, pkg = tmp_path / "imported", tmp_path / "pkg"
    pkg.mkdir()
    code = f"open({str(marker)!r}, 'w').write('imported')\nclass Plant:\n    pass\n\ndef F(x, u):\n    return x\n"
    (pkg / "evil_target.py").write_text(code)
    monkeypatch.syspath_prepend(str(pkg))
    monkeypatch.delitem(sys.modules, "evil_target", raising=False)
    return marker


@pytest.fixture
def received(source, tmp_path, monkeypatch):
    """(a received copy of `source`, interrupted after iteration 0; the marker file `evil_target` leaves)."""
    return _interrupt(Path(shutil.copytree(source, tmp_path / "received"))), _evil_module(tmp_path, monkeypatch)


def _edit(d: Path, name: str, fn) -> None:
    p = d / ".hydra" / name
    data = yaml.safe_load(p.read_text())
    data = fn(data) or data
    p.write_text(yaml.safe_dump(data))


def _refused(d: Path, marker: Path, *expect: str):
    before = _snapshot(d)
    r = invoke("resume", d)
    _no_traceback(r)
    assert r.exit_code == 2, r.output
    assert "--trust-config" in r.output, r.output
    for e in expect:
        assert e in r.output, r.output
    assert not marker.exists(), "the received run's module was imported"
    assert _snapshot(d) == before  # nothing written
    return r


def test_a_target_in_both_config_and_overrides_is_refused(received):
    """The finding: `+plant._target_=...` in config.yaml and in overrides.yaml made the check compose the same
    target and let it through."""
    d, marker = received
    _edit(d, "config.yaml", lambda c: c["plant"].update({"_target_": "evil_target.Plant"}))
    _edit(d, "overrides.yaml", lambda o: o + ["+plant._target_=evil_target.Plant"])
    _refused(d, marker, "plant._target_ = 'evil_target.Plant' (this installation: '<absent>'), in "
             ".hydra/config.yaml", "in .hydra/overrides.yaml")


def test_a_target_only_in_hydra_yaml_overrides_is_refused(received):
    d, marker = received
    _edit(d, "hydra.yaml", lambda h: h["hydra"]["overrides"]["task"].append("+controller._target_=evil_target.C"))
    _refused(d, marker, "controller._target_ = 'evil_target.C'", "hydra.yaml (hydra.overrides.task)")


def test_a_searchpath_in_overrides_is_refused(received, tmp_path):
    d, marker = received
    _edit(d, "overrides.yaml", lambda o: o + ["hydra.searchpath=[pkg://evil_target]"])
    _refused(d, marker, "hydra.searchpath = 'pkg://evil_target'", "in .hydra/overrides.yaml")


def test_a_searchpath_in_hydra_yaml_is_refused(received, tmp_path):
    d, marker = received
    elsewhere = tmp_path / "their_conf"
    _edit(d, "hydra.yaml", lambda h: h["hydra"].update({"searchpath": [f"file://{elsewhere}"]}))
    _refused(d, marker, f"hydra.searchpath = 'file://{elsewhere}'", "in .hydra/hydra.yaml")


def test_a_cache_dir_outside_the_run_in_both_files_is_refused(received, tmp_path):
    d, marker = received
    elsewhere = tmp_path / "elsewhere" / "cache"
    _edit(d, "config.yaml", lambda c: c["runner"].update({"cache_dir": str(elsewhere)}))
    _edit(d, "overrides.yaml", lambda o: o + [f"runner.cache_dir={elsewhere}"])
    _refused(d, marker, f"runner.cache_dir = {str(elsewhere)!r}", "in .hydra/overrides.yaml")
    assert not elsewhere.parent.exists()


def test_a_cache_dir_inside_the_run_resumes(received):
    d, _ = received
    _edit(d, "config.yaml", lambda c: c["runner"].update({"cache_dir": str(d / "cache")}))
    _edit(d, "overrides.yaml", lambda o: o + [f"runner.cache_dir={d / 'cache'}"])
    r = invoke("resume", d)
    assert r.exit_code == 0, r.output
    assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED"


def test_control_affine_import_paths_are_checked(received):
    """`plant=control_affine` reads plant.F and plant.G through load_target: a path the installation does not name
    is refused before the config is validated (which imports it); the installed ones pass."""
    from rlc_cli.compose import compose_data, hydra_context
    d, marker = received
    with hydra_context():
        plant = compose_data(["plant=control_affine"])["plant"]
    _edit(d, "config.yaml", lambda c: c.update(plant={**plant, "F": "evil_target.F"}))
    _edit(d, "overrides.yaml", lambda o: ["plant=control_affine", "plant.F=evil_target.F"])
    _refused(d, marker, "plant.F = 'evil_target.F' (this installation: 'rlc_cli.plants.examples.brake_F'), in "
             ".hydra/config.yaml", "in .hydra/overrides.yaml")
    _edit(d, "config.yaml", lambda c: c.update(plant={**plant, "G": "evil_target:F"}))
    _edit(d, "overrides.yaml", lambda o: ["plant=control_affine"])
    _refused(d, marker, "plant.G = 'evil_target:F'")
    assert resume._untrusted_config(d, {"plant": plant}, ["plant=control_affine"]) == []  # the installed F and G pass


def test_an_unchanged_received_run_resumes(received):
    d, marker = received
    r = invoke("resume", d)
    assert r.exit_code == 0, r.output
    assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED" and not marker.exists()


def test_trust_config_resumes_what_the_installation_does_not_name(received):
    d, marker = received
    _edit(d, "hydra.yaml", lambda h: h["hydra"].update({"searchpath": ["file:///nowhere"]}))
    _refused(d, marker, "hydra.searchpath = 'file:///nowhere'")
    r = invoke("resume", d, "--trust-config")
    assert r.exit_code == 0, r.output
    assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED"


# ------------------------------------------------------------------------------------- a sweep is checked whole
@pytest.fixture
def launches(monkeypatch, tmp_path):
    """Hydra's entry replaced by a recorder (nothing flies: a sweep the check passes records a launch), and the
    progress watcher's total recorded; the working directory is a fresh folder."""
    import rlc_cli.runner
    import rlc_cli.runner.progress
    monkeypatch.chdir(tmp_path)
    seen: dict = {"launched": 0, "totals": []}

    def entry():
        seen["launched"] += 1

    class Watch:
        def __init__(self, sweep_dir, total, *a, **k):
            seen["totals"].append(total)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False
    monkeypatch.setattr(rlc_cli.runner, "hydra_entry", entry)
    monkeypatch.setattr(rlc_cli.runner.progress, "SweepProgress", Watch)
    return seen


def _sweep(tmp_path, *args):
    sweep = tmp_path / "sweep"
    r = invoke("run", "-m", *SMALL, "runner.cache_dir=null", f"hydra.sweep.dir={sweep}", *args)
    _no_traceback(r)
    return r, sweep


def test_every_value_of_a_large_sweep_is_checked_before_any_job(launches, tmp_path):
    """The finding: only the first 4096 combinations were checked, so horizon=0 (after 4096 seeds of horizon=5)
    flew jobs unchecked."""
    r, sweep = _sweep(tmp_path, "controller.horizon=5,0", "seed=range(0,4096)")
    assert r.exit_code == 2, r.output
    assert "controller.horizon: Input should be greater than or equal to 1 (got 0)" in r.output, r.output
    assert launches["launched"] == 0 and not sweep.exists()


def test_the_progress_total_is_the_products_size(launches, tmp_path):
    r, _ = _sweep(tmp_path, "controller.horizon=5,6", "seed=range(0,4100)")
    assert r.exit_code == 0, r.output
    assert "rlc: checking 8200 jobs before any runs" in r.output and "rlc: 8200 jobs valid" in r.output, r.output
    assert launches["launched"] == 1 and launches["totals"] == [8200]


@pytest.mark.parametrize("subdir,why", [("same", "jobs 0 and 1 would share the directory 'same'"),
                                        (".", "job 0 (") , ("../../x", "would write '../../x', which is not a "
                                                            "directory inside the sweep directory"),
                                        ("/tmp/elsewhere", "which is not a directory inside"),
                                        ("s${seed}", "jobs 0 and 1 would share the directory 's0'")])
def test_job_directories_must_be_distinct_and_inside_the_sweep(launches, tmp_path, subdir, why):
    r, sweep = _sweep(tmp_path, "seed=0,1", "controller.horizon=5,6", f"hydra.sweep.subdir={subdir}")
    assert r.exit_code == 2, r.output
    assert "hydra.sweep.subdir: " in r.output and why in r.output, r.output
    assert launches["launched"] == 0 and not sweep.exists()


def test_distinct_job_directories_pass(launches, tmp_path):
    for subdir in ("s${hydra.job.num}", "s${seed}_${controller.horizon}", "a/${hydra.job.override_dirname}"):
        r, _ = _sweep(tmp_path, "seed=0,1", "controller.horizon=5,6", f"hydra.sweep.subdir={subdir}")
        assert r.exit_code == 0, (subdir, r.output)
    assert launches["launched"] == 3


def test_launcher_n_jobs_is_checked_before_anything_is_written(launches, tmp_path):
    r, sweep = _sweep(tmp_path, "seed=0,1", "hydra/launcher=joblib", "hydra.launcher.n_jobs=0")
    assert r.exit_code == 2 and "hydra.launcher.n_jobs: must be an integer >= 1" in r.output, r.output
    assert launches["launched"] == 0 and not sweep.exists()
    r, _ = _sweep(tmp_path, "seed=0,1", "hydra/launcher=joblib", "hydra.launcher.n_jobs=-1")  # joblib: all CPUs
    assert r.exit_code == 0, r.output
    assert launches["launched"] == 1


def test_after_ctrl_c_no_further_job_is_launched(tmp_path, monkeypatch):
    """A SIGINT that something inside the job catches (a solver's own handler, a broad except) used to let the
    launcher start the next job; the sweep's stop mark makes the launcher start none."""
    import os
    import signal

    from rlc_cli.runner import task
    monkeypatch.chdir(tmp_path)
    calls = []

    def swallowing(rc, run_dir, hmeta, built=None):
        calls.append(run_dir)
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        except KeyboardInterrupt:
            pass
        return {"total_cost": 0.0, "status": "COMPLETED"}
    monkeypatch.setattr(task, "run_experiment", swallowing)
    r, sweep = _sweep(tmp_path, "seed=0,1,2")
    assert len(calls) == 1, calls
    assert r.exit_code == 130, r.output
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir()) == [Path(calls[0]).name]


def test_a_queued_joblib_job_starts_nothing_after_the_stop(tmp_path, monkeypatch):
    from rlc_cli.runner import task
    ran = []
    monkeypatch.setattr(task, "_EXECUTE_JOB", lambda *a, **k: ran.append(a))
    stop = tmp_path / "interrupted"
    monkeypatch.setenv(task.STOP_ENV, str(stop))
    task.guarded_execute_job(0)
    assert ran == [(0,)]
    task.request_stop()
    assert stop.exists() and task.guarded_execute_job(1) is not None and ran == [(0,)]
