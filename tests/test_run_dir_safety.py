"""One run per directory, a locked run dir, unsafe and unwritable output as named failures (docs/outputs.md:
"One run per directory" and "Output that cannot be written")."""
import errno
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.runner import run_experiment
from rlc_cli.runner.rundir import RunDir, RunDirError, RunDirReused, RunDirUnwritable

FAST = ["controller=nominal_mpc", "runner.steps=3", "logging=minimal", "logging.print_summary=false",
        "runner.cache_dir=null"]


def invoke(*args):
    return CliRunner().invoke(app, list(args))


def _meta(d: Path) -> dict:
    return json.loads((d / "meta.json").read_text())


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _temp_files(root: Path) -> list[str]:
    return [str(p) for p in root.rglob("*.tmp")]


def test_reuse_is_refused_overwrite_replaces_and_resume_finishes(proj):
    d = proj / "runs" / "a"
    r = invoke("run", *FAST, "runner.iterations=2", f"hydra.run.dir={d}")
    assert r.exit_code == 0, r.output
    first = _meta(d)
    before = {p: p.stat().st_mtime_ns for p in d.rglob("*") if p.is_file()}
    assert not (d / RunDir.LOCK).exists()  # the lock lives as long as the run

    # a second run into the finished run's directory: refused before anything is written (Hydra's .hydra included)
    r = invoke("run", *FAST, "runner.iterations=1", "seed=5", f"hydra.run.dir={d}")
    assert r.exit_code == 2, r.output
    assert "already holds a run (status COMPLETED" in r.output and "runner.overwrite=true" in r.output
    assert "Traceback" not in r.output
    assert {p: p.stat().st_mtime_ns for p in d.rglob("*") if p.is_file()} == before
    # the job itself refuses too (a directory the command line could not name, e.g. from a launcher)
    with pytest.raises(RunDirReused, match="already holds a run"):
        run_experiment(compose_config([*FAST, "seed=5"]), d, quiet=True)
    assert _meta(d) == first

    # a failed run is a run as well; `rlc resume` is the way to finish it
    (d / "steps" / "iter-0001.parquet").unlink()
    (d / "summary.json").unlink()
    (d / "meta.json").write_text(json.dumps({**first, "status": "FAILED", "iterations_done": 1}))
    r = invoke("run", *FAST, "runner.iterations=2", f"hydra.run.dir={d}")
    assert r.exit_code == 2 and "status FAILED" in r.output, r.output
    r = invoke("resume", str(d))
    assert r.exit_code == 0, r.output
    resumed = _meta(d)
    assert resumed["status"] == "COMPLETED" and resumed["run_id"] == first["run_id"] and resumed["resumed"]
    assert sorted(p.name for p in (d / "steps").iterdir()) == ["iter-0000.parquet", "iter-0001.parquet"]
    assert not (d / RunDir.LOCK).exists()

    # runner.overwrite=true clears the old run first: no iteration of the old run stays beside the new one; a
    # stale lock left by a killed writer (its pid is gone) is taken over
    (d / RunDir.LOCK).write_text(f"999999999@{socket.gethostname()}\n")
    (d / ".iter-0007.parquet.1.ab.tmp").write_text("")
    r = invoke("run", *FAST, "runner.iterations=1", "seed=5", "runner.overwrite=true", f"hydra.run.dir={d}")
    assert r.exit_code == 0, r.output
    new = _meta(d)
    assert new["status"] == "COMPLETED" and new["run_id"] != first["run_id"] and new["seed"] == 5
    assert "resumed" not in new
    assert sorted(p.name for p in (d / "steps").iterdir()) == ["iter-0000.parquet"]
    assert json.loads((d / "summary.json").read_text())["iterations"] == 1
    assert pq.read_table(d / "iterations.parquet").num_rows == 1
    assert not _temp_files(d) and not (d / RunDir.LOCK).exists()


def test_hydra_files_alone_are_not_a_run(tmp_path):
    """Hydra writes .hydra/ (and its log) into the run dir before the job starts: they do not count as a run."""
    d = tmp_path / "run"
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "config.yaml").write_text("{}")
    (d / "rlc.log").write_text("")
    run_experiment(compose_config(FAST), d, quiet=True)
    assert _meta(d)["status"] == "COMPLETED" and (d / ".hydra" / "config.yaml").read_text() == "{}"


_WAITING_RUN = """
import sys
from rlc_cli.cli import app
sys.stdin.readline()  # imported; go
app(sys.argv[1:])
"""


def test_two_processes_writing_one_run_dir(proj):
    """Two real `rlc run` processes into one directory: the second is refused naming the first (pid@host) while the
    first runs, and the first's run is intact."""
    d = proj / "shared"
    args = ["run", "controller=nominal_mpc", "runner.steps=1000", "logging=minimal", "logging.print_summary=false",
            f"hydra.run.dir={d}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    a = subprocess.Popen([sys.executable, "-c", _WAITING_RUN, *args], cwd=proj, env=env, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    b = subprocess.Popen([sys.executable, "-c", _WAITING_RUN, *args], cwd=proj, env=env, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        a.stdin.write("\n")
        a.stdin.flush()
        deadline = time.time() + 120
        while time.time() < deadline:  # A is in its run: locked and meta.json RUNNING
            try:
                if _meta(d)["status"] == "RUNNING":
                    break
            except (OSError, ValueError, KeyError):
                pass
            assert a.poll() is None, a.communicate()
            time.sleep(0.005)
        else:
            pytest.fail("A never started its run")
        os.kill(a.pid, signal.SIGSTOP)  # A stays a live writer until B has tried
        try:
            assert (d / RunDir.LOCK).read_text().strip() == f"{a.pid}@{socket.gethostname()}"
            r = invoke("resume", str(d))  # resume of a live run is refused too
            assert r.exit_code == 2 and f"pid {a.pid}" in r.output, r.output
            b_out, b_err = b.communicate("\n", timeout=120)
        finally:
            os.kill(a.pid, signal.SIGCONT)
        a_out, a_err = a.communicate(timeout=120)
    finally:
        for p in (a, b):
            if p.poll() is None:
                p.kill()
    assert b.returncode == 2, b_err
    assert f"in use by another writer (held by pid {a.pid}@{socket.gethostname()}" in b_err
    assert "Traceback" not in b_err
    assert a.returncode == 0, a_err
    meta = _meta(d)
    assert meta["status"] == "COMPLETED" and meta["pid"] == a.pid
    assert pq.read_table(d / "steps" / "iter-0000.parquet").num_rows == 1000
    assert not (d / RunDir.LOCK).exists() and not _temp_files(d)


def test_temp_files_are_unique_per_writer(tmp_path, monkeypatch):
    """Every temp file of a run (JSON and parquet) carries the writer's pid and a random part."""
    renamed = []
    real = os.replace

    def spy(src, dst):
        renamed.append(Path(src).name)
        return real(src, dst)
    monkeypatch.setattr(os, "replace", spy)
    run_experiment(compose_config([*FAST, "runner.iterations=2"]), tmp_path / "run", quiet=True)
    temps = [n for n in renamed if n.endswith(".tmp")]
    assert {n.split(".")[1] for n in temps} >= {"meta", "iter-0000", "iter-0001", "iterations", "summary"}
    assert all(f".{os.getpid()}." in n for n in temps), temps
    assert len(set(temps)) == len(temps)


@pytest.mark.parametrize("value, reason", [
    ("", "empty or '.'"), (".", "empty or '.'"), ("${oc.env:RLC_TEST_UNSET_DIR,''}", "empty or '.'"),
    ("HOME", "the home directory"), ("CWD", "the current directory"), ("FILE", "an existing file"),
    ("LONG", "File name too long")])
def test_unsafe_or_impossible_run_dir_is_refused_and_nothing_written(proj, monkeypatch, value, reason):
    (proj / "afile").write_text("x")
    (proj / "home").mkdir()
    monkeypatch.setenv("HOME", str(proj / "home"))  # a broken check must not write a run into the real home
    value = {"HOME": str(proj / "home"), "CWD": str(proj), "FILE": "afile", "LONG": "runs/" + "a" * 300}.get(value,
                                                                                                           value)
    before = _tree(proj)
    r = invoke("run", *FAST, f"hydra.run.dir={value}")
    assert r.exit_code == 2, r.output
    assert reason in r.output and r.output.startswith("rlc: ") and "Traceback" not in r.output
    assert _tree(proj) == before
    assert (proj / "afile").read_text() == "x"


def _read_only_dir(path: Path):
    """A directory this process cannot write: chmod, or (as root, where chmod does not stop writes) a read-only
    tmpfs mounted on it. Returns the unmount callback, or skips."""
    path.mkdir()
    os.chmod(path, 0o555)
    if not os.access(path, os.W_OK):
        return lambda: os.chmod(path, 0o755)
    os.chmod(path, 0o755)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(path)],
                      capture_output=True).returncode != 0:
        pytest.skip("root without mount: no read-only directory to test with")
    return lambda: subprocess.run(["umount", "-l", str(path)], check=True)


def test_read_only_output_and_cache_dir_are_named_failures(proj):
    ro = proj / "ro"
    undo = _read_only_dir(ro)
    try:
        r = invoke("run", *FAST, f"hydra.run.dir={ro / 'run'}")
        assert r.exit_code == 2, r.output
        assert f"rlc: cannot write run directory {ro / 'run'}: " in r.output and "Traceback" not in r.output
        # the default (interpolated) run directory under a read-only working directory
        os.chdir(ro)
        r = invoke("run", *FAST)
        assert r.exit_code == 2 and "rlc: cannot write run directory runs/" in r.output, r.output
        os.chdir(proj)
        # an offline design that cannot be cached (lambda_tube designs its tube before running)
        r = invoke("run", "controller=lambda_tube", "runner.steps=3", "logging=minimal",
                   "logging.print_summary=false", f"runner.cache_dir={ro / 'cache'}", f"hydra.run.dir={proj / 'r'}")
        assert r.exit_code == 2, r.output
        assert f"rlc: cannot write runner.cache_dir {ro / 'cache'}" in r.output and "Traceback" not in r.output
        assert not (proj / "r").exists()
    finally:
        os.chdir(proj)
        undo()


class _FileSizeLimitAt(list):
    """A run's trace (every logged row is appended) that, when iteration `at` starts, caps the size of any file this
    process writes (RLIMIT_FSIZE; SIGXFSZ ignored, so writes past it fail with EFBIG as on a full disk)."""

    def __init__(self, at: int, limit: int):
        super().__init__()
        self.at, self.limit = at, limit

    def append(self, row):
        if row["iteration"] == self.at and row["step"] == 0:
            resource.setrlimit(resource.RLIMIT_FSIZE, (self.limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
        super().append(row)


@pytest.fixture
def file_size_limit():
    """Restores the file size limit after the test (SIGXFSZ ignored meanwhile); yields the original limits."""
    old_lim, old_sig = resource.getrlimit(resource.RLIMIT_FSIZE), signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    yield old_lim
    resource.setrlimit(resource.RLIMIT_FSIZE, old_lim)
    signal.signal(signal.SIGXFSZ, old_sig)


def test_full_output_mid_run_fails_named_keeps_finished_iterations(tmp_path, file_size_limit):
    """A write that fails in iteration 1 (file size limit: meta.json still fits, a step file does not): FAILED with
    the reason, iteration 0 intact, no temp file, no iteration 1, the lock released."""
    d = tmp_path / "run"
    trace = _FileSizeLimitAt(1, 4096)
    try:
        with pytest.raises(RunDirUnwritable) as ei:
            run_experiment(compose_config([*FAST, "runner.steps=20", "runner.iterations=3"]), d, quiet=True,
                           trace=trace)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, file_size_limit)
    assert ei.value.code == 1 and str(ei.value).startswith(f"cannot write run directory {d}: ")
    assert "File too large" in str(ei.value)
    meta = _meta(d)
    assert meta["status"] == "FAILED" and "File too large" in meta["error"] and meta["iterations_done"] == 1
    assert "traceback" not in meta
    assert sorted(p.name for p in (d / "steps").iterdir()) == ["iter-0000.parquet"]
    t = pq.read_table(d / "steps" / "iter-0000.parquet")
    assert t.num_rows == 20 and set(t.column("iteration").to_pylist()) == {0}
    assert not _temp_files(d) and not (d / RunDir.LOCK).exists()
    kept = (d / "steps" / "iter-0000.parquet").read_bytes()
    # with room again, `rlc resume`'s path finishes it: iteration 0 replayed (and checked), 1 and 2 run
    rc = compose_config([*FAST, "runner.steps=20", "runner.iterations=3"])
    run_experiment(rc, d, quiet=True, resume=True)
    assert _meta(d)["status"] == "COMPLETED" and _meta(d)["resumed"][0]["previous_status"] == "FAILED"
    assert pq.read_table(d / "iterations.parquet").num_rows == 3
    assert (d / "steps" / "iter-0000.parquet").read_bytes() == kept  # replayed, not rewritten


def test_full_output_through_the_cli_is_one_line_exit_1(proj, file_size_limit):
    """`rlc run` with every file capped at 8000 bytes: Hydra's files and meta.json fit, the step file does not."""
    d = proj / "run"
    resource.setrlimit(resource.RLIMIT_FSIZE, (8000, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
    try:
        r = invoke("run", *FAST, f"hydra.run.dir={d}")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, file_size_limit)
    assert r.exit_code == 1, r.output
    assert f"rlc: cannot write run directory {d}: " in r.output and "File too large" in r.output
    assert "Traceback" not in r.output
    assert _meta(d)["status"] == "FAILED"
    assert not _temp_files(d) and not list((d / "steps").iterdir())


def _tmpfs(path: Path, size: str):
    path.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                                           capture_output=True).returncode != 0:
        pytest.skip("no tmpfs can be mounted here")
    return lambda: subprocess.run(["umount", "-l", str(path)], check=True)


class _FillAt(list):
    """A trace that fills the disk holding `path` when iteration `at` starts, leaving `room` bytes."""

    def __init__(self, at: int, path: Path, room: int):
        super().__init__()
        self.at, self.path, self.room = at, path, room

    def append(self, row):
        if row["iteration"] == self.at and row["step"] == 0:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT)
            try:
                while True:
                    os.write(fd, b"\0" * 4096)
            except OSError as e:
                assert e.errno == errno.ENOSPC
            finally:
                os.close(fd)
            os.truncate(self.path, os.path.getsize(self.path) - self.room)
        super().append(row)


def test_full_disk_on_a_small_tmpfs(tmp_path):
    """A real ENOSPC (a 1 MiB tmpfs filled in iteration 1, 8 KiB left: meta.json fits, a step file does not)."""
    mnt = tmp_path / "disk"
    undo = _tmpfs(mnt, "1m")
    try:
        d = mnt / "run"
        trace = _FillAt(1, mnt / "filler", 8192)
        with pytest.raises(RunDirUnwritable) as ei:
            run_experiment(compose_config([*FAST, "runner.steps=20", "runner.iterations=3"]), d, quiet=True,
                           trace=trace)
        assert ei.value.code == 1 and "No space left on device" in str(ei.value)
        meta = _meta(d)
        assert meta["status"] == "FAILED" and "No space left" in meta["error"]
        assert sorted(p.name for p in (d / "steps").iterdir()) == ["iter-0000.parquet"]
        assert pq.read_table(d / "steps" / "iter-0000.parquet").num_rows == 20
        assert not _temp_files(d)
    finally:
        undo()


def test_without_flock_the_pid_in_the_lock_file_decides(tmp_path, monkeypatch):
    """A filesystem without flock (ENOLCK): a lock naming a live process of this host is respected, one naming a
    dead process is taken over."""
    import fcntl

    from rlc_cli.runner.rundir import RunDirLocked, RunLock

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")
    monkeypatch.setattr(fcntl, "flock", no_flock)
    rd = RunDir(tmp_path / "run")
    rd.path.mkdir()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        rd.lock.write_text(f"{live.pid}@{socket.gethostname()}\n")
        with pytest.raises(RunDirLocked, match=f"held by pid {live.pid}@"):
            RunLock.acquire(rd)
    finally:
        live.kill()
        live.wait()
    lock = RunLock.acquire(rd)  # the same pid, now dead
    assert rd.lock.read_text().strip() == f"{os.getpid()}@{socket.gethostname()}"
    lock.release()
    assert not rd.lock.exists()


def test_recording_that_cannot_be_written_is_a_named_failure(tmp_path, file_size_limit, monkeypatch):
    """Rerun's file writer stops on a failed write and its next flush fails or waits: the run ends FAILED as
    output that cannot be written (not a RuntimeError, not a hang), iteration 0 intact."""
    from rlc_cli.sinks import rerun as rerun_sink
    monkeypatch.setattr(rerun_sink, "FLUSH_TIMEOUT_S", 3.0)
    d = tmp_path / "run"
    rc = compose_config(["controller=nominal_mpc", "runner.steps=150", "runner.iterations=3", "runner.cache_dir=null",
                         "logging.print_summary=false"])
    try:
        with pytest.raises(RunDirUnwritable) as ei:  # the recording passes 60 kB in iteration 1, the step files not
            run_experiment(rc, d, quiet=True, trace=_FileSizeLimitAt(1, 60_000))
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, file_size_limit)
    assert ei.value.code == 1 and "the Rerun recording could not be written" in str(ei.value)
    meta = _meta(d)
    assert meta["status"] == "FAILED" and "Rerun recording" in meta["error"]
    assert pq.read_table(d / "steps" / "iter-0000.parquet").num_rows == 150
    assert not _temp_files(d) and not (d / RunDir.LOCK).exists()


# ------------------------------------------------------------------------------------------------------------------
# issue 27, items 1-2: a run directory is created by rlc or refused; rm and archive change only idle runs
# (docs/outputs.md: "A run directory is created by rlc or refused", "rm and archive change only idle runs")

def _fake_run(d: Path, status: str = "COMPLETED") -> Path:
    """A run directory as rlc leaves it (meta.json, a step file, Hydra's files), without running anything."""
    (d / "steps").mkdir(parents=True)
    (d / ".hydra").mkdir()
    (d / "meta.json").write_text(json.dumps({"run_id": "0123456789abcdef", "status": status, "start": "2026",
                                             "end": None, "pid": 1, "host": socket.gethostname()}))
    (d / "summary.json").write_text("{}")
    (d / "steps" / "iter-0000.parquet").write_bytes(b"PAR1")
    (d / ".hydra" / "config.yaml").write_text("{}")
    (d / "rlc.log").write_text("")
    return d


def _interrupted_run(d: Path) -> Path:
    """A real run of 2 iterations whose second never finished (rlc resume would run it)."""
    r = invoke("run", *FAST, "runner.iterations=2", f"hydra.run.dir={d}")
    assert r.exit_code == 0, r.output
    meta = _meta(d)
    meta.update(status="INTERRUPTED", iterations_done=1)
    (d / "meta.json").write_text(json.dumps(meta))
    for p in (d / "summary.json", d / "steps" / "iter-0001.parquet"):
        p.unlink()
    return d


def test_rm_refuses_the_current_directory_and_its_parents(proj):
    """`rlc rm . --yes` in a directory holding a meta.json deleted every file in it (a thesis), then a traceback."""
    d = _fake_run(proj / "work")
    (d / "thesis.tex").write_text("three years")
    os.chdir(d)
    before = _tree(proj)
    for target in (".", str(d), "..", str(proj.parent)):
        r = invoke("rm", target, "--yes")
        assert r.exit_code == 2 and r.output.startswith("rlc: refusing to delete"), (target, r.output)
        assert "Traceback" not in r.output
    assert _tree(proj) == before and (d / "thesis.tex").read_text() == "three years"


def test_rm_deletes_only_what_rlc_wrote_and_names_the_rest(proj):
    d = _fake_run(proj / "runs" / "a")
    victim = proj / "victim.txt"
    victim.write_text("mine")
    (d / "thesis.tex").write_text("mine")
    (d / "steps" / "notes.txt").write_text("mine")
    (d / ".hydra" / "extra.yaml").write_text("mine")
    (d / "summary.json").unlink()
    (d / "summary.json").symlink_to(victim)  # an rlc name that is a link: not rlc's file
    r = invoke("rm", str(d), "--yes")
    assert r.exit_code == 0 and "Traceback" not in r.output, r.output
    assert "kept the directory" in r.output
    for kept in ("thesis.tex", "steps/notes.txt", ".hydra/extra.yaml", "summary.json"):
        assert kept in r.output, (kept, r.output)
    assert "(.hydra/extra.yaml, steps/notes.txt, thesis.tex, summary.json)" in r.output  # each named once
    assert _tree(d) == [".hydra", ".hydra/extra.yaml", "steps", "steps/notes.txt", "summary.json", "thesis.tex"]
    assert victim.read_text() == "mine"
    # a run with nothing foreign: gone, directory and all
    e = _fake_run(proj / "runs" / "b")
    (e / ".meta.json.1.abcdef01.tmp").write_text("")  # a killed writer's temp file is rlc's too
    r = invoke("rm", str(e), str(e), "--yes")  # named twice: deleted once
    assert r.exit_code == 0 and r.output.count("deleted") == 1 and not e.exists(), r.output


_HOLD_LOCK = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.write(fd, f"{os.getpid()}@elsewhere".encode())
print("locked", flush=True)
sys.stdin.read()
"""


def test_rm_and_archive_refuse_a_live_run(proj):
    """archive moved a live run from under its writer; rm deleted it: both take the lock without waiting."""
    d = _fake_run(proj / "runs" / "day" / "a", status="RUNNING")
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(d / RunDir.LOCK)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = _tree(proj)
        for args in (["archive", str(d), "--root", str(proj / "runs")], ["rm", str(d), "--yes"]):
            r = invoke(*args)
            assert r.exit_code == 2 and "in use by another writer" in r.output, (args, r.output)
            assert f"pid {holder.pid}@elsewhere" in r.output and "Traceback" not in r.output
            assert _tree(proj) == before
    finally:
        holder.communicate("")
    r = invoke("archive", str(d), "--root", str(proj / "runs"))  # the writer is gone: archived, lock file removed
    assert r.exit_code == 0, r.output
    moved = proj / "runs" / ".archive" / "day" / "a"
    assert (moved / "meta.json").is_file() and not (moved / RunDir.LOCK).exists() and not d.exists()


def test_archive_names_every_refusal(proj):
    root = proj / "runs"
    a, b = _fake_run(root / "a"), _fake_run(root / "b")
    r = invoke("archive", str(a), str(a), "--root", str(root))  # named twice: a traceback before
    assert r.exit_code == 0 and r.output.count("archived") == 1 and (root / ".archive" / "a" / "meta.json").is_file()
    for args, said in ((["archive", ".", "--root", "."], "refusing to archive ."),
                       (["archive", str(root), "--root", str(root)], "is not a run directory"),
                       (["archive", str(b), "--root", str(b)], "is --root itself")):
        r = invoke(*args)
        assert r.exit_code == 2 and said in r.output and "Traceback" not in r.output, (args, r.output)
    (proj / "meta.json").write_text("{}")  # `archive .` where . looks like a run
    r = invoke("archive", ".", "--root", str(proj.parent))
    assert r.exit_code == 2 and "refusing to archive ." in r.output, r.output
    undo = _read_only_dir(root / ".archive" / "ro")
    try:
        (root / "ro").mkdir()
        c = _fake_run(root / "ro" / "c")
        r = invoke("archive", str(c), "--root", str(root))
        assert r.exit_code == 1 and r.output.startswith("rlc: cannot archive") and "Traceback" not in r.output, \
            r.output
        assert (c / "meta.json").is_file() and not (c / RunDir.LOCK).exists()
    finally:
        undo()


@pytest.mark.parametrize("where", ["USER_FILES", "RUNS_ROOT", "ABOVE_CWD"])
def test_run_dir_must_be_new_empty_or_a_run(proj, where):
    """hydra.run.dir=<a directory with user files>, =runs (a directory of runs) and =runs/../.. were accepted."""
    (proj / "user").mkdir()
    (proj / "user" / "notes.txt").write_text("mine")
    _fake_run(proj / "runs" / "a")
    (proj / "sub" / "runs").mkdir(parents=True)
    value = {"USER_FILES": str(proj / "user"), "RUNS_ROOT": str(proj / "runs"), "ABOVE_CWD": "runs/../.."}[where]
    os.chdir(proj / "sub")
    before = _tree(proj)
    r = invoke("run", *FAST, f"hydra.run.dir={value}")
    assert r.exit_code == 2 and r.output.startswith("rlc: ") and "Traceback" not in r.output, r.output
    assert ("holds files rlc did not write" if where != "ABOVE_CWD" else "a parent of the current directory") \
        in r.output
    assert _tree(proj) == before  # not even .hydra/ or a lock file


def test_a_job_dir_with_user_files_is_refused(tmp_path):
    """A sweep's job (or an interpolated run dir) is judged by the job itself: after Hydra's own files, nothing else."""
    d = tmp_path / "job"
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "config.yaml").write_text("{}")
    (d / "data.csv").write_text("mine")
    with pytest.raises(RunDirError, match="holds files rlc did not write \\(data.csv\\)"):
        run_experiment(compose_config(FAST), d, quiet=True)
    assert _tree(d) == [".hydra", ".hydra/config.yaml", "data.csv"]


def test_a_lock_file_that_is_a_link_is_never_written(proj):
    """With .rlc.lock a symlink to a user file, a refused `rlc run` and `rlc resume` wrote pid@host into the file."""
    d = _interrupted_run(proj / "runs" / "a")
    victim = proj / "victim.txt"
    victim.write_text("mine")
    (d / RunDir.LOCK).symlink_to(victim)
    for args in (["run", *FAST, f"hydra.run.dir={d}"], ["run", *FAST, "runner.overwrite=true", f"hydra.run.dir={d}"],
                 ["resume", str(d)], ["rm", str(d), "--yes"], ["archive", str(d), "--root", str(proj / "runs")]):
        r = invoke(*args)
        assert r.exit_code == 2 and ".rlc.lock is not a regular file" in r.output, (args, r.output)
        assert "Traceback" not in r.output
        assert victim.read_text() == "mine" and (d / RunDir.LOCK).is_symlink()
    assert _meta(d)["status"] == "INTERRUPTED"


def test_a_run_file_or_folder_that_is_a_link_is_refused(proj):
    """rlc never writes through a link in a run directory: a linked steps/ (or the run dir itself) is refused."""
    d = _interrupted_run(proj / "runs" / "a")
    elsewhere = proj / "elsewhere"
    (d / "steps").rename(elsewhere)
    (d / "steps").symlink_to(elsewhere)
    r = invoke("resume", str(d))
    assert r.exit_code == 2 and "steps is not a regular file or directory" in r.output, r.output
    assert _tree(elsewhere) == ["iter-0000.parquet"]
    (proj / "link").symlink_to(proj / "empty", target_is_directory=True)
    (proj / "empty").mkdir()
    r = invoke("run", *FAST, f"hydra.run.dir={proj / 'link'}")
    assert r.exit_code == 2 and "a symbolic link" in r.output, r.output
    assert _tree(proj / "empty") == []


def test_write_json_never_follows_a_link(tmp_path, monkeypatch):
    """The temporary file of an atomic write is created new (O_EXCL | O_NOFOLLOW): a link planted in its place is
    not written through."""
    from rlc_cli.runner import rundir
    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    monkeypatch.setattr(rundir.uuid, "uuid4", lambda: type("U", (), {"hex": "abcdef0123"})())
    (tmp_path / f".meta.json.{os.getpid()}.abcdef01.tmp").symlink_to(victim)
    with pytest.raises(OSError):
        rundir.write_json(tmp_path / "meta.json", {"a": 1})
    assert victim.read_text() == "mine"


def test_a_sweep_dir_above_the_cwd_is_refused(proj):
    (proj / "sub").mkdir()
    os.chdir(proj / "sub")
    r = invoke("run", "-m", *FAST, "seed=0,1", "hydra.sweep.dir=..")
    assert r.exit_code == 2 and "a parent of the current directory" in r.output, r.output
    assert _tree(proj) == ["sub"]


@pytest.mark.parametrize("hydra_override, hydra_file", [("hydra.job.name=x", "x.log"),
                                                        ("hydra.output_subdir=cfg", "cfg/config.yaml")])
def test_what_hydra_writes_before_the_job_is_hydras(proj, hydra_override, hydra_file):
    """The job judges its directory after Hydra wrote its output subdir and job log into it: their names follow
    Hydra's config (hydra.output_subdir, hydra.job.name), not only rlc's defaults."""
    r = invoke("run", *FAST, hydra_override, "hydra.run.dir=runs/a")
    assert r.exit_code == 0, r.output
    assert _meta(proj / "runs" / "a")["status"] == "COMPLETED" and (proj / "runs" / "a" / hydra_file).is_file()
