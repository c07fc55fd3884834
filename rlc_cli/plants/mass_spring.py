"""The mass-spring-damper case study of the dissertation's chapter 2 (Sec. 2.5): pure numerics, no I/O.

Continuous time (2.36) (the TRUE plant) and the user's inaccurate model (2.37), both of the form

    z' = A z + B u,   y = C z,   z = (p1, v1, p2, v2),   z(0) = 0,

where the force u acts on mass 2 (state 4 is its velocity) and the output is the position of mass 2. A zero-order
hold with a free sample period tau_k (the SQP-ILC decision variable) gives (2.38)

    z_{k+1} = e^{A tau_k} z_k + Gamma(tau_k) u_k,   Gamma(tau) = int_0^tau e^{A s} ds B,

computed from one matrix exponential expm([[A, B], [0, 0]] tau) = [[e^{A tau}, Gamma(tau)], [0, 1]]. Its
tau-derivatives are d e^{A tau}/d tau = A e^{A tau} and d Gamma/d tau = e^{A tau} B (= A Gamma + B).

Index convention (sec. 2.5): the trial has n = 80 samples, the outputs are y_1..y_n with y_k = C z_k, and the
waypoints (2.39) "41st and 81st sample" are read as y_40 = C z_40 and y_80 = C z_80 (counting y_0).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..core.contracts import PlantSpec
from ..core.schema import (Model, PosFloat)

from dataclasses import dataclass, field

import numpy as np

# (2.36): the true system
A_TRUE = np.array([[0.0, 1.0, 0.0, 0.0],
                   [-1.25, -1.25, 0.25, 1.0],
                   [0.0, 0.0, 0.0, 1.0],
                   [1.0, 4.0, -2.0, -8.0]])
B_TRUE = np.array([0.0, 0.0, 0.0, 2.0])
# (2.37): the user's model
A_MODEL = np.array([[0.0, 1.0, 0.0, 0.0],
                    [-2.0, -2.0, 1.0, 1.0],
                    [0.0, 0.0, 0.0, 1.0],
                    [1.0, 1.0, -2.0, -2.0]])
B_MODEL = np.array([0.0, 0.0, 0.0, 1.0])
C_OUT = np.array([0.0, 0.0, 1.0, 0.0])
Z0 = np.zeros(4)

N_SAMPLES = 80
U_MAX = 40.0
TAU_MAX = 1.0
WAYPOINTS = ((40, 1.0), (80, 0.0))  # (sample index k of y_k = C z_k, target), (2.39)
BAND = 0.2


def _vec(B) -> np.ndarray:
    return np.asarray(B, float).reshape(-1)


def discretise(A, B, tau, derivatives: bool = False):
    """Exact ZOH of z' = A z + B u over tau (2.38) via expm([[A, B], [0, 0]] tau).

    `tau` is a scalar or an array of periods (batched). Returns (Ad, Gamma) with shapes (..., n, n) and (..., n); with
    `derivatives=True` also (dAd, dGamma) = (A Ad, Ad B), the derivatives with respect to tau.
    """
    from scipy.linalg import expm
    A = np.asarray(A, float)
    b = _vec(B)
    n = A.shape[0]
    tau = np.asarray(tau, float)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, b
    E = expm(tau[..., None, None] * M)
    Ad, Gam = E[..., :n, :n], E[..., :n, n]
    if not derivatives:
        return Ad, Gam
    return Ad, Gam, A @ Ad, Ad @ b


def simulate(A, B, C, u, tau, z0=None):
    """States z_0..z_n (n+1, nz) and outputs y_0..y_n (n+1,) for inputs u_k held for tau_k (2.38), y_k = C z_k."""
    u = np.asarray(u, float).reshape(-1)
    tau = np.asarray(tau, float).reshape(-1)
    Ad, Gam = discretise(A, B, tau)
    nz = Ad.shape[-1]
    z = np.zeros((u.size + 1, nz))
    z[0] = Z0[:nz] if z0 is None else np.asarray(z0, float)
    for k in range(u.size):
        z[k + 1] = Ad[k] @ z[k] + Gam[k] * u[k]
    return z, z @ _vec(C)


def output_jacobians(A, B, C, u, tau, z0=None):
    """dy/du and dy/dtau, both (n, n), of the outputs y_1..y_n (row m-1 is y_m) along the states of (A, B).

    With Phi_{m,k+1} = Ad(tau_{m-1}) ... Ad(tau_{k+1}) (Phi_{m,m} = I), for k < m (from (2.38)):

        dy_m/du_k   = C Phi_{m,k+1} Gamma(tau_k),
        dy_m/dtau_k = C Phi_{m,k+1} (A z_{k+1} + B u_k),

    since d/dtau [e^{A tau} z + Gamma(tau) u] = A (e^{A tau} z + Gamma u) + B u; entries with k >= m are zero.
    Computed by the forward sensitivity recursion S_m = Ad_{m-1} S_{m-1} + [new column k = m-1], O(n^2 nz^2).
    Returns (Ju, Jtau, z) with z the simulated states z_0..z_n.
    """
    A = np.asarray(A, float)
    b, c = _vec(B), _vec(C)
    u = np.asarray(u, float).reshape(-1)
    tau = np.asarray(tau, float).reshape(-1)
    n = u.size
    Ad, Gam = discretise(A, b, tau)
    nz = A.shape[0]
    z = np.zeros((n + 1, nz))
    z[0] = Z0[:nz] if z0 is None else np.asarray(z0, float)
    for k in range(n):
        z[k + 1] = Ad[k] @ z[k] + Gam[k] * u[k]
    W = z[1:] @ A.T + np.outer(u, b)  # rows: A z_{k+1} + B u_k
    S = np.zeros((nz, 2 * n))  # columns: dz_m/du_k (k < n), dz_m/dtau_k (k >= n)
    J = np.zeros((n, 2 * n))
    for m in range(1, n + 1):
        if m > 1:
            S[:, :m - 1] = Ad[m - 1] @ S[:, :m - 1]
            S[:, n:n + m - 1] = Ad[m - 1] @ S[:, n:n + m - 1]
        S[:, m - 1] = Gam[m - 1]
        S[:, n + m - 1] = W[m - 1]
        J[m - 1] = c @ S
    return J[:, :n], J[:, n:], z


# --------------------------------------------------------------------------- the restoration target x_bar
def restoration_point(A=A_TRUE, B=B_TRUE, C=C_OUT, n: int = N_SAMPLES, T: float = 1.0, waypoints=WAYPOINTS):
    """x_bar = [u_bar; tau_bar]: tau_bar_k = T/n and u_bar the minimum-norm input with y_k = target at the waypoints.

    With z_0 = 0 and fixed tau the outputs are linear in u, y = (dy/du) u, so u_bar = G^+ r (least squares) with G
    the waypoint rows of dy/du (a choice; on the true plant max|u_bar| is about 14.8, interior to U).
    """
    tau = np.full(n, T / n)
    Ju, _, _ = output_jacobians(A, B, C, np.zeros(n), tau)
    G = np.array([Ju[k - 1] for k, _ in waypoints])
    r = np.array([t for _, t in waypoints], float)
    u_bar = np.linalg.lstsq(G, r, rcond=None)[0]
    return np.concatenate([u_bar, tau])


# --------------------------------------------------------------------------- the time-optimal reference
@dataclass(frozen=True)
class TimeOptimal:
    """Minimum-duration bang-bang control of the true plant under U and the waypoints (docs/metrics.md, "Chapter 2").

    segments: ((u, duration), ...) in time order; t_waypoint: the time of the first waypoint sample (y_40);
    y_waypoints: (y_40, y_80); x: a lifted 80-sample [u; tau] that realises it (40 samples before the waypoint,
    40 after, the segments split evenly); starts: number of local solves tried.
    """

    T: float
    segments: tuple[tuple[float, float], ...]
    t_waypoint: float
    y_waypoints: tuple[float, float]
    x: np.ndarray
    starts: int

    @property
    def n_switches(self) -> int:
        return len(self.segments) - 1


def _pieces_outputs(A, B, C, u, d, iw):
    """y after piece iw (the waypoint) and at the end, with gradients, for piecewise-constant u over durations d."""
    Ju, Jt, z = output_jacobians(A, B, C, u, d)
    y = z @ _vec(C)
    return np.array([y[iw + 1], y[-1]]), np.vstack([Jt[iw], Jt[-1]])


def _solve_pieces(A, B, C, signs, iw, d0, u_max, band, targets):
    from scipy.optimize import minimize
    u = u_max * np.asarray(signs, float)
    lo = np.array([targets[0] - band, targets[1] - band])
    hi = np.array([targets[0] + band, targets[1] + band])

    def cons_f(d):
        y, _ = _pieces_outputs(A, B, C, u, d, iw)
        return np.concatenate([y - lo, hi - y])

    def cons_j(d):
        _, G = _pieces_outputs(A, B, C, u, d, iw)
        return np.vstack([G, -G])

    res = minimize(lambda d: d.sum(), d0, jac=lambda d: np.ones_like(d), method="SLSQP",
                   bounds=[(0.0, 2.0)] * len(d0), constraints=[{"type": "ineq", "fun": cons_f, "jac": cons_j}],
                   options={"maxiter": 300, "ftol": 1e-12})
    d = np.maximum(res.x, 0.0)
    viol = max(0.0, float(-cons_f(d).min()))
    return d, viol


def time_optimal_reference(A=A_TRUE, B=B_TRUE, C=C_OUT, u_max: float = U_MAX, band: float = BAND,
                           waypoints=WAYPOINTS, n: int = N_SAMPLES, max_switches: int = 3, starts: int = 4,
                           seed: int = 0, tol: float = 1e-9) -> TimeOptimal:
    """min sum(tau) s.t. |u| <= u_max, tau >= 0, |y_40 - 1| <= band, |y_80| <= band on (A, B, C).

    With free tau_k the 80-sample problem can place the waypoint sample and the switches anywhere, so it equals the
    continuous-time problem with one interior waypoint time. We search bang-bang controls u = +-u_max: for each number
    of switches (0..max_switches), first sign and segment holding the waypoint, the segment containing the waypoint is
    split in two pieces of equal sign, and SLSQP optimises the piece durations (exact expm dynamics, analytic
    gradients from `output_jacobians`) from `starts` random initial durations. The best feasible result is returned.
    `fine_grid_min_duration` checks it against an exact LP bound over all (not only bang-bang) inputs on a fine grid.
    """
    (k1, r1), (k2, r2) = waypoints
    rng = np.random.default_rng(seed)
    best = None
    tried = 0
    for nsw in range(max_switches + 1):
        nseg = nsw + 1
        for s0 in (1.0, -1.0):
            seg_signs = [s0 * (-1.0) ** i for i in range(nseg)]
            for w in range(nseg):
                signs = seg_signs[:w + 1] + seg_signs[w:]  # segment w split at the waypoint
                for _ in range(starts):
                    d0 = rng.uniform(0.02, 0.3, len(signs))
                    tried += 1
                    d, viol = _solve_pieces(A, B, C, signs, w, d0, u_max, band, (r1, r2))
                    if viol > tol:
                        continue
                    if best is None or d.sum() < best[0] - 1e-12:
                        best = (float(d.sum()), signs, w, d)
    if best is None:
        raise RuntimeError("time_optimal_reference: no feasible bang-bang control found")
    T, signs, w, d = best
    # merge pieces into segments (equal consecutive signs, drop empty pieces)
    segs: list[list[float]] = []
    for s, dk in zip(signs, d):
        if dk <= 1e-12:
            continue
        if segs and segs[-1][0] == s * u_max:
            segs[-1][1] += dk
        else:
            segs.append([s * u_max, float(dk)])
    t_w = float(d[:w + 1].sum())
    x = _lift_pieces(signs, d, w, u_max, k1, k2 - k1)
    z, y = simulate(A, B, C, x[:n], x[n:])
    return TimeOptimal(T=T, segments=tuple((float(a), float(b)) for a, b in segs), t_waypoint=t_w,
                       y_waypoints=(float(y[k1]), float(y[k2])), x=x, starts=tried)


def _lift_pieces(signs, d, w, u_max, n1, n2):
    """80-sample [u; tau] for pieces (signs, d) with the waypoint after piece w: n1 samples before it, n2 after."""
    def split(sg, dd, m):
        # m samples over the pieces: one sample per nonempty piece, the rest proportional to duration
        keep = [i for i in range(len(dd)) if dd[i] > 1e-12] or [0]
        cnt = np.ones(len(keep), int)
        extra = m - len(keep)
        if extra < 0:
            raise ValueError("more pieces than samples")
        share = np.array([dd[i] for i in keep]) / max(sum(dd[i] for i in keep), 1e-300)
        add = np.floor(share * extra).astype(int)
        add[np.argmax(share)] += extra - add.sum()
        cnt += add
        u, tau = [], []
        for i, c in zip(keep, cnt):
            u += [sg[i] * u_max] * c
            tau += [dd[i] / c] * c
        return u, tau

    u1, t1 = split(signs[:w + 1], d[:w + 1], n1)
    u2, t2 = split(signs[w + 1:], d[w + 1:], n2)
    return np.array(u1 + u2 + t1 + t2, float)


def _markov(A, B, C, h, N):
    """Markov parameters C Ad^m Gamma (m = 0..N-1) of the ZOH with step h."""
    Ad, Gam = discretise(A, B, h)
    out = np.empty(N)
    v = Gam.copy()
    c = _vec(C)
    for m in range(N):
        out[m] = c @ v
        v = Ad @ v
    return out


def _max_y1_given_y2(g1, g2, u_max, band2, target2=0.0):
    """max g1.u s.t. |u| <= u_max, |g2.u - target2| <= band2 (target2 = 0) by its exact Lagrange dual
    min_l u_max ||g1 - l g2||_1 + band2 |l|, a convex piecewise-linear function minimised at a breakpoint."""
    nz = np.abs(g2) > 1e-300
    lam = np.concatenate([[0.0], g1[nz] / g2[nz]])
    vals = u_max * np.abs(g1[None, :] - lam[:, None] * g2[None, :]).sum(axis=1) + band2 * np.abs(lam)
    return float(vals.min())


def _grid_feasible(A, B, C, T, N, u_max, band, targets):
    h = T / N
    mk = _markov(A, B, C, h, N)
    g2 = mk[::-1].copy()  # y_N = sum_k C Ad^{N-1-k} Gamma u_k
    r1 = targets[0]
    for iw in range(1, N):
        g1 = np.zeros(N)
        g1[:iw] = mk[:iw][::-1]
        # by the symmetry u -> -u the reachable y_iw (given |y_N| <= band) is [-hi, hi]
        if _max_y1_given_y2(g1, g2, u_max, band) >= r1 - band - 1e-12:
            return True
    return False


def fine_grid_min_duration(A=A_TRUE, B=B_TRUE, C=C_OUT, N: int = 200, u_max: float = U_MAX, band: float = BAND,
                           targets=(1.0, 0.0), lo: float = 0.2, hi: float = 1.0, tol: float = 1e-5) -> float:
    """Direct check of the time-optimal duration, over ALL inputs (not only bang-bang) on a uniform grid.

    For a horizon T split in N equal ZOH steps and the waypoint at any grid step iw, the outputs are linear in u;
    the problem "exists |u| <= u_max with |y_iw - 1| <= band, |y_N| <= band" is decided exactly by an LP (solved
    through its one-dimensional dual). Bisection on T gives the grid's minimum duration, an upper bound on the
    continuous optimum T* that tends to it as N grows (grid-restricted switch and waypoint times). Assumes
    targets[1] = 0 (the symmetric case of the case study).
    """
    if targets[1] != 0.0:
        raise ValueError("fine_grid_min_duration assumes the final target 0")
    if not _grid_feasible(A, B, C, hi, N, u_max, band, targets):
        raise ValueError(f"infeasible at T = {hi}")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if _grid_feasible(A, B, C, mid, N, u_max, band, targets):
            hi = mid
        else:
            lo = mid
    return hi


# --------------------------------------------------------------------------- the plant for the runner
@dataclass(frozen=True)
class SampledModel:
    """The user's continuous-time model z' = A z + B u, y = C z sampled with a free period (input [u, tau]): what
    SQP-ILC knows (`problem().model`): the matrices, their output Jacobians along the model's own states
    (`output_jacobians`) and the restoration target x_bar (built on the true plant, which the method
    assumes 'known')."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: float  # nominal period (the time axis only; tau is a decision)
    state_names: tuple = ("p1", "v1", "p2", "v2")
    input_names: tuple = ("u", "tau")
    param_names: tuple = ()
    meta: dict | None = None
    x_bar: np.ndarray | None = None
    # tau is the free sample period (sec. 2.5: the input [u, tau])
    units: dict = field(default_factory=lambda: {"p1": "m", "v1": "m/s", "p2": "m", "v2": "m/s", "u": "N",
                                                 "tau": "s", "y": "m"})

    def output_jacobians(self, u, tau, z0=None):
        """(dy/du, dy/dtau, z) of the outputs y_1..y_n along the states of (A, B) (module `output_jacobians`)."""
        return output_jacobians(self.A, self.B, self.C, u, tau, z0)

    @property
    def n(self) -> int:
        return 4

    @property
    def m(self) -> int:
        return 2

    @property
    def p(self) -> int:
        return 0


class MassSpringCfg(Model):
    """Ch. 2 mass-spring-damper (rlc_cli/plants/mass_spring.py): true (2.36) vs model (2.37), free sample periods."""

    name: Literal["mass_spring_damper"]
    description: str = ""
    n_samples: Annotated[int, Field(ge=2, le=1000)] = 80
    u_max: PosFloat = 40.0
    tau_max: PosFloat = 1.0
    waypoints: list[tuple[int, float]] = [(40, 1.0), (80, 0.0)]  # (k of y_k = C z_k, target), (2.39)
    band: PosFloat = 0.2
    T0: PosFloat = 1.0  # the initial trial duration: tau_k = T0 / n, u = 0

    def n_params(self, effects=None) -> int:
        return 0

    def theta_true0(self, effects=None) -> np.ndarray:
        return np.zeros(0)

    def default_prior(self, effects=None):
        return np.zeros(0), np.zeros(0)

    def sizes(self) -> tuple[int, int]:
        """(states, inputs): the two masses' positions and velocities; (u, tau)."""
        return 4, 2

    @model_validator(mode="after")
    def _check(self):
        ks = [k for k, _ in self.waypoints]
        if not self.waypoints or any(not 1 <= k <= self.n_samples for k in ks) or len(set(ks)) != len(ks):
            raise ValueError(f"waypoints: sample indices must be distinct and in 1..n_samples={self.n_samples} "
                             f"(got {ks})")
        if self.T0 / self.n_samples > self.tau_max:
            raise ValueError(f"T0: {self.T0} s over {self.n_samples} samples exceeds tau_max={self.tau_max}")
        return self


class MassSpringDamper:
    """The TRUE mass-spring-damper (2.36) as a runner plant: one trial = n_samples steps with input
    u = [force, tau] (force held for tau seconds, exact ZOH (2.38)); z_0 = 0 before every trial; deterministic."""

    name = "mass_spring_damper"
    Config = MassSpringCfg
    spec = PlantSpec(offers={"stage_cost", "duration", "check_run"}, parameter="none",
                     paired_only="learns over trials", reset="reset",
                     reset_reason="starts every trial at rest (z_0 = 0)")
    state_names = ("p1", "v1", "p2", "v2")  # positions and velocities of mass 1 and mass 2 (force on mass 2)
    input_names = ("u", "tau")

    @classmethod
    def build(cls, cfg, scenario, run):
        return cls(cfg.n_samples, cfg.u_max, cfg.tau_max, [tuple(w) for w in cfg.waypoints], cfg.band, T0=cfg.T0)

    @classmethod
    def check_run(cls, cfg, run) -> None:
        """One trial is one pass of the n samples."""
        if run.runner.steps != cfg.n_samples:
            raise ValueError(f"runner.steps: one trial has plant.n_samples={cfg.n_samples} samples (got "
                             f"{run.runner.steps})")

    def __init__(self, n_samples: int = N_SAMPLES, u_max: float = U_MAX, tau_max: float = TAU_MAX,
                 waypoints=WAYPOINTS, band: float = BAND, T0: float = 1.0):
        self.n_samples, self.u_max, self.tau_max = int(n_samples), float(u_max), float(tau_max)
        self.T0 = float(T0)  # the first trial's duration the controller starts from (problem.economic)
        self.waypoints = tuple((int(k), float(r)) for k, r in waypoints)
        self.band = float(band)
        self.A, self.B, self.C = A_TRUE.copy(), B_TRUE.copy(), C_OUT.copy()
        self.A_model, self.B_model = A_MODEL.copy(), B_MODEL.copy()
        self.model = SampledModel(self.A_model, self.B_model, self.C, 1.0 / self.n_samples,
                                  x_bar=restoration_point(self.A, self.B, self.C, self.n_samples, 1.0, self.waypoints))
        self.x0 = Z0.copy()
        self.u_lo = np.array([-self.u_max, 0.0])
        self.u_hi = np.array([self.u_max, self.tau_max])

    def initial_state(self) -> np.ndarray:
        return self.x0.copy()

    def theta_true(self, t: float) -> np.ndarray:
        return np.zeros(0)

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), self.u_lo, self.u_hi)

    def duration(self, u) -> float:
        return float(np.asarray(u, float)[1])

    def output(self, x) -> float:
        return float(self.C @ np.asarray(x, float))

    def simulate(self, x, u, t, rng=None):
        """(z_next, w): exact ZOH of the true plant over tau = u[1] with the force u[0] (both saturated); w = 0."""
        f, tau = self.saturate(u)
        Ad, Gam = discretise(self.A, self.B, tau)
        return Ad @ np.asarray(x, float) + Gam * f, np.zeros(4)

    def model_matrices(self) -> SampledModel:
        """The user's model (2.37) as a learning controller may use it: `problem().model` (A_m, B_m, C, the output
        Jacobians, x_bar)."""
        return self.model

    def restoration_point(self) -> np.ndarray:
        """The restoration target x_bar (built on the TRUE plant, which the method assumes 'known')."""
        return self.model.x_bar.copy()

    def stage_cost(self, x, u, x_prev, t: float) -> float:
        """The ILC cost J = tau'tau (sec. 2.5) per sample: tau_k^2 (the trial's cost is their sum)."""
        return float(np.asarray(u, float)[1]) ** 2

    def problem(self):
        """What SQP-ILC may know: the user MODEL (2.37) (gradients), the boxes U x T, no parameter set."""
        from ..core.contracts import ControlProblem
        from ..core.models import Constraints
        from ..core.polytope import Polytope
        G = np.vstack([np.eye(2), -np.eye(2)])
        cons = Constraints(np.zeros((4, 4)), G, np.concatenate([self.u_hi, -self.u_lo]),
                           names=("u<=max", "tau<=max", "u>=-max", "tau>=0"),
                           scale=np.concatenate([self.u_hi - self.u_lo] * 2))
        inf = np.full(4, np.inf)
        return ControlProblem(model=self.model, constraints=cons, theta_lo=np.zeros(0), theta_hi=np.zeros(0),
                              W=Polytope.box(np.zeros(4), np.zeros(4)), x_ref=np.zeros(4), x_bounds=(-inf, inf),
                              u_bounds=(self.u_lo.copy(), self.u_hi.copy()), Q=np.zeros((4, 4)), R=np.zeros((2, 2)),
                              economic={"cost": "tau'tau", "waypoints": self.waypoints, "band": self.band,
                                        "n_samples": self.n_samples, "T0": self.T0})

    def initial_input(self) -> np.ndarray:
        """x_0 = [0; 1/n ... 1/n] (a 1 s trial)."""
        return np.concatenate([np.zeros(self.n_samples), np.full(self.n_samples, 1.0 / self.n_samples)])
