"""Polytopes in H-representation {x : H x <= h}: support functions, boxes, containment, vertices.

Pure numerics: arrays in, arrays out. LPs go through scipy's HiGHS (`linprog`); they are used offline
(design) and in tests, never in the per-step hot loop of a controller.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

_TOL = 1e-9


def _lp_max(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> tuple[float, np.ndarray | None]:
    """max c^T x s.t. H x <= h. Returns (value, argmax); value is +inf if unbounded, -inf if infeasible."""
    res = linprog(-np.asarray(c, float), A_ub=H, b_ub=h, bounds=[(None, None)] * H.shape[1], method="highs")
    if res.status == 2:
        return -np.inf, None
    if res.status == 3:
        return np.inf, None
    if res.status != 0:
        raise RuntimeError(f"LP failed: {res.message}")
    return float(-res.fun), res.x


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
        """Support function for every row of D."""
        D = np.atleast_2d(np.asarray(D, float))
        return np.array([self.support(d) for d in D])

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        eye = np.eye(self.dim)
        hi = np.array([self.support(e) for e in eye])
        lo = -np.array([self.support(-e) for e in eye])
        return lo, hi

    def contains(self, x, tol: float = 1e-9) -> bool:
        return bool(np.all(self.H @ np.asarray(x, float) <= self.h + tol))

    def is_empty(self) -> bool:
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

    def remove_redundant(self, tol: float = 1e-9) -> "Polytope":
        """Drop rows implied by the others (one LP per row) and exact duplicates."""
        H, h = self.H, self.h
        scale = np.maximum(np.abs(h), np.linalg.norm(H, axis=1))
        scale[scale == 0] = 1.0
        Hs, hs = H / scale[:, None], h / scale
        # remove duplicates first
        keep: list[int] = []
        for i in range(Hs.shape[0]):
            if not any(np.allclose(Hs[i], Hs[j], atol=1e-10) and np.isclose(hs[i], hs[j], atol=1e-10) for j in keep):
                keep.append(i)
        rows = list(keep)
        i = 0
        while i < len(rows):
            r = rows[i]
            others = [q for q in rows if q != r]
            if not others:
                break
            Ho = np.vstack([Hs[others], Hs[r]])
            ho = np.concatenate([hs[others], [hs[r] + 1.0]])
            val, _ = _lp_max(Hs[r], Ho, ho)
            if val <= hs[r] + tol:
                rows.pop(i)
            else:
                i += 1
        return Polytope(H[rows], h[rows])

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
