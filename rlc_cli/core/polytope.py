"""Polytopes in H-representation {x : H x <= h}: support functions, boxes, containment, vertices.

Pure numerics: arrays in, arrays out. LPs go through scipy's HiGHS (`linprog`); they are used offline
(design) and in tests, never in the per-step hot loop of a controller.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

_TOL = 1e-9


def _lp_max(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> tuple[float, np.ndarray | None]:
    """max c^T x s.t. H x <= h. Returns (value, argmax); value is +inf if unbounded, -inf if infeasible."""
    from scipy.optimize import linprog
    res = linprog(-np.asarray(c, float), A_ub=H, b_ub=h, bounds=[(None, None)] * H.shape[1], method="highs")
    if res.status == 2:
        return -np.inf, None
    if res.status == 3:
        return np.inf, None
    if res.status != 0:
        raise RuntimeError(f"LP failed: {res.message}")
    return float(-res.fun), res.x


def _qhull_vertices(H: np.ndarray, h: np.ndarray, max_dim: int = 4) -> tuple[np.ndarray, np.ndarray] | None:
    """For {H x <= h} with h > 0 in dimension 2..max_dim: (F, V), F the rows whose points H_i / h_i are vertices of
    their convex hull (qhull), V the vertices of {H_F x <= h_F}. None if the set is unbounded (the origin is not
    strictly inside that hull), qhull fails, or V is not finite and feasible for the rows F."""
    R, n = H.shape
    if not 2 <= n <= max_dim or R <= n:
        return None
    from scipy.spatial import ConvexHull, HalfspaceIntersection
    try:
        hull = ConvexHull(H / h[:, None])
        if np.any(hull.equations[:, -1] >= -1e-12):
            return None
        F = np.sort(hull.vertices)
        V = HalfspaceIntersection(np.c_[H[F], -h[F]], np.zeros(n)).intersections
    except Exception:  # qhull: degenerate input
        return None
    if not np.all(np.isfinite(V)) or np.any(H[F] @ V.T > h[F][:, None] + 1e-9 * np.maximum(1.0, h[F][:, None])):
        return None
    return F, V


@dataclass(frozen=True)
class Polytope:
    """{x : H x <= h}. Immutable; every operation returns a new object or an array."""

    H: np.ndarray
    h: np.ndarray

    def __post_init__(self) -> None:
        H = np.atleast_2d(np.asarray(self.H, dtype=float))
        h = np.asarray(self.h, dtype=float).reshape(-1)
        if H.shape[0] != h.shape[0]:
            raise ValueError(f"H has {H.shape[0]} rows but h has {h.shape[0]} entries")
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    # ---------------------------------------------------------------- constructors
    @staticmethod
    def box(lower, upper) -> "Polytope":
        lo = np.asarray(lower, float).reshape(-1)
        hi = np.asarray(upper, float).reshape(-1)
        if lo.shape != hi.shape:
            raise ValueError("box bounds differ in length")
        n = lo.size
        return Polytope(np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([hi, -lo]))

    # ---------------------------------------------------------------- queries
    @property
    def dim(self) -> int:
        return self.H.shape[1]

    def support(self, d) -> float:
        """h_P(d) = max_{x in P} d^T x."""
        return _lp_max(np.asarray(d, float), self.H, self.h)[0]

    def support_rows(self, D) -> np.ndarray:
        """Support function for every row of D: one LP each, or, for a product of small blocks (`_blocks`), the
        sum over blocks of the largest value at the block's vertices (exact: a bounded polytope attains the max at
        a vertex, and the support of a product is the sum of its factors' supports)."""
        D = np.atleast_2d(np.asarray(D, float))
        blocks = self._blocks() if D.shape[0] >= 4 else None
        if blocks is not None:
            return sum((D[:, S] @ V.T).max(axis=1) for S, V in blocks)
        return np.array([self.support(d) for d in D])

    def _blocks(self, max_dim: int = 4) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """[(columns S_b, vertices of X_b)] if P = X_1 x ... x X_B, i.e. every row touches the columns of one block,
        with every block of dimension <= max_dim, bounded and with the origin inside (h > 0); else None. Vertices
        by `_qhull_vertices`, checked against every row of the block. Computed once per object."""
        if "_block_cache" in self.__dict__:
            return self.__dict__["_block_cache"]
        object.__setattr__(self, "_block_cache", self._find_blocks(max_dim))
        return self.__dict__["_block_cache"]

    def _find_blocks(self, max_dim: int) -> list[tuple[np.ndarray, np.ndarray]] | None:
        H, h = self.H, self.h
        used = np.abs(H) > 0
        if not (np.all(h > 1e-12 * np.maximum(1.0, np.abs(H).max(axis=1))) and np.all(used.any(axis=0))):
            return None
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import connected_components
        u = used.astype(np.int64)  # counts of shared rows: int8 wrapped at 128 rows and split a dense P into blocks
        n_c, label = connected_components(csr_matrix((u.T @ u) > 0), directed=False)
        out = []
        for b in range(n_c):
            S = np.flatnonzero(label == b)
            if len(S) > max_dim:
                return None
            rows = np.flatnonzero(used[:, S].any(axis=1))
            Hb, hb = H[np.ix_(rows, S)], h[rows]
            if len(S) == 1:
                a = Hb[:, 0] / hb
                if not a.max() > 0 > a.min():
                    return None
                V = np.array([[1.0 / a.max()], [1.0 / a.min()]])
            else:
                found = _qhull_vertices(Hb, hb)
                if found is None:
                    return None
                V = found[1]
            if np.any(Hb @ V.T > hb[:, None] + 1e-9 * np.maximum(1.0, hb[:, None])):
                return None
            out.append((S, V))
        return out

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        eye = np.eye(self.dim)
        hi = np.array([self.support(e) for e in eye])
        lo = -np.array([self.support(-e) for e in eye])
        return lo, hi

    def contains(self, x, tol: float = 1e-9) -> bool:
        return bool(np.all(self.H @ np.asarray(x, float) <= self.h + tol))

    def is_empty(self) -> bool:
        from scipy.optimize import linprog
        res = linprog(np.zeros(self.dim), A_ub=self.H, b_ub=self.h, bounds=[(None, None)] * self.dim, method="highs")
        return res.status == 2

    def is_bounded(self) -> bool:
        return all(np.isfinite(self.support(d)) for d in np.vstack([np.eye(self.dim), -np.eye(self.dim)]))

    def contains_polytope(self, other: "Polytope", tol: float = 1e-8) -> bool:
        """other ⊆ self  iff  h_other(H_i) <= h_i for every row i of self."""
        return bool(np.all(other.support_rows(self.H) <= self.h + tol))

    def intersect(self, other: "Polytope") -> "Polytope":
        return Polytope(np.vstack([self.H, other.H]), np.concatenate([self.h, other.h]))

    # ---------------------------------------------------------------- simplification
    def normalized(self) -> "Polytope":
        """Rows scaled so that h = 1 (requires the origin in the interior: h > 0)."""
        if np.any(self.h <= 0):
            raise ValueError("normalisation needs h > 0 (origin in the interior)")
        return Polytope(self.H / self.h[:, None], np.ones_like(self.h))

    def remove_redundant(self, tol: float = 1e-9, rays: int | None = None, seed: int = 0) -> "Polytope":
        """Drop rows implied by the others and (near-)duplicates.

        A row is kept iff max H_r x over the other rows, with row r relaxed by 1, exceeds h_r + tol (one LP per row,
        rows scaled to unit norm). Two certificates settle most rows without their LP and never change a decision:
        * rays from an interior point c: if the ray c + t d leaves P through row r alone, with the next row at
          least `tol` further on, the exit point lies on row r and strictly inside every other row, so the LP of
          row r would exceed h_r + tol: row r is kept;
        * in dimension 2-4, for a bounded P with the origin inside: the rows whose points H_i / h_i are vertices of
          their convex hull (`_qhull_vertices`) form a subset F; the vertices V of {H_F x <= h_F} (a superset of
          P) bound the LP of any row r outside F while every row of F is still kept, so max_V H_r v <= h_r + tol
          removes r.
        The result is the LP-only one (`rays=0`: no certificates); `rays` is the number of random directions, shot
        besides the row normals (default 4 per row). A row whose LP is infeasible even with that row relaxed is
        kept (an empty P stays empty; an LP that fails on badly scaled rows changes nothing)."""
        H, h = self.H, self.h
        scale = np.maximum(np.abs(h), np.linalg.norm(H, axis=1))
        scale[scale == 0] = 1.0
        Hs, hs = H / scale[:, None], h / scale
        keep: list[int] = []  # near-duplicates first: |a - b| <= 1e-10 + 1e-5 |b| entrywise (np.allclose's test)
        for i in range(Hs.shape[0]):
            if keep:
                Hk, hk = Hs[keep], hs[keep]
                dup = np.all(np.abs(Hk - Hs[i]) <= 1e-10 + 1e-5 * np.abs(Hk), axis=1)
                dup &= np.abs(hk - hs[i]) <= 1e-10 + 1e-5 * np.abs(hk)
                if dup.any():
                    continue
            keep.append(i)
        rows = list(keep)
        rays = 4 * len(rows) if rays is None else int(rays)
        sure: set[int] = set()
        F: set[int] = set()
        V = None
        if rays > 0:
            sure = {r for r, c in zip(rows, self._exits_by_rays(Hs[rows], hs[rows], tol, rays, seed)) if c}
            cert = _qhull_vertices(Hs[rows], hs[rows]) if np.all(hs[rows] > 10 * tol) else None
            if cert is not None:
                F, V = {rows[k] for k in cert[0]}, cert[1]
        i = 0
        while i < len(rows):
            r = rows[i]
            others = [q for q in rows if q != r]
            if not others:
                break
            if r in sure:
                i += 1
                continue
            if V is not None and r not in F and float((V @ Hs[r]).max()) + 1e-11 <= hs[r] + tol:
                rows.pop(i)
                continue
            Ho = np.vstack([Hs[others], Hs[r]])
            ho = np.concatenate([hs[others], [hs[r] + 1.0]])
            val, _ = _lp_max(Hs[r], Ho, ho)
            if val == -np.inf:  # no point even with row r relaxed (P empty, or HiGHS failing on badly scaled
                i += 1  # rows): keeping the row never changes the set, dropping it could (an empty P stays empty)
                continue
            if val <= hs[r] + tol:
                if r in F:  # a row of F goes: {H_F x <= h_F} no longer contains the LPs' sets
                    V = None
                rows.pop(i)
            else:
                i += 1
        return Polytope(H[rows], h[rows])

    @staticmethod
    def _exits_by_rays(Hs: np.ndarray, hs: np.ndarray, tol: float, rays: int, seed: int) -> np.ndarray:
        """Rows (unit norm) proven irredundant by a ray (see `remove_redundant`); all False if no interior point."""
        from scipy.optimize import linprog
        R, n = Hs.shape
        out = np.zeros(R, bool)
        if R < 2:
            return out
        if np.all(hs > 10 * tol):
            c = np.zeros(n)
        else:  # Chebyshev centre: max t s.t. Hs x + t <= hs (rows have unit norm)
            res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.c_[Hs, np.ones(R)], b_ub=hs,
                          bounds=[(None, None)] * n + [(None, 1.0)], method="highs")
            if res.status != 0 or -res.fun <= 10 * tol:
                return out
            c = res.x[:n]
        slack = hs - Hs @ c  # > 0
        D = np.vstack([Hs, np.random.default_rng(seed).standard_normal((rays, n))])
        HD = D @ Hs.T  # (rays, R)
        with np.errstate(all="ignore"):  # inf where a ray never meets a row; inf - inf where it never leaves P
            T = np.where(HD > 1e-12, slack[None, :] / HD, np.inf)
            two = np.partition(T, 1, axis=1)[:, :2]
            first = np.argmin(T, axis=1)
            t1, t2 = two[:, 0], two[:, 1]
            hd = HD[np.arange(len(D)), first]
            gain = np.minimum((t2 - t1) * hd, 1.0)  # the LP of row `first` exceeds h_r by at least this
        ok = np.isfinite(t1) & (gain > 10 * tol)
        out[first[ok]] = True
        return out

    def vertices(self, tol: float = 1e-8) -> np.ndarray:
        """Vertices by enumerating n-subsets of facets (exact for small n and few facets; offline only)."""
        P = self.remove_redundant()
        H, h = P.H, P.h
        n = self.dim
        verts: list[np.ndarray] = []
        for idx in itertools.combinations(range(H.shape[0]), n):
            Hi = H[list(idx)]
            if abs(np.linalg.det(Hi)) < 1e-12:
                continue
            x = np.linalg.solve(Hi, h[list(idx)])
            if np.all(H @ x <= h + tol * max(1.0, np.abs(h).max())):
                if not any(np.allclose(x, v, atol=1e-9) for v in verts):
                    verts.append(x)
        if not verts:
            return np.zeros((0, n))
        V = np.array(verts)
        if n == 2:  # counter-clockwise order, nice for plotting
            c = V.mean(axis=0)
            V = V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))]
        return V


def box_vertices(lower, upper) -> np.ndarray:
    """All 2^p corners of a box, as rows."""
    lo = np.asarray(lower, float).reshape(-1)
    hi = np.asarray(upper, float).reshape(-1)
    return np.array([[hi[i] if b else lo[i] for i, b in enumerate(bits)]
                     for bits in itertools.product([0, 1], repeat=lo.size)])


def unit_cube_vertices(p: int) -> np.ndarray:
    """Vertices e_j of B = {e : ||e||_inf <= 1/2} (Köhler's hypercube), shape (2^p, p)."""
    return box_vertices(-0.5 * np.ones(p), 0.5 * np.ones(p))


def box_support_rows(D, half_widths, center=None) -> np.ndarray:
    """Closed-form support of a box {c + r*e, |e_i|<=1}: D c + |D| r (rowwise)."""
    D = np.atleast_2d(np.asarray(D, float))
    r = np.asarray(half_widths, float).reshape(-1)
    val = np.abs(D) @ r
    if center is not None:
        val = val + D @ np.asarray(center, float)
    return val


def product_blocks(P: Polytope) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    """P = X_1 x ... x X_B as [(columns S_b, rows R_b, vertices of X_b)], or None if P is not such a product of
    bounded blocks of dimension <= 4 with the origin inside (see `Polytope._blocks`). Every row of P lies in R_b of
    exactly one block; the vertices of P are the products of the blocks' vertices (never enumerated here), and the
    support of P in a direction d is sum_b max_{v in V_b} d[S_b] v."""
    blocks = P._blocks()
    if blocks is None:
        return None
    used = np.abs(P.H) > 0
    return [(S, np.flatnonzero(used[:, S].any(axis=1)), V) for S, V in blocks]


def product_support(blocks, D) -> np.ndarray:
    """The support of a product polytope (`product_blocks`) for every row of D: sum_b max_{v in V_b} D[:, S_b] v
    (exact; no LP)."""
    D = np.atleast_2d(np.asarray(D, float))
    return sum((D[:, S] @ V.T).max(axis=1) for S, _, V in blocks)


def projection_2d(P: Polytope, idx, tol: float = 1e-9) -> np.ndarray:
    """The projection of a bounded P on the coordinates idx = (i, j), exactly, as its polygon's vertices in
    counter-clockwise order (k, 2).

    A product of small blocks (`product_blocks`): the hull of a block's vertices when i and j lie in one block, else
    the box of the two blocks' ranges (the projection of a product is the product of the projections); no LP.
    Otherwise the polygon is grown from support points (one LP each, `_lp_max`): start from the extreme points along
    +-e_i, +-e_j, and for every edge of the current polygon ask for the support along its outward normal; a point
    beyond the edge is a vertex and splits the edge, an edge with no point beyond it is an edge of the projection.
    That ends after at most (vertices + edges) LPs of the projection, each exact up to the LP tolerance."""
    from scipy.spatial import ConvexHull
    i, j = (int(k) for k in idx)
    blocks = product_blocks(P)
    if blocks is not None:
        where = {int(c): (S, V) for S, _, V in blocks for c in S}
        (Si, Vi), (Sj, Vj) = where[i], where[j]
        if Si is Sj:
            cols = [int(np.flatnonzero(Si == i)[0]), int(np.flatnonzero(Si == j)[0])]
            pts = Vi[:, cols]
        else:
            a = Vi[:, int(np.flatnonzero(Si == i)[0])]
            b = Vj[:, int(np.flatnonzero(Sj == j)[0])]
            pts = np.array([[a.min(), b.min()], [a.max(), b.min()], [a.max(), b.max()], [a.min(), b.max()]])
        return _ccw(pts[ConvexHull(pts).vertices])

    def point(d2) -> np.ndarray:
        d = np.zeros(P.dim)
        d[[i, j]] = d2
        val, x = _lp_max(d, P.H, P.h)
        if not np.isfinite(val):
            raise ValueError("projection_2d: the polytope is empty or unbounded")
        return x[[i, j]]
    poly = [point(d) for d in ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))]
    scale = max(1.0, float(np.ptp(np.array(poly), axis=0).max()))
    k = 0
    while k < len(poly):
        p, q = poly[k], poly[(k + 1) % len(poly)]
        e = q - p
        if np.linalg.norm(e) <= tol * scale:  # a repeated extreme point: drop it
            poly.pop((k + 1) % len(poly))
            continue
        nrm = np.array([e[1], -e[0]]) / np.linalg.norm(e)  # outward for a counter-clockwise polygon
        r = point(nrm)
        if nrm @ r > nrm @ p + tol * scale:
            poly.insert(k + 1, r)
        else:
            k += 1
    pts = np.array(poly)
    return _ccw(pts[ConvexHull(pts).vertices])


def _ccw(V: np.ndarray) -> np.ndarray:
    c = V.mean(axis=0)
    return V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))]
