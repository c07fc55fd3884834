"""HT: the homothetic-tube RAMPC of Lorenzen, Cannon and Allgöwer (thesis sec. 2.5, eqs. 2.25-2.36),
vertex form (exact for a box Theta_k: the inclusion condition is affine in theta, so its vertices suffice).

Tube X_{l|k} = z_l (+) alpha_l X0 = z_l + alpha_l co{x^1..x^{n_V}} with X0 = {H_x x <= 1} from the shared offline
design (core/design.py: the same K, P, X0, c, w_tilde as the LC tube). With u = K x + v:

    min  sum_{l<N} ||x_hat_l - x_ref||_Q^2 + ||K x_hat_l + v_l - u_ss(th_hat)||_R^2 + ||x_hat_N - x_ref||_P^2
    s.t. x_hat_0 = x_k,  x_hat_{l+1} = A(th_hat) x_hat_l + B(th_hat)(K x_hat_l + v_l) + E(th_hat)      (2.22-2.23)
         H_x (x_k - z_0) <= alpha_0 1                                                              (initial, b)
         (F + G K) z_l + G v_l + alpha_l c <= f                                                    (constraints, a)
         H_x (A_cl(th^i)(z_l + alpha_l x^j) + B(th^i) v_l + E(th^i) - z_{l+1}) + w_tilde <= alpha_{l+1} 1
                 for every vertex th^i of Theta_k and x^j of X0                                    (inclusion, c)
         H_x (z_N - x_ref) + alpha_N 1 <= a_f 1,  alpha >= 0                                       (terminal, d)

(c) states A_cl(th) X_{l|k} (+) B(th) v_l (+) E(th) (+) W ⊆ X_{l+1|k} for all th in Theta_k exactly, where the LC tube
bounds the same growth by a scalar recursion: any LC-feasible plan is HT-feasible (with z = x_bar, alpha = s), so
HT's optimal cost is never above LC's for the same X0, K, data (docs/design-notes.md, "The RAMPC family"). The
terminal set is the LC one (a simple valid choice). The cvxpy form (the oracle, `backend=cvxpy`) is built once with
cvxpy Parameters (DPP: theta vertices, th_hat, x_k, u_ss) and re-solved with PIQP; its size grows with n_V n_H 2^p N
rows. Both backends need the vertices of X0, which is why HT is kept to small models (n <= 4).
Learning (set membership + LMS) is the LC tube's; `adapt=false` is the robust homothetic tube.

`backend` (default `auto`: `assembled` for the vertex form, `cvxpy` for the dual form): the assembled backend is the
same QP written once on the stacked variables and re-solved by a persistent PIQP solver through `core.qp.AffineQP`
(the EHT/FT path, controllers/assembled_tube.py), with the n_V rows of (c) per (l, th^i, facet h) collapsed exactly
into one. They differ only in the coefficient of alpha_l ([H_x A_cl(th^i) x^j]_h), and alpha_l >= 0, so the row
with the largest coefficient implies the others:

    H_x (A_cl(th^i) z_l + B(th^i) v_l + E(th^i) - z_{l+1}) + beta^i alpha_l + w_tilde <= alpha_{l+1} 1,
    beta^i_h = max_j [H_x A_cl(th^i) x^j]_h = max_{x in X0} [H_x A_cl(th^i) x]_h                         (c')

(the support function of A_cl(th^i) X0 at the facet normals; EHT's online beta is its maximum over i, clipped at 0).
The feasible set is the same, rows per stage n_z + 2^p n_H instead of n_z + 2^p n_H n_V (altitude: 36 against 456);
beta^i is a parameter of the QP, computed per Theta_k. `backend=cvxpy` keeps the full vertex form as the oracle.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np
from pydantic import model_validator

from ..core.contracts import Decision, StepInfo
from ..core.cvx import solve_piqp
from ..core.polytope import box_vertices
from .assembled_tube import AssembledTube
from ..core.schema import TubeDesignCfg
from .lambda_tube import LambdaTube


class HomotheticSettings(TubeDesignCfg):
    """What the homothetic tubes (HT, EHT, FT) add to the shared design settings: the rigorous absolute-thrust
    hover input only (sec. 2.10, Fix 1) and the sparse QP (`LambdaTube`'s condensed form is the lambda tube's)."""

    hover_input: Literal["rigorous"] = "rigorous"
    qp_form: Literal["auto", "sparse"] = "auto"


class HomotheticTubeCfg(HomotheticSettings):
    name: Literal["homothetic_tube"] = "homothetic_tube"
    form: Literal["vertex", "dual"] = "vertex"  # the inclusion at the set's vertices | its LP dual (2.30)
    # the reduced vertex form through core.qp.AffineQP | cvxpy (the oracle) | auto: assembled, cvxpy for form=dual
    backend: Literal["auto", "assembled", "cvxpy"] = "auto"

    @model_validator(mode="after")
    def _check_backend(self):
        if self.backend == "assembled" and self.form == "dual":
            raise ValueError("backend: the dual form (form=dual) is built in cvxpy only (use backend=auto or cvxpy)")
        return self

    @property
    def resolved_backend(self) -> str:
        return ("cvxpy" if self.form == "dual" else "assembled") if self.backend == "auto" else self.backend


class HomotheticTube(LambdaTube):
    """The cvxpy formulation (vertex or dual form) and what HT, EHT and FT share (cost, learning, step); the
    registered method is `HomotheticTubeRAMPC` below, which adds the assembled backend."""

    name = "homothetic_tube"
    spec = replace(LambdaTube.spec, needs_x0_vertices=True)  # HT is built on the enumerated vertices of X0 (n <= 4)

    @classmethod
    def auto_form(cls, n: int, m: int, N: int) -> str:
        """HT, EHT and FT solve their own QP (`qp`, built with the controller); the condensed form is the lambda
        tube's only."""
        return "sparse"

    def __init__(self, problem, cfg, design, ctx):
        super().__init__(problem, cfg, design, ctx)
        if design.vertices is None or len(design.vertices) == 0:
            raise ValueError("homothetic_tube needs the vertices of X0 (enumerated for n <= 4 only)")
        self._build_ht()

    def _build_ht(self) -> None:
        import cvxpy as cp
        self._build_extra()
        mod, cons, d = self.problem.model, self.problem.constraints, self.design
        n, m, p, N, K = self.n, self.m_in, self.p, self.N, self.K
        V = np.asarray(d.vertices, float)  # (n_V, n)
        Hx = d.H_x
        nV = V.shape[0]
        nT = 2 ** p
        self.p_x = cp.Parameter(n, name="x_k")
        self.p_th = cp.Parameter(p, name="theta_hat")
        self.p_vert = cp.Parameter((nT, p), name="theta_vertices")
        self.p_uss = cp.Parameter(m, name="u_ss")
        self.p_ref = cp.Parameter(n, name="x_ref")  # the set-point (`set_reference`)
        # x_hat under th_hat: A(th) = A0 + sum th_r A_r (DPP: parameter x variable terms)
        xh, z, v = cp.Variable((N + 1, n)), cp.Variable((N + 1, n)), cp.Variable((N, m))
        al = cp.Variable(N + 1, nonneg=True)
        Acl0 = mod.A0 + mod.B0 @ K
        Aclr = [mod.A[r] + mod.B[r] @ K for r in range(p)]
        xr = self.p_ref
        cost, cs = self.cost_model(xh, v)
        cs.append(Hx @ self.p_x - Hx @ z[0] + self.s0 <= al[0])
        ones = np.ones((1, nV))
        for l in range(N):
            cs.append(cons.F @ z[l] + cons.G @ (K @ z[l] + v[l]) + d.c * al[l] <= cons.f)
            cs += self._inclusion(l, z, v, al, Acl0, Aclr, V, ones)
        cs.append(Hx @ (z[N] - xr) + al[N] <= d.a_f)
        self.ht = cp.Problem(cp.Minimize(cost), cs)
        if not self.ht.is_dpp():
            raise RuntimeError("homothetic_tube: the QP is not DPP (it would be rebuilt at every solve)")
        self.v_xh, self.v_z, self.v_v, self.v_al = xh, z, v, al
        self.ht_size = (sum(x.size for x in self.ht.variables()), sum(c.size for c in cs))

    def cost_model(self, xh, v):
        """The quadratic theta_hat cost (2.22-2.23) on x_hat (shared by HT, EHT and FT): (cost, constraints)."""
        import cvxpy as cp
        mod, K, p, N, xr = self.problem.model, self.K, self.p, self.N, self.p_ref
        Lq, Lr, Lp = (np.linalg.cholesky(M).T for M in (self.Q, self.R, self.Pf))
        cost, cs = 0, [xh[0] == self.p_x]
        for l in range(N):
            uh = K @ xh[l] + v[l]
            cost += cp.sum_squares(Lq @ (xh[l] - xr)) + cp.sum_squares(Lr @ (uh - self.p_uss))
            nxt = mod.A0 @ xh[l] + mod.B0 @ uh + mod.E0
            for r in range(p):
                nxt = nxt + self.p_th[r] * (mod.A[r] @ xh[l] + mod.B[r] @ uh + mod.E[r])
            cs.append(xh[l + 1] == nxt)
        return cost + cp.sum_squares(Lp @ (xh[N] - xr)), cs

    def _inclusion(self, l, z, v, al, Acl0, Aclr, V, ones) -> list:
        """(c) in the configured form (`controller.form`): vertex (default) or the LP-dual (2.30-2.32)."""
        if self.cfg.form == "dual":
            return self._inclusion_dual(l, z, v, al, Acl0, Aclr, V)
        return self._inclusion_vertex(l, z, v, al, Acl0, Aclr, V, ones)

    def _inclusion_dual(self, l, z, v, al, Acl0, Aclr, V) -> list:
        """(c), dual form: per vertex x^j of X0 a multiplier Lambda^j_l >= 0 (n_H x 2p) with
        Lambda^j_l H_theta = H_x D(x^j_l, u^j_l) and Lambda^j_l h_k + H_x d^j_l - alpha_{l+1} 1 <= -w_tilde,
        x^j_l = z_l + alpha_l x^j, the exact LP dual of max over Theta_k = {H_theta th <= h_k} (H_theta = [I; -I])."""
        import cvxpy as cp
        mod, d, p, K = self.problem.model, self.design, self.p, self.K
        Hx = d.H_x
        nH = Hx.shape[0]
        Ht = np.vstack([np.eye(p), -np.eye(p)])
        out = []
        for xj in V:
            lam = cp.Variable((nH, 2 * p), nonneg=True)
            xl = z[l] + al[l] * xj
            ul = K @ xl + v[l]
            HD = cp.hstack([cp.reshape(Hx @ (mod.A[r] @ xl + mod.B[r] @ ul + mod.E[r]), (nH, 1), order="C")
                            for r in range(p)])
            out.append(lam @ Ht == HD)
            dj = mod.A0 @ xl + mod.B0 @ ul + mod.E0 - z[l + 1]
            out.append(lam @ self.p_h + Hx @ dj - al[l + 1] <= -d.w_tilde)
        return out

    def _inclusion_vertex(self, l, z, v, al, Acl0, Aclr, V, ones) -> list:
        """(c): H_x (A_cl(th^i)(z_l + alpha_l x^j) + B(th^i) v_l + E(th^i) - z_{l+1}) + w_tilde <= alpha_{l+1}, every
        vertex th^i of Theta_k (the parameter `theta_vertices`) and x^j of X0."""
        import cvxpy as cp
        mod, d, p = self.problem.model, self.design, self.p
        Hx = d.H_x
        nH, nV = Hx.shape[0], V.shape[0]
        base0 = Hx @ (Acl0 @ z[l] + mod.B0 @ v[l] + mod.E0 - z[l + 1]) + d.w_tilde
        GV0 = Hx @ Acl0 @ V.T  # (nH, nV)
        out = []
        for i in range(2 ** p):
            expr = cp.reshape(base0, (nH, 1), order="C") @ ones + al[l] * GV0
            for r in range(p):
                br = Hx @ (Aclr[r] @ z[l] + mod.B[r] @ v[l] + mod.E[r])
                expr = expr + self.p_vert[i, r] * (cp.reshape(br, (nH, 1), order="C") @ ones +
                                                   al[l] * (Hx @ Aclr[r] @ V.T))
            out.append(expr <= al[l + 1] * np.ones((nH, nV)))
        return out

    def _build_extra(self) -> None:
        """Parameters a subclass needs before the QP is built (HT: the set's H_theta theta <= h_k for the dual form)."""
        import cvxpy as cp
        p = self.p
        self.p_h = cp.Parameter(2 * p, name="h_theta")  # Theta_k = {[I; -I] theta <= [hi; -lo]}

    def _set_extra(self, lo, hi) -> None:
        """Online parameters beyond the set's vertices (none for HT)."""

    @property
    def qp_size(self):
        return self.ht_size

    def solve_ht(self, x, theta_hat, lo, hi):
        """One solve; returns (ok, status, ms)."""
        self.p_x.value = np.asarray(x, float)
        self.p_th.value = np.atleast_1d(np.asarray(theta_hat, float))
        self.p_vert.value = box_vertices(np.atleast_1d(lo), np.atleast_1d(hi)).reshape(2 ** self.p, self.p)
        self.p_uss.value = np.atleast_1d(self.problem.model.steady_input(theta_hat, self.x_ref))
        self.p_ref.value = np.asarray(self.x_ref, float)
        if hasattr(self, "p_h"):
            self.p_h.value = np.concatenate([np.atleast_1d(hi), -np.atleast_1d(lo)]).astype(float)
        self._set_extra(lo, hi)
        status, ms = solve_piqp(self.ht, self.cfg.solver)
        return status in ("optimal", "optimal_inaccurate") and self.v_v.value is not None, status, ms

    def tightest_tube(self, x, Z, V, lo, hi) -> np.ndarray:
        """The tube of the planned inputs v for reporting (the QP leaves z and alpha free wherever the constraints
        are slack, so its own alpha measures nothing): centres z_l = the nominal trajectory under th_bar (the LC
        tube's x_bar, so the two sizes compare), alpha_0 = s0, alpha_{l+1} = the largest left-hand side of (c),
        max(0, max_{i,h} [H_x (A_cl(th^i) z_l + B(th^i) v_l + E(th^i) - z_{l+1}) + w_tilde]_h + beta^i_h alpha_l),
        which is (c)'s maximum over the vertices of X0 since alpha_l >= 0 (`vertex_beta`, (c'))."""
        d = self.design
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        beta, HAcl, HB, HE, Acl_t, Bt, Et = self._vertex_data(lo, hi)
        V = np.asarray(V, float).reshape(self.N, self.m_in)
        Z = np.empty((self.N + 1, self.n))
        Z[0] = np.asarray(x, float)
        BV = V @ Bt.T + Et
        for l in range(self.N):
            Z[l + 1] = Acl_t @ Z[l] + BV[l]
        self._tube_centres = Z
        # (N, vertices x n_H): H_x (A_cl(th^i) z_l + B(th^i) v_l + E(th^i) - z_{l+1}) + w_tilde, vertex_beta's order
        nT = len(beta) // d.H_x.shape[0]
        C = Z[:-1] @ HAcl.T + V @ HB.T + (HE + np.tile(d.w_tilde, nT)) - np.tile(Z[1:] @ d.H_x.T, (1, nT))
        a = np.empty(self.N + 1)
        a[0] = al = self.s0
        for l in range(self.N):
            al = a[l + 1] = max((C[l] + beta * al).max(), 0.0)
        return a

    def _vertex_data(self, lo, hi) -> tuple:
        """Per Theta_k (cached): beta (vertices x n_H, flat), H_x A_cl(th^i), H_x B(th^i), H_x E(th^i) stacked over
        the vertices (rows in vertex_beta's order), and A_cl(th_bar), B(th_bar), E(th_bar) of the nominal centres."""
        c = getattr(self, "_vdata_cache", None)
        if c is not None and np.array_equal(c[0], lo) and np.array_equal(c[1], hi):
            return c[2]
        mod, d, K = self.problem.model, self.design, self.K
        thv = box_vertices(lo, hi).reshape(-1, self.p)
        tb = 0.5 * (lo + hi)
        At, Bt = mod.A_of(tb), mod.B_of(tb)
        HAcl = np.concatenate([d.H_x @ (mod.A_of(th) + mod.B_of(th) @ K) for th in thv])
        HB = np.concatenate([d.H_x @ mod.B_of(th) for th in thv])
        HE = np.concatenate([d.H_x @ mod.E_of(th) for th in thv])
        out = (self.vertex_beta(lo, hi).ravel(), HAcl, HB, HE, At + Bt @ K, Bt, mod.E_of(tb))
        self._vdata_cache = (lo.copy(), hi.copy(), out)
        return out

    def step(self, k: int, x) -> Decision:
        x = np.asarray(x, float)
        sme_ok, st, th_hat = self.learn(x)
        ok, status, ms = self.solve_ht(x, th_hat, st.lo, st.hi)
        info = StepInfo(solved=ok, status=status, solve_ms=ms, objective=float(self.ht.value) if ok else float("nan"),
                        theta_hat=th_hat.copy(), theta_lo=st.lo.copy(), theta_hi=st.hi.copy(),
                        sme_infeasible=not sme_ok, fallback=not ok,
                        sme_reinflated=bool(self.sme.last_reinflated and self._prev is not None))
        if ok:
            V = np.asarray(self.v_v.value)
            u = self.K @ x + V[0]
            self._last_v, self._shift = V, 0
            info.tube_s = self.tightest_tube(x, np.asarray(self.v_z.value), V, st.lo, st.hi)
            info.x_pred = self._tube_centres.copy()  # the centres of the reported tube (the nominal plan)
        else:
            u = self.fallback_input(x, st)
            info.tube_s = np.full(self.N + 1, np.nan)
            info.x_pred = np.full((self.N + 1, self.n), np.nan)
        self._prev = (x.copy(), np.asarray(u, float).copy())
        return Decision(u=np.asarray(u, float), info=info)

    def vertex_beta(self, lo, hi) -> np.ndarray:
        """beta^i_h = max_j [H_x A_cl(th^i) x^j]_h for every vertex th^i of Theta_k (box_vertices order) and facet h,
        (2^p, n_H): the coefficient of alpha_l in (c'). A_cl(th) is affine in th, so H_x A_cl(th) V' = G_0 +
        sum_r th_r G_r with G_r = H_x A_cl,r V' precomputed; cached for an unchanged Theta_k."""
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        c = getattr(self, "_vbeta_cache", None)
        if c is not None and np.array_equal(c[0], lo) and np.array_equal(c[1], hi):
            return c[2]
        if getattr(self, "_vbeta_G", None) is None:
            mod, K, d = self.problem.model, self.K, self.design
            V = np.asarray(d.vertices, float)
            self._vbeta_G = np.stack([d.H_x @ (mod.A0 + mod.B0 @ K) @ V.T] +
                                     [d.H_x @ (mod.A[r] + mod.B[r] @ K) @ V.T for r in range(self.p)])
        G = self._vbeta_G
        thv = box_vertices(lo, hi).reshape(-1, self.p)
        out = (G[0][None] + np.einsum("ir,rhv->ihv", thv, G[1:])).max(axis=2)
        self._vbeta_cache = (lo.copy(), hi.copy(), out)
        return out


class HomotheticTubeRAMPC(AssembledTube, HomotheticTube):
    """HT with the assembled backend (the default): the reduced vertex form (c') through `core.qp.AffineQP`, the
    same rows in the cvxpy formulation's order with the n_V rows of each (l, th^i, h) collapsed into one."""

    name = "homothetic_tube"
    Config = HomotheticTubeCfg

    def _build_cvxpy(self) -> None:
        HomotheticTube._build_ht(self)

    def _n_extra(self) -> int:
        return 2 ** self.p * self.design.H_x.shape[0]  # beta^i_h

    def _extra_groups(self) -> list[list[int]]:
        """beta^i_h enters the inclusion rows of vertex i and facet h only: one group."""
        return [list(range(self.o_extra, self.o_extra + self._n_extra()))]

    def _extra_params(self, lo, hi) -> np.ndarray:
        return self.vertex_beta(lo, hi).ravel()

    def _layout_tube(self) -> None:
        """Variables (x_hat, z, v, alpha), stage-major blocks."""
        n, N, nH = self.n, self.N, self.design.H_x.shape[0]
        nz = self.problem.constraints.F.shape[0]
        self._layout_centre_dilation()
        self.n_eq_rows = n * (N + 1)
        self.n_in_rows = nH + N * (nz + self.nT * nH) + nH

    def _assemble_tube(self, prm, verts, xk, Aeq, beq, r, Gm, h, x_l, x_u) -> None:
        """(b) initial, per stage (a) constraints and (c') at every vertex th^i, (d) terminal; alpha >= 0."""
        mod, cons, d, K = self.problem.model, self.problem.constraints, self.design, self.K
        n, m, N = self.n, self.m_in, self.N
        Hx = d.H_x
        nH, nz = Hx.shape[0], cons.F.shape[0]
        beta = prm[self.o_extra:self.o_extra + self.nT * nH].reshape(self.nT, nH)
        z = lambda l: self._sl(self.i_z + l * n, n)  # noqa: E731
        v = lambda l: self._sl(self.i_v + l * m, m)  # noqa: E731
        al = lambda l: self.i_al + l  # noqa: E731
        FK = cons.F + cons.G @ K
        # (c') at every vertex th^i, stacked vertex after vertex: the rows of one stage in one block per variable
        HAcl = np.concatenate([Hx @ (mod.A_of(t) + mod.B_of(t) @ K) for t in verts])
        HB = np.concatenate([Hx @ mod.B_of(t) for t in verts])
        hc = np.concatenate([-Hx @ mod.E_of(t) - d.w_tilde for t in verts])
        mHx, nc = np.tile(-Hx, (self.nT, 1)), self.nT * nH
        Gm[0:nH, z(0)] = -Hx  # (b): H_x (x_k - z_0) + s0 <= alpha_0
        Gm[0:nH, al(0)] = -np.ones((nH, 1))
        h[0:nH] = -Hx @ xk - self.s0
        g = nH
        for l in range(N):
            Gm[g:g + nz, z(l)] = FK  # (a)
            Gm[g:g + nz, v(l)] = cons.G
            Gm[g:g + nz, al(l)] = d.c.reshape(-1, 1)
            h[g:g + nz] = cons.f
            g += nz
            Gm[g:g + nc, z(l)] = HAcl  # (c')
            Gm[g:g + nc, v(l)] = HB
            Gm[g:g + nc, z(l + 1)] = mHx
            Gm[g:g + nc, al(l)] = beta.reshape(-1, 1)
            Gm[g:g + nc, al(l + 1)] = -np.ones((nc, 1))
            h[g:g + nc] = hc
            g += nc
        Gm[g:g + nH, z(N)] = Hx  # (d): H_x (z_N - x_ref) + alpha_N <= a_f
        Gm[g:g + nH, al(N)] = np.ones((nH, 1))
        h[g:g + nH] = d.a_f + Hx @ self.xr_of(prm)
        x_l[self.i_al:] = 0.0

    def _set_tube_values(self, sol) -> None:
        self.v_z.value = sol[self.i_z:self.i_v].reshape(self.N + 1, self.n)
        self.v_al.value = sol[self.i_al:self.i_al + self.N + 1]
