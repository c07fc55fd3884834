"""Rerun recording of a run (rerun-sdk 0.41): one RecordingStream per run, saved to `recording.rrd`.

Timelines: `step` (global, monotone over iterations), `sim_time` (seconds within the iteration), `iteration`.
Entity paths (docs/outputs.md):

    /state/<x>                 Scalars, with /state/<x>/bounds (lower, upper) and /state/<x>/reference
    /input/<u>                 Scalars (commanded), /input/<u>/bounds
    /parameter/<p>/true|hat|lower|upper     theta_true against the learned interval and theta_hat
    /tube/s_mean, /tube/size   mean tube size over the horizon; the tube s_l along the horizon (BarChart)
    /solver/solve_ms, /solver/iterations
    /world/quadrotor           3D pose (Transform3D + body box + thrust arrow), /world/reference, /world/limits,
                               /world/prediction (the planned tube centre along the horizon)
    /log                       TextLog: run start/end, infeasible solves, set inconsistency, scenario events

Flushed at the end of every iteration, so a killed run keeps every finished iteration readable.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb


class RerunSink:
    def __init__(self, path: Path, run_id: str, state_names, input_names, param_names, x_bounds, u_bounds,
                 x_ref, properties: dict, log_horizon: bool = True, deterministic: bool = False, pose=None):
        self.rec = rr.RecordingStream(application_id="rlc", recording_id=run_id, send_properties=not deterministic)
        if deterministic:
            self.rec.set_log_time_enabled(False)
            self.rec.set_log_tick_enabled(False)
        self.rec.save(str(path))
        self.sn, self.un, self.pn = list(state_names), list(input_names), list(param_names)
        self.log_horizon = log_horizon
        self.pose = pose  # plant.pose(x) -> [x, y, z] for the 3D view (plants without one get no 3D view)
        self.x_ref = np.asarray(x_ref, float)
        rec = self.rec
        if not deterministic:
            rec.send_property("config", rr.AnyValues(**{k: str(v) for k, v in properties.items()}))
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for s in self.sn:
            rec.log(f"/state/{s}", rr.SeriesLines(names=s, colors=[[31, 119, 180]]), static=True)
            rec.log(f"/state/{s}/bounds", rr.SeriesLines(names=["lower", "upper"], colors=[[200, 50, 50]] * 2),
                    static=True)
            rec.log(f"/state/{s}/reference", rr.SeriesLines(names="reference", colors=[[120, 120, 120]]),
                    static=True)
        for s in self.un:
            rec.log(f"/input/{s}", rr.SeriesLines(names=s, colors=[[44, 160, 44]]), static=True)
            rec.log(f"/input/{s}/bounds", rr.SeriesLines(names=["lower", "upper"], colors=[[200, 50, 50]] * 2),
                    static=True)
        for p in self.pn:
            for k, col in (("true", [0, 0, 0]), ("hat", [255, 127, 14]), ("lower", [31, 119, 180]),
                           ("upper", [31, 119, 180])):
                rec.log(f"/parameter/{p}/{k}", rr.SeriesLines(names=f"{p} {k}", colors=[col]), static=True)
        rec.log("/solver/solve_ms", rr.SeriesLines(names="solve ms"), static=True)
        rec.log("/solver/iterations", rr.SeriesPoints(names="QP iterations"), static=True)
        rec.log("/tube/s_mean", rr.SeriesLines(names="mean tube size"), static=True)
        self.x_bounds = (np.asarray(x_bounds[0], float), np.asarray(x_bounds[1], float))
        self.u_bounds = (np.asarray(u_bounds[0], float), np.asarray(u_bounds[1], float))
        rec.send_blueprint(self._blueprint())

    def _blueprint(self):
        state_views = [rrb.TimeSeriesView(origin=f"/state/{s}", name=s) for s in self.sn]
        input_views = [rrb.TimeSeriesView(origin=f"/input/{s}", name=s) for s in self.un]
        param_views = [rrb.TimeSeriesView(origin=f"/parameter/{p}", name=f"Theta_k: {p}") for p in self.pn]
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(rrb.Spatial3DView(origin="/world", name="quadrotor"),
                             rrb.TextLogView(origin="/log", name="events"), row_shares=[3, 1]),
                rrb.Vertical(*state_views, *input_views),
                rrb.Vertical(*param_views, rrb.BarChartView(origin="/tube/size", name="tube s_l over the horizon"),
                             rrb.TimeSeriesView(origin="/tube/s_mean", name="mean tube size"),
                             rrb.TimeSeriesView(origin="/solver", name="solver")),
                column_shares=[2, 2, 2]),
            rrb.TimePanel(timeline="step"), collapse_panels=True)

    def set_time(self, iteration: int, global_step: int, t: float) -> None:
        self.rec.set_time("iteration", sequence=iteration)
        self.rec.set_time("step", sequence=global_step)
        self.rec.set_time("sim_time", duration=t)

    def event(self, text: str, level: str = "INFO") -> None:
        self.rec.log("/log", rr.TextLog(text, level=getattr(rr.TextLogLevel, level)))

    def step(self, row: dict, x, u, info: dict) -> None:
        rec = self.rec
        for i, s in enumerate(self.sn):
            rec.log(f"/state/{s}", rr.Scalars(float(x[i])))
            rec.log(f"/state/{s}/bounds", rr.Scalars([float(self.x_bounds[0][i]), float(self.x_bounds[1][i])]))
            rec.log(f"/state/{s}/reference", rr.Scalars(float(self.x_ref[i])))
        for i, s in enumerate(self.un):
            rec.log(f"/input/{s}", rr.Scalars(float(u[i])))
            rec.log(f"/input/{s}/bounds", rr.Scalars([float(self.u_bounds[0][i]), float(self.u_bounds[1][i])]))
        for p in self.pn:
            rec.log(f"/parameter/{p}/true", rr.Scalars(row[f"theta_true_{p}"]))
            rec.log(f"/parameter/{p}/hat", rr.Scalars(row[f"theta_hat_{p}"]))
            rec.log(f"/parameter/{p}/lower", rr.Scalars(row[f"theta_lo_{p}"]))
            rec.log(f"/parameter/{p}/upper", rr.Scalars(row[f"theta_hi_{p}"]))
        rec.log("/solver/solve_ms", rr.Scalars(row["solve_ms"]))
        rec.log("/solver/iterations", rr.Scalars(float(row["qp_iterations"])))
        tube = info.get("tube_s")
        if tube is not None and np.all(np.isfinite(tube)):
            rec.log("/tube/s_mean", rr.Scalars(float(np.mean(tube))))
            rec.log("/tube/size", rr.BarChart(np.asarray(tube, float)))
        # 3D: the vehicle at its altitude, the reference, the predicted tube centre along the horizon
        if self.pose is None:
            return
        rec.log("/world/quadrotor", rr.Transform3D(translation=self.pose(x)))
        rec.log("/world/quadrotor/body", rr.Boxes3D(half_sizes=[[0.046, 0.046, 0.01]], colors=[[80, 80, 80]]))
        rec.log("/world/quadrotor/thrust", rr.Arrows3D(origins=[[0, 0, 0]], vectors=[[0, 0, 0.3 * float(u[0])]],
                                                       colors=[[44, 160, 44]]))
        if self.log_horizon:
            xp = info.get("x_pred")
            if xp is not None and np.all(np.isfinite(xp)):
                pts = [[0.05 * l, 0.0, float(xp[l, 0])] for l in range(xp.shape[0])]
                rec.log("/world/prediction", rr.LineStrips3D([pts], colors=[[255, 127, 14]]))

    def static_world(self, z_ref: float, z_min: float, z_max: float) -> None:
        self.rec.log("/world/reference", rr.Points3D([[0.0, 0.0, z_ref]], radii=0.01, colors=[[120, 120, 120]]),
                     static=True)
        self.rec.log("/world/limits", rr.LineStrips3D([[[-0.2, 0, z_min], [0.2, 0, z_min]],
                                                       [[-0.2, 0, z_max], [0.2, 0, z_max]]],
                                                      colors=[[200, 50, 50]]), static=True)

    def end_iteration(self) -> None:
        self.rec.flush()

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
