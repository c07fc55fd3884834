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

`backend` (default `assembled`): the QP assembled once and re-solved by PIQP through `core.qp.AffineQP`
(controllers/assembled_tube.py), or `cvxpy`, the same QP in cvxpy (DPP), kept as the test oracle.

`unconstrained_first` (default true, assembled backend): the cost involves x_hat and v only, so its unconstrained
minimiser v* (the condensed theta_hat cost, `LambdaTube._hat_cost`: one triangular solve pair) is the QP's optimum
whenever some (z, alpha) makes it feasible. The step tries one such pair first, the nominal centre with its
smallest dilations (`tightest_tube`: z_0 = x_k, z_{l+1} the th_bar-nominal successor, alpha the max-recursion of
the inclusion rows, which it satisfies by construction, alpha_0 = s0 the initial row), and checks the constraint
and terminal rows; if they hold (to 1e-9 of their right-hand sides) the plan is the optimum, exactly, and PIQP is
not called. Otherwise the QP is solved. On the 12-state plant the rows are slack at most steps of a flight
(docs/design-notes.md, "The direct matrix"), where this replaces a 9 ms PIQP solve by about 0.5 ms.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Literal

import numpy as np

from ..core.condensed import simulate
from ..core.polytope import Polytope, box_vertices, product_blocks
from .assembled_tube import AssembledTube
from .homothetic_tube import HomotheticSettings, HomotheticTube
from .lambda_tube import LambdaTube


def _x0_blocks(design):
    """The blocks of a product X0 (`core.polytope.product_blocks`), or None."""
    return product_blocks(Polytope(design.H_x, np.ones(design.H_x.shape[0])))


class EfficientHomotheticCfg(HomotheticSettings):
    name: Literal["efficient_homothetic"] = "efficient_homothetic"
    beta: Literal["online", "offline"] = "online"  # the dilation bound over Theta_k | lambda_i (offline)
    reading: Literal["split", "nominal_centre"] = "split"  # the two readings of thesis sec. 2.8
    backend: Literal["assembled", "cvxpy"] = "assembled"  # the QP through core.qp.AffineQP | cvxpy (the oracle)
    # assembled: first try the cost's unconstrained optimum with the nominal-centre tube (exact where that is
    # feasible, `solve_ht`); false: always the QP
    unconstrained_first: bool = True


class EfficientHomothetic(AssembledTube, HomotheticTube):
    name = "efficient_homothetic"
    Config = EfficientHomotheticCfg
    spec = replace(HomotheticTube.spec, needs_x0_vertices=False)  # beta by the support of X0 (its vertices, or its
    # blocks' for a product X0)

    def __init__(self, problem, cfg, design, ctx):
        self.reading = cfg.reading
        self.beta_mode = "offline" if self.reading == "nominal_centre" else cfg.beta
        if design.vertices.size == 0 and self.beta_mode == "online" and _x0_blocks(design) is None:
            raise ValueError("efficient_homothetic: beta=online needs the vertices of X0 or a product X0 of small "
                             "blocks (the block design); use controller.beta=offline")
        LambdaTube.__init__(self, problem, cfg, design, ctx)  # HT's own __init__ insists on X0's vertices
        self._build_ht()

    def _build_cvxpy(self) -> None:
        HomotheticTube._build_ht(self)

    # ------------------------------------------------------------------ assembled backend (AssembledTube)
    def _n_extra(self) -> int:
        return self.design.H_x.shape[0] + self.p  # beta (n_H), th_bar (p)

    def _extra_groups(self) -> list[list[int]]:
        """beta_h enters the inclusion rows of facet h only (at every vertex and stage): one group."""
        return [list(range(self.o_extra, self.o_extra + self.design.H_x.shape[0]))]

    def _extra_params(self, lo, hi) -> np.ndarray:
        return np.concatenate([self.beta(lo, hi), 0.5 * (lo + hi)])

    def _layout_tube(self) -> None:
        """Variables (x_hat, z, v, alpha), stage-major blocks; rows in the cvxpy formulation's order."""
        n, N, nH = self.n, self.N, self.design.H_x.shape[0]
        nz = self.problem.constraints.F.shape[0]
        self._layout_centre_dilation()
        self.n_eq_rows = n * (N + 1) + (n * (N + 1) if self.reading == "nominal_centre" else 0)
        self.n_in_rows = nH + N * (nz + nH + (self.nT - 1) * len(self.vrows)) + nH

    def _kkt(self) -> str:
        return "sparse_multistage"

    def _stage_order(self) -> np.ndarray:
        """(x_hat_l, z_l, v_l, alpha_l) for l = 0..N (no v_N): on the 12-state plant PIQP's multistage KKT solver
        factors this about 1.5x faster than its default LDL' (measured: 55 vs 89 ms per solve, N = 20, load 6 on
        2 cores; docs/design-notes.md, "The direct matrix")."""
        n, m, N = self.n, self.m_in, self.N
        out: list[int] = []
        for l in range(N + 1):
            out += list(range(self.i_xh + l * n, self.i_xh + (l + 1) * n))
            out += list(range(self.i_z + l * n, self.i_z + (l + 1) * n))
            if l < N:
                out += list(range(self.i_v + l * m, self.i_v + (l + 1) * m))
            out.append(self.i_al + l)
        return np.array(out)

    def _moving_rows(self) -> np.ndarray:
        return np.flatnonzero(self.moving(self.design.H_x))

    def _assemble_tube(self, prm, verts, xk, Aeq, beq, r, Gm, h, x_l, x_u) -> None:
        mod, cons, d, K = self.problem.model, self.problem.constraints, self.design, self.K
        n, m, N, p = self.n, self.m_in, self.N, self.p
        Hx = d.H_x
        nH, nz = Hx.shape[0], cons.F.shape[0]
        beta = prm[self.o_extra:self.o_extra + nH]
        tb = prm[self.o_extra + nH:self.o_extra + nH + p]
        z = lambda l: self._sl(self.i_z + l * n, n)  # noqa: E731
        v = lambda l: self._sl(self.i_v + l * m, m)  # noqa: E731
        al = lambda l: self.i_al + l  # noqa: E731
        FK = cons.F + cons.G @ K
        acl = [mod.A_of(t) + mod.B_of(t) @ K for t in verts]
        bs, es = [mod.B_of(t) for t in verts], [mod.E_of(t) for t in verts]
        spread = self.e_spread(Hx, prm)  # E-only parameters (assembled_tube.py)
        Gm[0:nH, z(0)] = -Hx  # initial: H_x (x_k - z_0) + s0 <= alpha_0
        Gm[0:nH, al(0)] = -np.ones((nH, 1))
        h[0:nH] = -Hx @ xk - self.s0
        g = nH
        for l in range(N):
            Gm[g:g + nz, z(l)] = FK
            Gm[g:g + nz, v(l)] = cons.G
            Gm[g:g + nz, al(l)] = d.c.reshape(-1, 1)
            h[g:g + nz] = cons.f
            g += nz
            for i in range(self.nT):  # split inclusion at the vertex th^i (rows: assembled_tube.vertex_rows)
                rw = self.vertex_rows(i)
                Hr = Hx[rw]
                k = Hr.shape[0]
                Gm[g:g + k, z(l)] = Hr @ acl[i]
                Gm[g:g + k, v(l)] = Hr @ bs[i]
                Gm[g:g + k, z(l + 1)] = -Hr
                Gm[g:g + k, al(l)] = beta[rw].reshape(-1, 1)
                Gm[g:g + k, al(l + 1)] = -np.ones((k, 1))
                h[g:g + k] = (-Hx @ es[i] - d.w_tilde - spread)[rw]
                g += k
        Gm[g:g + nH, z(N)] = Hx  # terminal: H_x (z_N - x_ref) + alpha_N <= a_f
        Gm[g:g + nH, al(N)] = np.ones((nH, 1))
        h[g:g + nH] = d.a_f + Hx @ self.xr_of(prm)
        x_l[self.i_al:] = 0.0
        if self.reading == "nominal_centre":  # z_0 = x_k, z_{l+1} the th_bar-nominal successor
            Aeq[r:r + n, z(0)] = np.eye(n)
            beq[r:r + n] = xk
            r += n
            Acl, Bt = mod.A_of(tb) + mod.B_of(tb) @ K, mod.B_of(tb)
            for l in range(N):
                Aeq[r:r + n, z(l + 1)] = np.eye(n)
                Aeq[r:r + n, z(l)] = -Acl
                Aeq[r:r + n, v(l)] = -Bt
                beq[r:r + n] = mod.E_of(tb)
                r += n

    def _set_tube_values(self, sol) -> None:
        self.v_z.value = sol[self.i_z:self.i_v].reshape(self.N + 1, self.n)
        self.v_al.value = sol[self.i_al:self.i_al + self.N + 1]

    def solve_ht(self, x, theta_hat, lo, hi):
        """`unconstrained_first` (module docstring), else the QP (`AssembledTube.solve_ht`)."""
        if self.backend == "assembled" and self.cfg.unconstrained_first:
            t0 = time.perf_counter()
            if self._try_unconstrained(x, theta_hat, lo, hi):
                self.last_unconstrained = True
                return True, "optimal", (time.perf_counter() - t0) * 1e3
        self.last_unconstrained = False
        return AssembledTube.solve_ht(self, x, theta_hat, lo, hi)

    def _try_unconstrained(self, x, theta_hat, lo, hi) -> bool:
        """Sets the holders to (v*, x_hat(v*), the nominal centre, its dilations) and returns True if that point
        satisfies every row of the QP; False (holders untouched) otherwise."""
        from scipy.linalg.lapack import dtrtrs
        cons, d, N, m = self.problem.constraints, self.design, self.N, self.m_in
        x = np.asarray(x, float)
        th = np.atleast_1d(np.asarray(theta_hat, float))
        uss = np.atleast_1d(self.problem.model.steady_input(th, self.x_ref)).astype(float)
        Pw, Pz, (Ah, Bh, Eh), U, _ = self._hat_cost(th)
        g, const, _ = self._hat_gradient(Pw, Pz, Eh, x, self.x_ref, uss)
        w = -dtrtrs(U, g, lower=0, trans=1)[0]  # in w = U V the cost is 1/2 |w|^2 + (U^-T g)' w + const
        V = dtrtrs(U, w, lower=0, trans=0)[0].reshape(N, m)
        al = self.tightest_tube(x, None, V, lo, hi)
        Z = self._tube_centres
        rows = (Z[:N] @ self._FK.T + V @ cons.G.T + al[:N, None] * d.c[None, :] - cons.f) / np.maximum(1.0, np.abs(
            cons.f))
        top = d.a_f - d.H_x @ (Z[N] - self.x_ref)
        if rows.max() > 1e-9 or np.max(al[N] - top) > 1e-9 * max(1.0, float(np.abs(d.a_f).max())):
            return False
        self.ht.value = float(0.5 * w @ w + g @ V.ravel()) + const + self._constant(uss)
        self.v_xh.value, self.v_v.value = simulate(Ah, Bh, Eh, x, V), V
        self.v_z.value, self.v_al.value = Z.copy(), al
        return True

    # ------------------------------------------------------------------ cvxpy backend
    def _build_extra(self) -> None:
        import cvxpy as cp
        super()._build_extra()
        self.p_beta = cp.Parameter(self.design.H_x.shape[0], nonneg=True, name="beta")
        self.p_beta.value = np.asarray(self.design.lam_rows, float)
        self.p_tb = cp.Parameter(self.p, name="theta_bar")  # the nominal centre's parameter (reading nominal_centre)

    def beta(self, lo, hi) -> np.ndarray:
        """beta_i(Theta_k) = max over the vertices th of Theta_k and x of X0 of [H_x]_i A_cl(th) x, clipped at 0
        (`beta=online`), or lambda_i (`offline`). For a product X0 (the direct plant's block design, no vertices
        enumerated) the max over x is the sum over blocks of the max over the block's vertices (exact). A_cl(th) is
        affine in th, so H_x A_cl(th) V' = G_0 + sum_r th_r G_r with G_r = H_x A_cl,r V' precomputed (V' the vertices
        of X0, or of each block); cached for an unchanged Theta_k."""
        d = self.design
        if self.beta_mode == "offline":
            return np.asarray(d.lam_rows, float)
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        c = getattr(self, "_beta_cache", None)
        if c is not None and np.array_equal(c[0], lo) and np.array_equal(c[1], hi):
            return c[2]
        if getattr(self, "_beta_G", None) is None:
            mod, K = self.problem.model, self.K
            HA = [d.H_x @ (mod.A0 + mod.B0 @ K)] + [d.H_x @ (mod.A[r] + mod.B[r] @ K) for r in range(self.p)]
            # X0's vertices, or per block of a product X0: max over X0 = sum_b max over X0_b's vertices
            parts = [(slice(None), np.asarray(d.vertices, float))] if d.vertices.size else \
                [(S, Vb) for S, _, Vb in _x0_blocks(d)]
            self._beta_G = [np.stack([M[:, S] @ Vb.T for M in HA]) for S, Vb in parts]
        thv = box_vertices(lo, hi).reshape(-1, self.p)
        # (vertices of Theta_k, n_H): the support of X0 in the direction [H_x]_i A_cl(th^j)
        vals = sum((G[0][None] + np.einsum("ir,rhv->ihv", thv, G[1:])).max(axis=2) for G in self._beta_G)
        out = np.maximum(vals.max(axis=0), 0.0)
        self._beta_cache = (lo.copy(), hi.copy(), out)
        return out

    def _set_extra(self, lo, hi) -> None:
        self.p_beta.value = self.beta(lo, hi)
        self.p_tb.value = 0.5 * (np.atleast_1d(lo) + np.atleast_1d(hi)).astype(float)

    def _inclusion(self, l, z, v, al, Acl0, Aclr, V, ones) -> list:
        import cvxpy as cp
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
        """EHT's own bound on the plan around the nominal centre (its split inclusion, not HT's exact one):
        Zc_0 = x, Zc_{l+1} = th_bar-nominal successor, alpha_0 = s0,
        alpha_{l+1} = max(0, max_{i, th^i} [H_x (step(Zc_l, u_l, th^i) - Zc_{l+1})]_i + beta_i alpha_l + w_i);
        step(., th) - step(., th_bar) = sum_r D_r(Zc_l, u_l)(th_r - th_bar_r), linear in th, so its maximum over the
        box Theta_k is sum_r |H_x D_r| (hi_r - lo_r) / 2 (that of its vertices, without enumerating them). Cached for
        the same (x, V, Theta_k): `solve_ht`'s check and the step's report ask for the same tube."""
        mod, d, K = self.problem.model, self.design, self.K
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        V = np.asarray(V, float).reshape(self.N, self.m_in)
        key = b"".join(np.ascontiguousarray(a, float).tobytes() for a in (x, V, lo, hi))
        c = self.__dict__.get("_tt_cache")
        if c is not None and c[0] == key:
            self._tube_centres = c[2]
            return c[1].copy()
        tb = 0.5 * (lo + hi)
        beta = self.beta(lo, hi)
        At, Bt, Et = mod.A_of(tb), mod.B_of(tb), mod.E_of(tb)
        Zc = np.zeros((self.N + 1, self.n))
        Zc[0] = np.asarray(x, float)
        U = np.zeros((self.N, self.m_in))
        for l in range(self.N):
            U[l] = K @ Zc[l] + V[l]
            Zc[l + 1] = At @ Zc[l] + Bt @ U[l] + Et
        # H_x D_r for D_r = A_r Zc_l + B_r u_l + E_r: (p, N, n_H), one product per parameter
        HD = (Zc[:-1] @ np.swapaxes(mod.A, 1, 2) + U @ np.swapaxes(mod.B, 1, 2) + mod.E[:, None, :]) @ d.H_x.T
        grow = np.tensordot(0.5 * (hi - lo), np.abs(HD), axes=1) + d.w_tilde  # (N, n_H)
        a = np.zeros(self.N + 1)
        a[0] = self.s0
        for l in range(self.N):
            a[l + 1] = max(float(np.max(grow[l] + beta * a[l])), 0.0)
        self._tube_centres = Zc
        self._tt_cache = (key, a.copy(), Zc)
        return a
