"""The assembled backend of the tube QPs that HT's class family writes in cvxpy (EHT, FT): the same QP, written
once as `assemble(params) -> QPData` on the stacked variables and re-solved by a persistent PIQP solver through
`core.qp.AffineQP` (the LC tube's path; docs/design-notes.md, "Benchmarks"). Only the data that depend on the
step's parameters (theta_hat, the vertices of Theta_k, x_k, u_ss, EHT's beta) are updated per step; the cvxpy
formulation stays as the oracle (`controller.backend=cvxpy`).

Both methods share the theta_hat cost (thesis eqs. 2.22-2.23) on x_hat, the first block of the variables:

    sum_{l<N} (x_hat_l - x_ref)' Q (.) + (K x_hat_l + v_l - u_ss)' R (.) + (x_hat_N - x_ref)' P (.)
    x_hat_0 = x_k,  x_hat_{l+1} = A_cl(th_hat) x_hat_l + B(th_hat) v_l + E(th_hat)

The method adds its own variables and rows (`_assemble_tube`). The QP's reported objective includes the constant of
the squares, so it equals the cvxpy problem's value.

Where X0's vertices are not enumerated (the 12-state direct plant's product X0, docs/design-notes.md, "The direct
matrix"), a parameter that enters E only (A_r = B_r = 0: the wind accelerations wind_ax, wind_ay) leaves the inclusion
rows' coefficients of the decision variables alone, so its maximum over Theta_k is a constant per row:

    max_{th_r in [lo_r, hi_r]} M E_r th_r = M E_r c_r + |M E_r| r_r,   c_r, r_r the centre and half-width,

(M = H_x for EHT, the facets V for FT). The inclusion is then imposed at the 2^{p_AB} vertices of the other
parameters (E-only coordinates at their centres) with `e_spread` added: the same feasible set with 2^{p_E} times
fewer rows (8 -> 2 vertices for the direct wind model). And a facet row whose coefficients no parameter moves (for
the mass and wind models every facet outside the (z, vz) block: 1/m scales the collective thrust only) is the same
row at every vertex, so it is written once (`vertex_rows`): 156 instead of 272 inclusion rows per stage (FT goes
further and eliminates those facets' alphas, flexible_tube.py `_unmoved_alphas`). The altitude plants keep the full
vertex form.
"""

from __future__ import annotations

import numpy as np

from ..core.polytope import box_vertices
from ..core.qp import AffineQP, QPData, SparseBuilder, ValueHolder, memo_key


class AssembledTube:
    """Mixin for a HomotheticTube subclass: `backend=assembled` replaces the cvxpy problem by an `AffineQP` with the
    same rows and exposes the solution through `ht.value`, `v_xh.value`, `v_z.value`, `v_v.value`, `v_al.value` as
    the cvxpy variables do (so HT's `step` and the tests read either backend alike)."""

    backend = "cvxpy"

    def _build_ht(self) -> None:
        self.backend = getattr(self.cfg, "resolved_backend", self.cfg.backend)
        if self.backend == "cvxpy":
            return self._build_cvxpy()
        n, m, p, N = self.n, self.m_in, self.p, self.N
        self._vertex_layout()
        # rows of the inclusion written at the vertices after the first: all, or (reduced form) the moving ones
        self.vrows = self._moving_rows() if self.design.vertices.size == 0 else \
            np.arange(self.design.H_x.shape[0])
        # params = [th_hat (p), vertices of Theta_k (nT x p, box_vertices order), x_k (n), u_ss (m), extra,
        #           half-widths of the E-only parameters, x_ref (n: the set-point, `set_reference`)]
        self.o_th, self.o_vert = 0, p
        self.o_x = p + self.nT * p
        self.o_uss = self.o_x + n
        self.o_extra = self.o_uss + m
        self.o_eh = self.o_extra + self._n_extra()
        self.o_ref = self.o_eh + len(self.e_only)
        self.n_params = self.o_ref + n
        self.i_xh, self.i_v = 0, n * (N + 1)
        self._layout_tube()
        # eps / 100: the solution then lies within the cvxpy oracle's own accuracy of the optimum (at the configured
        # eps the two backends' plans differed by ~2e-9 relative, the golden runs' round-off tolerance is 1e-9)
        big = self.n >= 8  # the 12-state plant: the method's variable order and KKT solver (`_kkt`)
        # the matrices depend on th_hat, the vertices of Theta_k and the method's extra parameters only; x_k, u_ss,
        # the E-only half-widths and x_ref enter the vectors (AffineQP checks the declaration at a random point)
        mats = [*range(self.o_x), *range(self.o_extra, self.o_eh)]
        self._aqp = AffineQP(self._assemble_all, self.n_params, eps=self.cfg.solver.eps * 1e-2,
                             max_iter=self.cfg.solver.max_iter, order=self._stage_order() if big else None,
                             kkt=self._kkt() if big else None, matrix_params=mats, groups=self._param_groups(),
                             memo=memo_key(type(self).__qualname__, self.cfg, self.problem, self.design, self.Q,
                                           self.R))
        # Theta_k moves G every step: keep PIQP's equilibration of the first setup instead of redoing it per update
        # (about 20 % of the solve here; the plans move by ~1e-11)
        self._aqp.solver.settings.preconditioner_reuse_on_update = True
        self.ht = ValueHolder()
        self.v_xh, self.v_z, self.v_v, self.v_al = ValueHolder(), ValueHolder(), ValueHolder(), ValueHolder()
        self.ht_size = self._aqp.size

    def _vertex_layout(self) -> None:
        """The parameters reduced to `e_spread` (`e_only`, module docstring), the others (`ab`) and the number of
        vertices the inclusion is written at (`nT`, `_vertices`)."""
        p, mod = self.p, self.problem.model
        self.e_only = [r for r in range(p) if self.design.vertices.size == 0 and not np.any(mod.A[r]) and
                       not np.any(mod.B[r])]
        self.ab = [r for r in range(p) if r not in self.e_only]
        self.nT = 2 ** len(self.ab)
        self._vert_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ assembly (once per parameter basis)
    def _assemble_all(self, prm: np.ndarray) -> QPData:
        n, m, p, N, K = self.n, self.m_in, self.p, self.N, self.K
        mod, xr = self.problem.model, self.xr_of(prm)
        th = prm[self.o_th:self.o_th + p]
        xk, uss = prm[self.o_x:self.o_x + n], prm[self.o_uss:self.o_uss + m]
        verts = prm[self.o_vert:self.o_x].reshape(self.nT, p)
        nv = self.n_var
        Pm = SparseBuilder((nv, nv))
        q = np.zeros(nv)
        Q, R, Pf = self.Q, self.R, self.Pf
        H11, H12 = Q + K.T @ R @ K, K.T @ R
        for l in range(N):
            a, b = self._sl(self.i_xh + l * n, n), self._sl(self.i_v + l * m, m)
            Pm[a, a], Pm[a, b], Pm[b, a], Pm[b, b] = 2 * H11, 2 * H12, 2 * H12.T, 2 * R
            q[a] += -2 * Q @ xr - 2 * K.T @ R @ uss
            q[b] += -2 * R @ uss
        a = self._sl(self.i_xh + N * n, n)
        Pm[a, a] = 2 * Pf
        q[a] += -2 * Pf @ xr
        Aeq = SparseBuilder((self.n_eq_rows, nv))
        beq = np.zeros(self.n_eq_rows)
        Aeq[0:n, self._sl(self.i_xh, n)] = np.eye(n)
        beq[0:n] = xk
        r = n
        Acl, Bt, Et = mod.A_of(th) + mod.B_of(th) @ K, mod.B_of(th), mod.E_of(th)
        for l in range(N):
            Aeq[r:r + n, self._sl(self.i_xh + (l + 1) * n, n)] = np.eye(n)
            Aeq[r:r + n, self._sl(self.i_xh + l * n, n)] = -Acl
            Aeq[r:r + n, self._sl(self.i_v + l * m, m)] = -Bt
            beq[r:r + n] = Et
            r += n
        Gm = SparseBuilder((self.n_in_rows, nv))
        h = np.zeros(self.n_in_rows)
        x_l, x_u = np.full(nv, -np.inf), np.full(nv, np.inf)
        self._assemble_tube(prm, verts, xk, Aeq, beq, r, Gm, h, x_l, x_u)
        return QPData(P=Pm.tocsc(), q=q, A=Aeq.tocsc(), b=beq, G=Gm.tocsc(), h_u=h, x_l=x_l, x_u=x_u)

    @property
    def qp(self):
        """The QP this method solves (its `AffineQP`; None on the cvxpy backend), not the LC tube's it inherits:
        the LC QP is never built for EHT/FT (its layout offsets are this QP's once `_build_ht` has run)."""
        return getattr(self, "_aqp", None)

    def xr_of(self, prm) -> np.ndarray:
        """The set-point in the parameter vector (it enters the cost's linear term and the terminal rows' h)."""
        return prm[self.o_ref:self.o_ref + self.n]

    @staticmethod
    def _sl(start: int, size: int) -> slice:
        return slice(start, start + size)

    # ------------------------------------------------------------------ online
    def _vertices(self, lo, hi) -> np.ndarray:
        """The vertices of Theta_k the inclusion rows are written at: all 2^p, or, with E-only parameters, those of
        the other parameters with the E-only ones at their centres (module docstring)."""
        c = self._vert_cache
        if c is not None and np.array_equal(c[0], lo) and np.array_equal(c[1], hi):
            return c[2]
        if self.e_only:
            V = np.tile(0.5 * (lo + hi), (self.nT, 1))
            V[:, self.ab] = box_vertices(lo[self.ab], hi[self.ab]).reshape(self.nT, len(self.ab))
        else:
            V = box_vertices(lo, hi).reshape(self.nT, self.p)
        self._vert_cache = (lo.copy(), hi.copy(), V)
        return V

    def moving(self, M) -> np.ndarray:
        """Rows of M with a coefficient that moves with a parameter in `ab` (M A_r, M B_r or M E_r nonzero): only
        those differ between the vertices; the others are one row written once (exact zeros, no tolerance)."""
        mod = self.problem.model
        out = np.zeros(M.shape[0], bool)
        for r in self.ab:
            out |= np.any(M @ mod.A[r] != 0, axis=1) | np.any(M @ mod.B[r] != 0, axis=1) | (M @ mod.E[r] != 0)
        return out

    def vertex_rows(self, i) -> np.ndarray | slice:
        """The inclusion rows written at the vertex i: all at the first, the moving ones (`vrows`) at the others."""
        return slice(None) if i == 0 else self.vrows

    def e_spread(self, M, prm) -> np.ndarray:
        """sum over the E-only parameters r of |M E_r| r_r (r_r: the half-width in the parameter vector), the part of
        max_{Theta_k} M E(th) beyond its value at the centre; zeros without E-only parameters."""
        out = np.zeros(M.shape[0])
        for k, r in enumerate(self.e_only):
            out += np.abs(M @ self.problem.model.E[r]) * prm[self.o_eh + k]
        return out

    def _constant(self, uss) -> float:
        """The squares' constant the QP drops (x_ref' Q x_ref + u_ss' R u_ss per stage, x_ref' P x_ref)."""
        xr = self.x_ref
        return float(self.N * (xr @ self.Q @ xr + uss @ self.R @ uss) + xr @ self.Pf @ xr)

    def solve_ht(self, x, theta_hat, lo, hi):
        """One solve; returns (ok, status, ms) and sets the holders (status "optimal" when solved, as cvxpy's)."""
        if self.backend == "cvxpy":
            return super().solve_ht(x, theta_hat, lo, hi)
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        th = np.atleast_1d(np.asarray(theta_hat, float))
        uss = np.atleast_1d(self.problem.model.steady_input(th, self.x_ref)).astype(float)
        prm = np.concatenate([th, self._vertices(lo, hi).ravel(), np.asarray(x, float), uss,
                              self._extra_params(lo, hi), 0.5 * (hi - lo)[self.e_only], self.x_ref])
        self._last_prm = prm
        res = self._aqp.solve(prm)
        if res.solved:
            z = res.z
            n, m, N = self.n, self.m_in, self.N
            self.ht.value = res.objective + self._constant(uss)
            self.v_xh.value = z[self.i_xh:self.i_xh + n * (N + 1)].reshape(N + 1, n)
            self.v_v.value = z[self.i_v:self.i_v + N * m].reshape(N, m)
            self._set_tube_values(z)
        else:
            for hold in (self.ht, self.v_xh, self.v_z, self.v_v, self.v_al):
                hold.value = None
        return res.solved, ("optimal" if res.solved else res.status), res.solve_ms

    # ------------------------------------------------------------------ what a method provides
    def _stage_order(self) -> np.ndarray | None:
        """The variables stage by stage for PIQP's multistage KKT solver (None: the assembly's order)."""
        return None

    def _kkt(self) -> str | None:
        """PIQP's KKT solver on the 12-state plant (None: its default)."""
        return None

    def _n_extra(self) -> int:
        return 0

    def _param_groups(self) -> list[list[int]]:
        """The parameters AffineQP may probe together (core.qp._split: members change disjoint entries): one
        coordinate of every vertex of Theta_k (vertex i enters its own inclusion rows), and the method's own
        (`_extra_groups`)."""
        p = self.p
        return [[self.o_vert + i * p + r for i in range(self.nT)] for r in range(p)] + self._extra_groups()

    def _extra_groups(self) -> list[list[int]]:
        return []

    def _extra_params(self, lo, hi) -> np.ndarray:
        return np.zeros(0)

    def _layout_centre_dilation(self) -> None:
        """The homothetic family's variables (x_hat, z, v, alpha), stage-major blocks: z after x_hat, v after z,
        one dilation alpha_l per stage (HT and EHT)."""
        n, m, N = self.n, self.m_in, self.N
        self.i_z = self.i_v
        self.i_v = self.i_z + n * (N + 1)
        self.i_al = self.i_v + m * N
        self.n_var = self.i_al + N + 1
