"""Partitioned parameter adaptation for a state-dependent theta(x) (dissertation ch. 4, sec. 4.4).

The box around X is cut along one state (here p_dot) into cells X_i (edges e_0 < ... < e_n). Each cell keeps a
ball (interval) Theta_i = B(theta_bar_i, z_bar_i) of the constant that theta(x) is close to on X_i (Remark 2:
|theta(x) - theta(x')| <= L_theta r(X_i) inside a cell). After every iteration:

1. per-cell estimator (4.32-4.48), over every contiguous visit window t in [t_in, t_out]
   of cell i, re-initialised at each entry (omega = 0, Sigma = beta, x_tilde = 0, theta_hat = theta_bar,
   z = z_bar, V = beta z_bar^2):

       eps = x_tilde - eta_hat,  S = Sigma + omega' omega,  M = I - omega omega' / S
       theta_hat+ = Proj_{B(theta_hat, z)}(theta_hat + omega' eps / S)                          (4.42)
       V+ = V - eps' M eps + ((M_d + M_w^i) / K_omega)^2,   Sigma+ = S,   z+ = sqrt(max(V+, 0) / Sigma+)   (4.46)
       accept (theta_bar, z_bar) <- (theta_hat+, z+) if z+ + |theta_hat+ - theta_bar| <= z_bar     (4.47, corrected)
       x_tilde+ = (1 - K) x_tilde + [x_{t+1} - f - G theta_hat+] + (1 - K) omega (theta_hat - theta_hat+)
       omega+ = (1 - K) omega + G,   eta_hat+ = (1 - K) eta_hat

   with M_w^i = 2 L_theta r(X_i) max_{X_i} ||G|| the piecewise-constant approximation error (4.36);
2. Lipschitz propagation (Alg. 6, 4.50), cells in order of first visit:
   Theta_a <- Theta_a ∩ (Theta_i ⊕ B(0, L_theta m(X_a, X_i))),  m = |mid_a - mid_i| + w;
3. the continuous set function Theta^j(x) = B(c^j(p_dot), z^j(p_dot)) by piecewise-linear interpolation (4.53-4.54):
   - "printed": knots at the cell midpoints (the cell ball) and the edges (the hull of the two adjacent balls);
   - "regularised" (default; docs/design-notes.md, ch. 4): edge knots only (the hull intervals), centre "const" (c = the
     prior centre) or "smooth" (5-edge moving average of the hull centres), radius = the hull's half width about
     that centre, then its upper L_theta-Lipschitz envelope. Every step only enlarges the balls (Lemma 30).

One cell (`n_cells = 1`) is the single-partition comparator: no propagation, a constant ball.
Numerics only: arrays in, arrays out; f and G are parameters.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field

from ..core.contracts import UncertaintySpec
from ..core.schema import (Model, PosFloat)

from dataclasses import dataclass, field

import numpy as np


@dataclass
class CellStats:
    windows: int = 0
    transitions: int = 0
    accepted: int = 0


class PartitionedCfg(Model):
    """Ch. 4 sec. 4.4: one interval per cell along p_dot, per-cell estimator, Lipschitz propagation, interpolation
    (rlc_cli/uncertainty/partitioned.py)."""

    name: Literal["partitioned"]
    description: str = ""
    n_cells: Annotated[int, Field(ge=1, le=2000)] = 100
    K_omega: Annotated[float, Field(gt=0, le=1)] = 0.95
    beta: PosFloat = 0.01
    L_theta: Optional[PosFloat] = None  # None: the Lipschitz constant of the plant's theta (assumed known, 0.3170)
    interpolation: Literal["regularised", "printed"] = "regularised"
    centre_mode: Literal["const", "smooth"] = "const"
    propagate: bool = True


@dataclass
class PartitionedSet:

    name = "partitioned"
    Config = PartitionedCfg
    spec = UncertaintySpec(parameter="partitioned")  # the kind of parameter it estimates (PlantSpec.parameter)
    edges: np.ndarray  # (n + 1,) along the partitioned state
    axis: int  # the index of that state in x
    centre0: float
    radius0: float
    L_theta: float
    K_omega: float
    beta: float
    noise: float  # M_d (Euclidean)
    M_w: np.ndarray  # (n,) per-cell approximation-error bound (4.36)
    interpolation: str = "regularised"  # regularised | printed
    centre_mode: str = "const"  # const | smooth  (regularised only)
    propagate: bool = True
    lo: np.ndarray = field(init=False)
    hi: np.ndarray = field(init=False)

    def __post_init__(self):
        n = len(self.edges) - 1
        self.edges = np.asarray(self.edges, float)
        self.lo = np.full(n, self.centre0 - self.radius0)
        self.hi = np.full(n, self.centre0 + self.radius0)
        self.stats = [CellStats() for _ in range(n)]
        self.empty_intersections = 0
        self._build()

    # ------------------------------------------------------------------------------------------ cells
    @property
    def n(self) -> int:
        return len(self.edges) - 1

    @property
    def mid(self) -> np.ndarray:
        return 0.5 * (self.edges[:-1] + self.edges[1:])

    @property
    def width(self) -> np.ndarray:
        return np.diff(self.edges)

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def radius(self) -> np.ndarray:
        return 0.5 * (self.hi - self.lo)

    def cell_of(self, v) -> np.ndarray:
        """Index of the cell containing v (values outside are clipped to the outer cells)."""
        return np.clip(np.searchsorted(self.edges, np.asarray(v, float), side="right") - 1, 0, self.n - 1)

    # ------------------------------------------------------------------------------------------ learning
    def update(self, X: np.ndarray, U: np.ndarray, f, G) -> dict:
        """Steps 1-3 on one iteration's data: X (n_t, n) states, U (n_t - 1, m) inputs. Returns counters."""
        X, U = np.asarray(X, float), np.asarray(U, float)
        cells = self.cell_of(X[:-1, self.axis])
        order: list[int] = []
        for c in cells:
            if c not in order:
                order.append(int(c))
        for i in order:
            for t_in, t_out in _windows(cells, i):
                self._estimate(i, X, U, t_in, t_out, f, G)
            if self.propagate and self.n > 1:
                self._propagate(i)
        self._build()
        return {"cells_visited": len(order), "accepted": int(sum(s.accepted for s in self.stats)),
                "empty_intersections": self.empty_intersections}

    def _estimate(self, i: int, X, U, t_in: int, t_out: int, f, G) -> None:
        K, st = self.K_omega, self.stats[i]
        n = X.shape[1]
        bar_c, bar_z = float(self.centre[i]), float(self.radius[i])
        omega = np.zeros(n)
        Sigma = self.beta
        xt = np.zeros(n)
        eta = np.zeros(n)
        th, z = bar_c, bar_z
        V = self.beta * bar_z ** 2
        grow = ((self.noise + float(self.M_w[i])) / K) ** 2
        st.windows += 1
        for t in range(t_in, t_out + 1):
            st.transitions += 1
            eps = xt - eta
            S = Sigma + float(omega @ omega)
            th_new = th + float(omega @ eps) / S
            th_new = float(np.clip(th_new, th - z, th + z))  # Proj onto B(theta_hat, z)
            Meps = eps - omega * float(omega @ eps) / S
            V = V - float(eps @ Meps) + grow
            Sigma = S
            z_new = float(np.sqrt(max(V, 0.0) / Sigma))
            if z_new + abs(th_new - bar_c) <= bar_z:
                bar_c, bar_z = th_new, z_new
                st.accepted += 1
            g = np.asarray(G(X[t], U[t]), float).reshape(n)
            resid = X[t + 1] - np.asarray(f(X[t], U[t]), float).reshape(n) - g * th_new
            xt = (1 - K) * xt + resid + (1 - K) * omega * (th - th_new)
            omega = (1 - K) * omega + g
            eta = (1 - K) * eta
            th, z = th_new, z_new
        self.lo[i], self.hi[i] = bar_c - bar_z, bar_c + bar_z

    def _propagate(self, i: int) -> None:
        m = np.abs(self.mid - self.mid[i]) + self.width[i]
        lo = np.maximum(self.lo, self.lo[i] - self.L_theta * m)
        hi = np.minimum(self.hi, self.hi[i] + self.L_theta * m)
        bad = lo > hi + 1e-15
        bad[i] = False
        self.empty_intersections += int(bad.sum())
        keep = ~bad
        keep[i] = False
        self.lo[keep], self.hi[keep] = lo[keep], np.maximum(hi[keep], lo[keep])

    # ------------------------------------------------------------------------------------------ Theta^j(x)
    def _build(self) -> None:
        """The knots (v, c, z) of the piecewise-linear Theta^j(v) = B(c(v), z(v))."""
        e, lo, hi = self.edges, self.lo, self.hi
        if self.n == 1:
            self.knot_v = e.copy()
            self.knot_c = np.full(2, self.centre[0])
            self.knot_z = np.full(2, self.radius[0])
            return
        elo = np.concatenate([[lo[0]], np.minimum(lo[:-1], lo[1:]), [lo[-1]]])
        ehi = np.concatenate([[hi[0]], np.maximum(hi[:-1], hi[1:]), [hi[-1]]])
        if self.interpolation == "printed":
            v = np.empty(2 * self.n + 1)
            v[0::2], v[1::2] = e, self.mid
            c = np.empty_like(v)
            z = np.empty_like(v)
            c[0::2], z[0::2] = 0.5 * (elo + ehi), 0.5 * (ehi - elo)
            c[1::2], z[1::2] = self.centre, self.radius
            self.knot_v, self.knot_c, self.knot_z = v, c, z
            return
        if self.centre_mode == "const":
            c = np.full(e.size, self.centre0)
        else:
            hc = 0.5 * (elo + ehi)
            pad = np.concatenate([[hc[0]] * 2, hc, [hc[-1]] * 2])
            c = np.convolve(pad, np.ones(5) / 5, mode="valid")
        z = np.maximum(ehi - c, c - elo)
        z = np.max(z[None, :] - self.L_theta * np.abs(e[:, None] - e[None, :]), axis=1)  # Lipschitz envelope
        self.knot_v, self.knot_c, self.knot_z = e.copy(), c, z

    def ball(self, v) -> tuple[np.ndarray, np.ndarray]:
        """(c^j(v), z^j(v)) by linear interpolation of the knots (constant beyond the outer knots)."""
        return np.interp(v, self.knot_v, self.knot_c), np.interp(v, self.knot_v, self.knot_z)

    def audit(self, theta_fn, n_grid: int = 5001) -> float:
        """min over a fine grid of z^j(v) - |theta(v) - c^j(v)| (>= 0: theta(x) in Theta^j(x) everywhere)."""
        v = np.linspace(self.edges[0], self.edges[-1], n_grid)
        c, z = self.ball(v)
        return float(np.min(z - np.abs(theta_fn(v) - c)))

    def knot_slopes(self) -> tuple[float, float]:
        """max |dc/dv| and max |dz/dv| over the knot segments (for rho_x^j and L^j)."""
        dv = np.diff(self.knot_v)
        return (float(np.max(np.abs(np.diff(self.knot_c)) / dv)), float(np.max(np.abs(np.diff(self.knot_z)) / dv)))

    def weighted_z_slope(self) -> float:
        """max over segments of |dz/dv| * max |v| on the segment (the L^j term of the
        tube constants, docs/design-notes.md ch. 4)."""
        dv = np.diff(self.knot_v)
        vmax = np.maximum(np.abs(self.knot_v[:-1]), np.abs(self.knot_v[1:]))
        return float(np.max(np.abs(np.diff(self.knot_z)) / dv * vmax))

    def theta_max(self) -> float:
        return float(np.max(np.abs(self.knot_c) + self.knot_z))


def _windows(cells: np.ndarray, i: int) -> list[tuple[int, int]]:
    """Contiguous runs [t_in, t_out] with cells[t] == i (transitions t -> t + 1)."""
    hit = np.concatenate([[False], cells == i, [False]])
    d = np.diff(hit.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def approximation_error(edges, L_theta: float, g_bound) -> np.ndarray:
    """M_w^i = 2 L_theta r(X_i) max_{X_i} ||G|| (4.36), r = half the cell width, g_bound(v) = max ||G|| at v
    (monotone in |v|, so the maximum over a cell is at its outer edge)."""
    e = np.asarray(edges, float)
    r = 0.5 * np.diff(e)
    return 2.0 * L_theta * r * np.maximum(g_bound(e[:-1]), g_bound(e[1:]))
