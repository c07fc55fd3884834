"""The direct architecture (the thesis flight code's experiment 3): one MPC over the 12 states and the 4 rotor thrusts.

Truth: the nonlinear 12-state Crazyflie (rlc_cli/plants/quadrotor.py) integrated with RK4 at `h` under the held
rotor thrusts (saturated to [0, f_max]), with the scenario's mass, efficiencies and wind force, a bounded disturbance
acceleration |a_i| <= a_max on every axis (the `disturbance` law) and optional first-order motor lag.

Controller's model: the hover linearisation, exact ZOH at `dt`, absolute rotor thrusts, gravity in E0, and the
scenario's parameterisation (thesis ch. 3): mass th = 1/m; wind (mode=parameter) (1/m, wind_ax, wind_ay); rotor_failure
th = eps_r (mass known); power_loss th = (eps/m, eps). W is the box of the ZOH effect of the disturbance acceleration
plus `w_margin` (linearisation error) on the translational rows and, on the rotational rows, the per-step effect of
per-second bounds (the nonlinear kinematics and gyroscopic terms the linear model leaves out): `rotational_w`.

Constraints (the flight code's): x, y in [-0.7, 0.7] m, z in [0.1, 1.5] m, |v| <= v_max, |angles|, |rates| <= angle_max,
rotor thrust in [0, f_max]. Cost weights: Q = diag(0.9, 0.9, 1, 0.3 x3, 0.05, 0.05, 0.1, 0.02 x3), R = 0.4 I.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field, model_validator

from ..core.schema import (CostWeights, Model, PosFloat, plural, weight_size)

import numpy as np

from ..core.contracts import NO_EFFECTS, ControlProblem, PlantSpec, ScenarioEffects, ScenarioView
from ..core.models import Constraints
from ..core.polytope import Polytope
from .base import ScenarioTruth
from . import quadrotor as qd


class QuadrotorCfg(Model):
    """The direct architecture: one MPC over 12 states and 4 rotor thrusts (plants/quadrotor_direct.py)."""

    name: Literal["quadrotor"]
    description: str = ""
    dt: PosFloat = 0.1
    h: PosFloat = 0.001
    g: PosFloat = 9.81
    mass: PosFloat = 0.032
    mass_prior: tuple[PosFloat, PosFloat] = (0.027, 0.037)
    discretization: Literal["zoh", "euler"] = "zoh"
    a_max: Annotated[float, Field(ge=0)] = 0.384  # disturbance acceleration bound per axis [m/s^2]
    w_margin: Annotated[float, Field(ge=0)] = 0.1  # linearisation error on the translational rows [m/s^2]
    w_angle_rate: Annotated[float, Field(ge=0)] = 0.02  # unmodelled angle rate [rad/s]: W = w_angle_rate dt
    w_rate_accel: Annotated[float, Field(ge=0)] = 0.5  # unmodelled body angular acceleration [rad/s^2]: W = .. dt
    disturbance: Literal["uniform", "vertex", "none"] = "uniform"
    disturbance_axes: Literal["z", "xyz"] = "z"  # where a_max acts: z (the flight code's W) | xyz
    motor_tau: Optional[PosFloat] = None  # first-order motor lag [s]; null: ideal motors
    xy_max: PosFloat = 0.7
    z_ref: float = 0.8
    z_min: float = 0.1
    z_max: float = 1.5
    v_max: PosFloat = 10.0
    angle_max: PosFloat = 1.5707963
    rotor_thrust_max: PosFloat = 0.1597
    position0: tuple[float, float, float] = (0.1, -0.1, 0.6)
    yaw0: float = 0.0
    noise: bool = False
    cost: CostWeights = CostWeights(Q=[0.9, 0.9, 1.0, 0.3, 0.3, 0.3, 0.05, 0.05, 0.1, 0.02, 0.02, 0.02], R=[0.4] * 4)

    def n_params(self, effects: ScenarioEffects = NO_EFFECTS) -> int:
        return len(self.default_prior(effects)[0])

    def theta_true0(self, effects: ScenarioEffects = NO_EFFECTS) -> np.ndarray:
        lo, hi = self.default_prior(effects)
        kind = direct_kind(effects)
        if kind in ("mass", "wind"):
            th = np.zeros(len(lo))
            th[0] = 1.0 / self.mass
            return th
        return np.array([1.0 / self.mass, 1.0]) if kind == "power_loss" else np.array([1.0])

    def default_prior(self, effects: ScenarioEffects = NO_EFFECTS):
        return direct_prior(self, effects)

    @model_validator(mode="after")
    def _check(self):
        lo, hi = self.mass_prior
        if not lo < hi or not lo <= self.mass <= hi:
            raise ValueError(f"mass: {self.mass} must lie in an increasing mass_prior {list(self.mass_prior)}")
        if not self.z_min < self.z_ref < self.z_max:
            raise ValueError(f"z_ref: {self.z_ref} must lie strictly inside [z_min, z_max]")
        if 4 * self.rotor_thrust_max <= self.g * hi:
            raise ValueError(f"rotor_thrust_max: 4 x {self.rotor_thrust_max} N cannot hover {hi} kg")
        x, y, z = self.position0
        if max(abs(x), abs(y)) > self.xy_max or not self.z_min <= z <= self.z_max:
            raise ValueError(f"position0: {list(self.position0)} violates the position constraints")
        if abs(self.yaw0) > self.angle_max:
            raise ValueError(f"yaw0: {self.yaw0} rad violates the angle constraint |yaw| <= angle_max = "
                             f"{self.angle_max}")
        n, m = self.sizes()
        weight_size("cost.Q", self.cost.Q, n, f"the quadrotor plant has {plural(n, 'state')}")
        weight_size("cost.R", self.cost.R, m, f"the quadrotor plant has {plural(m, 'input')} (the rotor thrusts)")
        return self

    def sizes(self) -> tuple[int, int]:
        """(states, inputs) of the direct model: 12 rigid-body states, 4 rotor thrusts."""
        return 12, 4


def direct_kind(fx: ScenarioEffects) -> str:
    """The direct model's parameterisation under the scenario's effects (plants/quadrotor.py, direct_model): the
    learned wind, one rotor's efficiency, every rotor's (power loss), else the mass."""
    if fx.learns_wind:
        return "wind"
    return {"one": "rotor_failure", "all": "power_loss"}.get(fx.rotors, "mass")


# appended to the preflight's refusal of the methods built on X0's vertices (HT, EHT, FT; runner.build.preflight):
# measured on the block X0 of the wind and mass models (docs/design-notes.md, "HT on the direct plant")
X0_VERTICES_HINT = ("; measured: the block X0 (20, 52, 52 and 12 facets, n_H = 136) has 20 x 252 x 252 x 12 = "
                    "15,240,960 vertices, so HT's inclusion needs n_H n_V 2^p N = 3.3e11 rows at N = 20 for the "
                    "wind (p = 3) and 8.3e10 for the mass (p = 1)")


# the preflight's refusal of lam=auto with the SDP design (runner.build, PlantSpec.sdp_auto_refusal): measured
# (docs/design-notes.md, "The direct architecture")
SDP_AUTO_REFUSAL = ("the SDP tube designs on the 12-state direct model are intractable (measured: lambda = 0.9 gives a "
                    "70-facet X0 but w_bar = 0.36 and a stationary tube of 37 >> a_f = 0.83; lambda <= 0.8 or >= 0.95 "
                    "needs more than 200-400 facets), so lam=auto, which tries six rates, is refused; use "
                    "controller.design=block (the default), give one controller.lam to try it (bounded to 60 s), or "
                    "fly plant=quadrotor_decoupled")


class QuadrotorDirect(ScenarioTruth):
    name = "quadrotor"
    Config = QuadrotorCfg
    spec = PlantSpec(offers={"measure", "pose", "rotors", "force", "design_blocks", "tube_states",
                             "block_coupling_hint"}, vehicle="quadrotor", x0_vertices_hint=X0_VERTICES_HINT,
                     sdp_auto_refusal=SDP_AUTO_REFUSAL)
    # the plane the planned tube cross-sections are recorded in by default (core.contracts.TubeStates): the altitude
    # block (z, vz) of the block design (design_blocks), the loop the wind and mass scenarios excite
    tube_states = ("z", "vz")

    @classmethod
    def build(cls, cfg, scenario, run):
        return cls(cfg, scenario)

    def __init__(self, cfg, scenario: ScenarioView | None = None):
        self.cfg, self.scenario = cfg, scenario
        self.dt = float(cfg.dt)
        self.params = qd.CrazyflieParams(m=cfg.mass, g=cfg.g, f_max=cfg.rotor_thrust_max)
        fx = NO_EFFECTS if scenario is None else scenario.effects
        self.kind = direct_kind(fx)
        if self.kind == "wind" and fx.wind_force is not None and fx.wind_force[2] != 0.0:
            raise ValueError(f"scenario.force: the direct model learns theta = (1/m, wind_ax, wind_ay) only; a "
                             f"vertical force ({fx.wind_force[2]} N) would act outside W (fly it on "
                             "plant=quadrotor_altitude or quadrotor_decoupled, which learn wind_az, or use "
                             "scenario.mode=disturbance)")
        self.rotor = fx.rotor if self.kind == "rotor_failure" else None
        m_nominal = cfg.mass if self.kind in ("rotor_failure", "power_loss") else 0.5 * sum(cfg.mass_prior)
        self.model = qd.direct_model(qd.CrazyflieParams(m=m_nominal, g=cfg.g, f_max=cfg.rotor_thrust_max),
                                     self.kind, self.dt, cfg.discretization, rotor=self.rotor, m_known=cfg.mass)
        self.state_names, self.input_names = qd.STATE_NAMES, qd.INPUT_NAMES
        gust = fx.gust  # a gusting wind's bound (mode=disturbance), 0 otherwise
        axes = np.array([0.0, 0.0, 1.0]) if cfg.disturbance_axes == "z" else np.ones(3)
        self.a_true = float(cfg.a_max) * axes + gust  # per axis (x, y, z) [m/s^2]
        a = self.a_true + float(cfg.w_margin)
        w = np.concatenate([a * self.dt ** 2 / 2, a * self.dt, rotational_w(cfg.w_angle_rate, cfg.w_rate_accel,
                                                                           self.dt)])
        self.w_max = w
        self.W = Polytope.box(-w, w)
        pm, vm, am = cfg.xy_max, cfg.v_max, cfg.angle_max
        self.x_lo = np.array([-pm, -pm, cfg.z_min, -vm, -vm, -vm, -am, -am, -am, -am, -am, -am])
        self.x_hi = np.array([pm, pm, cfg.z_max, vm, vm, vm, am, am, am, am, am, am])
        self.u_lo, self.u_hi = np.zeros(4), np.full(4, cfg.rotor_thrust_max)
        F = np.vstack([np.eye(12), -np.eye(12), np.zeros((8, 12))])
        G = np.vstack([np.zeros((24, 4)), np.eye(4), -np.eye(4)])
        f = np.concatenate([self.x_hi, -self.x_lo, self.u_hi, -self.u_lo])
        xr, ur = self.x_hi - self.x_lo, self.u_hi - self.u_lo
        self.constraints = Constraints(F, G, f, scale=np.concatenate([xr, xr, ur, ur]))
        self.x_ref = np.zeros(12)
        self.x_ref[qd.IZ] = cfg.z_ref
        self.theta_lo, self.theta_hi = direct_prior(cfg, fx)
        self.x0 = qd.hover_state((cfg.position0[0], cfg.position0[1], cfg.position0[2]), cfg.yaw0)
        self.noise = np.asarray(qd.NOISE_BOUNDS, float).copy() if cfg.noise else None
        self._f_state = None
        self._eps_last = np.ones(4)

    # ---------------------------------------------------------------- what the controller may know
    def problem(self) -> ControlProblem:
        to = lambda v: np.diag(v) if np.ndim(v) == 1 else np.asarray(v, float)  # noqa: E731
        return ControlProblem(model=self.model, constraints=self.constraints, theta_lo=self.theta_lo,
                              theta_hi=self.theta_hi, W=self.W, x_ref=self.x_ref, x_bounds=(self.x_lo, self.x_hi),
                              u_bounds=(self.u_lo, self.u_hi), Q=to(self.cfg.cost.Q), R=to(self.cfg.cost.R),
                              noise=self.noise)

    @property
    def block_coupling_hint(self) -> str:
        """Appended to the block design's error (runner.tube_design): why the scenario is not flown directly, with
        the measured reasons of docs/design-notes.md ("rotor_failure is not flown directly", "power_loss is refused
        on the direct plant")."""
        if self.kind == "power_loss":
            return ("power_loss does not couple the blocks (eps scales the attitude blocks' torques by [0.6, 1]), "
                    "but no block X0 of the tried rates is usable: measured, lambda 0.8 needs more than 200 facets, "
                    "0.9 contracts only by 2.93, and 0.95 (controller.lam=0.95) gives 168 facets with a stationary "
                    "tube of 17.6 at the prior and w_bar/(1 - lambda) = 2.9 even for a known theta, against "
                    "a_f = 0.75 (150 of 150 QPs infeasible, fallback throughout); plant=quadrotor_decoupled flies "
                    "this scenario")
        return ("theta couples the plant's blocks, which a product X0 does not absorb (a rotor failure: one "
                "rotor's efficiency mixes its thrust into the torques; a joint 12-D "
                "ellipsoidal tube does not fly it either: at 20/50/100 Hz its stationary tube is 3-10 times too large "
                "for the rate rows, even after learning); plant=quadrotor_decoupled flies this scenario")

    def design_blocks(self):
        """The hover model's decoupled blocks for `core.design.block_design`: virtual inputs v = T f with
        T = [1 1 1 1; J^-1 M] (collective thrust, roll, pitch, yaw accelerations per N), blocks
        (z, vz) <- v_1, (y, vy, roll, p) <- v_2, (x, vx, pitch, q) <- v_3, (yaw, r) <- v_4, and the default shares
        of each rotor's thrust margin (z 0.4, roll 0.25, pitch 0.25, yaw 0.1). Exact for mass, wind and power_loss
        (theta scales whole virtual inputs); a rotor failure couples the blocks (checked by the design)."""
        T = np.vstack([np.ones(4), self.params.mixer / self.params.J_diag[:, None]])
        blocks = [((qd.IZ, qd.IVZ), 0), ((qd.IY, qd.IVY, qd.IPHI, qd.IP), 1), ((qd.IX, qd.IVX, qd.ITH, qd.IQ), 2),
                  ((qd.IPSI, qd.IR), 3)]
        return blocks, T, (0.4, 0.25, 0.25, 0.1)

    # ---------------------------------------------------------------- the truth
    def theta_true(self, t: float) -> np.ndarray:
        m = self.mass_at(t)
        return qd.direct_theta(self.kind, m, self.efficiencies(t), self.force(t) / m, rotor=self.rotor)

    def initial_state(self) -> np.ndarray:
        self._f_state = None
        return self.x0.copy()

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), self.u_lo, self.u_hi)

    def measure(self, x, rng) -> np.ndarray:
        x = np.asarray(x, float)
        return x if self.noise is None else x + rng.uniform(-self.noise, self.noise)

    def disturbance_accel(self, rng) -> np.ndarray:
        law, a = self.cfg.disturbance, self.a_true
        if law == "none":
            return np.zeros(3)
        if law == "vertex":
            return a * rng.choice([-1.0, 1.0], size=3)
        return rng.uniform(-1.0, 1.0, 3) * a

    def simulate(self, x, u, t: float, rng) -> tuple[np.ndarray, np.ndarray]:
        m, eps = self.mass_at(t), self.efficiencies(t)
        a_ext = self.force(t) / m + self.disturbance_accel(rng)
        f = self.saturate(u)
        x_next, self._f_state = qd.simulate_hold(x, f, self.dt, self.params, m=m, eps=eps, a_ext=a_ext,
                                                 h=self.cfg.h, motor_tau=self.cfg.motor_tau, f_state=self._f_state)
        self._eps_last = eps
        w = x_next - self.model.step(np.asarray(x, float), f, self.theta_true(t))  # what W must cover
        return x_next, w

    # ---------------------------------------------------------------- viewer
    def pose(self, x):
        return qd.pose(x)

    def rotors(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        pos, axis = qd.rotor_positions(x, self.params)
        f = self.saturate(u) * self._eps_last
        return pos, np.outer(f, axis)


def rotational_w(angle_rate: float, rate_accel: float, dt: float) -> np.ndarray:
    """W's half-widths on (roll, pitch, yaw, p, q, r) for one MPC period dt [s] (docs/design-notes.md, "W per
    second"). The rotational model error enters each row as a bounded derivative, |e_angle'| <= angle_rate [rad/s]
    and |e_rate'| <= rate_accel [rad/s^2]; over one period its effect is |int_0^dt e'| <= bound * dt, linear in dt.
    The defaults 0.02 rad/s and 0.5 rad/s^2 give the flight code's 10 Hz rows, 0.002 rad and 0.05 rad/s."""
    return np.concatenate([np.full(3, angle_rate * dt), np.full(3, rate_accel * dt)])


def direct_prior(cfg, fx: ScenarioEffects) -> tuple[np.ndarray, np.ndarray]:
    """Theta_0 of the direct model's parameter (thesis ch. 3): 1/m from the mass prior; wind accelerations within
    +-accel_prior; rotor / power efficiencies in [eps_prior_min, 1] with the plant's (known) mass."""
    m_lo, m_hi = cfg.mass_prior
    kind = direct_kind(fx)
    if kind == "mass":
        return np.array([1.0 / m_hi]), np.array([1.0 / m_lo])
    if kind == "wind":
        a = float(fx.wind_accel_prior)
        return np.array([1.0 / m_hi, -a, -a]), np.array([1.0 / m_lo, a, a])
    e_lo = float(fx.eps_prior_min)
    if kind == "rotor_failure":
        return np.array([e_lo]), np.array([1.0])
    return np.array([e_lo / cfg.mass, e_lo]), np.array([1.0 / cfg.mass, 1.0])
