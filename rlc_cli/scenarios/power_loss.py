"""Power-delivery failure (thesis sec. 3.5): every rotor's efficiency drops to `efficiency` at `at`
seconds (the flight code emulates it by scaling the thrust command by 0.7 from 20 s after RAMPC start).

Decoupled / altitude: theta = eps/m, prior [eps_prior_min/m_max, 1/m_min] (code: [16.22, 37.04]); direct:
theta = (eps/m, eps) (thrust and torque rows).
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field


import numpy as np

from ..core.contracts import ScenarioEffects
from .base import EfficiencyDropCfg, Scenario


class PowerLossCfg(EfficiencyDropCfg):
    name: Literal["power_loss"]
    at: Optional[Annotated[float, Field(ge=0)]] = 20.0

    def effects(self) -> ScenarioEffects:
        return ScenarioEffects(rotors="all", eps_prior_min=float(self.eps_prior_min), mass_known=bool(self.mass_known))


class PowerLoss(Scenario):
    name = "power_loss"
    Config = PowerLossCfg

    def efficiencies(self, t: float) -> np.ndarray:
        if self.cfg.at is not None and t >= self.cfg.at:
            return np.full(4, float(self.cfg.efficiency))
        return np.ones(4)

    def event_text(self) -> str:
        return f"power at {self.cfg.efficiency * 100:.0f} % (all rotors)"
