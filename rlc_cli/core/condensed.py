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

`WorkingSetQP.solve_factored` is the same row generation for a family given as one dense (A, b) and H given by its
Cholesky factor R (H = R'R, from LAPACK): in z = R y the QP is DAQP's least-distance form (H = I), so DAQP does
not refactorise H on every call (its own unblocked Cholesky cost 0.3-0.5 ms of a 100 x 100 H, LAPACK's 0.05 ms);
the variable bounds become rows of the family. Same optimum: a change of variables, not of the problem.

`WorkingSetQP.solve_cuts` generalises the row generation to a family of convex piecewise-affine rows
phi_r(y) <= 0 (e.g. a constraint on a tube size given by a max-recursion, `max_affine_chain`): at a point y it
adds, for every violated row, the affine piece of phi_r that is active at y (a supporting cut, tight at y). Each cut
is implied by its row, so the restricted QP still relaxes the full one and a restricted optimum that satisfies
every row is the full optimum; with finitely many pieces per row the loop ends. Kelley's cutting-plane method
(Kelley 1960, J. SIAM 8(4)) applied to the constraints, solved by DAQP as above.

The structured condensing (`chain_powers`, `condensed_hessian`, `toeplitz_mul`, `toeplitz_tmul`) uses that the
prediction matrix is block Toeplitz, Gam_l's block j = A^(l-1-j) B, so the Hessian of a stage cost
sum_l x_l' Q_l x_l + 2 x_l' S v_l + v_l' R v_l comes from N stage matrices (a backward sum, no (N n) x (N m) product):
O(N^2 m^2 n) instead of O(N^3 m^2 n), the difference between 26 ms and < 1 ms at N = 80 on the 12-state plant.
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


def chain_powers(A, B, N: int) -> tuple[np.ndarray, np.ndarray]:
    """(Pw (N+1, n, n), Pz (N+1, n, m)): Pw[k] = A^k and Pz[k] = A^(k-1) B (Pz[0] = 0), by doubling (log2 N
    products of stacked matrices). Pz[l - j] is block j of Gam_l (see `affine_chain`)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    P = np.concatenate([B, np.eye(n)], axis=1)[None]  # P[k] = A^k [B I]
    Ap = A[None]
    while P.shape[0] < N + 1:
        P = np.concatenate([P, Ap @ P], axis=0)
        Ap = Ap @ Ap
    P = P[:N + 1]
    Pz = np.concatenate([np.zeros((1, n, m)), P[:N, :, :m]], axis=0)
    return np.ascontiguousarray(P[:, :, m:]), Pz


def chain_offset(Pw, E, x0) -> np.ndarray:
    """a (N+1, n) with a_l = A^l x_0 + sum_{k<l} A^k E (the prediction at V = 0), from the powers Pw[k] = A^k."""
    a = Pw @ np.asarray(x0, float)
    a[1:] += np.cumsum(Pw[:-1] @ np.asarray(E, float), axis=0)
    return a


def gamma_of(Pz) -> np.ndarray:
    """Gam (N+1, n, N m) from Pz (`chain_powers`): Gam_l's block j = Pz[l - j] for j < l, else 0."""
    N = Pz.shape[0] - 1
    n, m = Pz.shape[1:]
    l, j = np.arange(N + 1)[:, None], np.arange(N)[None, :]
    G = Pz[np.where(j < l, l - j, 0)]  # (N+1, N, n, m)
    return np.swapaxes(G, 1, 2).reshape(N + 1, n, N * m)


def _skew(Y, lead: int, shape, strides_of):
    """A strided view of Y padded with `lead` zero blocks in front along axis 0 (so that block indices that fall
    below 0 read zeros): element idx of the view is Yp[lead + sum_i c_i idx_i, ...] for the integer coefficients of
    `strides_of` (one tuple (c_0, c_1, ...) of multipliers of Yp's strides per view axis). No copy."""
    from numpy.lib.stride_tricks import as_strided
    Yp = np.zeros((lead + Y.shape[0], *Y.shape[1:]))
    Yp[lead:] = Y
    st = Yp.strides
    return as_strided(Yp[lead:], shape=shape, strides=[sum(c * s_ for c, s_ in zip(cs, st)) for cs in strides_of],
                      writeable=False)


def toeplitz_mul(Pz, V) -> np.ndarray:
    """(N+1, n): row l = Gam_l V = sum_{j<l} Pz[l-j] v_j, for V (N, m): one product Pz[k] v_j for every (k, j)
    and a skewed sum (Pz[0] = 0 covers j = l, the zero padding j > l)."""
    N1, n, m = Pz.shape
    N = N1 - 1
    Y = (Pz.reshape(N1 * n, m) @ np.asarray(V, float).reshape(N, m).T).reshape(N1, n, N)  # Y[k, :, j] = Pz[k] v_j
    # X[l, a] = sum_j Y[l - j, a, j]
    return _skew(Y, N - 1, (N1, n, N), ((1, 0, 0), (0, 1, 0), (-1, 0, 1))).sum(axis=2)


def toeplitz_tmul(Pz, C) -> np.ndarray:
    """(N, m): row j = sum_{l>j} Pz[l-j]' c_l = (sum_l Gam_l' c_l)'s block j, for C (N+1, n) (row 0 unused): one
    product Pz[k]' c_l for every (k, l) and a skewed sum (Pz[0] = 0 covers l = j, the zero padding l < j)."""
    N1, n, m = Pz.shape
    N = N1 - 1
    Y = (np.swapaxes(Pz, 1, 2).reshape(N1 * m, n) @ np.asarray(C, float).T).reshape(N1, m, N1)  # Pz[k]' c_l
    # g[j, a] = sum_l Y[l - j, a, l]
    return _skew(Y, N - 1, (N, m, N1), ((-1, 0, 0), (0, 1, 0), (1, 0, 1))).sum(axis=2)


def condensed_hessian(Pw, Pz, Q, S, R, P) -> np.ndarray:
    """Hq (N m x N m) with V' Hq V the quadratic part of sum_{l<N} x_l'Q x_l + 2 x_l'S v_l + v_l'R v_l + x_N'P x_N
    over x_l = a_l + Gam_l V (Q, P symmetric), returned by its upper triangle (the diagonal blocks in full, the rest
    zero) in Fortran order: what LAPACK's Cholesky (`dpotrf`, upper) reads, without a copy.

    With S_j = sum_{l>j} (A^(l-1-j))' Q_l A^(l-1-j) (Q_N = P), block (i, j) for i <= j is Pz[j-i+1]' S_j B +
    Pz[j-i]' S, plus R on the diagonal. Every product (S_j B)' Pz[d+1] comes from one (N m x n) (n x (2N-1) m) product
    (d = j - i from -(N-1), zero blocks, to N-1) and block (j, i) of the transpose reads entry (j, d) through a
    skewed view that walks memory forward (cache-friendly at N = 80, where H has 10^5 entries)."""
    N = Pz.shape[0] - 1
    n, m = Pz.shape[1:]
    B = Pz[1]
    Pt = np.swapaxes(Pw[:N], 1, 2)
    U = Pt @ Q @ Pw[:N]  # U[k] = (A^k)' Q A^k
    cs = np.concatenate([np.zeros((1, n, n)), np.cumsum(U[:N - 1], axis=0)])  # cs[t] = sum_{k<t} U_k
    rev = np.arange(N - 1, -1, -1)  # j -> N-1-j
    T = (cs[rev] + Pt[rev] @ P @ Pw[rev]) @ B  # S_j B, S_j = sum_{k<N-1-j} U_k + (A^(N-1-j))' P A^(N-1-j)
    PX = np.zeros((n, 2 * N - 1, m))  # PX[:, c] = Pz[c - N + 2] for c >= N - 1 (d = c - N + 1 >= 0), else 0
    PX[:, N - 1:] = np.swapaxes(Pz[1:], 0, 1)
    Y = (np.swapaxes(T, 1, 2).reshape(N * m, n) @ PX.reshape(n, -1)).reshape(N, m, 2 * N - 1, m)
    WX = np.zeros((m, 2 * N - 1, m))  # S' Pz[d] (the cross term, transposed), d >= 1
    WX[:, N:] = (S.T @ Pz[1:N]).transpose(1, 0, 2)
    Y += WX[None]
    Y[:, :, N - 1] += R  # the diagonal blocks (d = 0), R symmetric
    from numpy.lib.stride_tricks import as_strided
    s0, s1, s2, s3 = Y.strides  # lower[j, b, i, a] = Y[j, b, N-1 + j - i, a]
    low = as_strided(Y[:, :, N - 1:], shape=(N, m, N, m), strides=(s0 + s2, s1, -s2, s3), writeable=False)
    return np.ascontiguousarray(low).reshape(N * m, N * m).T


def simulate(A, B, E, x0, V) -> np.ndarray:
    """(N+1, n): x_{l+1} = A x_l + B v_l + E from x_0 (V: (N, m)), the prediction a_l + Gam_l V by recursion."""
    V = np.asarray(V, float)
    BV = V @ np.asarray(B, float).T + E
    X = np.empty((V.shape[0] + 1, len(x0)))
    X[0] = x = np.asarray(x0, float)
    for l in range(V.shape[0]):
        X[l + 1] = x = A @ x + BV[l]
    return X


def max_affine_chain(a0, Hs, C) -> tuple[np.ndarray, np.ndarray]:
    """(alpha (N+1, k), arg (N, k)) of the recursion alpha_{l+1} = max_i (Hs[i] alpha_l + C[l, i]) (elementwise
    over the k rows, i over the pieces) from alpha_0 = a0, with arg[l, j] the piece attaining row j's maximum.
    Hs (n_i, k, k), C (N, n_i, k). With Hs >= 0 the recursion is monotone: alpha_l is the elementwise smallest
    solution of alpha_{l+1} >= Hs[i] alpha_l + C[l, i] for every i (flexible_tube.py)."""
    N = C.shape[0]
    out = np.empty((N + 1, len(a0)))
    arg = np.empty((N, len(a0)), dtype=np.intp)
    out[0] = a = np.asarray(a0, float)
    for l in range(N):
        Y = Hs @ a + C[l]
        arg[l] = i = np.argmax(Y, axis=0)
        out[l + 1] = a = np.take_along_axis(Y, i[None], axis=0)[0]
    return out, arg


def chain_jacobians(Hs, Bs, arg, upto: int) -> list[np.ndarray]:
    """[M_0..M_upto], M_l (k, N m) = d alpha_l / d V of `max_affine_chain` at its pieces `arg`, where C[l, i]
    depends on V through Bs[i] v_l (Bs (n_i, k, m)): M_0 = 0, M_{l+1} = Hs[arg_l, rows] M_l + (block l:
    Bs[arg_l, rows]). The chain is affine in V on the region of these pieces (alpha_l = M_l V + const) and, with
    Hs >= 0, below the max-recursion everywhere: the supporting cut of `WorkingSetQP.solve_cuts`."""
    N = arg.shape[0]
    k, m = Bs.shape[1:]
    rows = np.arange(k)
    M = [np.zeros((k, N * m))]
    for l in range(upto):
        Mn = np.zeros((k, N * m))
        if l:
            Mn[:, :l * m] = Hs[arg[l], rows] @ M[-1][:, :l * m]
        Mn[:, l * m:(l + 1) * m] = Bs[arg[l], rows]
        M.append(Mn)
    return M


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

    def solve_factored(self, R, d, f, A, b, residual: Callable[[np.ndarray], np.ndarray] | None = None,
                       start: np.ndarray | None = None) -> QPResult:
        """min 1/2 y'Hy + f'y over A y <= b (every row of the family, dense; variable bounds as rows), with
        H = blkdiag(R'R, diag(d)^2) (R upper triangular, Fortran order: H's Cholesky factor, computed once per H by
        the caller; d > 0 for the trailing variables), by row generation as `solve`; each restricted QP goes to
        DAQP in z = (R y_1, d y_2): min 1/2 z'z + (H^-1/2 f)'z over (A_W H^-1/2) z <= b_W. `residual(y)` (optional)
        evaluates A y - b from the problem's structure (default: the product)."""
        import daqp
        from scipy.linalg.lapack import dtrtrs
        t0 = time.perf_counter()
        nv, n_rows, n1 = len(f), A.shape[0], R.shape[0]
        inW = np.zeros(n_rows, bool)
        inW[self.working if start is None else np.asarray(start, int)] = True
        was_active = np.zeros(n_rows, bool)
        was_active[self.active] = True
        fz = np.concatenate([dtrtrs(R, f[:n1], lower=0, trans=1)[0], f[n1:] / d])
        eye = self._eye(nv)
        iters, y, status, r = 0, None, "solved", None
        for rnd in range(self.max_rounds + 1):
            W = np.flatnonzero(inW)
            if W.size == 0:  # no rows: the unconstrained optimum (DAQP counts its check as one iteration)
                z, flag = -fz, 1
                iters += 1
            else:
                AW = A[W]
                Mw = np.empty_like(AW)  # A_W H^-1/2
                Mw[:, :n1] = dtrtrs(R, AW[:, :n1].T, lower=0, trans=1)[0].T
                Mw[:, n1:] = AW[:, n1:] / d
                bu, bl = b[W], np.full(W.size, -INF)
                sense = was_active[W].astype(np.int32)
                z, _, flag, info = daqp.solve(eye, fz, Mw, bu, bl, sense)
                if flag not in (1, 2) and np.any(sense):  # a stale warm set can be rejected: solve cold
                    z, _, flag, info = daqp.solve(eye, fz, Mw, bu, bl, np.zeros_like(sense))
                iters += int(info["iterations"])
            if flag not in (1, 2):
                status = _STATUS.get(int(flag), f"daqp_{flag}")
                y = None
                break
            y = np.concatenate([dtrtrs(R, z[:n1], lower=0, trans=0)[0], z[n1:] / d])
            r = A @ y - b if residual is None else residual(y)
            new = (r > self.tol) & ~inW
            if not new.any():
                break
            if rnd < self.max_rounds - 1:
                inW |= new
            else:
                inW[:] = True
        else:
            status, y = "max_rounds", None
        self.last_rounds, self.last_rows = rnd + 1, int(inW.sum())
        if y is not None:
            self.working = np.flatnonzero(r > -1e-6)
            self.active = np.flatnonzero(r > -1e-9)
            obj = float(0.5 * z @ z + f @ y)
        else:
            if status != "max_rounds":  # the rows that proved it infeasible: the next solve starts from them
                self.working, self.active = np.flatnonzero(inW), np.zeros(0, dtype=int)
            obj = np.nan
        ms = (time.perf_counter() - t0) * 1e3
        return QPResult(z=y, status=status, solved=y is not None, solve_ms=ms, iterations=iters, objective=obj)

    def solve_cuts(self, R, f, evaluate: Callable[[np.ndarray], tuple[np.ndarray, Callable]],
                   start: np.ndarray | None = None) -> QPResult:
        """min 1/2 y'Hy + f'y over phi_r(y) <= 0 for every row r of a convex piecewise-affine family (module
        docstring), H = R'R (R upper triangular, Fortran order). `evaluate(y)` returns (phi(y) for every row, scaled
        to unit right-hand sides, and `cuts(idx) -> (A, b)`: the affine pieces of rows idx active at y, A y' <= b).
        Round 0 solves without rows; then the violated rows and those of the last solution's working set (`start`,
        default the kept one) are added as cuts at each round's solution until none is violated. `max_rounds`
        without convergence is status "max_rounds" (no solution: the caller falls back to an exact solver)."""
        import daqp
        from scipy.linalg.lapack import dtrtrs
        t0 = time.perf_counter()
        nv = len(f)
        fz = dtrtrs(R, f, lower=0, trans=1)[0]
        eye = self._eye(nv)
        prev = self.working if start is None else np.asarray(start, int)
        A_c, b_c, cut = np.zeros((0, nv)), np.zeros(0), [np.zeros(0, dtype=int)]
        iters, y, status, phi = 0, None, "solved", None
        for rnd in range(self.max_rounds + 1):
            if not b_c.size:  # no rows: the unconstrained optimum
                z, flag = -fz, 1
                iters += 1
            else:
                Mw = dtrtrs(R, A_c.T, lower=0, trans=1)[0].T  # A_c H^-1/2
                z, _, flag, info = daqp.solve(eye, fz, np.ascontiguousarray(Mw), b_c, np.full(b_c.size, -INF),
                                              np.zeros(b_c.size, dtype=np.int32))
                iters += int(info["iterations"])
            if flag not in (1, 2):
                status, y = _STATUS.get(int(flag), f"daqp_{flag}"), None
                break
            y = dtrtrs(R, z, lower=0, trans=0)[0]
            phi, cuts = evaluate(y)
            new = np.flatnonzero(phi > self.tol)
            if rnd == 0:
                new = np.union1d(new, prev)
            if not np.any(phi > self.tol):
                break
            A_n, b_n = cuts(new)
            A_c, b_c = np.vstack([A_c, A_n]), np.concatenate([b_c, b_n])
            cut.append(new)
        else:
            status, y = "max_rounds", None
        self.last_rounds, self.last_rows = rnd + 1, int(b_c.size)
        if y is not None:
            self.working = np.flatnonzero(phi > -1e-6)
            self.active = np.flatnonzero(phi > -1e-9)
            obj = float(0.5 * z @ z + f @ y)
        else:
            if status != "max_rounds":  # the rows whose cuts proved it infeasible: the next solve starts from them
                self.working = np.unique(np.concatenate(cut))
            obj = np.nan
        ms = (time.perf_counter() - t0) * 1e3
        return QPResult(z=y, status=status, solved=y is not None, solve_ms=ms, iterations=iters, objective=obj)

    def _eye(self, n: int) -> np.ndarray:
        e = getattr(self, "_eye_n", None)
        if e is None or e.shape[0] != n:
            e = self._eye_n = np.eye(n)
        return e
