"""Projected LMS point estimate (thesis eqs. 2.20-2.21, Lemma 4).

    th_tilde_k = th_hat_{k-1} + mu D_{k-1}^T (x_k - A(th_hat_{k-1}) x_{k-1} - B(th_hat_{k-1}) u_{k-1} - E(th_hat_{k-1}))
    th_hat_k   = Proj_{Theta_k}(th_tilde_k)              (Euclidean projection; a clip for a box Theta_k)

Gain bound (Lemma 4): 1/mu > sup_{(x,u) in Z} ||D(x,u)||_2^2. Then
    sum_k ||x_tilde_{1|k}||^2 <= (1/mu) ||th_hat_0 - th*||^2 + sum_k ||w_k||^2.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..core.models import AffineModel
from . import _kernels


def lms_gain_bound(model: AffineModel, x_vertices: np.ndarray, u_vertices: np.ndarray) -> float:
    """sup ||D(x,u)||_2^2 over the box of (x, u) vertices (||D||^2 is convex, so a vertex attains the max).

    D(x, u) = Dx(x) + Du(u) is affine, so every vertex pair is one sum; ||D||_2^2 is the largest eigenvalue of the
    p x p matrix D'D, taken in batches (2^n x 2^m pairs for a box: 65536 for the 12-state quadrotor)."""
    X = np.atleast_2d(np.asarray(x_vertices, float))
    U = np.atleast_2d(np.asarray(u_vertices, float))
    Dx = np.einsum("pij,aj->aip", model.A, X)  # (nx, n, p)
    Du = np.einsum("pij,bj->bip", model.B, U) + model.E.T[None]  # (nu, n, p)
    best, chunk = 0.0, max(1, 200_000 // max(1, len(U)))
    for a0 in range(0, len(X), chunk):
        D = Dx[a0:a0 + chunk, None] + Du[None]  # (chunk, nu, n, p)
        G = np.einsum("abip,abiq->abpq", D, D)
        best = max(best, float(np.linalg.eigvalsh(G)[..., -1].max()))
    return best


def lms_step(model: AffineModel, theta_hat, mu: float, x_prev, u_prev, x, lo, hi) -> np.ndarray:
    err = np.asarray(x, float) - model.step(x_prev, u_prev, theta_hat)
    th = np.asarray(theta_hat, float) + mu * model.regressor(x_prev, u_prev).T @ err
    return np.clip(th, lo, hi)


def lms_bound_violation(mu: float, sup_D2: float) -> str | None:
    """Why the gain `mu` breaks the Lemma-4 bound 1/mu > sup ||D||^2, or None when it keeps it."""
    bound = 1.0 / sup_D2 if sup_D2 > 0 else np.inf
    if mu < bound:
        return None
    return (f"LMS gain mu={mu:g} violates the Lemma-4 bound 1/sup||D||^2 = {bound:g}; "
            "the l2 prediction-error guarantee does not hold")


class LMSEstimator:
    def __init__(self, model: AffineModel, theta0, mu: float, sup_D2: float, policy: str = "enforce",
                 enabled: bool = True, kernel: bool | None = None):
        self.bound = 1.0 / sup_D2 if sup_D2 > 0 else np.inf
        msg = lms_bound_violation(mu, sup_D2)
        if msg is not None:
            if policy == "enforce":
                raise ValueError(msg)
            warnings.warn(msg, stacklevel=2)
        self.model, self.mu, self.enabled = model, mu, enabled
        self.theta0 = np.asarray(theta0, float)
        self.theta_hat = self.theta0.copy()
        # the compiled step (docs/kernels.md), chosen once: `kernel` None follows _kernels.ENABLED, False keeps
        # `lms_step` (the reference); models other than AffineModel's own always run the reference
        self._kernel = _kernels.lms_kernel(model, kernel) if enabled else None

    def reset(self) -> None:
        self.theta_hat = self.theta0.copy()

    def update(self, x_prev, u_prev, x, lo, hi) -> np.ndarray:
        if self._kernel is not None:
            self.theta_hat = self._kernel.step(self.theta_hat, self.mu, x_prev, u_prev, x, lo, hi)
        elif self.enabled:
            self.theta_hat = lms_step(self.model, self.theta_hat, self.mu, x_prev, u_prev, x, lo, hi)
        else:
            self.theta_hat = np.clip(self.theta_hat, lo, hi)
        return self.theta_hat
