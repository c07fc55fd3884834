"""Offline design shared by the tube methods (thesis eq. 2.19, secs. 2.5-2.7; docs/design-notes.md, "Offline design").

* `sdp_gain`: pre-stabilising K and terminal weight P from the SDP (thesis eq. 2.19),
      max log det X  s.t.  [[X, (A_j X + B_j Y)^T, X Q^1/2, Y^T R^1/2], [A_j X + B_j Y, X, 0, 0],
                            [Q^1/2 X, 0, I, 0], [R^1/2 Y, 0, 0, I]] >= 0  at every vertex th_j of Theta_0,
                           [[1, F_r X + G_r Y], [., X]] >= 0  for every constraint row r,
      P = X^-1, K = Y X^-1.
* `lambda_contractive_set`: X0 = {x : H_x x <= 1} with H_x A_cl(th_j) x <= lam for x in X0, by the
  recursion Omega_{i+1} = Omega_i ∩ {x : H_Omega_i A_cl(th_j) x <= lam h_Omega_i}.
* constants: c_r = max_{X0} (F+GK)_r x, lam = max_{j,i} max_{X0} [H_x]_i A_cl(th_j) x,
  w_tilde_i = max_W [H_x]_i w, w_bar = max_i w_tilde_i, rho(th_bar), L_B.

Everything here takes arrays and returns arrays; the runner caches the result in `runner.cache_dir` (keyed by a hash
of plant + uncertainty + method config) and copies it into the run's `design.json`.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import asdict, dataclass, fields

import numpy as np

from .models import AffineModel, Constraints
from .polytope import Polytope, unit_cube_vertices


class DesignError(RuntimeError):
    """An offline design step has no solution for the given data (named in the message)."""


# ---------------------------------------------------------------------------------------------- SDP (2.19)
def sdp_gain(A_list, B_list, Q, R, Fn, Gn, rate: float | None = None,
             solver: str = "CLARABEL") -> tuple[np.ndarray, np.ndarray]:
    """K, P from SDP (2.19). Fn x + Gn u <= 1 are the constraints normalised about the design equilibrium.

    `rate` (optional, in (0, 1)) adds the ellipsoidal contraction LMI [[rate^2 X, (A_j X + B_j Y)^T], [., X]] >= 0,
    i.e. A_cl(th_j)^T P A_cl(th_j) <= rate^2 P at every vertex: it bounds the joint spectral radius of A_cl over
    Theta_0 by `rate`, which a lambda-contractive X0 with lambda > rate needs (plain (2.19) maximises the
    ellipsoid volume and tends to return soft gains whose contraction is too slow for lambda = 0.6)."""
    import cvxpy as cp
    from scipy.linalg import sqrtm
    n, m = B_list[0].shape
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    Qh = np.real(sqrtm(np.asarray(Q, float)))
    Rh = np.real(sqrtm(np.asarray(R, float)))
    cons = []
    for A, B in zip(A_list, B_list):
        AXBY = A @ X + B @ Y
        M = cp.bmat([
            [X, AXBY.T, X @ Qh, Y.T @ Rh],
            [AXBY, X, np.zeros((n, n)), np.zeros((n, m))],
            [Qh @ X, np.zeros((n, n)), np.eye(n), np.zeros((n, m))],
            [Rh @ Y, np.zeros((m, n)), np.zeros((m, n)), np.eye(m)],
        ])
        cons.append(0.5 * (M + M.T) >> 0)
        if rate is not None:
            C = cp.bmat([[rate ** 2 * X, AXBY.T], [AXBY, X]])
            cons.append(0.5 * (C + C.T) >> 0)
    for r in range(Fn.shape[0]):
        row = cp.reshape(Fn[r] @ X + Gn[r] @ Y, (1, n), order="C")
        M = cp.bmat([[np.ones((1, 1)), row], [row.T, X]])
        cons.append(0.5 * (M + M.T) >> 0)
    prob = cp.Problem(cp.Maximize(cp.log_det(X)), cons)
    with warnings.catch_warnings():  # the status is checked below; "inaccurate" solutions are checked by the caller
        warnings.simplefilter("ignore", UserWarning)
        try:
            prob.solve(solver=solver)
        except cp.SolverError:
            prob.solve(solver="SCS", eps=1e-9, max_iters=200000)
    if prob.status not in ("optimal", "optimal_inaccurate") or X.value is None:
        raise DesignError(f"SDP (2.19) for K, P is {prob.status}: no common Lyapunov function over Theta_0 "
                          "satisfies the constraints (check Q, R, the prior set and the constraint bounds)")
    Xv = 0.5 * (X.value + X.value.T)
    P = np.linalg.inv(Xv)
    P = 0.5 * (P + P.T)
    K = Y.value @ P
    return K, P


def lyapunov_residual(Acl, P, Q, K, R) -> np.ndarray:
    """A_cl^T P A_cl + Q + K^T R K - P (negative semidefinite is Assumption 2)."""
    return Acl.T @ P @ Acl + Q + K.T @ R @ K - P


# ---------------------------------------------------------------------------------------------- X0
def lambda_contractive_set(Acl_list, H0, lam: float, max_iter: int = 100, max_facets: int = 200,
                           time_limit: float = 60.0) -> np.ndarray:
    """Maximal lam-contractive subset of {H0 x <= 1} for all A_cl in Acl_list (normalised H_x, rhs 1).
    Gives up with a DesignError after `time_limit` seconds (high-dimensional models: the facet count explodes)."""
    import time
    t0 = time.perf_counter()
    H = Polytope(H0, np.ones(H0.shape[0])).remove_redundant().H
    for _ in range(max_iter):
        if time.perf_counter() - t0 > time_limit:
            raise DesignError(f"lambda-contractive X0 not found within {time_limit:.0f} s (lambda={lam}, "
                              f"{H.shape[0]} facets so far in {H.shape[1]} dimensions): intractable for this model")
        new_rows = np.vstack([H @ Acl / lam for Acl in Acl_list])
        P = Polytope(np.vstack([H, new_rows]), np.ones(H.shape[0] + new_rows.shape[0])).remove_redundant()
        Hn = P.H / P.h[:, None]
        if Hn.shape[0] > max_facets:
            raise DesignError(f"lambda-contractive X0 needs more than {max_facets} facets (lambda={lam}); "
                              "raise the bound or lambda")
        if _same_rows(Hn, H):
            return Hn
        H = Hn
    raise DesignError(f"lambda-contractive X0 did not converge in {max_iter} iterations (lambda={lam} may be "
                      "below the joint spectral radius of A_cl over Theta_0)")


def _same_rows(H1: np.ndarray, H2: np.ndarray, tol: float = 1e-9) -> bool:
    if H1.shape != H2.shape:
        return False
    return all(np.any(np.all(np.abs(H2 - r) < tol * max(1.0, np.abs(r).max()), axis=1)) for r in H1)


def tightening(H_x, FK) -> np.ndarray:
    """c_r = max_{x in X0} (F + G K)_r x."""
    return Polytope(H_x, np.ones(H_x.shape[0])).support_rows(FK)


def contraction(H_x, Acl_list, rowwise: bool = False):
    """lam = max_j max_i max_{x in X0} [H_x]_i A_cl(th_j) x (rowwise: the vector over i)."""
    X0 = Polytope(H_x, np.ones(H_x.shape[0]))
    vals = np.array([X0.support_rows(H_x @ Acl) for Acl in Acl_list])  # (n_vert, n_H)
    return vals.max(axis=0) if rowwise else float(vals.max())


def w_tilde(H_x, W: Polytope) -> np.ndarray:
    """w_tilde_i = max_{w in W} [H_x]_i w."""
    return W.support_rows(H_x)


def parametric_lipschitz(H_x, model: AffineModel, K) -> float:
    """L_B = max_i max_j max_{x in X0} [H_x]_i D(x, K x) e_j  (Köhler; e_j vertices of the unit hypercube B).

    D(x, K x) has columns (A_r + B_r K) x (the affine E_r part is the tube centre's, not the shape's)."""
    X0 = Polytope(H_x, np.ones(H_x.shape[0]))
    best = -np.inf
    for e in unit_cube_vertices(model.p):
        M = sum(e[r] * (model.A[r] + model.B[r] @ K) for r in range(model.p))
        best = max(best, float(X0.support_rows(H_x @ M).max()))
    return best


# ---------------------------------------------------------------------------------------------- block design
def block_design(model: AffineModel, cons: Constraints, theta_vertices, x_ref, theta_design, blocks, T, Q, R,
                 lam: float, pole: float, shares, x_bounds, u_bounds, max_facets: int = 200,
                 time_limit: float = 60.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K, P and a product X0 for a model that decouples into blocks under virtual inputs v = T u.

    For the 12-state quadrotor with v = (collective thrust, roll, pitch, yaw torque accelerations) the hover model
    splits exactly into (z, vz) <- v_1, (y, vy, roll, p) <- v_2, (x, vx, pitch, q) <- v_3, (yaw, r) <- v_4. Block b
    (states S_b, virtual input j_b) gets a pole-placement gain K_b (real poles pole * linspace(1, 0.8)), so
    A_cl = A + B T^-1 K_v is block diagonal (wherever theta leaves the blocks decoupled), and its own
    lam-contractive set X0_b (the recursion of `lambda_contractive_set` in dim S_b, over the vertices of Theta_0)
    inside its state bounds and the share `shares[b]` of every input's margin, |[T^-1]_{i j_b} K_b x_b| <=
    shares[b] (u_i bound - u_d,i). X0 = X0_1 x ... x X0_B then satisfies the bounds (sum of shares <= 1; every row of
    `cons` is checked by LP) and
    has sum_b facets(X0_b) facets, where the joint 12-D recursion needs hundreds. The contraction of the
    product over Theta_0 (coupling included) is checked by `design_tube`, not assumed.
    P: the smallest-trace common Lyapunov weight, A_cl(th_j)^T P A_cl(th_j) - P + Q + K^T R K <= 0 at every vertex.
    Returns (K, P, H_x) in deviation coordinates (H_x (x - x_ref) <= 1)."""
    import cvxpy as cp
    from scipy.signal import place_poles
    x_ref = np.asarray(x_ref, float)
    lo_x, hi_x = (np.asarray(b, float) for b in x_bounds)
    lo_u, hi_u = (np.asarray(b, float) for b in u_bounds)
    u_d = model.steady_input(theta_design, x_ref)
    if np.any(u_d <= lo_u) or np.any(u_d >= hi_u) or np.any(x_ref <= lo_x) or np.any(x_ref >= hi_x):
        raise DesignError("block design: the reference/hover point is not strictly inside the bounds")
    T = np.asarray(T, float)
    Ti = np.linalg.inv(T)
    shares = np.asarray(shares, float)
    if len(shares) != len(blocks) or np.any(shares <= 0) or shares.sum() > 1 + 1e-12:
        raise DesignError(f"block design: shares {shares.tolist()} must be positive, one per block, sum <= 1")
    n, m = model.n, model.m
    Kv = np.zeros((m, n))
    H_blocks = []
    for b, (S, j) in enumerate(blocks):
        S = list(S)
        A_b = model.A_of(theta_design)[np.ix_(S, S)]
        B_b = (model.B_of(theta_design) @ Ti)[np.ix_(S, [j])]
        poles = pole * np.linspace(1.0, 0.8, len(S))
        K_b = -place_poles(A_b, B_b, poles).gain_matrix
        Kv[j, S] = K_b[0]
        Acl_b = [model.A_of(t)[np.ix_(S, S)] + (model.B_of(t) @ Ti)[np.ix_(S, [j])] @ K_b for t in theta_vertices]
        rows = []
        for k, i in enumerate(S):
            e = np.zeros(len(S))
            e[k] = 1.0
            rows += [e / (hi_x[i] - x_ref[i]), -e / (x_ref[i] - lo_x[i])]
        for i in range(m):
            g = Ti[i, j] * K_b[0]
            if np.any(g != 0):
                rows += [g / (shares[b] * (hi_u[i] - u_d[i])), -g / (shares[b] * (u_d[i] - lo_u[i]))]
        H_b = lambda_contractive_set(Acl_b, np.array(rows), lam, max_facets=max_facets, time_limit=time_limit)
        H_full = np.zeros((H_b.shape[0], n))
        H_full[:, S] = H_b
        H_blocks.append(H_full)
    K = Ti @ Kv
    H_x = np.vstack(H_blocks)
    margin = cons.f - cons.F @ x_ref - cons.G @ u_d  # the product is built from the bounds: check every row
    over = tightening(H_x, cons.F + cons.G @ K) - margin
    if np.any(over > 1e-9 * np.maximum(1.0, np.abs(margin))):
        raise DesignError(f"block design: X0 leaves constraint rows {np.flatnonzero(over > 0).tolist()} (the "
                          "blocks see only the state and input bounds)")
    Qm, Rm = np.asarray(Q, float), np.asarray(R, float)
    Pv = cp.Variable((n, n), symmetric=True)
    Sq = Qm + K.T @ Rm @ K
    lmis = []
    for t in theta_vertices:
        Acl = model.A_of(t) + model.B_of(t) @ K
        M = Acl.T @ Pv @ Acl - Pv + Sq
        lmis.append(0.5 * (M + M.T) << 0)
    prob = cp.Problem(cp.Minimize(cp.trace(Pv)), lmis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        prob.solve(solver="CLARABEL")
    if prob.status not in ("optimal", "optimal_inaccurate") or Pv.value is None:
        raise DesignError(f"block design: no common Lyapunov terminal weight over Theta_0 ({prob.status})")
    P = 0.5 * (Pv.value + Pv.value.T)
    return K, P, H_x


# ---------------------------------------------------------------------------------------------- LC design
@dataclass
class TubeDesign:
    """Offline quantities for the lambda-contractive tube (and the nominal MPC's K, P)."""

    K: np.ndarray
    P: np.ndarray
    H_x: np.ndarray
    vertices: np.ndarray  # of X0 (empty if not enumerated)
    c: np.ndarray
    lam: float
    lam_rows: np.ndarray
    w_tilde: np.ndarray
    w_bar: float
    L_B: float
    L_B_rows: np.ndarray
    a_f: float  # terminal set {H_x (x - x_ref) + s <= a_f}
    terminal_lhs: float  # invariance check at the prior (<= a_f means invariant)
    eta_invariant: float  # the terminal set is invariant for every eta <= this (nan: not checked; -1: never)
    s_stationary: float  # tube size the tube converges to at the reference with the prior set (must be < a_f)
    lyapunov_max_eig: float
    sdp_source: str

    def to_json(self) -> dict:
        d = asdict(self)
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}

    @staticmethod
    def from_json(d: dict) -> "TubeDesign":
        arr = {"K", "P", "H_x", "vertices", "c", "lam_rows", "w_tilde", "L_B_rows"}
        names = {f.name for f in fields(TubeDesign)}
        vals = {k: (np.asarray(v, float) if k in arr else (float("nan") if v is None else v))
                for k, v in d.items() if k in names}
        if vals["vertices"].size == 0:
            vals["vertices"] = np.zeros((0, vals["K"].shape[1]))
        return TubeDesign(**vals)

    @property
    def terminal_invariant(self) -> bool:
        return bool(self.terminal_lhs <= self.a_f + 1e-12)

    def rho_kohler(self, model: AffineModel, theta_bar) -> np.ndarray:
        """rho_i(th_bar) = max_{x in X0} [H_x]_i A_cl(th_bar) x, exact through the X0 vertices."""
        Acl = model.A_of(theta_bar) + model.B_of(theta_bar) @ self.K
        return (self.H_x @ Acl @ self.vertices.T).max(axis=1)


def design_hash(payload: dict) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=lambda a: np.asarray(a).tolist())
                          .encode()).hexdigest()[:16]


def design_tube(model: AffineModel, cons: Constraints, theta_vertices: np.ndarray, W: Polytope, Q, R, x_ref,
                theta_design, lam: float, eta0: float, max_facets: int = 200, enumerate_vertices: bool = True,
                sdp_rate: float | None = None, K=None, P=None, H_x=None, eta_widths=None) -> TubeDesign:
    """K, P (SDP), X0 (lambda-contractive), c, w, L_B and the terminal scaling a_f for the LC tube.

    Design coordinates: dx = x - x_ref, du = u - u_d with u_d = u_ss(theta_design, x_ref); the constraints become
    F dx + G du <= f - F x_ref - G u_d (normalised to 1 for the SDP and X0). K, P, H_x may be given (e.g. the
    thesis author's constants) to skip the corresponding step. eta_widths (one prior width per parameter, a box
    Theta_0) sharpens the stationary tube; eta0 (the largest width) bounds it otherwise.
    """
    x_ref = np.asarray(x_ref, float)
    u_d = model.steady_input(theta_design, x_ref)
    f_dev = cons.f - cons.F @ x_ref - cons.G @ u_d
    if np.any(f_dev <= 0):
        raise DesignError("the reference/hover point is not strictly inside the constraints: "
                          f"margins {np.round(f_dev, 6).tolist()}")
    Fn, Gn = cons.F / f_dev[:, None], cons.G / f_dev[:, None]
    A_list = [model.A_of(t) for t in theta_vertices]
    B_list = [model.B_of(t) for t in theta_vertices]
    source = "given"
    if K is None or P is None:
        K, P = sdp_gain(A_list, B_list, Q, R, Fn, Gn, rate=sdp_rate)
        source = "sdp"
    K = np.atleast_2d(np.asarray(K, float))
    P = np.asarray(P, float)
    Acl_list = [A + B @ K for A, B in zip(A_list, B_list)]
    lyap = max(float(np.linalg.eigvalsh(lyapunov_residual(Acl, P, Q, K, R)).max()) for Acl in Acl_list)
    FK = Fn + Gn @ K
    computed_X0 = H_x is None
    if computed_X0:
        H_x = lambda_contractive_set(Acl_list, FK, lam, max_facets=max_facets)
    H_x = np.asarray(H_x, float)
    X0 = Polytope(H_x, np.ones(H_x.shape[0]))
    if not X0.is_bounded():
        raise DesignError("X0 is unbounded: add state bounds to the constraints")
    verts = X0.vertices() if (enumerate_vertices and model.n <= 4) else np.zeros((0, model.n))
    c = tightening(H_x, cons.F + cons.G @ K)  # in the original (unnormalised) constraint units
    lam_rows = contraction(H_x, Acl_list, rowwise=True)
    if source == "sdp" and lyap > 1e-6 * max(1.0, float(np.abs(P).max())):
        raise DesignError(f"the SDP (2.19) solution violates the Lyapunov decrease (max eigenvalue {lyap:.3g}): "
                          "A(theta) + B(theta) K cannot be made stable over Theta_0 within the constraints")
    if float(lam_rows.max()) >= 1.0 or (computed_X0 and float(lam_rows.max()) > lam + 1e-6):
        raise DesignError(f"X0 contracts only by {float(lam_rows.max()):.4g} over Theta_0 (asked for lambda = "
                          f"{lam}): the closed loop is not lambda-contractive")
    wt = w_tilde(H_x, W)
    # Köhler's L_B, rowwise
    LB_rows = np.full(H_x.shape[0], -np.inf)
    for e in unit_cube_vertices(model.p):
        M = sum(e[r] * (model.A[r] + model.B[r] @ K) for r in range(model.p))
        LB_rows = np.maximum(LB_rows, X0.support_rows(H_x @ M) if verts.size == 0 else (H_x @ M @ verts.T).max(1))
    # terminal scaling: a_f c_r + G_r u_ss(th) <= f_r - F_r x_ref for all th in Theta_0 (constraint admissible)
    uss = np.array([model.steady_input(t, x_ref) for t in theta_vertices])
    slack = np.min(cons.f[None, :] - (cons.F @ x_ref)[None, :] - uss @ cons.G.T, axis=0)
    pos = c > 1e-12
    a_f = float(min(1.0, np.min(slack[pos] / c[pos]))) if np.any(pos) else 1.0
    if a_f <= 0:
        raise DesignError("no constraint-admissible terminal set: the hover input leaves the input bounds")
    args = (model, H_x, K, verts, float(lam_rows.max()), float(wt.max()))
    term = terminal_lhs(*args, eta0, theta_vertices, x_ref, a_f) if verts.size else float("nan")
    eta_inv = float("nan")
    if verts.size:  # the LHS is non-decreasing in eta: bisection for the largest invariant eta
        if term <= a_f:
            eta_inv = eta0
        elif terminal_lhs(*args, 0.0, theta_vertices, x_ref, a_f) > a_f:
            eta_inv = -1.0
        else:
            lo_e, hi_e = 0.0, eta0
            for _ in range(40):
                mid = 0.5 * (lo_e + hi_e)
                lo_e, hi_e = (mid, hi_e) if terminal_lhs(*args, mid, theta_vertices, x_ref, a_f) <= a_f else (lo_e, mid)
            eta_inv = lo_e
    s_inf = stationary_tube(model, H_x, float(lam_rows.max()), float(wt.max()),
                            eta0 if eta_widths is None else eta_widths, theta_design, x_ref)
    return TubeDesign(K=K, P=P, H_x=H_x, vertices=verts, c=c, lam=float(lam_rows.max()), lam_rows=lam_rows,
                      w_tilde=wt, w_bar=float(wt.max()), L_B=float(LB_rows.max()), L_B_rows=LB_rows, a_f=a_f,
                      terminal_lhs=term, eta_invariant=eta_inv, s_stationary=s_inf, lyapunov_max_eig=lyap,
                      sdp_source=source)


def stationary_tube(model: AffineModel, H_x, lam: float, w_bar: float, eta, theta_bar, x_ref) -> float:
    """s_inf = (w_bar + max_{i,j} [H_x]_i D(x_ref, u_ss(th_bar)) diag(eta) e_j) / (1 - lam): the size the LC tube
    settles to while the system rests at the reference and the set is still the prior (eta: the width, or one width
    per parameter for a box). A tube MPC is infeasible near the reference unless s_inf < a_f."""
    if lam >= 1.0:
        return float("inf")
    uss = model.steady_input(theta_bar, x_ref)
    Dm = model.regressor(x_ref, uss)
    return max(0.0, (w_bar + _growth(H_x, Dm, eta)) / (1.0 - lam))


def _growth(H_x, Dm, eta) -> float:
    """max_{i,j} [H_x]_i Dm diag(eta) e_j over the vertices e_j of B (eta scalar or one width per parameter)."""
    eta = np.broadcast_to(np.asarray(eta, float), (Dm.shape[1],))
    return max(float(np.max(H_x @ Dm @ (eta * e))) for e in unit_cube_vertices(Dm.shape[1]))


def terminal_lhs(model: AffineModel, H_x, K, verts, rho, w_bar, eta, theta_vertices, x_ref, a_f) -> float:
    """Largest next-step tube bound from the terminal set {H_x (xb - x_ref) + s <= a_f} (the LC invariance
    check of docs/design-notes.md, "Offline design").

    With u = K (xb - x_ref) + u_ss(th_bar) the LHS max_i [H_x]_i A_cl(th_bar)(xb - x_ref) + rho s + w_bar
    + eta max_{i,j} [H_x]_i D(xb, u) e_j is convex in (xb, s): evaluated at (a_f x^j, 0) and (0, a_f) for every
    admissible th_bar (vertices of Theta_0). Invariant iff the result is <= a_f.
    """
    worst = -np.inf
    for tb in theta_vertices:
        Acl = model.A_of(tb) + model.B_of(tb) @ K
        uss = model.steady_input(tb, x_ref)
        pts = [(a_f * v, 0.0) for v in verts] + [(np.zeros(model.n), a_f)]
        for dx, s in pts:
            xb = x_ref + dx
            u = K @ dx + uss
            Dm = model.regressor(xb, u)
            worst = max(worst, float(np.max(H_x @ Acl @ dx)) + rho * s + w_bar + _growth(H_x, Dm, eta))
    return worst


# ---------------------------------------------------------------------------------------------- flexible tubes
def tube_multipliers(V, A_list, vertices) -> tuple[np.ndarray, np.ndarray]:
    """Lu & Cannon's offline tube multipliers (thesis sec. 2.7): the affine H(th) = H0 + sum_r th_r H_r (n_H x n_H each)
    with H(th) V = V A_cl(th) for the affine A_cl(th) = A_list[0] + sum_r th_r A_list[r] and H(th) >= 0 at every
    vertex of Theta_0 (hence on Theta_0), so that V x <= alpha implies V A_cl(th) x <= H(th) alpha. Row i is one LP
    (minimise the sum of the row sums over the vertices). Returns (H0, Hr (p, n_H, n_H)).

    For a product X0 = X0_1 x ... x X0_B (`multiplier_blocks`: the 12-state block design) whose blocks A_cl(th)
    leaves uncoupled, row i of block b needs only the rows of its own block (any weight on another block's rows
    must sum to a zero combination of that bounded block's normals, which only adds to the LP's cost), and only
    the parameters that move its block (H_r = 0 for a parameter with V_b A_cl,r = 0, e.g. a wind acceleration,
    which enters E only): the LP per row shrinks from n_H (p + 1) unknowns to n_H,b (p_b + 1)."""
    V = np.asarray(V, float)
    nH = V.shape[0]
    p = len(A_list) - 1
    verts = np.asarray(vertices, float).reshape(-1, p)
    blocks = multiplier_blocks(V, A_list)
    if blocks is None:
        return _multiplier_rows(V, A_list, verts)
    H0, Hr = np.zeros((nH, nH)), np.zeros((p, nH, nH))
    for S, R, active in blocks:
        Vb = V[np.ix_(R, S)]
        Ab = [A_list[0][np.ix_(S, S)]] + [A_list[r + 1][np.ix_(S, S)] for r in active]
        vb = np.unique(verts[:, active], axis=0) if active else np.zeros((1, 0))
        h0, hr = _multiplier_rows(Vb, Ab, vb, first_row=R[0])
        H0[np.ix_(R, R)] = h0
        for k, r in enumerate(active):
            Hr[r][np.ix_(R, R)] = hr[k]
    return H0, Hr


def multiplier_blocks(V, A_list, tol: float = 1e-10) -> list[tuple[np.ndarray, np.ndarray, list[int]]] | None:
    """[(columns S_b, rows R_b, parameters moving the block)] when the model has more than 4 states (where X0's
    vertices are not enumerated; smaller models keep the joint LP), {V x <= 1} is a product of at least two blocks
    (`polytope.product_blocks`) and every V_b A_cl,r (r = 0..p) stays in the columns S_b; else None. Entries below
    `tol` relative to the row's largest are the round-off of the virtual-input map T^-1 (exactly zero in exact
    arithmetic for the direct plant's mass and wind models, core/design.py `block_design`)."""
    from .polytope import product_blocks
    V = np.asarray(V, float)
    if V.shape[1] <= 4:
        return None
    blocks = product_blocks(Polytope(V, np.ones(V.shape[0])))
    if blocks is None or len(blocks) < 2:
        return None
    out = []
    for S, R, _ in blocks:
        off = np.setdiff1d(np.arange(V.shape[1]), S)
        scale = max(1.0, max(float(np.abs(V[R] @ A).max()) for A in A_list))
        if any(float(np.abs((V[R] @ A)[:, off]).max(initial=0.0)) > tol * scale for A in A_list):
            return None
        active = [r for r in range(len(A_list) - 1) if float(np.abs(V[R] @ A_list[r + 1]).max()) > tol * scale]
        out.append((S, R, active))
    return out


def _multiplier_rows(V, A_list, verts, first_row: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The LP of `tube_multipliers` for every row of V (facet numbers in messages start at `first_row`)."""
    from scipy.optimize import linprog
    nH, n = V.shape
    p = len(A_list) - 1
    nv = nH * (p + 1)  # unknowns of row i: [h0, h1, .., hp] (each n_H)
    A_eq = np.zeros((n * (p + 1), nv))
    for r in range(p + 1):
        A_eq[r * n:(r + 1) * n, r * nH:(r + 1) * nH] = V.T
    H0, Hr = np.zeros((nH, nH)), np.zeros((p, nH, nH))
    for i in range(nH):
        b_eq = np.concatenate([V[i] @ A for A in A_list])
        A_ub = np.vstack([-np.hstack([np.eye(nH)] + [t[r] * np.eye(nH) for r in range(p)]) for t in verts])
        c = np.concatenate([np.full(nH, len(verts))] + [np.full(nH, verts[:, r].sum()) for r in range(p)])
        res = linprog(c, A_ub=A_ub, b_ub=np.zeros(A_ub.shape[0]), A_eq=A_eq, b_eq=b_eq, bounds=(None, None),
                      method="highs")
        if res.status != 0:
            raise DesignError(f"flexible tube: no non-negative affine multiplier H(theta) for facet {first_row + i} "
                              f"({res.message}); X0 is not contractive enough over Theta_0")
        H0[i] = res.x[:nH]
        for r in range(p):
            Hr[r, i] = res.x[(r + 1) * nH:(r + 2) * nH]
    return H0, Hr


def constraint_multipliers(V, FK) -> np.ndarray:
    """H_c >= 0 with H_c V = F + G K (row r: min H_c[r] 1, an LP), so V x <= alpha implies (F + G K) x <= H_c alpha."""
    from scipy.optimize import linprog
    V = np.asarray(V, float)
    nH = V.shape[0]
    out = np.zeros((FK.shape[0], nH))
    for r, row in enumerate(np.asarray(FK, float)):
        res = linprog(np.ones(nH), A_eq=V.T, b_eq=row, bounds=(0, None), method="highs")
        if res.status != 0:
            raise DesignError(f"flexible tube: constraint row {r} is not bounded on X0 ({res.message})")
        out[r] = res.x
    return out


# ---------------------------------------------------------------------------------------------- stored designs
def design_faults(d: TubeDesign, F, G, W: Polytope, tol: float = 1e-6) -> list[str]:
    """What is wrong with a design read back from a file (empty: nothing), by the invariants `design_tube`
    establishes: finite arrays of consistent shapes, P symmetric positive definite, lambda = max lam_rows in (0, 1),
    the tightening c non-negative and equal to max_{X0} (F + G K)_r x, w_tilde = max_W H_x w with w_bar its maximum,
    L_B = max L_B_rows, 0 < a_f <= 1. c and w_tilde are recomputed from H_x, K and the problem's F, G, W (LPs
    over X0 and W), so a file whose tightening was edited is refused even with a valid checksum."""
    faults = []
    try:
        K, P, H_x, verts = (np.asarray(a, float) for a in (d.K, d.P, d.H_x, d.vertices))
        F, G = np.asarray(F, float), np.asarray(G, float)
        n = H_x.shape[1] if H_x.ndim == 2 else -1
        shapes = {"K": (K.ndim == 2 and K.shape == (G.shape[1], n)), "P": P.shape == (n, n),
                  "H_x": H_x.ndim == 2 and H_x.shape[0] > 0 and n == F.shape[1],
                  "vertices": verts.ndim == 2 and verts.shape[1] == n,
                  "c": np.shape(d.c) == (F.shape[0],)}
        shapes.update({k: np.shape(getattr(d, k)) == (H_x.shape[0],) for k in ("lam_rows", "w_tilde", "L_B_rows")})
    except (TypeError, ValueError, IndexError, AttributeError) as e:
        return [f"malformed arrays ({e})"]
    if bad := [k for k, ok in shapes.items() if not ok]:
        return [f"wrong shape of {', '.join(bad)}"]
    arrays = {k: np.asarray(getattr(d, k), float) for k in ("K", "P", "H_x", "vertices", "c", "lam_rows", "w_tilde",
                                                             "L_B_rows")}
    scalars = {k: getattr(d, k) for k in ("lam", "w_bar", "L_B", "a_f", "lyapunov_max_eig")}
    if bad := [k for k, v in arrays.items() if not np.all(np.isfinite(v))] + \
            [k for k, v in scalars.items() if not (isinstance(v, (int, float)) and np.isfinite(v))]:
        return [f"not finite: {', '.join(bad)}"]
    close = lambda a, b: bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= tol * np.maximum(1.0, np.abs(b))))  # noqa: E731
    if not close(P, P.T) or float(np.linalg.eigvalsh(0.5 * (P + P.T)).min()) <= 0:
        faults.append("P is not symmetric positive definite")
    if not (0 < d.lam < 1) or not close(d.lam, arrays["lam_rows"].max()):
        faults.append(f"lambda {d.lam} is not in (0, 1) or not the largest row contraction")
    if not (0 < d.a_f <= 1):
        faults.append(f"a_f {d.a_f} is not in (0, 1]")
    if not close(d.L_B, arrays["L_B_rows"].max()):
        faults.append("L_B is not the largest of L_B_rows")
    if verts.shape[0] and float((H_x @ verts.T).max()) > 1 + tol:
        faults.append("a vertex of X0 lies outside X0")
    c = tightening(H_x, F + G @ K)
    if np.any(arrays["c"] < 0) or not close(arrays["c"], c):
        faults.append("the tightening c is not max over X0 of (F + G K) x")
    wt = w_tilde(H_x, W)
    if not close(arrays["w_tilde"], wt) or not close(d.w_bar, arrays["w_tilde"].max()):
        faults.append("w_tilde / w_bar are not the support of W in the directions of H_x")
    return faults
