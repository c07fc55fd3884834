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
from rlc_cli.runner.rundir import RunDir, RunDirReused, RunDirUnwritable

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
