"""Models the controllers are allowed to know.

AffineModel (thesis eqs. 2.1-2.5, with the affine extension):

    x+ = A(th) x + B(th) u + E(th) + w,   A(th) = A0 + sum_i th_i A_i,  B(th) = B0 + sum_i th_i B_i,
                                          E(th) = E0 + sum_i th_i E_i,   w in W.

Regressor notation (thesis eqs. 2.6-2.7, extended by the affine term):

    D(x, u) = [A_i x + B_i u + E_i]_i  in R^{n x p},    d(x+, x, u) = A0 x + B0 u + E0 - x+,
    so that   x+ = A(th) x + B(th) u + E(th) + w   <=>   w = -(d + D th).

The known affine term E0 (gravity) is a term of the model, never a constant "1" state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


DIMENSIONLESS = "-"  # the unit of a dimensionless quantity, and of a name a model declares no unit for


def unit(model, name: str) -> str:
    """The SI unit the model declares for a state, input or parameter name (`units`), "-" where it declares none
    (a dimensionless quantity: an efficiency, the generic linear examples)."""
    return str(model.units.get(name, DIMENSIONLESS))


def units_of(model) -> dict[str, str]:
    """{name: unit} for every state, input and parameter of the model (what a run stores in summary.json)."""
    return {n: unit(model, n) for n in (*model.state_names, *model.input_names, *model.param_names)}


@dataclass(frozen=True)
class Constraints:
    """(x, u) in Z = {F x + G u <= f}; `scale` (per row, e.g. the range of the constrained quantity) normalises
    the margins so that they read as fractions of that range (default |f|, or 1 where f = 0)."""

    F: np.ndarray
    G: np.ndarray
    f: np.ndarray
    names: tuple[str, ...] = ()
    scale: np.ndarray | None = None

    def margins(self, x, u) -> np.ndarray:
        """(f - F x - G u) / scale (>= 0 means satisfied)."""
        val = self.f - self.F @ np.asarray(x, float) - self.G @ np.asarray(u, float)
        sc = self.scale if self.scale is not None else np.where(np.abs(self.f) > 0, np.abs(self.f), 1.0)
        return val / sc


@dataclass(frozen=True)
class AffineModel:
    A0: np.ndarray
    B0: np.ndarray
    E0: np.ndarray
    A: np.ndarray  # (p, n, n)
    B: np.ndarray  # (p, n, m)
    E: np.ndarray  # (p, n)
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    param_names: tuple[str, ...] = ()
    dt: float = 1.0
    meta: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)  # name -> SI unit ("m", "m/s^2", "1/kg"); see `unit`

    @property
    def n(self) -> int:
        return self.A0.shape[0]

    @property
    def m(self) -> int:
        return self.B0.shape[1]

    @property
    def p(self) -> int:
        return self.A.shape[0]

    def A_of(self, th) -> np.ndarray:
        return self.A0 + (np.asarray(th, float) @ self.A.reshape(self.p, -1)).reshape(self.A0.shape)

    def B_of(self, th) -> np.ndarray:
        return self.B0 + (np.asarray(th, float) @ self.B.reshape(self.p, -1)).reshape(self.B0.shape)

    def E_of(self, th) -> np.ndarray:
        return self.E0 + np.asarray(th, float) @ self.E

    def step(self, x, u, th) -> np.ndarray:
        return self.A_of(th) @ x + self.B_of(th) @ u + self.E_of(th)

    def regressor(self, x, u) -> np.ndarray:
        """D(x, u), shape (n, p)."""
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        return (np.einsum("pij,j->ip", self.A, x) + np.einsum("pij,j->ip", self.B, u) + self.E.T)

    def offset(self, x_next, x, u) -> np.ndarray:
        """d(x+, x, u) = A0 x + B0 u + E0 - x+."""
        return self.A0 @ x + self.B0 @ u + self.E0 - np.asarray(x_next, float)

    def steady_input(self, th, x_ref) -> np.ndarray:
        """u_ss with x_ref = A(th) x_ref + B(th) u_ss + E(th) (least squares if not exact)."""
        x_ref = np.asarray(x_ref, float)
        rhs = x_ref - self.A_of(th) @ x_ref - self.E_of(th)
        B = self.B_of(th)
        if B.shape[1] == 1:  # one input: the least-squares solution in closed form (hot path of the tube MPCs)
            nb = float(B[:, 0] @ B[:, 0])
            if nb > 0:
                return np.array([float(B[:, 0] @ rhs) / nb])
        return np.linalg.lstsq(B, rhs, rcond=None)[0]


def zoh_affine(Ac, Bc0, Bc, ec0, ec, dt: float) -> tuple[np.ndarray, ...]:
    """Exact zero-order-hold discretisation of x_dot = Ac x + (Bc0 + sum th_i Bc_i) u + ec0 + sum th_i ec_i.

    Requires Ac independent of th (true for every quadrotor scenario: th enters the input and affine terms).
    Then Ad = e^{Ac dt} and Gamma = int_0^dt e^{Ac s} ds, and Bd(th) = Gamma Bc(th), Ed(th) = Gamma ec(th)
    stay affine in th.
    """
    from scipy.linalg import expm
    Ac = np.asarray(Ac, float)
    n = Ac.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = Ac
    M[:n, n:] = np.eye(n)
    Phi = expm(M * dt)
    Ad, Gamma = Phi[:n, :n], Phi[:n, n:]
    return (Ad, Gamma @ Bc0, np.einsum("ij,pjk->pik", Gamma, Bc), Gamma @ ec0, np.einsum("ij,pj->pi", Gamma, ec))


def euler_affine(Ac, Bc0, Bc, ec0, ec, dt: float) -> tuple[np.ndarray, ...]:
    """Forward Euler (what the thesis author's flight code uses): Ad = I + dt Ac, Bd = dt Bc, Ed = dt ec."""
    Ac = np.asarray(Ac, float)
    n = Ac.shape[0]
    return (np.eye(n) + dt * Ac, dt * np.asarray(Bc0, float), dt * np.asarray(Bc, float),
            dt * np.asarray(ec0, float), dt * np.asarray(ec, float))


@dataclass(frozen=True)
class ControlAffineModel:
    """x+ = x + F(x, u) + G(x, u) th + d  (the class of the dissertation's chapters 3 and 4).

    F: (x, u) -> R^n and G: (x, u) -> R^{n x p} are Python callables. In regressor notation (thesis eqs. 2.6-2.7)
    D(x, u) = G(x, u) and d(x+, x, u) = x + F(x, u) - x+, so set-membership identification applies unchanged.
    """

    F: object
    G: object
    n: int
    m: int
    p: int
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    param_names: tuple[str, ...] = ()
    dt: float = 1.0
    meta: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)  # name -> SI unit; see `unit`

    def regressor(self, x, u) -> np.ndarray:
        return np.asarray(self.G(np.asarray(x, float), np.asarray(u, float)), float).reshape(self.n, self.p)

    def offset(self, x_next, x, u) -> np.ndarray:
        x = np.asarray(x, float)
        return x + np.asarray(self.F(x, np.asarray(u, float)), float).reshape(self.n) - np.asarray(x_next, float)

    def step(self, x, u, th) -> np.ndarray:
        x, u = np.asarray(x, float), np.asarray(u, float)
        return x + np.asarray(self.F(x, u), float).reshape(self.n) + self.regressor(x, u) @ np.asarray(th, float)
