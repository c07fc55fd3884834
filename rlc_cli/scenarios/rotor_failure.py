"""Single rotor failure (thesis sec. 3.4): rotor `rotor` (1..4, M1 front-right, M2 back-right,
M3 back-left, M4 front-left) drops to efficiency `efficiency` at `at` seconds (PROPOSED: rotor 2, 0.7, 10 s).

Direct architecture, mass known: theta = eps_r (its column of B, thrust and torques); decoupled architecture:
the collective efficiency (3 + eps_r)/4 enters theta = eps_bar/m and the torque imbalance is the attitude loop's.
Prior: eps in [eps_min, 1] (`eps_prior_min`, default 0.6).
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field


import numpy as np

from ..core.contracts import ScenarioEffects
from .base import EfficiencyDropCfg, Scenario


class RotorFailureCfg(EfficiencyDropCfg):
    name: Literal["rotor_failure"]
    rotor: Annotated[int, Field(ge=1, le=4)] = 2
    at: Optional[Annotated[float, Field(ge=0)]] = 10.0

    def effects(self) -> ScenarioEffects:
        return ScenarioEffects(rotors="one", rotor=int(self.rotor), eps_prior_min=float(self.eps_prior_min),
                               mass_known=bool(self.mass_known))


class RotorFailure(Scenario):
    name = "rotor_failure"
    Config = RotorFailureCfg

    def efficiencies(self, t: float) -> np.ndarray:
        e = np.ones(4)
        if self.cfg.at is not None and t >= self.cfg.at:
            e[self.cfg.rotor - 1] = self.cfg.efficiency
        return e

    def event_text(self) -> str:
        return f"rotor {self.cfg.rotor} at {self.cfg.efficiency * 100:.0f} %"
