"""The run: open the run directory, build once, then iterations x steps of measure, decide, simulate, record.

`run_experiment` does the work from a validated `RunConfig` and a run directory (tests and benchmarks call it without
Hydra). Every optional capability of the plant and the controller was resolved when the run was built
(`build.PlantView`, `build.ControllerView`); the loop below only calls them.
"""

from __future__ import annotations

import os
import signal
import stat
import sys
import threading
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import RunConfig
from ..core import layout
from ..core.contracts import ControlProblem, IterationTrace, StepInfo
from ..core.models import units_of
from ..sinks.record import StepColumns, StepRecord
from .build import ControllerView, PlantView, build_controller, build_plant, control_problem
from .recorders import Fault, Parquet, Recorder, Recording
from .rundir import (RunDir, RunDirUnwritable, check_resume_plan, initial_meta, now, open_run_dir,
                     output_error_root)

MAX_TRIALS = 1000  # experiments one iteration may ask for (SQP-ILC restoration line search: <= 51)


class RunFailed(RuntimeError):
    """A run that ended with a named failure at one step (docs/outputs.md, "Failed steps"): a non-finite state,
    input or parameter, or a controller exception. Every finished iteration, the failed one up to the failed step,
    iterations.parquet and summary.json (with `failure`) are written before it is raised."""

    def __init__(self, failure: dict, summary: dict):
        self.failure, self.summary = failure, summary
        super().__init__(f"{failure['kind']} at iteration {failure['iteration']} step {failure['step']}: "
                         f"{failure['message']}")


@dataclass
class Run:
    """Everything a run is built from, once."""

    rc: RunConfig
    rd: RunDir
    meta: dict
    plant: PlantView
    scenario: object
    problem: ControlProblem
    ctl: ControllerView
    design: object
    columns: StepColumns
    recorders: list[Recorder] = field(default_factory=list)
    trace: list | None = None

    @property
    def run_id(self) -> str:
        return self.meta["run_id"]

    @property
    def model_state_names(self) -> tuple[str, ...]:
        return tuple(self.problem.model.state_names)

    @property
    def properties(self) -> dict:
        rc = self.rc
        return {"controller": rc.controller.name, "plant": rc.plant.name, "scenario": rc.scenario.name,
                "seed": rc.seed}


@dataclass
class _State:
    """The simulation's state carried across steps and iterations."""

    x: np.ndarray
    x_prev: np.ndarray
    t_run: float = 0.0
    gstep: int = -1
    x_ref: np.ndarray | None = None  # the set-point the controller was last given (a varying reference only)


def run_experiment(rc: RunConfig, run_dir: Path, hydra_meta: dict | None = None, quiet: bool = False,
                   trace: list | None = None, resume: bool = False, built: tuple | None = None) -> dict:
    """One run into `run_dir`. `trace`, if given, receives every per-step row as it is logged (tests). `built`: the
    (plant, scenario) built from `rc` already (by `rlc run`'s preflight, runner.task), used instead of a new build.

    `resume=True` finishes an interrupted run in place: iterations whose parquet exists are replayed (simulated
    again without being written, so the controller's learned state is restored, and checked against the files),
    the remaining ones are run and logged, the recording is continued and merged, meta.json says COMPLETED.

    The directory is refused (`RunDirError`, nothing written) if it already holds a run (unless
    `runner.overwrite` or `resume`) or another writer holds its lock, and a resume whose config changed the run's
    iteration or step count is refused the same way (`check_resume_plan`); output that cannot be written ends the
    run FAILED with `RunDirUnwritable` (docs/outputs.md)."""
    rd = RunDir(run_dir)
    lock = open_run_dir(rd, overwrite=rc.runner.overwrite, resume=resume)
    try:
        if resume:
            check_resume_plan(rc, rd)
        with sigterm_as_interrupt():
            remove_stale_temporaries(rd)
            return _run(rc, rd, hydra_meta, quiet, trace, resume, built)
    finally:
        lock.release()


def remove_stale_temporaries(rd: RunDir) -> None:
    """The `.<name>.<pid>.<hex>.tmp` files of atomic writes that a killed writer left (SIGKILL cannot remove them):
    with the lock held no other writer lives, so every such regular file in the run directory, steps/ and sets/ is
    stale. Never through a link."""
    for folder in (rd.path, rd.path / layout.STEPS, rd.path / layout.SETS):
        try:
            if not stat.S_ISDIR(os.lstat(folder).st_mode):
                continue
            names = os.listdir(folder)
        except OSError:
            continue
        for name in names:
            p = folder / name
            try:
                if name.startswith(".") and name.endswith(".tmp") and stat.S_ISREG(os.lstat(p).st_mode):
                    p.unlink()
            except OSError:
                pass


class Terminated(KeyboardInterrupt):
    """SIGTERM during a run: handled as Ctrl-C (meta.json INTERRUPTED, the resume hint; docs/outputs.md)."""


@contextmanager
def sigterm_as_interrupt():
    """While a run is live, SIGTERM (a scheduler's or `kill`'s stop) raises `Terminated`, a KeyboardInterrupt, so
    the run ends INTERRUPTED with its finished iterations kept, as after Ctrl-C, instead of dying RUNNING. The first
    SIGTERM restores the previous handler (a second one then acts as it did before). Only in the main thread (the
    only one signal handlers run in); elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum, frame):
        signal.signal(signal.SIGTERM, previous)
        raise Terminated(f"signal {signum} (SIGTERM)")
    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def record_refused(rc: RunConfig, run_dir: Path, hydra_meta: dict | None, reason: str) -> None:
    """A sweep's job that the preflight refused (`config.Refused`): its run directory holds meta.json with status
    REFUSED and the reason (`refused`, also `error` for `rlc ls`), and Hydra's .hydra/ config; nothing is flown."""
    rd = RunDir(run_dir)
    lock = open_run_dir(rd, overwrite=rc.runner.overwrite, resume=False)
    try:
        meta = initial_meta(rc, rd, hydra_meta, False)
        meta.update(status="REFUSED", refused=reason, error=f"refused: {reason}", end=now(), duration_s=0.0)
        rd.write_meta(meta)
    finally:
        lock.release()


def _run(rc: RunConfig, rd: RunDir, hydra_meta: dict | None, quiet: bool, trace, resume: bool,
         built: tuple | None = None) -> dict:
    started = time.time()
    quiet = quiet or (hydra_meta or {}).get("mode") == "MULTIRUN"  # a sweep's job: the sweep shows the progress
    meta = initial_meta(rc, rd, hydra_meta, resume)
    try:
        rd.write_meta(meta)
    except OSError as e:
        raise RunDirUnwritable(rd.path, e) from None  # nothing ran: exit 2
    except KeyboardInterrupt:  # Ctrl-C (or SIGTERM) while the first meta.json was written: it may be on disk
        meta.update(status="INTERRUPTED", end=now(), duration_s=round(time.time() - started, 3))
        _final_meta(rd, meta)
        raise
    run = None
    try:
        run = _build(rc, rd, meta, quiet, trace, resume, built)
        summary = _loop(run, rd.finished_iterations() if resume else 0, quiet)
        meta.update(status="COMPLETED", end=now(), duration_s=round(time.time() - started, 3))
        rd.write_meta(meta)
        return summary
    except KeyboardInterrupt:
        meta.update(status="INTERRUPTED", end=now(), duration_s=round(time.time() - started, 3))
        _final_meta(rd, meta)
        raise
    except BaseException as e:
        root = output_error_root(e, [rd.path, rc.runner.cache_dir])
        meta.update(status="FAILED", end=now(), duration_s=round(time.time() - started, 3),
                    error=f"{type(e).__name__}: {e}")
        if root is None:  # output errors are no bug: their reason is the whole story (and a full disk has no room)
            meta["traceback"] = traceback.format_exc()[-4000:]
        _final_meta(rd, meta)
        if root is not None:
            what = "run directory" if root == rd.path.resolve() else "runner.cache_dir"
            raise RunDirUnwritable(rd.path if what == "run directory" else rc.runner.cache_dir, e, code=1,
                                   what=what) from e
        raise
    finally:
        for r in (run.recorders if run is not None else []):
            try:
                r.close()
            except Exception:  # noqa: BLE001 - closing must not mask the run's own error
                pass


def _final_meta(rd: RunDir, meta: dict) -> None:
    """meta.json with the final status where it can still be written (a full disk may refuse even that)."""
    try:
        rd.write_meta(meta)
    except OSError:
        pass


def _build(rc: RunConfig, rd: RunDir, meta: dict, quiet: bool, trace, resume: bool, built: tuple | None) -> Run:
    plant, scenario = built if built is not None else build_plant(rc)
    problem = control_problem(rc, plant)
    t0 = time.perf_counter()
    ctl, design, design_info = build_controller(rc, plant, problem, Path(rc.runner.cache_dir)
                                                if rc.runner.cache_dir else None)
    build_s = round(time.perf_counter() - t0, 4)
    cv = ControllerView.of(ctl)
    # a resume keeps the design.json of the iterations on disk (their replay checks the design); rewriting it would
    # record the resume's cache hit and build time, and a resume refused by the replay would change the run
    kept = resume and (rd.path / RunDir.DESIGN).is_file()
    if design is not None and not kept:
        rd.write_json(RunDir.DESIGN, {**design.to_json(), **design_info, "build_s": build_s})
    elif cv.design_info and not kept:  # a controller's own offline design (e.g. the ch. 4 LMI)
        rd.write_json(RunDir.DESIGN, {**cv.design_info, "build_s": build_s})
    mod = problem.model
    pv = PlantView.of(plant, mod)
    columns = StepColumns(pv.state_names, tuple(mod.input_names), tuple(mod.param_names), tuple(mod.state_names),
                          tuple(mod.state_names) if pv.projected else None, cv.tube_horizon,
                          tuple(cv.extra_columns), cv.multi_trial,
                          tuple(mod.state_names) if pv.reference is not None else None)
    run = Run(rc, rd, meta, pv, scenario, problem, cv, design, columns, trace=trace)
    if rc.logging.parquet:
        run.recorders.append(Parquet(rd, run.run_id, columns, {"controller": rc.controller.name,
                                                                "plant": rc.plant.name, "seed": rc.seed}))
    if rc.logging.rerun:
        run.recorders.append(Recording(run, resume))
    return run


def _loop(run: Run, done: int, quiet: bool) -> dict:
    """Every iteration; iterations below `done` are on disk already (resume): replayed, checked, not logged."""
    from ..analysis.metrics import run_summary
    rc, pv = run.rc, run.plant
    nan = np.full(len(pv.state_names), np.nan)  # iteration 0 starts from the plant's initial state (`_start`)
    state = _State(nan, nan.copy())
    iters, all_rows = [], []
    progress = _progress(rc, quiet)
    failure = None
    try:
        for it in range(rc.runner.iterations):
            rows, isum, failure = _iteration(run, it, state, replay=it < done, progress=progress)
            iters.append(isum)
            all_rows.extend(rows)
            if failure is not None:  # the run stops: the state (and what was learned from it) is not usable
                run.meta["failure"] = failure
                break
            run.meta.update(iterations_done=it + 1, **({} if it < done else {"heartbeat": now()}))
            if it >= done:
                run.rd.write_meta(run.meta)
    finally:
        if progress:
            progress.stop()
    try:
        changes = _call("scenario_error", f"{rc.scenario.name}.changes", run.scenario.changes)
    except Fault as f:
        changes, failure = [], failure or _failure(all_rows[-1], f.kind, f.message, mark=False)
        run.meta["failure"] = failure
    summary = run_summary(all_rows, iters, run.problem.model.param_names, run.problem, run.design, run.ctl.qp_size,
                          rc, changes=changes, units=units_of(run.problem.model))
    if failure is not None:
        summary.update(status="FAILED", failure=failure)
    run.rd.write_json(RunDir.SUMMARY, summary)
    _warn_infeasible_start(run, all_rows)
    for r in list(run.recorders):
        fault = _recorder_call(run, r, "finish", run, summary, all_rows[-1], state.gstep)
        if fault is not None and failure is None:  # after the last step: summary.json says so, the rows stay
            failure = run.meta["failure"] = _failure(all_rows[-1], *fault, mark=False)
            summary.update(status="FAILED", failure=failure)
            run.rd.write_json(RunDir.SUMMARY, summary)
    if failure is not None:
        raise RunFailed(failure, summary)
    return summary


def _call(kind: str, who: str, fn, *args):
    """`fn(*args)`; an exception of it is the named failure `kind` (`Fault`: `<who> raised <Type>: <message>`)."""
    try:
        return fn(*args)
    except Exception as e:  # noqa: BLE001 - whatever the plant, scenario or controller raises: a failed step
        raise Fault(kind, f"{who} raised {type(e).__name__}: {e}") from None


def _vector(value, n: int, who: str, what: str) -> np.ndarray:
    """What a plant returned, as the float vector of length `n` the loop needs, else `Fault` (plant_error)."""
    try:
        v = np.asarray(value, float)
    except (TypeError, ValueError):
        raise Fault("plant_error", f"{who} returned {what} that is not numeric ({type(value).__name__})") from None
    if v.shape != (n,):
        raise Fault("plant_error", f"{who} returned {what} of shape {v.shape}, expected ({n},)")
    return v


def _failure(row: dict, kind: str, message: str, mark: bool = True) -> dict:
    """The failure object of `row`'s step; `mark`: the row becomes the failed step's (no solution, nothing
    certified)."""
    if mark:
        row.update(solver_status=kind, solved=False, violated=True)
    return {"kind": kind, "iteration": int(row["iteration"]), "step": int(row["step"]),
            "trial": int(row.get("trial", 0) or 0), "t": float(row["t"]), "message": message}


def _recorder_call(run: Run, r: Recorder, method: str, *args) -> tuple[str, str] | None:
    """`r.method(*args)`; a recorder's exception is (`recorder_error`, message) and the recorder is dropped (not
    called again); a `Fault` it relays (the scenario's events) is returned as it is. Output that cannot be written
    (OSError) is no recorder bug: it ends the run as such (docs/outputs.md)."""
    try:
        getattr(r, method)(*args)
    except OSError:
        raise
    except Fault as f:
        return f.kind, f.message
    except Exception as e:  # noqa: BLE001 - a recorder's bug ends the run as a named failed step
        run.recorders.remove(r)
        try:
            r.close()
        except Exception:  # noqa: BLE001 - it failed already; its own error is the one reported
            pass
        return "recorder_error", f"{type(r).__name__}.{method} raised {type(e).__name__}: {e}"
    return None


def infeasible_start(rows: list[dict]) -> int:
    """The number of leading steps of the first iteration whose QP was not solved (the run began on the
    controller's fallback: a tube MPC's guarantee assumes a feasible first plan; docs/metrics.md)."""
    first = [r for r in rows if r["iteration"] == (rows[0]["iteration"] if rows else 0)]
    return next((i for i, r in enumerate(first) if r["solved"]), len(first))


def _warn_infeasible_start(run: Run, rows: list[dict]) -> None:
    n = infeasible_start(rows)
    if n:
        print(f"rlc: warning: {run.rc.controller.name} had no feasible plan for the first {n} step(s) of the run "
              f"(fallback input from the start; the tube guarantee assumes a feasible first plan): start nearer the "
              "first set-point (plant.x0) or give it a reachable one", file=sys.stderr, flush=True)


def _iteration(run: Run, it: int, st: _State, replay: bool, progress) -> tuple[list[dict], dict, dict | None]:
    """One iteration: trials of `steps` steps until the controller asks for no more, then its summary; a failed
    step (`_step`) ends it there (its row is the last one) and is returned as the third element."""
    rc, pv, ctl = run.rc, run.plant, run.ctl.ctl
    steps, dt, rng, rows = rc.runner.steps, run.problem.model.dt, np.random.default_rng([rc.seed, it]), []
    failure = None
    for trial in range(MAX_TRIALS):
        start_failure = _start(run, it, st)
        st.x_ref = None  # the set-point is handed over again at the iteration's first step
        xs, us, costs = [st.x.copy()], [], []
        t_base = 0.0 if rc.runner.reset == "reset" else it * steps * dt
        for k in range(steps):
            t = st.t_run if pv.duration is not None else t_base + k * dt
            rec, fail = _step(run, it, k, trial, t, st, rng, dt, start_failure)
            row = run.columns.row(run.run_id, rec)
            for r in ([] if replay else list(run.recorders)):
                fault = _recorder_call(run, r, "step", rec, row)
                fail = fail or fault
            if fail is not None:  # the failed step: no solution, and no constraint satisfaction to certify
                failure = _failure(row, *fail)
            rows.append(row)
            if run.trace is not None:
                run.trace.append(row)
            if pv.projected:
                xs[-1] = rec.y.copy()  # the controller's trace holds what it measured
            xs.append(rec.x_next_model)
            us.append(rec.u.copy())
            costs.append(rec.stage_cost)
            if progress:
                progress.advance()
            if failure is not None:
                break
        if failure is not None:
            break
        try:
            again = _call("controller_error", f"{rc.controller.name}.end_iteration", ctl.end_iteration,
                          IterationTrace(it, np.array(xs), np.array(us), np.array(costs)))
        except Fault as f:
            failure = _failure(rows[-1], f.kind, f.message)
            break
        if not again:
            break
        if not run.ctl.multi_trial or rc.runner.reset != "reset":
            raise RuntimeError(f"{rc.controller.name} asked for another trial in iteration {it}, which needs "
                               "runner.reset=reset and a controller declaring multi_trial")
    else:
        raise RuntimeError(f"{rc.controller.name}: more than {MAX_TRIALS} trials in iteration {it}")
    isum, failure = _end_iteration(run, it, rows, st.x, replay, failure)
    return rows, isum, failure


def _start(run: Run, it: int, st: _State) -> tuple[str, str] | None:
    """A trial's start: the plant's initial state (at iteration 0, and at every trial under runner.reset=reset),
    then the controller's `reset`. (kind, message) if either raised or the state has the wrong shape: the trial's
    step 0 is then the failed step, from a NaN state (docs/outputs.md, "Guards, readers and signals")."""
    rc, pv = run.rc, run.plant
    if it == 0 or rc.runner.reset == "reset":
        st.x_prev, st.t_run = np.full(len(pv.state_names), np.nan), 0.0
        who = f"{rc.plant.name}.initial_state"
        try:
            st.x = _vector(_call("plant_error", who, pv.plant.initial_state), len(pv.state_names), who, "a state")
        except Fault as f:
            st.x = st.x_prev.copy()
            return f.kind, f.message
        st.x_prev = st.x.copy()
    try:
        _call("controller_error", f"{rc.controller.name}.reset", run.ctl.ctl.reset, st.x.copy(), it)
    except Fault as f:
        return f.kind, f.message
    return None


def _step(run: Run, it: int, k: int, trial: int, t: float, st: _State, rng, dt: float,
          start_failure: tuple[str, str] | None = None) -> tuple[StepRecord, tuple[str, str] | None]:
    """Measure, decide, simulate; the record of the step (the state advances in `st`) and its failure, if any:
    (kind, message) for a non-finite state (at the start of the step or after it), parameter or input, a
    controller exception, or a plant that raised or returned the wrong shape (docs/outputs.md, "Failed steps"), or
    `start_failure`, the trial's start that failed (`_start`). After a failure nothing more is simulated."""
    pv, problem, plant = run.plant, run.problem, run.rc.plant.name
    mod = problem.model
    n_model, n_u = len(run.model_state_names), len(mod.input_names)
    st.gstep += 1
    x = st.x
    fail = start_failure
    try:
        th_true = _call("plant_error", f"{plant}.theta_true", pv.plant.theta_true, t)
        if np.asarray(th_true, float).size != len(mod.param_names):
            _vector(th_true, len(mod.param_names), f"{plant}.theta_true", "a parameter")
        xc = _vector(_call("plant_error", f"{plant}.project", pv.project, x), n_model, f"{plant}.project",
                     "a state") if pv.projected else x  # the truth in the controller's coordinates
        y = _vector(_call("plant_error", f"{plant}.measure", pv.measure, x, rng), n_model, f"{plant}.measure",
                    "a measurement") if pv.measure is not None else xc
    except Fault as f:
        fail = fail or (f.kind, f.message)
        th_true = np.full(len(mod.param_names), np.nan)
        xc = y = np.full(n_model, np.nan)
    fail = fail or \
        _nonfinite("nonfinite_state", "the state", (pv.state_names, x), (run.model_state_names, y)) or \
        _nonfinite("nonfinite_parameter", "the true parameter", (mod.param_names, th_true))
    dec = None
    try:
        x_ref = _reference(run, st, t)
    except Fault as f:  # the plant's schedule or the controller's set_reference raised: a named failed step
        fail = fail or (f.kind, f.message)
        x_ref = np.full(np.shape(run.problem.x_ref), np.nan)
    if fail is None:
        try:
            dec = run.ctl.ctl.step(k, y)
        except Exception as e:  # noqa: BLE001 - a controller's exception: its fallback, else the step fails
            fail = ("controller_error", f"{run.rc.controller.name}.step raised {type(e).__name__}: {e}")
            dec = _fall_back(run, k, y, fail[1]) if run.ctl.fallback is not None else None
            fail = None if dec is not None else fail
    u = np.asarray(dec.u, float) if dec is not None else np.full(n_u, np.nan)
    info = (dec.info if dec is not None else StepInfo()).with_prior(problem.theta_lo, problem.theta_hi)
    if fail is None:
        names = mod.param_names
        fail = _nonfinite("nonfinite_input", "the input", (mod.input_names, u)) or \
            _nonfinite("nonfinite_parameter", "the controller's parameter set",
                       *((names, np.asarray(v, float)) for v in (info.theta_hat, info.theta_lo, info.theta_hi)))
    margins = problem.constraints.margins(xc, u)  # the controller's decision is audited, not the actuator's clip
    u_app, stage, x_next, w, force, x_next_model = np.full(n_u, np.nan), float("nan"), None, None, None, None
    try:
        u_app = _vector(_call("plant_error", f"{plant}.saturate", pv.plant.saturate, u), n_u, f"{plant}.saturate",
                        "an input")
        if fail is None:
            stage = _stage_cost(run, x, u_app, st.x_prev, t, xc, th_true, x_ref)
            x_next, w = _simulated(_call("plant_error", f"{plant}.simulate", pv.plant.simulate, x, u, t, rng),
                                   len(pv.state_names), len(run.columns.w_names), f"{plant}.simulate")
            fail = _nonfinite("nonfinite_state", f"the state after step {k}", (pv.state_names, x_next))
            if pv.projected:
                x_next_model = _vector(_call("plant_error", f"{plant}.project", pv.project, x_next), n_model,
                                       f"{plant}.project", "a state")
        force = _call("plant_error", f"{plant}.force", pv.force, t) if pv.force is not None else None
    except Fault as f:
        fail = fail or (f.kind, f.message)
        stage, x_next, x_next_model = float("nan"), None, None
    if x_next is None:
        x_next, w = np.asarray(x, float).copy(), np.full(len(run.columns.w_names), np.nan)
    rec = StepRecord(it, k, t, trial, x, y, u, u_app, w, th_true, info, stage, margins, xc, st.gstep,
                     force,  # scenario events: the Recording asks
                     x_ref=x_ref if pv.reference is not None else None)
    if x_next_model is None:
        x_next_model = np.full(n_model, np.nan) if pv.projected else x_next.copy()
    rec.x_next_model = x_next_model
    st.x_prev, st.x = x, x_next
    st.t_run += float(pv.duration(u_app)) if pv.duration is not None and fail is None else dt
    return rec, fail


def _stage_cost(run: Run, x, u_app, x_prev, t, xc, th_true, x_ref) -> float:
    """The step's stage cost: the plant's own (`EconomicCost`, guarded: plant_error), else the tracking cost."""
    pv = run.plant
    if pv.stage_cost is None:
        return _tracking_cost(run.problem, pv.steady_input, xc, u_app, th_true, x_ref)
    who = f"{run.rc.plant.name}.stage_cost"
    value = _call("plant_error", who, pv.stage_cost, x, u_app, x_prev, t)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise Fault("plant_error", f"{who} returned {type(value).__name__}, not a number") from None


def _simulated(result, n: int, n_w: int, who: str) -> tuple[np.ndarray, np.ndarray]:
    """What `simulate` returned, checked: a pair (x_next of the truth's n states, w of n_w entries)."""
    try:
        x_next, w = result
    except (TypeError, ValueError):
        raise Fault("plant_error", f"{who} returned {type(result).__name__}, not a (state, disturbance) "
                                   "pair") from None
    return _vector(x_next, n, who, "a state"), _vector(w, n_w, who, "a disturbance")


def _reference(run: Run, st: _State, t: float) -> np.ndarray:
    """The set-point at t; a varying one (`ReferenceSchedule`) is handed to the controller when it changes
    (`ReferenceTracking.set_reference`; the preflight refuses a controller without it). Either call raising, or a
    schedule returning no vector of the model's size, is `Fault` (plant_error, controller_error)."""
    pv = run.plant
    if pv.reference is None:
        return run.problem.x_ref
    who = f"{run.rc.plant.name}.reference"
    x_ref = _vector(_call("plant_error", who, pv.reference, t), np.size(run.problem.x_ref), who, "a set-point")
    if st.x_ref is None or not np.array_equal(x_ref, st.x_ref):
        if run.ctl.set_reference is None:
            raise RuntimeError(f"{run.rc.controller.name} cannot follow a varying set-point (no set_reference)")
        _call("controller_error", f"{run.rc.controller.name}.set_reference", run.ctl.set_reference, x_ref.copy())
        st.x_ref = x_ref
    return x_ref


def _fall_back(run: Run, k: int, y, error: str):
    """The controller's `Fallback` after its step raised `error`; the row's solver_status says so (None: the
    fallback raised too, and the step fails with the first error)."""
    try:
        dec = run.ctl.fallback(k, y)
    except Exception:  # noqa: BLE001 - no second chance: the run fails with the step's error
        return None
    dec.info.update(solved=False, status=f"controller_error_fallback: {error}"[:500], fallback=True)
    return dec


def _nonfinite(kind: str, what: str, *named) -> tuple[str, str] | None:
    """(kind, message naming the first non-finite entries) if any of the (names, values) pairs is not finite."""
    for names, values in named:
        v = np.asarray(values, float).ravel()
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            shown = ", ".join(f"{names[i] if i < len(names) else i} = {v[i]}" for i in bad[:4])
            return kind, f"{what} is not finite ({shown})"
    return None


def _tracking_cost(problem: ControlProblem, steady_input, xc, u_app, th_true, x_ref=None) -> float:
    """(x - x_ref)' Q (x - x_ref) + (u - u_ss(theta*))' R (u - u_ss(theta*)) at the step's set-point (problem.x_ref
    unless the reference varies); a model without `steady_input` (PlantView.steady_input None: control-affine) has
    no u_ss, its input itself is penalised."""
    mod = problem.model
    x_ref = problem.x_ref if x_ref is None else x_ref
    uss = steady_input(th_true, x_ref) if steady_input is not None else np.zeros(mod.m)
    dx, du = xc - x_ref, u_app - uss
    return float(dx @ problem.Q @ dx + du @ problem.R @ du)


def _end_iteration(run: Run, it: int, rows: list[dict], x_end, replay: bool, failure: dict | None = None
                   ) -> tuple[dict, dict | None]:
    """The iteration's summary row, written by every recorder (or checked against the files when replayed), and the
    iteration's failure. A failed iteration's row has `status` = the failure kind; its end-of-iteration values
    (terminal cost, the controller's iteration info and arrays) are not computed from a non-finite state. A plant,
    controller or recorder that fails here fails the iteration's last step."""
    from ..analysis.metrics import iteration_summary
    pv, cv, names = run.plant, run.ctl, run.problem.model.param_names
    isum = iteration_summary(rows, names)
    arrays, visuals = None, None

    def fail_last(kind: str, message: str) -> dict:
        f = _failure(rows[-1], kind, message)
        isum.clear()
        isum.update(iteration_summary(rows, names), status=kind)
        return f
    if failure is not None:
        isum["status"] = failure["kind"]
    else:
        try:
            arrays, visuals = _iteration_values(run, isum, rows, x_end), cv.iteration_visuals
        except Fault as f:
            failure, arrays = fail_last(f.kind, f.message), None
    if replay:
        _check_replay(run.rd, it, rows, pv.state_names, run.problem.model.input_names)
        for r in run.recorders:
            r.replayed(isum)
        return isum, failure
    # the parquet files last: a failure of another recorder is then in the step file and iterations.parquet
    for r in sorted(run.recorders, key=lambda r: isinstance(r, Parquet)):
        fault = _recorder_call(run, r, "iteration", it, isum, arrays, visuals if failure is None else None)
        if fault is not None and failure is None:
            failure = fail_last(*fault)
    return isum, failure


def _iteration_values(run: Run, isum: dict, rows: list[dict], x_end) -> dict | None:
    """The end-of-iteration values of a finished iteration, added to `isum`; the controller's arrays, if any."""
    pv, cv, plant, ctl = run.plant, run.ctl, run.rc.plant.name, run.rc.controller.name
    if pv.terminal_cost is not None:  # V_f(x_{n_t - 1}) of an economic batch cost (4.5)
        isum["terminal_cost"] = float(_call("plant_error", f"{plant}.terminal_cost", pv.terminal_cost, x_end))
        isum["cost"] += isum["terminal_cost"]
        isum.update({f"x_final_{s}": float(x_end[i]) for i, s in enumerate(pv.state_names)})
    if cv.multi_trial:
        isum["trials"] = int(rows[-1]["trial"]) + 1
    for key, val in _call("controller_error", f"{ctl}.iteration_info", cv.iteration_info).items():
        isum[key if key not in isum else f"ctl_{key}"] = val
    arrays = _call("controller_error", f"{ctl}.iteration_arrays", cv.iteration_arrays)  # e.g. learned sets
    if arrays and pv.audit_sets is not None:  # the truth checked against them (plant side)
        isum["set_audit_margin"] = _call("plant_error", f"{plant}.audit_sets", pv.audit_sets, arrays)
    return arrays


def _check_replay(rd: RunDir, it: int, rows: list[dict], sn, un) -> None:
    """A replayed iteration must reproduce its parquet (else the code, config or environment changed)."""
    import pyarrow.parquet as pq
    t = pq.read_table(rd.step_file(it)).to_pydict()
    if len(t["step"]) != len(rows):
        raise RuntimeError(f"resume: iteration {it} on disk has {len(t['step'])} steps, the config {len(rows)}")
    for col in [f"x_{s}" for s in sn] + [f"u_{s}" for s in un]:
        dev = float(np.max(np.abs(np.asarray(t[col]) - np.array([r[col] for r in rows]))))
        if dev > 1e-9:
            raise RuntimeError(f"resume: replaying iteration {it} does not reproduce its parquet ({col} differs by "
                               f"{dev:.3g}); the code, the config or the environment changed since the run started")


def _progress(rc: RunConfig, quiet: bool):
    """A single run's progress (runner/progress.RunProgress): a bar in a terminal, a line every 10 s elsewhere;
    none when quiet (a sweep's job: the sweep shows its own) or runner.progress=never."""
    from .progress import RunProgress
    mode = rc.runner.progress
    if quiet or mode == "never":
        return None
    total = rc.runner.iterations * rc.runner.steps
    return RunProgress(f"{rc.controller.name} ({rc.plant.name}, {rc.scenario.name}, seed {rc.seed})", total,
                       tty=sys.stdout.isatty())
