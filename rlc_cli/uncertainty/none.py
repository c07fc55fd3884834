"""No parameter set: the method learns from trials with a fixed (wrong) model (SQP-ILC, dissertation ch. 2)."""

from __future__ import annotations

from typing import Literal

from ..core.contracts import UncertaintySpec
from ..core.schema import Model


class NoUncertaintyCfg(Model):
    """No parameter set: the method learns from trials with a fixed (wrong) model (SQP-ILC)."""

    name: Literal["none"] = "none"
    description: str = ""


class NoUncertainty:
    """The `uncertainty=none` option: nothing is estimated (the controller owns its learning)."""

    name = "none"
    Config = NoUncertaintyCfg
    spec = UncertaintySpec(parameter="none")  # the kind of parameter it estimates (PlantSpec.parameter)
