"""SQP-ILC: the trust-region SQP filter method as iterative learning control (chapter 2, Algorithm 1).

Lifted decision x = [u_0 .. u_{n-1}, tau_0 .. tau_{n-1}] (one trial of n samples, free sample periods), cost
J(x) = tau'tau (known in closed form: g = [0; 2 tau], H = blkdiag(0, 2 I)), constraints c_I(x) <= 0 (2.6): the
waypoint bands on y_40, y_80 (measured on the plant: c^R) and the boxes U x T (known, linear). After an experiment
at x_j the values c^R(x_j) are measured; the Jacobians A^M_I(x_j) come from the user's MODEL only, evaluated along
the model-simulated states at x_j. Constraint violation (2.11 ff.)

    theta(x) = max(0, max_i c^R_i(x)).

One Algorithm-1 iteration (Table 2.1 constants) from (x_j, Delta_j, F):

    (a) normal step (2.11), the projection of x_j on the linearised feasible set L_j = {c^R + A^M_I n <= 0, box}:
            n_j = argmin 1/2 ||n||^2  s.t.  c^R(x_j) + A^M_I n <= 0,  x_j + n in U x T         (a QP, PIQP)
    (b) compatibility (2.12): ||n_j|| <= kappa_D Delta_j min(1, kappa_mu Delta_j^(mu-1)) (trust-region norm);
        if (a) is infeasible or (b) fails: add x_j to the filter and restore (see below)
    (c) tangent step (2.13) (A^M_I in the inequality, the printed A^M_E is a typo):
            t_j = argmin (g + H n_j)'t + 1/2 t'H t  s.t.  c^R + A^M_I (n_j + t) <= 0,  box,  ||n_j + t|| <= Delta_j
        an SOCP for the l2 trust region (Clarabel), a QP for l-inf (PIQP); s_j = n_j + t_j (2.10)
    (d) criticality (2.14): chi_j = |min (g + H n_j)'t  s.t. c^R + A^M_I (n_j + t) <= 0, box, ||t|| <= 1|
    Step 4: experiment at x_j + s_j; reject if not acceptable for F and x_j (2.18), or if
        pred = m_j(x_j) - m_j(x_j + s_j) >= kappa_theta theta_j^psi (2.19) and rho_j = ared/pred < eta_1 (2.20);
        on rejection Delta_{j+1} = gamma_1 Delta_j, clamped to Delta_min = (1/kappa_mu)^(1/(mu-1))
    Step 5: if ared < kappa_theta theta_j^psi (2.21) add x_j to the filter (theta-type)
    Step 6: x_{j+1} = x_j + s_j; Delta kept (or doubled, `expand="double"`, for the f-type step)

Filter (2.17)-(2.18): (theta, J) is acceptable for F and x_j when, for every (theta_k, J_k) in F + {(theta_j, J_j)},
theta <= (1 - gamma_theta) theta_k or J <= J_k - gamma_theta theta_k. No pruning (a choice: the text is silent).

Restoration: a line search on the segment x_j -> x_bar (x_bar interior to U x T with p(x_bar) in Y,
given by the caller), alpha = 1/N_r, 2/N_r, ..., 1, one experiment each; the first alpha with theta <= theta_target
(or alpha = 1), acceptable for F, and TRQP(x_alpha, Delta_{j+1}) compatible with Delta_{j+1} = max(Delta_j, Delta_min)
is taken. Its extra experiments are trials, not iterates.

`SQPFilterILC` is the pure state machine (next_trial / observe); `SQPILC` wraps it as the project's Controller.
Every convex program is built once with cvxpy Parameters (DPP) and re-solved.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Optional

from pydantic import Field, field_validator, model_validator

from ..core.schema import (Model, PosFloat)

import time
from dataclasses import dataclass, field

import numpy as np

from ..core.contracts import ControllerSpec, Decision, IterationTrace, SampledLTI, StepInfo

KINDS = ("initial", "accepted", "rejected_filter", "rejected_ratio", "restoration", "converged")


class SQPILCCfg(Model):
    """Ch. 2 Algorithm 1 (rlc_cli/controllers/sqp_ilc.py): Table 2.1 constants and rlc's readings."""

    name: Literal["sqp_ilc"]
    description: str = ""
    gamma0: PosFloat = 0.1
    gamma1: PosFloat = 0.5
    gamma2: PosFloat = 2.0
    eta1: PosFloat = 0.01
    eta2: PosFloat = 0.9
    gamma_theta: PosFloat = 1e-4
    kappa_delta: PosFloat = 0.7
    kappa_mu: PosFloat = 5.0
    mu: Annotated[float, Field(gt=0, lt=1)] = 0.01
    kappa_theta: PosFloat = 1e-4
    kappa_tmd: PosFloat = 0.01
    psi: PosFloat = 2.0
    delta0: PosFloat = 6.0
    tr_norm: Literal["2", "inf"] = "2"
    expand: Literal["keep", "double"] = "keep"
    shrink_factor: Optional[Annotated[float, Field(gt=0, lt=1)]] = None
    clamp_delta_min: bool = True
    on_deadlock: Literal["log", "unclamp"] = "log"
    theta_target: Annotated[float, Field(ge=0)] = 0.01
    restoration_grid: Annotated[int, Field(ge=1, le=1000)] = 50
    tie_break_eps: Annotated[float, Field(ge=0)] = 0.0
    chi_tol: Annotated[float, Field(ge=0)] = 0.0
    debug: bool = False

    @field_validator("tr_norm", mode="before")
    @classmethod
    def _norm_str(cls, v):
        return str(v)

    @model_validator(mode="after")
    def _check(self):
        if not (self.gamma0 < self.gamma1 <= 1 <= self.gamma2):
            raise ValueError(f"gamma1: need 0 < gamma0 < gamma1 <= 1 <= gamma2 (got {self.gamma0}, {self.gamma1}, "
                             f"{self.gamma2})")
        if not self.eta1 <= self.eta2 < 1:
            raise ValueError(f"eta1: need 0 < eta1 <= eta2 < 1 (got {self.eta1}, {self.eta2})")
        if not self.psi > 1 / (1 + self.mu):
            raise ValueError(f"psi: need psi > 1/(1+mu) = {1 / (1 + self.mu):.4g} (got {self.psi})")
        return self


class SQPILCConfig(SQPILCCfg):
    """Algorithm-1 constants (Table 2.1) and rlc's readings (docs/design-notes.md, ch. 2):
    the validated `controller` config (rlc_cli/config.py, one source of the numbers) plus solver choices."""

    name: Literal["sqp_ilc"] = "sqp_ilc"
    normal_solver: str = "PIQP"
    tangent_solver: Optional[str] = None  # None: CLARABEL for l2, PIQP for l-inf
    chi_solver: Optional[str] = None  # None: CLARABEL for l2, HIGHS for l-inf

    @classmethod
    def from_any(cls, cfg: Any = None) -> SQPILCConfig:
        """From None, an SQPILCConfig, a mapping or any object with (a subset of) these attributes."""
        if cfg is None:
            return cls()
        if isinstance(cfg, cls):
            return cfg
        get = cfg.get if hasattr(cfg, "get") else None
        vals = {}
        for nm in cls.model_fields:
            v = get(nm, None) if get is not None else getattr(cfg, nm, None)
            if v is not None:
                vals[nm] = v
        return cls(**vals)

    @property
    def delta_min(self) -> float:
        """(1/kappa_mu)^(1/(mu-1)): below it the compatibility bound kappa_D min(D, kappa_mu D^mu) is kappa_D D."""
        return (1.0 / self.kappa_mu) ** (1.0 / (self.mu - 1.0))

    @property
    def shrink(self) -> float:
        return self.gamma1 if self.shrink_factor is None else float(self.shrink_factor)

    def compat_bound(self, delta: float) -> float:
        """kappa_D Delta min(1, kappa_mu Delta^(mu-1)) (2.12)."""
        return self.kappa_delta * delta * min(1.0, self.kappa_mu * delta ** (self.mu - 1.0))


class Filter:
    """The SQP filter (2.17)-(2.18): a list of (theta_k, J_k); no pruning (a choice: the text is silent)."""

    def __init__(self, gamma_theta: float = 1e-4):
        self.gamma_theta = float(gamma_theta)
        self._entries: list[tuple[float, float]] = []

    @property
    def entries(self) -> list[tuple[float, float]]:
        return list(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def acceptable(self, theta: float, J: float, current: tuple[float, float] | None = None) -> bool:
        """(2.18) for every (theta_k, J_k) in F (and `current` = (theta_j, J_j) if given): theta <= (1-g) theta_k
        or J <= J_k - g theta_k."""
        g = self.gamma_theta
        pairs = self._entries if current is None else [*self._entries, (float(current[0]), float(current[1]))]
        return all(theta <= (1.0 - g) * tk or J <= jk - g * tk for tk, jk in pairs)

    def add(self, theta: float, J: float) -> None:
        self._entries.append((float(theta), float(J)))


@dataclass
class _Point:
    """An evaluated point: x, its measured outputs, c^R, theta, J, and (lazily) its model linearisation."""

    x: np.ndarray
    y: np.ndarray
    c: np.ndarray
    theta: float
    J: float
    Jc: np.ndarray | None = None  # A^M_I rows for c (4, n_x)
    lin_cache: dict = field(default_factory=dict)


class SQPFilterILC:
    """Algorithm 1 as a pure state machine: `next_trial()` gives the lifted x of the next experiment, `observe(x, y)`
    takes its measured outputs y_1..y_n and returns True while the current Algorithm-1 iteration needs another
    experiment (the initial experiment of Step 0, the restoration line search), False when the iteration is done.

    `model` the user model (continuous time, gradients only: `problem.model`, a `SampledLTI` with A, B, C and
    `output_jacobians(u, tau, z0)`); `x0` the initial lifted point; `x_bar` the restoration target.
    Records: `history` (one dict per iterate, `history[0]` the initial experiment, `history[j]` the iteration that
    produced x_j), `trials` (every experiment), `filter.entries`, `flags`.

    A history record: j; kind (KINDS); T, theta, J of the iterate x_j it produced and y_first, y_last (its waypoint
    outputs y_40, y_80); Delta (Delta_{j-1}, used for the step) and Delta_next (Delta_j); chi, n_norm (the TR norm
    of n_{j-1}), compatible; T_trial, theta_trial, J_trial of the (last) experiment; pred, ared, rho; theta_type
    (x_{j-1} added in Step 5); filter_size after the iteration; restoration_trials; experiments; solve_ms (all
    subproblems of the iteration); sufficient_decrease (2.15); deadlock (a clamped rejection that changed nothing,
    docs/design-notes.md, ch. 2); consecutive_restoration; flags (violated theory properties when debug is off).
    """

    def __init__(self, model, cfg=None, x0=None, x_bar=None, *, n_samples: int = 80, u_max: float = 40.0,
                 tau_max: float = 1.0, waypoints=((40, 1.0), (80, 0.0)), band: float = 0.2, z0=None):
        self.cfg = SQPILCConfig.from_any(cfg)
        self.model = model
        self.Am, self.Bm, self.C = (np.asarray(v, float) for v in (model.A, model.B, model.C))
        self.n = int(n_samples)
        self.nx = 2 * self.n
        self.u_max, self.tau_max = float(u_max), float(tau_max)
        self.waypoints = tuple((int(k), float(r)) for k, r in waypoints)
        self.band = float(band)
        self.z0 = None if z0 is None else np.asarray(z0, float)
        self.lo = np.concatenate([np.full(self.n, -self.u_max), np.zeros(self.n)])
        self.hi = np.concatenate([np.full(self.n, self.u_max), np.full(self.n, self.tau_max)])
        if x0 is None:
            x0 = np.concatenate([np.zeros(self.n), np.full(self.n, 1.0 / self.n)])
        self.x0 = np.asarray(x0, float).copy()
        if self.x0.size != self.nx:
            raise ValueError(f"x0 has {self.x0.size} entries, expected 2 n = {self.nx}")
        if np.any(self.x0 < self.lo) or np.any(self.x0 > self.hi):
            raise ValueError("x0 must lie in U x T")
        self.x_bar = None if x_bar is None else np.asarray(x_bar, float).copy()
        if self.x_bar is not None and (np.any(self.x_bar < self.lo) or np.any(self.x_bar > self.hi)):
            raise ValueError("x_bar must lie in U x T")
        self.filter = Filter(self.cfg.gamma_theta)
        self.delta = float(self.cfg.delta0)
        self.j = 0  # index of the current iterate x_j
        self.cur: _Point | None = None
        self.history: list[dict] = []
        self.trials: list[dict] = []
        self.flags: list[str] = []
        self.phase = "initial"
        self.pending = self.x0.copy()
        self.pending_kind = "initial"
        self.pending_solve_ms = 0.0
        self._it: dict = {}
        self._last_kind = None
        self._build()

    # ------------------------------------------------------------------ convex programs, built once (DPP)
    def _build(self):
        import cvxpy as cp
        nx, n, cfg = self.nx, self.n, self.cfg
        nc = 2 * len(self.waypoints)
        self.p_Jc = cp.Parameter((nc, nx), name="A_I")  # A^M_I(x_j)
        self.p_c = cp.Parameter(nc, name="c_R")  # c^R(x_j)
        self.p_lb = cp.Parameter(nx, name="lb")  # lo - x_j
        self.p_ub = cp.Parameter(nx, name="ub")  # hi - x_j
        nv = cp.Variable(nx, name="n")
        self.v_n = nv
        self.prob_n = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(nv)),
                                 [self.p_c + self.p_Jc @ nv <= 0, nv >= self.p_lb, nv <= self.p_ub])
        # tangent step and chi: in t, with c_n = c^R + A^M_I n_j and the box shifted by n_j
        self.p_cn = cp.Parameter(nc, name="c_n")
        self.p_lbt = cp.Parameter(nx, name="lb_t")
        self.p_ubt = cp.Parameter(nx, name="ub_t")
        self.p_nn = cp.Parameter(nx, name="n_j")
        self.p_q = cp.Parameter(nx, name="q")  # g + H n_j
        self.p_delta = cp.Parameter(nonneg=True, name="Delta")
        t = cp.Variable(nx, name="t")
        self.v_t = t
        lin = [self.p_cn + self.p_Jc @ t <= 0, t >= self.p_lbt, t <= self.p_ubt]
        obj = self.p_q @ t + cp.sum_squares(t[n:])  # 1/2 t'Ht with H = blkdiag(0, 2I)
        if cfg.tie_break_eps > 0:
            obj = obj + cfg.tie_break_eps * cp.sum_squares(t[:n])
        if cfg.tr_norm == "2":
            tr = [cp.norm(self.p_nn + t, 2) <= self.p_delta]
        else:
            tr = [self.p_nn + t <= self.p_delta, self.p_nn + t >= -self.p_delta]
        self.prob_t = cp.Problem(cp.Minimize(obj), lin + tr)
        tc = cp.Variable(nx, name="t_chi")
        self.v_tc = tc
        lin_c = [self.p_cn + self.p_Jc @ tc <= 0, tc >= self.p_lbt, tc <= self.p_ubt]
        ball = [cp.norm(tc, 2) <= 1] if cfg.tr_norm == "2" else [tc <= 1, tc >= -1]
        self.prob_chi = cp.Problem(cp.Minimize(self.p_q @ tc), lin_c + ball)
        for p in (self.prob_n, self.prob_t, self.prob_chi):
            if not p.is_dpp():
                raise RuntimeError("SQP-ILC subproblem is not DPP")
        self.solver_t = cfg.tangent_solver or ("CLARABEL" if cfg.tr_norm == "2" else "PIQP")
        self.solver_chi = cfg.chi_solver or ("CLARABEL" if cfg.tr_norm == "2" else "HIGHS")

    @staticmethod
    def _solve(prob, solver):
        import cvxpy as cp
        t0 = time.perf_counter()
        try:
            prob.solve(solver=solver)
            status = prob.status
        except cp.error.SolverError as e:  # a numerical failure is reported, not raised
            status = f"solver_error: {e}"
        return status, 1e3 * (time.perf_counter() - t0)

    # ------------------------------------------------------------------ problem functions
    def cost(self, x) -> float:
        tau = np.asarray(x, float)[self.n:]
        return float(tau @ tau)

    def constraints(self, y) -> np.ndarray:
        """c^R from measured y_1..y_n: [y_k - (r + band), (r - band) - y_k] per waypoint (k, r)."""
        y = np.asarray(y, float)
        out = []
        for k, r in self.waypoints:
            out += [y[k - 1] - (r + self.band), (r - self.band) - y[k - 1]]
        return np.array(out)

    def violation(self, x, y) -> float:
        """theta(x) = max(0, max c^R, box violations) (the box is known and is kept by every trial)."""
        x = np.asarray(x, float)
        box = max(float(np.max(self.lo - x)), float(np.max(x - self.hi)))
        return float(max(0.0, float(np.max(self.constraints(y))), box))

    def _point(self, x, y) -> _Point:
        c = self.constraints(y)
        return _Point(x=np.asarray(x, float).copy(), y=np.asarray(y, float).copy(), c=c,
                      theta=self.violation(x, y), J=self.cost(x))

    def _linearise(self, p: _Point) -> np.ndarray:
        """A^M_I(x): model Jacobians of the waypoint outputs along the MODEL-simulated states at x."""
        if p.Jc is None:
            n = self.n
            Ju, Jt, _ = self.model.output_jacobians(p.x[:n], p.x[n:], self.z0)
            rows = []
            for k, _r in self.waypoints:
                gk = np.concatenate([Ju[k - 1], Jt[k - 1]])
                rows += [gk, -gk]
            p.Jc = np.array(rows)
        return p.Jc

    def _norm(self, v) -> float:
        return float(np.linalg.norm(v, 2 if self.cfg.tr_norm == "2" else np.inf))

    def _normal_step(self, p: _Point):
        """(a): n_j or None (incompatible: infeasible QP); cached per point (x does not change on a rejection)."""
        import cvxpy as cp
        if "n" not in p.lin_cache and np.all(p.c <= 0) and np.all(p.x >= self.lo) and np.all(p.x <= self.hi):
            p.lin_cache["n"], p.lin_cache["n_status"] = np.zeros(self.nx), "x_j in L_j"  # the projection is x_j
        if "n" not in p.lin_cache:
            self.p_Jc.value = self._linearise(p)
            self.p_c.value = p.c
            self.p_lb.value = self.lo - p.x
            self.p_ub.value = self.hi - p.x
            status, ms = self._solve(self.prob_n, self.cfg.normal_solver)
            ok = status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self.v_n.value is not None
            p.lin_cache["n"] = np.asarray(self.v_n.value, float).copy() if ok else None
            p.lin_cache["n_status"] = status
            self._it["solve_ms"] = self._it.get("solve_ms", 0.0) + ms
        return p.lin_cache["n"]

    def _compatible(self, p: _Point, delta: float):
        nj = self._normal_step(p)
        if nj is None:
            return False, None, float("nan")
        nn = self._norm(nj)
        return nn <= self.cfg.compat_bound(delta), nj, nn

    def _set_tangent_params(self, p: _Point, nj, delta):
        self.p_Jc.value = self._linearise(p)
        self.p_cn.value = p.c + p.Jc @ nj
        self.p_lbt.value = self.lo - p.x - nj
        self.p_ubt.value = self.hi - p.x - nj
        self.p_nn.value = nj
        q = np.zeros(self.nx)
        q[self.n:] = 2.0 * (p.x[self.n:] + nj[self.n:])  # g + H n_j
        self.p_q.value = q
        self.p_delta.value = float(delta)
        return q

    def _chi(self, p: _Point, nj) -> float:
        """(2.14), with the tangent parameters already set."""
        import cvxpy as cp
        status, ms = self._solve(self.prob_chi, self.solver_chi)
        self._it["solve_ms"] = self._it.get("solve_ms", 0.0) + ms
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.prob_chi.value is None:
            return float("nan")
        return abs(float(self.prob_chi.value))

    def _flag(self, msg: str):
        if self.cfg.debug:
            raise AssertionError(msg)
        self.flags.append(msg)
        self._it.setdefault("flags", []).append(msg)

    def _add_filter(self, p: _Point, where: str):
        if not p.theta > 0.0:  # property 4 (L1165): no feasible iterate enters the filter
            self._flag(f"feasible point (theta = {p.theta}) would enter the filter at iteration {self.j} ({where})")
            return
        self.filter.add(p.theta, p.J)

    # ------------------------------------------------------------------ the state machine
    def next_trial(self) -> np.ndarray:
        """The lifted x = [u_0..u_{n-1}, tau_0..tau_{n-1}] of the next experiment."""
        return self.pending.copy()

    @property
    def iterate(self) -> np.ndarray:
        return self.cur.x.copy() if self.cur is not None else self.x0.copy()

    def iteration_info(self) -> dict:
        return dict(self.history[-1]) if self.history else {}

    def observe(self, x, y) -> bool:
        """Take the measured outputs y_1..y_n of the experiment at x (= `next_trial()`); True while the current
        Algorithm-1 iteration needs another experiment."""
        x = np.asarray(x, float)
        y = np.asarray(y, float).reshape(-1)
        if y.size != self.n:
            raise ValueError(f"expected {self.n} measured outputs y_1..y_n, got {y.size}")
        if not np.allclose(x, self.pending, rtol=0, atol=1e-12):
            raise ValueError("observe: x is not the pending trial point")
        p = self._point(x, y)
        self.trials.append({"j": self.j, "kind": self.pending_kind, "T": float(x[self.n:].sum()), "theta": p.theta,
                            "J": p.J, "alpha": self._it.get("alpha", float("nan"))})
        if self.phase == "initial":
            self.cur = p
            self._record_initial()
            self._begin_iteration()
            return True
        if self.phase == "trial":
            self._finish_trial(p)
            self._begin_iteration()
            return False
        if self.phase == "restoration":
            done = self._restoration_observe(p)
            if done:
                self._begin_iteration()
                return False
            return True
        if self.phase == "converged":
            self._record("converged", trial=p)
            self.j += 1
            self._begin_iteration()
            return False
        raise RuntimeError(f"unknown phase {self.phase}")

    def _record_initial(self):
        p = self.cur
        rec = {"j": 0, "kind": "initial", "T": float(p.x[self.n:].sum()), "theta": p.theta, "J": p.J,
               "Delta": self.delta, "Delta_next": self.delta, "chi": float("nan"), "n_norm": float("nan"),
               "compatible": False, "filter_size": len(self.filter), "restoration_trials": 0,
               "T_trial": float(p.x[self.n:].sum()), "theta_trial": p.theta, "J_trial": p.J, "experiments": 1,
               "solve_ms": 0.0, "theta_type": False, "deadlock": False, "consecutive_restoration": False,
               "sufficient_decrease": True, "pred": float("nan"), "ared": float("nan"), "rho": float("nan"),
               "y_first": float(p.y[self.waypoints[0][0] - 1]), "y_last": float(p.y[self.waypoints[-1][0] - 1]),
               "flags": ""}
        self.history.append(rec)
        self._last_kind = "initial"

    def _begin_iteration(self):
        """Steps 1-3 at (x_j, Delta_j): prepare the next experiment (a trial step or the first restoration point)."""
        import cvxpy as cp
        self._it = {"solve_ms": 0.0, "Delta": self.delta, "experiments": 0}
        p = self.cur
        ok, nj, nn = self._compatible(p, self.delta)
        self._it.update(n_norm=nn, compatible=bool(ok), chi=float("nan"))
        if not ok:  # Step 2: restoration
            if self._last_kind == "restoration":  # property 3: never two restorations in a row
                self._it["consecutive_restoration"] = True
                self._flag(f"two restorations in a row at iteration {self.j}")
            self._add_filter(p, "restoration")
            self._it["delta_next"] = max(self.delta, self.cfg.delta_min)  # a choice (the text is silent)
            if self.x_bar is None:
                raise RuntimeError("TRQP incompatible and no restoration point x_bar was given")
            self._it["alphas"] = list(np.arange(1, self.cfg.restoration_grid + 1) / self.cfg.restoration_grid)
            self._it["restoration_trials"] = 0
            self.phase = "restoration"
            self._next_alpha()
            return
        q = self._set_tangent_params(p, nj, self.delta)
        if "chi" not in p.lin_cache:  # chi does not depend on Delta: once per point
            p.lin_cache["chi"] = self._chi(p, nj)
        chi = p.lin_cache["chi"]
        self._it["chi"] = chi
        if p.theta == 0.0 and np.isfinite(chi) and chi <= self.cfg.chi_tol:  # Step 1
            self.phase = "converged"
            self.pending, self.pending_kind = p.x.copy(), "converged"
            self._issue_ms()
            return
        status, ms = self._solve(self.prob_t, self.solver_t)
        self._it["solve_ms"] += ms
        self._it["tangent_status"] = status
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.v_t.value is None:
            # n_j itself is feasible for (c) (t = 0), so this is a numerical failure: take t = 0
            self._flag(f"tangent step {status} at iteration {self.j}; t = 0 used")
            t = np.zeros(self.nx)
        else:
            t = np.asarray(self.v_t.value, float)
        # sufficient decrease (2.15), m_j(x^N) - m_j(x^N + t) >= kappa_tmd chi min(chi / beta, Delta), beta = 1+||H||
        dec = -(q @ t + t[self.n:] @ t[self.n:])
        beta = 3.0
        need = self.cfg.kappa_tmd * chi * min(chi / beta, self.delta) if np.isfinite(chi) else 0.0
        self._it["sufficient_decrease"] = bool(dec >= need - 1e-9 * max(1.0, abs(need)))
        if not self._it["sufficient_decrease"]:
            self._flag(f"(2.15) fails at iteration {self.j}: decrease {dec:.3e} < {need:.3e}")
        s = nj + t
        x_trial = np.clip(p.x + s, self.lo, self.hi)  # solver-tolerance excursions out of the known box
        self._it["s"] = x_trial - p.x
        self.phase = "trial"
        self.pending, self.pending_kind = x_trial, "trial"
        self._issue_ms()

    def _issue_ms(self):
        """Subproblem time spent since the previous trial was issued (reported with the next trial)."""
        self.pending_solve_ms = self._it["solve_ms"] - self._it.get("issued_ms", 0.0)
        self._it["issued_ms"] = self._it["solve_ms"]

    def _next_alpha(self):
        a = self._it["alphas"].pop(0)
        self._it["alpha"] = float(a)
        self.pending = np.clip(self.cur.x + a * (self.x_bar - self.cur.x), self.lo, self.hi)
        self.pending_kind = "restoration"
        self._issue_ms()

    def _restoration_observe(self, p: _Point) -> bool:
        cfg = self.cfg
        self._it["restoration_trials"] += 1
        self._it["experiments"] += 1
        last = not self._it["alphas"]
        ok = True
        if p.theta > cfg.theta_target and not last:
            ok = False
        elif not self.filter.acceptable(p.theta, p.J):
            ok = False
        else:
            comp, _, _ = self._compatible(p, self._it["delta_next"])
            ok = comp
        if not ok:
            if last:
                raise RuntimeError(f"restoration failed at iteration {self.j}: even x_bar (theta = {p.theta}) is not "
                                   "acceptable and compatible")
            self._next_alpha()
            return False
        self.cur = p
        self.delta = self._it["delta_next"]
        self.j += 1
        self._record("restoration", trial=p)
        return True

    def _finish_trial(self, pt: _Point):
        """Steps 4-6 for the experiment at x_j + s_j."""
        cfg, p = self.cfg, self.cur
        self._it["experiments"] += 1
        dmin = cfg.delta_min
        thr = cfg.kappa_theta * p.theta ** cfg.psi
        ared = p.J - pt.J
        s = self._it["s"]
        pred = -(2.0 * p.x[self.n:] @ s[self.n:] + s[self.n:] @ s[self.n:])  # -(g's + 1/2 s'Hs); J is quadratic
        if pred > 0:
            rho = ared / pred
        else:
            rho = 1.0 if ared >= 0 else -np.inf
        self._it.update(pred=float(pred), ared=float(ared), rho=float(rho))

        def shrink():
            new = cfg.shrink * self.delta
            if cfg.clamp_delta_min and new < dmin:
                new = dmin
                if new >= self.delta:  # nothing changes: the same step would repeat (a deadlock)
                    self._it["deadlock"] = True
                    if cfg.on_deadlock == "unclamp":
                        new = cfg.shrink * self.delta
            return new

        if not self.filter.acceptable(pt.theta, pt.J, current=(p.theta, p.J)):  # 4(a)
            self.delta = shrink()
            self.j += 1
            self._record("rejected_filter", trial=pt)
            return
        if pred >= thr and rho < cfg.eta1:  # 4(b)
            self.delta = shrink()  # a choice: clamp here too
            self.j += 1
            self._record("rejected_ratio", trial=pt)
            return
        theta_type = ared < thr  # (2.21)
        if theta_type:
            self._add_filter(p, "theta-type step")
        self._it["theta_type"] = bool(theta_type)
        self.cur = pt
        if not theta_type and cfg.expand == "double":
            self.delta = cfg.gamma2 * self.delta
        self.j += 1
        self._record("accepted", trial=pt)

    def _record(self, kind: str, trial: _Point):
        it, p = self._it, self.cur
        rec = {"j": self.j, "kind": kind, "T": float(p.x[self.n:].sum()), "theta": p.theta, "J": p.J,
               "Delta": float(it.get("Delta", np.nan)), "Delta_next": self.delta, "chi": float(it.get("chi", np.nan)),
               "n_norm": float(it.get("n_norm", np.nan)), "compatible": bool(it.get("compatible", False)),
               "filter_size": len(self.filter), "restoration_trials": int(it.get("restoration_trials", 0)),
               "T_trial": float(trial.x[self.n:].sum()), "theta_trial": trial.theta, "J_trial": trial.J,
               "experiments": int(it.get("experiments", 1)), "solve_ms": float(it.get("solve_ms", 0.0)),
               "theta_type": bool(it.get("theta_type", False)), "deadlock": bool(it.get("deadlock", False)),
               "consecutive_restoration": bool(it.get("consecutive_restoration", False)),
               "sufficient_decrease": bool(it.get("sufficient_decrease", True)), "pred": float(it.get("pred", np.nan)),
               "ared": float(it.get("ared", np.nan)), "rho": float(it.get("rho", np.nan)),
               "y_first": float(p.y[self.waypoints[0][0] - 1]), "y_last": float(p.y[self.waypoints[-1][0] - 1]),
               "flags": "; ".join(it.get("flags", []))}
        self.history.append(rec)
        self._last_kind = kind


class SQPILC:
    """SQP-ILC as the project's Controller: one runner trial = one experiment of `SQPFilterILC`.

    `reset` takes the next trial point; `step(k, x)` returns u = [u_k, tau_k]; `end_iteration(trace)` measures
    y_k = C trace.x[k] (k = 1..n) and returns True when another trial is needed within the same Algorithm-1
    iteration (the runner then resets the plant and runs it), else False. `iteration_info()` is the record of the
    last finished Algorithm-1 iteration.
    """

    name = "sqp_ilc"
    Config = SQPILCCfg
    # multi_trial: Step 0 and the restoration line search run several experiments in one iteration
    spec = ControllerSpec(offers={"extra_columns", "iteration_info", "iteration_visuals"}, multi_trial=True,
                          pairs_with=("mass_spring_damper", "none"), reset="reset",
                          reset_reason="resets the plant before every trial")
    extra_columns = {"y": "/output/y", "delta": "/trust_region/delta", "filter_size": "/trust_region/filter_size"}

    @classmethod
    def build(cls, problem, cfg, ctx) -> SQPILC:
        """From the problem's model (its matrices, output Jacobians and x_bar) and the trial the problem states
        (`problem.economic`: n samples, the first trial's duration T0, the waypoint bands; the boxes U x T from
        u_bounds): x_0 = [0; T0/n ... T0/n]."""
        if not isinstance(problem.model, SampledLTI):
            raise ValueError(f"sqp_ilc: the problem's model must be a SampledLTI (core.contracts), got "
                             f"{type(problem.model).__name__}")
        ec, (_, u_hi) = problem.economic, problem.u_bounds
        n = int(ec["n_samples"])
        x0 = np.concatenate([np.zeros(n), np.full(n, ec["T0"] / n)])
        return cls(problem.model, problem.model.x_bar, x0, SQPILCConfig(**cfg.model_dump()), n_samples=n,
                   u_max=float(u_hi[0]), tau_max=float(u_hi[1]), waypoints=[tuple(w) for w in ec["waypoints"]],
                   band=ec["band"])

    def __init__(self, model, x_bar, x0_lifted=None, cfg=None, **problem_kw):
        self.alg = SQPFilterILC(model, cfg, x0_lifted, x_bar, **problem_kw)
        self.C = self.alg.C
        self.n = self.alg.n
        self._trial = self.alg.next_trial()
        self._ms = 0.0
        self._last = None  # (lifted x, states) of the last trial, for the recording

    def reset(self, x0, iteration: int) -> None:
        self._trial = self.alg.next_trial()
        self._ms = self.alg.pending_solve_ms
        self._kind = self.alg.pending_kind

    def step(self, k: int, x) -> Decision:
        if not 0 <= k < self.n:
            raise IndexError(f"step {k} outside the trial of {self.n} samples")
        u = np.array([self._trial[k], self._trial[self.n + k]])
        info = StepInfo(status=self.alg.pending_kind, solve_ms=self._ms if k == 0 else 0.0,
                        objective=float(self._trial[self.n:] @ self._trial[self.n:]),
                        extra={"y": float(self.C @ np.asarray(x, float)), "delta": self.alg.delta,
                               "filter_size": float(len(self.alg.filter))})
        return Decision(u=u, info=info)

    def end_iteration(self, trace: IterationTrace) -> bool:
        xs = np.asarray(trace.x, float)
        y = xs[1:self.n + 1] @ self.C
        self._last = (self._trial.copy(), xs)
        return bool(self.alg.observe(self._trial, y))

    def iteration_info(self) -> dict:
        return self.alg.iteration_info()

    def iteration_visuals(self) -> dict:
        """Geometry for the recording (path -> (kind, array)): the last trial's output against the waypoint
        windows, its input and sample periods over time, and the filter as (theta, J) points."""
        if self._last is None:
            return {}
        x, zs = self._last
        u, tau = x[:self.n], x[self.n:]
        t = np.concatenate([[0.0], np.cumsum(tau)])
        y = zs @ self.C
        ts = np.repeat(t, 2)[1:-1]
        out = {"/trial/output": ("line", np.column_stack([t, y])),
               "/trial/input": ("line", np.column_stack([ts, np.repeat(u, 2)])),
               "/trial/input_bounds": ("lines", np.array([[[0, -self.alg.u_max], [t[-1], -self.alg.u_max]],
                                                          [[0, self.alg.u_max], [t[-1], self.alg.u_max]]])),
               "/trial/tau": ("points", np.column_stack([np.arange(self.n), tau])),
               "/trial/windows": ("boxes", np.array([[t[k], r, max(t[-1] / (4 * self.n), 1e-3), self.alg.band]
                                                     for k, r in self.alg.waypoints]))}
        ent = np.array(self.alg.filter.entries, float).reshape(-1, 2)
        if ent.size:
            out["/filter"] = ("points", ent)
        return out
