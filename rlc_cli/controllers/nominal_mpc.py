"""Nominal (certainty-equivalence) MPC on the affine model with a fixed parameter, no tube, no learning.

    min  sum_{l<N} ||x_l - x_ref||_Q^2 + ||u_l - u_ss(th)||_R^2 + ||x_N - x_ref||_P^2
    s.t. x_0 = x_k,  x_{l+1} = A(th) x_l + B(th) u_l + E(th),  F x_l + G u_l <= f  (l = 0..N-1, state rows from l=1),
         F x_N <= f  (state-only rows)

P solves the DARE of (A(th), B(th), Q, R). th is the prior centre, an explicit `theta`, or, with `oracle=true`,
the true initial parameter (the "perfect model knowledge" reference the comparison tables divide by). Assembled by
hand for PIQP (the same `AffineQP` route as the tube methods), so it is also the benchmark baseline.
"""

from __future__ import annotations

from typing import Literal, Optional


from ..core.schema import (MPCBase)

import numpy as np

from ..core.qp import AffineQP, QPData, SparseBuilder, memo_key
from ..core.contracts import BuildContext, ControllerSpec, ControlProblem, Decision, IterationTrace, StepInfo


class NominalMPCCfg(MPCBase):
    name: Literal["nominal_mpc"]
    theta: Optional[list[float]] = None  # None: the prior centre
    oracle: bool = False  # true: the true initial parameter ("perfect model knowledge" reference)


class NominalMPC:
    name = "nominal_mpc"
    Config = NominalMPCCfg
    # needs_affine_model: x+ = A(th) x + B(th) u + E(th), refused on control-affine plants
    spec = ControllerSpec(offers={"set_reference", "qp_size", "check_run", "preflight"}, needs_affine_model=True)

    @classmethod
    def check_run(cls, cfg: NominalMPCCfg, run, p: int | None) -> None:
        """controller.theta, if given, has one entry per parameter."""
        if cfg.theta is not None and p is not None and len(cfg.theta) != p:
            raise ValueError(f"controller.theta: must have one entry per parameter ({p})")

    @classmethod
    def preflight(cls, problem: ControlProblem, cfg: NominalMPCCfg, ctx: BuildContext) -> None:
        """The DARE at the model's theta (`terminal_gain`), the part of the build that can fail on a model; the QP
        is assembled once, by the job."""
        try:
            cls.terminal_gain(problem, cls.model_theta(problem, cfg, ctx), ctx.Q, ctx.R)
        except (np.linalg.LinAlgError, ValueError) as e:
            raise ValueError(f"{e}; is (A, B) stabilisable at the nominal theta?") from None

    @staticmethod
    def model_theta(problem: ControlProblem, cfg: NominalMPCCfg, ctx: BuildContext) -> np.ndarray:
        """theta: the truth at t = 0 for the oracle reference, else the configured theta, else the prior's centre."""
        if cfg.oracle:
            return np.asarray(ctx.truth(0.0), float)
        if cfg.theta is not None:
            return np.asarray(cfg.theta, float)
        return 0.5 * (problem.theta_lo + problem.theta_hi)

    @staticmethod
    def terminal_gain(problem: ControlProblem, theta, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P_f, K): the DARE's solution at theta and its LQR gain u = K x. The part of the build that can fail on a
        model ((A, B) not stabilisable); the preflight calls it alone, without assembling the QP."""
        from scipy.linalg import solve_discrete_are
        mod = problem.model
        A, B = mod.A_of(theta), mod.B_of(theta)
        Pf = solve_discrete_are(A, B, Q, R)
        return Pf, -np.linalg.solve(R + B.T @ Pf @ B, B.T @ Pf @ A)

    @classmethod
    def build(cls, problem: ControlProblem, cfg: NominalMPCCfg, ctx: BuildContext):
        return cls(problem, cfg, cls.model_theta(problem, cfg, ctx), ctx.Q, ctx.R)

    def __init__(self, problem: ControlProblem, cfg: NominalMPCCfg, theta, Q: np.ndarray, R: np.ndarray):
        self.problem, self.cfg = problem, cfg
        mod = problem.model
        self.theta = np.asarray(theta, float)
        self.n, self.m_in, self.N = mod.n, mod.m, int(cfg.horizon)
        self.Q, self.R = Q, R
        self.Pf, self.K = self.terminal_gain(problem, self.theta, Q, R)
        self.n_var = self.n * (self.N + 1) + self.m_in * self.N
        self.n_params = 2 * self.n + self.m_in  # x_k, x_ref, u_ss
        # the matrices are those of the nominal model: x_k, x_ref and u_ss enter the vectors only
        self.qp = AffineQP(self._assemble, self.n_params, eps=cfg.solver.eps, max_iter=cfg.solver.max_iter,
                           matrix_params=(), memo=memo_key(type(self).__qualname__, cfg, problem, self.theta, Q, R))
        self.x_ref = np.asarray(problem.x_ref, float).copy()
        self.uss = mod.steady_input(self.theta, self.x_ref)

    @property
    def qp_size(self) -> tuple[int, int]:
        """Contract `QPSized`: (variables, rows) of the QP solved every step."""
        return self.qp.size

    def set_reference(self, x_ref) -> None:
        """Contract `ReferenceTracking`: x_ref and u_ss(th, x_ref) are parameters of the QP, nothing is rebuilt."""
        self.x_ref = np.asarray(x_ref, float).copy()
        self.uss = self.problem.model.steady_input(self.theta, self.x_ref)

    def x(self, l):
        return l * self.n

    def u(self, l):
        return self.n * (self.N + 1) + l * self.m_in

    def _assemble(self, prm) -> QPData:
        n, m, N = self.n, self.m_in, self.N
        mod, cons = self.problem.model, self.problem.constraints
        xk, xr, uss = prm[:n], prm[n:2 * n], prm[2 * n:]
        nv = self.n_var
        Pm = SparseBuilder((nv, nv))
        q = np.zeros(nv)
        for l in range(N):
            a, b = slice(self.x(l), self.x(l) + n), slice(self.u(l), self.u(l) + m)
            Pm[a, a] = 2 * self.Q
            Pm[b, b] = 2 * self.R
            q[a] = -2 * self.Q @ xr
            q[b] = -2 * self.R @ uss
        a = slice(self.x(N), self.x(N) + n)
        Pm[a, a] = 2 * self.Pf
        q[a] = -2 * self.Pf @ xr
        A, B, E = mod.A_of(self.theta), mod.B_of(self.theta), mod.E_of(self.theta)
        Aeq = SparseBuilder((n * (N + 1), nv))
        beq = np.zeros(n * (N + 1))
        Aeq[0:n, 0:n] = np.eye(n)
        beq[0:n] = xk
        for l in range(N):
            r = n * (l + 1)
            Aeq[r:r + n, self.x(l + 1):self.x(l + 1) + n] = np.eye(n)
            Aeq[r:r + n, self.x(l):self.x(l) + n] = -A
            Aeq[r:r + n, self.u(l):self.u(l) + m] = -B
            beq[r:r + n] = E
        # F x_l + G u_l <= f per stage: at l = 0 only the rows with an input (x_0 is given), at l = N only those
        # without (no u_N); one dense block per stage, stored by its nonzeros
        has_u = np.any(cons.G != 0, axis=1)
        sels = [has_u if l == 0 else (~has_u if l == N else np.ones_like(has_u)) for l in range(N + 1)]
        Gm = SparseBuilder((int(sum(int(s_.sum()) for s_ in sels)), nv))
        rows_h, r0 = [], 0
        for l, sel in enumerate(sels):
            block = np.zeros((int(sel.sum()), nv))
            if l > 0:
                block[:, self.x(l):self.x(l) + n] = cons.F[sel]
            if l < N:
                block[:, self.u(l):self.u(l) + m] = cons.G[sel]
            Gm.rows(r0, block)
            r0 += block.shape[0]
            rows_h.append(cons.f[sel] - (cons.F[sel] @ xk if l == 0 else 0.0))
        return QPData(P=Pm.tocsc(), q=q, A=Aeq.tocsc(), b=beq, G=Gm.tocsc(), h_u=np.concatenate(rows_h),
                      x_l=np.full(nv, -np.inf), x_u=np.full(nv, np.inf))

    def reset(self, x0, iteration: int) -> None:
        return None

    def step(self, k: int, x) -> Decision:
        x = np.asarray(x, float)
        prm = np.concatenate([x, self.x_ref, self.uss])
        res = self.qp.solve(prm)
        info = StepInfo(solved=res.solved, status=res.status, solve_ms=res.solve_ms, iterations=res.iterations,
                        objective=res.objective, theta_hat=self.theta.copy(), theta_lo=self.problem.theta_lo.copy(),
                        theta_hi=self.problem.theta_hi.copy(), fallback=not res.solved)
        if res.solved:
            u = res.z[self.u(0):self.u(0) + self.m_in]
            info.x_pred = res.z[:self.n * (self.N + 1)].reshape(self.N + 1, self.n)
        else:
            u = np.clip(self.K @ (x - self.x_ref) + self.uss, *self.problem.u_bounds)
            info.x_pred = np.full((self.N + 1, self.n), np.nan)
        return Decision(u=np.asarray(u, float), info=info)

    def end_iteration(self, trace: IterationTrace) -> None:
        return None
