"""Decoupled quadrotor altitude loop (the thesis flight code's experiment 1 "mass").

State x = (z, z_dot) [m, m/s], input u = collective (absolute) thrust T [N], parameter th = 1/m [1/kg]:

    z_ddot = th T - g + a,      |a| <= a_max  (bounded vertical disturbance acceleration)

Controller's model (thesis eqs. 2.1-2.5 with the affine term; the absolute-thrust Fix 1 of
docs/design-notes.md, "Model and coordinates"): exact ZOH at the MPC rate (or the code's
forward Euler), x+ = A x + th B_1 T + E_0 + w with E_0 = ZOH of (0, -g) (gravity, known) and
W = {|w_z| <= a_max Ts^2/2, |w_zdot| <= a_max Ts} (exact ZOH effect of the bounded acceleration; with a_max = 0.384
this is the code's |w_z| <= 1.92e-3, |w_zdot| <= 3.84e-2).

Constraints (the flight code's): z in [0.1, 1.5] m, |z_dot| <= 10 m/s, T in [0, 0.6388] N. Prior m in [27, 37] g.

Truth: exact integration over the step with the true mass (the scenario may change it) plus a disturbance drawn in W
by the configured law (`uniform`, `vertex` = random vertices of W, `acceleration` = ZOH of a uniform a, `none`),
and thrust saturation to [0, T_max].

Scenarios (thesis secs. 3.2-3.5, decoupled reading): the parameter is the collective efficiency over the mass,
th = eps_bar / m with eps_bar the mean rotor efficiency (= 1/m without failures). mass_drop and wind keep the mass
prior th in [1/m_max, 1/m_min]; rotor_failure widens it to eps_bar in [(3 + eps_min)/4, 1], power_loss to
eps in [eps_min, 1]. The wind in mode=parameter adds its vertical acceleration wind_az = F_z/m as a second unknown
parameter, th = (eps_bar/m, wind_az), z_ddot = th_1 T - g + th_2 + a, i.e. E_2 = ZOH of e_vz = (Ts^2/2, Ts), with the
prior |wind_az| <= accel_prior; its default force has a downdraft of -0.01 N (wind_az = -0.3125 m/s^2 on 32 g; numbers
and the thrust margin in docs/design-notes.md, "Wind that the altitude loop feels"); the horizontal part has no
effect on the altitude loop (the x/y LQR's business on the decoupled plant). `wind.mode=disturbance` adds its gust
bound to W and draws it in the truth; a vertical force given there is a known-to-the-truth acceleration F_z/m.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field, model_validator

from ..core.schema import (CostWeights, Model, PosFloat, plural, weight_size)

import numpy as np

from ..core.contracts import NO_EFFECTS, ControlProblem, PlantSpec, ScenarioEffects, ScenarioView
from ..core.models import AffineModel, Constraints, euler_affine, zoh_affine
from ..core.polytope import Polytope
from .base import ScenarioTruth
from .quadrotor import UNITS


def _mat(v) -> np.ndarray:
    return np.diag(v) if np.ndim(v) == 1 else np.asarray(v, float)


WIND_VERTICAL_DEFAULT = -0.01  # [N] the downdraft the altitude loops learn (docs/design-notes.md)


def altitude_prior(mass_prior, fx: ScenarioEffects, mass=None) -> tuple[np.ndarray, np.ndarray]:
    """Theta_0 of th = eps_bar/m under the scenario's effects (code: power loss [16.22, 37.04]). The failure
    scenarios take the mass as known (`mass_known`, default true: the payload is not the unknown there), so
    th in [eps_bar_min/m, 1/m]; otherwise the mass prior widens it to [eps_bar_min/m_max, 1/m_min]. One rotor at
    eps_min lowers the collective efficiency eps_bar to (3 + eps_min)/4, all rotors to eps_min."""
    m_lo, m_hi = float(mass_prior[0]), float(mass_prior[1])
    if fx.mass_known and mass is not None:
        m_lo = m_hi = float(mass)
    eps_min = float(fx.eps_prior_min)
    e_lo = {"one": (3.0 + eps_min) / 4.0, "all": eps_min}.get(fx.rotors, 1.0)
    return np.array([e_lo / m_hi]), np.array([1.0 / m_lo])


def wind_prior(theta_lo, theta_hi, fx: ScenarioEffects) -> tuple[np.ndarray, np.ndarray]:
    """Theta_0 with the wind's wind_az appended (|wind_az| <= accel_prior) when the altitude loop learns it."""
    if not fx.learns_wind:
        return theta_lo, theta_hi
    a = float(fx.wind_accel_prior)
    return np.append(theta_lo, -a), np.append(theta_hi, a)


def wind_vertical_default(fx: ScenarioEffects) -> float:
    """The altitude loops' default vertical wind force [N]: the downdraft when they learn it, else none."""
    return WIND_VERTICAL_DEFAULT if fx.learns_wind else 0.0


class QuadrotorAltitudeCfg(Model):
    name: Literal["quadrotor_altitude"]
    description: str = ""
    dt: PosFloat = 0.1
    g: PosFloat = 9.81
    mass: PosFloat = 0.032
    mass_prior: tuple[PosFloat, PosFloat] = (0.027, 0.037)
    discretization: Literal["zoh", "euler"] = "zoh"
    a_max: Annotated[float, Field(ge=0)] = 0.384
    disturbance: Literal["uniform", "vertex", "acceleration", "none"] = "uniform"
    z_ref: float = 0.8
    z_min: float = 0.1
    z_max: float = 1.5
    vz_max: PosFloat = 10.0
    thrust_max: PosFloat = 0.6388
    x0: tuple[float, float] = (0.4, 0.0)
    # a piecewise-constant altitude set-point: (t [s], z_ref [m]) pairs, t increasing; before the first t the
    # set-point is z_ref. None: the scenario's flight (the wind's identification steps, else the constant z_ref)
    reference: Optional[list[tuple[Annotated[float, Field(ge=0)], float]]] = None
    cost: CostWeights = CostWeights()

    @model_validator(mode="after")
    def _check(self):
        lo, hi = self.mass_prior
        if not lo < hi:
            raise ValueError(f"mass_prior: must be increasing (got {list(self.mass_prior)})")
        if not lo <= self.mass <= hi:
            raise ValueError(f"mass: the true mass {self.mass} is outside mass_prior {list(self.mass_prior)}: "
                             "theta* must lie in Theta_0")
        if not self.z_min < self.z_ref < self.z_max:
            raise ValueError(f"z_ref: {self.z_ref} must lie strictly inside [z_min, z_max] = [{self.z_min}, "
                             f"{self.z_max}]")
        if self.reference is not None:
            ts = [t for t, _ in self.reference]
            if not self.reference or any(b <= a for a, b in zip(ts, ts[1:])):
                raise ValueError(f"reference: give (t, z) pairs with strictly increasing t (got {self.reference})")
            bad = [z for _, z in self.reference if not self.z_min < z < self.z_max]
            if bad:
                raise ValueError(f"reference: the set-point {bad[0]} must lie strictly inside [z_min, z_max] = "
                                 f"[{self.z_min}, {self.z_max}]")
        if not self.z_min <= self.x0[0] <= self.z_max or abs(self.x0[1]) > self.vz_max:
            raise ValueError(f"x0: {list(self.x0)} violates the state constraints")
        if self.thrust_max <= self.g * hi:
            raise ValueError(f"thrust_max: {self.thrust_max} N cannot hover the heaviest prior mass {hi} kg")
        n, m = self.sizes()
        weight_size("cost.Q", self.cost.Q, n, f"the {self.name} plant has {plural(n, 'state')} (z, z_dot)")
        weight_size("cost.R", self.cost.R, m, f"the {self.name} plant has {plural(m, 'input')} (the thrust)")
        return self

    def sizes(self) -> tuple[int, int]:
        """(states, inputs) of the controller's model: (z, z_dot) and the collective thrust."""
        return 2, 1


    def n_params(self, effects: ScenarioEffects = NO_EFFECTS) -> int:
        return 2 if effects.learns_wind else 1

    def theta_true0(self, effects: ScenarioEffects = NO_EFFECTS) -> np.ndarray:
        """th* with the wind on (the value Theta_0 must contain, also for a wind that starts later)."""
        if not effects.learns_wind:
            return np.array([1.0 / self.mass])
        fz = float(effects.wind_vector(wind_vertical_default(effects))[2])
        return np.array([1.0 / self.mass, fz / self.mass])

    def default_prior(self, effects: ScenarioEffects = NO_EFFECTS):
        return wind_prior(*altitude_prior(self.mass_prior, effects, self.mass), effects)


class QuadrotorAltitude(ScenarioTruth):
    name = "quadrotor_altitude"
    Config = QuadrotorAltitudeCfg
    spec = PlantSpec(offers={"pose", "force", "reference"}, vehicle="quadrotor")  # the quadrotor scenarios apply
    state_names = ("z", "z_dot")
    input_names = ("thrust",)
    param_names = ("inv_mass",)

    @classmethod
    def build(cls, cfg, scenario, run):
        return cls(cfg, scenario)

    def __init__(self, cfg, scenario: ScenarioView | None = None):
        self.cfg = cfg
        self.scenario = scenario
        self.dt = float(cfg.dt)
        g = float(cfg.g)
        fx = NO_EFFECTS if scenario is None else scenario.effects
        self.learns_wind = fx.learns_wind
        self.wind_vertical = wind_vertical_default(fx)
        Ac = np.array([[0.0, 1.0], [0.0, 0.0]])
        Bc0 = np.zeros((2, 1))
        Bc = np.array([[[0.0], [1.0]]])
        ec0 = np.array([0.0, -g])
        ec = np.zeros((1, 2))
        if self.learns_wind:  # th_2 = wind_az enters v_z like gravity: E_2 = ZOH of e_vz
            Bc = np.concatenate([Bc, np.zeros((1, 2, 1))])
            ec = np.array([[0.0, 0.0], [0.0, 1.0]])
        disc = zoh_affine if cfg.discretization == "zoh" else euler_affine
        A0, B0, B, E0, E = disc(Ac, Bc0, Bc, ec0, ec, self.dt)
        self.exact = zoh_affine(Ac, Bc0, Bc, ec0, ec, self.dt)  # the truth integrates exactly
        if fx.rotors is not None:
            self.param_names = ("eps_over_mass",)  # th = eps_bar/m: the collective efficiency over the mass
        if self.learns_wind:
            self.param_names = (*self.param_names, "wind_az")
        self.model = AffineModel(A0=A0, B0=B0, E0=E0, A=np.zeros((len(self.param_names), 2, 2)), B=B, E=E,
                                 state_names=self.state_names, input_names=self.input_names,
                                 param_names=self.param_names, dt=self.dt, units=UNITS)
        self.a_true = float(cfg.a_max) + fx.gust  # the truth's disturbance acceleration bound (+ a gusting wind's)
        a = self.a_true + float(getattr(cfg, "w_margin", 0.0))  # W may add a model-error margin (decoupled)
        self.w_true = np.array([self.a_true * self.dt ** 2 / 2, self.a_true * self.dt])
        self.w_max = np.array([a * self.dt ** 2 / 2, a * self.dt])
        self.W = Polytope.box(-self.w_max, self.w_max)
        F = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [0.0, 0.0], [0.0, 0.0]])
        G = np.array([[0.0], [0.0], [0.0], [0.0], [1.0], [-1.0]])
        f = np.array([cfg.z_max, -cfg.z_min, cfg.vz_max, cfg.vz_max, cfg.thrust_max, 0.0])
        zr, vr, tr = cfg.z_max - cfg.z_min, 2 * cfg.vz_max, cfg.thrust_max  # ranges: margins as fractions of them
        self.constraints = Constraints(F, G, f, names=("z_max", "z_min", "vz_max", "vz_min", "thrust_max",
                                                         "thrust_min"), scale=np.array([zr, zr, vr, vr, tr, tr]))
        self.x_ref = np.array([cfg.z_ref, 0.0])
        self.theta_lo, self.theta_hi = wind_prior(*altitude_prior(cfg.mass_prior, fx, cfg.mass), fx)
        self._schedule = self._reference_schedule(cfg, fx)

    @staticmethod
    def _reference_schedule(cfg, fx: ScenarioEffects):
        """The set-point schedule: ("table", times, z values) from plant.reference, ("steps", height, dwell) for the
        wind's identification manoeuvre, or None (the constant z_ref)."""
        if cfg.reference is not None:
            return ("table", np.array([t for t, _ in cfg.reference]), np.array([z for _, z in cfg.reference]))
        steps = fx.manoeuvre
        if steps is None:
            return None
        hgt = steps[0]
        if not (cfg.z_min < cfg.z_ref - hgt and cfg.z_ref + hgt < cfg.z_max):
            raise ValueError(f"scenario.step_height: the set-points z_ref +- {hgt} = [{cfg.z_ref - hgt:.4g}, "
                             f"{cfg.z_ref + hgt:.4g}] must lie strictly inside [z_min, z_max] = [{cfg.z_min}, "
                             f"{cfg.z_max}]")
        return ("steps", *steps)

    # ---------------------------------------------------------------- the set-point (ReferenceSchedule)
    def reference(self, t: float) -> np.ndarray:
        """x_ref(t) = (z_ref(t), 0): piecewise constant (plant.reference), the identification steps z_ref +
        step_height, z_ref - step_height, ... held step_dwell each from t = 0, or the constant z_ref."""
        sch, z = self._schedule, float(self.cfg.z_ref)
        if sch is not None and sch[0] == "table":
            i = int(np.searchsorted(sch[1], t + 1e-9, side="right")) - 1  # the last entry at or before t
            z = z if i < 0 else float(sch[2][i])
        elif sch is not None:
            _, hgt, dwell = sch
            z += hgt if int(np.floor(t / dwell + 1e-9)) % 2 == 0 else -hgt
        return np.array([z, 0.0])

    def reference_points(self) -> np.ndarray:
        """Every set-point the schedule visits (k x 2)."""
        sch, z = self._schedule, float(self.cfg.z_ref)
        if sch is None:
            zs = [z]
        elif sch[0] == "table":
            zs = ([z] if sch[1][0] > 0 else []) + [float(v) for v in sch[2]]
        else:
            zs = [z + sch[1], z - sch[1]]
        return np.array([[v, 0.0] for v in zs])

    # ---------------------------------------------------------------- what the controller may know
    def problem(self) -> ControlProblem:
        c = self.cfg
        return ControlProblem(model=self.model, constraints=self.constraints, theta_lo=self.theta_lo,
                              theta_hi=self.theta_hi, W=self.W, x_ref=self.x_ref,
                              x_bounds=(np.array([c.z_min, -c.vz_max]), np.array([c.z_max, c.vz_max])),
                              u_bounds=(np.array([0.0]), np.array([c.thrust_max])),
                              Q=_mat(c.cost.Q), R=_mat(c.cost.R))

    # ---------------------------------------------------------------- the truth
    def theta_true(self, t: float) -> np.ndarray:
        m = self.mass_at(t)
        th = float(np.mean(self.efficiencies(t))) / m
        return np.array([th, float(self.force(t)[2]) / m]) if self.learns_wind else np.array([th])

    def initial_state(self) -> np.ndarray:
        return np.array(self.cfg.x0, dtype=float)

    def disturbance(self, rng: np.random.Generator) -> np.ndarray:
        law = self.cfg.disturbance
        if law == "none":
            return np.zeros(2)
        if law == "uniform":
            return rng.uniform(-self.w_true, self.w_true)
        if law == "vertex":
            return self.w_true * rng.choice([-1.0, 1.0], size=2)
        a = rng.uniform(-1.0, 1.0)  # acceleration
        return a * self.w_true

    def pose(self, x) -> list[float]:
        """Position of the vehicle in the 3D view (the altitude loop flies on the z axis)."""
        return [0.0, 0.0, float(x[0])]

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), 0.0, self.cfg.thrust_max)

    def simulate(self, x, u, t: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One MPC period of the truth. Returns (x_next, w) with w the disturbance that acted."""
        Ad, _, Bd, Ed0, Ed = self.exact
        th = self.theta_true(t)
        T = self.saturate(u)
        w = self.disturbance(rng)
        if self.learns_wind:  # the wind is the parameter th_2 (E_2 its exact ZOH), not part of w
            return Ad @ x + th[0] * (Bd[0] @ T) + Ed0 + th[1] * Ed[1] + w, w
        fz = float(self.force(t)[2]) / self.mass_at(t)  # a vertical wind force (its ZOH effect), if any
        if fz:
            w = w + fz * np.array([self.dt ** 2 / 2, self.dt])
        x_next = Ad @ x + th[0] * (Bd[0] @ T) + Ed0 + w
        return x_next, w
