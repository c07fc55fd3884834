"""A user's affine-in-theta linear plant, given by matrices (YAML or the command line).

    x+ = A(th) x + B(th) u + E(th) + w,   A(th) = A0 + sum_i th_i A_i,  B(th) = B0 + sum_i th_i B_i,
                                          E(th) = E0 + sum_i th_i E_i,    w in W,   th* = theta_true

W is a box (`w_max`) or an H-representation (`W_H w <= W_h`); the constraints are boxes (`x_min/x_max`,
`u_min/u_max`) and/or rows `F x + G u <= 1`. The truth is the same model at th* with w drawn in W by the configured
law, and the input saturated to its box (if one is given). Every shape and basic property is checked by
`LinearCfg` (rlc_cli/config.py) before anything runs.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field, model_validator

from ..core.schema import (CostWeights, Matrix, PosFloat, shape_of)

import numpy as np

from ..core.contracts import ControlProblem
from .base import ConstantThetaPlant, UserPlantCfg
from ..core.models import AffineModel, Constraints
from ..core.polytope import Polytope


def linear_parts(cfg):
    """(n, m, p, A0, A, B0, B, E0, E) as arrays from a LinearCfg (shapes already validated)."""
    A0 = np.atleast_2d(np.asarray(cfg.A0, float))
    B0 = np.atleast_2d(np.asarray(cfg.B0, float))
    n, m = A0.shape[0], B0.shape[1]
    p = cfg.n_params()
    A = np.asarray(cfg.A, float).reshape(p, n, n) if cfg.A else np.zeros((p, n, n))
    B = np.asarray(cfg.B, float).reshape(p, n, m) if cfg.B else np.zeros((p, n, m))
    E0 = np.asarray(cfg.E0, float) if cfg.E0 is not None else np.zeros(n)
    E = np.asarray(cfg.E, float).reshape(p, n) if cfg.E else np.zeros((p, n))
    return n, m, p, A0, A, B0, B, E0, E


def linear_constraints(cfg, n: int, m: int) -> Constraints:
    rows_F, rows_G, rows_f, names, scale = [], [], [], [], []
    x_lo, x_hi = cfg.x_bounds()
    u_lo, u_hi = cfg.u_bounds()
    for i in range(n):
        rng = (x_hi[i] - x_lo[i]) if np.isfinite(x_hi[i] - x_lo[i]) else 1.0
        for sgn, val, tag in ((1.0, x_hi[i], "max"), (-1.0, x_lo[i], "min")):
            if np.isfinite(val):
                rows_F.append(sgn * np.eye(n)[i]); rows_G.append(np.zeros(m)); rows_f.append(sgn * val)
                names.append(f"x{i}_{tag}"); scale.append(rng)
    for j in range(m):
        rng = (u_hi[j] - u_lo[j]) if np.isfinite(u_hi[j] - u_lo[j]) else 1.0
        for sgn, val, tag in ((1.0, u_hi[j], "max"), (-1.0, u_lo[j], "min")):
            if np.isfinite(val):
                rows_F.append(np.zeros(n)); rows_G.append(sgn * np.eye(m)[j]); rows_f.append(sgn * val)
                names.append(f"u{j}_{tag}"); scale.append(rng)
    if cfg.F is not None:
        F = np.atleast_2d(np.asarray(cfg.F, float))
        G = np.atleast_2d(np.asarray(cfg.G, float)) if cfg.G is not None else np.zeros((F.shape[0], m))
        for r in range(F.shape[0]):
            rows_F.append(F[r]); rows_G.append(G[r]); rows_f.append(1.0); names.append(f"FG_{r}"); scale.append(1.0)
    return Constraints(np.array(rows_F), np.array(rows_G), np.array(rows_f), names=tuple(names),
                       scale=np.array(scale))


class LinearCfg(UserPlantCfg):
    """A user's affine-in-theta plant x+ = A(th) x + B(th) u + E(th) + w (rlc_cli/plants/linear.py)."""

    name: Literal["linear"]
    description: str = ""
    dt: PosFloat = 1.0
    A0: Matrix
    A: list[Matrix] = []
    B0: Matrix
    B: list[Matrix] = []
    E0: Optional[list[float]] = None
    E: list[list[float]] = []
    w_max: Optional[list[Annotated[float, Field(ge=0)]]] = None
    W_H: Optional[Matrix] = None
    W_h: Optional[list[float]] = None
    x_min: Optional[list[float]] = None
    x_max: Optional[list[float]] = None
    u_min: Optional[list[float]] = None
    u_max: Optional[list[float]] = None
    F: Optional[Matrix] = None
    G: Optional[Matrix] = None
    x0: Optional[list[float]] = None
    x_ref: Optional[list[float]] = None
    state_names: Optional[list[str]] = None
    input_names: Optional[list[str]] = None
    param_names: Optional[list[str]] = None
    disturbance: Literal["uniform", "vertex", "none"] = "uniform"
    cost: Optional[CostWeights] = None

    def sizes(self) -> tuple[int, int]:
        """(states, inputs): the rows of A0, the columns of B0."""
        return shape_of(self.A0)[0], shape_of(self.B0)[1]

    def x_bounds(self):
        n = shape_of(self.A0)[0]
        hi = np.asarray(self.x_max, float) if self.x_max is not None else np.full(n, np.inf)
        lo = np.asarray(self.x_min, float) if self.x_min is not None else -hi
        return lo, hi

    def u_bounds(self):
        m = shape_of(self.B0)[1]
        hi = np.asarray(self.u_max, float) if self.u_max is not None else np.full(m, np.inf)
        lo = np.asarray(self.u_min, float) if self.u_min is not None else -hi
        return lo, hi

    def W_polytope(self, n: int):
        from ..core.polytope import Polytope
        if self.W_H is not None:
            return Polytope(np.asarray(self.W_H, float), np.asarray(self.W_h, float))
        w = np.asarray(self.w_max, float) if self.w_max is not None else np.zeros(n)
        return Polytope.box(-w, w)

    @model_validator(mode="after")
    def _check(self):
        sA0 = shape_of(self.A0)
        if len(sA0) != 2 or sA0[0] != sA0[1] or sA0[0] == 0:
            raise ValueError(f"A0: expected a square n x n matrix, got shape {sA0}")
        n = sA0[0]
        sB0 = shape_of(self.B0)
        if len(sB0) != 2 or sB0[0] != n or sB0[1] == 0:
            raise ValueError(f"B0: expected shape ({n}, m) (n = {n} rows, from A0), got {sB0}")
        m = sB0[1]
        p = len(self.theta_true)
        if p == 0:
            raise ValueError("theta_true: at least one parameter is needed")
        for key, lst, shp in (("A", self.A, (n, n)), ("B", self.B, (n, m)), ("E", self.E, (n,))):
            if lst and len(lst) != p:
                raise ValueError(f"{key}: expected one matrix per parameter ({p}, from theta_true), got {len(lst)}")
            for i, M in enumerate(lst):
                if shape_of(M) != shp:
                    raise ValueError(f"{key}: entry {i} must have shape {shp}, got {shape_of(M)}")
        if not (self.A or self.B or self.E):
            raise ValueError("A: at least one of A, B, E must depend on theta (give A_i, B_i or E_i)")
        for j in range(p):
            parts = [np.asarray(lst[j], float) for lst in (self.A, self.B, self.E) if lst]
            if all(np.all(M == 0) for M in parts):
                raise ValueError(f"theta_true: parameter {j} has no effect (A_{j}, B_{j}, E_{j} are all zero)")
        for key, v, size in (("E0", self.E0, n), ("x0", self.x0, n), ("x_ref", self.x_ref, n),
                             ("x_min", self.x_min, n), ("x_max", self.x_max, n), ("u_min", self.u_min, m),
                             ("u_max", self.u_max, m), ("w_max", self.w_max, n)):
            if v is not None and shape_of(v) != (size,):
                raise ValueError(f"{key}: expected {size} entries, got shape {shape_of(v)}")
        for key, names, size in (("state_names", self.state_names, n), ("input_names", self.input_names, m),
                                 ("param_names", self.param_names, p)):
            if names is not None and (len(names) != size or len(set(names)) != size):
                raise ValueError(f"{key}: expected {size} distinct names, got {names}")
        return self

    @model_validator(mode="after")
    def _check_sets(self):
        """W, the extra rows F x + G u <= 1, the bounds, x0, x_ref and the weights (shapes checked above)."""
        from ..core.polytope import Polytope
        n, m = shape_of(self.A0)[0], shape_of(self.B0)[1]
        if self.W_H is not None or self.W_h is not None:
            if self.W_H is None or self.W_h is None:
                raise ValueError("W_H: give W_H and W_h together")
            if shape_of(self.W_H)[1:] != (n,) or shape_of(self.W_h) != (shape_of(self.W_H)[0],):
                raise ValueError(f"W_H: expected shape (r, {n}) with W_h of r entries, got {shape_of(self.W_H)} and "
                                 f"{shape_of(self.W_h)}")
            if self.w_max is not None:
                raise ValueError("w_max: give W as a box (w_max) or as W_H w <= W_h, not both")
            if np.any(np.asarray(self.W_h, float) < 0):
                raise ValueError("W_h: W must contain w = 0 (every entry of W_h must be >= 0)")
            if not Polytope(np.asarray(self.W_H, float), np.asarray(self.W_h, float)).is_bounded():
                raise ValueError("W_H: W is unbounded")
        if self.F is not None:
            if shape_of(self.F)[1:] != (n,):
                raise ValueError(f"F: expected shape (r, {n}), got {shape_of(self.F)}")
            if self.G is not None and shape_of(self.G) != (shape_of(self.F)[0], m):
                raise ValueError(f"G: expected shape ({shape_of(self.F)[0]}, {m}) (one row per row of F), got "
                                 f"{shape_of(self.G)}")
        elif self.G is not None:
            raise ValueError("G: give F (one row per constraint) with G")
        lo, hi = self.x_bounds()
        if np.any(lo >= hi):
            raise ValueError(f"x_min: must be below x_max (x_min {lo.tolist()}, x_max {hi.tolist()})")
        ulo, uhi = self.u_bounds()
        if np.any(ulo >= uhi):
            raise ValueError(f"u_min: must be below u_max (u_min {ulo.tolist()}, u_max {uhi.tolist()})")
        # the state constraint set must be bounded (tube shapes X0 and gain bounds need it)
        rows_H, rows_h = [], []
        for i in range(n):
            if np.isfinite(hi[i]):
                rows_H.append(np.eye(n)[i]); rows_h.append(hi[i])
            if np.isfinite(lo[i]):
                rows_H.append(-np.eye(n)[i]); rows_h.append(-lo[i])
        if self.F is not None:
            G = np.asarray(self.G, float) if self.G is not None else np.zeros((shape_of(self.F)[0], m))
            for r, row in enumerate(np.asarray(self.F, float)):
                if np.all(G[r] == 0):
                    rows_H.append(row); rows_h.append(1.0)
        if not rows_H or not Polytope(np.array(rows_H), np.array(rows_h)).is_bounded():
            raise ValueError("x_max: the state constraint set is unbounded; bound every state with x_min/x_max or "
                             "state rows of F")
        x_ref = np.asarray(self.x_ref, float) if self.x_ref is not None else np.zeros(n)
        x0 = np.asarray(self.x0, float) if self.x0 is not None else x_ref
        if np.any(x0 > hi) or np.any(x0 < lo):
            raise ValueError(f"x0: {x0.tolist()} violates the state bounds")
        if self.F is not None:  # the state-only rows of F x + G u <= 1 hold at x0 too
            G = np.asarray(self.G, float) if self.G is not None else np.zeros((shape_of(self.F)[0], m))
            bad = [r for r, row in enumerate(np.asarray(self.F, float)) if np.all(G[r] == 0) and row @ x0 > 1 + 1e-12]
            if bad:
                raise ValueError(f"x0: {x0.tolist()} violates row {bad[0]} of F x <= 1 (F[{bad[0]}] = "
                                 f"{np.asarray(self.F, float)[bad[0]].tolist()})")
        if np.any(x_ref >= hi) or np.any(x_ref <= lo):
            raise ValueError(f"x_ref: {x_ref.tolist()} must lie strictly inside the state bounds")
        if self.cost is not None:
            for key, M, size in (("cost.Q", self.cost.Q, n), ("cost.R", self.cost.R, m)):
                if (np.diag(M) if np.ndim(M) == 1 else np.asarray(M, float)).shape != (size, size):
                    raise ValueError(f"{key}: expected {size} x {size} (or a diagonal of {size}), got {shape_of(M)}")
        return self


class LinearPlant(ConstantThetaPlant):
    name = "linear"
    Config = LinearCfg

    def __init__(self, cfg, scenario=None, prior=None):
        self.cfg = cfg
        n, m, p, A0, A, B0, B, E0, E = linear_parts(cfg)
        self.state_names = tuple(cfg.state_names or [f"x{i}" for i in range(n)])
        self.input_names = tuple(cfg.input_names or [f"u{j}" for j in range(m)])
        self.param_names = tuple(cfg.param_names or [f"theta{i}" for i in range(p)])
        self.dt = float(cfg.dt)
        self.model = AffineModel(A0=A0, B0=B0, E0=E0, A=A, B=B, E=E, state_names=self.state_names,
                                 input_names=self.input_names, param_names=self.param_names, dt=self.dt,
                                 units=dict(cfg.units or {}))
        self.W = cfg.W_polytope(n)
        self.w_lo, self.w_hi = self.W.bounding_box()
        self.constraints = linear_constraints(cfg, n, m)
        self.theta = np.asarray(cfg.theta_true, float)
        self.x_ref = np.asarray(cfg.x_ref, float) if cfg.x_ref is not None else np.zeros(n)
        self.x0 = np.asarray(cfg.x0, float) if cfg.x0 is not None else self.x_ref.copy()
        self.u_lo, self.u_hi = (np.asarray(b, float) for b in cfg.u_bounds())
        self.theta_lo, self.theta_hi = prior if prior is not None else (None, None)

    def problem(self) -> ControlProblem:
        state_rows = Polytope(self.constraints.F[np.all(self.constraints.G == 0, axis=1)],
                              self.constraints.f[np.all(self.constraints.G == 0, axis=1)])
        xlo, xhi = state_rows.bounding_box()
        ulo = np.where(np.isfinite(self.u_lo), self.u_lo, -1e3)
        uhi = np.where(np.isfinite(self.u_hi), self.u_hi, 1e3)
        c = self.cfg.cost
        n, m = self.model.n, self.model.m
        Q = np.eye(n) if c is None else (np.diag(c.Q) if np.ndim(c.Q) == 1 else np.asarray(c.Q, float))
        R = np.eye(m) if c is None else (np.diag(c.R) if np.ndim(c.R) == 1 else np.asarray(c.R, float))
        return ControlProblem(model=self.model, constraints=self.constraints, theta_lo=self.theta_lo,
                              theta_hi=self.theta_hi, W=self.W, x_ref=self.x_ref, x_bounds=(xlo, xhi),
                              u_bounds=(ulo, uhi), Q=Q, R=R)

    def disturbance(self, rng) -> np.ndarray:
        law = self.cfg.disturbance
        if law == "none":
            return np.zeros(self.model.n)
        if law == "vertex":  # random corner of the bounding box of W, projected into W if W is not a box
            w = np.where(rng.random(self.model.n) < 0.5, self.w_lo, self.w_hi)
        else:
            w = rng.uniform(self.w_lo, self.w_hi)
        if not self.W.contains(w):  # rejection towards the origin keeps w in a general polytope W
            for s in np.linspace(1.0, 0.0, 51)[1:]:
                if self.W.contains(s * w):
                    return s * w
            return np.zeros(self.model.n)
        return w

    def simulate(self, x, u, t: float, rng) -> tuple[np.ndarray, np.ndarray]:
        w = self.disturbance(rng)
        return self.model.step(x, self.saturate(u), self.theta) + w, w
