"""No scenario: the true plant does not change over time."""

from __future__ import annotations

from typing import Literal


from .base import Scenario, ScenarioCfg


class NoScenarioCfg(ScenarioCfg):
    name: Literal["none"]
    description: str = ""

    def events(self, t_prev: float, t: float) -> list[str]:
        return []


class NoScenario(Scenario):
    name = "none"
    Config = NoScenarioCfg
