"""LC: lambda-contractive (fixed-shape) tube RAMPC of Köhler et al. (CDC 2019), the variant flown in the thesis
author's code (thesis sec. 2.6; cost: thesis eqs. 2.22-2.23; learning: eqs. 2.8-2.12, 2.20-2.21).

Parameter set: hypercube Theta_k = th_bar_k (+) eta_k B (thesis LP (2.12) on a hypercube, nested;
`uncertainty.shape=box` generalises it to a box th_bar_k (+) diag(eta_k) B with one width per parameter). Tube
X_{l|k} = x_bar_l (+) s_l X0, X0 = {x : H_x x <= 1} lambda-contractive over Theta_0. With u = K x + v:

    min  sum_{l<N} ||x_hat_l - x_ref||_Q^2 + ||K x_hat_l + v_l - u_ss(th_hat_k)||_R^2 + ||x_hat_N - x_ref||_P^2
    s.t. x_hat_0 = x_k,  x_hat_{l+1} = A(th_hat) x_hat_l + B(th_hat)(K x_hat_l + v_l) + E(th_hat)     (2.22-2.23)
         x_bar_0 = x_k,  x_bar_{l+1} = A(th_bar) x_bar_l + B(th_bar)(K x_bar_l + v_l) + E(th_bar)
         s_0 = 0,  s_l >= 0
         (F + G K) x_bar_l + G v_l + c s_l <= f                                          (tightening, c_r = h_X0)
         s_{l+1} >= rho_t s_l + w_bar + eta_k [H_x]_i D(x_bar_l, K x_bar_l + v_l) e_j    for all facets i, e_j in B
         H_x (x_bar_N - x_ref) + s_N 1 <= a_f                                             (terminal: tube in a_f X0)

Contraction factor: rho_t = min(lambda, rho(th_bar_k) + eta_k L_B) (both valid; `rho_mode` picks one or the min).
The regressor D contains the affine (gravity/hover) part, so the absolute thrust enters the tube growth (thesis
sec. 2.10, Fix 1: rigorous; docs/design-notes.md, "Model and coordinates"). The applied input is u_k = K x_k + v_0*.
Order at time k: update Theta and th_hat with the transition (x_{k-1}, u_{k-1}) -> x_k (the textbook order), then
solve.

The QP (`qp_form=condensed`, the default): both predictions are affine in V = (v_0..v_{N-1}), x_l = Phi_l x_k + c_l +
Gam_l V, and the tube sizes can be set to their smallest, sigma_0 = s_0, sigma_{l+1} = max(0, max_i rho_t sigma_l +
w_bar + eta_k [H_x]_i D(x_bar_l, .) e_j): every row is monotone in s (c >= 0, rho_t >= 0) and s has no cost. So the
QP is min_V 1/2 V' H(th_hat) V + g' V over rows that are convex and piecewise affine in V; they enter as exact
cutting planes (Kelley). The compiled kernel `core._condensed_c` solves it, `_solve_condensed` is its numpy
reference; `qp_form=sparse` keeps every variable above for PIQP (docs/kernels.md, "LC step").

`adapt=False` gives the robust (non-adaptive) tube MPC: Theta_k = Theta_0 and th_hat = th_bar_0 for ever.

Hover input (thesis sec. 2.10; docs/design-notes.md, "Hover input"): `hover_input=rigorous` (default, Fix 1) keeps
the absolute thrust in the regressor, so the uncertain hover thrust widens the tube by eta [H_x]_i B_j u_ss per
step. `hover_input=relinearised` is the flight code's heuristic (Fix 2): the tube regressor sees only the deviation
u - u_0 from the current hover estimate u_0 = u_ss(th_bar_k), i.e. D(x_bar, K x_bar + v - u_0); the residual
(th - th_bar) B_1 u_0 is in no set, so the tube guarantee is void (a named, reported reading, not a method).
"""

from __future__ import annotations

from typing import Literal

from ..core.schema import TubeDesignCfg

import functools
import time

import numpy as np

from ..core import kernels
from ..core.design import TubeDesign
from ..core.condensed import (WorkingSetQP, chain_offset, chain_powers, condensed_hessian, gamma_of, max_affine_chain,
                              simulate, toeplitz_mul, toeplitz_tmul)
from ..core.polytope import unit_cube_vertices
from ..core.qp import AffineQP, QPData, QPResult, SparseBuilder, memo_key
from ..uncertainty.point_estimate import LMSEstimator, lms_gain_bound
from ..uncertainty.set_membership import SetMembership, resolve_shape
from ..core.polytope import box_vertices
from ..core.contracts import BuildContext, ControllerSpec, ControlProblem, Decision, IterationTrace, StepInfo


_CONDENSED, _CONDENSED_WHY = kernels.load("rlc_cli.core._condensed_c")  # the compiled condensed QP (docs/kernels.md)


class LambdaTubeCfg(TubeDesignCfg):
    """The lambda-contractive tube's settings: the shared design settings plus its QP form and hover input."""

    name: Literal["lambda_tube"] = "lambda_tube"
    hover_input: Literal["rigorous", "relinearised"] = "rigorous"  # sec. 2.10: Fix 1 (default) | the code's Fix 2
    # the QP: sparse (x_hat, x_bar, v, s; PIQP) | condensed (V alone, the rows as exact cutting planes; the compiled
    # kernel, docs/kernels.md "LC step") | auto (condensed, on every plant: `auto_form`)
    qp_form: Literal["auto", "sparse", "condensed"] = "auto"


class LambdaTube:
    name = "lambda_tube"
    Config = LambdaTubeCfg
    # offline_design: the runner computes K, P, X0 (core.design) before building it
    spec = ControllerSpec(offers={"tube_rows", "qp_size", "fallback", "set_reference"}, offline_design="tube",
                          needs_affine_model=True)

    @classmethod
    def build(cls, problem: ControlProblem, cfg: LambdaTubeCfg, ctx: BuildContext):
        return cls(problem, cfg, ctx.design, ctx)

    def __init__(self, problem: ControlProblem, cfg: LambdaTubeCfg, design: TubeDesign, ctx: BuildContext):
        self.problem, self.cfg, self.design = problem, cfg, design
        self.x_ref = np.asarray(problem.x_ref, float).copy()  # the set-point (`set_reference`)
        m = problem.model
        unc = ctx.uncertainty  # the set-membership estimator's settings (uncertainty=set_membership)
        self.n, self.m_in, self.p, self.N = m.n, m.m, m.p, int(cfg.horizon)
        self.Q, self.R = ctx.Q, ctx.R
        self.K, self.Pf = design.K, design.P
        self.adapt = bool(cfg.adapt)
        self.sme = SetMembership(m, problem.W.H, problem.W.h, problem.theta_lo, problem.theta_hi,
                                 shape=resolve_shape(unc.shape, problem.theta_lo, problem.theta_hi),
                                 enabled=self.adapt, noise=problem.noise, on_breach=unc.on_breach,
                                 window=unc.breach_window)
        # measurement noise (thesis sec. 2.9): the tube starts around the measurement, x~ (+) N in s_0 X0
        nb = np.zeros(self.n) if problem.noise is None else np.asarray(problem.noise, float)
        self.s0 = float(np.max(np.abs(design.H_x) @ nb))
        xv = box_vertices(*problem.x_bounds)
        uv = box_vertices(*problem.u_bounds)
        self.sup_D2 = lms_gain_bound(m, xv, uv)
        mu = unc.lms.mu if unc.lms.mu is not None else 0.9 / self.sup_D2
        self.lms = LMSEstimator(m, self.sme.state.theta_bar, mu, self.sup_D2, policy=unc.lms.policy,
                                enabled=self.adapt)
        self.E_cube = unit_cube_vertices(self.p)
        self.n_H = design.H_x.shape[0]
        self.w = design.w_tilde if cfg.rowwise else np.full(self.n_H, design.w_bar)
        self.tube_rows = self._tube_rows()
        self._row_facet = np.array([r[0] for r in self.tube_rows])
        self._Cx = np.array([r[1] for r in self.tube_rows])  # (rows, p, n)
        self._Cv = np.array([r[2] for r in self.tube_rows])  # (rows, p, m)
        self._ce = np.array([r[3] for r in self.tube_rows])  # (rows, p)
        self._w_rows = self.w[self._row_facet]
        self._rho_cache: tuple[bytes, np.ndarray] | None = None  # (theta_bar and eta as bytes, rho_t) of `rho_t`
        self._tube_c: tuple | None = None  # (eta, the tube rows at eta) of `planned_tube`
        self._layout()
        form = cfg.qp_form
        self.qp_form = self.auto_form(self.n, self.m_in, self.N) if form == "auto" else form
        self._qp: AffineQP | None = None
        nz = problem.constraints.F.shape[0]
        if self.qp_form == "condensed":
            self._ws = WorkingSetQP(self.N * nz + self.n_H, tol=max(cfg.solver.eps, 1e-9), max_rounds=12)
        else:
            _ = self.qp  # built now (its setup evaluates the assembly at every parameter unit vector)
        self._H11, self._H12 = self.Q + self.K.T @ self.R @ self.K, self.K.T @ self.R  # stage cost in (x, v)
        self._FK = problem.constraints.F + problem.constraints.G @ self.K  # the constraints in (x, v)
        self._c = np.broadcast_to(np.asarray(design.c, float), (nz,))  # the tightening, c_r = h_X0(F_K r) >= 0
        self._sc = np.maximum(1.0, np.abs(problem.constraints.f))  # the condensed rows' scale: unit right-hand sides
        self._bar: tuple | None = None  # (key, family) of `_bar_family`
        self._hat: tuple | None = None  # (key, cost) of `_hat_cost`
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self._last_v: np.ndarray | None = None
        self._shift = 0

    @functools.cached_property
    def _kernel(self):
        """The compiled condensed QP of this controller (`core._condensed_c`, docs/kernels.md), chosen once; None
        (the numpy reference `_solve_condensed`) where it is not built, RLC_NO_KERNELS is set, or the model's
        A(theta), B(theta), E(theta) or u_ss are not AffineModel's own (the kernel computes them from the arrays)."""
        if _CONDENSED is None:
            kernels.notice(f"rlc: compiled kernels off ({_CONDENSED_WHY}); the condensed LC QP runs the numpy "
                           "reference (docs/kernels.md)")
            return None
        mod, d, cons = self.problem.model, self.design, self.problem.constraints
        if not kernels.own_affine(mod, "A_of", "B_of", "E_of", "steady_input") or np.any(self._c < 0):
            return None
        return _CONDENSED.LCCondensedKernel(
            mod.A0, mod.A, mod.B0, mod.B, mod.E0, mod.E, self.K, self.Q, self._H11, self._H12, self.R, self.Pf,
            self._FK, cons.G, cons.f, self._c, self._sc, self._Cx, self._Cv, self._ce, self._w_rows, self._row_facet,
            d.H_x, d.a_f, self.s0, self.N, self._ws.tol,
            layout=(self.o_th, self.o_tb, self.o_eta, self.o_rho, self.o_x, self.o_ref, self.o_uss, self.o_eu0))

    @classmethod
    def auto_form(cls, n: int, m: int, N: int) -> str:
        """`qp_form=auto`: the condensed form on every plant and horizon. Its QP over V alone, solved by the compiled
        kernel (docs/kernels.md, "LC step"), is much faster than sparse PIQP on every built-in plant (docs/
        performance.md, "LC step"); without the kernel its numpy reference is about as fast as PIQP on the 2-state
        loops and faster on the 12-state plant. The choice does not depend on the build (kernel and reference are
        the same QP, equal to 1e-12), so runs are reproducible across machines."""
        return "condensed"

    @property
    def qp(self) -> AffineQP:
        """The sparse QP (the `sparse` form; the reference the condensed form is tested against). For n >= 8 (the
        12-state quadrotor) PIQP gets the variables stage by stage and its multistage KKT solver, 1.75x faster there
        (3.2 vs 5.6 ms per solve); for small models the default factorisation is faster."""
        if self._qp is None:
            stage = self.n >= 8
            self._qp = AffineQP(self._assemble, self.n_params, eps=self.cfg.solver.eps,
                                max_iter=self.cfg.solver.max_iter, order=self.stage_order() if stage else None,
                                kkt="sparse_multistage" if stage else None,
                                memo=memo_key(type(self).__qualname__, self.cfg, self.problem, self.design, self.Q,
                                              self.R))
        return self._qp

    @property
    def qp_size(self) -> tuple[int, int]:
        """(variables, rows) of the QP the controller solves (condensed: V, and every row it may cut: the tightened
        constraints and the terminal facets, with the tube sizes eliminated)."""
        if self.qp_form == "condensed":
            return self.N * self.m_in, self._ws.n_rows
        return self.qp.size

    def _solve(self, prm: np.ndarray) -> tuple[QPResult, bool]:
        """(the QP's solution, whether its s block is the tightest tube of its plan). The condensed form: the
        compiled kernel, else (or where the kernel hands the step over) the numpy reference; where the reference's
        cuts do not close in `max_rounds`, the sparse QP (exact; built on first need)."""
        if self.qp_form != "condensed":
            return self.qp.solve(prm), False
        res = self._solve_kernel(prm) if self._kernel is not None else None
        if res is None:
            res = self._solve_condensed(prm)
        if res.status == "max_rounds":
            return self.qp.solve(prm), False
        return res, True

    def _solve_kernel(self, prm: np.ndarray) -> QPResult | None:
        """`_solve_condensed` by the compiled kernel (the same QP and optimum; tests/test_condensed_kernel.py), or
        None where it hands the step to the reference (an iteration or cut limit, a Hessian not positive definite:
        `_condensed_c.MAX_ITER`, `NOT_PD`)."""
        t0 = time.perf_counter()
        k = self._kernel
        st, z, obj = k.solve_packed(prm)
        if st == _CONDENSED.SOLVED:
            status = "solved"
        elif st == _CONDENSED.INFEASIBLE:
            status = "primal_infeasible"
        else:
            return None
        return QPResult(z=z, status=status, solved=z is not None, solve_ms=(time.perf_counter() - t0) * 1e3,
                        iterations=k.last_iterations, objective=obj)

    # ------------------------------------------------------------------ tube rows
    def _tube_rows(self) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """(facet i, c_x (p x n), c_v (p x m), c_e (p)) per facet and vertex e of B, with
        [H_x]_i D(x, K x + v) diag(eta) e = sum_j eta_j (c_x[j] x + c_v[j] v + c_e[j])   (eta: the box widths).

        With scalar rho and w (the default), rows whose stacked coefficients are parallel are merged: B is symmetric,
        so they come in +- pairs and max(|a c . z|, |c . z|) = |c . z| for |a| <= 1; only the longest of each
        direction is kept (exact for every eta, e.g. 2 rows instead of 2 n_H when theta enters the thrust only)."""
        mod, d, K = self.problem.model, self.design, self.K
        rows = []
        for i in range(self.n_H):
            Hi = d.H_x[i]
            for e in self.E_cube:
                cx = np.array([e[j] * Hi @ (mod.A[j] + mod.B[j] @ K) for j in range(self.p)]).reshape(self.p, self.n)
                cv = np.array([e[j] * Hi @ mod.B[j] for j in range(self.p)]).reshape(self.p, self.m_in)
                ce = np.array([e[j] * Hi @ mod.E[j] for j in range(self.p)], float)
                rows.append((i, cx, cv, ce))
        if self.cfg.rowwise:
            return rows
        kept: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        dirs: list[np.ndarray] = []
        stack = lambda r: np.concatenate([r[1].ravel(), r[2].ravel(), r[3]])  # noqa: E731
        for row in sorted(rows, key=lambda r: -np.linalg.norm(stack(r))):
            vec = stack(row)
            nrm = np.linalg.norm(vec)
            if nrm < 1e-14:
                continue
            u = vec / nrm
            if any(abs(abs(float(u @ dvec)) - 1.0) < 1e-12 for dvec in dirs):
                continue
            dirs.append(u)
            kept.append(row)
            kept.append((row[0], -row[1], -row[2], -row[3]))
        return kept

    def planned_tube(self, z, rho, eta, eu0=None) -> np.ndarray:
        """The tightest tube of a planned (x_bar, v): s_0 = s0, s_{l+1} = max_rows rho_i s_l + w_i + c(eta).(x,v,1)
        (minus c_v(eta) u_0 with the relinearised hover input, eu0 = eta (x) u_0)."""
        XB = z[self.i_xb:self.i_v].reshape(self.N + 1, self.n)[:-1]
        V = z[self.i_v:self.i_s].reshape(self.N, self.m_in)
        eta = np.broadcast_to(np.asarray(eta, float), (self.p,))
        key = eta.tobytes()
        if self._tube_c is None or self._tube_c[0] != key:  # the rows at eta, kept while the set is unchanged
            self._tube_c = (key, *(np.einsum("j,rj...->r...", eta, M) for M in (self._Cx, self._Cv, self._ce)))
        _, Cx, Cv, ce = self._tube_c
        base = self._w_rows + XB @ Cx.T + V @ Cv.T + ce  # (N, rows)
        if eu0 is not None:
            base = base - np.einsum("rjk,jk->r", self._Cv, np.asarray(eu0, float).reshape(self.p, self.m_in))
        rr = rho[self._row_facet]
        s = np.zeros(self.N + 1)
        s[0] = self.s0
        if np.all(rr == rr[0]):  # scalar contraction: s_{l+1} = rho s_l + max_rows base
            peak, r0, acc = base.max(axis=1).tolist(), float(rr[0]), self.s0
            for l in range(self.N):
                acc = r0 * acc + peak[l]
                s[l + 1] = acc
            return s
        for l in range(self.N):
            s[l + 1] = np.max(rr * s[l] + base[l])
        return s

    # ------------------------------------------------------------------ layout
    def _layout(self) -> None:
        n, m, N = self.n, self.m_in, self.N
        self.i_xh = 0
        self.i_xb = n * (N + 1)
        self.i_v = 2 * n * (N + 1)
        self.i_s = self.i_v + m * N
        self.n_var = self.i_s + N + 1
        p, nH = self.p, self.n_H
        # params = [th_hat (p), th_bar (p), eta (p: box widths), rho (n_H), x_k (n), x_ref (n), u_ss_hat (m),
        #           eta (x) u_0 (p m: zero unless the hover input is relinearised)]
        self.o_th, self.o_tb, self.o_eta = 0, p, 2 * p
        self.o_rho = 3 * p
        self.o_x = self.o_rho + nH
        self.o_ref = self.o_x + n
        self.o_uss = self.o_ref + n
        self.o_eu0 = self.o_uss + m
        self.n_params = self.o_eu0 + p * m

    def stage_order(self) -> np.ndarray:
        """The variables stage by stage: (x_hat_l, x_bar_l, v_l, s_l) for l = 0..N (no v_N)."""
        n, m, N = self.n, self.m_in, self.N
        out = []
        for l in range(N + 1):
            out += list(range(self.xh(l), self.xh(l) + n)) + list(range(self.xb(l), self.xb(l) + n))
            if l < N:
                out += list(range(self.v(l), self.v(l) + m))
            out.append(self.s(l))
        return np.array(out)

    def xh(self, l):
        return self.i_xh + l * self.n

    def xb(self, l):
        return self.i_xb + l * self.n

    def v(self, l):
        return self.i_v + l * self.m_in

    def s(self, l):
        return self.i_s + l

    def pack(self, theta_hat, theta_bar, eta, rho, x, x_ref, uss) -> np.ndarray:
        """The QP's parameter vector (`unpack`'s layout); a scalar eta or rho stands for every entry."""
        prm = np.empty(self.n_params)
        prm[self.o_th:self.o_tb] = theta_hat
        prm[self.o_tb:self.o_eta] = theta_bar
        prm[self.o_eta:self.o_rho] = eta
        prm[self.o_rho:self.o_x] = rho
        prm[self.o_x:self.o_ref] = x
        prm[self.o_ref:self.o_uss] = x_ref
        prm[self.o_uss:self.o_eu0] = uss
        if self.cfg.hover_input == "relinearised":
            u0 = self._steady_input(np.atleast_1d(np.asarray(theta_bar, float)), x_ref)
            prm[self.o_eu0:] = np.outer(prm[self.o_eta:self.o_rho], u0).ravel()
        else:
            prm[self.o_eu0:] = 0.0
        return prm

    def unpack(self, prm: np.ndarray) -> tuple[np.ndarray, ...]:
        """The inverse of `pack`: (theta_hat, theta_bar, eta, rho, x_k, x_ref, u_ss_hat, eta (x) u_0 as p x m)."""
        n, m, p, nH = self.n, self.m_in, self.p, self.n_H
        return (prm[self.o_th:self.o_th + p], prm[self.o_tb:self.o_tb + p], prm[self.o_eta:self.o_eta + p],
                prm[self.o_rho:self.o_rho + nH], prm[self.o_x:self.o_x + n], prm[self.o_ref:self.o_ref + n],
                prm[self.o_uss:self.o_uss + m], prm[self.o_eu0:self.o_eu0 + p * m].reshape(p, m))

    # ------------------------------------------------------------------ QP assembly (run once per parameter basis)
    def _assemble(self, prm: np.ndarray) -> QPData:
        n, m, N, nH = self.n, self.m_in, self.N, self.n_H
        mod, cons, d = self.problem.model, self.problem.constraints, self.design
        K, Q, R, Pf = self.K, self.Q, self.R, self.Pf
        th_hat, th_bar, eta, rho, xk, xr, uss, eu0 = self.unpack(prm)
        nv = self.n_var
        # cost
        Pm = SparseBuilder((nv, nv))
        q = np.zeros(nv)
        H11, H12, H22 = Q + K.T @ R @ K, K.T @ R, R
        for l in range(N):
            a, b = slice(self.xh(l), self.xh(l) + n), slice(self.v(l), self.v(l) + m)
            Pm[a, a] = 2 * H11
            Pm[a, b] = 2 * H12
            Pm[b, a] = 2 * H12.T
            Pm[b, b] = 2 * H22
            q[a] += -2 * Q @ xr - 2 * K.T @ R @ uss
            q[b] += -2 * R @ uss
        a = slice(self.xh(N), self.xh(N) + n)
        Pm[a, a] = 2 * Pf
        q[a] += -2 * Pf @ xr
        # equalities
        rows = 2 * n + 1 + 2 * n * N
        Aeq = SparseBuilder((rows, nv))
        beq = np.zeros(rows)
        r = 0
        Aeq[r:r + n, self.xh(0):self.xh(0) + n] = np.eye(n); beq[r:r + n] = xk; r += n
        Aeq[r:r + n, self.xb(0):self.xb(0) + n] = np.eye(n); beq[r:r + n] = xk; r += n
        Aeq[r, self.s(0)] = 1.0; beq[r] = self.s0; r += 1
        for th, start in ((th_hat, self.xh), (th_bar, self.xb)):
            Acl = mod.A_of(th) + mod.B_of(th) @ K
            Bt = mod.B_of(th)
            Et = mod.E_of(th)
            for l in range(N):
                Aeq[r:r + n, start(l + 1):start(l + 1) + n] = np.eye(n)
                Aeq[r:r + n, start(l):start(l) + n] = -Acl
                Aeq[r:r + n, self.v(l):self.v(l) + m] = -Bt
                beq[r:r + n] = Et
                r += n
        # inequalities
        nz = cons.F.shape[0]
        rows = N * nz + N * len(self.tube_rows) + nH
        Gm = SparseBuilder((rows, nv))
        h = np.zeros(rows)
        r = 0
        FK = cons.F + cons.G @ K
        for l in range(N):
            Gm[r:r + nz, self.xb(l):self.xb(l) + n] = FK
            Gm[r:r + nz, self.v(l):self.v(l) + m] = cons.G
            Gm[r:r + nz, self.s(l)] = d.c.reshape(-1, 1)
            h[r:r + nz] = cons.f
            r += nz
        for l in range(N):
            for (i, cx, cv, ce) in self.tube_rows:
                Gm[r, self.s(l)] = rho[i]
                Gm[r, self.s(l + 1)] = -1.0
                Gm[r, self.xb(l):self.xb(l) + n] = eta @ cx
                Gm[r, self.v(l):self.v(l) + m] = eta @ cv
                h[r] = -self.w[i] - eta @ ce + float(np.sum(cv * eu0))  # eu0 = 0: the rigorous absolute thrust
                r += 1
        Gm[r:r + nH, self.xb(N):self.xb(N) + n] = d.H_x
        Gm[r:r + nH, self.s(N)] = np.ones((nH, 1))
        h[r:r + nH] = d.a_f + d.H_x @ xr
        x_l = np.full(nv, -np.inf)
        x_u = np.full(nv, np.inf)
        x_l[self.i_s:] = 0.0
        return QPData(P=Pm.tocsc(), q=q, A=Aeq.tocsc(), b=beq, G=Gm.tocsc(), h_u=h, x_l=x_l, x_u=x_u)

    # ------------------------------------------------------------------ condensed form (auto: the 12-state plant)
    def _bar_family(self, th_bar, eta, rho, eu0):
        """The theta_bar prediction x_bar_l = Pw_l x_k + cb_l + Gam_l V and the tube rows at (eta, rho, eta (x) u_0):
        (Pw, Gam (N+1, n, N m), cb, ex, ev, base, rr) with the tube row r at stage l reading
        rr_r s_l + ex_r x_bar_l + ev_r v_l - base_r. Built when the set changes and reused on the other steps."""
        key = np.concatenate([th_bar, eta, rho, eu0.ravel()]).tobytes()
        if self._bar is not None and self._bar[0] == key:
            return self._bar[1]
        N, n, K, mod = self.N, self.n, self.K, self.problem.model
        Bb = mod.B_of(th_bar)
        Pw, Pz = chain_powers(mod.A_of(th_bar) + Bb @ K, Bb, N)
        ex = np.einsum("j,rjn->rn", eta, self._Cx)
        ev = np.einsum("j,rjm->rm", eta, self._Cv)
        base = -self._w_rows - self._ce @ eta + np.einsum("rjk,jk->r", self._Cv, eu0)
        out = (Pw, gamma_of(Pz), chain_offset(Pw, mod.E_of(th_bar), np.zeros(n)), ex, ev, base, rho[self._row_facet])
        self._bar = (key, out)
        return out

    def _sigma(self, T, rr) -> tuple[np.ndarray, np.ndarray]:
        """The tightest tube sizes for the tube rows' values T (N, rows) at a plan: sigma_0 = s0, sigma_{l+1} =
        max(0, max_r rr_r sigma_l + T_lr) (`core.condensed.max_affine_chain`, the bound s >= 0 as its first piece),
        and the piece of each stage (the row, -1 for the bound)."""
        Hs = np.concatenate([[0.0], rr])[:, None, None]
        C = np.concatenate([np.zeros((self.N, 1)), T], axis=1)[:, :, None]
        sig, arg = max_affine_chain(np.array([self.s0]), Hs, C)
        return sig[:, 0], arg[:, 0] - 1

    def _cut_rows(self, fam, xk, xr):
        """`WorkingSetQP.solve_cuts`'s `evaluate` for the condensed QP over V: with the tube sizes at their smallest
        (`_sigma`: every row is monotone in s, c >= 0, rho >= 0, and s has no cost), the rows (F_K x_bar_l + G v_l +
        c sigma_l - f) / max(1, |f|) (l < N) and H_x (x_bar_N - x_ref) + sigma_N - a_f are convex and piecewise
        affine in V; a row's cut at V* is its affine piece there, with d sigma_l / dV by the pieces' chain
        J_{l+1} = rr J_l + ex Gam_l + ev E_l (J = 0 after the bound s >= 0)."""
        Pw, Gb, cb, ex, ev, base, rr = fam
        N, m, nV = self.N, self.m_in, self.N * self.m_in
        cons, d, FK, c, sc = self.problem.constraints, self.design, self._FK, self._c, self._sc
        nzN = N * FK.shape[0]
        a0 = Pw @ xk + cb  # x_bar at V = 0

        def evaluate(y):
            V = y.reshape(N, m)
            Xb = a0 + Gb @ y
            sig, arg = self._sigma(Xb[:N] @ ex.T + V @ ev.T - base, rr)
            phi = np.concatenate([((Xb[:N] @ FK.T + V @ cons.G.T + sig[:N, None] * c - cons.f) / sc).ravel(),
                                  d.H_x @ (Xb[N] - xr) + sig[N] - d.a_f])

            def cuts(idx):
                idx = np.asarray(idx, int)
                J = np.zeros((N + 1, nV))
                for l in range(N):
                    r = arg[l]
                    if r >= 0:
                        J[l + 1] = rr[r] * J[l] + ex[r] @ Gb[l]
                        J[l + 1, l * m:(l + 1) * m] += ev[r]
                A = np.empty((len(idx), nV))
                for k, j in enumerate(idx):
                    if j < nzN:
                        l, r = divmod(int(j), FK.shape[0])
                        a = FK[r] @ Gb[l] + c[r] * J[l]
                        a[l * m:(l + 1) * m] += cons.G[r]
                        A[k] = a / sc[r]
                    else:
                        A[k] = d.H_x[j - nzN] @ Gb[N] + J[N]
                return A, A @ y - phi[idx]
            return phi, cuts
        return evaluate

    def _hat_cost(self, th_hat):
        """The theta_hat prediction's powers (`core.condensed.chain_powers`), the Cholesky factor U (upper, H_VV =
        U'U) of the cost's Hessian over V by the structured condensing (`condensed_hessian`), and the scale of the
        s block (the regulariser): cached by theta_hat."""
        key = np.asarray(th_hat, float).tobytes()
        if self._hat is not None and self._hat[0] == key:
            return self._hat[1]
        from scipy.linalg.lapack import dpotrf
        m, N, K, mod = self.m_in, self.N, self.K, self.problem.model
        Bh = mod.B_of(th_hat)
        Acl = mod.A_of(th_hat) + Bh @ K
        Pw, Pz = chain_powers(Acl, Bh, N)
        Hq = condensed_hessian(Pw, Pz, self._H11, self._H12, self.R, self.Pf)  # upper triangle, Fortran order
        reg = 1e-8 * max(float(np.trace(Hq)) / (N * m), 1e-12)  # s has no cost; DAQP needs H > 0
        U, info = dpotrf(2 * Hq, lower=0, overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"condensed Hessian not positive definite (dpotrf info {info})")
        out = (Pw, Pz, (Acl, Bh, mod.E_of(th_hat)), U, np.full(N, np.sqrt(2 * reg)))
        self._hat = (key, out)
        return out

    def _hat_gradient(self, Pw, Pz, Eh, xk, xr, uss) -> tuple[np.ndarray, float, np.ndarray]:
        """(g, const, a) of the theta_hat cost over V (thesis eqs. 2.22-2.23 condensed): cost = 1/2 V'(2 Hq)V + g'V +
        const - (the squares of x_ref and u_ss, dropped as by the sparse QP), with the prediction at V = 0
        a_l = A_cl^l x_k + sum A_cl^j E (`_hat_cost`'s powers): g = sum_l Gam_l' c_l + 2 H12' a_l + q_v."""
        N, Q, R, Pf = self.N, self.Q, self.R, self.Pf
        H11, H12 = self._H11, self._H12
        qx, qv, qN = -2 * Q @ xr - 2 * H12 @ uss, -2 * R @ uss, -2 * Pf @ xr
        ah = chain_offset(Pw, Eh, xk)
        C = np.empty_like(ah)
        C[:N] = 2 * ah[:N] @ H11 + qx
        C[N] = 2 * Pf @ ah[N] + qN
        g = toeplitz_tmul(Pz, C).ravel() + 2 * (ah[:N] @ H12).ravel() + np.tile(qv, N)
        A0 = ah[:N]
        const = float(np.sum((A0 @ H11) * A0) + A0.sum(0) @ qx + ah[N] @ Pf @ ah[N] + qN @ ah[N])
        return g, const, ah

    def _solve_condensed(self, prm: np.ndarray) -> QPResult:
        """The QP of `_assemble` with x_hat, x_bar eliminated (x_l = a_l + Gam_l V) and the tube sizes at their
        smallest (`_cut_rows`): over V alone, the theta_hat cost's Hessian by its Cholesky factor (`_hat_cost`, cached
        by theta_hat), the rows as exact cutting planes (`core.condensed.WorkingSetQP.solve_cuts`, DAQP). The same
        optimum V as the sparse QP (its s may be any feasible one; here s is the tightest). The numpy reference of
        the compiled kernel (`core._condensed_c`, docs/kernels.md). Returns the solution in the sparse layout
        (x_hat, x_bar, v, s), so the rest of the step is the same for both forms."""
        t0 = time.perf_counter()
        m, N = self.m_in, self.N
        th_hat, th_bar, eta, rho, xk, xr, uss, eu0 = self.unpack(prm)
        fam = self._bar_family(th_bar, eta, rho, eu0)
        Pw, Pz, (Ah, Bh, Eh), U, _ = self._hat_cost(th_hat)
        g, const, ah = self._hat_gradient(Pw, Pz, Eh, xk, xr, uss)
        res = self._ws.solve_cuts(U, g, self._cut_rows(fam, xk, xr))
        z, obj = None, np.nan
        if res.solved:
            y = res.z
            V = y.reshape(N, m)
            # x_hat: one product and a skewed sum for small (N, n), the recursion (a Python loop) for large
            Xh = ah + toeplitz_mul(Pz, V) if (N + 1) * N * self.n <= 50_000 else simulate(Ah, Bh, Eh, xk, V)
            Pw_b, Gb, cb, ex, ev, base, rr = fam
            Xb = Pw_b @ xk + cb + Gb @ y
            sig, _ = self._sigma(Xb[:N] @ ex.T + V @ ev.T - base, rr)
            z = np.concatenate([Xh.ravel(), Xb.ravel(), y, sig])
            uv = U @ y
            obj = float(0.5 * uv @ uv + g @ y) + const
        ms = (time.perf_counter() - t0) * 1e3  # condensing and row generation included
        return QPResult(z=z, status=res.status, solved=res.solved, solve_ms=ms, iterations=res.iterations,
                        objective=obj)

    # ------------------------------------------------------------------ online
    def rho_t(self, theta_bar, eta) -> np.ndarray:
        """The contraction rates at (theta_bar, eta), cached by their bytes while they are unchanged."""
        eta = np.asarray(eta, float)
        if eta.shape != (self.p,):
            eta = np.broadcast_to(eta, (self.p,))
        key = np.asarray(theta_bar, float).tobytes() + eta.tobytes()
        c = self._rho_cache
        if c is not None and c[0] == key:
            return c[1]
        val = self._rho_t(theta_bar, float(np.max(eta)))  # a box of widths eta lies in the cube of width max(eta)
        self._rho_cache = (key, val)
        return val

    def _rho_t(self, theta_bar, eta) -> np.ndarray:
        d = self.design
        lam = d.lam_rows if self.cfg.rowwise else np.full(self.n_H, d.lam)
        mode = self.cfg.rho_mode
        if mode == "lambda" or d.vertices.size == 0:
            return lam
        LB = d.L_B_rows if self.cfg.rowwise else np.full(self.n_H, d.L_B)
        rk = d.rho_kohler(self.problem.model, theta_bar)
        rk = rk if self.cfg.rowwise else np.full(self.n_H, rk.max())
        kohler = rk + eta * LB
        return kohler if mode == "kohler" else np.minimum(lam, kohler)

    def set_reference(self, x_ref) -> None:
        """Contract `ReferenceTracking`: the set-point of the next solves. It is a parameter of the QP (the cost's
        linear term and the terminal set x_ref + a_f X0 in h), so nothing is rebuilt; a target not reachable at
        once leaves the QP infeasible and the no-solution path (`fallback_input`: the shifted plan) flies."""
        self.x_ref = np.asarray(x_ref, float).copy()

    def params_for(self, x, theta_hat, theta_bar, eta) -> np.ndarray:
        xr = self.x_ref
        return self.pack(theta_hat, theta_bar, eta, self.rho_t(theta_bar, eta), x, xr,
                         self._steady_input(theta_hat, xr))

    def _steady_input(self, th, xr) -> np.ndarray:
        """`AffineModel.steady_input` at th: the condensed kernel's (the same formula in C; None where B(th) is rank
        deficient), else the model's own."""
        k = self._kernel if self.qp_form == "condensed" else None
        if k is not None:
            u = k.steady_input(np.ascontiguousarray(th, float), xr)
            if u is not None:
                return u
        return self.problem.model.steady_input(th, xr)

    def reset(self, x0, iteration: int) -> None:
        if iteration == 0 or not self.cfg.carry_over:
            self.sme.reset()
            self.lms.reset()
        self._prev = None
        self._last_v = None

    def learn(self, x):
        """Update Theta_k and th_hat with the transition (x_{k-1}, u_{k-1}) -> x_k; (sme_ok, set state, th_hat)."""
        sme_ok = True
        if self._prev is not None and self.adapt:
            xp, up = self._prev
            sme_ok = self.sme.update(xp, up, x)
            st = self.sme.state
            self.lms.update(xp, up, x, st.lo, st.hi)
        return sme_ok, self.sme.state, self.point_estimate(self.sme.state)

    def point_estimate(self, st) -> np.ndarray:
        """th_hat_k, the point the cost is evaluated at: the LMS estimate (2.20) projected onto Theta_k (`st`, the
        set-membership state). A method that keeps the tube and changes only the estimate overrides this one hook
        (docs/extending.md 0.1)."""
        return self.lms.theta_hat

    def fallback_input(self, x, st) -> np.ndarray:
        """No solution: the previous plan shifted (the proof's candidate), else K (x - x_ref) + u_ss(th_bar)."""
        self._shift += 1
        if self._last_v is not None and self._shift < self.N:
            u = self.K @ x + self._last_v[self._shift]
        else:
            u = self.K @ (x - self.x_ref) + self.problem.model.steady_input(st.theta_bar, self.x_ref)
        return np.clip(u, *self.problem.u_bounds)  # what is sent is what acts: learning sees the applied input

    def fallback(self, k: int, x) -> Decision:
        """Contract `Fallback` (the step raised): the no-solution input of `fallback_input` at the current set."""
        x = np.asarray(x, float)
        st = self.sme.state
        u = self.fallback_input(x, st)
        self._prev = (x.copy(), np.asarray(u, float).copy())
        return Decision(u=np.asarray(u, float), info=StepInfo(
            theta_hat=np.asarray(self.point_estimate(st), float).copy(), theta_lo=st.lo.copy(),
            theta_hi=st.hi.copy(), tube_s=np.full(self.N + 1, np.nan), x_pred=np.full((self.N + 1, self.n), np.nan)))

    def step(self, k: int, x) -> Decision:
        x = np.asarray(x, float)
        sme_ok, st, th_hat = self.learn(x)
        eta = st.hi - st.lo  # box widths (all equal to eta_k for the hypercube)
        prm = self.params_for(x, th_hat, st.theta_bar, eta)
        res, tight = self._solve(prm)
        info = StepInfo(solved=res.solved, status=res.status, solve_ms=res.solve_ms, iterations=res.iterations,
                        objective=res.objective, theta_hat=th_hat.copy(), theta_lo=st.lo.copy(), theta_hi=st.hi.copy(),
                        sme_infeasible=not sme_ok,
                        sme_reinflated=bool(self.sme.last_reinflated and self._prev is not None),
                        rho_t=float(prm[self.o_rho:self.o_x].max()))
        if res.solved:
            z = res.z
            V = z[self.i_v:self.i_s].reshape(self.N, self.m_in)
            u = self.K @ x + V[0]
            self._last_v, self._shift = V, 0
            info.tube_s = z[self.i_s:] if tight else self.planned_tube(
                z, prm[self.o_rho:self.o_rho + self.n_H], eta, prm[self.o_eu0:self.o_eu0 + self.p * self.m_in])
            info.x_pred = z[self.i_xb:self.i_v].reshape(self.N + 1, self.n)
        else:
            info.fallback = True
            u = self.fallback_input(x, st)
            info.tube_s = np.full(self.N + 1, np.nan)
            info.x_pred = np.full((self.N + 1, self.n), np.nan)
        self._prev = (x.copy(), np.asarray(u, float).copy())
        return Decision(u=np.asarray(u, float), info=info)

    def end_iteration(self, trace: IterationTrace) -> None:  # RAMPC learns within the iteration
        return None

    # ------------------------------------------------------------------ test oracle (independent cvxpy model)
    def cvxpy_oracle(self, x, theta_hat, theta_bar, eta):
        """The same QP written in cvxpy modelling terms (independent of `_assemble`); returns (problem, vars)."""
        import cvxpy as cp
        mod, cons, d, N, n, m = self.problem.model, self.problem.constraints, self.design, self.N, self.n, self.m_in
        xr = self.x_ref
        K = self.K
        uss = mod.steady_input(theta_hat, xr)
        rho = self.rho_t(theta_bar, eta)
        xh, xb = cp.Variable((N + 1, n)), cp.Variable((N + 1, n))
        v, s = cp.Variable((N, m)), cp.Variable(N + 1)
        Lq, Lr, Lp = (np.linalg.cholesky(M).T for M in (self.Q, self.R, self.Pf))
        cost = 0
        cons_ = [xh[0] == x, xb[0] == x, s[0] == self.s0, s >= 0]
        for l in range(N):
            u_hat = K @ xh[l] + v[l]
            cost += cp.sum_squares(Lq @ (xh[l] - xr)) + cp.sum_squares(Lr @ (u_hat - uss))
            cons_.append(xh[l + 1] == mod.A_of(theta_hat) @ xh[l] + mod.B_of(theta_hat) @ u_hat + mod.E_of(theta_hat))
            u_bar = K @ xb[l] + v[l]
            cons_.append(xb[l + 1] == mod.A_of(theta_bar) @ xb[l] + mod.B_of(theta_bar) @ u_bar + mod.E_of(theta_bar))
            cons_.append(cons.F @ xb[l] + cons.G @ u_bar + d.c * s[l] <= cons.f)
            etav = np.broadcast_to(np.asarray(eta, float), (self.p,))
            for e in self.E_cube:
                De = sum(etav[j] * e[j] * (mod.A[j] @ xb[l] + mod.B[j] @ u_bar + mod.E[j]) for j in range(self.p))
                cons_.append(s[l + 1] >= cp.multiply(rho, s[l]) + self.w + d.H_x @ De)
        cost += cp.sum_squares(Lp @ (xh[N] - xr))
        cons_.append(d.H_x @ (xb[N] - xr) + s[N] <= d.a_f)
        return cp.Problem(cp.Minimize(cost), cons_), {"xh": xh, "xb": xb, "v": v, "s": s}
