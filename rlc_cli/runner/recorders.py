"""The sinks of a run as a list of recorders: each gets every step record, every finished iteration and the end of
the run. `Parquet` writes steps/ and iterations.parquet, `Recording` the Rerun recording (sinks/)."""

from __future__ import annotations

import errno
import os
from contextlib import contextmanager

import numpy as np

from ..sinks.record import StepColumns, StepRecord
from .rundir import RunDir


class Fault(Exception):
    """A named failure of something the loop calls (runner.loop: the plant, the controller, the scenario, a
    recorder): `kind` is one of analysis.metrics.STEP_FAILURES, `message` says who raised what."""

    def __init__(self, kind: str, message: str):
        self.kind, self.message = kind, message
        super().__init__(f"{kind}: {message}")


class Recorder:
    """Does nothing; recorders override what they record."""

    def step(self, rec: StepRecord, row: dict) -> None: ...

    def iteration(self, it: int, isum: dict, arrays: dict | None, visuals) -> None: ...

    def replayed(self, isum: dict) -> None: ...

    def finish(self, run, summary: dict, last: dict, gstep: int) -> None: ...

    def close(self) -> None: ...


class Parquet(Recorder):
    def __init__(self, rd: RunDir, run_id: str, columns: StepColumns, props: dict):
        from ..sinks.parquet import ParquetSink
        self.sink = ParquetSink(rd.path, run_id, columns.schema(), props)
        self.replays = 0

    def step(self, rec, row):
        self.sink.step(row)

    def iteration(self, it, isum, arrays, visuals):
        self.sink.end_iteration(it, isum)
        if arrays:
            self.sink.iteration_arrays(it, arrays)

    def replayed(self, isum):
        self.sink.add_summary(isum)
        self.replays += 1

    def finish(self, run, summary, last, gstep):
        if self.replays:
            self.sink.write_iterations()  # a resumed run: the table covers the replayed iterations too


class Recording(Recorder):
    """The Rerun recording; on resume the earlier segment is kept aside and merged with the new one at the end."""

    def __init__(self, run, resume: bool):
        from ..sinks.rerun import RerunSink, recording_name
        from ..sinks.rrd import merge_recordings
        rd, rc, problem, pv = run.rd, run.rc, run.problem, run.plant
        self.merge, self.prev = merge_recordings, rd.recording_before_resume
        self.path, self.sink = rd.recording, None
        if resume and rd.recording.is_file():
            if self.prev.is_file():  # an earlier resume failed before merging: keep both of its segments
                merge_recordings([self.prev, rd.recording], self.prev)
            else:
                os.replace(rd.recording, self.prev)  # continued below in a new segment; merged at the end
        sn = run.model_state_names
        lo, hi = problem.x_bounds
        self.sink = RerunSink(
            rd.recording, run.run_id, sn, problem.model.input_names, problem.model.param_names, (lo, hi),
            problem.u_bounds, problem.x_ref, run.properties, log_horizon=rc.logging.rerun_horizon,
            pose=pv.pose, tube_every=rc.logging.rerun_tube_every,
            extra_paths=run.ctl.extra_columns, rotors=pv.rotors,
            full_state_names=pv.state_names if pv.projected else None,
            pred_axes={ax: sn.index(nm) for ax, nm in enumerate(("x", "y", "z")) if nm in sn} or None,
            tube_support=_tube_support(run.design, sn),
            tube_plane=_tube_plane(tube_pair(rc.logging.tube_states, pv.tube_states, sn)
                                   if run.ctl.tube_horizon is not None else None, run.design, sn),
            scene=pv.scene, name=recording_name(rc.controller.name, rc.scenario.name, rc.seed),
            timeline="sim_time" if rc.runner.iterations == 1 else "step")  # seconds; sim_time restarts per iteration
        self.scenario, self.dt = run.scenario, float(problem.model.dt)  # its events are logged here, not per step
        self.scenario_name = rc.scenario.name
        self._start(run, sn, lo, hi)

    def _start(self, run, sn, lo, hi):
        s, rc, d = self.sink, run.rc, run.design
        if run.plant.pose is not None and "z" in sn:  # the altitude's reference point and limit lines (a posed
            iz = sn.index("z")  # plant without a state named z has none to draw)
            s.static_world(float(run.problem.x_ref[iz]), float(lo[iz]), float(hi[iz]))
        s.set_time(0, 0, 0.0)
        if run.plant.truth_visuals is not None:
            s.visuals(run.plant.truth_visuals())
        s.event(f"run {run.run_id}: {rc.controller.name} on {rc.plant.name}, scenario {rc.scenario.name}")
        if d is not None and d.s_stationary >= d.a_f:
            s.event(f"stationary tube {d.s_stationary:.3f} >= terminal scaling a_f {d.a_f:.3f} at the prior: the tube "
                    "MPC may be infeasible near the reference until learning shrinks the set (fallback inputs then, "
                    "each counted as an infeasible QP)", "WARN")
        if d is not None and np.isfinite(d.terminal_lhs) and not d.terminal_invariant:
            s.event(f"terminal set not invariant at the prior (bound {d.terminal_lhs:.3f} > a_f {d.a_f:.3f}); "
                    f"invariant once eta <= {d.eta_invariant:.4g}", "WARN")

    def step(self, rec, row):
        s, it, k = self.sink, rec.iteration, rec.step
        s.set_time(it, rec.gstep, rec.t)
        s.step(row, rec.x_model, rec.u, rec.info, x_full=rec.x, wind=rec.wind)
        if not row["solved"]:
            s.event(f"QP {row['solver_status']} at iteration {it} step {k}; fallback input", "WARN")
        if not row["in_set"]:
            s.event(f"theta_true left Theta_k at iteration {it} step {k}", "ERROR")
        if row["sme_infeasible"]:
            lo, hi = rec.info.theta_lo, rec.info.theta_hi
            what = (f"reinflated to [{', '.join(f'{v:.4g}' for v in lo)}] .. [{', '.join(f'{v:.4g}' for v in hi)}]"
                    if rec.info.sme_reinflated else "set kept")
            s.event(f"breach: set-membership update infeasible at iteration {it} step {k}, the data falsify Theta_k "
                    f"({what})", "ERROR")
        try:
            events = list(self.scenario.events(rec.t - self.dt, rec.t))  # the scenario's events in (t - dt, t]
        except Exception as e:  # noqa: BLE001 - the scenario's failure, not the recording's: the step fails
            raise Fault("scenario_error", f"{self.scenario_name}.events raised {type(e).__name__}: {e}") from None
        for ev in events:
            s.event(str(ev), "WARN")

    def iteration(self, it, isum, arrays, visuals):
        with self._writing():
            self.sink.iteration_summary(isum)
            if visuals is not None:
                self.sink.visuals(visuals())
            self.sink.end_iteration()

    def finish(self, run, summary, last, gstep):
        with self._writing():
            self.sink.set_time(int(last["iteration"]), gstep, float(last["t"]))
            self.sink.event(f"run finished: cost {summary['total_cost']:.4g}, violations {summary['violations']}")
            if self.prev.is_file():
                self.close()
                run.meta["recording_merge"] = self.merge([self.prev, run.rd.recording], run.rd.recording)

    def close(self):
        if self.sink is not None:
            with self._writing():
                self.sink.close()
            self.sink = None

    @contextmanager
    def _writing(self):
        """Rerun's file writer stops on a failed write (full disk, file size limit) and the next flush raises a
        RuntimeError without the reason (Rerun logs it), or times out (sinks.rerun.FLUSH_TIMEOUT_S): an OSError of
        the recording instead, so the run ends as output that cannot be written (docs/outputs.md)."""
        try:
            yield
        except RuntimeError as e:
            if "File-writer" not in str(e) and "timed out" not in str(e):
                raise
            broken, self.sink = self.sink, None  # never flushed or closed again: each would fail or wait again
            _abandon(broken.rec)
            raise _recording_error(e, self.path) from e


def _abandon(rec) -> None:
    """A Rerun recording whose file writer stopped: every flush of it, including the one when it is freed and
    Rerun's flush-everything at exit, can wait forever, so it is never freed (a deliberate leak of one object;
    the process is ending with a failed run) and Rerun's exit hook is dropped."""
    import atexit
    import ctypes

    import rerun as rr
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(rec))
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(rec.inner))
    atexit.unregister(rr.rerun_shutdown)


def _recording_error(e: Exception, path) -> OSError:
    try:
        full = os.statvfs(os.path.dirname(path)).f_bavail == 0
    except OSError:
        full = False
    if full:
        return OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} (the Rerun recording stopped: {e})", str(path))
    return OSError(errno.EIO, f"the Rerun recording could not be written ({e}; Rerun's log above says why)",
                   str(path))


def tube_pair(setting, declared, state_names) -> tuple[str, str] | None:
    """`logging.tube_states` resolved to the pair of states the cross-sections are recorded in: an explicit pair as
    given; `auto` the plant's declared pair (`declared`, core.contracts.TubeStates), else both states of a 2-state
    model, else none; None (the off switch: null, [] or none) none."""
    if setting is None:
        return None
    if setting != "auto":
        return (str(setting[0]), str(setting[1]))
    if declared is not None:
        return (str(declared[0]), str(declared[1]))
    return (str(state_names[0]), str(state_names[1])) if len(state_names) == 2 else None


def _tube_plane(pair, design, state_names):
    """(indices of the pair, X0 projected on it, counter-clockwise) for drawing the planned cross-sections
    x_l + s_l X0 as polygons; None without a pair or without a tube design. The projection is exact: the hull of
    X0's projected vertices where they are enumerated (n <= 4), else core.polytope.projection_2d of
    X0 = {H_x x <= 1} (the 12-state block X0: the hull of one block's vertices, no LP), once per run."""
    if pair is None or design is None:
        return None
    idx = [state_names.index(nm) for nm in pair]
    if design.vertices is not None and len(design.vertices):
        from scipy.spatial import ConvexHull
        P = np.asarray(design.vertices, float)[:, idx]
        return idx, P[ConvexHull(P).vertices]
    from ..core.polytope import Polytope, projection_2d
    return idx, projection_2d(Polytope(design.H_x, np.ones(design.H_x.shape[0])), idx)


def _tube_support(design, state_names) -> dict:
    """Support of X0 below/above along the position states (x, y, z) for drawing tube cross-sections."""
    if design is None:
        return {}
    idx = [i for i, nm in enumerate(state_names) if nm in ("x", "y", "z")]
    if design.vertices is not None and len(design.vertices):
        V = np.asarray(design.vertices, float)
        return {i: (float(np.max(-V[:, i])), float(np.max(V[:, i]))) for i in idx}
    from ..core.polytope import Polytope  # no vertices (n > 4): two LPs per position state
    X0 = Polytope(design.H_x, np.ones(design.H_x.shape[0]))
    E = np.eye(design.H_x.shape[1])
    return {i: (float(X0.support(-E[i])), float(X0.support(E[i]))) for i in idx}
