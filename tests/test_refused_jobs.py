"""A sweep's refused jobs are results (docs/outputs.md, "REFUSED"): a job that the pre-check refuses for a measured
reason (`config.Refused`: an infeasible offline design, X0's vertices in 12 dimensions) is recorded as a REFUSED run
with its reason, the other jobs fly, and `ls`, `compare` and the closing table name it. A bad value still stops the
sweep before any job, and a sweep whose every job is refused exits 2."""
import json
import os

from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.config import REFUSED_ENV

BASE = ["controller=homothetic_tube", "runner.steps=3", "logging.rerun=false"]
WHY = "homothetic_tube needs the vertices of X0"  # the thesis' finding on the 12-state model (measured counts)


def _sweep(tmp_path, *args):
    out = tmp_path / "sweep"
    r = CliRunner().invoke(app, ["run", "-m", *BASE, *args, f"runner.cache_dir={tmp_path / 'cache'}",
                                 f"hydra.sweep.dir={out}"])
    return r, out


def test_a_refused_job_is_recorded_and_the_others_fly(tmp_path):
    r, out = _sweep(tmp_path, "plant=quadrotor,quadrotor_altitude")
    text = " ".join(r.output.split())
    assert r.exit_code == 0, r.output
    assert "refused, recorded as a REFUSED job" in text and WHY in text
    assert "rlc: 2 jobs valid (1 of them refused, recorded as REFUSED)" in text
    assert REFUSED_ENV not in os.environ  # the list is the sweep's own: a later sweep starts without it
    (ref,) = [d for d in out.iterdir() if d.name.startswith("0_")]
    (flown,) = [d for d in out.iterdir() if d.name.startswith("1_")]
    meta = json.loads((ref / "meta.json").read_text())
    assert meta["status"] == "REFUSED" and WHY in meta["refused"] and meta["error"].startswith("refused: ")
    assert meta["controller"] == "homothetic_tube" and meta["plant"] == "quadrotor" and meta["mode"] == "MULTIRUN"
    assert sorted(p.name for p in ref.iterdir()) == [".hydra", "meta.json", "rlc.log"]  # nothing flown or cached
    assert json.loads((flown / "meta.json").read_text())["status"] == "COMPLETED"
    assert json.loads((flown / "summary.json").read_text())["steps"] == 3
    # the closing table names it
    assert "REFUSED: homothetic_tube on mass_drop: controller: homothetic_tube needs the vertices" in text
    ls = CliRunner().invoke(app, ["ls", str(out), "--plain", "--status", "REFUSED"])
    assert ls.exit_code == 0 and [ln.split("\t")[1] for ln in ls.output.strip().splitlines()[1:]] == ["REFUSED"]
    assert "needs the vertices of X0" in ls.output
    cmp_ = CliRunner().invoke(app, ["compare", str(out), "--format", "csv"])
    assert cmp_.exit_code == 0, cmp_.output
    assert "refused: homothetic_tube on quadrotor/mass_drop (1 job, no run)" in " ".join(cmp_.output.split())
    rows = [ln for ln in cmp_.output.splitlines() if ln.startswith("quadrotor_altitude,")]
    assert len(rows) == 1 and rows[0].split(",")[3] == "1"  # one group, one (flown) run


def test_a_sweep_whose_every_job_is_refused_exits_2_and_writes_nothing(tmp_path):
    r, out = _sweep(tmp_path, "plant=quadrotor", "seed=0,1")
    assert r.exit_code == 2, r.output
    assert "every job of the sweep is refused" in r.output and WHY in " ".join(r.output.split())
    assert not out.exists()


def test_a_bad_value_in_a_sweep_still_stops_it_before_any_job(tmp_path):
    r, out = _sweep(tmp_path, "plant=quadrotor,quadrotor_altitude", "controller.horizon=0,5")
    assert r.exit_code == 2 and "controller.horizon" in r.output, r.output
    assert not out.exists()
