"""What a scenario is: how the true quadrotor changes over time (thesis secs. 3.2-3.5).

A scenario answers, at time t: the true mass, the four rotor efficiencies, the external (wind) force, and the log
lines of the events between two instants. Its Config answers what it changes as typed effects
(`core.contracts.ScenarioEffects`: which rotors, the wind's mode and prior, the identification manoeuvre), which the
plants read instead of testing scenario names (docs/extending.md 4.6), and whether it applies to a plant
(`refusal`). The built scenario declares the instants at which the truth jumps (`changes`), so the runner can audit
detection and recovery. Defaults: nothing changes.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from ..core.contracts import NO_EFFECTS, ScenarioEffects
from ..core.schema import (Model)

import numpy as np


class ScenarioCfg(Model):
    """What every scenario's Config answers (the run config's checks, the plants): its effects, and whether it
    applies to a plant (`refusal`)."""

    def effects(self) -> ScenarioEffects:
        return NO_EFFECTS

    def refusal(self, plant: str, vehicle: str | None) -> str | None:
        """Why this scenario cannot be flown on the plant `plant` whose PlantSpec.vehicle is `vehicle` (a message
        that starts with the field), or None."""
        return None


class VehicleScenarioCfg(ScenarioCfg):
    """A scenario that changes a quadrotor's rotors or wind: only for a plant whose PlantSpec.vehicle is it."""

    def refusal(self, plant: str, vehicle: str | None) -> str | None:
        if vehicle == "quadrotor":
            return None
        return (f"scenario: {self.name} changes a quadrotor (rotors, wind); the {plant} plant has none (use "
                "plant=quadrotor_decoupled or quadrotor)")


class EfficiencyDropCfg(VehicleScenarioCfg):
    """What the failure scenarios share: efficiencies drop to `efficiency` at `at`, prior eps in [eps_prior_min, 1]."""

    description: str = ""
    efficiency: Annotated[float, Field(gt=0, le=1)] = 0.7
    eps_prior_min: Annotated[float, Field(gt=0, le=1)] = 0.6
    mass_known: bool = True  # the prior is on the efficiency only (theta = eps_bar/m with the plant's mass)

    @model_validator(mode="after")
    def _check(self):
        if self.efficiency < self.eps_prior_min:
            raise ValueError(f"efficiency: {self.efficiency} is below the prior's eps_prior_min={self.eps_prior_min}"
                             ": theta* would leave Theta_0")
        return self


class Scenario:
    """The built scenario (core.contracts.ScenarioView): the truth over time and its Config's effects."""

    name = "base"

    def __init__(self, cfg=None):
        self.cfg = cfg
        self.effects: ScenarioEffects = NO_EFFECTS if cfg is None else cfg.effects()

    def mass(self, t: float, base_mass: float) -> float:
        return float(base_mass)

    def efficiencies(self, t: float) -> np.ndarray:
        return np.ones(4)

    def force(self, t: float, vertical: float = 0.0) -> np.ndarray:
        """External force [N] in the world frame (wind); `vertical`: the plant's default vertical part."""
        return np.zeros(3)

    def changes(self) -> list[float]:
        """The instants of the truth's jumps: `cfg.at` for the one-event scenarios (none if null or absent)."""
        at = getattr(self.cfg, "at", None)
        return [] if at is None else [float(at)]

    def event_text(self) -> str:
        """The log line of the scenario's event at `cfg.at` (one-event scenarios override it)."""
        return ""

    def events(self, t_prev: float, t: float) -> list[str]:
        at = getattr(self.cfg, "at", None)
        text = self.event_text()
        return [text] if text and self._crossed(at, t_prev, t) else []

    @staticmethod
    def _crossed(at, t_prev: float, t: float) -> bool:
        return at is not None and t_prev < at <= t
