"""REMPC: the chapter-3 comparator ([65] in the dissertation, not identifiable; read here as
Algorithm 3 without adaptation): the same economic tube MPC as `raempc.py` with theta_hat = the prior centre and
Omega = Omega_0 = [-r_0, r_0] for the whole run (no estimator, no model switch).

`controller.oracle=true` is a reference, not a method: the true periodic parameter with z = 0 (the tube covers the
noise only), the "perfect model knowledge" bound the chapter-3 cost ratio is judged against."""

from __future__ import annotations

from typing import Literal

from pydantic import model_validator

from .raempc import RAEMPC
from .raempc import RAEMPCCfg


class REMPCCfg(RAEMPCCfg):
    name: Literal["rempc"] = "rempc"
    adapt: bool = False  # raempc without adaptation

    @model_validator(mode="after")
    def _no_adaptation(self):
        if self.adapt:
            raise ValueError("adapt: rempc is raempc without adaptation, adapt must be false")
        return self


class REMPC(RAEMPC):
    name = "rempc"
    Config = REMPCCfg

    def __init__(self, problem, cfg, unc, oracle_theta=None):
        if cfg.adapt:
            raise ValueError("rempc: adaptation is off by definition (controller.adapt must be false)")
        super().__init__(problem, cfg, unc, oracle_theta)
