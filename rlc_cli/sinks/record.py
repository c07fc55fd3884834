"""One step of a run as the sinks receive it: `StepColumns` (the names, fixed per run) gives both the parquet
schema and each row, so the two cannot drift (docs/outputs.md lists the columns)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pyarrow as pa

    from ..core.contracts import StepInfo

VIOLATION_TOL = 1e-7  # a constraint margin below -VIOLATION_TOL is a violation


@dataclass
class StepRecord:
    """What happened at one step: the truth x, the controller's view y, its decision and what the plant did."""

    iteration: int
    step: int
    t: float
    trial: int
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    w: np.ndarray
    theta_true: np.ndarray
    info: StepInfo  # Decision.info with the prior filled in (StepInfo.with_prior)
    stage_cost: float
    margins: np.ndarray
    x_model: np.ndarray  # the truth in the controller's coordinates (x itself unless the plant projects)
    gstep: int = 0  # the step counted over the whole run (the recording's timeline)
    wind: np.ndarray | None = None  # the external force on the truth, if the plant has one
    x_next_model: np.ndarray | None = None  # the next state in the controller's coordinates
    x_ref: np.ndarray | None = None  # the step's set-point, when it varies (ReferenceSchedule plants)

    @property
    def in_set(self) -> bool:
        lo, hi = self.info.theta_lo, self.info.theta_hi
        return bool(np.all(self.theta_true >= lo - 1e-9) and np.all(self.theta_true <= hi + 1e-9))


@dataclass(frozen=True)
class StepColumns:
    """The step table's columns for one run. `measured`: the controller's state names when it sees a projection or a
    measurement of the truth (columns y_*); `tube_horizon`: N for tube methods (a fixed-size list column tube_s);
    `extra`: a controller's own scalars (columns c_*); `trial`: a trial column (SQP-ILC's restoration trials);
    `reference`: the model's state names when the set-point varies (columns ref_*, the step's x_ref)."""

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    param_names: tuple[str, ...]
    w_names: tuple[str, ...]
    measured: tuple[str, ...] | None = None
    tube_horizon: int | None = None
    extra: tuple[str, ...] = ()
    trial: bool = False
    reference: tuple[str, ...] | None = None

    def schema(self) -> pa.Schema:
        import pyarrow as pa
        f = pa.float64()
        fields = [pa.field("run_id", pa.string()), pa.field("iteration", pa.int32()), pa.field("step", pa.int32())]
        if self.trial:
            fields.append(pa.field("trial", pa.int32()))
        fields.append(pa.field("t", f, metadata={"unit": "s"}))
        fields += [pa.field(f"x_{s}", f) for s in self.state_names]
        fields += [pa.field(f"y_{s}", f) for s in (self.measured or ())]
        fields += [pa.field(f"ref_{s}", f) for s in (self.reference or ())]
        fields += [pa.field(f"u_{s}", f) for s in self.input_names]
        fields += [pa.field(f"u_applied_{s}", f) for s in self.input_names]
        fields += [pa.field(f"w_{s}", f) for s in self.w_names]
        for kind in ("theta_true", "theta_hat", "theta_lo", "theta_hi"):
            fields += [pa.field(f"{kind}_{p}", f) for p in self.param_names]
        fields += [pa.field("theta_width", f), pa.field("stage_cost", f), pa.field("min_constraint_margin", f),
                   pa.field("violated", pa.bool_()), pa.field("in_set", pa.bool_()),
                   pa.field("solve_ms", f, metadata={"unit": "ms"}),
                   pa.field("solver_status", pa.dictionary(pa.int8(), pa.string())), pa.field("solved", pa.bool_()),
                   pa.field("qp_iterations", pa.int32()), pa.field("fallback", pa.bool_()),
                   pa.field("sme_infeasible", pa.bool_()), pa.field("objective", f), pa.field("rho_t", f),
                   pa.field("tube_s_mean", f), pa.field("tube_s_max", f)]
        if self.tube_horizon is not None:
            fields.append(pa.field("tube_s", pa.list_(f, self.tube_horizon + 1)))
        fields += [pa.field(f"c_{c}", f) for c in self.extra]
        return pa.schema(fields)

    def row(self, run_id: str, r: StepRecord) -> dict:
        """The record as one row of `schema()` (same keys, same order)."""
        info = r.info
        row = {"run_id": run_id, "iteration": r.iteration, "step": r.step}
        if self.trial:
            row["trial"] = r.trial
        row["t"] = r.t
        row.update({f"x_{s}": float(r.x[i]) for i, s in enumerate(self.state_names)})
        row.update({f"y_{s}": float(r.y[i]) for i, s in enumerate(self.measured or ())})
        row.update({f"ref_{s}": float(r.x_ref[i]) for i, s in enumerate(self.reference or ())})
        row.update({f"u_{s}": float(r.u[i]) for i, s in enumerate(self.input_names)})
        row.update({f"u_applied_{s}": float(r.u_applied[i]) for i, s in enumerate(self.input_names)})
        row.update({f"w_{s}": float(r.w[i]) for i, s in enumerate(self.w_names)})
        lo, hi = info.theta_lo, info.theta_hi
        for kind, vals in (("theta_true", r.theta_true), ("theta_hat", info.theta_hat), ("theta_lo", lo),
                           ("theta_hi", hi)):
            row.update({f"{kind}_{p}": float(vals[i]) for i, p in enumerate(self.param_names)})
        tube = info.tube_s
        finite_tube = tube is not None and np.all(np.isfinite(tube))
        margin = float(r.margins.min())
        row.update({"theta_width": float(np.max(hi - lo)) if len(self.param_names) else 0.0,
                    "stage_cost": r.stage_cost, "min_constraint_margin": margin,
                    "violated": not bool(margin >= -VIOLATION_TOL), "in_set": r.in_set,  # NaN: violated
                    "solve_ms": float(info.solve_ms), "solver_status": str(info.status),
                    "solved": bool(info.solved), "qp_iterations": int(info.iterations),
                    "fallback": bool(info.fallback), "sme_infeasible": bool(info.sme_infeasible),
                    "objective": float(info.objective), "rho_t": float(info.rho_t),
                    "tube_s_mean": float(np.mean(tube)) if finite_tube else float("nan"),
                    "tube_s_max": float(np.max(tube)) if finite_tube else float("nan")})
        if self.tube_horizon is not None:
            row["tube_s"] = (np.asarray(tube, float) if tube is not None else np.full(self.tube_horizon + 1, np.nan))
        if self.extra:
            ex = info.extra
            row.update({f"c_{c}": float(ex.get(c, np.nan)) for c in self.extra})
        return row
