"""The comparator of the dissertation's ch. 4 ("a variant of [78]", labelled [73] in Figs. 4.4/4.5).

The shrinking-horizon robust adaptive MPC of RAEILC (`raeilc.py`, problem (4.18)) with the changes of
dissertation sec. 4.5: one partition X_0 = X (so Theta^j is one interval B(c, z) for every state, M_w = 2 L_theta
(p_dot_max) max ||G|| = 0.0506), the same estimator (4.32-4.48) but no Lipschitz propagation or interpolation, no
q-tube (a_q = 0: the s-tube constraints at every k) and no benchmark update. The same NLP, fallback and readings.
"""

from __future__ import annotations

from typing import Literal

from pydantic import model_validator


from .raeilc import RAEILC
from .raeilc import RAEILCCfg


class AdaptiveMPCShrinkingCfg(RAEILCCfg):
    name: Literal["adaptive_mpc_shrinking"] = "adaptive_mpc_shrinking"
    q_tube: bool = False  # the comparator has no q-tube (a_q = 0, dissertation sec. 4.5)

    @model_validator(mode="after")
    def _no_q_tube(self):
        if self.q_tube:
            raise ValueError("q_tube: the comparator has no q-tube (a_q = 0, dissertation sec. 4.5); set "
                             "controller.q_tube=false")
        return self


class AdaptiveMPCShrinking(RAEILC):
    name = "adaptive_mpc_shrinking"
    Config = AdaptiveMPCShrinkingCfg

    def __init__(self, problem, cfg, unc, consts, steps: int, L_theta: float):
        super().__init__(problem, cfg, unc, consts, steps, L_theta, single_partition=True)
