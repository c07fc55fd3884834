"""Constant wind (thesis sec. 3.3), as unknown parameters or as a bounded disturbance.

The wind is a constant force `force` [N] in the world frame, acting from `at` seconds (0: from the start). With
`force: null` (the default) it is the plant's default wind (`wind_vector`): the horizontal (0.01, 0.005) N (PROPOSED
0.01 N, a ~ 0.3 m/s^2 on 32 g) plus the plant's vertical default, a downdraft of -0.01 N on the
altitude loops in mode=parameter (their WIND_VERTICAL_DEFAULT; docs/design-notes.md, "Wind that the altitude loop
feels") and 0 elsewhere.

`mode=parameter`: the direct controller's model has theta = (1/m, wind_ax, wind_ay) (E_1 = e_vx, E_2 = e_vy) with the
prior |a_w| <= `accel_prior` per axis; the altitude loops (quadrotor_altitude, quadrotor_decoupled) carry
theta = (eps_bar/m, wind_az) with E_2 = e_vz (the horizontal force is the x/y LQR's disturbance).
`mode=disturbance`: theta = 1/m and the bound `gust` [m/s^2] is added to W on every axis the controller models (ZOH
effect |w_p| <= a Ts^2/2, |w_v| <= a Ts); the truth then also gusts uniformly within it.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field

from ..core.contracts import ScenarioEffects
from ..core.schema import PosFloat

import numpy as np

from .base import Scenario, VehicleScenarioCfg

HORIZONTAL_DEFAULT = (0.01, 0.005)  # [N] proposed, not the thesis' (docs/design-notes.md: Quadrotor scenarios)


class WindCfg(VehicleScenarioCfg):
    name: Literal["wind"]
    description: str = ""
    mode: Literal["parameter", "disturbance"] = "parameter"
    force: Optional[tuple[float, float, float]] = None  # world-frame force [N]; null: the plant's default wind
    at: Annotated[float, Field(ge=0)] = 0.0
    accel_prior: PosFloat = 0.5  # parameter mode: |a_w| <= accel_prior per axis [m/s^2]
    gust: Annotated[float, Field(ge=0)] = 0.5  # disturbance mode: |a| <= gust [m/s^2]
    # parameter mode on the altitude loops: the flight's set-point. `steps` (default) is the identification
    # manoeuvre, z_ref + step_height, z_ref - step_height, ... each held step_dwell seconds from t = 0 (the
    # principle that sets both numbers: docs/design-notes.md, "Wind that the altitude loop feels"); `hover` flies
    # the constant z_ref (the take-off, then hover). An explicit plant.reference replaces either.
    manoeuvre: Literal["steps", "hover"] = "steps"
    step_height: PosFloat = 0.2  # [m]
    step_dwell: PosFloat = 0.4  # [s]

    def effects(self) -> ScenarioEffects:
        """The wind's effects; the identification steps only where the altitude loops learn it (mode=parameter)."""
        learns = self.mode == "parameter"
        return ScenarioEffects(
            wind=self.mode, wind_force=None if self.force is None else tuple(float(f) for f in self.force),
            wind_default=HORIZONTAL_DEFAULT, wind_accel_prior=float(self.accel_prior) if learns else 0.0,
            gust=0.0 if learns else float(self.gust),
            manoeuvre=(float(self.step_height), float(self.step_dwell)) if learns and self.manoeuvre == "steps"
            else None)


class Wind(Scenario):
    name = "wind"
    Config = WindCfg

    def force(self, t: float, vertical: float = 0.0) -> np.ndarray:
        """The force at t; `vertical` is the plant's default vertical part (used when `force` is null)."""
        if t < self.cfg.at:
            return np.zeros(3)
        return self.effects.wind_vector(vertical)

    def changes(self) -> list[float]:
        return [float(self.cfg.at)] if self.cfg.at > 0 else []  # wind from the start is no jump

    def event_text(self) -> str:  # logged at step 0 for at = 0 too (the runner asks for (t - dt, t])
        if self.cfg.force is None:
            h = HORIZONTAL_DEFAULT
            return f"wind on: force ({h[0]:.3g}, {h[1]:.3g}, the plant's vertical default) N, mode {self.cfg.mode}"
        f = np.asarray(self.cfg.force, float)
        return f"wind on: force ({f[0]:.3g}, {f[1]:.3g}, {f[2]:.3g}) N, mode {self.cfg.mode}"
