"""The bilinear brake of the dissertation's chapter 3 (sec. 3.6, eq. 3.54) with its 5-periodic parameter.

In the class form (3.1), x+ = x + F(x, u) + G(x, u) theta + v (the inferred leading x_k,
docs/design-notes.md, ch. 3):

    x_{k+1} = (1 - a) x_k - b x_k u1_k + c u2_k + g theta^{k mod n_c} + v_k,     |v_k| <= v_max,
    a = 0.15, b = 0.01, c = 0.05, g = 0.30,  theta = (1.0, 3.9, 2.8, -0.8, -1.9),  n_c = 5,

x the wheel's translational velocity, u1 the brake's normal force, u2 the engine force.
X = [-10, 10], U = {0 <= u1 <= 30, 0 <= u2 <= 10, u1 u2 = 0} (nonconvex: the box is the convex part the runner
audits; the complementarity is checked by the controller and the tests).

Economic stage cost (sec. 3.6), the cost every run is scored with:

    l(x_k, u_k) = (x_k - x_ref^{k mod n_c})^2 + w_fuel u2_k^2 + w_acc (x_k - x_{k-1})^2,   x_{-1} = x_0,

with w_fuel = 0.1 as printed and 0.05 in the calibrated reading (docs/design-notes.md, "Dissertation ch. 3").

Noise laws (`noise`): "sign" v = +-v_max with a random sign (the calibrated law), "uniform" on [-v_max, v_max],
"worst" v = v_max sign(x) (pushes away from 0, towards the bounds), "none". One draw per step from the runner's
seeded stream, so two controllers with the same seed see the same sequence.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import Field, model_validator

from ..core.schema import (Model, PosFloat)

import numpy as np

from ..core.contracts import ControlProblem, PlantSpec
from ..core.models import Constraints, ControlAffineModel
from ..core.polytope import Polytope


class BrakeDynamics:
    """F(x, u) and G(x, u) of the class form (3.1); picklable and cheap."""

    def __init__(self, a: float, b: float, c: float, g: float):
        self.a, self.b, self.c, self.g = float(a), float(b), float(c), float(g)

    def F(self, x, u) -> np.ndarray:
        return np.array([-self.a * x[0] - self.b * x[0] * u[0] + self.c * u[1]])

    def G(self, x, u) -> np.ndarray:
        return np.array([[self.g]])


class BrakeCfg(Model):
    """The bilinear brake of ch. 3 (rlc_cli/plants/brake.py): x+ = (1-a) x - b x u1 + c u2 + g theta^{k mod n_c} + v."""

    name: Literal["brake"]
    description: str = ""
    dt: PosFloat = 1.0
    theta: list[float] = [1.0, 3.9, 2.8, -0.8, -1.9]  # the n_c-periodic true parameter (sec. 3.6)
    decay: Annotated[float, Field(gt=0, lt=1)] = 0.15
    brake_gain: PosFloat = 0.01
    engine_gain: PosFloat = 0.05
    theta_gain: float = 0.3
    v_max: Annotated[float, Field(ge=0)] = 0.1
    noise: Literal["sign", "uniform", "worst", "none"] = "sign"
    x_min: float = -10.0
    x_max: float = 10.0
    brake_max: PosFloat = 30.0
    engine_max: PosFloat = 10.0
    x0: float = 0.0
    x_ref: Union[float, list[float]] = 6.154
    fuel_weight: Annotated[float, Field(ge=0)] = 0.1  # as printed; 0.05 is the calibrated reading
    rate_weight: Annotated[float, Field(ge=0)] = 1.5
    prior_centre: float = 0.9
    prior_radius: PosFloat = 3.5

    def n_params(self, effects=None) -> int:
        return 1

    def theta_true0(self, effects=None) -> np.ndarray:
        return np.array([self.theta[0]])

    def default_prior(self, effects=None):
        return np.array([self.prior_centre - self.prior_radius]), np.array([self.prior_centre + self.prior_radius])

    def sizes(self) -> tuple[int, int]:
        """(states, inputs): the speed v; brake and engine."""
        return 1, 2

    @model_validator(mode="after")
    def _check(self):
        if not self.theta:
            raise ValueError("theta: give the periodic schedule (at least one value)")
        if isinstance(self.x_ref, list) and len(self.x_ref) not in (1, len(self.theta)):
            raise ValueError(f"x_ref: a constant or one value per phase ({len(self.theta)}), got {len(self.x_ref)}")
        if not self.x_min < self.x0 < self.x_max:
            raise ValueError(f"x0: {self.x0} must lie inside [x_min, x_max] = [{self.x_min}, {self.x_max}]")
        far = [r for r in np.atleast_1d(np.asarray(self.x_ref, float)).tolist() if not self.x_min < r < self.x_max]
        if far:
            raise ValueError(f"x_ref: the set-point {far[0]} must lie strictly inside [x_min, x_max] = "
                             f"[{self.x_min}, {self.x_max}]")
        if self.brake_gain * self.brake_max > 2 * (1 - self.decay):
            raise ValueError("brake_gain: b u1_max must be <= 2 (1 - decay) for the error dynamics to contract")
        far = [t for t in self.theta if abs(t - self.prior_centre) > self.prior_radius]
        if far:
            raise ValueError(f"prior_radius: Theta_0 = B({self.prior_centre}, {self.prior_radius}) does not contain "
                             f"the true theta {far}")
        return self


class BrakePlant:
    name = "brake"
    Config = BrakeCfg
    spec = PlantSpec(offers={"stage_cost", "check_run"}, parameter="periodic",
                     paired_only="is control-affine with a periodic parameter")

    @classmethod
    def build(cls, cfg, scenario, run):
        return cls(cfg, scenario)

    @classmethod
    def check_run(cls, cfg, run) -> None:
        """The periodic estimator's prior ball B(centre, radius) (its own, else the plant's prior_centre and
        prior_radius) contains every phase of the true schedule theta."""
        un = run.uncertainty
        centre = cfg.prior_centre if un.centre is None else un.centre
        radius = cfg.prior_radius if un.radius is None else un.radius
        far = [t for t in cfg.theta if abs(t - centre) > radius]
        if far:
            raise ValueError(f"uncertainty.radius: B({centre}, {radius}) does not contain the true theta {far}")

    def __init__(self, cfg, scenario=None):
        self.cfg = cfg
        self.dyn = BrakeDynamics(cfg.decay, cfg.brake_gain, cfg.engine_gain, cfg.theta_gain)
        self.schedule = np.asarray(cfg.theta, float)
        self.n_c = len(self.schedule)
        self.model = ControlAffineModel(F=self.dyn.F, G=self.dyn.G, n=1, m=2, p=1, state_names=("v",),
                                        input_names=("brake", "engine"), param_names=("theta",), dt=cfg.dt,
                                        units={"v": "m/s", "brake": "N", "engine": "N"},
                                        meta={"bilinear": (cfg.decay, cfg.brake_gain, cfg.engine_gain,
                                                           cfg.theta_gain), "n_c": self.n_c})
        self.state_names, self.input_names = self.model.state_names, self.model.input_names
        self.x0 = np.array([cfg.x0], float)
        self.u_lo = np.zeros(2)
        self.u_hi = np.array([cfg.brake_max, cfg.engine_max], float)
        self.x_lo, self.x_hi = np.array([cfg.x_min]), np.array([cfg.x_max])
        ref = np.atleast_1d(np.asarray(cfg.x_ref, float))
        self.x_ref_cycle = np.resize(ref, self.n_c) if ref.size == 1 else ref
        F = np.array([[1.0], [-1.0], [0.0], [0.0], [0.0], [0.0]])
        G = np.vstack([np.zeros((2, 2)), np.eye(2), -np.eye(2)])
        f = np.concatenate([self.x_hi, -self.x_lo, self.u_hi, -self.u_lo])
        xr, ur = self.x_hi - self.x_lo, self.u_hi - self.u_lo
        self.constraints = Constraints(F, G, f, names=("v<=max", "v>=min", "brake<=max", "engine<=max", "brake>=0",
                                                       "engine>=0"),
                                       scale=np.concatenate([xr, xr, ur, ur]))
        self.W = Polytope.box(-np.array([cfg.v_max]), np.array([cfg.v_max]))

    # --------------------------------------------------------------------------- protocol
    def phase(self, t: float) -> int:
        return int(round(t / self.cfg.dt)) % self.n_c

    def theta_true(self, t: float) -> np.ndarray:
        return self.schedule[[self.phase(t)]]

    def initial_state(self) -> np.ndarray:
        return self.x0.copy()

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), self.u_lo, self.u_hi)

    def problem(self) -> ControlProblem:
        c = self.cfg
        lo, hi = np.array([c.prior_centre - c.prior_radius]), np.array([c.prior_centre + c.prior_radius])
        return ControlProblem(model=self.model, constraints=self.constraints, theta_lo=lo, theta_hi=hi, W=self.W,
                              x_ref=self.x_ref_cycle[:1].copy(), x_bounds=(self.x_lo, self.x_hi),
                              u_bounds=(self.u_lo, self.u_hi), Q=np.eye(1), R=np.diag([0.0, c.fuel_weight]),
                              economic={"x_ref": self.x_ref_cycle.copy(), "fuel_weight": c.fuel_weight,
                                        "rate_weight": c.rate_weight, "prior_centre": c.prior_centre,
                                        "prior_radius": c.prior_radius})

    def noise(self, x, rng) -> float:
        law, vm = self.cfg.noise, self.cfg.v_max
        if law == "sign":
            return float(vm * rng.choice([-1.0, 1.0]))
        if law == "uniform":
            return float(rng.uniform(-vm, vm))
        if law == "worst":
            return float(vm * (1.0 if x[0] >= 0 else -1.0))
        return 0.0

    def simulate(self, x, u, t: float, rng) -> tuple[np.ndarray, np.ndarray]:
        u = self.saturate(u)
        v = self.noise(x, rng)
        x_next = self.model.step(x, u, self.theta_true(t)) + v
        return x_next, np.array([v])

    def stage_cost(self, x, u, x_prev, t: float) -> float:
        """l(x_k, u_k) with the reference of the phase at time t."""
        ref = self.x_ref_cycle[self.phase(t)]
        return economic_cost(float(x[0]), float(u[1]), float(x_prev[0]), ref, self.cfg.fuel_weight,
                             self.cfg.rate_weight)


def economic_cost(x: float, u2: float, x_prev: float, x_ref: float, w_fuel: float, w_acc: float) -> float:
    """l = (x - x_ref)^2 + w_fuel u2^2 + w_acc (x - x_prev)^2 (sec. 3.6)."""
    return (x - x_ref) ** 2 + w_fuel * u2 ** 2 + w_acc * (x - x_prev) ** 2
