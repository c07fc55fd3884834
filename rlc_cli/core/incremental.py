"""Offline incremental-stabilisability design (dissertation ch. 4, Assumption 19; "the LMIs as per [78]").

Find V_delta(x, x_bar) = ||y - y_bar||_P and a constant feedback kappa = u_bar + K (y - y_bar) with

    ||P^{1/2} (A + B K) P^{-1/2}||_2 <= rho      at every gridded (y, u, theta) of the design region,

A = d(f + G theta)/dy, B = d(f + G theta)/du. With X = P^{-1} and Y = K X this is, per grid point,

    [[rho^2 X, (A X + B Y)^T], [A X + B Y, X]] >= 0,       X >= I  (the scale: lambda_max(P) <= 1),

minimising sum_i X_ii / b_i^2 (the tube-induced tightening c_i^2 = (P^{-1})_ii relative to the bounds b_i), plus
optionally w_u c_u^2 with [[c_u^2, Y], [Y^T, X]] >= 0 (docs/design-notes.md, "The LMI design").

The claimed contraction is then verified on a finer grid (`verify`), and the tube constants are computed
numerically: c_i = sqrt((P^{-1})_ii), kappa_max = sqrt(K P^{-1} K^T), w_d = M_d sqrt(lambda_max(P)).
Arrays in, arrays out: the Jacobian function is a parameter.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class IncrementalDesign:
    P: np.ndarray
    K: np.ndarray  # (m, n_y)
    rho: float  # the contraction imposed
    rho_verified: float  # max ||P^{1/2}(A+BK)P^{-1/2}|| on the verification grid
    c: np.ndarray  # c_i = sqrt((P^{-1})_ii), per reduced state
    kappa_max: float  # sqrt(K P^{-1} K^T) (= c_u for a constant K)
    lam_max: float
    status: str
    design_points: int
    verify_points: int

    def to_json(self) -> dict:
        return {"P": self.P.tolist(), "K": self.K.tolist(), "rho": self.rho, "rho_verified": self.rho_verified,
                "c": self.c.tolist(), "kappa_max": self.kappa_max, "lambda_max_P": self.lam_max,
                "status": self.status, "design_points": self.design_points, "verify_points": self.verify_points}


def grid(axes: list) -> list[tuple]:
    return list(itertools.product(*[np.atleast_1d(np.asarray(a, float)) for a in axes]))


def solve_lmi(jacobians, points, rho: float, bounds, input_weight: float = 0.0, solver: str = "CLARABEL"):
    """(P, K, status) of the LMI above over `points` (tuples handed to `jacobians(*point) -> (A, B)`)."""
    import cvxpy as cp
    pairs = [jacobians(*pt) for pt in points]
    n, m = pairs[0][1].shape
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    cons = [X >> np.eye(n)]
    for A, B in pairs:
        AXBY = A @ X + B @ Y
        M = cp.bmat([[rho ** 2 * X, AXBY.T], [AXBY, X]])
        cons.append(0.5 * (M + M.T) >> 0)
    b = np.asarray(bounds, float)
    obj = sum(X[i, i] / b[i] ** 2 for i in range(n))
    if input_weight > 0:
        t = cp.Variable((m, m), symmetric=True)
        Mu = cp.bmat([[t, Y], [Y.T, X]])
        cons.append(0.5 * (Mu + Mu.T) >> 0)
        obj = obj + input_weight * cp.trace(t)
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=solver)
    if X.value is None:
        return None, None, str(prob.status)
    Xv = 0.5 * (X.value + X.value.T)
    P = np.linalg.inv(Xv)
    return 0.5 * (P + P.T), Y.value @ P, str(prob.status)


def contraction(P, K, jacobians, points) -> float:
    """max over points of ||P^{1/2} (A + B K) P^{-1/2}||_2."""
    w, V = np.linalg.eigh(P)
    Ph, Pmh = V @ np.diag(np.sqrt(w)) @ V.T, V @ np.diag(1 / np.sqrt(w)) @ V.T
    worst = 0.0
    for pt in points:
        A, B = jacobians(*pt)
        worst = max(worst, float(np.linalg.norm(Ph @ (A + B @ K) @ Pmh, 2)))
    return worst


def design(jacobians, design_points, verify_points, rho: float, bounds, input_weight: float = 0.0,
           solver: str = "CLARABEL") -> IncrementalDesign:
    P, K, status = solve_lmi(jacobians, design_points, rho, bounds, input_weight, solver)
    if P is None:
        raise ValueError(f"incremental LMI infeasible at rho = {rho} on {len(design_points)} points ({status})")
    Pi = np.linalg.inv(P)
    return IncrementalDesign(P=P, K=K, rho=rho, rho_verified=contraction(P, K, jacobians, verify_points),
                             c=np.sqrt(np.diag(Pi)), kappa_max=float(np.sqrt(np.max(np.diag(K @ Pi @ K.T)))),
                             lam_max=float(np.linalg.eigvalsh(P)[-1]), status=status,
                             design_points=len(design_points), verify_points=len(verify_points))
