"""No scenario: the true plant does not change over time."""

from __future__ import annotations


class NoScenario:
    name = "none"

    def __init__(self, cfg=None):
        self.cfg = cfg

    def events(self, t_prev: float, t: float) -> list[str]:
        return []
