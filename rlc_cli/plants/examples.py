"""Example dynamics for `plant=control_affine` (callables F(x, u), G(x, u) of x+ = x + F + G th + d).

`brake_F`, `brake_G`: the bilinear brake of the dissertation's chapter 3 without its periodic parameter schedule,
    x+ = 0.85 x - 0.01 x u1 + 0.05 u2 + 0.3 th + v,  i.e.  F = -0.15 x - 0.01 x u1 + 0.05 u2,  G = 0.3.
"""

from __future__ import annotations

import numpy as np


def brake_F(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.array([-0.15 * x[0] - 0.01 * x[0] * u[0] + 0.05 * u[1]])


def brake_G(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.array([[0.3]])
