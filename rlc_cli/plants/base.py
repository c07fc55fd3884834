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
