"""Fixed-complexity set-membership identification (thesis eqs. 2.8-2.10 and LP 2.12).

Non-falsified set of one transition (x_{k-1}, u_{k-1}) -> x_k (thesis eqs. 2.8-2.10):

    Delta_k = {th : G_k th <= g_k},   G_k = -H_w D(x_{k-1}, u_{k-1}),   g_k = h_w + H_w d(x_k, x_{k-1}, u_{k-1}).

Box update (LP 2.12 in its row-separable dual form): [h_k]_i = max_th [H_th]_i th over Theta_{k-1} ∩ Delta_k; for a
box Theta this is the bounding box of the intersection: closed form for p = 1 and for rows in one parameter each,
otherwise the 2p LPs solved exactly by one batched dual simplex from the box's corners (docs/performance.md), with
the stacked HiGHS LP as the fallback and the reference.

Hypercube update (Köhler; what the LC tube and the flight code use), Theta_k = th_bar_k (+) eta_k B:
    eta' = max_i (hi_i - lo_i), c' = (lo + hi)/2; only if eta' < eta_{k-1} (the code also asks eta' > 0, which
    would freeze the set once vertex disturbances pin theta exactly):
    eta_k = eta',  th_bar_k = clip(c', th_bar_{k-1} -+ (eta_{k-1} - eta_k)/2)        (nested: Theta_k ⊆ Theta_{k-1})

An empty intersection means the data contradict the assumptions (W too small, unmodelled dynamics, a parameter
jump). It is always flagged (a breach). `on_breach="keep"` keeps the previous set (the code's behaviour);
`on_breach="reinflate"` (default) restarts from Theta_0 intersected with the non-falsified sets of the newest
`window` transitions (default 1: only the one that revealed the breach; older ones may predate the jump and,
while still consistent with each other, exclude the new theta*), newest first, stopping before the intersection
would be empty; the set then narrows again. Nestedness holds between breaches only.

Measurement noise (thesis sec. 2.9): measured x~ = x + n, |n| <= n_bar (a box), the non-falsified set is inflated to
    g_k = h_w + H_w d(x~_k, x~_{k-1}, u) + |H_w| n_bar + max_{th in Theta_0} |H_w A(th)| n_bar,
which keeps theta* non-falsified under any admissible noise.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field

from ..core.schema import (Model, PosFloat, Prior)

from dataclasses import dataclass

import numpy as np

from ..core.models import AffineModel
from . import _kernels


def nonfalsified(model: AffineModel, H_w, h_w, x_prev, u_prev, x) -> tuple[np.ndarray, np.ndarray]:
    """(G_k, g_k) of Delta_k."""
    Dm = model.regressor(x_prev, u_prev)
    d = model.offset(x, x_prev, u_prev)
    return -H_w @ Dm, h_w + H_w @ d


def interval_intersect(lo: float, hi: float, G, g, tol: float = 1e-12) -> tuple[float, float]:
    """p = 1 closed form: [lo, hi] ∩ {th : G th <= g}. Returns lo > hi when empty."""
    a = np.asarray(G, float).reshape(-1)
    b = np.asarray(g, float).reshape(-1)
    pos, neg, zero = a > tol, a < -tol, np.abs(a) <= tol
    if np.any(pos):
        hi = min(hi, float(np.min(b[pos] / a[pos])))
    if np.any(neg):
        lo = max(lo, float(np.max(b[neg] / a[neg])))
    if np.any(b[zero] < -1e-12):
        return 1.0, 0.0
    return lo, hi


def box_intersect(lo, hi, G, g, method: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of {lo <= th <= hi} ∩ {G th <= g} (LP 2.12 on a box): the interval closed form for p = 1, the
    separable closed form, else (`auto`) the exact batched dual simplex `_box_dual_simplex` (the stacked HiGHS LP
    only as its fallback) or (`lp`, the earlier path, kept as the reference) the stacked HiGHS LP. Returns lo > hi
    when empty."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    if lo.size == 1:
        a, b = interval_intersect(float(lo[0]), float(hi[0]), G, g)
        return np.array([a]), np.array([b])
    sep = _separable(G, g, lo, hi)
    if sep is not None:
        return sep
    out = _box_dual_simplex(lo, hi, G, g) if method == "auto" else None
    return out if out is not None else _box_lp(lo, hi, G, g)


def _box_dual_simplex(lo, hi, G, g, tol: float = 1e-10, max_iter: int = 100):
    """Exact bounding box of {lo <= th <= hi} ∩ {G th <= g} by the 2p LPs max/min th_j (LP 2.12), solved together
    by a batched dual simplex over active sets of p constraints (rows of G, scaled to unit inf-norm, and the 2p box
    faces). Each LP starts at a box corner that is optimal for the box alone (dual feasible: y = e_j on the face
    th_j <= hi_j; the other coordinates at the face the cutting rows push towards), then enters the most violated
    row and leaves by the dual ratio test (Bland's rule on ties) until the vertex satisfies every row: a vertex with
    a nonnegative dual certificate, i.e. the LP optimum. Rows that cannot cut the box (interval arithmetic) are
    dropped first; none left: the box itself. Returns lo > hi when the intersection is empty, None when it did not
    converge (the caller falls back to the HiGHS LP)."""
    p = lo.size
    scale = np.max(np.abs(G), axis=1)
    zero = scale == 0.0
    if np.any(g[zero] < -tol):
        return np.ones(p), np.zeros(p)
    Gn, gn = G[~zero] / scale[~zero, None], g[~zero] / scale[~zero]
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    at_c = Gn @ c - gn
    spread = np.abs(Gn) @ r
    if np.any(at_c - spread > tol):  # a row that excludes the whole box
        return np.ones(p), np.zeros(p)
    depth = at_c + spread  # > 0: the row cuts the box
    cut = depth > 0.0
    if not np.any(cut):
        return lo.copy(), hi.copy()
    Gc = Gn[cut]
    eye = np.eye(p)
    A = np.vstack([Gc, eye, -eye])  # rows: the cutting rows, then th_j <= hi_j, then -th_j <= -lo_j
    b = np.concatenate([gn[cut], hi, -lo])
    m0 = Gc.shape[0]
    nb, rows = 2 * p, np.arange(2 * p)  # LP k maximises sgn_k th_{j_k}: k = 2j (max th_j), 2j + 1 (min th_j)
    j = rows // 2
    sgn = np.where(rows % 2 == 0, 1.0, -1.0)
    C = eye[j] * sgn[:, None]
    side = np.where(depth[cut] @ Gc > 0.0, -1.0, 1.0)  # the corner the cutting rows push towards
    S = np.tile(side, (nb, 1))
    S[rows, j] = sgn
    act = np.where(S > 0, m0 + np.arange(p), m0 + p + np.arange(p))
    Binv = S[:, :, None] * eye  # B = diag(S): its own inverse
    AT, big = np.ascontiguousarray(A.T), A.shape[0]
    CA = np.empty((nb, p, 2))
    CA[:, :, 0] = C
    for _ in range(max_iter):
        viol = (Binv @ b[act][:, :, None])[:, :, 0] @ AT - b
        ent = np.argmax(viol, axis=1)
        todo = viol[rows, ent] > tol
        if not todo.any():
            break
        ent = np.where(todo, ent, act[:, 0])  # a finished LP re-enters its own first row: the pivot is a no-op
        CA[:, :, 1] = A[ent]
        yl = Binv.transpose(0, 2, 1) @ CA  # the active constraints' duals (>= 0) and the entering row in the basis
        lam = yl[:, :, 1]
        pos = lam > 1e-12
        if not pos.any(axis=1).all():
            return np.ones(p), np.zeros(p)  # dual unbounded: the rows contradict each other on the box
        ratio = np.where(pos, np.maximum(yl[:, :, 0], 0.0) / np.where(pos, lam, 1.0), np.inf)
        tie = ratio <= ratio.min(axis=1, keepdims=True) + 1e-14
        leave = np.argmin(np.where(tie, act, big), axis=1)  # Bland: the smallest row index among the ties
        col = Binv[rows, :, leave] / lam[rows, leave][:, None]
        Binv = Binv - col[:, :, None] * lam[:, None, :]
        Binv[rows, :, leave] = col
        act[rows, leave] = ent
    else:
        return None
    v = np.linalg.solve(A[act], b[act][:, :, None])[:, :, 0]  # the optimal vertices, refactorised
    if np.max(v @ A.T - b) > 1e3 * tol:
        return None
    out = v[rows, j]
    return np.clip(out[1::2], lo, hi), np.clip(out[0::2], lo, hi)


def _box_lp(lo, hi, G, g) -> tuple[np.ndarray, np.ndarray]:
    from scipy.optimize import linprog
    p = lo.size
    nr = G.shape[0]
    blocks = 2 * p
    A_ub = np.zeros((blocks * nr, blocks * p))
    for k in range(blocks):
        A_ub[k * nr:(k + 1) * nr, k * p:(k + 1) * p] = G
    b_ub = np.tile(g, blocks)
    c = np.zeros(blocks * p)
    for i in range(p):
        c[(2 * i) * p + i] = -1.0  # max th_i
        c[(2 * i + 1) * p + i] = 1.0  # min th_i
    bounds = [(lo[j], hi[j]) for _ in range(blocks) for j in range(p)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0:
        return np.ones(p), np.zeros(p)  # empty
    X = res.x.reshape(blocks, p)
    return np.array([X[2 * i + 1, i] for i in range(p)]), np.array([X[2 * i, i] for i in range(p)])


def _separable(G, g, lo, hi, rel: float = 1e-12):
    """Closed form of `box_intersect` when every row of G involves one parameter (e.g. the direct quadrotor's wind
    model: 1/m on the z rows, wind_ax on x, wind_ay on y): the bounding box is then the product of p interval
    intersections, exactly. Entries below rel x the row's largest are moved to the right-hand side at their worst
    case over the box (sound). None if some row couples parameters."""
    A = np.abs(G)
    big = A > rel * np.max(A, axis=1, initial=0.0)[:, None]
    if np.any(big.sum(axis=1) > 1):
        return None
    reach = np.maximum(np.abs(lo), np.abs(hi))
    g = g - (np.where(big, 0.0, A) @ reach)
    if np.any(g[~big.any(axis=1)] < -1e-12):
        return np.ones(lo.size), np.zeros(lo.size)  # a row without parameters is violated: empty
    out_lo, out_hi = lo.copy(), hi.copy()
    for j in range(lo.size):
        rows = big[:, j]
        if np.any(rows):
            out_lo[j], out_hi[j] = interval_intersect(float(lo[j]), float(hi[j]), G[rows, j], g[rows])
    return out_lo, out_hi


def hypercube_update(theta_bar, eta: float, lo, hi) -> tuple[np.ndarray, float]:
    """Nested hypercube rule (LP 2.12 on a hypercube; never enlarges the set)."""
    theta_bar = np.asarray(theta_bar, float)
    eta_new = max(float(np.max(hi - lo)), 0.0)
    if not eta_new < eta:  # the code also requires eta' > 0; that rejects an exactly identified theta (eta' = 0)
        return theta_bar, eta
    centre = 0.5 * (lo + hi)
    half = 0.5 * (eta - eta_new)
    return np.clip(centre, theta_bar - half, theta_bar + half), eta_new


def resolve_shape(shape: str, theta_lo, theta_hi) -> str:
    """`uncertainty.shape` with auto resolved: the hypercube (one width, Köhler's) if Theta_0 has equal widths, else
    the box (one width per parameter)."""
    if shape != "auto":
        return shape
    w = np.asarray(theta_hi, float) - np.asarray(theta_lo, float)
    return "hypercube" if np.allclose(w, w[0], rtol=1e-9) else "box"


@dataclass
class SetState:
    """The learned parameter set: a box [lo, hi] (for `hypercube`, lo/hi = th_bar -+ eta/2)."""

    lo: np.ndarray
    hi: np.ndarray
    theta_bar: np.ndarray
    eta: float
    updates: int = 0
    infeasible: int = 0

    def copy(self) -> "SetState":
        return SetState(self.lo.copy(), self.hi.copy(), self.theta_bar.copy(), self.eta, self.updates,
                        self.infeasible)

    def contains(self, theta, tol: float = 1e-9) -> bool:
        th = np.asarray(theta, float)
        return bool(np.all(th >= self.lo - tol) and np.all(th <= self.hi + tol))


class LMSCfg(Model):
    mu: Optional[PosFloat] = None  # None: 0.9 / sup ||D||^2 (proposed; Lemma 4 needs 1/mu > sup ||D||^2)
    policy: Literal["enforce", "warn"] = "enforce"


class SetMembershipCfg(Model):
    name: Literal["set_membership"]
    description: str = ""
    shape: Literal["hypercube", "box", "auto"] = "auto"  # auto: hypercube if the prior widths are equal, else box
    prior: Prior = Prior()
    lms: LMSCfg = LMSCfg()
    on_breach: Literal["reinflate", "keep"] = "reinflate"  # the data falsify Theta_k (a parameter jump): restart
    breach_window: Annotated[int, Field(ge=1, le=1000)] = 1  # reinflate to Theta_0 ∩ the newest transitions


class SetMembership:
    """Stateful wrapper around the pure update functions above (one instance per controller)."""

    name = "set_membership"
    Config = SetMembershipCfg

    def __init__(self, model: AffineModel, H_w, h_w, prior_lo, prior_hi, shape: str = "hypercube",
                 enabled: bool = True, noise=None, on_breach: str = "reinflate", window: int = 1,
                 method: str = "auto", kernel: bool | None = None):
        if shape not in ("hypercube", "box"):
            raise ValueError(f"unknown set shape {shape!r}")
        if on_breach not in ("reinflate", "keep"):
            raise ValueError(f"unknown breach policy {on_breach!r}")
        self.model, self.H_w, self.h_w = model, np.asarray(H_w, float), np.asarray(h_w, float)
        self.prior_lo, self.prior_hi = np.asarray(prior_lo, float), np.asarray(prior_hi, float)
        self.shape, self.enabled = shape, enabled
        self.method = method  # box_intersect: "auto" (closed forms, dual simplex) or "lp" (the HiGHS reference)
        self.on_breach, self.window = on_breach, max(1, int(window))
        self.noise = None if noise is None else np.asarray(noise, float)
        self.h_eff = self.h_w + self.noise_inflation()
        self._recent: list[tuple[np.ndarray, np.ndarray]] = []
        self.breaches = 0
        self.last_reinflated = False
        self.state = self.prior()
        # the compiled update (docs/kernels.md) for method "auto", chosen once: `kernel` None follows
        # _kernels.ENABLED, False keeps the numpy reference (`_update_reference`), True insists on the kernel
        self._kernel = None if method != "auto" or not enabled else _kernels.set_membership_kernel(
            model, self.H_w, self.h_eff, self.prior_lo.size, shape == "hypercube", kernel)
        self._affine = _kernels.affine_arrays(model) is not None
        self._update = self._update_reference if self._kernel is None else self._update_kernel

    def noise_inflation(self) -> np.ndarray:
        """|H_w| n_bar + max over the vertices of Theta_0 of |H_w A(th)| n_bar (zero without noise)."""
        if self.noise is None or not np.any(self.noise):
            return np.zeros_like(self.h_w)
        from ..core.polytope import box_vertices
        Hw, n = self.H_w, self.noise
        out = np.abs(Hw) @ n
        if hasattr(self.model, "A_of"):
            out = out + np.max([np.abs(Hw @ self.model.A_of(th)) @ n
                                for th in box_vertices(self.prior_lo, self.prior_hi)], axis=0)
        else:  # x+ = x + F + G th: the x-term is the identity (F's state dependence is not bounded here)
            out = out + np.abs(Hw) @ n
        return out

    def prior(self) -> SetState:
        lo, hi = self.prior_lo.copy(), self.prior_hi.copy()
        if self.shape == "hypercube":
            eta = float(np.max(hi - lo))
            tb = 0.5 * (lo + hi)
            return SetState(tb - eta / 2, tb + eta / 2, tb, eta)
        return SetState(lo, hi, 0.5 * (lo + hi), float(np.max(hi - lo)))

    def reset(self) -> None:
        self.state = self.prior()
        self._recent = []
        self.last_reinflated = False

    def update(self, x_prev, u_prev, x) -> bool:
        """One measured transition. Returns False if the data falsified the whole set (set kept)."""
        if not self.enabled:
            return True
        return self._update(x_prev, u_prev, x)

    def _update_kernel(self, x_prev, u_prev, x) -> bool:
        """`_update_reference` by the compiled kernel (same results to round-off; tests/test_kernels.py); the
        rare paths (a breach, a dual simplex that did not converge) run the reference's code."""
        st = self.state
        if self._affine:
            G, g, status, lo, hi, tb, eta = self._kernel.update(x_prev, u_prev, x, st.lo, st.hi, st.theta_bar,
                                                                st.eta)
        else:
            G, g = nonfalsified(self.model, self.H_w, self.h_eff, x_prev, u_prev, x)
            status, lo, hi, tb, eta = self._kernel.update_rows(G, g, st.lo, st.hi, st.theta_bar, st.eta)
        self._recent = [(G, g), *self._recent[:self.window - 1]]  # newest first
        self.last_reinflated = False
        st.updates += 1
        if status == _kernels.compiled.UPDATED:
            st.lo, st.hi, st.theta_bar, st.eta = lo, hi, tb, eta
            return True
        if status == _kernels.compiled.BREACH:
            return self._breach(st)
        return self._settle(st, *_box_lp(st.lo, st.hi, G, g))  # no convergence: box_intersect's own fallback

    def _update_reference(self, x_prev, u_prev, x) -> bool:
        """The numpy reference of the update (the definition the kernel is tested against, and its fallback)."""
        G, g = nonfalsified(self.model, self.H_w, self.h_eff, x_prev, u_prev, x)
        self._recent = [(G, g), *self._recent[:self.window - 1]]  # newest first
        self.last_reinflated = False
        st = self.state
        lo, hi = box_intersect(st.lo, st.hi, G, g, self.method)
        st.updates += 1
        return self._settle(st, lo, hi)

    def _settle(self, st: SetState, lo, hi) -> bool:
        """The new set from the box [lo, hi] of Theta_{k-1} ∩ Delta_k: a breach if it is empty beyond round-off,
        else the hypercube or box rule."""
        tol = 1e-9 * max(1.0, float(np.max(np.abs(st.hi))))  # an exactly pinned theta may cross by round-off
        if np.any(lo > hi + tol):
            return self._breach(st)
        crossed = lo > hi  # within round-off: collapse to a point inside the previous set (stays nested)
        mid = np.clip(0.5 * (lo + hi), st.lo, st.hi)
        lo, hi = np.where(crossed, mid, lo), np.where(crossed, mid, hi)
        if self.shape == "hypercube":
            tb, eta = hypercube_update(st.theta_bar, st.eta, lo, hi)
            st.theta_bar, st.eta = tb, eta
            st.lo, st.hi = tb - eta / 2, tb + eta / 2
        else:
            st.lo, st.hi = lo, hi
            st.theta_bar, st.eta = 0.5 * (lo + hi), float(np.max(hi - lo))
        return True

    def _breach(self, st: SetState) -> bool:
        """The data falsify the whole set: counted, then reinflated or kept (`on_breach`)."""
        st.infeasible += 1
        self.breaches += 1
        if self.on_breach == "reinflate":
            self._reinflate(st)
        return False

    def _reinflate(self, st: SetState) -> None:
        """Theta_0 ∩ the newest transitions' non-falsified sets (newest first, stop before it empties)."""
        prior = self.prior()
        lo, hi = prior.lo.copy(), prior.hi.copy()
        for G, g in self._recent:
            a, b = box_intersect(lo, hi, G, g, self.method)
            if np.any(a > b):
                break
            lo, hi = a, b
        self._recent = self._recent[:1]
        if self.shape == "hypercube":  # the smallest prior-centred-width cube around the box, kept inside Theta_0
            eta = float(np.max(hi - lo))
            c = np.clip(0.5 * (lo + hi), prior.lo + eta / 2, prior.hi - eta / 2)
            st.theta_bar, st.eta, st.lo, st.hi = c, eta, c - eta / 2, c + eta / 2
        else:
            st.lo, st.hi, st.theta_bar, st.eta = lo, hi, 0.5 * (lo + hi), float(np.max(hi - lo))
        self.last_reinflated = True
