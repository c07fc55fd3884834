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
terminal set is the LC one (a simple valid choice). Built once with cvxpy Parameters (DPP: theta vertices, th_hat,
x_k, u_ss) and re-solved with PIQP; its size grows with n_V n_H 2^p N rows, which is why it is kept to small
models.
Learning (set membership + LMS) is the LC tube's; `adapt=false` is the robust homothetic tube.
"""

from __future__ import annotations

from typing import Literal


import numpy as np

from ..core.polytope import box_vertices
from ..core.contracts import Decision
from ..core.cvx import solve_piqp
from .lambda_tube import LambdaTube
from .lambda_tube import TubeCfg


class HomotheticTubeCfg(TubeCfg):
    name: Literal["homothetic_tube"] = "homothetic_tube"


class HomotheticTube(LambdaTube):
    name = "homothetic_tube"
    Config = HomotheticTubeCfg
    needs_x0_vertices = True  # HT, EHT, FT are built on the enumerated vertices of X0 (n <= 4)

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
        # x_hat under th_hat: A(th) = A0 + sum th_r A_r (DPP: parameter x variable terms)
        xh, z, v = cp.Variable((N + 1, n)), cp.Variable((N + 1, n)), cp.Variable((N, m))
        al = cp.Variable(N + 1, nonneg=True)
        Acl0 = mod.A0 + mod.B0 @ K
        Aclr = [mod.A[r] + mod.B[r] @ K for r in range(p)]
        xr = self.problem.x_ref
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
        mod, K, p, N, xr = self.problem.model, self.K, self.p, self.N, self.problem.x_ref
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
        self.p_uss.value = np.atleast_1d(self.problem.model.steady_input(theta_hat, self.problem.x_ref))
        if hasattr(self, "p_h"):
            self.p_h.value = np.concatenate([np.atleast_1d(hi), -np.atleast_1d(lo)]).astype(float)
        self._set_extra(lo, hi)
        status, ms = solve_piqp(self.ht, self.cfg.solver)
        return status in ("optimal", "optimal_inaccurate") and self.v_v.value is not None, status, ms

    def tightest_tube(self, x, Z, V, lo, hi) -> np.ndarray:
        """The tube of the planned inputs v for reporting (the QP leaves z and alpha free wherever the constraints
        are slack, so its own alpha measures nothing): centres z_l = the nominal trajectory under th_bar (the LC
        tube's x_bar, so the two sizes compare), alpha_0 = s0, alpha_{l+1} = the largest left-hand side of (c)."""
        mod, d, K = self.problem.model, self.design, self.K
        Hx, Vx = d.H_x, np.asarray(d.vertices, float)
        thv = box_vertices(np.atleast_1d(lo), np.atleast_1d(hi)).reshape(-1, self.p)
        tb = 0.5 * (np.atleast_1d(lo) + np.atleast_1d(hi))
        Z = np.zeros((self.N + 1, self.n))
        Z[0] = np.asarray(x, float)
        for l in range(self.N):
            Z[l + 1] = mod.step(Z[l], K @ Z[l] + V[l], tb)
        self._tube_centres = Z
        a = np.zeros(self.N + 1)
        a[0] = self.s0
        for l in range(self.N):
            worst = -np.inf
            for th in thv:
                Acl = mod.A_of(th) + mod.B_of(th) @ K
                pts = Z[l][None, :] + a[l] * Vx  # vertices of X_{l|k}
                nxt = pts @ Acl.T + mod.B_of(th) @ V[l] + mod.E_of(th) - Z[l + 1]
                worst = max(worst, float(np.max(nxt @ Hx.T + d.w_tilde[None, :])))
            a[l + 1] = max(worst, 0.0)
        return a

    def step(self, k: int, x) -> Decision:
        x = np.asarray(x, float)
        sme_ok, st, th_hat = self.learn(x)
        ok, status, ms = self.solve_ht(x, th_hat, st.lo, st.hi)
        info = {"solved": ok, "status": status, "solve_ms": ms, "iterations": 0,
                "objective": float(self.ht.value) if ok else float("nan"), "theta_hat": th_hat.copy(),
                "theta_lo": st.lo.copy(), "theta_hi": st.hi.copy(), "sme_infeasible": not sme_ok,
                "fallback": not ok, "sme_reinflated": bool(self.sme.last_reinflated and self._prev is not None)}
        if ok:
            V = np.asarray(self.v_v.value)
            u = self.K @ x + V[0]
            self._last_v, self._shift = V, 0
            info["tube_s"] = self.tightest_tube(x, np.asarray(self.v_z.value), V, st.lo, st.hi)
            info["x_pred"] = self._tube_centres.copy()  # the centres of the reported tube (the nominal plan)
        else:
            u = self.fallback_input(x, st)
            info["tube_s"] = np.full(self.N + 1, np.nan)
            info["x_pred"] = np.full((self.N + 1, self.n), np.nan)
        self._prev = (x.copy(), np.asarray(u, float).copy())
        return Decision(u=np.asarray(u, float), info=info)
