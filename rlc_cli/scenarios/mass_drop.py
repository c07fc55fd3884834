"""Unknown package mass, optionally released mid-flight (thesis sec. 3.2).

The quadrotor carries an unknown package: the true mass is the plant's `mass` (default 32 g = 27 g frame + 5 g
package) inside the prior [27, 37] g. With `at` set (seconds), the package is released at t = at and the mass drops
by `package_mass`: a parameter jump that violates the constant-theta assumption of set-membership identification,
which the audit (theta_true in Theta_k) then reports. `at: null` switches the event off (the default).
Parameter: theta = 1/m.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field

from ..core.contracts import ScenarioEffects
from .base import Scenario, ScenarioCfg


class MassDropCfg(ScenarioCfg):
    name: Literal["mass_drop"]
    description: str = ""
    at: Optional[Annotated[float, Field(ge=0)]] = None  # release time [s]; None: no release
    package_mass: Annotated[float, Field(ge=0)] = 0.005

    def effects(self) -> ScenarioEffects:
        return ScenarioEffects(mass_loss=0.0 if self.at is None else float(self.package_mass))

    def refusal(self, plant: str, vehicle: str | None) -> str | None:
        """Without a release it changes nothing (the default scenario of every plant); a release needs a vehicle."""
        if self.at is None or vehicle == "quadrotor":
            return None
        return f"scenario.at: mass_drop releases a package; the {plant} plant has no mass (use scenario=none)"


class MassDrop(Scenario):
    name = "mass_drop"
    Config = MassDropCfg

    def mass(self, t: float, base_mass: float) -> float:
        at = self.cfg.at
        if at is not None and t >= at:
            return base_mass - self.cfg.package_mass
        return base_mass

    def event_text(self) -> str:
        return f"package released: mass -{self.cfg.package_mass * 1e3:.1f} g"
