"""The run directory: every file name of a run, its meta.json and atomic JSON writes (docs/outputs.md)."""

from __future__ import annotations

import errno
import json
import os
import socket
import stat
import subprocess
import sys
import uuid
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from ..core import layout

PACKAGES = ("rlc-cli", "numpy", "scipy", "cvxpy", "piqp", "clarabel", "hydra-core", "omegaconf", "pydantic",
            "pyarrow", "pandas", "rerun-sdk", "typer", "casadi")


class RunDirError(Exception):
    """A run directory that cannot be used; `code` is the exit status (2: refused before the run started, 1: the
    run failed while writing). The message is what `rlc` prints after "rlc: "."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code

    def __reduce__(self):
        """Picklable with every attribute (a sweep job's error goes back to the sweep through a process pool; the
        subclasses' own `__init__` arguments are not `args`)."""
        return _rebuild_error, (type(self), self.args, dict(vars(self)))


class RunDirReused(RunDirError):
    """The directory already holds a run (finished, failed or killed)."""


class RunDirLocked(RunDirError):
    """Another writer holds the directory's lock."""


class RunDirUnwritable(RunDirError):
    """The output cannot be written (read-only, full, a file, a name too long, ...); `what` names the output."""

    def __init__(self, path, reason, code: int = 2, what: str = "run directory"):
        self.reason = _reason(reason, path)
        super().__init__(f"cannot write {what} {path}: {self.reason}", code)


def _rebuild_error(cls, args, state):
    e = cls.__new__(cls)
    e.args = args
    e.__dict__.update(state)
    return e


def _reason(e, path) -> str:
    """An OSError's reason with the file it names (when that is not `path` itself)."""
    if isinstance(e, OSError) and e.strerror:
        named = os.fsdecode(e.filename) if e.filename else None
        return e.strerror + (f" ({named})" if named and Path(named) != Path(path) else "")
    return str(e)


# errno values that mean "the output cannot be written" (not a bug of rlc): reported as RunDirUnwritable
OUTPUT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENAMETOOLONG,
                 errno.EFBIG, errno.EIO, errno.ENOTDIR, errno.EISDIR}
_OUTPUT_TEXTS = ("No space left", "Disk quota", "Read-only file system", "Permission denied", "File too large",
                 "File name too long")


def output_error_root(e: BaseException, roots) -> Path | None:
    """Which of `roots` (the run directory, the cache directory) an OSError failed to write, or None when it is not
    an output error. An error naming a file elsewhere is not ours; one naming none (pyarrow's IO errors carry the
    reason in the text, not in errno) is the first root's."""
    if not isinstance(e, OSError):
        return None
    if e.errno not in OUTPUT_ERRNOS and not any(t in str(e) for t in _OUTPUT_TEXTS):
        return None
    roots = [Path(r).resolve() for r in roots if r is not None]
    if not e.filename:
        return roots[0]
    f = Path(os.fsdecode(e.filename)).resolve()
    return next((r for r in roots if f == r or r in f.parents), None)


class RunDir:
    """One run's directory and the names of everything in it."""

    META = layout.META  # the names every reader uses too (core/layout.py)
    SUMMARY = layout.SUMMARY
    DESIGN = layout.DESIGN
    RECORDING = layout.RECORDING
    RECORDING_BEFORE_RESUME = layout.RECORDING_BEFORE_RESUME
    STEPS = layout.STEPS
    ITERATIONS = layout.ITERATIONS
    SETS = layout.SETS
    LOCK = layout.LOCK  # "pid@host" of the writer; held with flock for the run's lifetime (docs/outputs.md)
    RUN_FILES = layout.RUN_FILES  # what makes a directory hold a run (Hydra's .hydra/ and rlc.log do not)

    def __init__(self, path):
        self.path = Path(path)

    @property
    def lock(self) -> Path:
        return self.path / self.LOCK

    def run_files(self) -> list[str]:
        """The run files present (a directory holding any of them holds a run)."""
        return [n for n in self.RUN_FILES if os.path.lexists(self.path / n)]

    def clear(self) -> None:
        """Remove an earlier run's files and leftover temp files (runner.overwrite=true); .hydra/ and the lock are
        left (Hydra rewrites the first, the writer holds the second). Only rlc's files go (`Survey`)."""
        remove_own(self, [n for n in os.listdir(self.path) if n in self.RUN_FILES or layout.is_temp(n)])

    def check_target(self, forbid_cwd: bool = False) -> None:
        """Refuse a run directory that is empty, ".", the home or root directory, a parent of the current or the
        home directory (or the current directory when `forbid_cwd`: the job's output dir is the current directory
        only when hydra.run.dir was empty or "."), a symbolic link or an existing non-directory."""
        raw = str(self.path)
        reason = unsafe_reason(raw, forbid_cwd)
        if reason:
            raise RunDirError(f"unsafe run directory {raw!r}: {reason}")
        if self.path.is_symlink():
            raise RunDirError(f"unsafe run directory {raw!r}: a symbolic link (name the directory it points to)")
        if os.path.lexists(self.path) and not self.path.is_dir():
            raise RunDirUnwritable(self.path, "it is an existing file, not a directory")

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    @property
    def meta(self) -> Path:
        return self.path / self.META

    @property
    def recording(self) -> Path:
        return self.path / self.RECORDING

    @property
    def recording_before_resume(self) -> Path:
        return self.path / self.RECORDING_BEFORE_RESUME

    def step_file(self, iteration: int) -> Path:
        return layout.step_file(self.path, iteration)

    def finished_iterations(self) -> int:
        """Iterations whose step file exists (they are written atomically: complete or absent)."""
        done = 0
        while self.step_file(done).is_file():
            done += 1
        return done

    def read_meta(self) -> dict:
        return json.loads(read_text(self.meta)) if os.path.lexists(self.meta) else {}

    def write_json(self, name: str, data: dict) -> None:
        write_json(self.path / name, data)

    def write_meta(self, meta: dict) -> None:
        write_meta(self.meta, meta)


def unsafe_reason(raw: str, forbid_cwd: bool = False) -> str | None:
    """Why `raw` must not be a run directory, or None."""
    if raw.strip() in ("", "."):
        return "empty or '.' (the run would be written into the current directory; an unset variable?)"
    p, home, cwd = Path(raw).resolve(), Path.home().resolve(), Path.cwd().resolve()
    if p == home:
        return "the home directory"
    if p == Path(p.anchor):
        return "the filesystem root"
    if forbid_cwd and p == cwd:
        return "the current directory"
    if p in cwd.parents:
        return "a parent of the current directory"
    if p in home.parents:
        return "a parent of the home directory"
    return None


class Survey:
    """A run directory's entries, judged by name and type against the layout rlc writes (core/layout.py): `files`
    and `dirs` are rlc's (regular files and real directories of its names), `foreign` are entries of other names,
    `links` entries of rlc's names that are symbolic links or of the wrong type (rlc never writes through them).
    Paths in `foreign` and `links` are relative to the run directory."""

    def __init__(self, path: Path, top: list[str] | None = None, hydra: tuple = (layout.HYDRA, layout.LOG)):
        self.files: list[Path] = []
        self.dirs: list[Path] = []
        self.foreign: list[str] = []
        self.links: list[str] = []
        self.hydra_dir = hydra[0]  # Hydra's output subdir and job log (`hydra_names`), rlc's too
        for name in sorted(os.listdir(path) if top is None else top):
            self._entry(path, name, layout.own_name(name) or name in hydra, name in (*layout.DIRS, self.hydra_dir))

    def _entry(self, path: Path, name: str, own: bool, is_dir: bool, folder: str = "") -> None:
        p, rel = path / folder / name, f"{folder}/{name}" if folder else name
        try:
            st = os.lstat(p)
        except FileNotFoundError:  # gone meanwhile
            return
        if not own:
            self.foreign.append(rel + ("/" if stat.S_ISDIR(st.st_mode) else ""))
        elif is_dir and stat.S_ISDIR(st.st_mode):
            for child in sorted(_listdir(p)):
                self._entry(path, child, layout.own_child(layout.HYDRA if name == self.hydra_dir else name, child),
                            False, name)
            self.dirs.append(p)
        elif not is_dir and stat.S_ISREG(st.st_mode):
            self.files.append(p)
        else:
            self.links.append(rel)


def _listdir(p: Path) -> list[str]:
    try:
        return os.listdir(p)
    except FileNotFoundError:  # removed meanwhile (runner.overwrite of another writer)
        return []


def remove_own(rd: RunDir, top: list[str]) -> list[str]:
    """Delete rlc's files among the entries `top` of `rd` (and its directories, once empty), never following a
    link; what is left is returned (relative paths: foreign entries, links, directories that are not empty)."""
    sv = Survey(rd.path, top)
    for f in sv.files:
        f.unlink(missing_ok=True)
    kept = []
    for d in sv.dirs:
        try:
            d.rmdir()
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
            kept.append(d.name + "/")
    named = [*sv.foreign, *sv.links]
    return named + [k for k in kept if not any(n.startswith(k) for n in named)]  # a folder kept for what it holds


def hydra_names() -> tuple[str | None, str]:
    """(output subdir, job log) that Hydra writes into the output dir of the job this process runs before the job
    starts (`hydra.output_subdir`, `<hydra.job.name>.log`: .hydra and rlc.log with rlc's conf/); rlc's names
    outside a Hydra job."""
    from hydra.core.hydra_config import HydraConfig
    if not HydraConfig.initialized():
        return layout.HYDRA, layout.LOG
    hc = HydraConfig.get()
    return hc.output_subdir, f"{hc.job.name}.log"


def _judge(rd: RunDir, present: list[str]) -> None:
    """Refuse a directory rlc would write into through a link, or that holds no run but files rlc did not write
    (docs/outputs.md: "A run directory is created by rlc or refused"). Before the lock is taken."""
    sv = Survey(rd.path, hydra=hydra_names())
    if sv.links:
        raise RunDirError(f"unsafe run directory {rd.path}: {', '.join(sv.links[:5])} "
                          f"{'is' if len(sv.links) == 1 else 'are'} not a regular file or directory (a symbolic "
                          "link?); rlc writes only its own files there")
    if sv.foreign and not present:
        more = f" and {len(sv.foreign) - 5} more" if len(sv.foreign) > 5 else ""
        raise RunDirError(f"unsafe run directory {rd.path}: it holds files rlc did not write "
                          f"({', '.join(sv.foreign[:5])}{more}); name a new or empty directory")


_HELD: dict[str, "RunLock"] = {}  # run directories this process holds (`rlc run` locks before Hydra, the job reuses)


class RunLock:
    """The exclusive lock of a run directory for the run's lifetime: `RunDir.LOCK` holds "pid@host" and is locked
    with flock (released by the kernel when the process dies, so a dead writer's lock is taken over). Re-entrant in
    one process; the file is removed on the last release."""

    def __init__(self, path: Path, fd: int, key: str):
        self.path, self.fd, self.key, self.depth = path, fd, key, 1

    @staticmethod
    def holder_text() -> str:
        return f"{os.getpid()}@{socket.gethostname()}"

    @classmethod
    def acquire(cls, rd: RunDir) -> "RunLock":
        """Lock `rd` or raise RunDirLocked naming the holder (RunDirUnwritable if the lock cannot be created)."""
        import fcntl
        path = rd.lock
        key = str(path.resolve())
        if key in _HELD:
            _HELD[key].depth += 1
            return _HELD[key]
        for _ in range(20):  # a holder that finished may unlink the file between our open and flock: retry
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
            except OSError as e:
                raise RunDirUnwritable(rd.path, e) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_holder(fd)
                os.close(fd)
                raise RunDirLocked(f"run directory {rd.path} is in use by another writer ({holder}, lock file "
                                   f"{path}); wait for it to finish or stop it") from None
            except OSError:  # no flock on this filesystem: the pid in the file decides (same host only)
                holder = _read_holder(fd)
                if _live_other(holder):
                    os.close(fd)
                    raise RunDirLocked(f"run directory {rd.path} is in use by another writer ({holder}, lock file "
                                       f"{path})") from None
            try:
                st, now_st = os.fstat(fd), os.lstat(path)
                same = (st.st_ino, st.st_dev) == (now_st.st_ino, now_st.st_dev) and stat.S_ISREG(st.st_mode)
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, (cls.holder_text() + "\n").encode(), 0)
            except OSError as e:
                os.close(fd)
                raise RunDirUnwritable(rd.path, e) from None
            lock = _HELD[key] = cls(path, fd, key)
            return lock
        raise RunDirLocked(f"run directory {rd.path}: its lock file {path} keeps being replaced by another writer")

    def moved(self, run_dir: Path) -> None:
        """The run directory was renamed while locked (`rlc archive`): its lock file is now in `run_dir`."""
        self.path = Path(run_dir) / layout.LOCK

    def release(self) -> None:
        self.depth -= 1
        if self.depth > 0:
            return
        _HELD.pop(self.key, None)
        try:
            st, now_st = os.fstat(self.fd), os.lstat(self.path)
            if (st.st_ino, st.st_dev) == (now_st.st_ino, now_st.st_dev):
                self.path.unlink()  # still ours (unlinked while locked: a waiting writer re-opens and retries)
        except OSError:
            pass
        os.close(self.fd)  # releases the flock


def idle_lock(rd: RunDir) -> RunLock:
    """The lock of a run that `rlc rm` or `rlc archive` deletes or moves, taken without waiting: RunDirLocked while a
    writer holds it (a live run), RunDirError when its lock file is not a regular file (docs/outputs.md)."""
    try:
        st = os.lstat(rd.lock)
    except FileNotFoundError:
        st = None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise RunDirError(f"{rd.lock} is not a regular file (a symbolic link?): not rlc's lock, the run is left alone")
    return RunLock.acquire(rd)


def open_run_dir(rd: RunDir, overwrite: bool = False, resume: bool = False, forbid_cwd: bool = False) -> RunLock:
    """Check, create and lock a run directory before anything is written into it: refuse an unsafe target, one that
    already holds a run (unless `overwrite`, which clears the old run's files, or `resume`) and one another writer
    holds. The caller releases the returned lock when the run ends."""
    rd.check_target(forbid_cwd)
    missing, p = [], rd.path
    while not os.path.lexists(p) and p != p.parent:
        missing.append(p)
        p = p.parent
    try:
        rd.path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        for m in missing:  # deepest first: a refused directory leaves no empty parents behind
            try:
                m.rmdir()
            except OSError:
                pass
        raise RunDirUnwritable(rd.path, e) from None
    _judge(rd, rd.run_files())  # before the lock: a refused directory gets no lock file either
    lock = RunLock.acquire(rd)
    try:
        present = rd.run_files()
        if present and not resume and not overwrite:
            try:
                status = json.loads(read_text(rd.meta)).get("status", "unknown")
            except (OSError, ValueError, AttributeError):
                status = "no readable meta.json"
            raise RunDirReused(f"run directory {rd.path} already holds a run (status {status}; "
                               f"{', '.join(present)}): pass runner.overwrite=true to replace it, or "
                               f"`rlc resume {rd.path}` to finish it")
        if present and not resume:
            try:
                rd.clear()
            except OSError as e:
                raise RunDirUnwritable(rd.path, e) from None
    except BaseException:
        lock.release()
        raise
    return lock


def _read_holder(fd: int) -> str:
    """The "pid@host" a lock file names (a holder that has just created it may not have written it yet)."""
    import time
    for _ in range(20):
        text = os.pread(fd, 256, 0).decode(errors="replace").strip()
        if text:
            return f"held by pid {text}" if "@" in text else f"held by {text!r}"
        time.sleep(0.05)
    return "held by a process that has not written its pid yet"


def _live_other(holder: str) -> bool:
    """The lock text names a live process on this host other than this one."""
    try:
        pid_s, host = holder.rsplit(" ", 1)[-1].split("@", 1)
        pid = int(pid_s)
    except ValueError:
        return False
    if host != socket.gethostname():
        return True  # another host's process cannot be checked: assume it is live
    from ..analysis.runs import alive  # the liveness test of `rlc ls` (KILLED)
    return pid != os.getpid() and alive(pid)


def _finite(o):
    """inf/nan are not JSON: written as null."""
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def read_text(path: Path) -> str:
    """A run directory's file, never through a symbolic link (ELOOP: an OSError, as a missing file)."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    with open(fd, encoding="utf-8") as fh:
        return fh.read()


def write_json(path: Path, data: dict) -> None:
    """`data` as JSON at `path`, atomically (a unique temp file per writer, fsync, rename)."""
    path = Path(path)
    text = json.dumps(_finite(json.loads(json.dumps(data, default=json_default))), indent=2, allow_nan=False)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        with open(fd, "w") as fh:  # a new file, never one a link points to (docs/outputs.md)
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:  # a full disk or a kill between open and rename: no temp file left behind
            tmp.unlink()
        except OSError:
            pass
        raise


def write_meta(path: Path, meta: dict) -> None:
    """meta.json, atomically; tags added meanwhile by `rlc tag` (another process) are kept."""
    try:
        on_disk = json.loads(read_text(Path(path))).get("tags", [])
    except (OSError, ValueError):
        on_disk = []
    meta["tags"] = sorted(set(meta.get("tags", [])) | set(on_disk))
    write_json(path, meta)


def _git(*args: str) -> str | None:
    src = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", *args], cwd=src, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


_PROVENANCE: dict = {}  # this process's git commit/dirty and package versions, taken once (see provenance)


def provenance() -> dict:
    """{"git": {"commit", "dirty"}, "packages": {name: version}} of the code this process runs, taken once per
    process: a sweep's jobs in one process (the basic launcher) or in a reused worker (joblib) share it instead of
    starting two git processes and reading every package's metadata per job (docs/performance.md)."""
    if not _PROVENANCE:
        dirty = _git("status", "--porcelain")
        _PROVENANCE.update(git={"commit": _git("rev-parse", "HEAD"),
                                "dirty": bool(dirty) if dirty is not None else None}, packages=_versions())
    return {"git": dict(_PROVENANCE["git"]), "packages": dict(_PROVENANCE["packages"])}


def _versions() -> dict:
    res = {}
    for p in PACKAGES:
        try:
            res[p] = version(p)
        except PackageNotFoundError:
            res[p] = None
    return res


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def initial_meta(rc, run_dir: RunDir, hydra_meta: dict | None, resume: bool) -> dict:
    """meta.json at the start of a run (a resumed run keeps its id, start, argv and Hydra choices)."""
    prov = provenance()
    prev = run_dir.read_meta() if resume else {}
    meta = {"run_id": prev.get("run_id") or uuid.uuid4().hex[:16], "run_dir": str(run_dir.path),
            "status": "RUNNING", "start": prev.get("start", now()), "end": None, "heartbeat": now(),
            "seed": rc.seed, "host": socket.gethostname(), "pid": os.getpid(), "python": sys.version.split()[0],
            "argv": prev.get("argv", sys.argv),
            "git": prov["git"], "packages": prov["packages"], "plant": rc.plant.name, "controller": rc.controller.name,
            "scenario": rc.scenario.name, "uncertainty": rc.uncertainty.name,
            "iterations_planned": rc.runner.iterations, "steps_planned": rc.runner.steps, "iterations_done": 0,
            "experiment": rc.experiment.model_dump() if rc.experiment else None, **(hydra_meta or {})}
    for k in ("overrides", "choices", "job_num", "mode", "tags", "experiment", "sweep_id", "sweep_dir"):
        if k in prev and k not in (hydra_meta or {}):
            meta[k] = prev[k]
    if resume:
        meta["resumed"] = [*prev.get("resumed", []), {"at": now(), "previous_status": prev.get("status"),
                                                      "pid": os.getpid()}]
    return meta


def check_resume_plan(rc, rd: RunDir) -> None:
    """A resume finishes the plan the run started with (docs/outputs.md, "Resuming a run directory you received"):
    `runner.iterations` and `runner.steps` of the config it resumes with must equal what meta.json recorded when the
    run started (`iterations_planned`, `steps_planned`; a run from before `steps_planned`: the steps of its first
    finished iteration), and steps/ may not hold more finished iterations than planned. Else `RunDirError` (exit 2),
    before anything is written: a shortened plan would end COMPLETED beside the old plan's step files, a changed
    step count would fail only while replaying."""
    try:
        meta = json.loads(read_text(rd.meta))
    except (OSError, ValueError):
        meta = {}
    meta = meta if isinstance(meta, dict) else {}
    steps = meta.get("steps_planned")
    if steps is None and _is_count(meta.get("iterations_done")) and meta["iterations_done"] >= 1:
        steps = _steps_of(rd.step_file(0))
    for key, now_, then in (("runner.iterations", rc.runner.iterations, meta.get("iterations_planned")),
                            ("runner.steps", rc.runner.steps, steps)):
        if _is_count(then) and then != now_:
            raise RunDirError(f"cannot resume {rd.path}: {key} is {now_} in .hydra/config.yaml, but the run was "
                              f"started with {then} (meta.json); a resume finishes the run's own plan: set {key} "
                              f"back to {then} there, or start a new run")
    done = rd.finished_iterations()
    if done > rc.runner.iterations:
        raise RunDirError(f"cannot resume {rd.path}: steps/ holds {done} finished iteration(s), more than the "
                          f"{rc.runner.iterations} runner.iterations of .hydra/config.yaml; a resume finishes the "
                          "run's own plan: restore it, or start a new run")


def _is_count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _steps_of(step_file: Path) -> int | None:
    """The steps per trial of a finished iteration's step file (its largest `step` + 1), None if unreadable."""
    try:
        import pyarrow.compute as pc
        import pyarrow.parquet as pq
        top = pc.max(pq.read_table(step_file, columns=["step"]).column("step")).as_py()
    except (OSError, ValueError, KeyError, ImportError):
        return None
    return int(top) + 1 if isinstance(top, int) else None
