"""RAEMPC: robust adaptive economic MPC for n_c-periodic parameters (dissertation ch. 3, Algorithm 3, eq. 3.31).

Plant class (3.1): x+ = x + F(x, u) + G(x, u) theta^{k mod n_c} + v. This implementation covers the bilinear scalar
members of the class (the brake, sec. 3.6): x+ = (1 - a) x - b x u1 + c u2 + g theta + v with u1 in [0, u1_max],
u2 in [0, u2_max], u1 u2 = 0, and the feedback phi(u_bar, x, x_bar) = u_bar.

Tube (sec. 3.5, [86]): with phi = u_bar the error obeys e+ = (1 - a - b u1) e + g theta~ + v, and
|1 - a - b u1| <= 1 - a on U (b u1_max <= 2 (1 - a)), so the smallest RCI interval is

    Omega_j = [-r_j, r_j],   r_j = (|g| z_max,j + v_max) / a          (= 2 z_max + 0.667 for the brake)

and the tightened sets are X_bar_j = [x_min + r_j, x_max - r_j], U_bar = U (3.24-3.26).

MPC problem P^RAEMPC (3.31), solved every P steps (P a multiple of n_c) from the NOMINAL state x_bar (never reset
to the measurement). The integrated cost (3.29) is 2 r l(x_bar, u_bar) + const for a fixed Omega, so the nominal
economic cost has the same minimiser (sec. 3.6). The bilinear term is lifted exactly (docs/design-notes.md,
"Dissertation ch. 3"):

    a_t = b u1_t x_bar_t,   0 <= a_t <= b u1_max x_bar_t  (so x_bar_t >= 0),   u1 u2 = 0 dropped
    min  sum_{t=1}^{n_h-1} (x_bar_t - x_ref_t)^2 + w_acc (x_bar_t - x_bar_{t-1})^2 + w_fuel sum_{t=0}^{n_h-1} u2_t^2
    s.t. x_bar_{t+1} = (1 - a) x_bar_t - a_t + c u2_t + g theta_hat_use^{(k+t) mod n_c},  x_bar_0 = x_bar_k
         0 <= u2_t <= u2_max,  x_bar_t in X_bar_use (t = 1..n_h; t = n_h: terminal set X_bar^f = X_bar, V^f = 0)

a convex QP (cvxpy Parameters, built once, PIQP). At the optimum a_t u2_t = 0 (lowering both keeps x_bar+ and
cuts the fuel term), u1 = a_t / (b x_bar_t). The first P inputs are applied open loop.

Model switch (Alg. 3, line 5), at every solve k > 0: adopt the latest centres c_j and tube r_j if
|x_k - x_bar_k| <= r_j and the previous plan's tail, replayed through the new model from x_bar_k, stays in X_bar_j
(its last state in X_bar^f_j). Adaptation (Algorithm 2) is `uncertainty/periodic.py`; `adapt=false` is REMPC
(theta_hat = prior centre, Omega = Omega_0 forever).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..core.schema import (Model, SolverCfg)


import numpy as np

from ..uncertainty.periodic import PeriodicEstimator
from ..core.contracts import ControllerSpec, ControlProblem, Decision, IterationTrace, StepInfo
from ..core.cvx import solve_piqp


class RAEMPCCfg(Model):
    """Ch. 3 Algorithm 3 (raempc) and its non-adaptive comparator (rempc), rlc_cli/controllers/raempc.py."""

    name: Literal["raempc"] = "raempc"
    description: str = ""
    horizon: Annotated[int, Field(ge=2, le=500)] = 15  # n_h
    period: Annotated[int, Field(ge=1)] = 5  # P: solve every P steps (a multiple of n_c)
    adapt: bool = True
    switch_test: bool = True  # Alg. 3 line 5 candidate test before adopting a new model
    terminal: Literal["tightened", "none"] = "tightened"  # X_bar^f = X_bar_j (V^f = 0), or no terminal set
    oracle: bool = False  # without adaptation (rempc): the true periodic theta, z = 0 (a perfect-knowledge reference)
    carry_over: bool = True
    solver: SolverCfg = SolverCfg(eps=1e-10)

    @model_validator(mode="after")
    def _check(self):
        if self.oracle and self.adapt:
            raise ValueError("oracle: the true parameter is a reference without adaptation (controller=rempc, or "
                             "adapt=false)")
        if self.period > self.horizon:
            raise ValueError(f"period: P = {self.period} must not exceed the horizon {self.horizon}")
        return self


class RAEMPC:
    name = "raempc"
    Config = RAEMPCCfg
    spec = ControllerSpec(offers={"iteration_info", "extra_columns", "qp_size"},
                          pairs_with=("brake", "periodic"), reset="continuous",  # the plant and model it is for
                          reset_reason="runs one continuous trajectory (iterations are P-step cycles)")

    @classmethod
    def build(cls, problem: ControlProblem, cfg, ctx) -> RAEMPC:
        """The periodic uncertainty config with its prior ball defaulting to the problem's B(prior_centre,
        prior_radius) (`problem.economic`); `controller.oracle` (rempc): the true schedule theta*(k dt),
        k = 0..n_c - 1, from ctx.truth."""
        u, ec = ctx.uncertainty, problem.economic
        unc = u.model_copy(update={"centre": ec["prior_centre"] if u.centre is None else u.centre,
                                   "radius": ec["prior_radius"] if u.radius is None else u.radius})
        oracle = None
        if cfg.oracle:  # a reference run may see the truth, handed over as theta*(t)
            if ctx.truth is None:
                raise ValueError(f"{cls.name}: controller.oracle needs the true parameter (BuildContext.truth)")
            mod = problem.model
            oracle = np.concatenate([np.asarray(ctx.truth(k * mod.dt), float).reshape(-1)
                                     for k in range(int(mod.meta["n_c"]))])
        return cls(problem, cfg, unc, oracle)

    def __init__(self, problem: ControlProblem, cfg, unc, oracle_theta=None):
        mod = problem.model
        if "bilinear" not in mod.meta:
            raise ValueError("raempc: the plant must declare its bilinear coefficients (model.meta['bilinear'])")
        self.a, self.b, self.c, self.g = mod.meta["bilinear"]
        self.n_c = int(mod.meta["n_c"])
        self.problem, self.cfg, self.unc = problem, cfg, unc
        self.adapt = bool(cfg.adapt)
        self.name = "raempc" if self.adapt else "rempc"
        eco = problem.economic
        self.x_ref = np.asarray(eco["x_ref"], float)
        self.w_fuel, self.w_acc = float(eco["fuel_weight"]), float(eco["rate_weight"])
        self.u_hi = np.asarray(problem.u_bounds[1], float)
        self.x_lo, self.x_hi = float(problem.x_bounds[0][0]), float(problem.x_bounds[1][0])
        self.v_max = float(problem.W.bounding_box()[1][0])
        self.N, self.P = int(cfg.horizon), int(cfg.period)
        self.centre0 = float(unc.centre)
        self.radius0 = float(unc.radius)
        # oracle (a reference, not a method): the true periodic parameter and z = 0, Omega = the noise-only tube
        self.oracle = None if oracle_theta is None else np.asarray(oracle_theta, float).reshape(self.n_c)
        self.extra_columns = {"x_nominal": "/state/v/nominal", "tube_lo": "/state/v/tube_lower",
                              "tube_hi": "/state/v/tube_upper", "r_use": "/tube/radius", "z_max": "/tube/z_max",
                              "u1u2": "/input/complementarity", "theta_use": "/parameter/theta/in_use",
                              **{f"c{i}": f"/periodic/theta{i}/centre" for i in range(self.n_c)},
                              **{f"z{i}": f"/periodic/theta{i}/radius" for i in range(self.n_c)}}
        self._build_qp()
        self._init_state()

    # --------------------------------------------------------------------------- offline
    def tube_radius(self, z_max: float) -> float:
        """r = (|g| z_max + v_max) / a, the smallest RCI interval of e+ = (1 - a - b u1) e + g theta~ + v."""
        return (abs(self.g) * z_max + self.v_max) / self.a

    def _build_qp(self) -> None:
        import cvxpy as cp
        N = self.N
        self.p_x0 = cp.Parameter(name="x_bar0")
        self.p_th = cp.Parameter(N, name="theta_hat")
        self.p_ref = cp.Parameter(N + 1, name="x_ref")
        self.p_bnd = cp.Parameter(nonneg=True, name="bound")
        xb, al, u2 = cp.Variable(N + 1, name="x_bar"), cp.Variable(N, name="a"), cp.Variable(N, name="u2")
        cons = [xb[0] == self.p_x0,
                xb[1:] == (1 - self.a) * xb[:-1] - al + self.c * u2 + self.g * self.p_th,
                al >= 0, al <= self.b * self.u_hi[0] * xb[:-1], u2 >= 0, u2 <= self.u_hi[1]]
        last = N + 1 if self.cfg.terminal == "tightened" else N
        cons += [xb[1:last] <= self.p_bnd, xb[1:last] >= -self.p_bnd]
        cost = (cp.sum_squares(xb[1:N] - self.p_ref[1:N]) + self.w_acc * cp.sum_squares(xb[1:N] - xb[:N - 1])
                + self.w_fuel * cp.sum_squares(u2))
        self.qp = cp.Problem(cp.Minimize(cost), cons)
        assert self.qp.is_dpp()
        self.v_xb, self.v_a, self.v_u2 = xb, al, u2
        self.qp_size = (3 * N + 1, sum(c.size for c in cons))

    def _init_state(self) -> None:
        self.est = PeriodicEstimator(self.problem.model, self.n_c, self.centre0, self.radius0, self.unc.K_omega,
                                     self.unc.beta, self.v_max, self.unc.reading) if self.adapt else None
        self.theta_use = np.full(self.n_c, self.centre0) if self.oracle is None else self.oracle.copy()
        self.r_use = self.tube_radius(self.radius0 if self.oracle is None else 0.0)
        self.k = 0
        self.x_bar = None
        self.plan_u = None  # (N, 2) inputs of the last solution
        self.plan_x = None
        self.t_plan = 0
        self.pending = None  # (k, x, u) awaiting x_{k+1}
        self.switches = self.refusals = self.fallbacks = self.fixes = 0
        self._it_e2: list[float] = []
        self._last_solve = {}

    # --------------------------------------------------------------------------- protocol
    def reset(self, x0, iteration: int) -> None:
        if self.x_bar is None or not self.cfg.carry_over and iteration > 0:
            self._init_state()
            self.x_bar = float(np.asarray(x0, float)[0])  # x_bar_0 = x_0
        self._it_e2 = []

    def _learn(self, x_next) -> None:
        if self.pending is None:
            return
        k, x, u = self.pending
        self.pending = None
        if self.est is not None:
            self.est.update(k, x, u, np.asarray(x_next, float))

    def solve(self, x_bar: float, k: int) -> tuple[bool, str, float]:
        N = self.N
        idx = (k + np.arange(N + 1)) % self.n_c
        self.p_x0.value = x_bar
        self.p_th.value = self.theta_use[idx[:N]]
        self.p_ref.value = self.x_ref[idx]
        self.p_bnd.value = max(self.x_hi - self.r_use, 0.0)
        status, ms = solve_piqp(self.qp, self.cfg.solver)
        ok = status in ("optimal", "optimal_inaccurate") and self.v_xb.value is not None
        if ok:
            xb, al, u2 = self.v_xb.value, np.maximum(self.v_a.value, 0.0), np.maximum(self.v_u2.value, 0.0)
            u1 = np.where(xb[:N] > 1e-12, al / np.maximum(self.b * xb[:N], 1e-300), 0.0)
            self.plan_u, self.plan_x, self.t_plan = np.column_stack([u1, u2]), xb.copy(), 0
            self._last_solve = {"objective": float(self.qp.value), "a": al.copy()}
        return ok, status, ms

    def _switch(self, x: float, k: int) -> bool:
        """Alg. 3 line 5: adopt the latest model if the error is in its tube and the shifted plan stays feasible."""
        c = self.est.centres[:, 0]
        r_new = self.tube_radius(self.est.z_max)
        if abs(x - self.x_bar) > r_new:
            return False
        if self.plan_u is not None and self.cfg.switch_test:
            b_new = self.x_hi - r_new
            xc = self.x_bar
            for tau, uu in enumerate(self.plan_u[self.P:]):
                if abs(xc) > b_new + 1e-9:
                    return False
                xc = (1 - self.a) * xc - self.b * xc * uu[0] + self.c * uu[1] + self.g * c[(k + tau) % self.n_c]
            if abs(xc) > b_new + 1e-9:
                return False
        self.theta_use, self.r_use = c.copy(), r_new
        return True

    def step(self, k: int, x) -> Decision:
        x = np.asarray(x, float)
        self._learn(x)
        xk = float(x[0])
        info = StepInfo(status="open_loop")
        switched = False
        if self.k % self.P == 0:
            if self.k > 0 and self.adapt:
                switched = self._switch(xk, self.k)
                self.switches += int(switched)
                self.refusals += int(not switched)
            ok, status, ms = self.solve(self.x_bar, self.k)
            info.update(solve_ms=ms, status=status, solved=ok, objective=self._last_solve.get("objective", np.nan))
            if not ok:
                self.fallbacks += 1
                info.fallback = True
                if self.plan_u is None or self.t_plan + self.P > self.N:  # no tail left: hold zero force
                    self.plan_u, self.plan_x, self.t_plan = np.zeros((self.N, 2)), None, 0
        u = self.plan_u[min(self.t_plan, self.N - 1)].copy()
        self.t_plan += 1
        if u[0] > 0 and u[1] > 0:  # complementarity u1 u2 = 0 exactly: drop the (numerically) negligible one
            self.fixes += 1
            if self.b * abs(self.x_bar) * u[0] < self.c * u[1]:
                u[0] = 0.0
            else:
                u[1] = 0.0
        phase = self.k % self.n_c
        if self.est is not None:
            cs, zs = self.est.centres[:, 0], self.est.radii
        elif self.oracle is not None:
            cs, zs = self.oracle, np.zeros(self.n_c)
        else:
            cs, zs = np.full(self.n_c, self.centre0), np.full(self.n_c, self.radius0)
        self._it_e2.append((xk - self.x_bar) ** 2)
        info.update(theta_hat=np.array([cs[phase]]), theta_lo=np.array([cs[phase] - zs[phase]]),
                    theta_hi=np.array([cs[phase] + zs[phase]]),
                    extra={"x_nominal": self.x_bar, "tube_lo": self.x_bar - self.r_use,
                           "tube_hi": self.x_bar + self.r_use, "r_use": self.r_use, "z_max": float(zs.max()),
                           "u1u2": float(u[0] * u[1]), "theta_use": float(self.theta_use[phase]),
                           **{f"c{i}": float(cs[i]) for i in range(self.n_c)},
                           **{f"z{i}": float(zs[i]) for i in range(self.n_c)}})
        if switched:
            info.status = f"{info.status}+switch"
        # nominal propagation with the in-use model (never reset to the measurement, Alg. 3 line 11)
        self.x_bar = (1 - self.a) * self.x_bar - self.b * self.x_bar * u[0] + self.c * u[1] + \
            self.g * self.theta_use[phase]
        self.pending = (self.k, x.copy(), u.copy())
        self.k += 1
        return Decision(u=u, info=info)

    def end_iteration(self, trace: IterationTrace) -> bool:
        self._learn(trace.x[-1])
        return False

    def iteration_info(self) -> dict:
        zs = self.est.radii if self.est is not None else np.full(self.n_c, 0.0 if self.oracle is not None
                                                                 else self.radius0)
        return {"e2": float(np.mean(self._it_e2)) if self._it_e2 else float("nan"), "z_max": float(zs.max()),
                "r_use": float(self.r_use), "switches": int(self.switches), "switch_refusals": int(self.refusals),
                "fallbacks": int(self.fallbacks), "complementarity_fixes": int(self.fixes)}
