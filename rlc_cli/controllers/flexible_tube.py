"""FT: the flexible-tube RAMPC of Lu and Cannon (thesis sec. 2.7): every facet of the tube moves on its own.

Tube X_{l|k} = {x : V x <= alpha_l}, V = H_x of the shared offline design (the lambda-contractive X0), alpha_l in
R^{n_H} free. Offline multipliers (core/design.py): H(th) = H0 + sum_r th_r H_r >= 0 on Theta_0 with
H(th) V = V A_cl(th), and H_c >= 0 with H_c V = F + G K. With u = K x + v, for every vertex th^i of Theta_k:

    min  sum_{l<N} ||x_hat_l - x_ref||_Q^2 + ||K x_hat_l + v_l - u_ss(th_hat)||_R^2 + ||x_hat_N - x_ref||_P^2
    s.t. x_hat as in LC/HT (2.22-2.23)
         V x_k <= alpha_0                                                      (initial)
         H_c alpha_l + G v_l <= f                                              (constraints on the whole tube)
         H(th^i) alpha_l + V B(th^i) v_l + V E(th^i) + w_tilde <= alpha_{l+1}  (tube: V x+ <= alpha_{l+1})
         alpha_N <= a_f 1 + V x_ref                                            (terminal: inside x_ref + a_f X0)

The inclusion is sufficient (not exact: the multipliers are fixed offline), so FT sits between HT and LC in
conservatism (docs/design-notes.md, "The RAMPC family"). Cost (`controller.cost`): `quadratic` (default), the
theta_hat cost the thesis uses for its comparison, or `minmax`, the worst-case piecewise-linear cost of [2] (an LP,
see `minmax_cost`). Learning is the LC tube's.

`backend` (default `auto`: `condensed` for the quadratic cost, `cvxpy` for the min-max one):

- `condensed`: the QP over v alone. The cost does not involve alpha, and H(th^i) >= 0, H_c >= 0 make every row
  monotone in alpha, so a plan v is feasible iff it is with the smallest admissible alphas,
  alpha_0 = V x_k + |V| n_bar, alpha_{l+1} = max_i [H(th^i) alpha_l + V B(th^i) v_l + V E(th^i) + w_tilde]
  (a max-recursion, convex and piecewise affine in v). The constraint and terminal rows on those alphas are imposed
  as exact cutting planes (core.condensed `WorkingSetQP.solve_cuts`: the piece active at a violating plan, added
  until none is violated), each restricted QP solved by DAQP on the condensed theta_hat cost (the LC tube's
  `_hat_cost`). The answer is the sparse QP's optimum (tests/test_mutants_ft_condensed.py), at 1-2 ms instead of
  27 ms per step on the 12-state plant (the sparse QP's 752 x 1848 KKT system costs PIQP 2.8 ms per iteration). If
  the cuts do not close in `max_rounds` rounds the step solves the sparse QP instead (built on first need).
- `assembled`: the sparse QP (x_hat, v, alpha) assembled once and re-solved by PIQP through `core.qp.AffineQP`
  (controllers/assembled_tube.py).
- `cvxpy` (DPP, PIQP): the same QP kept as the test oracle; the min-max cost is built in cvxpy only.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np

from pydantic import model_validator

from ..core.condensed import WorkingSetQP, chain_jacobians, max_affine_chain, simulate
from ..core.design import constraint_multipliers, tube_multipliers
from ..core.polytope import box_vertices
from ..core.qp import AffineQP, ValueHolder
from .assembled_tube import AssembledTube
from .homothetic_tube import HomotheticSettings, HomotheticTube
from .lambda_tube import LambdaTube


class FlexibleTubeCfg(HomotheticSettings):
    name: Literal["flexible_tube"] = "flexible_tube"
    cost: Literal["quadratic", "minmax"] = "quadratic"  # theta_hat quadratic | min-max LP ([2])
    # condensed: the QP over v by DAQP and exact cutting planes | assembled: the sparse QP through core.qp.AffineQP
    # (PIQP) | cvxpy (the oracle) | auto: condensed for the quadratic cost, cvxpy for minmax
    backend: Literal["auto", "condensed", "assembled", "cvxpy"] = "auto"

    @model_validator(mode="after")
    def _check_backend(self):
        if self.backend in ("assembled", "condensed") and self.cost == "minmax":
            raise ValueError(f"backend: the min-max cost is built in cvxpy only, not {self.backend} (use "
                             "backend=auto or cvxpy)")
        return self

    @property
    def resolved_backend(self) -> str:
        return ("cvxpy" if self.cost == "minmax" else "condensed") if self.backend == "auto" else self.backend


class FlexibleTube(AssembledTube, HomotheticTube):
    name = "flexible_tube"
    Config = FlexibleTubeCfg
    spec = replace(HomotheticTube.spec, needs_x0_vertices=False)  # multipliers by LP per facet (per block for a
    # product X0), no vertices

    def __init__(self, problem, cfg, design, ctx):
        mod, K = problem.model, design.K
        A_list = [mod.A0 + mod.B0 @ K] + [mod.A[r] + mod.B[r] @ K for r in range(mod.p)]
        self.H0, self.Hr = tube_multipliers(design.H_x, A_list, box_vertices(problem.theta_lo, problem.theta_hi))
        self.Hc = constraint_multipliers(design.H_x, problem.constraints.F + problem.constraints.G @ K)
        LambdaTube.__init__(self, problem, cfg, design, ctx)  # HT's own __init__ insists on X0's vertices
        self._vertex_layout()  # the vertices the inclusion is written at (`_tube_data`, every backend)
        self._VE = [design.H_x @ mod.E[r] for r in range(self.p)]
        self._cut_cache: tuple | None = None
        self._build_ht()

    # ------------------------------------------------------------------ condensed backend
    def _build_ht(self) -> None:
        if self.cfg.resolved_backend != "condensed":
            return AssembledTube._build_ht(self)
        d, cons = self.design, self.problem.constraints
        self.backend = "condensed"
        Vm = d.H_x
        thv = box_vertices(self.problem.theta_lo, self.problem.theta_hi).reshape(-1, self.p)
        Hv = [self.H0 + np.tensordot(t, self.Hr, axes=1) for t in thv] + [self.Hc]
        worst = min(float(np.min(H)) / max(float(np.max(np.abs(H))), 1e-300) for H in Hv)
        if worst < -1e-9:  # the design's LPs impose >= 0 (core/design.py); -1e-9 relative is their round-off
            raise ValueError(f"flexible_tube backend=condensed: the offline multipliers are not >= 0 on Theta_0 "
                             f"(relative min {worst:.2e}); use backend=assembled")
        nH, nz = Vm.shape[0], cons.F.shape[0]
        self._cut = WorkingSetQP(self.N * nz + nH, tol=1e-9, max_rounds=12)
        self._cut_sc = np.maximum(1.0, np.abs(cons.f))  # the stage rows scaled to unit right-hand sides
        self._fallback: AffineQP | None = None
        self.ht, self.v_xh, self.v_z, self.v_v, self.v_al = (ValueHolder() for _ in range(5))
        self.ht_size = (self.N * self.m_in, self.N * nz + nH)  # v; the stage and terminal rows of the cut family

    @property
    def qp(self):
        """The sparse QP (`backend=assembled`, or the condensed backend's fallback once it was needed); None on the
        condensed and cvxpy backends otherwise."""
        return self._fallback if self.backend == "condensed" else AssembledTube.qp.fget(self)

    def _tube_data(self, lo, hi) -> tuple:
        """Per Theta_k (cached): the multipliers H(th^i) (nT, nH, nH), V B(th^i) (nT, nH, m) and the constant of the
        inclusion V E(th^i) + w_tilde + e_spread (nT, nH) at the vertices of `_vertices`."""
        c = self._cut_cache
        if c is not None and np.array_equal(c[0], lo) and np.array_equal(c[1], hi):
            return c[2]
        mod, Vm = self.problem.model, self.design.H_x
        verts = self._vertices(lo, hi)
        spread = sum((np.abs(self._VE[r]) * 0.5 * (hi[r] - lo[r]) for r in self.e_only), np.zeros(Vm.shape[0]))
        Hs = np.stack([self.H0 + np.tensordot(t, self.Hr, axes=1) for t in verts])
        VB = np.stack([Vm @ mod.B_of(t) for t in verts])
        ce = np.stack([Vm @ mod.E_of(t) for t in verts]) + self.design.w_tilde + spread
        out = (Hs, VB, ce)
        self._cut_cache = (lo.copy(), hi.copy(), out)
        return out

    def _cut_family(self, xk, lo, hi):
        """`evaluate(V)` of `WorkingSetQP.solve_cuts` for the rows of the QP with the alphas at their smallest
        admissible values alpha(V) (`core.condensed.max_affine_chain`: alpha_0 = V x_k + |V| n_bar, alpha_{l+1} =
        max_i H(th^i) alpha_l + V B(th^i) v_l + const_i): the stage rows H_c alpha_l + G v_l <= f (l < N), then the
        terminal rows alpha_N <= a_f 1 + V x_ref. Exact: H(th) >= 0 and H_c >= 0 make every row monotone in alpha,
        so (V, some alpha) is feasible iff (V, alpha(V)) is, and the cost does not involve alpha."""
        cons, d, N, m = self.problem.constraints, self.design, self.N, self.m_in
        Hs, VB, ce = self._tube_data(lo, hi)
        nb = np.zeros(self.n) if self.problem.noise is None else np.asarray(self.problem.noise, float)
        a0 = d.H_x @ xk + np.abs(d.H_x) @ nb
        top = d.a_f + d.H_x @ self.x_ref
        sc_t = np.maximum(1.0, np.abs(top))
        nz, sc, Hc, G = cons.F.shape[0], self._cut_sc, self.Hc, cons.G

        def evaluate(y):
            V = y.reshape(N, m)
            al, arg = max_affine_chain(a0, Hs, np.einsum("ikm,lm->lik", VB, V) + ce[None])
            phi = np.concatenate([((al[:N] @ Hc.T + V @ G.T - cons.f) / sc).ravel(), (al[N] - top) / sc_t])
            self._alpha = al

            def cuts(idx):
                idx = np.asarray(idx, int)
                stage = np.where(idx < N * nz, idx // nz, N)
                M = chain_jacobians(Hs, VB, arg, int(stage.max()))
                A = np.empty((idx.size, N * m))
                for k, (r, l) in enumerate(zip(idx, stage)):
                    if l < N:
                        i = r - l * nz
                        A[k] = Hc[i] @ M[l] / sc[i]
                        A[k, l * m:(l + 1) * m] += G[i] / sc[i]
                    else:
                        A[k] = M[N][r - N * nz] / sc_t[r - N * nz]
                return A, A @ y - phi[idx]  # the piece active at y is tight there
            return phi, cuts
        return evaluate

    def _solve_condensed(self, x, th, lo, hi, uss):
        """The QP over V: the theta_hat cost condensed (`LambdaTube._hat_cost`, `_hat_gradient`) and the rows as
        exact cutting planes (`_cut_family`). Returns (QPResult, the x_hat plan)."""
        N, m = self.N, self.m_in
        Pw, Pz, (Ah, Bh, Eh), U, _ = self._hat_cost(th)
        g, const, _ = self._hat_gradient(Pw, Pz, Eh, x, self.x_ref, uss)
        res = self._cut.solve_cuts(U, g, self._cut_family(x, lo, hi))
        if not res.solved:
            return res, None
        V = res.z.reshape(N, m)
        res.objective += const
        return res, simulate(Ah, Bh, Eh, x, V)

    def solve_ht(self, x, theta_hat, lo, hi):
        if self.backend != "condensed":
            return AssembledTube.solve_ht(self, x, theta_hat, lo, hi)
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        th = np.atleast_1d(np.asarray(theta_hat, float))
        x = np.asarray(x, float)
        uss = np.atleast_1d(self.problem.model.steady_input(th, self.x_ref)).astype(float)
        res, Xh = self._solve_condensed(x, th, lo, hi, uss)
        self.last_fallback = not res.solved and res.status == "max_rounds"
        if self.last_fallback:  # the cuts did not close: the sparse QP (exact)
            return self._solve_fallback(x, th, lo, hi)
        if res.solved:
            self.ht.value = res.objective + self._constant(uss)
            self.v_xh.value = self.v_z.value = Xh
            self.v_v.value = res.z.reshape(self.N, self.m_in)
            self.v_al.value = self._alpha
        else:
            for hold in (self.ht, self.v_xh, self.v_z, self.v_v, self.v_al):
                hold.value = None
        return res.solved, ("optimal" if res.solved else res.status), res.solve_ms

    def _solve_fallback(self, x, th, lo, hi):
        """The assembled sparse QP, built on first need (the holders are re-pointed to its solution)."""
        if self._fallback is None:
            size = self.ht_size  # the condensed QP's, which it stays
            AssembledTube._build_ht(self)
            self._fallback, self.backend, self.ht_size = self._aqp, "condensed", size
        self.backend = "assembled"
        try:
            return AssembledTube.solve_ht(self, x, th, lo, hi)
        finally:
            self.backend = "condensed"

    # ------------------------------------------------------------------ assembled backend (AssembledTube)
    def _layout_tube(self) -> None:
        """Variables (x_hat, v, alpha_0..alpha_N, each n_H); rows in the cvxpy formulation's order. On a product X0
        whose unmoved facets form their own blocks (`_unmoved_rows`), those facets' alphas are eliminated
        (`_assemble_condensed`)."""
        N, nH = self.N, self.design.H_x.shape[0]
        nz = self.problem.constraints.F.shape[0]
        self.i_al = self.i_v + self.m_in * N
        self.nm = self._unmoved_rows()
        if self.nm is not None:
            nmv = len(self.vrows)
            self.n_var = self.i_al + (N + 1) * nmv
            self.n_eq_rows = self.n * (N + 1)
            self.n_in_rows = nmv + N * (nz + self.nT * nmv) + nH
            return
        self.n_var = self.i_al + (N + 1) * nH
        self.n_eq_rows = self.n * (N + 1)
        self.n_in_rows = nH + N * (nz + nH + (self.nT - 1) * len(self.vrows)) + nH

    def _kkt(self) -> str:
        """On the 12-state plant PIQP's LDL' with the inequalities condensed factors FT's QP about 1.5x faster than
        its default (measured 366 vs 539 ms per solve at N = 20, load 5 on 2 cores; the multistage solver is slower:
        the input rows' multipliers H_c couple every block's alpha, docs/design-notes.md, "The direct matrix")."""
        return "sparse_ldlt_ineq_cond"

    def _moving_rows(self) -> np.ndarray:
        """Rows whose multiplier row H_r (r in `ab`) or V B_r, V E_r is nonzero (assembled_tube.vertex_rows)."""
        mov = self.moving(self.design.H_x)
        for r in self.ab:
            mov |= np.any(self.Hr[r] != 0, axis=1)
        return np.flatnonzero(mov)

    def _unmoved_rows(self) -> np.ndarray | None:
        """The facets no parameter moves (not in `vrows`), if their multiplier rows H0 stay among them (H(th)[nm, mv]
        = 0 at every vertex) and the moving rows' among the moving ones; else None (no elimination: the altitude
        plants, where every row moves)."""
        nH = self.design.H_x.shape[0]
        mv = np.asarray(self.vrows, int)
        nm = np.setdiff1d(np.arange(nH), mv)
        if self.design.vertices.size or nm.size == 0 or mv.size == nH:
            return None
        Hall = [self.H0] + [self.Hr[r] for r in range(self.p)]
        if any(np.any(H[np.ix_(nm, mv)] != 0) or np.any(H[np.ix_(mv, nm)] != 0) for H in Hall):
            return None
        return nm

    def _unmoved_alphas(self, prm) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The tight alphas of the unmoved facets as affine functions of the inputs: alpha_l[nm] = C_l v + c_l with
        alpha_0[nm] = (V x_k + |V| n_bar)[nm] and alpha_{l+1}[nm] = H0[nm, nm] alpha_l[nm] + (V B0 v_l + V E(th) +
        w_tilde + spread)[nm] (the same row at every vertex). Eliminating them is exact: H0[nm], H_c >= 0 and the
        terminal bound make every row monotone in alpha, so the smallest alphas are feasible whenever any are, and the
        cost does not involve alpha. Returns ([C_l], [c_l]) for l = 0..N."""
        mod, d, N, m = self.problem.model, self.design, self.N, self.m_in
        Vm, nm = d.H_x, self.nm
        nb = np.zeros(self.n) if self.problem.noise is None else np.asarray(self.problem.noise, float)
        xk = prm[self.o_x:self.o_x + self.n]
        t0 = prm[self.o_vert:self.o_vert + self.p]  # any vertex: the unmoved rows do not see the ab parameters
        Hn = self.H0[np.ix_(nm, nm)]
        ce = (Vm @ mod.E_of(t0) + d.w_tilde + self.e_spread(Vm, prm))[nm]
        c = [(Vm @ xk + np.abs(Vm) @ nb)[nm]]
        for _ in range(N):
            c.append(Hn @ c[-1] + ce)
        key = t0.tobytes()  # C depends on B(t0) only: built once per vertex value (the build assembles ~40 times)
        cache = self.__dict__.setdefault("_unmoved_C", {})
        if key not in cache:
            VB = (Vm @ mod.B_of(t0))[nm]
            C = [np.zeros((nm.size, m * N))]
            for l in range(N):
                Cn = Hn @ C[-1]
                Cn[:, l * m:(l + 1) * m] += VB
                C.append(Cn)
            if len(cache) >= 8:  # a few vertex values recur during the build; a step sees one
                cache.clear()
            cache[key] = C
        return cache[key], c

    def _assemble_condensed(self, prm, verts, xk, Gm, h) -> None:
        """`_assemble_tube` with the unmoved facets' alphas eliminated (`_unmoved_alphas`); variables alpha_l[mv]."""
        mod, cons, d = self.problem.model, self.problem.constraints, self.design
        m, N, Vm, mv, nm = self.m_in, self.N, self.design.H_x, self.vrows, self.nm
        k, nz = len(mv), cons.F.shape[0]
        nb = np.zeros(self.n) if self.problem.noise is None else np.asarray(self.problem.noise, float)
        vall = self._sl(self.i_v, m * N)
        al = lambda l: self._sl(self.i_al + l * k, k)  # noqa: E731
        C, c = self._unmoved_alphas(prm)
        Hs = [(self.H0 + np.tensordot(t, self.Hr, axes=1))[np.ix_(mv, mv)] for t in verts]
        VB, VE = [(Vm @ mod.B_of(t))[mv] for t in verts], [(Vm @ mod.E_of(t))[mv] for t in verts]
        spread = self.e_spread(Vm, prm)[mv]
        Gm[0:k, al(0)] = -np.eye(k)  # initial (moving facets): V x_k + |V| n_bar <= alpha_0
        h[0:k] = -(Vm @ xk + np.abs(Vm) @ nb)[mv]
        g = k
        Hcm, Hcn = self.Hc[:, mv], self.Hc[:, nm]
        for l in range(N):  # H_c alpha_l + G v_l <= f, alpha_l[nm] = C_l v + c_l
            Gm[g:g + nz, al(l)] = Hcm
            Cv = Hcn @ C[l]
            Cv[:, l * m:(l + 1) * m] += cons.G
            Gm[g:g + nz, vall] = Cv
            h[g:g + nz] = cons.f - Hcn @ c[l]
            g += nz
            for i in range(self.nT):
                Gm[g:g + k, al(l)] = Hs[i]
                Gm[g:g + k, self._sl(self.i_v + l * m, m)] = VB[i]
                Gm[g:g + k, al(l + 1)] = -np.eye(k)
                h[g:g + k] = -VE[i] - d.w_tilde[mv] - spread
                g += k
        top = d.a_f + Vm @ self.xr_of(prm)  # terminal: alpha_N <= a_f 1 + V x_ref
        Gm[g:g + k, al(N)] = np.eye(k)
        h[g:g + k] = top[mv]
        Gm[g + k:g + k + nm.size, vall] = C[N]
        h[g + k:g + k + nm.size] = top[nm] - c[N]

    def _assemble_tube(self, prm, verts, xk, Aeq, beq, r, Gm, h, x_l, x_u) -> None:
        if self.nm is not None:
            return self._assemble_condensed(prm, verts, xk, Gm, h)
        mod, cons, d = self.problem.model, self.problem.constraints, self.design
        m, N = self.m_in, self.N
        Vm = d.H_x
        nH, nz = Vm.shape[0], cons.F.shape[0]
        nb = np.zeros(self.n) if self.problem.noise is None else np.asarray(self.problem.noise, float)
        v = lambda l: self._sl(self.i_v + l * m, m)  # noqa: E731
        al = lambda l: self._sl(self.i_al + l * nH, nH)  # noqa: E731
        Hs = [self.H0 + np.tensordot(t, self.Hr, axes=1) for t in verts]
        VB, VE = [Vm @ mod.B_of(t) for t in verts], [Vm @ mod.E_of(t) for t in verts]
        spread = self.e_spread(Vm, prm)  # E-only parameters (assembled_tube.py)
        Gm[0:nH, al(0)] = -np.eye(nH)  # initial: V x_k + |V| n_bar <= alpha_0
        h[0:nH] = -Vm @ xk - np.abs(Vm) @ nb
        g = nH
        for l in range(N):
            Gm[g:g + nz, al(l)] = self.Hc
            Gm[g:g + nz, v(l)] = cons.G
            h[g:g + nz] = cons.f
            g += nz
            for i in range(self.nT):  # H(th^i) alpha_l + V B(th^i) v_l + V E(th^i) + w_tilde <= alpha_{l+1}
                rw = self.vertex_rows(i)  # all rows at the first vertex, the moving ones after (assembled_tube.py)
                k = Hs[i][rw].shape[0]
                Gm[g:g + k, al(l)] = Hs[i][rw]
                Gm[g:g + k, v(l)] = VB[i][rw]
                Gm[g:g + k, al(l + 1)] = -np.eye(nH)[rw]
                h[g:g + k] = (-VE[i] - d.w_tilde - spread)[rw]
                g += k
        Gm[g:g + nH, al(N)] = np.eye(nH)  # terminal: alpha_N <= a_f 1 + V x_ref
        h[g:g + nH] = d.a_f + Vm @ self.xr_of(prm)

    def _set_tube_values(self, sol) -> None:
        nH = self.design.H_x.shape[0]
        if self.nm is not None:  # the eliminated alphas from the inputs (`_unmoved_alphas` at the solve's data)
            C, c = self._unmoved_alphas(self._last_prm)
            vv = sol[self.i_v:self.i_al]
            A = np.zeros((self.N + 1, nH))
            A[:, self.vrows] = sol[self.i_al:].reshape(self.N + 1, len(self.vrows))
            A[:, self.nm] = np.stack([Cl @ vv + cl for Cl, cl in zip(C, c)])
            self.v_al.value = A
            self.v_z.value = self.v_xh.value
            return
        self.v_al.value = sol[self.i_al:].reshape(self.N + 1, nH)
        self.v_z.value = self.v_xh.value  # the plan drawn in the recording: the x_hat trajectory

    # ------------------------------------------------------------------ cvxpy backend
    def _build_cvxpy(self) -> None:
        import cvxpy as cp
        mod, cons, d = self.problem.model, self.problem.constraints, self.design
        n, m, p, N = self.n, self.m_in, self.p, self.N
        Vm = d.H_x
        nH = Vm.shape[0]
        self.p_x = cp.Parameter(n, name="x_k")
        self.p_th = cp.Parameter(p, name="theta_hat")
        self.p_vert = cp.Parameter((2 ** p, p), name="theta_vertices")
        self.p_uss = cp.Parameter(m, name="u_ss")
        self.p_ref = cp.Parameter(n, name="x_ref")  # the set-point (`set_reference`)
        xh, v, al = cp.Variable((N + 1, n)), cp.Variable((N, m)), cp.Variable((N + 1, nH))
        xr = self.p_ref
        nb = np.zeros(n) if self.problem.noise is None else np.asarray(self.problem.noise, float)
        cost, cs = self.cost_model(xh, v)  # x_hat under th_hat (the cost, or with min-max the drawn prediction)
        if self.cfg.cost == "minmax":
            cost, extra = self.minmax_cost(al, v)
            cs += extra
        cs.append(Vm @ self.p_x + np.abs(Vm) @ nb <= al[0])
        for l in range(N):
            cs.append(self.Hc @ al[l] + cons.G @ v[l] <= cons.f)
            for i in range(2 ** p):
                expr = self.H0 @ al[l] + Vm @ (mod.B0 @ v[l] + mod.E0) + d.w_tilde
                for r in range(p):
                    expr = expr + self.p_vert[i, r] * (self.Hr[r] @ al[l] + Vm @ (mod.B[r] @ v[l] + mod.E[r]))
                cs.append(expr <= al[l + 1])
        cs.append(al[N] <= d.a_f + Vm @ xr)
        self.ht = cp.Problem(cp.Minimize(cost), cs)
        if not self.ht.is_dpp():
            raise RuntimeError("flexible_tube: the QP is not DPP")
        self.v_xh, self.v_v, self.v_al = xh, v, al
        self.v_z = xh  # the plan drawn in the recording: the x_hat trajectory (FT has no tube centre)
        self.ht_size = (sum(x.size for x in self.ht.variables()), sum(c.size for c in cs))

    def minmax_cost(self, al, v):
        """Min-max (LP) cost of [2] (thesis eq. 2.24): the worst case over the tube of the
        piecewise-linear stage cost max{Q_pl (x - x_ref)} + max{R_pl (u - u_ss)} with Q_pl = [S_Q; -S_Q],
        S_Q = diag(sqrt(diag Q)) (so the stage cost is ||S_Q (x - x_ref)||_inf) and R_pl likewise from R, bounded by
        offline multipliers H_Q V = Q_pl, H_RK V = R_pl K (>= 0):
            t_l >= H_Q alpha_l - Q_pl x_ref,   r_l >= H_RK alpha_l + R_pl (v_l - u_ss),
            J = sum_l (t_l + r_l) + gamma t_N,   gamma = 1/(1 - lambda)
        (gamma is a PROPOSED terminal weight: the geometric tail of a lambda-contracting cost, no proof here).
        Returns (cost, constraints)."""
        import cvxpy as cp
        from ..core.design import constraint_multipliers
        d, xr, K, N = self.design, self.p_ref, self.K, self.N
        SQ = np.diag(np.sqrt(np.diag(self.Q)))
        SR = np.diag(np.sqrt(np.diag(self.R)))
        Qpl, Rpl = np.vstack([SQ, -SQ]), np.vstack([SR, -SR])
        HQ = constraint_multipliers(d.H_x, Qpl)
        HRK = constraint_multipliers(d.H_x, Rpl @ K)
        t, r = cp.Variable(N + 1), cp.Variable(N)
        cs = []
        for l in range(N + 1):
            cs.append(t[l] >= HQ @ al[l] - Qpl @ xr)
        for l in range(N):
            cs.append(r[l] >= HRK @ al[l] + Rpl @ (v[l] - self.p_uss))
        gamma = 1.0 / (1.0 - d.lam)
        return cp.sum(t[:N]) + cp.sum(r) + gamma * t[N], cs

    def tightest_tube(self, x, Z, V, lo, hi) -> np.ndarray:
        """A scalar size per step for the tables: the tube {V x <= alpha_l} of the plan fits in x_bar_l + s_l X0
        with s_l = max_i (alpha_l - V x_bar_l)_i around the nominal x_bar (comparable with the LC/HT sizes); the
        alphas are propagated tight with the multipliers at the vertices of Theta_k: the max-recursion of the condensed
        backend's rows (`_tube_data`, `core.condensed.max_affine_chain`), the same on every backend."""
        mod, Vm = self.problem.model, self.design.H_x
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        V = np.asarray(V, float).reshape(self.N, self.m_in)
        tb = 0.5 * (lo + hi)
        Hs, VB, ce = self._tube_data(lo, hi)
        xk = np.asarray(x, float)
        nb = np.zeros(self.n) if self.problem.noise is None else np.asarray(self.problem.noise, float)
        al, _ = max_affine_chain(Vm @ xk + np.abs(Vm) @ nb, Hs, np.einsum("ikm,lm->lik", VB, V) + ce[None])
        self._tube_centres = centres = simulate(mod.A_of(tb) + mod.B_of(tb) @ self.K, mod.B_of(tb), mod.E_of(tb),
                                                xk, V)
        return np.maximum(np.max(al - centres @ Vm.T, axis=1), 0.0)
