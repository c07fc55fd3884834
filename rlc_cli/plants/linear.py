"""A user's affine-in-theta linear plant, given by matrices (YAML or the command line).

    x+ = A(th) x + B(th) u + E(th) + w,   A(th) = A0 + sum_i th_i A_i,  B(th) = B0 + sum_i th_i B_i,
                                          E(th) = E0 + sum_i th_i E_i,    w in W,   th* = theta_true

W is a box (`w_max`) or an H-representation (`W_H w <= W_h`); the constraints are boxes (`x_min/x_max`,
`u_min/u_max`) and/or rows `F x + G u <= 1`. The truth is the same model at th* with w drawn in W by the configured
law, and the input saturated to its box (if one is given). Every shape and basic property is checked by
`LinearCfg` (rlc_cli/config.py) before anything runs.
"""

from __future__ import annotations

import numpy as np

from ..core.contracts import ControlProblem
from .base import ConstantThetaPlant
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


class LinearPlant(ConstantThetaPlant):
    name = "linear"

    def __init__(self, cfg, scenario=None, prior=None):
        self.cfg = cfg
        n, m, p, A0, A, B0, B, E0, E = linear_parts(cfg)
        self.state_names = tuple(cfg.state_names or [f"x{i}" for i in range(n)])
        self.input_names = tuple(cfg.input_names or [f"u{j}" for j in range(m)])
        self.param_names = tuple(cfg.param_names or [f"theta{i}" for i in range(p)])
        self.dt = float(cfg.dt)
        self.model = AffineModel(A0=A0, B0=B0, E0=E0, A=A, B=B, E=E, state_names=self.state_names,
                                 input_names=self.input_names, param_names=self.param_names, dt=self.dt)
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
