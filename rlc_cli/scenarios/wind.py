"""Constant wind (thesis sec. 3.3), as unknown parameters or as a bounded disturbance.

The wind is a constant horizontal force `force` [N] in the world frame (PROPOSED 0.01 N, a ~ 0.3 m/s^2 on 32 g),
acting from `at` seconds (0: from the start).

`mode=parameter`: the direct controller's model carries theta = (1/m, a_wx, a_wy) (E_1 = e_vx, E_2 = e_vy) with the
prior |a_w| <= `accel_prior` per axis; the decoupled altitude loop keeps theta = 1/m (the horizontal force is the x/y
LQR's disturbance). `mode=disturbance`: theta = 1/m and the bound `gust` [m/s^2] is added to W on every axis the
controller models (ZOH effect |w_p| <= a Ts^2/2, |w_v| <= a Ts); the truth then also gusts uniformly within it.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from ..core.schema import (Model, PosFloat)

import numpy as np

from .base import Scenario


class WindCfg(Model):
    name: Literal["wind"]
    description: str = ""
    mode: Literal["parameter", "disturbance"] = "parameter"
    force: tuple[float, float, float] = (0.01, 0.005, 0.0)  # world-frame force [N]
    at: Annotated[float, Field(ge=0)] = 0.0
    accel_prior: PosFloat = 0.5  # parameter mode: |a_w| <= accel_prior per axis [m/s^2]
    gust: Annotated[float, Field(ge=0)] = 0.5  # disturbance mode: |a| <= gust [m/s^2]


class Wind(Scenario):
    name = "wind"
    Config = WindCfg
    needs_vehicle = "quadrotor"  # changes rotors/wind: a plant with vehicle = "quadrotor"

    @property
    def kind(self) -> str:
        return "wind" if self.cfg.mode == "parameter" else "mass"

    def force(self, t: float) -> np.ndarray:
        if t < self.cfg.at:
            return np.zeros(3)
        return np.asarray(self.cfg.force, float)

    def changes(self) -> list[float]:
        return [float(self.cfg.at)] if self.cfg.at > 0 else []  # wind from the start is no jump

    def event_text(self) -> str:  # logged at step 0 for at = 0 too (the runner asks for (t - dt, t])
        f = np.asarray(self.cfg.force, float)
        return f"wind on: force ({f[0]:.3g}, {f[1]:.3g}, {f[2]:.3g}) N, mode {self.cfg.mode}"
