"""What plants share. The protocol itself is duck-typed (see docs/extending.md): problem(), initial_state(),
theta_true(t), saturate(u), simulate(x, u, t, rng) -> (x_next, w), and optionally pose(x)."""

from __future__ import annotations

import numpy as np


class ConstantThetaPlant:
    """Mixin for plants with a constant true parameter `self.theta`, an initial state `self.x0` and an input box
    `[self.u_lo, self.u_hi]`."""

    theta: np.ndarray
    x0: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray

    def theta_true(self, t: float) -> np.ndarray:
        return self.theta

    def initial_state(self) -> np.ndarray:
        return self.x0.copy()

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), self.u_lo, self.u_hi)


class ScenarioTruth:
    """Mixin for the quadrotor plants: the truth's mass, rotor efficiencies and wind force over time come from
    `self.scenario` (rlc_cli/scenarios/base.py), the nominal mass from `self.cfg.mass`."""

    scenario: object
    cfg: object

    def mass_at(self, t: float) -> float:
        if self.scenario is not None and hasattr(self.scenario, "mass"):
            return float(self.scenario.mass(t, self.cfg.mass))
        return float(self.cfg.mass)

    def efficiencies(self, t: float) -> np.ndarray:
        return self.scenario.efficiencies(t) if self.scenario is not None else np.ones(4)

    def force(self, t: float) -> np.ndarray:
        return self.scenario.force(t) if self.scenario is not None else np.zeros(3)
