"""Condensed QPs solved on a working set of rows with DAQP (dual active set), for MPCs whose full row count dwarfs the
rows that can ever be active.

`affine_chain` gives the prediction of x_{l+1} = A x_l + B v_l + E from x_0 as x_l = a_l + Gam_l V (V = stacked v).

`WorkingSetQP.solve` minimises 1/2 y'Hy + f'y over lo <= y <= hi and all rows A_r y <= b_r of a family that is never
formed as a whole: `rows(idx)` builds the requested rows, `residual(y)` evaluates A y - b for every row (scaled to
unit right-hand sides, so one tolerance fits all) from the problem's structure, e.g. by simulating the prediction.
It solves the QP restricted to a working set W, adds every row the solution violates, and repeats. Each restricted
QP relaxes the full one, so a restricted optimum that satisfies every row is the full optimum, and an infeasible
restriction proves the full QP infeasible: the answer is exact, not a heuristic. After `max_rounds` the remaining
rows are all added (one last exact solve).

DAQP needs a positive definite H; the caller regularises variables without a cost (here the tube sizes s, with
weight ~1e-8 of the cost's scale, which only picks the smallest admissible s among equal-cost solutions).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from .qp import QPResult

INF = 1e30  # DAQP's infinity


def affine_chain(A, B, E, x0, N: int) -> tuple[np.ndarray, np.ndarray]:
    """(Gam (..., N+1, n, N m), a (..., N+1, n)) with x_l = a_l + Gam_l V for x_{l+1} = A x_l + B v_l + E from x_0.

    Gam_l's block j is A^(l-1-j) B (j < l, else 0) and a_l = A^l x_0 + sum_{k<l} A^k E. The powers A^k [B x_0 E]
    come by doubling (log2 N batched products) and Gam by one gather. Leading axes of A, B, E batch several
    chains with the same x_0 (e.g. the theta_hat and theta_bar predictions in one call)."""
    A, B, E = (np.asarray(M, float) for M in (A, B, E))
    n, m = B.shape[-2:]
    lead = np.broadcast_shapes(A.shape[:-2], B.shape[:-2], E.shape[:-1])
    x0 = np.broadcast_to(np.asarray(x0, float), (*lead, n))
    P = np.concatenate([np.broadcast_to(B, (*lead, n, m)), x0[..., None],
                        np.broadcast_to(E, (*lead, n))[..., None]], axis=-1)[..., None, :, :]  # k = 0
    Ap = np.broadcast_to(A, (*lead, n, n))[..., None, :, :]
    while P.shape[-3] < N + 1:  # P[k] = A^k [B x0 E] for k < 2^i
        P = np.concatenate([P, Ap @ P], axis=-3)
        Ap = Ap @ Ap
    P = P[..., :N + 1, :, :]
    l, j = np.arange(N + 1)[:, None], np.arange(N)[None, :]
    Pz = np.concatenate([np.zeros((*lead, 1, n, m)), P[..., :N, :, :m]], axis=-3)  # Pz[k] = A^(k-1) B, Pz[0] = 0
    Gam = Pz[..., np.where(j < l, l - j, 0), :, :]  # (..., N+1, N, n, m)
    Gam = np.swapaxes(Gam, -3, -2).reshape(*lead, N + 1, n, N * m)
    a = P[..., :, m].copy()
    a[..., 1:, :] += np.cumsum(P[..., :N, :, m + 1], axis=-2)
    return Gam, a


_STATUS = {1: "solved", 2: "solved", -1: "primal_infeasible", -2: "dual_infeasible", -3: "cycling",
           -4: "unbounded", -5: "max_iter_reached", -6: "nonconvex", -7: "overdetermined_working_set"}


class WorkingSetQP:
    """Exact row generation around DAQP (module docstring). Keeps the last working set for the next solve."""

    def __init__(self, n_rows: int, tol: float = 1e-8, max_rounds: int = 8):
        self.n_rows, self.tol, self.max_rounds = int(n_rows), float(tol), int(max_rounds)
        self.working = np.zeros(0, dtype=int)
        self.active = np.zeros(0, dtype=int)
        self.last_rounds = 0
        self.last_rows = 0

    def solve(self, H, f, lo, hi, rows: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
              residual: Callable[[np.ndarray], np.ndarray], start: np.ndarray | None = None) -> QPResult:
        import daqp
        t0 = time.perf_counter()
        W = np.unique(self.working if start is None else np.asarray(start, int))
        iters, y, status = 0, None, "solved"
        for rnd in range(self.max_rounds + 1):
            A_w, b_w = rows(W)
            bu = np.concatenate([hi, b_w])
            bl = np.concatenate([lo, np.full(len(W), -INF)])
            sense = np.zeros(len(bu), dtype=np.int32)
            if self.active.size:  # the last solution's active rows start DAQP's active set
                sense[len(hi) + np.flatnonzero(np.isin(W, self.active))] = 1
            y, fval, flag, info = daqp.solve(H, f, A_w.reshape(len(W), len(f)), bu, bl, sense)
            if flag not in (1, 2) and np.any(sense):  # a stale warm set can be rejected: solve cold
                y, fval, flag, info = daqp.solve(H, f, A_w.reshape(len(W), len(f)), bu, bl, np.zeros_like(sense))
            iters += int(info["iterations"])
            if flag not in (1, 2):
                status = _STATUS.get(int(flag), f"daqp_{flag}")
                y = None
                break
            r = residual(y)
            viol = np.flatnonzero(r > self.tol)
            new = np.setdiff1d(viol, W, assume_unique=False)
            if new.size == 0:
                break
            W = np.union1d(W, new) if rnd < self.max_rounds - 1 else np.arange(self.n_rows)
        else:
            status = "max_rounds"
            y = None
        self.last_rounds, self.last_rows = rnd + 1, len(W)
        if y is not None:  # keep the rows that are active (or nearly) for the next solve (r: y's residual)
            self.working = np.flatnonzero(r > -1e-6)
            self.active = np.flatnonzero(r > -1e-9)
            obj = float(0.5 * y @ H @ y + f @ y)
        else:
            obj = np.nan
        ms = (time.perf_counter() - t0) * 1e3
        return QPResult(z=y, status=status, solved=y is not None, solve_ms=ms, iterations=iters, objective=obj)
