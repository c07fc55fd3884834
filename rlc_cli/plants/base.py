"""What plants share. The protocol itself is duck-typed (see docs/extending.md): problem(), initial_state(),
theta_true(t), saturate(u), simulate(x, u, t, rng) -> (x_next, w), and optionally pose(x)."""

from __future__ import annotations

from typing import Optional

from pydantic import model_validator

from ..core.contracts import NO_EFFECTS, ScenarioEffects, ScenarioView
from ..core.schema import (Model)

import numpy as np


class UserPlantCfg(Model):
    """What the user plants share: theta_true and an optional own prior (prior_lower/prior_upper)."""

    theta_true: list[float]
    prior_lower: Optional[list[float]] = None
    prior_upper: Optional[list[float]] = None
    # the SI unit per state, input or parameter name ({"x0": "m", "theta0": "1/kg"}); a name without one is "-"
    units: Optional[dict[str, str]] = None

    def n_params(self, effects: ScenarioEffects = NO_EFFECTS) -> int:
        return len(self.theta_true)

    def theta_true0(self, effects: ScenarioEffects = NO_EFFECTS) -> np.ndarray:
        return np.asarray(self.theta_true, float)

    def default_prior(self, effects: ScenarioEffects = NO_EFFECTS):
        if self.prior_lower is None or self.prior_upper is None:
            return None
        return np.asarray(self.prior_lower, float), np.asarray(self.prior_upper, float)

    @model_validator(mode="after")
    def _prior_pair(self):
        if (self.prior_lower is None) != (self.prior_upper is None):
            raise ValueError("prior_lower: give prior_lower and prior_upper together")
        return self


class ConstantThetaPlant:
    """Mixin for plants with a constant true parameter `self.theta`, an initial state `self.x0` and an input box
    `[self.u_lo, self.u_hi]`."""

    theta: np.ndarray
    x0: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray

    @classmethod
    def build(cls, cfg, scenario, run):
        """Theta_0: the uncertainty section's prior if it gives one, else the plant's own (`cfg.default_prior()`)."""
        return cls(cfg, scenario, prior=run.uncertainty.prior.box() or cfg.default_prior())

    def theta_true(self, t: float) -> np.ndarray:
        return self.theta

    def initial_state(self) -> np.ndarray:
        return self.x0.copy()

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), self.u_lo, self.u_hi)


class ScenarioTruth:
    """Mixin for the quadrotor plants: the truth's mass, rotor efficiencies and wind force over time come from
    `self.scenario` (core.contracts.ScenarioView), the nominal mass from `self.cfg.mass`."""

    scenario: ScenarioView | None
    cfg: object
    wind_vertical = 0.0  # the plant's default vertical wind force [N] (the wind scenario's `force: null`)

    def mass_at(self, t: float) -> float:
        if self.scenario is not None:
            return float(self.scenario.mass(t, self.cfg.mass))
        return float(self.cfg.mass)

    def efficiencies(self, t: float) -> np.ndarray:
        return self.scenario.efficiencies(t) if self.scenario is not None else np.ones(4)

    def force(self, t: float) -> np.ndarray:
        return self.scenario.force(t, self.wind_vertical) if self.scenario is not None else np.zeros(3)
