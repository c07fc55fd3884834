"""core/layout.py against the run directory's layout as docs/outputs.md writes it out: the file names, a writer's
temporary `.<name>.<pid>.<8 hex digits>.tmp` and the recording's `.<name>.merged`, what counts as rlc's own at the top
of a run directory and inside steps/, sets/ and .hydra/ ("A run directory is created by rlc or refused"), and the
paths of steps/iter-NNNN.parquet and sets/iter-NNNN.parquet (the mutants the rest of the suite let live:
docs/mutation.md)."""

from pathlib import Path

import pytest
from rlc_cli.core import layout

# docs/outputs.md's tree: every name rlc (or Hydra, for rlc) writes at the top of a run directory
TOP = ("meta.json", "design.json", "steps", "sets", "iterations.parquet", "summary.json", "recording.rrd", ".hydra",
       "rlc.log", ".rlc.lock")


@pytest.mark.parametrize("name", [".meta.json.4242.0a1b2c3d.tmp", ".iter-0003.parquet.17.deadbeef.tmp",
                                  ".recording.rrd.merged", ".x.tmp"])
def test_a_writers_temporary_file_is_temp(name):
    assert layout.is_temp(name)
    assert layout.own_name(name)
    assert layout.own_child("steps", name) and layout.own_child("sets", name)


@pytest.mark.parametrize("name", [
    "meta.json.4242.0a1b2c3d.tmp",  # no leading dot: a user's file
    "recording.rrd.merged",
    ".meta.json",  # a leading dot, no temporary suffix
    ".hydra", ".rlc.lock", ".recording-before-resume.rrd",
    ".x.TMP", ".x.MERGED", ".x.tmpl", ".x.merged.bak", "notes.txt", "", ".",
])
def test_other_names_are_not_temp(name):
    assert not layout.is_temp(name)


@pytest.mark.parametrize("name", TOP + (".recording-before-resume.rrd", ".summary.json.9.00ff00ff.tmp"))
def test_rlc_and_hydra_names_at_the_top_are_own(name):
    assert layout.own_name(name)


@pytest.mark.parametrize("name", ["notes.txt", "config.yaml", "iter-0000.parquet", "runs", "multirun.yaml",
                                  "summary.json.bak", ".meta.json", "RLC.LOG", ""])
def test_anything_else_at_the_top_is_not_own(name):
    assert not layout.own_name(name)


def test_hydra_folder_holds_its_three_files_only():
    for name in ("config.yaml", "hydra.yaml", "overrides.yaml"):
        assert layout.own_child(".hydra", name)
    for name in ("iter-0000.parquet", ".config.yaml.1.abcdef01.tmp", "notes.txt", "multirun.yaml"):
        assert not layout.own_child(".hydra", name)


@pytest.mark.parametrize("folder", ["steps", "sets"])
def test_steps_and_sets_hold_iteration_files(folder):
    for name in ("iter-0000.parquet", "iter-0001.parquet", "iter-0123.parquet", "iter-12345.parquet"):
        assert layout.own_child(folder, name)
    for name in ("config.yaml", "hydra.yaml", "overrides.yaml", "notes.txt", "iter-0000.csv", "iteration.parquet",
                 "x-iter-0000.parquet", "meta.json"):
        assert not layout.own_child(folder, name)


def test_iteration_file_paths():
    assert layout.iter_name(0) == "iter-0000.parquet" and layout.iter_name(12) == "iter-0012.parquet"
    for run_dir in ("runs/a", Path("/tmp/run b")):
        assert layout.step_file(run_dir, 0) == Path(run_dir) / "steps" / "iter-0000.parquet"
        assert layout.step_file(run_dir, 7) == Path(run_dir) / "steps" / "iter-0007.parquet"
        assert layout.set_file(run_dir, 3) == Path(run_dir) / "sets" / "iter-0003.parquet"
        assert layout.set_file(run_dir, 42) == Path(run_dir) / "sets" / "iter-0042.parquet"
    assert isinstance(layout.step_file("r", 1), Path) and isinstance(layout.set_file("r", 1), Path)
