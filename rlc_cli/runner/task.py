"""The Hydra task of `rlc run` (the CLI rewrites argv and calls `hydra_entry`), the run-directory naming, the sweep's
patches of Hydra and its launchers (one function each, tests/test_hydra_internals.py) and what the CLI's check
hands to each job ("the checked jobs")."""

from __future__ import annotations

import sys
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from ..compose import register_defaults
from ..config import REFUSED_ENV, SWEEP_ENV, RunConfig, preflight_key, validate
from .loop import RunFailed, record_refused, run_experiment
from .rundir import RunDir, RunDirError

class SweepJobFailed(RunFailed):
    """A sweep job's `RunFailed` as Hydra keeps it in the job's return value. A launcher that runs jobs in other
    processes (joblib/loky) pickles that value back to the sweep; `RunFailed(failure, summary)` has two arguments,
    which `Exception`'s pickling (one message argument) cannot rebuild, and loky then declares the whole pool broken
    and kills the jobs still running."""

    def __reduce__(self):
        return type(self), (self.failure, self.summary)


FAILED_RUNS: list[str] = []  # run directories of this process's jobs that ended FAILED at a step (docs/outputs.md)
RUN_DIRS: list[str] = []  # run directories of this process's jobs, in order (cli.run: what Ctrl-C kept)


def dir_suffix(overrides: str, limit: int = 120) -> str:
    """Run directory names: "<time>_<overrides>", just "<time>" without overrides. "/" (nested groups, paths)
    becomes "-"; names past `limit` characters are cut and end in a hash of the whole (filenames stop at 255 bytes;
    the full overrides are in .hydra/overrides.yaml and meta.json)."""
    if not overrides:
        return ""
    s = str(overrides).replace("/", "-")
    if len(s) > limit:
        import hashlib
        s = s[:limit - 10] + "--" + hashlib.sha1(s.encode()).hexdigest()[:8]
    return f"_{s}"


register_defaults()  # the built-ins' defaults in Hydra's ConfigStore (launcher workers import this module too)

if not OmegaConf.has_resolver("rlc_suffix"):
    OmegaConf.register_new_resolver("rlc_suffix", dir_suffix)


def config_groups() -> str:
    """`rlc run --help`'s group list: the option files of conf/ and the plugin directories ("group: a, b"); Hydra's
    own list ($APP_CONFIG_GROUPS) would also show the `schema/...` defaults nodes of compose.register_defaults."""
    from ..compose import conf_dir, plugin_dirs
    groups: dict[str, set[str]] = {}
    for base in [conf_dir(), *(d for _, d in plugin_dirs())]:
        for f in base.rglob("*.yaml"):
            rel = f.relative_to(base).with_suffix("")
            if len(rel.parts) >= 2 and rel.parts[0] != "hydra":
                groups.setdefault(rel.parts[0], set()).add("/".join(rel.parts[1:]))
    return "\n".join(f"{g}: {', '.join(sorted(o))}" for g, o in sorted(groups.items())) + "\n"


if not OmegaConf.has_resolver("rlc_config_groups"):
    OmegaConf.register_new_resolver("rlc_config_groups", config_groups)


STOP_ENV = "RLC_SWEEP_STOP"  # a file that exists once the sweep was interrupted: no job starts after it (workers too)
_EXECUTE_JOB = None  # the joblib launcher's own execute_job while guard_joblib_jobs has put guarded_execute_job there


def stop_requested() -> bool:
    import os
    stop = os.environ.get(STOP_ENV)
    return bool(stop) and os.path.exists(stop)


def request_stop() -> None:
    """Mark this sweep interrupted (the main process on SIGINT, a worker whose job was interrupted)."""
    import os
    stop = os.environ.get(STOP_ENV)
    if stop:
        try:
            with open(stop, "a"):
                pass
        except OSError:
            pass


def guarded_execute_job(*args, **kwargs):
    """The joblib launcher's job (it runs in a worker process): after the sweep is interrupted, a job that had been
    queued starts nothing, not even its directory; a job interrupted here marks the sweep interrupted, so that this
    worker's next queued job does not start either."""
    from hydra.core.utils import JobReturn, JobStatus
    from hydra_plugins.hydra_joblib_launcher import _core
    if stop_requested():
        return JobReturn(status=JobStatus.UNKNOWN)
    try:
        return (_EXECUTE_JOB or _core.execute_job)(*args, **kwargs)
    except KeyboardInterrupt:
        request_stop()
        raise


# ---------------------------------------------------------------------------------------------- Hydra patches
# Each patch of Hydra (or of a launcher plugin) that the sweep uses is one function below, named for what it works
# around and naming the version it was written against (pyproject.toml pins hydra-core >=1.3.8,<1.4 and
# hydra-joblib-launcher >=1.2,<1.3); tests/test_hydra_internals.py fails if that version's behaviour changes.

@contextmanager
def skip_batch_check():
    """Hydra patch, hydra-core 1.3.x: `BasicSweeper.sweep` calls `self.validate_batch_is_legal(batch)` for every
    batch before launching it; that method (defined on `hydra.plugins.sweeper.Sweeper`, not overridden by
    `BasicSweeper`) composes every job of the batch once more only to check it, serially in the sweep process before
    any job starts (about 0.3-0.5 s a job). While this is entered it does nothing: enter it only when rlc has
    composed and validated every job itself (cli/validate.py's validate_overrides); the launcher still composes each
    job when it runs it, and an error there fails that job."""
    from hydra.plugins.sweeper import Sweeper
    check = Sweeper.__dict__["validate_batch_is_legal"]
    Sweeper.validate_batch_is_legal = lambda self, batch: None
    try:
        yield
    finally:
        Sweeper.validate_batch_is_legal = check


@contextmanager
def guard_basic_launcher_jobs():
    """Hydra patch, hydra-core 1.3.x: `BasicLauncher.launch` runs the jobs of a batch one after the other in this
    process through the module function `hydra._internal.core_plugins.basic_launcher.run_job`, and goes on to the
    next job after one ends, whatever ended it. While this is entered that function first checks the sweep's stop
    file (`stop_requested`): after an interrupt that something inside a job caught, no further job starts."""
    from hydra._internal.core_plugins import basic_launcher
    run_job = basic_launcher.run_job

    def guarded_run_job(*args, **kwargs):  # the basic launcher's next job, in this process
        if stop_requested():  # an interrupt that something caught on its way out: launch nothing more
            raise KeyboardInterrupt
        return run_job(*args, **kwargs)
    basic_launcher.run_job = guarded_run_job
    try:
        yield
    finally:
        basic_launcher.run_job = run_job


@contextmanager
def guard_joblib_jobs():
    """Launcher patch, hydra-joblib-launcher 1.2.x: `hydra_plugins.hydra_joblib_launcher._core.launch` hands every
    job to joblib as `delayed(execute_job)`, reading the module global `_core.execute_job` when it launches, and
    joblib starts queued jobs after an interrupt. While this is entered that global is `guarded_execute_job`
    (pickled by reference: each worker imports this module and runs it, which there calls the worker's own
    `_core.execute_job` unless the sweep's stop file exists). Without the plugin installed, nothing is patched."""
    global _EXECUTE_JOB
    try:
        from hydra_plugins.hydra_joblib_launcher import _core
    except ImportError:
        _core = None
    if _core is not None and _EXECUTE_JOB is None:
        _EXECUTE_JOB, _core.execute_job = _core.execute_job, guarded_execute_job
    try:
        yield
    finally:
        if _core is not None and _core.execute_job is guarded_execute_job:
            _core.execute_job, _EXECUTE_JOB = _EXECUTE_JOB, None


def stop_loky_workers(wait: bool) -> None:
    """joblib internals, joblib 1.x (the joblib launcher's backend, loky): `get_reusable_executor` keeps the worker
    pool it started in the module global `joblib.externals.loky.reusable_executor._executor` and reuses it for the
    next sweep of this process, and a reused worker keeps the working directory, environment and sys.path of the
    sweep that started it (RLC_CONFIG_PATH, PYTHONPATH, a relative runner.cache_dir). Shut that pool down (after
    Ctrl-C or an error without waiting on workers that may still be ending jobs)."""
    loky = sys.modules.get("joblib.externals.loky.reusable_executor")
    executor = getattr(loky, "_executor", None)  # allow: joblib's loky executor, if one was started
    if executor is not None:
        executor.shutdown(wait=wait)


@contextmanager
def _stop_on_interrupt():
    """For the sweep's duration: STOP_ENV names a fresh file that SIGINT creates (before Python's KeyboardInterrupt)
    and that every job checks before it starts (`guard_basic_launcher_jobs`, `guard_joblib_jobs`)."""
    import os
    import shutil
    import signal
    import tempfile
    tmp = tempfile.mkdtemp(prefix="rlc-sweep-")
    old_env, os.environ[STOP_ENV] = os.environ.get(STOP_ENV), os.path.join(tmp, "interrupted")
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum, frame):
        request_stop()
        if callable(previous):
            previous(signum, frame)
        elif previous != signal.SIG_IGN:
            raise KeyboardInterrupt
    try:
        signal.signal(signal.SIGINT, on_sigint)
        installed = True
    except ValueError:  # not the main thread: the jobs' own KeyboardInterrupt still marks the sweep
        installed = False
    try:
        with guard_joblib_jobs(), guard_basic_launcher_jobs():
            yield
    finally:
        if installed:
            signal.signal(signal.SIGINT, previous)
        if old_env is None:
            os.environ.pop(STOP_ENV, None)
        else:
            os.environ[STOP_ENV] = old_env
        shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def sweep_launch(multirun: bool, validated: bool):
    """Around Hydra's launch of an `rlc run` sweep (docs/performance.md): when rlc has composed and validated every
    job itself, Hydra's sweeper does not compose each once more to check it (`skip_batch_check`); after SIGINT no
    job that had not started is launched (`_stop_on_interrupt`); at the end the joblib (loky) workers the sweep used
    are stopped (`stop_loky_workers`), so a later sweep of this process (a test session, a notebook) does not run
    its jobs in this sweep's setting."""
    if not multirun:
        yield
        return
    finished = False
    try:
        with skip_batch_check() if validated else nullcontext(), _stop_on_interrupt():
            yield
        finished = True
    finally:
        stop_loky_workers(wait=finished)


def _refused() -> dict:
    """The sweep's refused jobs ({preflight_key: reason}), handed to its jobs (and launcher workers) by the
    environment; empty outside a sweep."""
    import json
    import os
    try:
        return json.loads(os.environ.get(REFUSED_ENV) or "{}")
    except ValueError:
        return {}


def sweep_identity(sweep_dir: Path) -> dict:
    """{sweep_id, sweep_dir} of a sweep's job: the id `rlc run -m` gave the sweep (SWEEP_ENV), else (a sweep launched
    another way) one derived from the sweep directory, the same in every job of it."""
    import hashlib
    import os
    where = str(sweep_dir.resolve())
    sid = os.environ.get(SWEEP_ENV) or hashlib.sha1(where.encode()).hexdigest()[:8]
    return {"sweep_id": sid, "sweep_dir": where}


# ---------------------------------------------------------------------------------------------- the checked jobs
# `rlc run` checks every job before Hydra creates a directory (cli/validate.py; docs/outputs.md: a bad value exits 2
# with nothing written): it composes the job with the Compose API, validates it and runs the preflight, which builds
# the plant. Hydra then composes the job once more for the task function, and that composition stays: `Hydra.run`
# (hydra-core 1.3, hydra/_internal/hydra.py) calls `compose_config` itself and passes the result to `run_job`
# (hydra/core/utils.py), which creates the output directory, writes .hydra/ and only then calls the task function;
# a sweep's launcher composes each job from its overrides (`load_sweep_config`) the same way. Hydra takes no composed
# config from its caller, so the check cannot hand it one without patching `Hydra.run`, and it cannot wait for
# Hydra's composition, which it sees only once the directory exists. (Hydra's callbacks, `on_run_start`, see the
# config between the two, but only those the composed config lists under `hydra.callbacks`: none in a user's
# --config-path config, and the entry would be written into every run's .hydra/hydra.yaml.) What the check computed
# is handed to the job instead of recomputed: the validated RunConfig of every composed config it checked, keyed by
# that config, and the plant (with its scenario) its preflight built. A job whose composed config is that same
# config (everything but the run-time `out_dir`, which the check leaves out) takes them and is neither validated nor
# built again; any other job (a value resolved differently, a job that a launcher runs in another process: joblib,
# SLURM) validates and builds its own, as before.

MAX_CHECKED = 1024  # checked configs kept for one `rlc run`; a larger sweep's later jobs validate themselves


@dataclass
class Checked:
    """What the check of one composed job config computed: its RunConfig and, until one job takes it, the
    (plant, scenario) its preflight built (one plant object serves one run)."""

    rc: RunConfig
    built: tuple | None = None


CHECKED: dict[str, Checked] = {}  # job_key(config) -> Checked, filled by cli/validate.py, cleared by cli/run.py


def job_key(data: dict) -> str | None:
    """A composed job config (without `out_dir` and the hydra node) as canonical JSON; None if it is none."""
    import json
    try:
        return json.dumps({k: v for k, v in data.items() if k not in ("out_dir", "hydra")}, sort_keys=True)
    except (TypeError, ValueError):
        return None


def hand_over(data: dict, rc: RunConfig, built: tuple | None = None) -> None:
    """Keep the check's RunConfig of the composed config `data` (and the preflight's plant) for its job."""
    if len(CHECKED) < MAX_CHECKED and (key := job_key(data)) is not None:
        kept = CHECKED.get(key)  # the same config checked twice (two jobs): the plant built the first time stays
        CHECKED[key] = Checked(rc, built if built is not None or kept is None else kept.built)


def checked_job(data: dict) -> tuple[RunConfig, tuple | None]:
    """(RunConfig, (plant, scenario) or None) of the job whose composed config is `data`: what the check handed
    over for exactly this config, else `data` validated here (ConfigError naming the field)."""
    out_dir = data.get("out_dir")
    got = CHECKED.get(job_key(data)) if CHECKED and isinstance(out_dir, (str, type(None))) else None
    if got is None:
        return validate(data), None
    built, got.built = got.built, None
    return got.rc.model_copy(update={"out_dir": out_dir}), built


def collect_from_here(rc: RunConfig) -> None:
    """Before the job's run: where `rlc run` started with the cyclic garbage collector off (cli.app.main), import
    what the run's recorders import (the sinks, and pandas, which pyarrow imports at its first array when pandas is
    installed), freeze everything made so far out of later collections (the interpreter's modules, the config
    machinery) and turn the collector on, so that the loop collects as any program does but never traverses the
    start-up's objects. Nothing to do where the collector is on (tests, launcher workers, a second job of a
    sweep). docs/performance.md, "Single-run overhead"."""
    import gc
    if gc.isenabled():
        return
    import importlib
    for name, used in (("rlc_cli.sinks.parquet", rc.logging.parquet), ("rlc_cli.sinks.rerun", rc.logging.rerun),
                       ("pandas", rc.logging.parquet or rc.logging.rerun)):
        if used:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - pandas is optional for pyarrow; a sink that does not import fails
                pass  # in the run's build, named there as before
    gc.freeze()
    gc.enable()


@hydra.main(version_base="1.3", config_path=None, config_name="config")
def hydra_entry(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    rc, built = checked_job(OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True))
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    hmeta = {"overrides": list(hc.overrides.task), "choices": {k: v for k, v in hc.runtime.choices.items()
                                                               if not k.startswith("hydra/")},
             "job_num": hc.job.get("num"), "mode": str(hc.mode).split(".")[-1]}
    if hc.mode == RunMode.MULTIRUN:
        hmeta.update(sweep_identity(Path(hc.sweep.dir)))
    RUN_DIRS.append(str(run_dir))
    reason = _refused().get(preflight_key(rc)) if hc.mode == RunMode.MULTIRUN else None
    try:
        RunDir(run_dir).check_target(forbid_cwd=True)  # Hydra puts an empty or "." hydra.run.dir at the cwd
        if reason is not None:  # the sweep's pre-check refused this job (cli.validate_overrides): a result
            record_refused(rc, run_dir, hmeta, reason)
            if rc.logging.print_summary:
                print(f"rlc: job {hmeta['job_num']} REFUSED: {reason.splitlines()[0][:160]} ... -> {run_dir}")
            return float("nan")
        collect_from_here(rc)
        summary = run_experiment(rc, run_dir, hmeta, built=built)
    except RunDirError as e:  # a named failure, no traceback: reused, locked, unsafe or unwritable run directory
        print(f"rlc: {e}", file=sys.stderr)
        if hc.mode == RunMode.RUN:
            sys.exit(e.code)
        raise  # a sweep's job: Hydra records it FAILED
    except RunFailed as e:  # a named failure of one step (non-finite state, controller error): no traceback
        if rc.logging.print_summary:
            from ..analysis.metrics import print_summary
            print_summary(run_dir, e.summary)
        print(f"rlc: run FAILED: {e} ({run_dir}: {e.summary['iterations'] - 1} finished iteration(s) kept, the "
              "failed one up to that step)", file=sys.stderr)
        FAILED_RUNS.append(str(run_dir))
        if hc.mode == RunMode.RUN:
            sys.exit(1)
        # a sweep's job: Hydra records it FAILED, runs the other jobs of the batch, then exits nonzero
        raise SweepJobFailed(e.failure, e.summary) from None
    if rc.logging.print_summary and hc.mode == RunMode.RUN:
        from ..analysis.metrics import print_summary
        print_summary(run_dir, summary)
    elif rc.logging.print_summary:  # a sweep's job: one line each, the closing table at the end (cli.run)
        print(f"rlc: job {hmeta['job_num']} {summary.get('status', 'completed')}: cost {summary['total_cost']:.6g}, "
              f"{summary.get('violations', 0)} violation(s) -> {run_dir}")
    return float(summary["total_cost"])
