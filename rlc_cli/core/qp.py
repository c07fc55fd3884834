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
from collections import OrderedDict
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


def sp_pattern(M) -> sp.csc_matrix:
    """M's sparsity pattern as a sorted csc matrix of ones."""
    import scipy.sparse as sp
    pattern = sp.csc_matrix(M)
    pattern.sort_indices()
    pattern.data[:] = 1.0
    return pattern


def sp_from_keys(keys: np.ndarray, shape: tuple[int, int]) -> sp.csc_matrix:
    """A csc matrix holding the entries `keys` (`_keys`: column * rows + row, sorted), its data to be set."""
    import scipy.sparse as sp
    if keys.size == 0:
        return sp.csc_matrix(shape)
    rows, cols = keys % shape[0], keys // shape[0]
    M = sp.csc_matrix((np.ones(keys.size), (rows, cols)), shape=shape)
    M.sort_indices()
    return M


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


def _split(a: np.ndarray, b: np.ndarray | None, members: list[int]) -> dict[int, np.ndarray] | None:
    """The change of one probe, split over its parameters. A single parameter's is `a`. A group probed at
    sum_j e_{h_j} (change `a`) and at sum_j (j + 1) e_{h_j} (change `b`), whose members change disjoint entries, gives
    member j the entries where b / a = j + 1: the column grouping of Curtis, Powell and Reid (1974) for sparse
    Jacobians, two assemblies for the whole group. None: the ratios do not identify one member per entry (the group
    is not disjoint, or round-off hides a small change under a large base value); its members are then probed one
    by one."""
    if b is None:
        return {members[0]: a}
    nz = np.flatnonzero(a)
    scale = max(float(np.max(np.abs(a), initial=0.0)), float(np.max(np.abs(b), initial=0.0)), 1e-300)
    if np.any(np.abs(np.delete(b, nz)) > 1e-12 * scale):
        return None
    r = b[nz] / a[nz]
    j = np.rint(r).astype(np.int64)
    if np.any(np.abs(r - j) > 1e-9 * np.maximum(j, 1)) or np.any((j < 1) | (j > len(members))):
        return None
    out = {}
    for k, h in enumerate(members):
        col = np.zeros_like(a)
        sel = nz[j == k + 1]
        col[sel] = a[sel]
        out[h] = col
    return out


MEMO_KEPT = 4  # the QPs whose maps a process keeps (least recently used dropped): a sweep's jobs in one process
MEMO_BYTES = 32_000_000  # ... and at most this much of them (EHT's maps on the 12-state plant, 85 MB, are not kept)
_MEMO: OrderedDict[str, dict] = OrderedDict()


def memo_key(*parts) -> str:
    """A digest of what determines a QP's assembly (the controller's class, its settings, the problem, the design):
    equal digests, equal maps. Arrays by dtype, shape and bytes; dataclasses and pydantic models by their fields;
    mappings and sequences element by element; anything else by its repr."""
    import hashlib
    from dataclasses import fields, is_dataclass

    from pydantic import BaseModel
    h = hashlib.sha256()

    def feed(x) -> None:
        if isinstance(x, np.ndarray) or isinstance(x, np.generic):
            a = np.ascontiguousarray(x)
            h.update(f"a{a.dtype}{a.shape}".encode())
            h.update(a.tobytes())
        elif is_dataclass(x) and not isinstance(x, type):
            h.update(type(x).__qualname__.encode())
            for f in fields(x):
                h.update(f.name.encode())
                feed(getattr(x, f.name))
        elif isinstance(x, BaseModel):  # a pydantic settings model
            h.update(type(x).__qualname__.encode() + x.model_dump_json().encode())
        elif isinstance(x, dict):
            for k in sorted(x, key=str):
                h.update(repr(k).encode())
                feed(x[k])
        elif isinstance(x, (list, tuple)):
            h.update(f"s{len(x)}".encode())
            for v in x:
                feed(v)
        else:
            h.update(repr(x).encode())
    for part in parts:
        feed(part)
    return h.hexdigest()


class AffineQP:
    """`order` (optional) hands PIQP the variables in that order, e.g. stage by stage for `kkt="sparse_multistage"`
    (PIQP's block-tridiagonal factorisation, which pays off for stage blocks of about 10+ states, see
    docs/design-notes.md, "Benchmarks"); solutions and `data()` come back in the assembly's order. `groups`
    (optional): lists of matrix parameters whose members change disjoint entries of every matrix and vector (e.g. the
    same coordinate of different vertices of Theta_k, which enter their own rows); each group is probed with two
    assemblies instead of one per member (`_split`), checked like everything else at the random point below.
    `memo` (optional, `memo_key` of everything the assembly depends on): a process keeps the maps of its last
    MEMO_KEPT QPs, and a QP of the same key (the next job of a sweep in the same process, another seed) takes them
    instead of assembling again; each instance has its own solver and matrix holders."""

    def __init__(self, assemble: Callable[[np.ndarray], QPData], n_params: int, eps: float = 1e-8,
                 max_iter: int = 200, check_seed: int = 0, order=None, kkt: str | None = None,
                 matrix_params=None, groups=None, memo: str | None = None):
        self.n_params = n_params
        self.order = None if order is None else np.asarray(order, int)
        kept = _MEMO.get(memo) if memo is not None else None
        if kept is not None:  # the same QP built before in this process (`memo_key`): its maps, checked then
            _MEMO.move_to_end(memo)
            self._restore(kept)
        else:
            self._derive(assemble, matrix_params, groups, check_seed)
            kept = self._kept()
            if memo is not None and kept["bytes"] <= MEMO_BYTES:
                _MEMO[memo] = kept
                while len(_MEMO) > MEMO_KEPT or sum(k["bytes"] for k in _MEMO.values()) > MEMO_BYTES:
                    _MEMO.popitem(last=False)
        self._make_solver(eps, max_iter, kkt)

    def _kept(self) -> dict:
        """The derived maps (read-only from here on; `_matrix` writes only each instance's own holder)."""
        size = sum(Dm.nbytes + d0.nbytes for _, d0, Dm in self._mat.values()) + \
            sum(v0.nbytes + Vm.nbytes for v0, Vm in self._vec.values())
        return {"n_var": self.n_var, "n_eq": self.n_eq, "n_ineq": self.n_ineq, "x_l": self.x_l, "x_u": self.x_u,
                "mat": self._mat, "deps": self._deps, "vec": self._vec, "bytes": size}

    def _restore(self, k: dict) -> None:
        self.n_var, self.n_eq, self.n_ineq, self.x_l, self.x_u = k["n_var"], k["n_eq"], k["n_ineq"], k["x_l"], k["x_u"]
        self._mat = {name: (holder.copy(), d0, Dm) for name, (holder, d0, Dm) in k["mat"].items()}
        self._deps, self._vec = k["deps"], k["vec"]

    def _make_solver(self, eps: float, max_iter: int, kkt: str | None) -> None:
        import piqp
        self.solver = piqp.SparseSolver()
        s = self.solver.settings
        s.eps_abs, s.eps_rel, s.max_iter, s.verbose = eps, eps, max_iter, False
        if kkt is not None:
            s.kkt_solver = getattr(piqp.KKTSolver, kkt)
        self._h_l = np.full(self.n_ineq, -np.inf)
        self._setup = False

    def _derive(self, assemble, matrix_params, groups, check_seed: int) -> None:
        """The affine maps of the assembly (module docstring), checked at a random point."""
        n_params = self.n_params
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
        self.n_var, self.n_eq, self.n_ineq = base.P.shape[0], base.A.shape[0], base.G.shape[0]
        self.x_l, self.x_u = base.x_l.astype(float), base.x_u.astype(float)
        cols = self._columns(assemble, base, mp, [list(map(int, g)) for g in (groups or ()) if len(g) > 1])
        self._mat = {}
        self._deps: dict[str, np.ndarray] = {}
        for name in _MATS:
            keys, d0, per = cols[name]
            deps = [i for i in range(n_params) if i in per and per[i].any()]  # what this matrix depends on
            holder = sp_from_keys(keys, self._prep(name, getattr(base, name)).shape)
            self._deps[name] = np.asarray(deps, dtype=np.int64)
            Dm = np.column_stack([per[i] for i in deps]) if deps else np.zeros((keys.size, 0))
            self._mat[name] = (holder, d0, np.ascontiguousarray(Dm))  # only those columns are multiplied
        self._vec = {}
        for name in _VECS:
            v0, per = cols[name]
            Vm = np.column_stack([per.get(i, np.zeros(v0.size)) for i in range(n_params)]) if n_params \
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

    def _columns(self, assemble, base: QPData, mp: set[int], groups: list[list[int]]) -> dict:
        """The affine maps' columns per parameter: for a matrix (union pattern keys, values at 0, {i: column on the
        pattern}), for a vector (value at 0, {i: column}). A matrix parameter is probed by one assembly, a group of
        them by two (`_split`, falling back to one per member), the others by a vectors-only assembly."""
        n = self.n_params
        unit = lambda idx, w=None: np.bincount(np.asarray(idx, int), weights=w, minlength=n).astype(float)  # noqa
        grouped = {i for g in groups for i in g if i in mp}
        probes = [([i], assemble(unit([i])), None) if i in mp else ([i], _vectors_only(assemble, unit([i]), base), None)
                  for i in range(n) if i not in grouped]
        for g in groups:
            g = [i for i in g if i in mp]
            if g:
                probes.append((g, assemble(unit(g)), assemble(unit(g, np.arange(1.0, len(g) + 1)))))
        members = [g for g, _, _ in probes]
        out = {}  # name -> (keys, d0, changes) for a matrix, (v0, changes) for a vector; changes[k] = (a, b)
        for name in _MATS:
            mats0 = self._prep(name, getattr(base, name))
            prep = [(self._prep(name, getattr(a, name)), None if b is None else self._prep(name, getattr(b, name)))
                    for _, a, b in probes]
            pattern = sum([abs(mats0)] + [abs(a) for a, _ in prep] + [abs(b) for _, b in prep if b is not None])
            keys = _keys(sp_pattern(pattern))
            d0 = _on_pattern(mats0, keys)
            out[name] = (keys, d0, [(_on_pattern(a, keys) - d0, None if b is None else _on_pattern(b, keys) - d0)
                                    for a, b in prep])
        for name in _VECS:
            v0 = np.asarray(getattr(base, name), float)
            out[name] = (v0, [(np.asarray(getattr(a, name), float) - v0,
                               None if b is None else np.asarray(getattr(b, name), float) - v0) for _, a, b in probes])
        return self._split_all(assemble, members, out)

    def _split_all(self, assemble, members: list[list[int]], out: dict) -> dict:
        """Each probe's change split over its parameters (`_split`); a group that does not split in some matrix or
        vector is probed again one member at a time."""
        names = (*_MATS, *_VECS)
        per: dict[str, dict[int, np.ndarray]] = {nm: {} for nm in names}
        for k, g in enumerate(members):
            parts = {nm: _split(*out[nm][-1][k], g) for nm in names}
            if all(v is not None for v in parts.values()):
                for nm in names:
                    per[nm].update(parts[nm])
                continue
            for i in g:  # one by one
                e = np.zeros(self.n_params)
                e[i] = 1.0
                d = assemble(e)
                for nm in _MATS:
                    keys, d0 = out[nm][0], out[nm][1]
                    per[nm][i] = _on_pattern(self._prep(nm, getattr(d, nm)), keys) - d0
                for nm in _VECS:
                    per[nm][i] = np.asarray(getattr(d, nm), float) - out[nm][0]
        res = {nm: (out[nm][0], out[nm][1], per[nm]) for nm in _MATS}
        res.update({nm: (out[nm][0], per[nm]) for nm in _VECS})
        return res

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
