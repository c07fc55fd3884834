"""Named I/O errors, a refused hydra.job.chdir, a resume that keeps its plan, rm inside --root (issue 27: "Named I/O
errors everywhere", "Signals and flags", principle 2; docs/outputs.md, "Output that cannot be written", "rm and
archive change only idle runs", "Resuming a run directory you received").

Every failure here is one line `rlc: cannot ...` (or `rlc: refusing ...`) naming the path and the reason, with exit
code 1 or 2 and no traceback, and nothing is left half-written.

The tests run as root in CI, where a chmod-ed directory is still writable: a read-only directory is then a read-only
bind mount of it (`_read_only`), and where even that is not possible the same failure is made another way (a path
whose parent is a regular file, a file size limit of 0 bytes) instead of being skipped.
"""
import contextlib
import json
import os
import resource
import signal
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app

FAST = ["controller=nominal_mpc", "runner.steps=3", "logging=minimal", "logging.print_summary=false",
        "runner.cache_dir=null"]


def invoke(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "250", **(env or {})})


def _named(r, code: int, *said: str):
    """`r` failed with `code`, printing one `rlc: ` line that holds every `said`, and no traceback."""
    assert r.exit_code == code, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    line = next((ln for ln in r.output.splitlines() if ln.startswith("rlc: cannot") or ln.startswith("rlc: refus")),
                None)
    assert line is not None, r.output
    for s in said:
        assert s in r.output, (s, r.output)


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@contextlib.contextmanager
def _read_only(path: Path):
    """`path` (an existing directory) read-only for this process while the block runs: chmod for a user; for root
    (whom chmod does not stop) a read-only bind mount of it. Skips where neither is possible."""
    if os.geteuid() != 0:
        os.chmod(path, 0o555)
        try:
            yield
        finally:
            os.chmod(path, 0o755)
        return
    bound = subprocess.run(["mount", "--bind", str(path), str(path)], capture_output=True).returncode == 0
    if not bound or subprocess.run(["mount", "-o", "remount,ro,bind", str(path), str(path)],
                                   capture_output=True).returncode != 0:
        if bound:
            subprocess.run(["umount", str(path)], check=True)
        pytest.skip("root without mount: no read-only directory (the file-size-limit case tests the same failure)")
    try:
        yield
    finally:
        subprocess.run(["umount", str(path)], check=True)


@contextlib.contextmanager
def _no_file_may_grow():
    """Every write of a byte to a file fails (EFBIG, "File too large"), as for root on a full or read-only disk:
    RLIMIT_FSIZE of 0 with SIGXFSZ ignored (any user, no mount needed)."""
    old_limit, old_sig = resource.getrlimit(resource.RLIMIT_FSIZE), signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, old_limit[1]))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old_limit)
        signal.signal(signal.SIGXFSZ, old_sig)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One finished run of 2 iterations (copied by each test that changes it)."""
    d = tmp_path_factory.mktemp("finished") / "run"
    r = invoke("run", *FAST, "runner.iterations=2", f"hydra.run.dir={d}")
    assert r.exit_code == 0, r.output
    return d


def _copy(src: Path, dst: Path) -> Path:
    import shutil
    shutil.copytree(src, dst)
    return dst


# ------------------------------------------------------------------------------------------ named I/O errors

@pytest.mark.parametrize("how", ["read_only", "file_size_limit"])
@pytest.mark.parametrize("command", ["tag", "note"])
def test_tag_or_note_on_a_run_that_cannot_be_written_is_named(finished, tmp_path, how, command):
    """`rlc tag` on a read-only run directory was an OSError traceback."""
    d = _copy(finished, tmp_path / "run")
    before = (d / "meta.json").read_bytes()
    args = ["tag", d, "thesis"] if command == "tag" else ["note", d, "seen it"]
    with _read_only(d) if how == "read_only" else _no_file_may_grow():
        r = invoke(*args)
    _named(r, 1, f"rlc: cannot write {d / 'meta.json'}: ",
           "Read-only file system" if how == "read_only" else "File too large")
    assert (d / "meta.json").read_bytes() == before and not list(d.glob(".*.tmp"))


@pytest.mark.parametrize("where", ["FILE", "BELOW_FILE"])
def test_reproduce_into_a_regular_file_is_refused_before_it_runs(proj, where):
    """`rlc reproduce NAME --runs-dir <a regular file>` ran nothing and ended in a NotADirectoryError traceback."""
    (proj / "afile").write_text("mine")
    target = proj / "afile" if where == "FILE" else proj / "afile" / "runs"
    before = _tree(proj)
    r = invoke("reproduce", "raeilc", "--seeds", "1", "--runs-dir", target)
    _named(r, 2, f"rlc: cannot write --runs-dir {target}: ", "not a directory")
    assert _tree(proj) == before and (proj / "afile").read_text() == "mine"


def test_new_into_an_unwritable_dir_or_with_a_too_long_name_is_named(proj):
    """`rlc new ... --dir` below a regular file, into a read-only directory, or with a 300-character name: each was
    a traceback (NotADirectoryError, PermissionError, 'File name too long') after some files were written."""
    (proj / "afile").write_text("mine")
    before = _tree(proj)
    r = invoke("new", "controller", "my_tube", "--dir", proj / "afile" / "pkg")
    _named(r, 2, f"rlc: cannot write {proj / 'afile' / 'pkg'}", "Not a directory")
    long = "a" * 300
    r = invoke("new", "controller", long, "--dir", proj / "pkg")
    _named(r, 2, f"rlc: cannot write {proj / 'pkg' / long}.py: File name too long")
    assert _tree(proj) == before  # nothing written: not even the package directory
    (proj / "ro").mkdir()
    with _read_only(proj / "ro"):
        r = invoke("new", "plant", "pendulum", "--dir", proj / "ro" / "pkg")
    _named(r, 2, f"rlc: cannot write {proj / 'ro' / 'pkg'}", "Read-only file system")
    assert _tree(proj / "ro") == []


def test_list_names_an_undecodable_yaml_of_a_plugin_directory(tmp_path):
    """`rlc list` with a binary file `*.yaml` under RLC_CONFIG_PATH was a UnicodeDecodeError traceback: every other
    option is still listed, the file is named, exit 1."""
    conf = tmp_path / "conf"
    (conf / "controller").mkdir(parents=True)
    (conf / "controller" / "mine.yaml").write_text("description: my controller\n")
    (conf / "controller" / "broken.yaml").write_bytes(b"\xd5\xff\x00\x81binary")
    r = invoke("list", "--plain", env={"RLC_CONFIG_PATH": str(conf)})
    _named(r, 1, f"rlc: cannot read {conf / 'controller' / 'broken.yaml'}: ", "UnicodeDecodeError")
    assert "controller\tmine\tmy controller" in r.stdout and "controller\tlambda_tube" in r.stdout, r.stdout
    assert "controller\tbroken\t(unreadable:" in r.stdout


LAMBDA = ["controller=lambda_tube", "runner.steps=3", "runner.iterations=1", "logging=minimal",
          "logging.print_summary=false"]


def test_a_design_store_or_cache_that_cannot_be_written_is_never_a_traceback(proj, monkeypatch):
    """A design store that cannot be written (a path below a regular file; read-only) with RLC_DESIGN_STORE_RECORD=1:
    the run completes with a warning naming it. A default runs/.cache that cannot be written: `rlc: cannot write
    runner.cache_dir ...` before anything runs (exit 2, no run directory)."""
    from rlc_cli.runner import design
    monkeypatch.setattr(design, "_MEMO", {})  # this process's designs: each run below computes its own
    (proj / "afile").write_text("mine")
    monkeypatch.setenv("RLC_DESIGN_STORE_RECORD", "1")
    monkeypatch.setenv("RLC_DESIGN_STORE", str(proj / "afile" / "store"))
    (proj / "runs" / ".cache").mkdir(parents=True)
    r = invoke("run", *LAMBDA, f"hydra.run.dir={proj / 'a'}")
    assert r.exit_code == 0 and "Traceback" not in r.output, r.output
    assert f"cannot keep the offline design in the design store {proj / 'afile' / 'store'}" in r.output, r.output
    assert json.loads((proj / "a" / "meta.json").read_text())["status"] == "COMPLETED"
    store = proj / "store"
    store.mkdir()
    monkeypatch.setenv("RLC_DESIGN_STORE", str(store))
    import shutil
    shutil.rmtree(proj / "runs" / ".cache")
    (proj / "runs" / ".cache").mkdir()
    with _read_only(store), _read_only(proj / "runs" / ".cache"):
        design._MEMO.clear()
        r = invoke("run", *LAMBDA, f"hydra.run.dir={proj / 'b'}")
        _named(r, 2, "rlc: cannot write runner.cache_dir runs/.cache: Read-only file system")
        assert f"cannot keep the offline design in the design store {store} (Read-only file system)" in r.output
        assert not (proj / "b").exists()
        design._MEMO.clear()
        r = invoke("run", *LAMBDA, "runner.cache_dir=null", f"hydra.run.dir={proj / 'c'}")
        assert r.exit_code == 0 and "Traceback" not in r.output, r.output
    assert json.loads((proj / "c" / "meta.json").read_text())["status"] == "COMPLETED"


# ---------------------------------------------------------------------------------------------- hydra.job.chdir

@pytest.mark.parametrize("value", ["true", "True", "yes"])
def test_hydra_job_chdir_is_refused_before_anything_is_written(proj, value):
    """hydra.job.chdir=true was refused only by the job (the run dir was the cwd), after Hydra wrote .hydra/."""
    before = _tree(proj)
    r = invoke("run", *FAST, f"hydra.job.chdir={value}", f"hydra.run.dir={proj / 'runs' / 'a'}")
    assert r.exit_code == 2 and r.output.startswith("rlc: hydra.job.chdir") and "Traceback" not in r.output, \
        r.output
    assert _tree(proj) == before  # the run dir does not exist: no .hydra/, no rlc.log
    r = invoke("run", *FAST, f"hydra.job.chdir={value}")  # the default (interpolated) run directory
    assert r.exit_code == 2 and r.output.startswith("rlc: hydra.job.chdir"), r.output
    assert _tree(proj) == before
    r = invoke("run", "-m", *FAST, "seed=0,1", f"hydra.job.chdir={value}", f"hydra.sweep.dir={proj / 'sw'}")
    assert r.exit_code == 2 and "rlc: hydra.job.chdir" in r.output, r.output
    assert _tree(proj) == before


# ------------------------------------------------------------------------------------ resume keeps its plan

def _interrupted(finished: Path, d: Path, done: int = 1) -> Path:
    """A copy of `finished` (2 iterations) whose iterations from `done` never finished."""
    _copy(finished, d)
    meta = json.loads((d / "meta.json").read_text())
    meta.update(status="INTERRUPTED", iterations_done=done)
    (d / "meta.json").write_text(json.dumps(meta))
    (d / "summary.json").unlink()
    for it in range(done, 2):
        (d / "steps" / f"iter-{it:04d}.parquet").unlink()
    return d


def _edit_config(d: Path, key: str, value: int) -> None:
    import yaml
    p = d / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(p.read_text())
    section, name = key.split(".")
    cfg[section][name] = value
    p.write_text(yaml.safe_dump(cfg))


def _files(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("key, value, said", [
    ("runner.iterations", 1, "runner.iterations is 1 in .hydra/config.yaml, but the run was started with 2"),
    ("runner.iterations", 4, "runner.iterations is 4 in .hydra/config.yaml, but the run was started with 2"),
    ("runner.steps", 2, "runner.steps is 2 in .hydra/config.yaml, but the run was started with 3"),
])
def test_resume_refuses_a_changed_iteration_or_step_count(finished, tmp_path, key, value, said):
    """A resume after runner.iterations was edited from 2 to 1 in the stored config ended COMPLETED "1/1" with the
    old plan's second step file still in steps/; a changed runner.steps failed only while replaying (meta.json
    FAILED). Now: refused before anything is written, exit 2."""
    # runner.iterations: both iterations on disk, only the summary missing (killed at the very end)
    d = _interrupted(finished, tmp_path / "run", done=1 if key == "runner.steps" else 2)
    _edit_config(d, key, value)
    _resume_refused(d, said)


def _resume_refused(d, said: str) -> None:
    """`rlc resume d` exits 2 with `rlc: cannot resume d: <said>` and writes nothing (no meta.json change, no lock
    file left)."""
    before = _files(d)
    _named(invoke("resume", d), 2, f"rlc: cannot resume {d}: {said}")
    assert _files(d) == before


def _edit_meta(d, change) -> None:
    """meta.json rewritten after `change(meta)` (a run from another version, or edited by hand)."""
    meta = json.loads((d / "meta.json").read_text())
    change(meta)
    (d / "meta.json").write_text(json.dumps(meta))


def test_resume_refuses_more_iterations_on_disk_than_planned(finished, tmp_path):
    """meta.json and config.yaml edited alike (2 -> 1) while two step files are on disk: refused too."""
    d = _interrupted(finished, tmp_path / "run", done=2)
    _edit_config(d, "runner.iterations", 1)
    _edit_meta(d, lambda meta: meta.update(iterations_planned=1))
    _resume_refused(d, "steps/ holds 2 finished iteration(s), more than the 1 runner.iterations")


def test_a_run_from_before_steps_planned_takes_the_steps_of_its_first_iteration(finished, tmp_path):
    d = _interrupted(finished, tmp_path / "run")
    _edit_meta(d, lambda meta: meta.pop("steps_planned"))
    _edit_config(d, "runner.steps", 4)
    _resume_refused(d, "runner.steps is 4 in .hydra/config.yaml, but the run was started with 3")


def test_an_unchanged_resume_still_finishes(finished, tmp_path):
    d = _interrupted(finished, tmp_path / "run")
    r = invoke("resume", d)
    assert r.exit_code == 0, r.output
    meta = json.loads((d / "meta.json").read_text())
    assert meta["status"] == "COMPLETED" and meta["iterations_done"] == 2 == meta["iterations_planned"]


# ---------------------------------------------------------------------------------------------- rm --root

def _fake_run(d: Path) -> Path:
    (d / "steps").mkdir(parents=True)
    (d / "meta.json").write_text(json.dumps({"run_id": "0123456789abcdef", "status": "COMPLETED"}))
    (d / "steps" / "iter-0000.parquet").write_bytes(b"PAR1")
    return d


def test_rm_deletes_only_inside_root(proj):
    """`rlc rm` had no --root: any directory holding a meta.json anywhere was deleted. It now takes only runs inside
    --root (default runs/), like archive."""
    inside, outside = _fake_run(proj / "runs" / "day" / "a"), _fake_run(proj / "elsewhere" / "b")
    before = _tree(proj)
    for args in ([outside], [inside, outside], [outside, "--root", proj / "runs"]):
        r = invoke("rm", *args, "--yes")
        _named(r, 2, f"rlc: refusing to delete {outside}: it is not inside --root")
        assert _tree(proj) == before
    r = invoke("rm", proj / "runs", "--yes", "--root", proj / "runs")
    _named(r, 2, "is --root itself")
    r = invoke("rm", inside, "--yes")  # the default --root: runs/ of the current directory
    assert r.exit_code == 0 and not inside.exists(), r.output
    r = invoke("rm", outside, "--yes", "--root", proj / "elsewhere")
    assert r.exit_code == 0 and not outside.exists(), r.output
    link = proj / "runs" / "link"
    target = _fake_run(proj / "elsewhere" / "c")
    link.symlink_to(target)  # a link inside --root to a run outside it: the link itself is no run directory
    r = invoke("rm", link, "--yes")
    assert r.exit_code == 2 and target.is_dir() and "Traceback" not in r.output, r.output
