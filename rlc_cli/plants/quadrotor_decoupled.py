"""The decoupled architecture on the full nonlinear Crazyflie (the flight code's experiments 1 and 2).

Truth: the 12-state rigid body of rlc_cli/plants/quadrotor.py, RK4 at `h` (1 ms); every MPC period
(`dt`, 0.1 s) the altitude controller's collective thrust T is held (zero-order hold) and split equally over the
rotors (each times its efficiency); inside the period the flight code's rate-mode LQR on x, y and yaw runs every
`loop_dt` (200 Hz) on the (optionally noisy) measured state and its body-rate commands are tracked by the onboard
rate loop (first-order, 0.02 s). Scenarios change the mass, the efficiencies and the wind force; a bounded vertical
disturbance acceleration |a| <= a_max is drawn per MPC period (the `disturbance` law).

What the altitude controller knows (same as `quadrotor_altitude`): x_c = (z, z_dot), u = T, th = eps_bar/m, the exact
ZOH model x_c+ = A x_c + th B_1 T + E_0 + w, W from a_max plus `w_margin` (the tilt and linearisation error of the
decoupling: lift T cos(roll) cos(pitch) instead of T), and with `noise=true` the measurement-noise box on (z, z_dot)
(thesis sec. 2.9), which the set-membership update inflates by and the tube starts around.

The runner logs the full 12-state truth (x_<name> columns), the controller's measured state (y_z, y_z_dot) and the
effective disturbance w = x_c+ - (A x_c + th* B_1 T + E_0) (what W must cover) in the controller's coordinates.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..core.contracts import PlantSpec
from ..core.schema import (PosFloat)

import numpy as np

from . import quadrotor as qd
from .quadrotor_altitude import QuadrotorAltitude, QuadrotorAltitudeCfg


class QuadrotorDecoupledCfg(QuadrotorAltitudeCfg):
    """The decoupled architecture on the full 12-state Crazyflie: altitude RAMPC on (z, z_dot) with the
    collective thrust, x/y/yaw by the flight code's rate-mode LQR at `loop_dt` (plants/quadrotor_decoupled.py)."""

    name: Literal["quadrotor_decoupled"]
    disturbance: Literal["uniform", "vertex", "acceleration", "none"] = "acceleration"  # as the flight code
    loop_dt: PosFloat = 0.005  # the inner loop (LQR + rate loop) period [s] (200 Hz)
    h: PosFloat = 0.001  # RK4 step of the truth [s]
    w_margin: Annotated[float, Field(ge=0)] = 0.05  # acceleration added to W for the tilt/linearisation error
    position0: tuple[float, float] = (0.1, -0.1)  # initial x, y [m] (z from x0)
    yaw0: float = 0.2
    xy_ref: tuple[float, float] = (0.0, 0.0)
    yaw_ref: float = 0.0
    noise: bool = False  # bounded measurement noise (thesis sec. 2.9): the SME inflates, the tube starts around it
    noise_bounds: tuple[PosFloat, PosFloat, PosFloat, PosFloat] = (0.01, 0.02, 0.0044, 0.02)  # pos, vel, ang, rate

    @model_validator(mode="after")
    def _check_loop(self):
        k = self.dt / self.loop_dt
        if abs(k - round(k)) > 1e-9 or k < 1:
            raise ValueError(f"loop_dt: the MPC period dt={self.dt} must be a multiple of loop_dt={self.loop_dt}")
        if self.h > self.loop_dt:
            raise ValueError(f"h: the integration step {self.h} must not exceed loop_dt={self.loop_dt}")
        return self


class QuadrotorDecoupled(QuadrotorAltitude):
    name = "quadrotor_decoupled"
    Config = QuadrotorDecoupledCfg
    spec = PlantSpec(offers=QuadrotorAltitude.spec.offers | {"project", "measure", "rotors"}, vehicle="quadrotor")
    full_state_names = qd.STATE_NAMES

    def __init__(self, cfg, scenario=None):
        super().__init__(cfg, scenario)
        self.params = qd.CrazyflieParams(m=cfg.mass, g=cfg.g, f_max=cfg.thrust_max / 4.0)
        self.loop = qd.DecoupledInnerLoop()
        pos, vel, ang, rate = cfg.noise_bounds
        self.noise_full = np.repeat([pos, vel, ang, rate], 3) if cfg.noise else np.zeros(12)
        self.noise = np.array([pos, vel]) if cfg.noise else None  # on (z, z_dot): what the controller is told
        self.ref = (float(cfg.xy_ref[0]), float(cfg.xy_ref[1]), float(cfg.yaw_ref))
        self._eps_last = np.ones(4)

    # ---------------------------------------------------------------- controller's view
    def problem(self):
        pr = super().problem()
        from dataclasses import replace
        return replace(pr, noise=self.noise)

    def project(self, x) -> np.ndarray:
        """The controller's coordinates of the true state: (z, z_dot)."""
        x = np.asarray(x, float)
        return np.array([x[qd.IZ], x[qd.IVZ]])

    def measure(self, x, rng) -> np.ndarray:
        if self.noise is None:
            return self.project(x)
        return self.project(x) + rng.uniform(-self.noise, self.noise)

    # ---------------------------------------------------------------- the truth
    def initial_state(self) -> np.ndarray:
        c = self.cfg
        return qd.hover_state((c.position0[0], c.position0[1], c.x0[0]), c.yaw0) + \
            np.eye(12)[qd.IVZ] * c.x0[1]

    def simulate(self, x, u, t: float, rng) -> tuple[np.ndarray, np.ndarray]:
        m = self.mass_at(t)
        eps = self.efficiencies(t)
        T = float(self.saturate(u)[0])
        w = self.disturbance(rng)  # (z, z_dot) effect of a held vertical acceleration: a = w_z_dot / dt
        a_z = float(w[1]) / self.dt if self.cfg.disturbance in ("acceleration", "uniform", "vertex") else 0.0
        a_ext = self.force(t) / m + np.array([0.0, 0.0, a_z])
        gust = getattr(self, "a_true", 0.0) - float(self.cfg.a_max)
        if gust > 0:  # wind in disturbance mode: a horizontal gust inside the bound as well
            a_ext[:2] += rng.uniform(-gust, gust, 2)
        meas = None
        if self.cfg.noise:
            def meas(s):
                return qd.measure(s, rng, self.noise_full)
        x_next = qd.simulate_decoupled(x, T, self.dt, self.params, m=m, eps=eps, a_ext=a_ext, ref=self.ref,
                                       loop_dt=self.cfg.loop_dt, h=self.cfg.h, loop=self.loop, measure_fn=meas)
        self._eps_last = eps
        xc, xc_next = self.project(x), self.project(x_next)
        w_eff = xc_next - self.model.step(xc, np.array([T]), self.theta_true(t))
        return x_next, w_eff

    # ---------------------------------------------------------------- viewer
    def pose(self, x):
        return qd.pose(x)

    def rotors(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """World positions (4, 3) of the rotors and their thrust vectors (4, 3) [N] (eps_i T/4 along body z)."""
        pos, axis = qd.rotor_positions(x, self.params)
        f = np.clip(float(np.asarray(u, float)[0]) / 4.0, 0.0, self.params.f_max) * self._eps_last
        return pos, np.outer(f, axis)
