"""EHT: the efficient homothetic tube (thesis sec. 2.8, reconstructed: the text of 2.8 is lost).

HT's free centre z_l and dilation alpha_l, but the tube inclusion splits centre and dilation, so it needs no
vertices of X0 online: for x = z_l + alpha_l x0, A_cl(th) x + B(th) v = [A_cl(th) z_l + B(th) v] + alpha_l A_cl(th) x0,
and, row-wise for every vertex th^i of Theta_k,

    H_x (A_cl(th^i) z_l + B(th^i) v_l + E(th^i) - z_{l+1}) + beta alpha_l + w_tilde <= alpha_{l+1} 1

with beta_i = lambda_i (`beta=offline`: the row-wise contraction of X0 over Theta_0, from the design) or
beta_i(Theta_k) = max over the vertices of Theta_k of max_{x in X0} [H_x]_i A_cl(th) x (`beta=online`, default,
from the X0 vertices; a Parameter of the QP). Everything else (cost, constraints, initial and terminal sets,
learning) is HT's (homothetic_tube.py). Ordering (same X0, K, data; docs/design-notes.md, "The RAMPC family"): HT
<= EHT(online) <= EHT(offline) <= LC, since the nominal successor z_{l+1} = x_bar_{l+1} reproduces an LC-feasible
plan. Rows per step: n_H 2^p.

`reading` selects between the two readings of the lost sec. 2.8 the reconstruction leaves open: `split` (default, the
reconstruction above, free centre) and `nominal_centre` (the homothetic tube flown in the code: the centre is the
th_bar-nominal trajectory z_0 = x_k, z_{l+1} = A(th_bar) z_l + B(th_bar)(K z_l + v_l) + E(th_bar), scalar dilation,
beta = lambda_i constant), which is the LC tube with row-wise constants.
"""

from __future__ import annotations

from typing import Literal

import cvxpy as cp
import numpy as np

from ..core.polytope import box_vertices
from .homothetic_tube import HomotheticTube
from .lambda_tube import TubeCfg


class EfficientHomotheticCfg(TubeCfg):
    name: Literal["efficient_homothetic"] = "efficient_homothetic"


class EfficientHomothetic(HomotheticTube):
    name = "efficient_homothetic"
    Config = EfficientHomotheticCfg

    def __init__(self, problem, cfg, design, ctx):
        self.reading = cfg.reading
        self.beta_mode = "offline" if self.reading == "nominal_centre" else cfg.beta
        super().__init__(problem, cfg, design, ctx)

    def _build_extra(self) -> None:
        super()._build_extra()
        self.p_beta = cp.Parameter(self.design.H_x.shape[0], nonneg=True, name="beta")
        self.p_beta.value = np.asarray(self.design.lam_rows, float)
        self.p_tb = cp.Parameter(self.p, name="theta_bar")  # the nominal centre's parameter (reading nominal_centre)

    def beta(self, lo, hi) -> np.ndarray:
        d = self.design
        if self.beta_mode == "offline":
            return np.asarray(d.lam_rows, float)
        mod, K = self.problem.model, self.K
        V = np.asarray(d.vertices, float)
        vals = [np.max(d.H_x @ (mod.A_of(th) + mod.B_of(th) @ K) @ V.T, axis=1)
                for th in box_vertices(np.atleast_1d(lo), np.atleast_1d(hi))]
        return np.maximum(np.max(vals, axis=0), 0.0)

    def _set_extra(self, lo, hi) -> None:
        self.p_beta.value = self.beta(lo, hi)
        self.p_tb.value = 0.5 * (np.atleast_1d(lo) + np.atleast_1d(hi)).astype(float)

    def _inclusion(self, l, z, v, al, Acl0, Aclr, V, ones) -> list:
        mod, d, p = self.problem.model, self.design, self.p
        Hx = d.H_x
        out = []
        for i in range(2 ** p):
            expr = Hx @ (Acl0 @ z[l] + mod.B0 @ v[l] + mod.E0 - z[l + 1]) + d.w_tilde + cp.multiply(self.p_beta, al[l])
            for r in range(p):
                expr = expr + self.p_vert[i, r] * (Hx @ (Aclr[r] @ z[l] + mod.B[r] @ v[l] + mod.E[r]))
            out.append(expr <= al[l + 1])
        if self.reading == "nominal_centre":  # the centre is the th_bar-nominal trajectory (the code's reading)
            u = self.K @ z[l] + v[l]
            nxt = mod.A0 @ z[l] + mod.B0 @ u + mod.E0
            for r in range(p):
                nxt = nxt + self.p_tb[r] * (mod.A[r] @ z[l] + mod.B[r] @ u + mod.E[r])
            out.append(z[l + 1] == nxt)
            if l == 0:
                out.append(z[0] == self.p_x)
        return out

    def tightest_tube(self, x, Z, V, lo, hi) -> np.ndarray:
        """EHT's own bound on the plan around the nominal centre (its split inclusion, not HT's exact one)."""
        mod, d, K = self.problem.model, self.design, self.K
        thv = box_vertices(np.atleast_1d(lo), np.atleast_1d(hi)).reshape(-1, self.p)
        tb = 0.5 * (np.atleast_1d(lo) + np.atleast_1d(hi))
        beta = self.beta(lo, hi)
        Zc = np.zeros((self.N + 1, self.n))
        Zc[0] = np.asarray(x, float)
        a = np.zeros(self.N + 1)
        a[0] = self.s0
        for l in range(self.N):
            Zc[l + 1] = mod.step(Zc[l], K @ Zc[l] + V[l], tb)
            worst = max(float(np.max(d.H_x @ (mod.step(Zc[l], K @ Zc[l] + V[l], th) - Zc[l + 1]) + beta * a[l]
                                     + d.w_tilde)) for th in thv)
            a[l + 1] = max(worst, 0.0)
        self._tube_centres = Zc
        return a
