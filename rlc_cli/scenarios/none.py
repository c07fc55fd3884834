"""No scenario: the true plant does not change over time."""

from __future__ import annotations

from .base import Scenario


class NoScenario(Scenario):
    name = "none"
