"""A user's control-affine plant x+ = x + F(x, u) + G(x, u) th + d from Python callables (`plant.F`, `plant.G` are
dotted paths `pkg.module.function`), the class of the dissertation's chapters 3 and 4.

The truth is the same map at th* with d drawn in the box |d_i| <= d_max_i by the configured law and the input
saturated to its box. The controller gets a `ControlAffineModel` (regressor D = G(x, u), offset d = x + F - x+), so
set-membership identification works unchanged; the built-in linear MPCs refuse it (they need an affine-in-theta
linear model), plugin controllers (and the learning controllers of chapters 3/4) take it.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field, model_validator

from ..core.schema import (PosFloat, load_target)

import numpy as np

from ..core.contracts import ControlProblem
from .base import ConstantThetaPlant, UserPlantCfg
from ..core.models import Constraints, ControlAffineModel
from ..core.polytope import Polytope


class ControlAffineCfg(UserPlantCfg):
    """x+ = x + F(x, u) + G(x, u) th + d from callables (rlc_cli/plants/control_affine.py)."""

    name: Literal["control_affine"]
    description: str = ""
    dt: PosFloat = 1.0
    F: str
    G: str
    d_max: list[Annotated[float, Field(ge=0)]]
    x_min: Optional[list[float]] = None
    x_max: list[float]
    u_min: Optional[list[float]] = None
    u_max: list[float]
    x0: list[float]
    x_ref: Optional[list[float]] = None
    state_names: Optional[list[str]] = None
    input_names: Optional[list[str]] = None
    param_names: Optional[list[str]] = None
    disturbance: Literal["uniform", "vertex", "none"] = "uniform"

    def sizes(self) -> tuple[int, int]:
        """(states, inputs): the entries of x_max, of u_max."""
        return len(self.x_max), len(self.u_max)

    def x_bounds(self):
        hi = np.asarray(self.x_max, float)
        return (np.asarray(self.x_min, float) if self.x_min is not None else -hi), hi

    def u_bounds(self):
        hi = np.asarray(self.u_max, float)
        return (np.asarray(self.u_min, float) if self.u_min is not None else -hi), hi

    @model_validator(mode="after")
    def _check(self):
        n, m = len(self.x_max), len(self.u_max)
        for key in ("F", "G"):
            try:
                fn = load_target(getattr(self, key))
            except ValueError as e:
                raise ValueError(f"{key}: {str(e).split(': ', 1)[-1]}") from None
            if not callable(fn):
                raise ValueError(f"{key}: {getattr(self, key)!r} is not callable")
        for key, v, size in (("x_min", self.x_min, n), ("x0", self.x0, n), ("x_ref", self.x_ref, n),
                             ("d_max", self.d_max, n), ("u_min", self.u_min, m)):
            if v is not None and len(v) != size:
                raise ValueError(f"{key}: expected {size} entries, got {len(v)}")
        lo, hi = self.x_bounds()
        if np.any(lo >= hi):
            raise ValueError("x_min: must be below x_max")
        ulo, uhi = self.u_bounds()
        if np.any(ulo >= uhi):
            raise ValueError("u_min: must be below u_max")
        if np.any(np.asarray(self.x0) < lo) or np.any(np.asarray(self.x0) > hi):
            raise ValueError(f"x0: {self.x0} violates the state bounds")
        if self.x_ref is not None and (np.any(np.asarray(self.x_ref) <= lo) or np.any(np.asarray(self.x_ref) >= hi)):
            raise ValueError(f"x_ref: {self.x_ref} must lie strictly inside the state bounds")
        return self


class ControlAffinePlant(ConstantThetaPlant):
    name = "control_affine"
    Config = ControlAffineCfg

    def __init__(self, cfg, scenario=None, prior=None):
        self.cfg = cfg
        n, m, p = len(cfg.x_max), len(cfg.u_max), len(cfg.theta_true)
        self.model = ControlAffineModel(F=load_target(cfg.F), G=load_target(cfg.G), n=n, m=m, p=p,
                                        state_names=tuple(cfg.state_names or [f"x{i}" for i in range(n)]),
                                        input_names=tuple(cfg.input_names or [f"u{j}" for j in range(m)]),
                                        param_names=tuple(cfg.param_names or [f"theta{i}" for i in range(p)]),
                                        dt=cfg.dt, units=dict(cfg.units or {}))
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
