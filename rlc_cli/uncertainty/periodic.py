"""Cycle-wise adaptation of an n_c-periodic parameter (dissertation ch. 3, sec. 3.4, Algorithm 2).

One independent estimator per intra-cycle index i, fed one transition per cycle j: (x^i_j, u^i_j) -> x^{i+1}_j of
x+ = x + F(x, u) + G(x, u) theta^i + v, |v| <= v_max. Recursions (j-domain, fixed i; sec. 3.4):

    omega_{j+1} = (1 - K) omega_j + G(x^i_j, u^i_j),  omega_0 = 0                              (3.6)
    Sigma_{j+1} = Sigma_j + omega_j' omega_j,         Sigma_0 = beta I                         (3.12)
    eta_{j+1}   = (1 - K) eta_j,                       eta_0 = 0  (so eta = 0 throughout)
    x~_{j+1}    = (1 - K) x~_j + [x^{i+1}_j - x^i_j - F - G theta_{j+1}] + (1 - K) omega_j (theta_j - theta_{j+1})
                                                                                        (3.7)/(3.9), x~_0 = 0
    theta_bar   = Proj_{B(c_j, z_j)}( theta_j + Sigma_j^{-1} omega_j' (I + omega_j Sigma_j^{-1} omega_j')^{-1} eps_j )
                                                                             (3.14)/(3.16), eps_j = x~_j - eta_j
    V_{j+1}     = V_j - eps_j' (I + omega_j Sigma_j^{-1} omega_j')^{-1} eps_j + (v_max / K)^2,  V_0 = beta z_0^2
                                                                                                           (3.21)
    z_bar       = sqrt(V_{j+1} / lambda_min(Sigma_{j+1}))

Acceptance (Alg. 2, line 4): the new ball must lie in the old one, z_bar + ||theta_bar - c_j|| <= z_j; then
(c, z) <- (theta_bar, z_bar). So z is non-increasing and, by Lemma 14, bounds ||theta^i - c^i|| (audited).

Readings (`reading`):
  decoupled (default, docs/design-notes.md): a running estimate theta_j always takes theta_bar; only the accepted pair
             (c, z) waits for the containment test. The controller uses c.
  literal   (L): estimator state and accepted set are one object: on rejection theta is frozen (V, Sigma evolve).
             Can break the radius bound (docs/design-notes.md, "Dissertation ch. 3"), which the audit then reports.

Timing: the transition of cycle j enters x~ after it is measured, so it first moves the estimate used in cycle j+2
("lag 2", exactly the indices of (3.7) and (3.14)).
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field

from ..core.contracts import UncertaintySpec
from ..core.schema import (Model, PosFloat)

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PhaseEstimator:
    """Algorithm 2 for one intra-cycle index (n states, p parameters)."""

    centre: np.ndarray
    radius: float
    K: float
    beta: float
    v_max: float
    reading: str = "decoupled"
    n: int = 1
    omega: np.ndarray = field(init=False)
    Sigma: np.ndarray = field(init=False)
    V: float = field(init=False)
    x_tilde: np.ndarray = field(init=False)
    eta: np.ndarray = field(init=False)
    theta: np.ndarray = field(init=False)  # the running estimate (== c in the literal reading)
    c: np.ndarray = field(init=False)
    z: float = field(init=False)
    accepted: int = field(init=False, default=0)
    updates: int = field(init=False, default=0)

    def __post_init__(self):
        p = np.asarray(self.centre, float).size
        self.c = np.asarray(self.centre, float).reshape(p).copy()
        self.theta = self.c.copy()
        self.z = float(self.radius)
        self.omega = np.zeros((self.n, p))
        self.Sigma = self.beta * np.eye(p)
        self.V = self.beta * self.z ** 2
        self.x_tilde = np.zeros(self.n)
        self.eta = np.zeros(self.n)

    def update(self, x, u, x_next, Fx: np.ndarray, Gx: np.ndarray) -> bool:
        """One cycle's transition x -> x_next under u (Fx = F(x, u), Gx = G(x, u)). Returns whether the new ball
        was accepted."""
        K, om = self.K, self.omega
        eps = self.x_tilde - self.eta
        Sinv = np.linalg.inv(self.Sigma)
        Minv = np.linalg.inv(np.eye(self.n) + om @ Sinv @ om.T)
        cand = self.theta + Sinv @ om.T @ Minv @ eps
        d = cand - self.c
        nd = float(np.linalg.norm(d))
        theta_bar = self.c + d * (self.z / nd) if nd > self.z else cand  # projection onto B(c, z)
        self.V = self.V - float(eps @ Minv @ eps) + (self.v_max / K) ** 2
        self.Sigma = self.Sigma + om.T @ om
        z_bar = float(np.sqrt(max(self.V, 0.0) / np.linalg.eigvalsh(self.Sigma).min()))
        theta_old = self.theta.copy()
        ok = z_bar + float(np.linalg.norm(theta_bar - self.c)) <= self.z
        if self.reading == "decoupled":
            self.theta = theta_bar
            if ok:
                self.c, self.z = theta_bar.copy(), z_bar
        elif ok:  # literal: the estimate moves only with the accepted ball
            self.c, self.z = theta_bar.copy(), z_bar
            self.theta = theta_bar.copy()
        self.accepted += int(ok)
        self.updates += 1
        resid = np.asarray(x_next, float) - np.asarray(x, float) - Fx - Gx @ self.theta
        self.x_tilde = (1 - K) * self.x_tilde + resid + (1 - K) * (om @ (theta_old - self.theta))
        self.omega = (1 - K) * om + Gx
        self.eta = (1 - K) * self.eta
        return ok


class PeriodicCfg(Model):
    """Ch. 3 Algorithm 2: one ball B(c^i, z^i) per intra-cycle index (rlc_cli/uncertainty/periodic.py)."""

    name: Literal["periodic"]
    description: str = ""
    K_omega: Annotated[float, Field(gt=0, lt=1)] = 0.99
    beta: PosFloat = 1.0
    reading: Literal["decoupled", "literal"] = "decoupled"
    centre: Optional[float] = None  # None: the plant's prior centre
    radius: Optional[PosFloat] = None


class PeriodicEstimator:
    """n_c phase estimators; `update(k, x, u, x_next)` routes the transition of global step k to phase k mod n_c."""

    name = "periodic"
    Config = PeriodicCfg
    spec = UncertaintySpec(parameter="periodic")  # the kind of parameter it estimates (PlantSpec.parameter)

    def __init__(self, model, n_c: int, centre, radius, K: float, beta: float, v_max: float,
                 reading: str = "decoupled"):
        self.model, self.n_c = model, int(n_c)
        centres = np.broadcast_to(np.asarray(centre, float).reshape(-1, model.p) if np.ndim(centre) else
                                  np.full((1, model.p), float(centre)), (self.n_c, model.p))
        radii = np.broadcast_to(np.asarray(radius, float).reshape(-1), (self.n_c,))
        self.phases = [PhaseEstimator(centres[i].copy(), float(radii[i]), K, beta, v_max, reading, model.n)
                       for i in range(self.n_c)]

    def update(self, k: int, x, u, x_next) -> bool:
        x, u = np.asarray(x, float), np.asarray(u, float)
        Fx = np.asarray(self.model.F(x, u), float).reshape(self.model.n)
        Gx = self.model.regressor(x, u)
        ph = self.phases[k % self.n_c]
        z_before = ph.z
        ok = ph.update(x, u, x_next, Fx, Gx)
        if ph.z > z_before + 1e-12:
            raise AssertionError(f"Algorithm 2: radius of phase {k % self.n_c} grew ({z_before} -> {ph.z})")
        return ok

    @property
    def centres(self) -> np.ndarray:
        return np.array([ph.c for ph in self.phases])  # (n_c, p)

    @property
    def radii(self) -> np.ndarray:
        return np.array([ph.z for ph in self.phases])

    @property
    def z_max(self) -> float:
        return float(self.radii.max())
