"""The shrinking-horizon robust problem R(Theta^j, x_t, x^b, u^b, t) of the dissertation's (4.18), as a CasADi NLP.

With y = (phi, phi_dot, p_dot) (the metric's states), N = n_t - 1 - t remaining inputs (the index fix of
docs/design-notes.md, "Dissertation ch. 4"), nominal y_bar, tube s and, on a prefix k <= K, the benchmark tube q:

    min   sum_{k=0}^{N-1} -dt p_dot_bar_k  +  |y_bar_N|^2 + s_N^2 tr(P^{-1}) / (n_y + 2)        (normalised)
    s.t.  y_bar_{k+1} = f(y_bar_k, u_bar_k) + G(y_bar_k) c^j(p_dot_bar_k),   y_bar_0 = y_t            (4.18b)
          s_{k+1} = rho_tot s_k + z^j(p_dot_bar_k) ||G(y_bar_k)||_P + w_d,     s_0 = 0                (4.18c-e)
          |u_bar_k| + h_u s_k <= u_max                          (h_u: the input headroom; 0 = H2, kappa_max = H1)
          k = 1..N, stage k on the s-tube (k > K):  |y_bar_k,i| + c_i s_k <= b_i                       (4.18g)
                    stage k on the q-tube (k <= K):  |x^b_{t+k,i}| + c_i q_k <= b_i                      (4.18h)
          q_{k+1} = rho_q q_k + rho_s s_k + rho_u du_k + 2 w_d',  du_k >= +-(u_bar_k - u^b_{t+k}),
          q_0 = ||x^b_t - x_t||_P                                                                       (4.14)

rho_tot = rho + L^j + rho_x^j (the contraction, the Lipschitz constant of w_tilde along the feedback, 3.6.6, and
the G dc^j/dp_dot term, 3.6.7). c^j, z^j are piecewise linear on uniformly spaced knots whose values are
parameters: one NLP per horizon length, built once (lazily) and re-solved with new parameters (the sets change
between iterations, the state every step). The selector is a parameter (sigma_k = 1: s-tube, 0: q-tube) so the
prefix search re-solves the same NLP. Numerics only: arrays in, arrays out.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NLPConstants:
    P: np.ndarray  # (3, 3) metric on y
    c: np.ndarray  # (3,) tightening c_i = sqrt((P^{-1})_ii)
    b: np.ndarray  # (3,) region bounds |y_i| <= b_i the tube must stay in
    u_max: float
    w_d: float  # M_d sqrt(lambda_max(P))
    knot_lo: float
    knot_hi: float
    n_knots: int
    q_prefix_max: int = 0  # stages k = 1..q_prefix_max may use the q-tube (0: no q-tube)
    terminal_trace: float = 0.0  # tr(P^{-1}) / (n_y + 2)
    tol: float = 1e-7
    max_iter: int = 500


class ShrinkingTubeNLP:
    """One IPOPT problem per horizon N (cached); `solve` returns a plan dict. `terms(phi, phi_dot, p_dot, u, sin,
    cos) -> (F, G)`: the model's x+ = x + F + G theta term by term (4-tuples over x = (phi, phi_dot, p, p_dot)) in the
    array library of `sin`/`cos`, here CasADi's (the problem's model: `problem.model.terms`)."""

    def __init__(self, k: NLPConstants, terms, expand: bool = True, interp: str = "hat"):
        self.k = k
        self.terms = terms
        self._solvers: dict[int, object] = {}
        self.build_s = 0.0
        self.expand = expand
        self.interp = interp

    # ------------------------------------------------------------------------------------------ build
    def _stage(self):
        """One SX stage (y, u, s, c-knots, z-knots, rho) -> (y+, s+, l), mapped over the horizon."""
        import casadi as ca
        kc = self.k
        nk = kc.n_knots
        h = (kc.knot_hi - kc.knot_lo) / (nk - 1)
        knots = np.linspace(kc.knot_lo, kc.knot_hi, nk)
        if self.interp == "lookup":  # CasADi's parametric linear interpolant (MX): O(log n) per evaluation
            X = ca.MX
            lut = ca.interpolant("pwl", "linear", [knots], 1)
        else:  # the hat basis in SX (expands, but O(n_knots) per evaluation)
            X = ca.SX
        y, u, s = X.sym("y", 3), X.sym("u"), X.sym("s")
        cK, zK, rho = X.sym("cK", nk), X.sym("zK", nk), X.sym("rho")
        vv = ca.fmin(ca.fmax(y[2], kc.knot_lo), kc.knot_hi)
        if self.interp == "lookup":
            cen, rad = lut(vv, cK), lut(vv, zK)
        else:
            hat = ca.fmax(0, 1 - ca.fabs(vv - ca.DM(knots)) / h)  # the piecewise-linear basis at p_dot
            cen, rad = ca.dot(cK, hat), ca.dot(zK, hat)
        F, Gv = self.terms(y[0], y[1], y[2], u, ca.sin, ca.cos)
        Gy = ca.vertcat(Gv[0], Gv[1], Gv[3])  # G on y (p's row dropped)
        nG = ca.sqrt(ca.mtimes([Gy.T, ca.DM(kc.P), Gy]) + 1e-12)
        y_next = y + ca.vertcat(F[0], F[1], F[3]) + Gy * cen
        s_next = rho * s + rad * nG + kc.w_d
        return ca.Function("stage", [y, u, s, cK, zK, rho], [y_next, s_next, -0.04 * y[2]])

    def _build(self, N: int):
        import casadi as ca
        kc = self.k
        nk = kc.n_knots
        Kq = min(kc.q_prefix_max, N)
        if not hasattr(self, "_stage_fn"):
            self._stage_fn = self._stage()
        U = ca.MX.sym("u", 1, N)
        Y = ca.MX.sym("y", 3, N)  # y_1 .. y_N
        S = ca.MX.sym("s", 1, N)  # s_1 .. s_N
        DU = ca.MX.sym("du", 1, Kq)
        E = ca.MX.sym("e", 1, N)  # state-constraint slack of stage k (fixed to 0 unless a soft re-solve)
        w_soft = ca.MX.sym("w_soft")
        y0 = ca.MX.sym("y0", 3)
        cK, zK = ca.MX.sym("cK", nk), ca.MX.sym("zK", nk)
        rho, hu = ca.MX.sym("rho"), ca.MX.sym("hu")
        sig = ca.MX.sym("sig", 1, N)  # 1: s-tube at stage k = 1..N, 0: q-tube
        xb = ca.MX.sym("xb", 3, N)  # benchmark y^b_{t+1..t+N}
        ub = ca.MX.sym("ub", 1, N)  # benchmark u^b_{t..t+N-1}
        q0 = ca.MX.sym("q0")
        qc = ca.MX.sym("qc", 4)  # rho_q, rho_s, rho_u, 2 w_d'
        Yc = ca.horzcat(y0, Y[:, :N - 1])
        Sc = ca.horzcat(ca.MX(1, 1), S[:, :N - 1])
        Yn, Sn, L = self._stage_fn.map(N)(Yc, U, Sc, cK, zK, rho)
        big = 1e3
        g = [ca.vec(Y - Yn), ca.vec(S - Sn)]
        lbg = [np.zeros(4 * N)]
        ubg = [np.zeros(4 * N)]
        # input with headroom (s_0 = 0: the applied input meets |u| <= u_max exactly)
        g += [ca.vec(U + hu * Sc), ca.vec(-U + hu * Sc)]
        lbg += [np.full(2 * N, -np.inf)]
        ubg += [np.full(2 * N, kc.u_max)]
        relax = big * (1 - sig)
        for i in range(3):  # stage k = 1..N on the s-tube (relaxed by big where sigma = 0)
            g += [ca.vec(Y[i, :] + kc.c[i] * S - relax - E), ca.vec(-Y[i, :] + kc.c[i] * S - relax - E)]
            lbg += [np.full(2 * N, -np.inf)]
            ubg += [np.full(2 * N, kc.b[i])]
        qk = q0
        for k in range(Kq):  # the q recursion, |u - u^b| <= du, and the q-tube at stage k + 1 (relaxed where sigma = 1)
            g += [DU[k] - (U[k] - ub[k]), DU[k] + (U[k] - ub[k])]
            lbg += [np.zeros(2)]
            ubg += [np.full(2, np.inf)]
            qk = qc[0] * qk + qc[1] * Sc[k] + qc[2] * DU[k] + qc[3]
            for i in range(3):
                g += [ca.fabs(xb[i, k]) + kc.c[i] * qk - big * sig[k]]
                lbg += [np.full(1, -np.inf)]
                ubg += [np.full(1, kc.b[i])]
        cost = ca.sum2(L) + ca.sumsqr(Y[:, N - 1]) + kc.terminal_trace * S[N - 1] ** 2 + w_soft * ca.sum2(E)
        w = ca.vertcat(ca.vec(U), ca.vec(Y), ca.vec(S), ca.vec(DU), ca.vec(E))
        p = ca.vertcat(y0, cK, zK, rho, hu, ca.vec(sig), ca.vec(xb), ca.vec(ub), q0, qc, w_soft)
        nlp = {"x": w, "p": p, "f": cost, "g": ca.vertcat(*g)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": kc.tol, "expand": self.expand,
                "ipopt.max_iter": kc.max_iter, "ipopt.sb": "yes", "ipopt.mu_strategy": "adaptive"}
        solver = ca.nlpsol(f"R{N}", "ipopt", nlp, opts)
        return solver, np.concatenate(lbg), np.concatenate(ubg), Kq

    def solver(self, N: int):
        if N not in self._solvers:
            t0 = time.perf_counter()
            self._solvers[N] = self._build(N)
            self.build_s += time.perf_counter() - t0
        return self._solvers[N]

    # ------------------------------------------------------------------------------------------ solve
    def solve(self, N: int, y0, cK, zK, rho_tot: float, headroom: float, guess_u, guess_y, guess_s,
              sigma=None, xb=None, ub=None, q0: float = 0.0, qc=(0.0, 0.0, 0.0, 0.0), soft: float = 0.0) -> dict:
        """Solve R with horizon N from y0. guess_*: (N,), (N, 3), (N,) initial guesses (y_1..y_N, s_1..s_N).

        soft > 0: the phase-1 re-solve (docs/design-notes.md, "The fallback chain"): the tightened state
        constraints get one slack e_k >= 0 per stage with the L1 penalty soft * sum e_k (the least-violating
        plan); the inputs and the untightened region |y_bar_k| <= b stay hard, so the slack only eats the tube
        margin."""
        solver, lbg, ubg, Kq = self.solver(N)
        sigma = np.ones(N) if sigma is None else np.asarray(sigma, float)
        xb = np.zeros((N, 3)) if xb is None else np.asarray(xb, float)
        ub = np.zeros(N) if ub is None else np.asarray(ub, float)
        p = np.concatenate([np.asarray(y0, float), cK, zK, [rho_tot, headroom], sigma, xb.reshape(-1), ub, [q0],
                            np.asarray(qc, float), [soft]])
        du0 = np.abs(np.asarray(guess_u, float)[:Kq] - ub[:Kq])
        x0 = np.concatenate([guess_u, np.asarray(guess_y, float).reshape(-1), guess_s, du0, np.zeros(N)])
        # the nominal y_1..y_N stays in the region |y_i| <= b_i as hard bounds: redundant for the hard problem
        # (c_i s_k >= 0), and in the soft re-solve the slack can drop the tube margin but never the bound itself
        yb = np.tile(np.asarray(self.k.b, float), N)
        lbx = np.concatenate([np.full(N, -np.inf), -yb, np.full(N + Kq, -np.inf), np.zeros(N)])
        ubx = np.concatenate([np.full(N, np.inf), yb, np.full(N + Kq, np.inf), np.full(N, np.inf if soft > 0 else 0.0)])
        t0 = time.perf_counter()
        sol = solver(x0=x0, p=p, lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx)
        ms = 1e3 * (time.perf_counter() - t0)
        st = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        u, Y, S = w[:N], w[N:4 * N].reshape(N, 3), w[4 * N:5 * N]
        slack = float(np.max(w[5 * N + Kq:], initial=0.0))
        gval = np.asarray(sol["g"]).ravel()
        viol = float(max(np.max(gval - ubg), np.max(lbg - gval), 0.0))
        ok = bool(st["success"]) and viol <= 1e-6
        return {"ok": ok, "status": str(st["return_status"]), "iterations": int(st.get("iter_count", 0)),
                "u": u, "y": np.vstack([np.asarray(y0, float)[None, :], Y]), "s": np.concatenate([[0.0], S]),
                "objective": float(sol["f"]), "ms": ms, "max_violation": viol, "slack": slack}
