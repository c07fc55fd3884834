"""QPs whose data are affine in a parameter vector, built once and re-solved with a persistent PIQP solver.

A controller writes its QP once, readably, as `assemble(params) -> QPData` (sparse matrices in the natural
stacked layout). `AffineQP` evaluates it at params = 0 and at every unit vector, which gives the exact affine maps

    data(M)(params) = data0(M) + Dmap(M) @ params     for M in {P, A, G} (on the union sparsity pattern)
    vec(v)(params)  = vec0(v) + Vmap(v) @ params      for v in {q, b, h_u}

checks them at a random point (a non-affine assembly is rejected), and sets up one `piqp.SparseSolver`. A step then
costs a few small matrix-vector products plus `update()` + `solve()`; no problem is ever rebuilt in the loop
(cvxpy's 1.4-2 ms per-solve floor is avoided). Controllers keep an independent
cvxpy formulation of the same QP as a test oracle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp

_MATS = ("P", "A", "G")
_VECS = ("q", "b", "h_u")


@dataclass
class QPData:
    """min 1/2 z'Pz + q'z  s.t.  A z = b,  G z <= h_u,  x_l <= z <= x_u."""

    P: sp.spmatrix
    q: np.ndarray
    A: sp.spmatrix
    b: np.ndarray
    G: sp.spmatrix
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(variables, constraint rows incl. equalities; variable bounds not counted)."""
        return self.P.shape[0], self.A.shape[0] + self.G.shape[0]


@dataclass
class QPResult:
    z: np.ndarray | None
    status: str
    solved: bool
    solve_ms: float
    iterations: int
    objective: float


_VECTORS_ONLY = [False]  # set by AffineQP while it evaluates an assembly for its vectors only


class SparseBuilder:
    """Triplet (COO) assembly with the slicing syntax of lil_matrix, for `assemble` functions: `M[r0:r1, c0:c1] =
    block` (or a scalar, or `M[r, c] = v`). Every entry must be written at most once. Much faster than lil_matrix,
    which dominated controller construction (one assembly per parameter basis vector)."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = shape
        self._r: list[np.ndarray] = []
        self._c: list[np.ndarray] = []
        self._v: list[np.ndarray] = []

    @staticmethod
    def _range(key, n: int) -> np.ndarray:
        if isinstance(key, slice):
            return np.arange(*key.indices(n))
        return np.array([int(key)])

    def rows(self, r0: int, block) -> None:
        """`M[r0:r0 + k, :] = block` for a dense (k, shape[1]) block, storing only its nonzeros (one call for many
        sparse rows, instead of one builder per row)."""
        if _VECTORS_ONLY[0]:
            return
        block = np.asarray(block, float)
        r, c = np.nonzero(block)
        self._r.append(r + r0)
        self._c.append(c)
        self._v.append(block[r, c])

    def __setitem__(self, key, value) -> None:
        if _VECTORS_ONLY[0]:
            return
        rows, cols = self._range(key[0], self.shape[0]), self._range(key[1], self.shape[1])
        nr, nc = rows.size, cols.size
        val = np.asarray(value, float)
        val = val.ravel() if val.size == nr * nc else np.broadcast_to(val, (nr, nc)).ravel()
        self._r.append(np.repeat(rows, nc))  # row-major, as the block's values
        self._c.append(np.tile(cols, nr))
        self._v.append(val)

    def tocsc(self) -> sp.csc_matrix:
        import scipy.sparse as sp
        if not self._r or _VECTORS_ONLY[0]:
            return sp.csc_matrix(self.shape)
        return sp.coo_matrix((np.concatenate(self._v), (np.concatenate(self._r), np.concatenate(self._c))),
                             shape=self.shape).tocsc()


def _keys(M: sp.csc_matrix) -> np.ndarray:
    M = M.tocsc()
    M.sort_indices()
    cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
    return cols.astype(np.int64) * M.shape[0] + M.indices.astype(np.int64)


def _on_pattern(M: sp.csc_matrix, keys: np.ndarray) -> np.ndarray:
    """M's values on the union sparsity pattern `keys` (`_keys` of the pattern), zeros where M has no entry."""
    M = M.tocsc()
    M.sort_indices()
    d = np.zeros(keys.size)
    np.add.at(d, np.searchsorted(keys, _keys(M)), M.data)
    return d


def _vectors_only(assemble: Callable[[np.ndarray], QPData], prm: np.ndarray, base: QPData) -> QPData:
    """The assembly at `prm` for its vectors (q, b, h_u), its matrices taken from `base`: the SparseBuilder writes
    are skipped while it runs (they are most of an assembly's cost)."""
    _VECTORS_ONLY[0] = True
    try:
        d = assemble(prm)
    finally:
        _VECTORS_ONLY[0] = False
    return QPData(P=base.P, q=d.q, A=base.A, b=d.b, G=base.G, h_u=d.h_u, x_l=d.x_l, x_u=d.x_u)


def _permuted(data: QPData, order: np.ndarray) -> QPData:
    """The same QP with the variables reordered: new variable i is old variable order[i]."""
    import scipy.sparse as sp
    P = sp.csc_matrix(data.P)[order][:, order]
    return QPData(P=sp.csc_matrix(P), q=np.asarray(data.q)[order], A=sp.csc_matrix(data.A)[:, order], b=data.b,
                  G=sp.csc_matrix(data.G)[:, order], h_u=data.h_u, x_l=np.asarray(data.x_l)[order],
                  x_u=np.asarray(data.x_u)[order])


class AffineQP:
    """`order` (optional) hands PIQP the variables in that order, e.g. stage by stage for `kkt="sparse_multistage"`
    (PIQP's block-tridiagonal factorisation, which pays off for stage blocks of about 10+ states, see
    docs/design-notes.md, "Benchmarks"); solutions and `data()` come back in the assembly's order."""

    def __init__(self, assemble: Callable[[np.ndarray], QPData], n_params: int, eps: float = 1e-8,
                 max_iter: int = 200, check_seed: int = 0, order=None, kkt: str | None = None,
                 matrix_params=None):
        import piqp
        self.n_params = n_params
        self.order = None if order is None else np.asarray(order, int)
        if self.order is not None:
            if sorted(self.order.tolist()) != list(range(self.order.size)):
                raise ValueError("AffineQP: order must be a permutation of the variables")
            raw = assemble
            assemble = lambda prm: _permuted(raw(prm), self.order)  # noqa: E731
        base = assemble(np.zeros(n_params))
        # matrix_params: the parameters the assembly declares its matrices depend on; for the others it is run for
        # its vectors only (SparseBuilder writes nothing, `_vectors_only`) and the matrices are the base's. The
        # check at a random point below runs the whole assembly, so a wrong declaration is refused, not used.
        mp = set(range(n_params)) if matrix_params is None else {int(i) for i in matrix_params}
        evals = [assemble(np.eye(n_params)[i]) if i in mp else _vectors_only(assemble, np.eye(n_params)[i], base)
                 for i in range(n_params)]
        self.n_var, self.n_eq, self.n_ineq = base.P.shape[0], base.A.shape[0], base.G.shape[0]
        self.x_l, self.x_u = base.x_l.astype(float), base.x_u.astype(float)
        self._mat = {}
        self._deps: dict[str, np.ndarray] = {}
        for name in _MATS:
            mats = [self._prep(name, getattr(base, name))] + [self._prep(name, getattr(e, name)) for e in evals]
            pattern = sum(abs(M) for M in mats).tocsc()
            pattern.sort_indices()
            pattern.data[:] = 1.0
            keys = _keys(pattern)
            d0 = _on_pattern(mats[0], keys)
            deps, dcols = [], []  # the parameters this matrix depends on, and its columns of the map for them
            for i, M in enumerate(mats[1:]):
                c = _on_pattern(M, keys) - d0
                if c.any():
                    deps.append(i)
                    dcols.append(c)
            holder = pattern.copy()
            self._deps[name] = np.asarray(deps, dtype=np.int64)
            Dm = np.column_stack(dcols) if dcols else np.zeros((keys.size, 0))
            self._mat[name] = (holder, d0, np.ascontiguousarray(Dm))  # only those columns are multiplied
        self._vec = {}
        for name in _VECS:
            v0 = np.asarray(getattr(base, name), float)
            Vm = np.column_stack([np.asarray(getattr(e, name), float) - v0 for e in evals]) if n_params \
                else np.zeros((v0.size, 0))
            self._vec[name] = (v0, Vm)
        # the assembly must be affine in the parameters: check at a random point
        rng = np.random.default_rng(check_seed)
        pr = rng.normal(size=n_params)
        ref = assemble(pr)
        for name in _MATS:
            M = self._matrix(name, pr)
            R = self._prep(name, getattr(ref, name))
            if min(M.shape) > 0 and abs(M - R).max() > 1e-9 * max(1.0, abs(R).max()):  # (a QP may have no A rows)
                raise ValueError(f"QP matrix {name} is not affine in the parameters (or depends on a parameter "
                                 "outside the declared matrix_params)")
        for name in _VECS:
            if np.max(np.abs(self._vector(name, pr) - getattr(ref, name)), initial=0.0) > 1e-9 * max(
                    1.0, np.max(np.abs(getattr(ref, name)), initial=0.0)):
                raise ValueError(f"QP vector {name} is not affine in the parameters")
        self.solver = piqp.SparseSolver()
        s = self.solver.settings
        s.eps_abs, s.eps_rel, s.max_iter, s.verbose = eps, eps, max_iter, False
        if kkt is not None:
            s.kkt_solver = getattr(piqp.KKTSolver, kkt)
        self._h_l = np.full(self.n_ineq, -np.inf)
        self._setup = False

    @staticmethod
    def _prep(name: str, M) -> sp.csc_matrix:
        import scipy.sparse as sp
        M = sp.csc_matrix(M)
        M = sp.triu(M, format="csc") if name == "P" else M
        M.eliminate_zeros()  # explicit zeros would index past the union pattern
        return M

    def _matrix(self, name: str, params) -> sp.csc_matrix:
        holder, d0, Dm = self._mat[name]
        holder.data = d0 + Dm @ params[self._deps[name]]
        return holder

    def _vector(self, name: str, params) -> np.ndarray:
        v0, Vm = self._vec[name]
        return v0 + Vm @ params

    def data(self, params) -> QPData:
        """The QP at `params` (full symmetric P), e.g. for an oracle or a report."""
        import scipy.sparse as sp
        params = np.asarray(params, float)
        Pu = self._matrix("P", params).copy()
        P = Pu + sp.triu(Pu, k=1, format="csc").T
        out = QPData(P=P.tocsc(), q=self._vector("q", params), A=self._matrix("A", params).copy(),
                     b=self._vector("b", params), G=self._matrix("G", params).copy(),
                     h_u=self._vector("h_u", params), x_l=self.x_l, x_u=self.x_u)
        return out if self.order is None else _permuted(out, np.argsort(self.order))

    @property
    def size(self) -> tuple[int, int]:
        return self.n_var, self.n_eq + self.n_ineq

    def solve(self, params) -> QPResult:
        """Update the persistent solver with the data at `params` and solve. A matrix is passed to PIQP only when a
        parameter it depends on changed since the last solve (the vectors are cheap and always passed)."""
        import piqp
        params = np.asarray(params, float)
        t0 = time.perf_counter()
        q, b, h_u = (self._vector(n, params) for n in _VECS)
        if not self._setup:
            P, A, G = (self._matrix(n, params) for n in _MATS)
            self.solver.setup(P, q, A, b, G, self._h_l, h_u, self.x_l, self.x_u)
            self._setup = True
        else:
            changed = {n: (self._matrix(n, params) if np.any(params[self._deps[n]] != self._last[self._deps[n]])
                           else None) for n in _MATS}
            self.solver.update(P=changed["P"], c=q, A=changed["A"], b=b, G=changed["G"], h_u=h_u)
        self._last = params.copy()
        status = self.solver.solve()
        ms = (time.perf_counter() - t0) * 1e3
        res = self.solver.result
        solved = status == piqp.PIQP_SOLVED
        name = str(status).split(".")[-1].replace("PIQP_", "").lower()
        z = np.array(res.x) if solved else None
        if z is not None and self.order is not None:  # PIQP's variable i is the assembly's order[i]
            z[self.order] = z.copy()
        return QPResult(z=z, status=name, solved=solved, solve_ms=ms,
                        iterations=int(res.info.iter), objective=float(res.info.primal_obj) if solved else np.nan)


class ValueHolder:
    """A solution slot read as `.value`, like a cvxpy Variable's or Problem's (None before a successful solve), for
    controllers whose assembled backend stands in for a cvxpy formulation."""

    def __init__(self, value=None):
        self.value = value
