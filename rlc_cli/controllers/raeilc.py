"""RAEILC: robust adaptive economic ILC (dissertation ch. 4, Algorithm 4), and its offline design.

Per iteration j (Algorithm 4, in the calibrated reading of docs/design-notes.md, "Dissertation ch. 4"):

1. rho^j, L^j from the learned set function Theta^j(p_dot) = B(c^j, z^j):
       L^j = z^j_max L_G + c_pdot g_P max_seg(|dz^j/dp_dot| max|p_dot|),
       rho_x^j = c_pdot g_P p_dot_max max|dc^j/dp_dot|,
   and the tube contracts at rho_tot = rho + L^j + rho_x^j (must stay < 1: logged);
2. for t = 0 .. n_t - 2: solve R(Theta^j, x_t, x^b, u^b, t) (4.18, `shrinking_tube_nlp.py`), apply u_t = u_bar*_{0|t};
   the q-tube (4.14) on a prefix k <= K (the q-prefix search): K searched in {K_prev - 2, .., K_prev + 2} only when a
   state constraint of the s-tube plan is active on the prefix (otherwise no prefix can change the local optimum);
3. adaptive update with (x^j, u^j) -> Theta^{j+1} (sec. 4.4, `uncertainty/partitioned.py`);
4. benchmark update: J_new = J^int*(Theta^{j+1}, (x^j, u^j)), J_old = J^int*(Theta^{j+1}, (x^b, u^b)) at t = 0;
   adopt (x^j, u^j) if R with it is feasible and J_new + gamma ||u^j - u^b|| <= J_old.

Every step first solves from the proof's candidate (4.20) relative to the last successful plan, rolled out on the
nominal model; a failure is re-solved from the plain shift of that plan (and cold if `cold_retry`); then
(`soft_fallback` > 0) the phase-1 re-solve of the fallback chain: the tightened state constraints softened
with an L1 penalty (the inputs and the untightened region stay hard), whose least-violating plan's first input is
applied and counted as a fallback; if that fails too the candidate input of the last successful plan made at t_s,
sat(u_bar*_{t-t_s|t_s} + K (y_t - y_bar*_{t-t_s|t_s})), is applied (saturating the high-gain candidate
alone lets the pendulum fall). Every failure and fallback is counted.

The comparator (`adaptive_mpc_shrinking.py`) is this class with one partition, no q-tube and no benchmark.

Readings exposed as settings (same section): `input_headroom` (100 calibrated; 0 = H2, untightened;
"literal" = kappa_max s_k, H1), `uncertainty.interpolation` (regularised | printed), `lmi_region`, `q_constants`
(corrected P-norm forms | literal sigma_max(P) M_d and Euclidean G_max).
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import Field

from ..core.schema import (Model, PosFloat)

import time
from dataclasses import dataclass

import numpy as np

from ..core import incremental
from ..uncertainty.partitioned import PartitionedSet, approximation_error
from ..core.contracts import ControllerSpec, ControlProblem, Decision, IterationTrace, ReducedControlAffine, StepInfo
from .shrinking_tube_nlp import NLPConstants, ShrinkingTubeNLP


@dataclass(frozen=True)
class TubeConstants:
    """The offline design and every constant the tubes use (docs/design-notes.md, "The LMI design")."""

    design: incremental.IncrementalDesign
    bounds: np.ndarray  # the region |y_i| <= b_i (the LMI's validity region the tube must stay in)
    w_d: float  # M_d sqrt(lambda_max(P))
    g_P: float  # max ||G(y)||_P / |p_dot| over the region
    L_G: float  # sup of the P^{-1}-weighted gradient norm of ||G(y)||_P
    L_f_x: float  # open-loop Lipschitz constants in the P metric (q-tube, 4.14)
    L_f_u: float
    L_G_x: float
    G_max_P: float
    G_max_2: float

    def to_json(self) -> dict:
        return {**self.design.to_json(), "bounds": self.bounds.tolist(), "w_d": self.w_d, "g_P": self.g_P,
                "L_G": self.L_G, "L_f_x": self.L_f_x, "L_f_u": self.L_f_u, "L_G_x": self.L_G_x,
                "G_max_P": self.G_max_P, "G_max_2": self.G_max_2}


def _sqrtm(P):
    w, V = np.linalg.eigh(P)
    return V @ np.diag(np.sqrt(w)) @ V.T, V @ np.diag(1 / np.sqrt(w)) @ V.T


def _g_dir(model, phi):
    """G on y divided by p_dot (G is linear in p_dot): the model's G at p_dot = 1."""
    return model.reduced_G(np.array([phi, 0.0, 1.0]))


def tube_constants(rho: float, region, p_dot_max: float, u_max: float, noise: float, input_weight: float = 0.0,
                   theta_range=(0.01, 1.99), *, model) -> TubeConstants:
    """The LMI design on the region |phi| <= region[0], |phi_dot| <= region[1], |p_dot| <= p_dot_max (108-point
    grid of docs/design-notes.md, ch. 4, verified on a 9x9x9x3x3 grid) and the numerical tube constants. `model`: the
    problem's model (`reduced_jacobians`, `reduced_G`, `g_norm_bound` on y = (phi, phi_dot, p_dot))."""
    b = np.array([region[0], region[1], p_dot_max], float)
    jac = lambda phi, dphi, dp, u, th: model.reduced_jacobians([phi, dphi, dp], u, th)  # noqa: E731
    pts = incremental.grid([[-b[0], 0, b[0]], [-b[1], 0, b[1]], [-b[2], 0, b[2]], [-u_max, u_max], theta_range])
    ver = incremental.grid([np.linspace(-b[0], b[0], 9), np.linspace(-b[1], b[1], 9), np.linspace(-b[2], b[2], 9),
                            [-u_max, 0, u_max], [theta_range[0], 0.5 * sum(theta_range), theta_range[1]]])
    d = incremental.design(jac, pts, ver, rho, b, input_weight)
    P, Pi = d.P, np.linalg.inv(d.P)
    Ph, Pmh = _sqrtm(P)
    phis = np.linspace(-b[0], b[0], 301)
    gp = np.array([np.sqrt(_g_dir(model, f) @ P @ _g_dir(model, f)) for f in phis])
    g_P = float(gp.max())
    # gradient of ||G(y)||_P = |p_dot| gp(phi) w.r.t. y: (|p_dot| gp'(phi), 0, gp(phi)), worst at |p_dot| = max
    dgp = np.gradient(gp, phis)
    L_G = float(np.max(np.sqrt(Pi[0, 0] * (b[2] * dgp) ** 2 + 2 * Pi[0, 2] * b[2] * np.abs(dgp) * gp
                               + Pi[2, 2] * gp ** 2)))
    L_f_x = L_f_u = L_G_x = 0.0
    for phi, dphi, dp, u in incremental.grid([np.linspace(-b[0], b[0], 5), np.linspace(-b[1], b[1], 5),
                                              np.linspace(-b[2], b[2], 5), [-u_max, 0, u_max]]):
        A0, B0 = model.reduced_jacobians([phi, dphi, dp], u, 0.0)
        A1, _ = model.reduced_jacobians([phi, dphi, dp], u, 1.0)
        L_f_x = max(L_f_x, float(np.linalg.norm(Ph @ A0 @ Pmh, 2)))
        L_f_u = max(L_f_u, float(np.sqrt(B0[:, 0] @ P @ B0[:, 0])))
        L_G_x = max(L_G_x, float(np.linalg.norm(Ph @ (A1 - A0) @ Pmh, 2)))
    G_max_2 = float(model.g_norm_bound(p_dot_max))
    return TubeConstants(design=d, bounds=b, w_d=float(noise * np.sqrt(d.lam_max)), g_P=g_P, L_G=L_G, L_f_x=L_f_x,
                         L_f_u=L_f_u, L_G_x=L_G_x, G_max_P=g_P * p_dot_max, G_max_2=G_max_2)


class NLPSolverCfg(Model):
    tol: Annotated[float, Field(gt=0, lt=1e-2)] = 1e-7
    max_iter: Annotated[int, Field(ge=10)] = 100
    interp: Literal["lookup", "hat"] = "lookup"  # CasADi parametric interpolant (MX) | hat basis (SX, expanded)


class RAEILCCfg(Model):
    """Ch. 4 Algorithm 4 (raeilc) and the single-partition comparator (adaptive_mpc_shrinking),
    rlc_cli/controllers/raeilc.py; the defaults are the calibrated configuration (docs/design-notes.md, ch. 4)."""

    name: Literal["raeilc"] = "raeilc"
    description: str = ""
    rho: Annotated[float, Field(gt=0, lt=1)] = 0.9  # the LMI contraction of ||.||_P on (phi, phi_dot, p_dot)
    lmi_region: tuple[PosFloat, PosFloat] = (0.15, 0.5)  # |phi|, |phi_dot| of the design region (calibrated)
    lmi_input_weight: Annotated[float, Field(ge=0)] = 0.0  # weight of c_u^2 = K P^-1 K' in the LMI objective
    input_headroom: Union[Annotated[float, Field(ge=0)], Literal["literal"]] = 100.0  # |u_k| + h s_k <= u_max
    q_tube: bool = True
    q_prefix_max: Annotated[int, Field(ge=0, le=50)] = 5
    q_constants: Literal["corrected", "literal"] = "corrected"
    benchmark_gamma: Annotated[float, Field(ge=0)] = 1e-3
    soft_fallback: Annotated[float, Field(ge=0)] = 1e3  # L1 weight of the phase-1 re-solve (0: none)
    cold_retry: bool = False  # re-solve a failed step from a cold start before the phase-1 re-solve
    solver: NLPSolverCfg = NLPSolverCfg()


class RAEILC:
    """Algorithm 4 behind the Controller protocol (see the module docstring)."""

    name = "raeilc"
    Config = RAEILCCfg
    spec = ControllerSpec(offers={"extra_columns", "iteration_info", "iteration_arrays", "iteration_visuals",
                                  "design_info"}, pairs_with=("cart_pendulum", "partitioned"), reset="reset",
                          reset_reason="restarts every iteration from x_0")
    extra_columns = {"rho_tot": "/tube/rho_tot", "attempts": "/solver/attempts", "q_prefix": "/tube/q_prefix",
                     "tube_ratio": "/tube/ratio", "s1": "/tube/s1"}

    @classmethod
    def build(cls, problem: ControlProblem, cfg, ctx) -> RAEILC:
        """The LMI design and tube constants (`tube_constants`) on the problem's region (p_dot_max the state bound of
        p_dot, u_max the input bound, M_d the noise radius the problem names) with the problem's model, L_theta =
        `uncertainty.L_theta` or else the model's, the estimator settings of the partitioned uncertainty config, one
        iteration = `runner.steps` inputs; `design_info` is the offline design."""
        if not isinstance(problem.model, ReducedControlAffine):
            raise ValueError(f"{cls.name}: the problem's model must be a ReducedControlAffine (core.contracts), "
                             f"got {type(problem.model).__name__}")
        u = ctx.uncertainty
        p_dot_max = float(problem.x_bounds[1][problem.model.state_names.index("p_dot")])
        consts = tube_constants(cfg.rho, cfg.lmi_region, p_dot_max, float(problem.u_bounds[1][0]),
                                float(problem.economic["noise_radius"]), cfg.lmi_input_weight, model=problem.model)
        L_theta = u.L_theta if u.L_theta is not None else problem.model.L_theta
        ctl = cls(problem, cfg, u, consts, ctx.steps, L_theta)
        ctl.design_info = {**consts.to_json(), "L_theta": L_theta, "input_headroom": ctl.headroom}
        return ctl

    def __init__(self, problem: ControlProblem, cfg, unc, consts: TubeConstants, steps: int, L_theta: float,
                 single_partition: bool = False):
        """`unc`: the partitioned estimator's settings (n_cells, K_omega, beta, interpolation, centre_mode,
        propagate); the noise bound M_d and the prior ball B(centre, radius) are the problem's (`economic`)."""
        self.problem, self.cfg, self.unc, self.k = problem, cfg, unc, consts
        self.model = problem.model
        self._red = list(self.model.reduced)  # y = x[reduced] = (phi, phi_dot, p_dot)
        eco = problem.economic
        self.noise, self.centre0, self.radius0 = eco["noise_radius"], eco["prior_centre"], eco["prior_radius"]
        self.steps = steps
        self.single = single_partition
        self.q_tube = bool(cfg.q_tube) and not single_partition
        self.L_theta = L_theta
        p_max = float(problem.x_bounds[1][3])
        self.p_dot_max = p_max
        edges = np.array([-p_max, p_max]) if single_partition else np.linspace(-p_max, p_max, unc.n_cells + 1)
        M_w = approximation_error(edges, L_theta, self.model.g_norm_bound)
        self.sets = PartitionedSet(edges=edges, axis=3, centre0=self.centre0, radius0=self.radius0, L_theta=L_theta,
                                   K_omega=unc.K_omega, beta=unc.beta, noise=self.noise, M_w=M_w,
                                   interpolation=unc.interpolation, centre_mode=unc.centre_mode,
                                   propagate=unc.propagate and not single_partition)
        d = consts.design
        self.K = d.K.reshape(1, 3)
        self.headroom = float(d.kappa_max) if cfg.input_headroom == "literal" else float(cfg.input_headroom)
        Pi = np.linalg.inv(d.P)
        nk = len(self.sets.knot_v)
        self.nlp = ShrinkingTubeNLP(NLPConstants(
            P=d.P, c=d.c, b=consts.bounds, u_max=float(problem.u_bounds[1][0]), w_d=consts.w_d,
            knot_lo=float(self.sets.knot_v[0]), knot_hi=float(self.sets.knot_v[-1]), n_knots=nk,
            q_prefix_max=int(cfg.q_prefix_max) if self.q_tube else 0, terminal_trace=float(np.trace(Pi)) / 5.0,
            tol=cfg.solver.tol, max_iter=cfg.solver.max_iter), self.model.terms, interp=cfg.solver.interp,
            expand=cfg.solver.interp == "hat")
        self.Ph = _sqrtm(d.P)[0]
        self.u_max = float(problem.u_bounds[1][0])
        n_t = steps + 1
        self.xb, self.ub = np.zeros((n_t, 4)), np.zeros(steps)  # set from x_0 by reset(x_0, 0)
        self.iteration = 0
        self._new_iteration_constants()
        self._first_plan = None  # the t = 0 plan of the previous iteration (warm start)
        self._reset_counters()

    def _initial_benchmark(self, x0, n_t: int):
        """(x^b0, u^b0): the closed loop of u = K y from x_0 on the nominal model without noise (a choice: the
        text gives no initial benchmark; from x_0 = 0 this is rest)."""
        xb = np.zeros((n_t, 4))
        ub = np.zeros(n_t - 1)
        xb[0] = x0
        for t in range(n_t - 1):
            ub[t] = float(np.clip(self.K[0] @ xb[t, self._red], -self.u_max, self.u_max))
            xb[t + 1] = self.model.step(xb[t], [ub[t]], self.centre0)
        return xb, ub

    def reset_benchmark(self, x0) -> None:
        self.xb, self.ub = self._initial_benchmark(np.asarray(x0, float), self.steps + 1)

    # ------------------------------------------------------------------------------------------ per iteration
    def _new_iteration_constants(self) -> None:
        s, k, d = self.sets, self.k, self.k.design
        c_pd = float(d.c[2])
        dc, _ = s.knot_slopes()
        self.L_j = float(np.max(s.knot_z)) * k.L_G + c_pd * k.g_P * s.weighted_z_slope()
        self.rho_x = c_pd * k.g_P * self.p_dot_max * dc
        self.rho_tot = d.rho_verified + self.L_j + self.rho_x
        th_max = s.theta_max()
        G_max = k.G_max_2 if self.cfg.q_constants == "literal" else k.G_max_P
        L_th_x = self.L_theta * c_pd
        lam = d.lam_max
        w_dq = self.noise * (lam if self.cfg.q_constants == "literal" else np.sqrt(lam))
        self.qc = np.array([k.L_f_x + k.L_G_x * th_max + L_th_x * G_max, d.kappa_max * k.L_f_u, k.L_f_u, 2 * w_dq])

    def _reset_counters(self) -> None:
        self.n_failed = 0
        self.n_fallback = 0
        self.n_recovered = 0
        self.n_q_solves = 0
        self.n_q_selected = 0
        self.n_soft = 0
        self.max_slack = 0.0
        self.solve_ms: list[float] = []
        self.max_tube_ratio = 0.0

    def reset(self, x0, iteration: int) -> None:
        if iteration == 0:
            self.reset_benchmark(x0)
        self.iteration = iteration
        self._plan = None  # (t_s, u, y, s) of the last successful solve
        self._K_prev = 0
        self._reset_counters()

    # ------------------------------------------------------------------------------------------ nominal roll-outs
    def _rollout(self, y0, u_ref, y_ref=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nominal model from y0 under u_k = u_ref_k + K (y_k - y_ref_k) (y_ref None: open loop), saturated."""
        N = len(u_ref)
        y = np.zeros((N + 1, 3))
        s = np.zeros(N + 1)
        u = np.zeros(N)
        y[0] = y0
        for k in range(N):
            fb = 0.0 if y_ref is None else float(self.K[0] @ (y[k] - y_ref[k]))
            u[k] = float(np.clip(u_ref[k] + fb, -self.u_max, self.u_max))
            c, z = self.sets.ball(y[k, 2])
            y[k + 1] = self.model.reduced_step(y[k], [u[k]], float(c))
            g = _g_dir(self.model, y[k, 0]) * y[k, 2]
            s[k + 1] = self.rho_tot * s[k] + float(z) * float(np.sqrt(g @ self.k.design.P @ g)) + self.k.w_d
            if not np.all(np.isfinite(y[k + 1])) or abs(y[k + 1, 0]) > 3.0:
                y[k + 1:] = y[k]
                s[k + 1:] = s[k]
                break
        return u, y, s

    def _candidate(self, t: int, y, N: int):
        """The proof's candidate (4.20) relative to the last successful plan (made at t_s <= t - 1), rolled out."""
        if self._plan is not None and len(self._plan[1]) - (t - self._plan[0]) == N:
            ts, pu, py, _ = self._plan
            j = t - ts
            return self._rollout(y, pu[j:], py[j:-1])
        if t == 0 and self._first_plan is not None and len(self._first_plan[0]) == N:
            pu, py, _ = self._first_plan
            return self._rollout(y, pu, py[:-1])
        return self._rollout(y, np.zeros(N), np.zeros((N, 3)))

    def _shift(self, t: int, y, N: int):
        """The last successful plan shifted to time t without feedback (multiple shooting does not need a guess
        consistent with the dynamics), or a cold roll-out if there is none."""
        if self._plan is not None and len(self._plan[1]) - (t - self._plan[0]) == N:
            ts, pu, py, ps = self._plan
            j = t - ts
            return pu[j:], np.vstack([y[None, :], py[j + 1:]]), np.concatenate([[0.0], ps[j + 1:]])
        return self._rollout(y, np.zeros(N), np.zeros((N, 3)))

    def _guesses(self, t: int, y, N: int):
        """(kind, guess, soft) in the order tried: the candidate (4.20) and the plain shift (hard), optionally a
        cold start, then the phase-1 soft-constrained re-solve from the shift (a fallback: its plan may violate
        the tightened state constraints)."""
        yield "candidate", self._candidate(t, y, N), 0.0
        shift = self._shift(t, y, N)
        yield "shift", shift, 0.0
        if self.cfg.cold_retry:
            yield "cold", self._rollout(y, np.zeros(N), np.zeros((N, 3))), 0.0
        if self.cfg.soft_fallback > 0:
            yield "soft", shift, float(self.cfg.soft_fallback)

    # ------------------------------------------------------------------------------------------ the step
    def _solve_R(self, t: int, y, N: int, xb, ub, x_now4, guess, soft: float = 0.0) -> dict:
        gu, gy, gs = guess
        s = self.sets
        r = self.nlp.solve(N, y, s.knot_c, s.knot_z, self.rho_tot, self.headroom, gu, gy[1:], gs[1:], soft=soft)
        r["prefix"] = 0
        r["q_solves"] = 0
        r["all_iterations"] = r["iterations"]
        if not (r["ok"] and self.q_tube) or soft > 0:
            return r
        Kq = min(self.cfg.q_prefix_max, N)
        if Kq == 0:
            return r
        yk, sk = r["y"][1:Kq + 1], r["s"][1:Kq + 1]
        slack = self.k.bounds[None, :] - np.abs(yk) - self.k.design.c[None, :] * sk[:, None]
        if np.all(slack > 1e-6):
            return r  # no s-tube state constraint active on the prefix: no q-prefix can improve the local optimum
        yb = xb[t + 1:t + N + 1][:, self._red]
        e0 = (xb[t] - x_now4)[self._red]
        q0 = float(np.linalg.norm(self.Ph @ e0))
        best = r
        q_min, ok_upto = q0, 0
        for k in range(Kq):  # the q-tube's floor (s = 0, u = u^b): prefixes beyond a violated floor are infeasible
            q_min = self.qc[0] * q_min + self.qc[3]
            if np.all(np.abs(yb[k]) + self.k.design.c * q_min <= self.k.bounds):
                ok_upto = k + 1
            else:
                break
        for K in range(max(1, self._K_prev - 2), min(ok_upto, self._K_prev + 2) + 1):
            sigma = np.ones(N)
            sigma[:K] = 0.0
            rq = self.nlp.solve(N, y, s.knot_c, s.knot_z, self.rho_tot, self.headroom, r["u"], r["y"][1:],
                                r["s"][1:], sigma=sigma, xb=yb, ub=ub[t:t + N], q0=q0, qc=self.qc)
            best["q_solves"] = best.get("q_solves", 0) + 1
            best["all_iterations"] += rq["iterations"]
            if rq["ok"] and rq["objective"] < best["objective"] - 1e-9:
                rq["prefix"], rq["q_solves"], rq["all_iterations"] = K, best["q_solves"], best["all_iterations"]
                best = rq
        return best

    def step(self, k: int, x) -> Decision:
        t = k
        x = np.asarray(x, float)
        y = x[self._red]
        N = self.steps - t
        ratio = np.nan
        if self._plan is not None and self._plan[0] == t - 1:  # the measured state against last step's tube
            _, pu, py, ps = self._plan
            ratio = float(np.linalg.norm(self.Ph @ (y - py[1]))) / max(ps[1], 1e-12)
            self.max_tube_ratio = max(self.max_tube_ratio, ratio)
        t0 = time.perf_counter()
        attempts, res, iters = 0, None, 0
        for kind, guess, soft in self._guesses(t, y, N):
            attempts += 1
            r = self._solve_R(t, y, N, self.xb, self.ub, x, guess, soft)
            iters += r["all_iterations"]
            if r["ok"]:
                res = r
                res["start"] = kind
                break
        ms = 1e3 * (time.perf_counter() - t0)
        self.solve_ms.append(ms)
        s_c, s_z = self.sets.ball(y[2])
        info = StepInfo(solve_ms=ms, iterations=iters, theta_hat=np.array([float(s_c)]),
                        theta_lo=np.array([float(s_c - s_z)]), theta_hi=np.array([float(s_c + s_z)]))
        if res is not None and res["start"] == "soft" and res["slack"] <= 1e-7:
            res["start"] = "soft, zero slack"  # the hard problem was feasible: IPOPT found it from the soft start
        if attempts > 1 or res is None:
            self.n_failed += 1  # the first (hard, candidate-started) solve failed
        if res is not None and res["start"] == "soft":  # the least-violating plan: applied, counted as a fallback
            self.n_soft += 1
            self.n_fallback += 1
            self.max_slack = max(self.max_slack, res["slack"])
        elif res is not None and attempts > 1:
            self.n_recovered += 1
        if res is not None:
            self.n_q_solves += res.get("q_solves", 0)
            self.n_q_selected += int(res["prefix"] > 0)
            self._K_prev = res["prefix"]
            self._plan = (t, res["u"], res["y"], res["s"])
            if t == 0:
                self._first_plan = (res["u"], res["y"], res["s"])
            u = float(np.clip(res["u"][0], -self.u_max, self.u_max))
            p_pred = x[2] + self.model.dt * np.concatenate([[0.0], np.cumsum(res["y"][:-1, 2])])
            xp = np.column_stack([res["y"][:, 0], res["y"][:, 1], p_pred, res["y"][:, 2]])
            soft_used = res["start"] == "soft"
            info.update(solved=not soft_used, fallback=soft_used,
                        status=res["status"] if attempts == 1 else f"{res['status']} ({res['start']})",
                        objective=res["objective"], tube_s=res["s"], x_pred=xp,
                        extra={"rho_tot": self.rho_tot, "attempts": attempts, "q_prefix": res["prefix"],
                               "tube_ratio": ratio, "s1": float(res["s"][1]) if N >= 1 else 0.0})
            return Decision(np.array([u]), info)
        self.n_fallback += 1
        if self._plan is not None:
            ts, pu, py, _ = self._plan
            j = t - ts
            u = float(np.clip(pu[j] + self.K[0] @ (y - py[j]), -self.u_max, self.u_max)) if j < len(pu) else 0.0
        else:
            u = float(np.clip(self.K[0] @ y, -self.u_max, self.u_max))
        info.update(solved=False, status="fallback: candidate of the last plan", fallback=True,
                    extra={"rho_tot": self.rho_tot, "attempts": attempts, "q_prefix": np.nan, "tube_ratio": ratio,
                           "s1": np.nan})
        return Decision(np.array([u]), info)

    # ------------------------------------------------------------------------------------------ learning
    def end_iteration(self, trace: IterationTrace) -> bool:
        X, U = np.asarray(trace.x, float), np.asarray(trace.u, float)
        z_before = self.sets.radius.copy()
        f = lambda x, u: x + self.model.F(x, u)  # noqa: E731 - the known part f(x, u) of (4.1)
        self.set_stats = self.sets.update(X, U, f, lambda x, u: self.model.G(x))
        self.z_change = self.sets.radius - z_before
        self._new_iteration_constants()
        self.bench = {"benchmark_updated": False, "J_new": np.nan, "J_old": np.nan}
        if not self.single:
            self._benchmark_update(X, U)
        return False

    def _benchmark_update(self, X, U) -> None:
        """Alg. 4 lines 9-13 at t = 0 from x_0 with the new sets."""
        N = self.steps
        x0 = X[0]
        y0 = x0[self._red]
        guess = self._rollout(y0, U[:, 0], X[:-1][:, self._red])
        saved = self._K_prev
        self._K_prev = 0
        old = self._solve_R(0, y0, N, self.xb, self.ub, x0, guess)
        new = self._solve_R(0, y0, N, X, U[:, 0], x0, guess)
        self._K_prev = saved
        gamma = self.cfg.benchmark_gamma
        self.bench = {"J_old": old["objective"] if old["ok"] else np.nan,
                      "J_new": new["objective"] if new["ok"] else np.nan, "benchmark_updated": False}
        if new["ok"] and (not old["ok"] or new["objective"] + gamma * np.linalg.norm(U[:, 0] - self.ub)
                          <= old["objective"]):
            self.xb, self.ub = X.copy(), U[:, 0].copy()
            self.bench["benchmark_updated"] = True

    def iteration_info(self) -> dict:
        s = self.sets
        ms = np.asarray(self.solve_ms) if self.solve_ms else np.zeros(1)
        cruise = np.abs(s.mid) >= 1.0
        out = {"failed_solves": self.n_failed, "fallbacks": self.n_fallback, "recovered_solves": self.n_recovered,
               "soft_fallbacks": self.n_soft, "max_soft_slack": self.max_slack,
               "q_solves": self.n_q_solves, "q_selected": self.n_q_selected, "rho_tot_next": self.rho_tot,
               "L_next": self.L_j, "rho_x_next": self.rho_x, "z_mean": float(np.mean(s.radius)),
               "z_min": float(np.min(s.radius)), "z_max": float(np.max(s.radius)),
               "z_knot_mean": float(np.mean(s.knot_z)), "z_cruise_mean": float(np.mean(s.radius[cruise]))
               if cruise.any() else float(np.mean(s.radius)), "cells_visited": self.set_stats["cells_visited"],
               "empty_intersections": self.set_stats["empty_intersections"], "max_tube_ratio": self.max_tube_ratio,
               "nlp_build_s": self.nlp.build_s, "step_ms_mean": float(ms.mean())}
        if self.z_change.size:
            i = int(np.argmin(self.z_change))
            out["largest_shrink_p_dot"] = float(s.mid[i])
            out["largest_shrink"] = float(-self.z_change[i])
        out.update(self.bench)
        return out

    def iteration_arrays(self) -> dict:
        s = self.sets
        return {"knot_v": s.knot_v, "knot_c": s.knot_c, "knot_z": s.knot_z, "cell_mid": s.mid, "cell_lo": s.lo,
                "cell_hi": s.hi}

    def iteration_visuals(self) -> dict:
        """The learned drag theta(p_dot) as a band (Fig. 4.4): every cell's interval as a box, and the continuous
        set function's bounds c^j +- z^j as lines."""
        s = self.sets
        v = s.knot_v
        return {"/drag/cells": ("boxes", np.column_stack([s.mid, s.centre, 0.5 * s.width, s.radius])),
                "/drag/upper": ("line", np.column_stack([v, s.knot_c + s.knot_z])),
                "/drag/lower": ("line", np.column_stack([v, s.knot_c - s.knot_z]))}
