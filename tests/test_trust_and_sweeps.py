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

from rlc_cli import cli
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
    assert cli._untrusted_config(d, {"plant": plant}, ["plant=control_affine"]) == []  # the installed F and G pass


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
