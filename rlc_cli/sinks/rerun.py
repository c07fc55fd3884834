"""Rerun recording of a run (rerun-sdk 0.41): one RecordingStream per run, saved to `recording.rrd`.

Timelines: `step` (global, monotone over iterations), `sim_time` (seconds within the iteration), `iteration`.
Entity paths (docs/outputs.md):

    /state/<x>                 Scalars, with /state/<x>/bounds (lower, upper) and /state/<x>/reference
    /input/<u>                 Scalars (commanded), /input/<u>/bounds
    /parameter/<p>/true|hat|lower|upper     theta_true against the learned interval and theta_hat
    /tube/s_mean, /tube/size   mean tube size over the horizon (every step); the tube s_l along the horizon
                               (BarChart, every `logging.rerun_tube_every`-th step)
    /solver/solve_ms, /solver/iterations
    /world/quadrotor           3D pose (Transform3D + body box + thrust arrow), /world/reference, /world/limits,
                               /world/prediction (the planned tube centre along the horizon), /world/tube (its
                               boxes along the horizon, hidden when the viewer opens) and /world/tube_next (the
                               box of the next step), the three at the same steps (every `rerun_tube_every`-th)
    /log                       TextLog: run start/end, infeasible solves, set inconsistency, scenario events

Steps are buffered and sent as columns (`rr.send_columns`) at the end of every iteration, then flushed: a killed run
keeps every finished iteration readable, and per-step logging costs a few list appends (the state, input and row
scalars as one array each; the planned tube boxes computed as arrays) instead of ~20 log calls. The timelines are
set on the stream only where something is logged directly (events, the bar chart), not every step
(docs/performance.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

if TYPE_CHECKING:
    from ..core.contracts import StepInfo

# a flush waits at most this long: Rerun's file writer that stopped on a failed write (full disk) can leave a flush
# waiting forever; the timeout raises instead (runner.recorders names it as output that cannot be written)
FLUSH_TIMEOUT_S = 60.0


class RerunSink:
    def __init__(self, path: Path, run_id: str, state_names, input_names, param_names, x_bounds, u_bounds,
                 x_ref, properties: dict, log_horizon: bool = True, deterministic: bool = False, pose=None,
                 tube_every: int = 5, extra_paths: dict | None = None, rotors=None, full_state_names=None,
                 pred_axes: dict | None = None, tube_support: dict | None = None, tube_plane=None, scene=None,
                 name: str | None = None, timeline: str = "step"):
        self.rec = rr.RecordingStream(application_id="rlc", recording_id=run_id, send_properties=not deterministic)
        if deterministic:
            self.rec.set_log_time_enabled(False)
            self.rec.set_log_tick_enabled(False)
        self.rec.save(str(path))
        if name:  # the recording's name in the viewer (recording_name: controller / scenario / seed)
            self.rec.send_recording_name(name)
        self.sn, self.un, self.pn = list(state_names), list(input_names), list(param_names)
        self.log_horizon = log_horizon
        self.pose = pose  # plant.pose(x) -> [x, y, z] for the 3D view (plants without one get no 3D view)
        self._buf: dict = {}
        self.tube_every = max(1, int(tube_every))  # the per-step bar chart is the one costly entity (~0.3 ms)
        self._now = (0, 0, 0.0)
        self.extra_paths = dict(extra_paths or {})  # a controller's own scalars: name -> entity path
        self.rotors = rotors  # plant.rotors(x_full, u) -> (positions (4,3), thrust vectors (4,3)), if it has rotors
        self.full_sn = list(full_state_names) if full_state_names else None  # the truth's states (/truth/<name>)
        # the plan in the 3D view: world axis -> controller state index (default: z is state 0, the altitude loop)
        self.pred_axes = dict(pred_axes) if pred_axes is not None else {2: 0}
        # tube cross-sections: controller state index -> (support of X0 below, above) along that state
        self.tube_support = dict(tube_support or {})
        self._path: list = []
        self.tube_plane = tube_plane  # (state indices (2,), X0's projected hull vertices) or None
        if tube_plane is not None:
            self._log_plane(*tube_plane)
        # plant.scene(x_full, u) -> {path under /world: ("strips", [(k, 3) arrays]) | ("points", (k, 3)) |
        # ("boxes", (centers (k, 3), half sizes (k, 3))) | ("arrows", (origins (k, 3), vectors (k, 3)))}: any plant's
        # own 3D picture (the cart-pendulum), logged per step
        self.scene, self.timeline = scene, timeline  # timeline: the time panel's when the viewer opens
        self._iter_series: set[str] = set()
        self._vis_roots: list[str] = []  # 2D views of a controller's per-iteration geometry (added when it arrives)
        self.x_ref = np.asarray(x_ref, float)
        # the row's scalars, in the order of one buffered row: (entity path, row key)
        self._row_paths = [(f"/parameter/{p}/{k}", f"{col}_{p}") for p in self.pn
                           for k, col in (("true", "theta_true"), ("hat", "theta_hat"), ("lower", "theta_lo"),
                                          ("upper", "theta_hi"))]
        self._row_paths += [("/solver/solve_ms", "solve_ms"), ("/solver/iterations", "qp_iterations")]
        self._row_paths += [(path, f"c_{name}") for name, path in self.extra_paths.items()]
        rec = self.rec
        if not deterministic:
            rec.send_property("config", rr.AnyValues(**{k: str(v) for k, v in properties.items()}))
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if pose is not None:
            rec.log("/world/quadrotor/body", rr.Boxes3D(half_sizes=[[0.046, 0.046, 0.01]], colors=[[80, 80, 80]]),
                    static=True)
            rec.log("/world/quadrotor/thrust", rr.Arrows3D.from_fields(colors=[[44, 160, 44]]), static=True)
            rec.log("/world/prediction", rr.LineStrips3D.from_fields(colors=[[255, 127, 14]]), static=True)
            rec.log("/world/path", rr.LineStrips3D.from_fields(colors=[[31, 119, 180]]), static=True)
            rec.log("/world/tube", rr.Boxes3D.from_fields(colors=[[255, 127, 14, 60]]), static=True)
            rec.log("/world/tube_next", rr.Boxes3D.from_fields(colors=[[255, 127, 14]]), static=True)
            rec.log("/world/wind", rr.Arrows3D.from_fields(colors=[[140, 140, 255]], labels=["wind"]), static=True)
            if rotors is not None:
                rec.log("/world/rotors", rr.Arrows3D.from_fields(colors=[[214, 39, 40]] * 4,
                                                                  labels=["M1", "M2", "M3", "M4"]), static=True)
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
        for name, path in self.extra_paths.items():
            rec.log(path, rr.SeriesLines(names=name), static=True)
        self.x_bounds = (np.asarray(x_bounds[0], float), np.asarray(x_bounds[1], float))
        self.u_bounds = (np.asarray(u_bounds[0], float), np.asarray(u_bounds[1], float))
        rec.send_blueprint(self._blueprint())


    def _log_plane(self, idx, hull) -> None:
        """What the cross-sections are drawn in, for readers of the file (`rlc plot --kind tube`): the state pair
        and X0's projected polygon, static."""
        hull = np.asarray(hull, float)
        self.rec.log("/tube/plane", rr.AnyValues(states=[self.sn[i] for i in idx]),
                     rr.LineStrips2D([np.vstack([hull, hull[:1]])]), static=True)
    def _blueprint(self):
        return blueprint(self.sn, self.un, self.pn, full_state_names=self.full_sn, extra_paths=self.extra_paths,
                         vehicle="/world/quadrotor" if self.pose is not None else None,
                         scene=self.pose is not None or self.scene is not None, vis_roots=self._vis_roots,
                         tube_sections=self.tube_plane is not None, timeline=self.timeline)

    def set_time(self, iteration: int, global_step: int, t: float) -> None:
        """The current step; put on the stream only when something is logged directly (`_at`)."""
        self._now = (iteration, global_step, t)

    def _at(self, iteration: int, global_step: int, t: float) -> None:
        self.rec.set_time("iteration", sequence=iteration)
        self.rec.set_time("step", sequence=global_step)
        self.rec.set_time("sim_time", duration=t)

    def event(self, text: str, level: str = "INFO") -> None:
        self._at(*self._now)
        self.rec.log("/log", rr.TextLog(text, level=getattr(rr.TextLogLevel, level)))

    def step(self, row: dict, x, u, info: StepInfo, x_full=None, wind=None) -> None:
        """Buffer one step; the iteration is sent as columns (`send_columns`) by `end_iteration` (cheap per step)."""
        b = self._buf
        b.setdefault("index", []).append(self._now)
        b.setdefault("x", []).append(np.array(x[:len(self.sn)], float))
        b.setdefault("u", []).append(np.array(u[:len(self.un)], float))
        b.setdefault("ref", []).append([row.get(f"ref_{s}", self.x_ref[i]) for i, s in enumerate(self.sn)])
        b.setdefault("row", []).append([row[key] for _, key in self._row_paths])
        tube = info.tube_s
        ok = tube is not None and bool(np.all(np.isfinite(tube)))
        b.setdefault("tube", []).append(np.asarray(tube, float) if ok else None)
        # the row's tube_s_mean is the mean of this tube (sinks.record.StepColumns.row), NaN where it is not finite
        b.setdefault("tube_mean", []).append(row["tube_s_mean"] if "tube_s_mean" in row
                                             else float(np.mean(b["tube"][-1])) if ok else float("nan"))
        if self.tube_plane is not None:  # polygons only for the steps that are sent (every tube_every-th)
            xp = info.x_pred
            good = ok and self._now[1] % self.tube_every == 0 and xp is not None and np.all(np.isfinite(xp))
            if good:  # the centres in the plane and the scalings; the polygons are built at the flush, batched
                c, s_ = np.asarray(xp, float)[:, self.tube_plane[0]], np.asarray(tube, float)
                n = min(len(c), len(s_))
                b.setdefault("sections", []).append((c[:n], s_[:n]))
            else:
                b.setdefault("sections", []).append(None)
        xf = x if x_full is None else x_full
        if self.scene is not None:
            b.setdefault("scene", []).append(self.scene(xf, u))
        if self.full_sn is not None:
            b.setdefault("truth", []).append(np.array(xf[:len(self.full_sn)], float))
        if self.pose is not None:
            ps = self.pose(xf)
            trans, quat = (ps if isinstance(ps, tuple) else (ps, None))
            trans = np.asarray(trans, float)
            b.setdefault("pose", []).append(trans)
            b.setdefault("quat", []).append(quat if quat is not None else np.array([0.0, 0.0, 0.0, 1.0]))
            b.setdefault("thrust", []).append([0.0, 0.0, 0.3 * float(np.sum(u))])
            if self.rotors is not None:
                pos, vec = self.rotors(xf, u)
                b.setdefault("rotor_pos", []).append(np.asarray(pos, float))
                b.setdefault("rotor_vec", []).append(np.asarray(vec, float) * 1.5)  # 1 N -> 1.5 m
            w = np.zeros(3) if wind is None else np.asarray(wind, float)
            b.setdefault("wind", []).append((trans + np.array([0.0, 0.25, 0.1]), w * 10.0))  # 0.01 N -> 0.1 m
            self._path.append(trans.copy())
            b.setdefault("path", []).append(len(self._path))
            xp = info.x_pred if self.log_horizon else None
            ok = xp is not None and np.all(np.isfinite(xp))
            pts, boxes = None, None
            if ok:
                pts, centres, halves = self._planned_boxes(trans, np.asarray(xp, float), info.tube_s)
                boxes = (centres, halves) if self.tube_support else None
            b.setdefault("pred", []).append(pts)
            b.setdefault("boxes", []).append(boxes)

    def _planned_boxes(self, trans, xp, tube) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plan x_bar_l and the centres and half sizes of its tube X_l = x_bar_l + s_l X0 in the 3D view, l along
        the horizon: the modelled axes from the plan, the others drawn ahead of the vehicle (0.05 m per step). A box's
        centre leaves the plan where X0 is not symmetric along that axis."""
        L = xp.shape[0]
        centers = np.empty((L, 3))
        centers[:] = trans
        centers[:, 0] += 0.05 * np.arange(1, L + 1)
        halves = np.full((L, 3), 0.004)
        s = None if tube is None else np.asarray(tube, float)[:L]
        fin = None if s is None else np.isfinite(s)
        every = fin is not None and bool(fin.all())
        for ax, i in self.pred_axes.items():
            centers[:, ax] = xp[:, i]
        plan = centers.copy()
        for ax, i in self.pred_axes.items():
            if fin is not None and i in self.tube_support:
                lo, hi = self.tube_support[i]  # X_l = x_bar_l + s_l X0: [x - s lo, x + s hi]
                if every:
                    centers[:, ax] += (0.5 * (hi - lo)) * s
                    halves[:, ax] = np.maximum((0.5 * (hi + lo)) * s, 1e-4)
                else:
                    centers[fin, ax] += 0.5 * s[fin] * (hi - lo)
                    halves[fin, ax] = np.maximum(0.5 * s[fin] * (hi + lo), 1e-4)
        return plan, centers, halves

    def _flush_buffer(self) -> None:
        b, self._buf = self._buf, {}
        if not b.get("index"):
            return
        its, steps, times = (np.array(v, dtype=d) for v, d in zip(zip(*b.pop("index")),
                                                                  (np.int64, np.int64, np.float64)))
        send = _Sender(self.rec, its, steps, times)
        n = len(steps)
        X, U, XR = np.array(b["x"]), np.array(b["u"]), np.array(b["ref"], float)
        for i, s in enumerate(self.sn):
            send(f"/state/{s}", _scalars(X[:, i]))
            if np.isfinite(self.x_bounds[0][i]) and np.isfinite(self.x_bounds[1][i]):
                send(f"/state/{s}/bounds", _scalars(np.tile([self.x_bounds[0][i], self.x_bounds[1][i]], n), 2))
            # the step's set-point (the row's ref_<state> where it varies, else the constant x_ref)
            send(f"/state/{s}/reference", _scalars(np.ascontiguousarray(XR[:, i])))
        for i, s in enumerate(self.un):
            send(f"/input/{s}", _scalars(U[:, i]))
            send(f"/input/{s}/bounds", _scalars(np.tile([self.u_bounds[0][i], self.u_bounds[1][i]], n), 2))
        R = np.array(b["row"], float).reshape(n, len(self._row_paths))
        for j, (path, _) in enumerate(self._row_paths):
            send(path, _scalars(R[:, j]))
        self._send_tube(b, send, its, steps, times)
        for k, sc in enumerate(b.get("scene", [])):
            self._at(int(its[k]), int(steps[k]), float(times[k]))
            for path, (kind, data) in sc.items():
                self.rec.log(path, _scene_archetype(kind, data))
        if self.full_sn is not None:
            T = np.array(b["truth"])
            for i, s in enumerate(self.full_sn):
                send(f"/truth/{s}", _scalars(T[:, i]))
        if "pose" in b:
            self._send_world(b, send, steps)

    def _send_tube(self, b: dict, send, its, steps, times) -> None:
        """The mean tube size (every step with a finite tube) and the tube along the horizon (bar chart and
        cross-sections, every `tube_every`-th step)."""
        tube = b.get("tube", [])
        mask = np.array([t is not None for t in tube], dtype=bool)
        if not mask.any():
            return
        means = np.array([m for m, t in zip(b["tube_mean"], tube) if t is not None], float)  # horizons may shrink
        send("/tube/s_mean", _scalars(means), mask)
        bars = mask & (steps % self.tube_every == 0)  # the tube along the horizon
        column = _bar_chart_column([tube[k] for k in np.flatnonzero(bars)]) if bars.any() else None
        if column is not None:
            send("/tube/size", [column], bars)
        for k in np.flatnonzero(bars if column is None else []):
            self._at(int(its[k]), int(steps[k]), float(times[k]))
            self.rec.log("/tube/size", rr.BarChart(tube[k]))
        if self.tube_plane is not None:
            self._send_sections(b["sections"], bars, send)

    def _send_sections(self, sections: list, bars: np.ndarray, send) -> None:
        """The planned cross-sections x̄_{l|k} + s_{l|k} P X0 (P X0: X0's projected polygon, closed) of the sent
        steps, as one partitioned column: per step one strip per horizon step l."""
        has = bars & np.array([sec is not None for sec in sections], dtype=bool)
        if not has.any():
            return
        hull = np.asarray(self.tube_plane[1], float)
        ring = np.vstack([hull, hull[:1]])
        strips, lengths = [], []
        for k in np.flatnonzero(has):
            c, s_ = sections[k]
            strips.extend(c[:, None, :] + s_[:, None, None] * ring[None])
            lengths.append(len(c))
        colors = np.tile(np.array([255, 127, 14], np.uint8), (len(strips), 1))
        send("/tube/sections", rr.LineStrips2D.columns(strips=strips, colors=colors).partition(lengths), has)

    def _send_world(self, b: dict, send, steps) -> None:
        """The 3D view's columns: pose, rotors, wind and thrust every step; the flown path, the planned tube boxes
        and the plan they belong to (the tube's centres) at the same steps, every `tube_every`-th, so that between
        two of them the viewer shows the tube and the plan of one step."""
        n = len(steps)
        send("/world/quadrotor", rr.Transform3D.columns(translation=np.asarray(b["pose"], float),
                                                        quaternion=np.asarray(b["quat"], float)))
        if "rotor_pos" in b:
            send("/world/rotors", rr.Arrows3D.columns(origins=np.concatenate(b["rotor_pos"]),
                                                      vectors=np.concatenate(b["rotor_vec"])).partition([4] * n))
        wo = np.array([o for o, _ in b["wind"]])
        wv = np.array([v for _, v in b["wind"]])
        send("/world/wind", rr.Arrows3D.columns(origins=wo, vectors=wv))
        every = steps % self.tube_every == 0  # the flown path so far, and the tube, every tube_every-th step
        if every.any():
            path = np.asarray(self._path, float)
            ks = np.flatnonzero(every)
            send("/world/path", rr.LineStrips3D.columns(strips=[path[:b["path"][k]] for k in ks])
                 .partition([1] * ks.size), every)
            has = every & np.array([bx is not None for bx in b["boxes"]], dtype=bool)
            if has.any():
                bx = [b["boxes"][k] for k in np.flatnonzero(has)]
                send("/world/tube", rr.Boxes3D.columns(centers=np.concatenate([c for c, _ in bx]),
                                                       half_sizes=np.concatenate([h for _, h in bx]))
                     .partition([len(c) for c, _ in bx]), has)
                nxt = [(c[min(1, len(c) - 1)], h[min(1, len(h) - 1)]) for c, h in bx]  # X_{1|k}: the next step's
                send("/world/tube_next", rr.Boxes3D.columns(centers=np.array([c for c, _ in nxt]),
                                                            half_sizes=np.array([h for _, h in nxt])), has)
        send("/world/quadrotor/thrust", rr.Arrows3D.columns(vectors=np.asarray(b["thrust"], float),
                                                            origins=np.zeros((n, 3))))
        # the plan at the steps of its tube (every tube_every-th): between them the viewer holds both from the same step
        pm = every & np.array([p is not None for p in b["pred"]], dtype=bool)
        if pm.any():
            strips = [np.asarray(b["pred"][k], float) for k in np.flatnonzero(pm)]
            if len({s.shape for s in strips}) == 1:
                strips = np.stack(strips)  # one conversion of all strips (the SDK's array path), not one each
            send("/world/prediction", rr.LineStrips3D.columns(strips=strips).partition([1] * len(strips)), pm)

    def static_world(self, z_ref: float, z_min: float, z_max: float) -> None:
        self.rec.log("/world/reference", rr.Points3D([[0.0, 0.0, z_ref]], radii=0.01, colors=[[120, 120, 120]]),
                     static=True)
        self.rec.log("/world/limits", rr.LineStrips3D([[[-0.2, 0, z_min], [0.2, 0, z_min]],
                                                       [[-0.2, 0, z_max], [0.2, 0, z_max]]],
                                                      colors=[[200, 50, 50]]), static=True)

    def iteration_summary(self, isum: dict) -> None:
        """Per-iteration values on the `iteration` timeline (at the iteration's last step): every number of the
        iteration row under /iteration/<key>; (k, 2) arrays (e.g. a filter's (theta, J) pairs) as Points2D;
        strings (e.g. the step kind) as a log line."""
        it = self._now[0]
        self._at(*self._now)
        words = []
        for key, val in isum.items():
            if key in ("iteration",) or key.startswith("theta_lo_") or key.startswith("theta_hi_"):
                continue
            if isinstance(val, (bool, np.bool_)):
                val = float(val)
            if isinstance(val, (int, float, np.integer, np.floating)):
                path = f"/iteration/{key}"
                if path not in self._iter_series:
                    self.rec.log(path, rr.SeriesLines(names=key), static=True)
                    self._iter_series.add(path)
                self.rec.log(path, rr.Scalars(float(val)))
            elif isinstance(val, str):
                words.append(f"{key}={val}")
            else:
                arr = np.asarray(val, float)
                if arr.ndim == 2 and arr.shape[1] == 2 and arr.size:
                    self.rec.log(f"/iteration_points/{key}", rr.Points2D(arr, radii=rr.Radius.ui_points(4.0)))
        if words:
            self.event(f"iteration {it}: " + ", ".join(words))

    def visuals(self, vis: dict) -> None:
        """A controller's per-iteration geometry (path -> (kind, array)) on the iteration timeline: "line" (k, 2)
        points, "lines" (s, k, 2) strips, "points" (k, 2), "boxes" rows (cx, cy, half_x, half_y)."""
        self._at(*self._now)
        roots = sorted({"/" + path.strip("/").split("/")[0] for path in vis})
        if roots and not self._vis_roots:
            self._vis_roots = roots
            self.rec.send_blueprint(self._blueprint())
        for path, (kind, arr) in vis.items():
            a = np.asarray(arr, float)
            if kind == "line":
                self.rec.log(path, rr.LineStrips2D([a]))
            elif kind == "lines":
                self.rec.log(path, rr.LineStrips2D(list(a)))
            elif kind == "points":
                self.rec.log(path, rr.Points2D(a, radii=rr.Radius.ui_points(3.0)))
            elif kind == "boxes":
                self.rec.log(path, rr.Boxes2D(centers=a[:, :2], half_sizes=a[:, 2:4], colors=[[200, 50, 50]]))

    def end_iteration(self) -> None:
        self._flush_buffer()
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)

    def close(self) -> None:
        self._flush_buffer()
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self.rec.disconnect()


class _Sender:
    """`rr.send_columns` with the flush's three timelines (iteration, step, sim_time) built once, and once per mask
    of the steps that log an entity (rr.TimeColumn converts its values on every construction)."""

    def __init__(self, rec, its, steps, times):
        self.rec, self.its, self.steps, self.times = rec, its, steps, times
        self._index: dict = {}

    def indexes(self, mask=None) -> list:
        key = None if mask is None else mask.tobytes()
        if key not in self._index:
            sel = slice(None) if mask is None else mask
            self._index[key] = [rr.TimeColumn("iteration", sequence=self.its[sel]),
                                rr.TimeColumn("step", sequence=self.steps[sel]),
                                rr.TimeColumn("sim_time", duration=self.times[sel])]
        return self._index[key]

    def __call__(self, path: str, columns, mask=None) -> None:
        rr.send_columns(path, indexes=self.indexes(mask), columns=columns, recording=self.rec)


_SCALARS: list = []  # the descriptor of Scalars:scalars (taken once from the SDK)


class _ReadyColumn:
    """A component column whose Arrow array is built already (the interface `rr.send_columns` reads)."""

    __slots__ = ("descriptor", "array")

    def __init__(self, descriptor, array):
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self):
        return self.array


def _scalars(values, width: int = 1) -> list:
    """`rr.Scalars.columns(scalars=values)` (`.partition([width] * n)` for width > 1) as one ready column: the same
    Arrow list array of float64 that the SDK builds, without its per-call validation and conversion (about 0.2 ms
    per entity and flush)."""
    import pyarrow as pa
    if not _SCALARS:
        _SCALARS.append(next(iter(rr.Scalars.columns(scalars=[0.0]))).component_descriptor())
    v = np.ascontiguousarray(values, dtype=np.float64).ravel()
    offsets = np.arange(0, v.size + 1, width, dtype=np.int32)
    return [_ReadyColumn(_SCALARS[0], pa.ListArray.from_arrays(offsets, pa.array(v, pa.float64())))]


def _bar_chart_column(tensors: list):
    """BarChart values of many steps as one column: the SDK converts one tensor per `rr.BarChart` (about 1 ms each)
    and refuses tensor batches, so the Arrow array of its TensorData type is built here (the same layout that
    `rr.BarChart(values)` logs: shape [len], no names, an F64 buffer). None if this SDK's layout differs (the
    caller then logs one BarChart per step)."""
    try:
        import pyarrow as pa
        from rerun._unions import build_dense_union
        proto = rr.BarChart(np.zeros(1)).as_component_batches()[0]
        typ = proto.as_arrow_array().type
        lens = np.array([len(t) for t in tensors], dtype=np.int64)
        shape = pa.ListArray.from_arrays(pa.array(np.arange(lens.size + 1, dtype=np.int32)),
                                         pa.array(lens.astype(np.uint64))).cast(typ.field("shape").type)
        child = pa.ListArray.from_arrays(pa.array(np.concatenate([[0], np.cumsum(lens)]).astype(np.int32)),
                                         pa.array(np.concatenate(tensors).astype(np.float64)))
        buf = build_dense_union(typ.field("buffer").type, discriminant="F64", child=child)
        arr = pa.StructArray.from_arrays([shape, pa.nulls(lens.size, type=typ.field("names").type), buf],
                                         fields=list(typ)).cast(typ)
    except Exception:  # noqa: BLE001 - another SDK layout: fall back to one log call per step
        return None

    class _Batch:
        def component_descriptor(self):
            return proto.component_descriptor()

        def as_arrow_array(self):
            return arr
    return rr.ComponentColumn(proto.component_descriptor(), _Batch())


def _scene_archetype(kind: str, data):
    """One of a plant's scene primitives as a Rerun archetype (colours: body grey, links blue, forces green)."""
    if kind == "strips":
        return rr.LineStrips3D([np.asarray(a, float) for a in data], colors=[[31, 119, 180]], radii=0.03)
    if kind == "points":
        return rr.Points3D(np.asarray(data, float), colors=[[214, 39, 40]], radii=0.08)
    if kind == "boxes":
        return rr.Boxes3D(centers=np.asarray(data[0], float), half_sizes=np.asarray(data[1], float),
                          colors=[[80, 80, 80]])
    if kind == "arrows":
        return rr.Arrows3D(origins=np.asarray(data[0], float), vectors=np.asarray(data[1], float),
                           colors=[[44, 160, 44]])
    raise ValueError(f"scene primitive {kind!r}: use strips, points, boxes or arrows")


# ---------------------------------------------------------------- the viewer's layout (docs/outputs.md)
# At most this many time-series panels share a tab: in the right 3/5 of a 1600 x 1000 viewer each is then at least
# ~200 px tall (4 as a 2 x 2 grid), instead of one column of every series.
MAX_PANELS = 4
# the children of a state's or input's series hidden when the viewer opens (the eye in the blueprint panel shows
# them): the constraint lines, which on the 12-state plant are metres away from a trace that moves centimetres
HIDDEN = ("bounds",)
# named groups of the 12-state vehicle's states (plants/quadrotor.py STATE_NAMES); only used where a plant has more
# states than fit one tab, so a small plant's `p` (the cart position) is never taken for the roll rate
STATE_GROUPS = (("position", ("x", "y", "z")), ("velocity", ("vx", "vy", "vz")),
                ("attitude", ("roll", "pitch", "yaw")), ("rates", ("p", "q", "r")))


def recording_name(controller: str, scenario: str, seed) -> str:
    """The recording's name in the viewer's recording list (several runs opened together): `lambda_tube / wind /
    seed 0`."""
    return f"{controller} / {scenario} / seed {seed}"


def _chunks(items: list, title: str) -> list[tuple[str, list]]:
    """`items` in tabs of at most MAX_PANELS, titled `title` (or `title 1-4`, `title 5-8`, ... when split)."""
    if len(items) <= MAX_PANELS:
        return [(title, items)] if items else []
    spans = [(i + 1, min(i + MAX_PANELS, len(items))) for i in range(0, len(items), MAX_PANELS)]
    return [(f"{title} {a}" if a == b else f"{title} {a}-{b}", items[a - 1:b]) for a, b in spans]


def _view(kind: str, origin: str, name: str, prefixes=None, hidden=(), **kw):
    """One view of `origin`'s subtree; with `prefixes` (runs overlaid: `overlay`) the view is rooted at `/` and
    holds that subtree of every run (`/run0/state/z`, `/run1/state/z`, ...). `hidden`: children of `origin` in the
    view but not shown when it opens (toggled on in the blueprint panel), e.g. a series' constraint `bounds`, so
    that the axes fit the data."""
    import rerun.blueprint as rrb
    cls = {"ts": rrb.TimeSeriesView, "bar": rrb.BarChartView, "2d": rrb.Spatial2DView, "3d": rrb.Spatial3DView,
           "log": rrb.TextLogView}[kind]
    if hidden:
        kw["overrides"] = {f"{p}{origin}/{h}": rrb.EntityBehavior(visible=False) for p in (prefixes or [""])
                           for h in hidden}
    if not prefixes:
        return cls(origin=origin, name=name, **kw)
    return cls(origin="/", contents=[f"{p}{origin}/**" for p in prefixes], name=name, **kw)


def _state_tabs(names: list, root: str, suffix: str = "", prefixes=None) -> list[tuple[str, list]]:
    """Tabs of one panel per state under `root`: one `states` tab when they fit, else the named groups (position,
    velocity, attitude, rates) and the rest in tabs of at most MAX_PANELS."""
    view = lambda s: _view("ts", f"{root}/{s}", s, prefixes, hidden=HIDDEN)  # noqa: E731
    if len(names) <= MAX_PANELS:
        return _chunks([view(s) for s in names], "states" + suffix)
    tabs, used = [], set()
    for title, members in STATE_GROUPS:
        group = [s for s in members if s in names]
        if len(group) == len(members):
            tabs += _chunks([view(s) for s in group], title + suffix)
            used.update(group)
    return tabs + _chunks([view(s) for s in names if s not in used], "states" + suffix)


def _tab(title: str, views: list):
    import rerun.blueprint as rrb
    if len(views) == MAX_PANELS:
        return rrb.Grid(*views, grid_columns=2, name=title)
    return rrb.Vertical(*views, name=title)


def blueprint(state_names, input_names, param_names, *, full_state_names=None, extra_paths: dict | None = None,
              vehicle: str | None = None, scene: bool = False, vis_roots=(), tube_sections: bool = False,
              prefixes=None, timeline: str = "step"):
    """The viewer's layout of one run: a 3D view on the left that follows `vehicle` (the entity of its Transform3D;
    the eye controls' tracking entity) above the event log, and on the right tabs of at most MAX_PANELS panels:
    the controller's states (grouped as position, velocity, attitude, rates where there are many), the truth's full
    state (a plant behind a projected controller: the decoupled quadrotor), inputs, Theta_k (theta_true, theta_hat
    and the interval per parameter), the tube, a controller's own series and geometry, and the solver. Without a
    3D scene the tabs take the full width above the log. `prefixes`: the entity roots of several runs in one
    recording (`overlay`), every panel showing that series of each run; the 3D view follows the first run's
    vehicle. Each series opens with its constraint bounds hidden (`HIDDEN`: the axes fit the data); the time panel
    opens on `timeline` (the runner passes sim_time, in seconds, for a one-iteration run)."""
    import rerun.blueprint as rrb
    pre = list(prefixes) if prefixes else None
    extra_paths = dict(extra_paths or {})
    tabs = _state_tabs(list(state_names), "/state", prefixes=pre)
    if full_state_names:
        tabs += _state_tabs(list(full_state_names), "/truth", " (truth)", prefixes=pre)
    tabs += _chunks([_view("ts", f"/input/{s}", s, pre, hidden=HIDDEN) for s in input_names], "inputs")
    tabs += _chunks([_view("ts", f"/parameter/{p}", f"Theta_k: {p}", pre) for p in param_names], "Theta_k")
    if not extra_paths:
        tube = [_view("bar", "/tube/size", "tube s_l over the horizon", pre[:1] if pre else None),
                _view("ts", "/tube/s_mean", "mean tube size", pre)]
        if tube_sections:
            tube.append(_view("2d", "/tube/sections", "tube cross-sections", pre))
        tabs.append(("tube", tube))
    roots = sorted({"/" + path.strip("/").split("/")[0] for path in extra_paths.values()} -
                   {"/state", "/input", "/parameter", "/solver", "/iteration"})  # the last two: the solver tab
    tabs += _chunks([_view("ts", r, r.strip("/"), pre) for r in roots], "controller")
    tabs += _chunks([_view("2d", r, r.strip("/"), pre) for r in vis_roots], "geometry")
    tabs.append(("solver", [_view("ts", "/solver", "solver: solve ms, QP iterations", pre),
                            _view("ts", "/iteration", "per iteration", pre)]))
    right = rrb.Tabs(*[_tab(title, views) for title, views in tabs], active_tab=0, name="series")
    log = _view("log", "/log", "events", pre)
    if scene:
        track = None if vehicle is None else (pre[0] if pre else "") + vehicle
        eye = rrb.EyeControls3D(tracking_entity=track) if track is not None else None
        # the tube along the whole horizon opens hidden (its outer boxes, metres wide at the prior on the 12-state
        # plant, would fill the view); the next step's box X_{1|k} and the plan are shown
        view3d = _view("3d", "/world", "3D (follows the vehicle)" if vehicle else "3D", pre, eye_controls=eye,
                       hidden=("tube",) if vehicle else ())
        root = rrb.Horizontal(rrb.Vertical(view3d, log, row_shares=[3, 1]), right, column_shares=[2, 3])
    else:
        root = rrb.Vertical(right, log, row_shares=[4, 1])
    return rrb.Blueprint(root, rrb.TimePanel(timeline=timeline), collapse_panels=True)


# one colour per overlaid run (matplotlib's tab10)
RUN_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
               (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
_FIXED_ROOTS = {"state", "input", "parameter", "truth", "world", "tube", "solver", "iteration", "iteration_points",
                "log", "__properties"}


def read_recording_name(path) -> str | None:
    """The name a recording was given (`recording_name`), or None (a recording from before names were set)."""
    import rerun.chunk as rc
    reader = rc.RrdReader(str(path))
    for ch in reader.store(store=reader.recordings()[0]).stream():
        if ch.entity_path == "/__properties":
            rb = ch.to_record_batch()
            if "RecordingInfo:name" in rb.schema.names:
                return rb.column("RecordingInfo:name").to_pylist()[-1][0]
    return None


def overlay(paths, labels, out) -> dict:
    """Several runs' recordings as one recording for `rlc view RUN_A RUN_B`: run k's entities under `/run<k>` on the
    shared timelines (step, sim_time, iteration), its series renamed `<label>: <series>` and drawn in the run's
    colour, and one layout (`blueprint` with the runs as prefixes) in which every panel holds that series of every
    run. Returns the prefix of each label."""
    import rerun.chunk as rc
    rec = rr.RecordingStream(application_id="rlc", recording_id=Path(out).stem)  # one id per set of runs
    rec.save(str(out))
    rec.send_recording_name(" | ".join(labels))
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    names: dict = {"state": [], "input": [], "parameter": [], "truth": [], "extra": [], "vis": []}
    flags = {"vehicle": False, "scene": False, "sections": False}
    prefixes = {}
    for k, (path, label) in enumerate(zip(paths, labels)):
        pre, colour = f"/run{k}", RUN_COLOURS[k % len(RUN_COLOURS)]
        prefixes[label] = pre
        reader = rc.RrdReader(str(path))
        chunks, styles = [], []
        for ch in reader.store(store=reader.recordings()[0]).stream():
            ep = ch.entity_path
            if ep.startswith("/__"):
                continue  # the recording's own properties (its name, start time, config)
            chunks.append(ch.with_entity_path(pre + ep))
            parts = ep.strip("/").split("/")
            _note_entity(parts, ch, names, flags)
            if ch.is_static:
                rb = ch.to_record_batch()
                for kind in ("SeriesLines", "SeriesPoints"):
                    if f"{kind}:names" in rb.schema.names:
                        old = rb.column(f"{kind}:names").to_pylist()[-1] or []
                        styles.append((pre + ep, kind, [f"{label}: {n}" for n in old],
                                       ep.endswith("/bounds")))
        rec.send_chunks(chunks)
        for ep, kind, new, bounds in styles:  # static: the later write replaces the run's own style
            cls = rr.SeriesLines if kind == "SeriesLines" else rr.SeriesPoints
            rec.log(ep, cls(names=new, colors=[[200, 50, 50] if bounds else list(colour)] * len(new)), static=True)
    names = {key: [n for _, n in sorted(found, key=lambda e: e[0])] for key, found in names.items()}
    rec.send_blueprint(blueprint(names["state"], names["input"], names["parameter"],
                                 full_state_names=names["truth"] or None,
                                 extra_paths={r: "/" + r for r in names["extra"]},
                                 vehicle="/world/quadrotor" if flags["vehicle"] else None,
                                 scene=flags["vehicle"] or flags["scene"], vis_roots=["/" + r for r in names["vis"]],
                                 tube_sections=flags["sections"], prefixes=list(prefixes.values())))
    rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
    rec.disconnect()
    return prefixes


def _note_entity(parts: list, ch, names: dict, flags: dict) -> None:
    """What the layout needs to know of one entity of a recording (its states, inputs, parameters, ...), in the
    order of first appearance."""
    def add(key, v):  # kept with the chunk's first row id: the order the run logged its names in
        if v not in [n for _, n in names[key]]:
            names[key].append((ch.to_record_batch().column("rerun.controls.RowId")[0].as_py(), v))
    root = parts[0] if parts and parts[0] else ""
    if root in ("state", "input", "truth") and len(parts) == 2:
        add(root, parts[1])
    elif root == "parameter" and len(parts) >= 2:
        add("parameter", parts[1])
    elif root == "world" and len(parts) > 1:
        flags["vehicle"] |= parts[1] == "quadrotor"
        flags["scene"] = True
    elif root == "tube" and parts[1:2] == ["sections"]:
        flags["sections"] = True
    elif root and root not in _FIXED_ROOTS:
        cols = ch.to_record_batch().schema.names
        if any(c.startswith(("Scalars:", "SeriesLines:")) for c in cols):
            add("extra", root)
        elif any(c.startswith(("LineStrips2D:", "Points2D:", "Boxes2D:")) for c in cols):
            add("vis", root)
