# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled condensed LC tube QP (docs/kernels.md, "LC step"): the per-step work of `LambdaTube._solve_condensed`
(rlc_cli/controllers/lambda_tube.py, the numpy reference and the definition) in one call.

The QP is the reference's, over V = (v_0..v_{N-1}) alone:

    min 1/2 V'(2 Hq(th_hat))V + g'V   s.t.  phi_j(V) <= 0 for every row j

with the tube sizes given by their max-recursion sigma_0 = s0, sigma_{l+1} = max(0, max_r rr_r sigma_l + ex_r
x_bar_l + ev_r v_l - base_r) (the smallest s of the sparse QP: its rows are monotone in s, and s has no cost) and the
rows, in the reference's order: the tightened constraints (l = 0..N-1, unit right-hand sides) (F_K x_bar_l + G v_l +
c sigma_l - f) / max(1, |f|) <= 0, the terminal facets H_x (x_bar_N - x_ref) + sigma_N - a_f <= 0. Each phi_j is
convex and piecewise affine in V, so the rows enter as exact cutting planes (Kelley 1960): at a point V* the affine
piece active there, tight at V* and below phi_j everywhere.

The kernel computes

- the theta_hat chain and the Hessian by its backward recursion S_{N-1} = P, S_j = H11 + A_cl' S_{j+1} A_cl, block
  (i, j), i <= j: Pz_{j-i+1}' S_j B + Pz_{j-i}' H12 (+ R on the diagonal), its Cholesky factor U (2 Hq = U'U) by
  LAPACK's dpotrf, the products by BLAS (scipy's, bound on the first kernel made through the C-API capsules of
  scipy.linalg.cython_lapack and cython_blas: no build-time dependency);
- the gradient by the adjoint recursion lam_{N-1} = c_N, lam_j = c_{j+1} + A_cl' lam_{j+1}, g_j = B' lam_j + ...;
- every row's value by simulating the theta_bar prediction and the tube (O(N (rows per stage) (n + m)), the family
  is never formed); a cut's coefficients from the pieces' Jacobian chain J_{l+1} = rr J_l + ex Gam_l + ev E_l;

and solves the QP by a dual active-set method on its least-distance form u = U V + U^-T g: min 1/2 |u|^2 s.t.
M u <= d over the cuts found so far, M = A U^-1, d = b + M U^-T g (Goldfarb and Idnani, Math. Prog. 27, 1983; the
scheme of DAQP, Arnström et al., IEEE TAC 67(8), 2022): from a dual feasible lam >= 0 on a working set W, the
equality-constrained dual solution lam* (M_W M_W' lam* = -d_W, by a Cholesky factor updated when a cut enters and
by Givens rotations when one leaves) is taken when lam* >= 0 and the most violated cut enters; otherwise lam moves
towards lam* until a component reaches zero and that cut leaves. A cut dependent on W moves lam along the null
direction of M_W' (infeasible when no component blocks). When no cut is violated the rows themselves are evaluated
and the violated ones add their cuts; when none is, the point is the QP's optimum (the cuts relax the rows). The
last solution's active rows give the next solve's first cuts (lam = 0 there: dual feasible).

Anything out of the ordinary (an iteration or cut limit, a Hessian that is not positive definite) is a status the
caller answers by running the reference. Matrices are row-major and flattened, except U (column-major upper, as
LAPACK writes it)."""

from libc.math cimport sqrt, hypot, copysign, fabs
from libc.string cimport memset, memcpy
from cpython.pycapsule cimport PyCapsule_GetPointer, PyCapsule_GetName
import numpy as np

ctypedef void (*dpotrf_t)(char*, int*, double*, int*, int*) noexcept nogil
ctypedef void (*dgemm_t)(char*, char*, int*, int*, int*, double*, double*, int*, double*, int*, double*, double*,
                         int*) noexcept nogil
ctypedef void (*dtr_t)(char*, char*, char*, int*, double*, int*, double*, int*) noexcept nogil
cdef dpotrf_t _dpotrf = NULL
cdef dgemm_t _dgemm = NULL
cdef dtr_t _dtrsv = NULL
cdef dtr_t _dtrmv = NULL


def _bind_lapack():
    """dpotrf, dgemm, dtrsv and dtrmv from scipy's LAPACK and BLAS, bound on the first kernel made (importing this
    module stays light: the CLI's start imports no scipy.linalg, tests/test_startup.py)."""
    global _dpotrf, _dgemm, _dtrsv, _dtrmv
    if _dpotrf != NULL:
        return
    from scipy.linalg import cython_blas, cython_lapack
    cap = cython_lapack.__pyx_capi__["dpotrf"]
    _dpotrf = <dpotrf_t>PyCapsule_GetPointer(cap, PyCapsule_GetName(cap))
    cap = cython_blas.__pyx_capi__["dgemm"]
    _dgemm = <dgemm_t>PyCapsule_GetPointer(cap, PyCapsule_GetName(cap))
    cap = cython_blas.__pyx_capi__["dtrsv"]
    _dtrsv = <dtr_t>PyCapsule_GetPointer(cap, PyCapsule_GetName(cap))
    cap = cython_blas.__pyx_capi__["dtrmv"]
    _dtrmv = <dtr_t>PyCapsule_GetPointer(cap, PyCapsule_GetName(cap))


cdef int TINY_MM = 128  # products of at most this many multiply-adds in plain loops: a BLAS call costs more there


cdef inline void _mm(int M, int Nc, int Kk, const double* A, int lda, bint At, const double* B, int ldb, double beta,
                     double* C, int ldc, double alpha=1.0) noexcept nogil:
    """Row-major C (M x Nc) = alpha op(A) B + beta C, op(A) = A (M x Kk, leading dimension lda) or, At, A' (A: Kk x M).
    BLAS is column-major: a row-major X is the column-major X', so this is C' = B' op(A)'. Tiny products (the
    2-state loops' stage products) in plain loops."""
    cdef char ta = b'N', tb = b'T' if At else b'N'
    cdef double s
    cdef int i, j, k
    if M * Nc * Kk <= TINY_MM:
        for i in range(M):
            for j in range(Nc):
                s = 0.0
                for k in range(Kk):
                    s += (A[k * lda + i] if At else A[i * lda + k]) * B[k * ldb + j]
                C[i * ldc + j] = alpha * s if beta == 0.0 else alpha * s + beta * C[i * ldc + j]
        return
    _dgemm(&ta, &tb, &Nc, &M, &Kk, &alpha, <double*>B, &ldb, <double*>A, &lda, &beta, C, &ldc)

cdef enum:
    K_SOLVED = 0
    K_INFEASIBLE = 1
    K_MAX_ITER = 2
    K_NOT_PD = 3

SOLVED, INFEASIBLE, MAX_ITER, NOT_PD = K_SOLVED, K_INFEASIBLE, K_MAX_ITER, K_NOT_PD

cdef double DUAL_TOL = 1e-12   # lam* component counted as negative below -DUAL_TOL
cdef double DEP_TOL = 1e-11    # a cut is dependent on W when its new Cholesky pivot^2 < DEP_TOL |M_j|^2
cdef double LAM_BIG = 1e10     # `_diverged`: multipliers this large are checked for a Farkas ray
cdef double FARKAS_TOL = 1e-9
cdef double TIE = 1e-12        # choices within TIE (relative) of the best are ties, won by the lowest index: the path
                               # (and the iteration count) does not depend on the round-off of one BLAS or another


cdef inline bint _beats(double t, double best) noexcept nogil:
    """t is larger than best by more than a tie."""
    return t > best + TIE * (1.0 + fabs(best))


cdef double[::1] _flat(object a):
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1).copy()


cdef inline double _dot(const double* a, const double* b, int k) noexcept nogil:
    cdef int i
    cdef double s = 0.0
    for i in range(k):
        s += a[i] * b[i]
    return s


cdef class LCCondensedKernel:
    """One LC controller's condensed QP (module docstring). Built once; `solve` per step."""

    cdef readonly int n, m, p, N, nz, nt, nH, nV, nrows, max_iter, max_cuts
    cdef readonly double s0, tol
    # constants
    cdef double[::1] A0, A, B0, B, E0, E, K, Q, H11, H12, R, Pf, FK, G, f, c, sc, Cx, Cv, ce, w_rows, Hx, a_f
    cdef double[::1] FKt, Gt  # F_K', G' (row-major n x nz, m x nz: the rows' products as one GEMM)
    cdef int[::1] row_facet
    # theta_bar block (rows), theta_hat block (cost)
    cdef double[::1] Ab, Bb, Eb, Pzb, ex, ev, base, rr, bar_key
    cdef double[::1] Ah, Bh, Eh, Pzh, PzT, ABh, U, hat_key, Sj, Tj, tmp_nn, tmp_nn2
    cdef bint have_bar, have_hat
    # per step
    cdef double[::1] ah, lam_adj, g, fz, phi, V, u, xb, sig, J, crow
    cdef int[::1] arg
    cdef int J_upto
    # the cuts (pool) and the active set (positions in the pool)
    cdef double[::1] pa, pM, pb, pd
    cdef int[::1] prow, pin
    cdef int n_pool
    cdef int[::1] W, warm
    cdef int nW, n_warm
    cdef double[::1] L, lam, lam_star, v, wv
    cdef readonly int last_iterations, last_rows, last_cuts
    cdef readonly bint last_farkas  # the last verdict INFEASIBLE came from `_diverged`
    cdef int[::1] layout  # `solve_packed`'s offsets (th_hat, th_bar, eta, rho, x_k, x_ref, u_ss, eta (x) u_0)
    cdef object _args  # the constructor's arguments (`__reduce__`: the kernel pickles as its definition)

    def __init__(self, A0, A, B0, B, E0, E, K, Q, H11, H12, R, Pf, FK, G, f, c, sc, Cx, Cv, ce, w_rows, row_facet,
                 Hx, a_f, double s0, int N, double tol, int max_iter=0, int max_cuts=0, layout=None):
        _bind_lapack()
        self._args = (A0, A, B0, B, E0, E, K, Q, H11, H12, R, Pf, FK, G, f, c, sc, Cx, Cv, ce, w_rows, row_facet,
                      Hx, a_f, s0, N, tol, max_iter, max_cuts, layout)
        self.layout = np.full(8, -1, dtype=np.intc) if layout is None else np.asarray(layout, dtype=np.intc).copy()
        if self.layout.shape[0] != 8:
            raise ValueError("layout: the 8 offsets of solve_packed's parameter vector")
        A = np.asarray(A, float)
        B = np.asarray(B, float)
        self.p, self.n, self.m = A.shape[0], A.shape[1], B.shape[2]
        self.N = N
        self.nz = np.asarray(FK).shape[0]
        self.nt = np.asarray(w_rows).size
        self.nH = np.asarray(Hx).shape[0]
        self.nV = N * self.m
        self.nrows = N * self.nz + self.nH
        self.s0, self.tol = s0, tol
        self.max_iter = max_iter if max_iter > 0 else 20 * self.nV + 100
        self.max_cuts = max_cuts if max_cuts > 0 else 4 * self.nV + 64
        nz, nH = self.nz, self.nH
        c, f, sc = (np.broadcast_to(np.asarray(v, float), (nz,)) for v in (c, f, sc))
        a_f = np.broadcast_to(np.asarray(a_f, float), (nH,))
        if np.any(c < 0):
            raise ValueError("the tightening c must be >= 0 (the rows are then monotone in the tube size)")
        for name, val in (("A0", A0), ("A", A), ("B0", B0), ("B", B), ("E0", E0), ("E", E), ("K", K), ("Q", Q),
                          ("H11", H11), ("H12", H12), ("R", R), ("Pf", Pf), ("FK", FK), ("G", G), ("f", f), ("c", c),
                          ("sc", sc), ("Cx", Cx), ("Cv", Cv), ("ce", ce), ("w_rows", w_rows), ("Hx", Hx),
                          ("a_f", a_f)):
            _set_flat(self, name, val)
        self.row_facet = np.ascontiguousarray(row_facet, dtype=np.intc).copy()
        self.FKt = np.ascontiguousarray(np.asarray(FK, float).T).reshape(-1).copy()
        self.Gt = np.ascontiguousarray(np.asarray(G, float).reshape(nz, -1).T).reshape(-1).copy()
        n, m, nV, cap = self.n, self.m, self.nV, self.max_cuts
        z = lambda k: np.zeros(max(k, 1))  # noqa: E731
        self.Ab, self.Bb, self.Eb, self.Pzb = z(n * n), z(n * m), z(n), z((N + 1) * n * m)
        self.ex, self.ev, self.base, self.rr = z(self.nt * n), z(self.nt * m), z(self.nt), z(self.nt)
        self.bar_key = z(2 * self.p + self.nH + self.p * m + n)
        self.Ah, self.Bh, self.Eh, self.Pzh = z(n * n), z(n * m), z(n), z((N + 1) * n * m)
        self.PzT, self.ABh = z((N + 1) * n * m), z(n * (n + m))
        self.U, self.hat_key = z(nV * nV), z(self.p)
        self.Sj, self.Tj, self.tmp_nn, self.tmp_nn2 = z(n * n), z(N * n * m), z(n * (n + m)), z(n * n)
        self.ah, self.lam_adj, self.g, self.fz = z((N + 1) * n), z(N * n), z(nV), z(nV)
        self.phi, self.V, self.u = z(self.nrows), z(nV), z(nV)
        self.xb, self.sig = z((N + 1) * n), z(N + 1)
        self.J, self.crow = z((N + 1) * nV), z(nV)
        self.arg = np.zeros(max(N, 1), dtype=np.intc)
        self.pa, self.pM, self.pb, self.pd = z(cap * nV), z(cap * nV), z(cap), z(cap)
        self.prow, self.pin = np.zeros(cap, dtype=np.intc), np.zeros(cap, dtype=np.intc)
        self.W, self.warm = np.zeros(nV + 1, dtype=np.intc), np.zeros(cap, dtype=np.intc)
        self.nW, self.n_warm, self.n_pool = 0, 0, 0
        self.L, self.lam, self.lam_star = z((nV + 1) * (nV + 1)), z(nV + 1), z(nV + 1)
        self.v, self.wv = z(nV + 1), z(nV + 1)
        self.have_bar, self.have_hat = False, False

    def __reduce__(self):
        return (LCCondensedKernel, self._args)

    # ------------------------------------------------------------------ the model at theta
    cdef void _at(self, const double* th, double* Ao, double* Bo, double* Eo) noexcept nogil:
        """A_cl(th) = A(th) + B(th) K, B(th), E(th) of the affine model (AffineModel.A_of/B_of/E_of)."""
        cdef int n = self.n, m = self.m, p = self.p, i, j, k, q
        cdef double s
        for i in range(n * n):
            s = self.A0[i]
            for q in range(p):
                s += th[q] * self.A[q * n * n + i]
            Ao[i] = s
        for i in range(n * m):
            s = self.B0[i]
            for q in range(p):
                s += th[q] * self.B[q * n * m + i]
            Bo[i] = s
        for i in range(n):
            s = self.E0[i]
            for q in range(p):
                s += th[q] * self.E[q * n + i]
            Eo[i] = s
        for i in range(n):
            for j in range(n):
                s = 0.0
                for k in range(m):
                    s += Bo[i * m + k] * self.K[k * n + j]
                Ao[i * n + j] += s

    cdef void _powers(self, const double* Acl, const double* Bm, double* Pz) noexcept nogil:
        """Pz[0] = 0, Pz[k] = A_cl^(k-1) B (k = 1..N), each n x m."""
        cdef int n = self.n, m = self.m, k
        memset(Pz, 0, n * m * sizeof(double))
        memcpy(Pz + n * m, Bm, n * m * sizeof(double))
        for k in range(2, self.N + 1):
            _mm(n, m, n, Acl, n, False, Pz + (k - 1) * n * m, m, 0.0, Pz + k * n * m, m)

    # ------------------------------------------------------------------ theta_bar: the tube rows at eta
    cdef void _set_bar(self, const double* th_bar, const double* eta, const double* rho, const double* eu0) noexcept nogil:
        cdef int n = self.n, m = self.m, p = self.p, nt = self.nt, r, j, k
        cdef double s
        self._at(th_bar, &self.Ab[0], &self.Bb[0], &self.Eb[0])
        self._powers(&self.Ab[0], &self.Bb[0], &self.Pzb[0])
        for r in range(nt):
            for k in range(n):
                s = 0.0
                for j in range(p):
                    s += eta[j] * self.Cx[(r * p + j) * n + k]
                self.ex[r * n + k] = s
            for k in range(m):
                s = 0.0
                for j in range(p):
                    s += eta[j] * self.Cv[(r * p + j) * m + k]
                self.ev[r * m + k] = s
            s = -self.w_rows[r]
            for j in range(p):
                s -= self.ce[r * p + j] * eta[j]
                for k in range(m):
                    s += self.Cv[(r * p + j) * m + k] * eu0[j * m + k]
            self.base[r] = s
            self.rr[r] = rho[self.row_facet[r]]

    # ------------------------------------------------------------------ theta_hat: the Hessian and its factor
    cdef int _set_hat(self, const double* th_hat) noexcept nogil:
        """The theta_hat chain and the upper triangle of 2 Hq with its Cholesky factor (module docstring): S_{N-1} =
        P, S_j = H11 + A_cl' S_{j+1} A_cl, T_j = S_j B; block (i, j), i <= j, is Pz_{j-i+1}' T_j + (i < j ?
        Pz_{j-i}' H12 : R). Column block j of U (column-major) is, read row-major, the m x (j+1) m matrix of the
        blocks' transposes, [T_j' Pz_{j+1} .. T_j' Pz_1] + [H12' Pz_j .. H12' Pz_1 | R]: two GEMMs over PH, the
        powers side by side in reverse (block column N - k is Pz_k), written in place."""
        cdef int n = self.n, m = self.m, N = self.N, nV = self.nV, ldp = (N + 1) * m, j, i, a, b, k, info = 0
        cdef double* S = &self.Sj[0]
        cdef double* T1 = &self.tmp_nn[0]
        cdef double* Acl = &self.Ah[0]
        cdef double* Bm = &self.Bh[0]
        cdef double* Pz = &self.Pzh[0]
        cdef double* PH = &self.PzT[0]
        cdef double* T = &self.Tj[0]
        cdef double* AB = &self.ABh[0]
        cdef double* Uc = &self.U[0]
        cdef double* col
        cdef char uplo = b'U'
        self._at(th_hat, Acl, Bm, &self.Eh[0])
        self._powers(Acl, Bm, Pz)
        for k in range(N + 1):  # PH (n x (N + 1) m): block column N - k = Pz_k
            for i in range(n):
                memcpy(&PH[i * ldp + (N - k) * m], &Pz[(k * n + i) * m], m * sizeof(double))
        for i in range(n):  # AB = [A_cl | B] (n x (n + m)): S A and S B in one product per stage
            memcpy(&AB[i * (n + m)], &Acl[i * n], n * sizeof(double))
            memcpy(&AB[i * (n + m) + n], &Bm[i * m], m * sizeof(double))
        memcpy(S, &self.Pf[0], n * n * sizeof(double))
        j = N - 1
        while True:
            _mm(n, n + m, n, S, n, False, AB, n + m, 0.0, T1, n + m)  # T1 = S_j [A | B]
            for i in range(n):  # T_j = S_j B
                memcpy(&T[(j * n + i) * m], &T1[i * (n + m) + n], m * sizeof(double))
            if j == 0:
                break
            memcpy(S, &self.H11[0], n * n * sizeof(double))
            _mm(n, n, n, Acl, n, True, T1, n + m, 1.0, S, n)  # S_{j-1} = H11 + A' (S_j A)
            j -= 1
        for j in range(N):
            col = Uc + j * m * nV  # rows j m .. j m + m - 1 of U' (row-major, leading dimension nV)
            _mm(m, (j + 1) * m, n, &T[j * n * m], m, True, &PH[(N - j - 1) * m], ldp, 0.0, col, nV, 2.0)
            if j > 0:
                _mm(m, j * m, n, &self.H12[0], m, True, &PH[(N - j) * m], ldp, 1.0, col, nV, 2.0)
            for a in range(m):  # + R on the diagonal block (R symmetric)
                for b in range(m):
                    col[a * nV + j * m + b] += 2.0 * self.R[a * m + b]
        _dpotrf(&uplo, &nV, Uc, &nV, &info)
        return info

    # ------------------------------------------------------------------ per step: the gradient
    cdef double _gradient(self, const double* xk, const double* xr, const double* uss) noexcept nogil:
        """g (the V part of the QP's linear term) and the constant of `LambdaTube._hat_gradient`; fz = R^-T (g, 0)."""
        cdef int n = self.n, m = self.m, N = self.N, l, i, j, t, k
        cdef double s, const = 0.0
        cdef double* ah = &self.ah[0]
        cdef double* lam = &self.lam_adj[0]
        cdef double* Acl = &self.Ah[0]
        cdef double* Bm = &self.Bh[0]
        cdef double* qx = &self.tmp_nn2[0]  # qx (n)
        cdef double qv_k
        memcpy(ah, xk, n * sizeof(double))
        for l in range(N):
            for i in range(n):
                s = self.Eh[i]
                for t in range(n):
                    s += Acl[i * n + t] * ah[l * n + t]
                ah[(l + 1) * n + i] = s
        for i in range(n):  # qx = -2 Q xr - 2 H12 uss
            s = 0.0
            for t in range(n):
                s += self.Q[i * n + t] * xr[t]
            for t in range(m):
                s += self.H12[i * m + t] * uss[t]
            qx[i] = -2.0 * s
        # adjoint: lam_{N-1} = c_N = 2 P a_N - 2 P xr; lam_j = c_{j+1} + A' lam_{j+1}, c_l = 2 H11 a_l + qx
        for i in range(n):
            s = 0.0
            for t in range(n):
                s += self.Pf[i * n + t] * (ah[N * n + t] - xr[t])
            lam[(N - 1) * n + i] = 2.0 * s
        l = N - 2
        while l >= 0:
            for i in range(n):
                s = qx[i]
                for t in range(n):
                    s += 2.0 * self.H11[i * n + t] * ah[(l + 1) * n + t]
                for t in range(n):
                    s += Acl[t * n + i] * lam[(l + 1) * n + t]
                lam[l * n + i] = s
            l -= 1
        for j in range(N):
            for k in range(m):
                s = 0.0
                for t in range(n):
                    s += Bm[t * m + k] * lam[j * n + t] + 2.0 * self.H12[t * m + k] * ah[j * n + t]
                qv_k = 0.0
                for t in range(m):
                    qv_k += self.R[k * m + t] * uss[t]
                self.g[j * m + k] = s - 2.0 * qv_k
        # const = sum_{l<N} a_l'H11 a_l + a_l'qx + a_N'P a_N - 2 (P xr)'a_N
        for l in range(N + 1):
            for i in range(n):
                s = 0.0
                for t in range(n):
                    s += (self.H11[i * n + t] if l < N else self.Pf[i * n + t]) * ah[l * n + t]
                const += ah[l * n + i] * s
                if l < N:
                    const += ah[l * n + i] * qx[i]
                else:
                    s = 0.0
                    for t in range(n):
                        s += self.Pf[i * n + t] * xr[t]
                    const -= 2.0 * s * ah[N * n + i]
        return const

    # ------------------------------------------------------------------ the rows at V
    cdef void _evaluate(self, const double* xk, const double* xr) noexcept nogil:
        """phi (every row) at self.V: the theta_bar prediction, the tube's max-recursion (arg: the piece of each
        stage, -1 the zero piece s >= 0), the rows (the reference's `evaluate`)."""
        cdef int n = self.n, m = self.m, N = self.N, nz = self.nz, nt = self.nt, l, r, i, t, best_r
        cdef double s, best
        cdef double* xb = &self.xb[0]
        cdef double* sig = &self.sig[0]
        cdef const double* Vl
        memcpy(xb, xk, n * sizeof(double))
        sig[0] = self.s0
        for l in range(N):
            Vl = &self.V[l * m]
            for i in range(n):
                s = self.Eb[i]
                for t in range(n):
                    s += self.Ab[i * n + t] * xb[l * n + t]
                for t in range(m):
                    s += self.Bb[i * m + t] * Vl[t]
                xb[(l + 1) * n + i] = s
            best, best_r = 0.0, -1
            for r in range(nt):
                s = self.rr[r] * sig[l] - self.base[r]
                for t in range(n):
                    s += self.ex[r * n + t] * xb[l * n + t]
                for t in range(m):
                    s += self.ev[r * m + t] * Vl[t]
                if s > best:
                    best, best_r = s, r
            sig[l + 1] = best
            self.arg[l] = best_r
        # the tightened constraints: phi (N x nz) = X_bar F_K' + V G', then (. + c sigma_l - f) / sc
        _mm(N, nz, n, xb, n, False, &self.FKt[0], nz, 0.0, &self.phi[0], nz)
        _mm(N, nz, m, &self.V[0], m, False, &self.Gt[0], nz, 1.0, &self.phi[0], nz)
        for l in range(N):
            for r in range(nz):
                self.phi[l * nz + r] = (self.phi[l * nz + r] + self.c[r] * sig[l] - self.f[r]) / self.sc[r]
        for r in range(self.nH):
            s = sig[N] - self.a_f[r]
            for t in range(n):
                s += self.Hx[r * n + t] * (xb[N * n + t] - xr[t])
            self.phi[N * nz + r] = s
        self.J_upto = 0
        memset(&self.J[0], 0, self.nV * sizeof(double))  # J_0 = 0 (sigma_0 = s0 is fixed)

    cdef void _gam(self, const double* mx, int l, double* out) noexcept nogil:
        """out (nV) += mx' Gam_l (theta_bar): block i < l is mx' Pz[l - i]."""
        cdef int n = self.n, m = self.m, i, a, t
        cdef double s
        for i in range(l):
            for a in range(m):
                s = 0.0
                for t in range(n):
                    s += mx[t] * self.Pzb[((l - i) * n + t) * m + a]
                out[i * m + a] += s

    cdef double* _jac(self, int l) noexcept nogil:
        """J_l = d sigma_l / dV on the pieces of the last `_evaluate` (computed up to l once per evaluation)."""
        cdef int nV = self.nV, m = self.m, k, a, r
        cdef double* J = &self.J[0]
        cdef double rho
        while self.J_upto < l:
            k = self.J_upto
            r = self.arg[k]
            memset(&J[(k + 1) * nV], 0, nV * sizeof(double))
            if r >= 0:
                rho = self.rr[r]
                for a in range(k * m):
                    J[(k + 1) * nV + a] = rho * J[k * nV + a]
                self._gam(&self.ex[r * self.n], k, &J[(k + 1) * nV])
                for a in range(m):
                    J[(k + 1) * nV + k * m + a] += self.ev[r * m + a]
            self.J_upto = k + 1
        return &J[l * nV]

    cdef int _add_cut(self, int j) noexcept nogil:
        """The cut of row j at self.V into the pool (coefficients a, b = a'V - phi_j, M = U^-T a, d = b + M fz);
        its pool position, or -1 when the pool is full."""
        cdef int nV = self.nV, n = self.n, m = self.m, N = self.N, nz = self.nz, k = self.n_pool, l, r, i, t
        cdef double* a
        cdef double* Mj
        cdef double* Jl
        cdef double s, cr, scale
        cdef double* Uc = &self.U[0]
        cdef char up = b'U', tr = b'T', nd = b'N'
        cdef int one = 1
        if k >= self.max_cuts:
            return -1
        a = &self.pa[k * nV]
        memset(a, 0, nV * sizeof(double))
        if j < N * nz:
            l, r = j // nz, j % nz
            self._gam(&self.FK[r * n], l, a)
            for i in range(m):
                a[l * m + i] += self.G[r * m + i]
            cr, scale = self.c[r], self.sc[r]
            if cr != 0.0 and l > 0:
                Jl = self._jac(l)
                for i in range(nV):
                    a[i] += cr * Jl[i]
            for i in range(nV):
                a[i] /= scale
        else:
            r = j - N * nz
            self._gam(&self.Hx[r * n], N, a)
            Jl = self._jac(N)
            for i in range(nV):
                a[i] += Jl[i]
        self.pb[k] = _dot(a, &self.V[0], nV) - self.phi[j]
        Mj = &self.pM[k * nV]
        memcpy(Mj, a, nV * sizeof(double))  # U' M = a
        _dtrsv(&up, &tr, &nd, &nV, Uc, &nV, Mj, &one)
        self.pd[k] = self.pb[k] + _dot(Mj, &self.fz[0], nV)
        self.prow[k] = j
        self.pin[k] = 0
        self.n_pool = k + 1
        return k

    # ------------------------------------------------------------------ the active set
    cdef bint _append(self, int j) noexcept nogil:
        """Add pool cut j to W (lam_j = 0) if it is independent of W; False (W unchanged) when dependent. v holds
        L^-1 M_W M_j' afterwards either way."""
        cdef int k = self.nW, i, t, ny = self.nV, ld = self.nV + 1
        cdef double* mj = &self.pM[j * ny]
        cdef double* L = &self.L[0]
        cdef double s, nj = _dot(mj, mj, ny), delta
        for i in range(k):
            s = _dot(&self.pM[self.W[i] * ny], mj, ny)
            for t in range(i):
                s -= L[i * ld + t] * self.v[t]
            self.v[i] = s / L[i * ld + i]
        delta = nj - _dot(&self.v[0], &self.v[0], k)
        if delta <= DEP_TOL * nj or nj <= 0.0:
            return False
        for t in range(k):
            L[k * ld + t] = self.v[t]
        L[k * ld + k] = sqrt(delta)
        self.W[k] = j
        self.pin[j] = 1
        self.lam[k] = 0.0
        self.nW = k + 1
        return True

    cdef void _remove(self, int q) noexcept nogil:
        """Remove position q of W: L's row q deleted, the Hessenberg rest restored by Givens rotations."""
        cdef int k = self.nW, i, jj, ld = self.nV + 1
        cdef double* L = &self.L[0]
        cdef double a, b, cth, sth, rr
        self.pin[self.W[q]] = 0
        for i in range(q, k - 1):
            self.W[i] = self.W[i + 1]
            self.lam[i] = self.lam[i + 1]
            for jj in range(i + 2):
                L[i * ld + jj] = L[(i + 1) * ld + jj]
        for jj in range(q, k - 1):  # zero L[jj, jj+1] by rotating columns jj, jj+1 (rows jj..k-2)
            a, b = L[jj * ld + jj], L[jj * ld + jj + 1]
            rr = hypot(a, b)
            if rr == 0.0:
                continue
            cth, sth = a / rr, b / rr
            for i in range(jj, k - 1):
                a, b = L[i * ld + jj], L[i * ld + jj + 1]
                L[i * ld + jj] = cth * a + sth * b
                L[i * ld + jj + 1] = -sth * a + cth * b
            if L[jj * ld + jj] < 0.0:  # keep a positive diagonal
                for i in range(jj, k - 1):
                    L[i * ld + jj] = -L[i * ld + jj]
        self.nW = k - 1

    cdef void _chol_solve(self, double* x) noexcept nogil:
        """x <- (L L')^-1 x over the current W."""
        cdef int k = self.nW, i, t, ld = self.nV + 1
        cdef double* L = &self.L[0]
        cdef double s
        for i in range(k):
            s = x[i]
            for t in range(i):
                s -= L[i * ld + t] * x[t]
            x[i] = s / L[i * ld + i]
        i = k - 1
        while i >= 0:
            s = x[i]
            for t in range(i + 1, k):
                s -= L[t * ld + i] * x[t]
            x[i] = s / L[i * ld + i]
            i -= 1

    cdef void _chol_solve_v(self) noexcept nogil:
        """wv = L^-T v (v = L^-1 M_W M_j' from the failed `_append`): (M_W M_W') wv = M_W M_j'."""
        cdef int k = self.nW, i, t, ld = self.nV + 1
        cdef double s
        i = k - 1
        while i >= 0:
            s = self.v[i]
            for t in range(i + 1, k):
                s -= self.L[t * ld + i] * self.wv[t]
            self.wv[i] = s / self.L[i * ld + i]
            i -= 1

    cdef void _primal(self) noexcept nogil:
        """u = -M_W' lam*, V = U^-1 (u - fz)."""
        cdef int nV = self.nV, i, t
        cdef double* mj
        cdef double* Uc = &self.U[0]
        cdef double s
        cdef char up = b'U', ntr = b'N', nd = b'N'
        cdef int one = 1
        for i in range(nV):
            self.u[i] = 0.0
        for i in range(self.nW):
            mj = &self.pM[self.W[i] * nV]
            s = self.lam_star[i]
            for t in range(nV):
                self.u[t] -= s * mj[t]
        for i in range(nV):  # U V = u - fz
            self.V[i] = self.u[i] - self.fz[i]
        _dtrsv(&up, &ntr, &nd, &nV, Uc, &nV, &self.V[0], &one)

    cdef int _enter(self, int j, double lam_j, int* it) noexcept nogil:
        """Pool cut j enters W carrying lam_j; a cut dependent on W first moves lam along the null direction of
        M_W' (each such move removes the blocking cut). K_SOLVED (entered), K_INFEASIBLE or K_MAX_ITER."""
        cdef int i, q
        cdef double t, step
        while not self._append(j):
            self._chol_solve_v()  # wv = (M_W M_W')^-1 M_W M_j': M_j = sum wv_i M_Wi
            q, step = -1, 0.0
            for i in range(self.nW):
                if self.wv[i] > DUAL_TOL:
                    t = self.lam[i] / self.wv[i]
                    if q < 0 or _beats(step, t):
                        q, step = i, t
            if q < 0:  # the dual is unbounded along the direction: no point satisfies W and j
                return K_INFEASIBLE
            for i in range(self.nW):
                self.lam[i] -= step * self.wv[i]
            lam_j += step
            self._remove(q)
            it[0] += 1
            if it[0] >= self.max_iter:
                return K_MAX_ITER
        self.lam[self.nW - 1] = lam_j
        return K_SOLVED

    cdef bint _diverged(self) noexcept nogil:
        """The dual has run off (max lam > LAM_BIG) along a Farkas ray: y = lam / |lam|_1 >= 0 with |M_W' y| <=
        FARKAS_TOL max_i |M_i| and d_W' y < 0, so every u with M_W u <= d_W has |u| >= -d_W' y / |M_W' y|
        (> 1e9 here): the QP is infeasible. Degenerate dependent cuts can otherwise trade places at ever larger
        multipliers without the exact test (no blocking multiplier) ever firing."""
        cdef int i, t, nV = self.nV
        cdef double big = 0.0, tot = 0.0, dy = 0.0, r, rmax = 0.0, mmax = 0.0, y
        cdef double* mj
        for i in range(self.nW):
            big = self.lam[i] if self.lam[i] > big else big
            tot += self.lam[i]
        if big <= LAM_BIG:
            return False
        for t in range(nV):
            self.crow[t] = 0.0
        for i in range(self.nW):
            y = self.lam[i] / tot
            mj = &self.pM[self.W[i] * nV]
            dy += y * self.pd[self.W[i]]
            for t in range(nV):
                self.crow[t] += y * mj[t]
                mmax = fabs(mj[t]) if fabs(mj[t]) > mmax else mmax
        for t in range(nV):
            r = fabs(self.crow[t])
            rmax = r if r > rmax else rmax
        return dy < 0.0 and rmax <= FARKAS_TOL * mmax and -dy > 1e9 * rmax

    cdef int _dual_active_set(self, const double* xk, const double* xr) noexcept nogil:
        cdef int it = 0, i, j, k, q, nV = self.nV, st, first = 1
        cdef double worst, alpha, t
        cdef bint neg
        self.nW = 0
        self.n_pool = 0
        self.last_farkas = False
        while it < self.max_iter:
            it += 1
            for i in range(self.nW):
                self.lam_star[i] = -self.pd[self.W[i]]
            self._chol_solve(&self.lam_star[0])
            neg = False
            for i in range(self.nW):
                if self.lam_star[i] < -DUAL_TOL:
                    neg = True
                    break
            if neg:  # lam moves towards lam* until a component reaches zero; that cut leaves
                q, alpha = -1, 1.0
                for i in range(self.nW):
                    if self.lam_star[i] < -DUAL_TOL:
                        t = self.lam[i] / (self.lam[i] - self.lam_star[i])
                        if q < 0 or _beats(alpha, t):
                            q, alpha = i, t
                for i in range(self.nW):
                    self.lam[i] += alpha * (self.lam_star[i] - self.lam[i])
                self._remove(q)
                continue
            for i in range(self.nW):
                self.lam[i] = self.lam_star[i] if self.lam_star[i] > 0.0 else 0.0
            self._primal()
            k, worst = -1, self.tol  # the most violated cut of the pool
            for i in range(self.n_pool):
                if not self.pin[i]:
                    t = _dot(&self.pa[i * nV], &self.V[0], nV) - self.pb[i]
                    if _beats(t, worst):
                        k, worst = i, t
            if k < 0:  # every cut holds: the rows themselves; the most violated one's cut enters
                self._evaluate(xk, xr)
                j, worst = -1, self.tol
                for i in range(self.nrows):
                    if _beats(self.phi[i], worst):
                        j, worst = i, self.phi[i]
                if j < 0:  # the cuts relax the rows: a point satisfying every row is the optimum
                    self.last_iterations = it
                    return K_SOLVED
                k = self._add_cut(j)
                if k < 0:
                    self.last_iterations = it
                    return K_MAX_ITER
                if first and self.n_warm > 0:
                    # the last solution's active rows: their cuts start W (lam = 0, dual feasible). The point is not
                    # W's optimum yet, so nothing enters before lam* is taken (a cut may enter, and infeasibility
                    # be concluded, only where W is tight at the point); j's cut waits in the pool
                    first = 0
                    for i in range(self.n_warm):
                        if self.warm[i] != j:
                            q = self._add_cut(self.warm[i])
                            if q < 0:
                                self.last_iterations = it
                                return K_MAX_ITER
                            self._append(q)
                    if self.nW > 0:
                        continue
                first = 0
            st = self._enter(k, 0.0, &it)
            if st == K_SOLVED and self._diverged():
                st = K_INFEASIBLE
                self.last_farkas = True
            if st != K_SOLVED:
                self.last_iterations = it
                return st
        self.last_iterations = it
        return K_MAX_ITER

    # ------------------------------------------------------------------ the steady-state input
    def steady_input(self, const double[::1] th, const double[::1] xr):
        """u_ss with x_ref = A(th) x_ref + B(th) u_ss + E(th), as `AffineModel.steady_input`: for one input its closed
        form, else the least-squares solution by Householder QR (the same solution as numpy's lstsq for a B of full
        column rank); None where B(th) is rank deficient (the caller runs the model's own)."""
        cdef int n = self.n, m = self.m, p = self.p, i, j, k, q
        cdef double s, alpha, vn, f, d
        Bq = np.empty(n * m)
        rq = np.empty(n)
        u = np.empty(m)
        cdef double[::1] Bm = Bq, r = rq, uu = u
        cdef double[::1] diag = np.empty(m)
        for i in range(n * m):
            s = self.B0[i]
            for q in range(p):
                s += th[q] * self.B[q * n * m + i]
            Bm[i] = s
        for i in range(n):  # r = x_ref - A(th) x_ref - E(th)
            s = xr[i] - self.E0[i]
            for q in range(p):
                s -= th[q] * self.E[q * n + i]
            for j in range(n):
                d = self.A0[i * n + j]
                for q in range(p):
                    d += th[q] * self.A[q * n * n + i * n + j]
                s -= d * xr[j]
            r[i] = s
        if m == 1:
            s, d = 0.0, 0.0
            for i in range(n):
                s += Bm[i] * Bm[i]
                d += Bm[i] * r[i]
            if s > 0:
                uu[0] = d / s
                return u
            return None
        for k in range(m):  # Householder: B = Q R, r <- Q' r; v_k in B's column k (rows k..n-1)
            s = 0.0
            for i in range(k, n):
                s += Bm[i * m + k] * Bm[i * m + k]
            if s == 0.0:
                return None
            alpha = -copysign(sqrt(s), Bm[k * m + k])
            diag[k] = alpha
            Bm[k * m + k] -= alpha
            vn = 0.0
            for i in range(k, n):
                vn += Bm[i * m + k] * Bm[i * m + k]
            for j in range(k + 1, m):
                d = 0.0
                for i in range(k, n):
                    d += Bm[i * m + k] * Bm[i * m + j]
                f = 2.0 * d / vn
                for i in range(k, n):
                    Bm[i * m + j] -= f * Bm[i * m + k]
            d = 0.0
            for i in range(k, n):
                d += Bm[i * m + k] * r[i]
            f = 2.0 * d / vn
            for i in range(k, n):
                r[i] -= f * Bm[i * m + k]
        s = 0.0
        for k in range(m):
            s = fabs(diag[k]) if fabs(diag[k]) > s else s
        for k in range(m):  # numpy's lstsq default: singular values below max(n, m) eps s_max count as zero
            if fabs(diag[k]) <= 1e-13 * s:
                return None
        k = m - 1
        while k >= 0:  # R u = (Q' r)[:m]
            d = r[k]
            for j in range(k + 1, m):
                d -= Bm[k * m + j] * uu[j]
            uu[k] = d / diag[k]
            k -= 1
        return u

    # ------------------------------------------------------------------ the call
    def solve(self, const double[::1] th_hat, const double[::1] th_bar, const double[::1] eta,
              const double[::1] rho, const double[::1] xk, const double[::1] xr, const double[::1] uss,
              const double[::1] eu0):
        """(status, z, objective): status SOLVED / INFEASIBLE / MAX_ITER / NOT_PD; z, where SOLVED, the solution
        in the sparse QP's layout (x_hat (N+1, n), x_bar (N+1, n), V (N, m), the tube sigma (N+1)), else None."""
        return self._call(&th_hat[0], &th_bar[0], &eta[0], &rho[0], &xk[0], &xr[0], &uss[0], &eu0[0])

    def solve_packed(self, const double[::1] prm):
        """`solve` with its arguments in one parameter vector at the offsets of `layout` (the constructor's)."""
        cdef int* o = &self.layout[0]
        if o[0] < 0 or prm.shape[0] < o[7] + self.p * self.m:
            raise ValueError("solve_packed: no layout given, or the parameter vector is too short")
        return self._call(&prm[o[0]], &prm[o[1]], &prm[o[2]], &prm[o[3]], &prm[o[4]], &prm[o[5]], &prm[o[6]],
                          &prm[o[7]])

    cdef tuple _call(self, const double* th_hat, const double* th_bar, const double* eta, const double* rho,
                     const double* xk, const double* xr, const double* uss, const double* eu0):
        cdef int i, n = self.n, N = self.N, nV = self.nV, p = self.p, m = self.m, info, status, l, t, o
        cdef bint same = self.have_bar
        cdef double* key = &self.bar_key[0]
        cdef double const, s, obj
        cdef double* Uc
        cdef double* zp
        cdef char up = b'U', tr = b'T', ntr = b'N', nd = b'N'
        cdef int one = 1
        o = 2 * p + self.nH
        for i in range(self.nH):
            if rho[i] < 0.0:  # the max-recursion is the smallest tube only for rho >= 0: the reference answers
                return MAX_ITER, None, float("nan")
        if same:  # the rows' key: theta_bar, eta, rho, eu0 (x_ref enters at evaluation)
            for i in range(p):
                same = same and key[i] == th_bar[i] and key[p + i] == eta[i]
            for i in range(self.nH):
                same = same and key[2 * p + i] == rho[i]
            for i in range(p * m):
                same = same and key[o + i] == eu0[i]
        if not same:
            self._set_bar(th_bar, eta, rho, eu0)
            for i in range(p):
                key[i], key[p + i] = th_bar[i], eta[i]
            for i in range(self.nH):
                key[2 * p + i] = rho[i]
            for i in range(p * m):
                key[o + i] = eu0[i]
            self.have_bar = True
        same = self.have_hat
        for i in range(p):
            same = same and self.hat_key[i] == th_hat[i]
        if not same:
            info = self._set_hat(th_hat)
            if info != 0:
                self.have_hat = False
                return NOT_PD, None, float("nan")
            for i in range(p):
                self.hat_key[i] = th_hat[i]
            self.have_hat = True
        const = self._gradient(xk, xr, uss)
        Uc = &self.U[0]
        memcpy(&self.fz[0], &self.g[0], nV * sizeof(double))  # fz = U^-T g
        _dtrsv(&up, &tr, &nd, &nV, Uc, &nV, &self.fz[0], &one)
        status = self._dual_active_set(xk, xr)
        self.last_rows, self.last_cuts = self.nW, self.n_pool
        for i in range(self.n_pool):
            self.pin[i] = 0
        if status != K_SOLVED:
            self.n_warm = 0
            # after an infeasible solve the next one starts cold: warm-started from the rows of the proof, the
            # dual iteration cycled on the direct plant's robust tube (to the iteration limit every other step)
            return status, None, float("nan")
        self.n_warm = 0  # the next solve starts from the rows of the cuts with lam > 0
        for i in range(self.nW):
            if self.lam[i] > 0.0:
                self.warm[self.n_warm] = self.prow[self.W[i]]
                self.n_warm += 1
        z = np.empty(2 * (N + 1) * n + nV + N + 1)
        cdef double[::1] zv = z
        zp = &zv[0]
        memcpy(zp, xk, n * sizeof(double))  # x_hat by the theta_hat recursion
        for l in range(N):
            for i in range(n):
                s = self.Eh[i]
                for t in range(n):
                    s += self.Ah[i * n + t] * zp[l * n + t]
                for t in range(m):
                    s += self.Bh[i * m + t] * self.V[l * m + t]
                zp[(l + 1) * n + i] = s
        memcpy(zp + (N + 1) * n, &self.xb[0], (N + 1) * n * sizeof(double))  # the last evaluation: at the solution
        memcpy(zp + 2 * (N + 1) * n, &self.V[0], nV * sizeof(double))
        memcpy(zp + 2 * (N + 1) * n + nV, &self.sig[0], (N + 1) * sizeof(double))
        obj = const
        memcpy(&self.u[0], &self.V[0], nV * sizeof(double))  # 1/2 |U V|^2 + g'V
        _dtrmv(&up, &ntr, &nd, &nV, Uc, &nV, &self.u[0], &one)
        for i in range(nV):
            obj += 0.5 * self.u[i] * self.u[i] + self.g[i] * self.V[i]
        return SOLVED, z, obj


cdef _set_flat(LCCondensedKernel k, str name, object val):
    cdef double[::1] v = _flat(val)
    if name == "A0": k.A0 = v
    elif name == "A": k.A = v
    elif name == "B0": k.B0 = v
    elif name == "B": k.B = v
    elif name == "E0": k.E0 = v
    elif name == "E": k.E = v
    elif name == "K": k.K = v
    elif name == "Q": k.Q = v
    elif name == "H11": k.H11 = v
    elif name == "H12": k.H12 = v
    elif name == "R": k.R = v
    elif name == "Pf": k.Pf = v
    elif name == "FK": k.FK = v
    elif name == "G": k.G = v
    elif name == "f": k.f = v
    elif name == "c": k.c = v
    elif name == "sc": k.sc = v
    elif name == "Cx": k.Cx = v
    elif name == "Cv": k.Cv = v
    elif name == "ce": k.ce = v
    elif name == "w_rows": k.w_rows = v
    elif name == "Hx": k.Hx = v
    elif name == "a_f": k.a_f = v
    else:
        raise KeyError(name)
