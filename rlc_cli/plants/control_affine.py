"""A user's control-affine plant x+ = x + F(x, u) + G(x, u) th + d from Python callables (`plant.F`, `plant.G` are
dotted paths `pkg.module.function`), the class of the dissertation's chapters 3 and 4.

The truth is the same map at th* with d drawn in the box |d_i| <= d_max_i by the configured law and the input
saturated to its box. The controller gets a `ControlAffineModel` (regressor D = G(x, u), offset d = x + F - x+), so
set-membership identification works unchanged; the built-in linear MPCs refuse it (they need an affine-in-theta
linear model), plugin controllers (and the learning controllers of chapters 3/4) take it.
"""

from __future__ import annotations

import numpy as np

from ..core.contracts import ControlProblem
from .base import ConstantThetaPlant
from ..core.models import Constraints, ControlAffineModel
from ..core.polytope import Polytope


class ControlAffinePlant(ConstantThetaPlant):
    name = "control_affine"

    def __init__(self, cfg, scenario=None, prior=None):
        from ..config import load_target
        self.cfg = cfg
        n, m, p = len(cfg.x_max), len(cfg.u_max), len(cfg.theta_true)
        self.model = ControlAffineModel(F=load_target(cfg.F), G=load_target(cfg.G), n=n, m=m, p=p,
                                        state_names=tuple(cfg.state_names or [f"x{i}" for i in range(n)]),
                                        input_names=tuple(cfg.input_names or [f"u{j}" for j in range(m)]),
                                        param_names=tuple(cfg.param_names or [f"theta{i}" for i in range(p)]),
                                        dt=cfg.dt)
        self.state_names, self.input_names = self.model.state_names, self.model.input_names
        self.theta = np.asarray(cfg.theta_true, float)
        self.x_lo, self.x_hi = (np.asarray(v, float) for v in cfg.x_bounds())
        self.u_lo, self.u_hi = (np.asarray(v, float) for v in cfg.u_bounds())
        self.d_max = np.asarray(cfg.d_max, float)
        self.W = Polytope.box(-self.d_max, self.d_max)
        F = np.vstack([np.eye(n), -np.eye(n), np.zeros((2 * m, n))])
        G = np.vstack([np.zeros((2 * n, m)), np.eye(m), -np.eye(m)])
        f = np.concatenate([self.x_hi, -self.x_lo, self.u_hi, -self.u_lo])
        xr, ur = self.x_hi - self.x_lo, self.u_hi - self.u_lo
        self.constraints = Constraints(F, G, f, scale=np.concatenate([xr, xr, ur, ur]))
        self.x0 = np.asarray(cfg.x0, float)
        self.x_ref = np.asarray(cfg.x_ref, float) if cfg.x_ref is not None else np.zeros(n)
        self.theta_lo, self.theta_hi = prior if prior is not None else (None, None)
        # the callables must return the declared shapes
        Fx = np.asarray(self.model.F(self.x0, np.zeros(m)), float)
        Gx = np.asarray(self.model.G(self.x0, np.zeros(m)), float)
        if Fx.size != n:
            raise ValueError(f"F: {cfg.F} returns {Fx.size} values, expected n = {n} (from x_max)")
        if Gx.size != n * p:
            raise ValueError(f"G: {cfg.G} returns shape {Gx.shape}, expected ({n}, {p}) (n from x_max, p from "
                             "theta_true)")

    def problem(self) -> ControlProblem:
        n, m = self.model.n, self.model.m
        return ControlProblem(model=self.model, constraints=self.constraints, theta_lo=self.theta_lo,
                              theta_hi=self.theta_hi, W=self.W, x_ref=self.x_ref, x_bounds=(self.x_lo, self.x_hi),
                              u_bounds=(self.u_lo, self.u_hi), Q=np.eye(n), R=np.eye(m))

    def simulate(self, x, u, t: float, rng) -> tuple[np.ndarray, np.ndarray]:
        law = self.cfg.disturbance
        if law == "none":
            d = np.zeros(self.model.n)
        elif law == "vertex":
            d = self.d_max * rng.choice([-1.0, 1.0], size=self.model.n)
        else:
            d = rng.uniform(-self.d_max, self.d_max)
        return self.model.step(x, self.saturate(u), self.theta) + d, d
