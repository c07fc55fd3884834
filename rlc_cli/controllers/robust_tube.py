"""Robust (non-adaptive) tube MPC: the lambda-contractive tube of `lambda_tube` with learning switched off.

Theta_k = Theta_0 and th_hat_k = th_bar_0 for all k (thesis sec. 2.6 with the set-membership update and the LMS of
eqs. 2.12/2.20 removed). This is the baseline that shows what adaptation buys: same tube, same QP, same solver.
"""

from __future__ import annotations

from typing import Literal

from pydantic import model_validator

from .lambda_tube import LambdaTube, LambdaTubeCfg


class RobustTubeCfg(LambdaTubeCfg):
    name: Literal["robust_tube"] = "robust_tube"
    adapt: bool = False  # lambda_tube without learning

    @model_validator(mode="after")
    def _no_learning(self):
        if self.adapt:
            raise ValueError("adapt: robust_tube is lambda_tube without learning, adapt must be false")
        return self


class RobustTube(LambdaTube):
    name = "robust_tube"
    Config = RobustTubeCfg

    def __init__(self, problem, cfg, design, ctx):
        if cfg.adapt:
            raise ValueError("robust_tube is lambda_tube without adaptation: controller.adapt must be false")
        super().__init__(problem, cfg, design, ctx)
