# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled per-step kernels (docs/kernels.md): the set-membership update and the projected LMS step, the same
algorithms as the numpy reference they replace (set_membership.py: `nonfalsified`, `box_intersect` with its interval,
separable and dual-simplex paths, the breach test and the hypercube/box rule of `SetMembership.update`;
point_estimate.py: `lms_step`), in the same order with the same tolerances, so the results agree with the reference to
round-off (tests/test_kernels.py). Only the HiGHS LP fallback of a dual simplex that did not converge and the
reinflation after a breach stay in Python (rare paths; the caller runs the reference there).

Matrices are row-major and flattened; the affine model's arrays are A (p, n, n), B (p, n, m), E (p, n), A0 (n, n),
B0 (n, m), E0 (n). Work buffers are allocated once per kernel object, and each call allocates only what it returns."""

from libc.math cimport fabs, INFINITY
import numpy as np

cdef enum:
    S_UPDATED = 0         # the set was updated (returned lo, hi, theta_bar, eta)
    S_BREACH = 1          # the data falsify the whole set: the caller counts the breach and reinflates or keeps it
    S_NO_CONVERGENCE = 2  # the dual simplex did not converge: the caller solves the HiGHS LP and settles in Python

UPDATED, BREACH, NO_CONVERGENCE = S_UPDATED, S_BREACH, S_NO_CONVERGENCE

cdef double TOL_INTERVAL = 1e-12  # interval_intersect's tol and its zero-row test
cdef double TOL_SIMPLEX = 1e-10   # _box_dual_simplex's tol
cdef double REL_SEPARABLE = 1e-12  # _separable's rel
cdef int MAX_ITER = 100


cdef const double[::1] _vec(object a, Py_ssize_t size) except *:
    """A contiguous float64 view of `a` (converted only when it is not one already), checked to have `size` items."""
    cdef const double[::1] v
    try:
        v = a
    except (TypeError, ValueError, BufferError):
        v = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    if v.shape[0] != size:
        raise ValueError(f"expected {size} values, got {v.shape[0]}")
    return v


cdef double[::1] _flat(object a):
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1).copy()


cdef void _regressor(const double* A, const double* B, const double* E, const double* x, const double* u,
                     int n, int m, int p, double* D) noexcept nogil:
    """D(x, u)[i, q] = sum_j A[q, i, j] x_j + sum_j B[q, i, j] u_j + E[q, i]  (AffineModel.regressor), D n x p."""
    cdef int i, j, q
    cdef double s, t
    for i in range(n):
        for q in range(p):
            s = 0.0
            for j in range(n):
                s += A[(q * n + i) * n + j] * x[j]
            t = 0.0
            for j in range(m):
                t += B[(q * n + i) * m + j] * u[j]
            D[i * p + q] = s + t + E[q * n + i]


cdef int _interval(double lo, double hi, const double* a, const double* b, int cnt,
                   double* lo_out, double* hi_out) noexcept nogil:
    """interval_intersect: [lo, hi] ∩ {th : a_r th <= b_r}; lo > hi when empty."""
    cdef int r, any_pos = 0, any_neg = 0
    cdef double mn = INFINITY, mx = -INFINITY, q
    for r in range(cnt):
        if a[r] > TOL_INTERVAL:
            q = b[r] / a[r]
            if any_pos == 0 or q < mn:
                mn = q
            any_pos = 1
        elif a[r] < -TOL_INTERVAL:
            q = b[r] / a[r]
            if any_neg == 0 or q > mx:
                mx = q
            any_neg = 1
    if any_pos and mn < hi:
        hi = mn
    if any_neg and mx > lo:
        lo = mx
    for r in range(cnt):
        if fabs(a[r]) <= TOL_INTERVAL and b[r] < -1e-12:
            lo_out[0], hi_out[0] = 1.0, 0.0
            return 1
    lo_out[0], hi_out[0] = lo, hi
    return 0


cdef void _empty(double* lo_out, double* hi_out, int p) noexcept nogil:
    cdef int q
    for q in range(p):
        lo_out[q], hi_out[q] = 1.0, 0.0


cdef int _lu_solve(double* M, double* rhs, int p, double* x) noexcept nogil:
    """x = M^-1 rhs by Gaussian elimination with partial pivoting (M and rhs are overwritten); 1 if singular."""
    cdef int i, j, k, piv
    cdef double big, t, f
    for k in range(p):
        piv, big = k, fabs(M[k * p + k])
        for i in range(k + 1, p):
            if fabs(M[i * p + k]) > big:
                piv, big = i, fabs(M[i * p + k])
        if piv != k:
            for j in range(p):
                t = M[k * p + j]; M[k * p + j] = M[piv * p + j]; M[piv * p + j] = t
            t = rhs[k]; rhs[k] = rhs[piv]; rhs[piv] = t
        for i in range(k + 1, p):
            f = M[i * p + k] / M[k * p + k]
            for j in range(k + 1, p):
                M[i * p + j] -= f * M[k * p + j]
            rhs[i] -= f * rhs[k]
    for i in range(p):
        if M[i * p + i] == 0.0:
            return 1
    for i in range(p - 1, -1, -1):
        t = rhs[i]
        for j in range(i + 1, p):
            t -= M[i * p + j] * x[j]
        x[i] = t / M[i * p + i]
    return 0


cdef class BoxKernel:
    """box_intersect (method "auto") for p parameters: the bounding box of {lo <= th <= hi} ∩ {G th <= g} by the
    interval closed form (p = 1), the separable closed form, else the exact dual simplex of `_box_dual_simplex`
    (its 2p LPs run one after another: each LP's pivots are its own, so the order changes nothing)."""
    cdef int p, cap
    cdef object _keep  # the numpy buffers behind the pointers below
    cdef double *Gn
    cdef double *gn
    cdef double *depth
    cdef double *Alp
    cdef double *blp
    cdef double *side
    cdef double *Binv
    cdef double *v
    cdef double *lam
    cdef double *col
    cdef double *LU
    cdef double *rhs
    cdef double *out
    cdef double *ta
    cdef double *tb
    cdef int *act
    cdef int *bigcol

    def __init__(self, int p, int rows):
        self.p = p
        self._grow(rows)

    cdef _grow(self, int rows):
        """Work buffers for `rows` rows of G (allocated once; grown only if a call brings more rows)."""
        cdef int p = self.p, M = rows + 2 * p
        cdef double[::1] w = np.zeros(rows * p + 2 * rows + M * p + M + p + p * p + 3 * p + p * p + p + 2 * p
                                      + 2 * rows)
        cdef int[::1] iw = np.zeros(p + rows, dtype=np.intc)
        cdef double *base = &w[0]
        self._keep, self.cap = (w, iw), rows
        self.Gn = base; base += rows * p
        self.gn = base; base += rows
        self.depth = base; base += rows
        self.Alp = base; base += M * p
        self.blp = base; base += M
        self.side = base; base += p
        self.Binv = base; base += p * p
        self.v = base; base += p
        self.lam = base; base += p
        self.col = base; base += p
        self.LU = base; base += p * p
        self.rhs = base; base += p
        self.out = base; base += 2 * p
        self.ta = base; base += rows
        self.tb = base
        self.act = &iw[0]
        self.bigcol = &iw[p]

    cdef int box(self, const double* lo, const double* hi, const double* G, const double* g, int r,
                 double* lo_out, double* hi_out) noexcept nogil:
        """box_intersect: 0 with the box in lo_out/hi_out (lo > hi when empty), or NO_CONVERGENCE."""
        cdef int sep
        if self.p == 1:
            _interval(lo[0], hi[0], G, g, r, lo_out, hi_out)
            return 0
        sep = self._separable(lo, hi, G, g, r, lo_out, hi_out)
        if sep >= 0:
            return 0
        return self._dual_simplex(lo, hi, G, g, r, lo_out, hi_out)

    cdef int _separable(self, const double* lo, const double* hi, const double* G, const double* g, int r,
                        double* lo_out, double* hi_out) noexcept nogil:
        """_separable: 0 with the box when every row involves one parameter, -1 when some row couples two."""
        cdef int p = self.p, i, q, j, cnt, nbig
        cdef double mx, s, reach
        for i in range(r):  # the big entry of each row (one at most), -1 for none
            mx = 0.0
            for q in range(p):
                if fabs(G[i * p + q]) > mx:
                    mx = fabs(G[i * p + q])
            nbig, j = 0, -1
            for q in range(p):
                if fabs(G[i * p + q]) > REL_SEPARABLE * mx:
                    nbig += 1
                    j = q
            if nbig > 1:
                return -1
            self.bigcol[i] = j
        for i in range(r):  # g - (the small entries at their worst case over the box)
            s = 0.0
            for q in range(p):
                if q != self.bigcol[i]:
                    reach = fabs(lo[q]) if fabs(lo[q]) > fabs(hi[q]) else fabs(hi[q])
                    s += fabs(G[i * p + q]) * reach
            self.gn[i] = g[i] - s
            if self.bigcol[i] < 0 and self.gn[i] < -1e-12:
                _empty(lo_out, hi_out, p)
                return 0
        for j in range(p):
            cnt = 0
            for i in range(r):
                if self.bigcol[i] == j:
                    self.ta[cnt], self.tb[cnt] = G[i * p + j], self.gn[i]
                    cnt += 1
            lo_out[j], hi_out[j] = lo[j], hi[j]
            if cnt > 0:
                _interval(lo[j], hi[j], self.ta, self.tb, cnt, &lo_out[j], &hi_out[j])
        return 0

    cdef int _dual_simplex(self, const double* lo, const double* hi, const double* G, const double* g, int r,
                           double* lo_out, double* hi_out) noexcept nogil:
        """_box_dual_simplex: rows scaled to unit inf-norm, the rows that cannot cut the box dropped, then the 2p
        LPs max/min th_j from their box corners (`_one_lp`); 0 with the box, or NO_CONVERGENCE."""
        cdef int p = self.p, i, q, k, nz = 0, m0 = 0, M, res, nc = 0
        cdef double sc, at_c, spread, s, worst = -INFINITY, val
        for i in range(r):
            sc = 0.0
            for q in range(p):
                if fabs(G[i * p + q]) > sc:
                    sc = fabs(G[i * p + q])
            if sc == 0.0:
                if g[i] < -TOL_SIMPLEX:
                    _empty(lo_out, hi_out, p)
                    return 0
                continue
            for q in range(p):
                self.Gn[nz * p + q] = G[i * p + q] / sc
            self.gn[nz] = g[i] / sc
            nz += 1
        for k in range(nz):  # at the centre c and the spread over the half-widths
            at_c, spread = 0.0, 0.0
            for q in range(p):
                at_c += self.Gn[k * p + q] * (0.5 * (lo[q] + hi[q]))
                spread += fabs(self.Gn[k * p + q]) * (0.5 * (hi[q] - lo[q]))
            at_c -= self.gn[k]
            if at_c - spread > TOL_SIMPLEX:  # a row that excludes the whole box
                _empty(lo_out, hi_out, p)
                return 0
            self.depth[k] = at_c + spread
        for k in range(nz):  # the cutting rows first, then th_j <= hi_j, then -th_j <= -lo_j
            if self.depth[k] > 0.0:
                for q in range(p):
                    self.Alp[m0 * p + q] = self.Gn[k * p + q]
                self.blp[m0] = self.gn[k]
                self.depth[m0] = self.depth[k]
                m0 += 1
        if m0 == 0:
            for q in range(p):
                lo_out[q], hi_out[q] = lo[q], hi[q]
            return 0
        M = m0 + 2 * p
        for i in range(2 * p * p):
            self.Alp[m0 * p + i] = 0.0
        for q in range(p):
            self.Alp[(m0 + q) * p + q], self.blp[m0 + q] = 1.0, hi[q]
            self.Alp[(m0 + p + q) * p + q], self.blp[m0 + p + q] = -1.0, -lo[q]
            s = 0.0
            for k in range(m0):
                s += self.depth[k] * self.Alp[k * p + q]
            self.side[q] = -1.0 if s > 0.0 else 1.0  # the corner the cutting rows push towards
        for k in range(2 * p):  # LP k maximises sgn_k th_{j_k}: k = 2j (max th_j), 2j + 1 (min th_j)
            res = self._one_lp(k // 2, 1.0 if k % 2 == 0 else -1.0, m0, M, &self.out[k], &val)
            if res == 1:
                _empty(lo_out, hi_out, p)  # dual unbounded: the rows contradict each other on the box
                return 0
            if res == 2:
                nc = 1
            elif val > worst:
                worst = val
        if nc or worst > 1e3 * TOL_SIMPLEX:
            return S_NO_CONVERGENCE
        for q in range(p):
            lo_out[q] = min(max(self.out[2 * q + 1], lo[q]), hi[q])
            hi_out[q] = min(max(self.out[2 * q], lo[q]), hi[q])
        return 0

    cdef int _one_lp(self, int j, double sgn, int m0, int M, double* opt, double* worst) noexcept nogil:
        """One LP of `_dual_simplex`, max sgn th_j over the rows Alp th <= blp, from the corner diag(S) (S = side,
        S_j = sgn): enter the most violated row, leave by the dual ratio test (Bland's rule on ties). 0 with the
        optimum th_j of the refactorised vertex in opt and its largest row violation in worst; 1: dual unbounded;
        2: no convergence in MAX_ITER pivots."""
        cdef int p = self.p, i, l, it, row, ent, leave
        cdef double s, best, rmin, y, rat
        cdef double *Binv = self.Binv
        cdef int *act = self.act
        for i in range(p):
            s = sgn if i == j else self.side[i]
            act[i] = m0 + i if s > 0 else m0 + p + i
            for l in range(p):
                Binv[i * p + l] = s if i == l else 0.0
        for it in range(MAX_ITER):
            for i in range(p):  # the vertex v = B^-1 b_act
                s = 0.0
                for l in range(p):
                    s += Binv[i * p + l] * self.blp[act[l]]
                self.v[i] = s
            best, ent = -INFINITY, 0
            for row in range(M):
                s = 0.0
                for i in range(p):
                    s += self.Alp[row * p + i] * self.v[i]
                s -= self.blp[row]
                if s > best:
                    best, ent = s, row
            if not best > TOL_SIMPLEX:
                return self._vertex(j, M, opt, worst)
            rmin = INFINITY
            for i in range(p):  # the entering row in the basis, and the ratio test over the active duals
                s = 0.0
                for l in range(p):
                    s += Binv[l * p + i] * self.Alp[ent * p + l]
                self.lam[i] = s
                if s > 1e-12:
                    y = sgn * Binv[j * p + i]
                    rat = (y if y > 0.0 else 0.0) / s
                    if rat < rmin:
                        rmin = rat
            if rmin == INFINITY:
                return 1
            leave = -1
            for i in range(p):
                if self.lam[i] > 1e-12:
                    y = sgn * Binv[j * p + i]
                    rat = (y if y > 0.0 else 0.0) / self.lam[i]
                    if rat <= rmin + 1e-14 and (leave < 0 or act[i] < act[leave]):
                        leave = i
            for l in range(p):
                self.col[l] = Binv[l * p + leave] / self.lam[leave]
            for l in range(p):
                for i in range(p):
                    Binv[l * p + i] -= self.col[l] * self.lam[i]
                Binv[l * p + leave] = self.col[l]
            act[leave] = ent
        return 2

    cdef int _vertex(self, int j, int M, double* opt, double* worst) noexcept nogil:
        """The optimal vertex refactorised (A_act v = b_act), its th_j and its largest row violation."""
        cdef int p = self.p, i, l, row
        cdef double s
        for i in range(p):
            for l in range(p):
                self.LU[i * p + l] = self.Alp[self.act[i] * p + l]
            self.rhs[i] = self.blp[self.act[i]]
        if _lu_solve(self.LU, self.rhs, p, self.v):
            return 2  # singular (the reference's solve would raise): the caller's HiGHS LP decides
        worst[0] = -INFINITY
        for row in range(M):
            s = 0.0
            for i in range(p):
                s += self.Alp[row * p + i] * self.v[i]
            if s - self.blp[row] > worst[0]:
                worst[0] = s - self.blp[row]
        opt[0] = self.v[j]
        return 0


cdef void _settle(double* lo, double* hi, const double* st_lo, const double* st_hi, const double* tb, double eta,
                  int p, bint hypercube, double* tb_out, double* eta_out) noexcept nogil:
    """SetMembership.update after a non-empty box: a crossing within round-off collapses to a point inside the
    previous set; then the hypercube rule (hypercube_update: only a smaller width is taken, the centre moves by at
    most the shrinkage) or the box itself. lo and hi become the new set."""
    cdef int q
    cdef double mid, eta_new = -INFINITY, half, c
    for q in range(p):
        if lo[q] > hi[q]:
            mid = min(max(0.5 * (lo[q] + hi[q]), st_lo[q]), st_hi[q])
            lo[q], hi[q] = mid, mid
        if hi[q] - lo[q] > eta_new:
            eta_new = hi[q] - lo[q]
    if not hypercube:
        for q in range(p):
            tb_out[q] = 0.5 * (lo[q] + hi[q])
        eta_out[0] = eta_new
        return
    if eta_new < 0.0:
        eta_new = 0.0
    if not eta_new < eta:
        for q in range(p):
            tb_out[q] = tb[q]
        eta_out[0] = eta
    else:
        half = 0.5 * (eta - eta_new)
        for q in range(p):
            c = 0.5 * (lo[q] + hi[q])
            tb_out[q] = min(max(c, tb[q] - half), tb[q] + half)
        eta_out[0] = eta_new
    for q in range(p):
        lo[q] = tb_out[q] - eta_out[0] / 2
        hi[q] = tb_out[q] + eta_out[0] / 2


cdef bint _breach(const double* lo, const double* hi, const double* st_hi, int p) noexcept nogil:
    """The box is empty beyond round-off: lo > hi + 1e-9 max(1, max |hi_prev|) somewhere."""
    cdef int q
    cdef double big = 1.0, tol
    for q in range(p):
        if fabs(st_hi[q]) > big:
            big = fabs(st_hi[q])
    tol = 1e-9 * big
    for q in range(p):
        if lo[q] > hi[q] + tol:
            return True
    return False


cdef class SetMembershipKernel(BoxKernel):
    """The numeric part of SetMembership.update for one estimator: the non-falsified rows (G, g) of a transition
    (for an AffineModel, from its arrays; other models pass their rows to `update_rows`), the box, the breach test
    and the hypercube or box rule. H_w and h (h_eff, noise inflation included) are fixed at construction."""
    cdef int n, m, r
    cdef bint hypercube, affine
    cdef double[::1] Hw, h, A, B, E, A0, B0, E0, D, d
    cdef object _args

    def __init__(self, H_w, h, int p, bint hypercube, model=None):
        Hw = np.ascontiguousarray(H_w, dtype=np.float64)
        self.r, self.n = Hw.shape
        BoxKernel.__init__(self, p, self.r)
        self.Hw, self.h, self.hypercube = Hw.reshape(-1).copy(), _flat(h), hypercube
        self._args = (H_w, h, p, hypercube, model)
        self.affine = model is not None
        if self.affine:  # (A, B, E, A0, B0, E0) of an AffineModel
            A, B, E, A0, B0, E0 = model
            self.m = np.shape(B0)[1]
            self.A, self.B, self.E, self.A0, self.B0, self.E0 = (_flat(A), _flat(B), _flat(E), _flat(A0),
                                                                 _flat(B0), _flat(E0))
        self.D, self.d = np.zeros(self.n * p + 1), np.zeros(self.n + 1)

    def __reduce__(self):
        return SetMembershipKernel, self._args

    def update(self, x_prev, u_prev, x, lo, hi, theta_bar, double eta):
        """One transition of an AffineModel: (status, G, g, lo, hi, theta_bar, eta); the set only when status is
        UPDATED (else Nones), G and g always (the caller keeps them for a reinflation)."""
        if not self.affine:
            raise TypeError("this kernel has no model arrays: pass the rows to update_rows")
        cdef const double[::1] xp = _vec(x_prev, self.n), xn = _vec(x, self.n), up = _vec(u_prev, self.m)
        cdef int p = self.p, n = self.n, i, j, k
        G, g = np.empty((self.r, p)), np.empty(self.r)
        cdef double[:, ::1] Gv = G
        cdef double[::1] gv = g
        cdef double s, t
        with nogil:
            _regressor(&self.A[0], &self.B[0], &self.E[0], &xp[0], &up[0], n, self.m, p, &self.D[0])
            for i in range(n):  # d = A0 x + B0 u + E0 - x+ (AffineModel.offset)
                s = 0.0
                for k in range(n):
                    s += self.A0[i * n + k] * xp[k]
                t = 0.0
                for k in range(self.m):
                    t += self.B0[i * self.m + k] * up[k]
                self.d[i] = s + t + self.E0[i] - xn[i]
            for i in range(self.r):  # G = -H_w D, g = h + H_w d
                for k in range(p):
                    s = 0.0
                    for j in range(n):
                        s += self.Hw[i * n + j] * self.D[j * p + k]
                    Gv[i, k] = -s
                s = 0.0
                for j in range(n):
                    s += self.Hw[i * n + j] * self.d[j]
                gv[i] = self.h[i] + s
        return (G, g) + self.update_rows(G, g, lo, hi, theta_bar, eta)

    def update_rows(self, G, g, lo, hi, theta_bar, double eta):
        """The set after the rows G th <= g: (status, lo, hi, theta_bar, eta), Nones unless status is UPDATED."""
        cdef int p = self.p
        cdef const double[:, ::1] Gv = _rows(G, p)
        cdef int r = Gv.shape[0]
        cdef const double[::1] gv = _vec(g, r), lo_v = _vec(lo, p), hi_v = _vec(hi, p), tb_v = _vec(theta_bar, p)
        if r > self.cap:
            self._grow(r)
        new_lo, new_hi, new_tb = np.empty(p), np.empty(p), np.empty(p)
        cdef double[::1] nl = new_lo, nh = new_hi, nt = new_tb
        cdef double eta_out = eta
        cdef int status
        with nogil:
            status = self.box(&lo_v[0], &hi_v[0], &Gv[0, 0] if r > 0 else NULL, &gv[0] if r > 0 else NULL, r,
                              &nl[0], &nh[0])
            if status == 0:
                if _breach(&nl[0], &nh[0], &hi_v[0], p):
                    status = S_BREACH
                else:
                    _settle(&nl[0], &nh[0], &lo_v[0], &hi_v[0], &tb_v[0], eta, p, self.hypercube, &nt[0], &eta_out)
        if status != S_UPDATED:
            return status, None, None, None, None
        return status, new_lo, new_hi, new_tb, eta_out


cdef const double[:, ::1] _rows(object G, int p) except *:
    cdef const double[:, ::1] v
    try:
        v = G
    except (TypeError, ValueError, BufferError):
        v = np.ascontiguousarray(G, dtype=np.float64).reshape(-1, p)
    if v.shape[1] != p:
        raise ValueError(f"G needs {p} columns, has {v.shape[1]}")
    return v


def box_intersect(lo, hi, G, g):
    """box_intersect(lo, hi, G, g, "auto") without its HiGHS fallback: (lo, hi), lo > hi when empty, or None where
    the dual simplex did not converge (tests compare it with the reference on the same inputs)."""
    cdef const double[:, ::1] Gv = _rows(G, np.size(lo))
    cdef int p = Gv.shape[1], r = Gv.shape[0]
    cdef const double[::1] lo_v = _vec(lo, p), hi_v = _vec(hi, p), gv = _vec(g, r)
    cdef BoxKernel k = BoxKernel(p, max(r, 1))
    out_lo, out_hi = np.empty(p), np.empty(p)
    cdef double[::1] ol = out_lo, oh = out_hi
    cdef int status
    with nogil:
        status = k.box(&lo_v[0], &hi_v[0], &Gv[0, 0] if r > 0 else NULL, &gv[0] if r > 0 else NULL, r, &ol[0],
                       &oh[0])
    return None if status == S_NO_CONVERGENCE else (out_lo, out_hi)


cdef class LMSKernel:
    """lms_step for an AffineModel: th+ = clip(th + mu D(x-, u-)' (x - A(th) x- - B(th) u- - E(th)), lo, hi)."""
    cdef int n, m, p
    cdef double[::1] A, B, E, A0, B0, E0, D, err
    cdef object _args

    def __init__(self, model):
        A, B, E, A0, B0, E0 = model
        self._args = (model,)
        self.p, self.n, self.m = np.shape(A)[0], np.shape(A0)[0], np.shape(B0)[1]
        self.A, self.B, self.E, self.A0, self.B0, self.E0 = (_flat(A), _flat(B), _flat(E), _flat(A0), _flat(B0),
                                                             _flat(E0))
        self.D, self.err = np.zeros(self.n * self.p + 1), np.zeros(self.n + 1)

    def __reduce__(self):
        return LMSKernel, self._args

    def step(self, theta_hat, double mu, x_prev, u_prev, x, lo, hi):
        cdef int n = self.n, m = self.m, p = self.p, i, j, q
        cdef const double[::1] th = _vec(theta_hat, p), xp = _vec(x_prev, n), up = _vec(u_prev, m)
        cdef const double[::1] xn = _vec(x, n), lo_v = _vec(lo, p), hi_v = _vec(hi, p)
        out = np.empty(p)
        cdef double[::1] o = out
        cdef double s, t, a
        with nogil:
            for i in range(n):  # err = x - (A(th) x- + B(th) u- + E(th)), A(th) = A0 + sum_q th_q A_q (model.step)
                s = 0.0
                for j in range(n):
                    a = 0.0
                    for q in range(p):
                        a += th[q] * self.A[(q * n + i) * n + j]
                    s += (self.A0[i * n + j] + a) * xp[j]
                t = 0.0
                for j in range(m):
                    a = 0.0
                    for q in range(p):
                        a += th[q] * self.B[(q * n + i) * m + j]
                    t += (self.B0[i * m + j] + a) * up[j]
                a = 0.0
                for q in range(p):
                    a += th[q] * self.E[q * n + i]
                self.err[i] = xn[i] - (s + t + (self.E0[i] + a))
            _regressor(&self.A[0], &self.B[0], &self.E[0], &xp[0], &up[0], n, m, p, &self.D[0])
            for q in range(p):
                s = 0.0
                for i in range(n):
                    s += (mu * self.D[i * p + q]) * self.err[i]  # (mu D') err, as the reference groups it
                o[q] = min(max(th[q] + s, lo_v[q]), hi_v[q])
        return out
