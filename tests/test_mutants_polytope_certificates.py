"""core/polytope.py's certificates and the support-point projection, on sets worked out by hand (the mutants that
tests/test_mutants_polytope.py let live: docs/mutation.md). `remove_redundant`'s docstring: a row is kept iff its LP
(the row relaxed by 1) exceeds h_r + tol; the ray certificate keeps a row only where the ray leaves P through that
row alone, with the next row at least `tol` further on; certificates never change a decision. `projection_2d`'s
docstring: at most (vertices + edges) LPs after the four start points."""

import itertools
import warnings

import numpy as np
import pytest
from rlc_cli.core import polytope as pt
from rlc_cli.core.polytope import Polytope

UNIT_SQUARE = (np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]), np.ones(4))  # |x|, |y| <= 1, rows of unit norm


def rows_of(P):
    return {(tuple(np.round(a, 12)), round(float(b), 12)) for a, b in zip(P.H, P.h)}


def test_rays_certify_exactly_the_facets_from_the_origin():
    H, h = UNIT_SQUARE
    Hs, hs = np.vstack([H, [[1.0, 0.0]]]), np.r_[h, 2.0]  # x <= 2 is implied by x <= 1
    got = Polytope._exits_by_rays(Hs, hs, 1e-9, 16, 0)
    assert got.dtype == bool and got.tolist() == [True, True, True, True, False]


def test_rays_certify_from_the_chebyshev_centre():
    # [1, 3] x [1, 3] (the origin outside, so the centre (2, 2) comes from the LP), x <= 5 implied; unit-norm rows
    H, _ = UNIT_SQUARE
    Hs, hs = np.vstack([H, [[1.0, 0.0]]]), np.array([3.0, -1.0, 3.0, -1.0, 5.0])
    assert Polytope._exits_by_rays(Hs, hs, 1e-9, 16, 0).tolist() == [True, True, True, True, False]


def test_rays_certify_nothing_without_an_interior_point_or_with_one_row():
    H, _ = UNIT_SQUARE
    flat = np.array([0.0, 0.0, 1.0, 1.0])  # x = 0, |y| <= 1: no interior
    assert not Polytope._exits_by_rays(H, flat, 1e-9, 16, 0).any()
    empty = np.array([-1.0, -1.0, 1.0, 1.0])  # x <= -1 and x >= 1
    assert not Polytope._exits_by_rays(H, empty, 1e-9, 16, 0).any()
    assert Polytope._exits_by_rays(H[:1], np.ones(1), 1e-9, 16, 0).tolist() == [False]


@pytest.mark.parametrize("rays", [None, 0, 8])
def test_an_interval_keeps_both_rows(rays):
    P = Polytope(np.array([[1.0], [-1.0]]), np.array([2.0, 1.0]))  # -1 <= x <= 2: two rows, both facets
    assert rows_of(P.remove_redundant(rays=rays)) == {((1.0,), 2.0), ((-1.0,), 1.0)}


@pytest.mark.parametrize("rays", [None, 0, 8])
def test_a_corner_cut_shallower_than_tol_goes_and_a_deeper_one_stays(rays):
    H, h = UNIT_SQUARE
    for delta, kept in ((1e-10, False), (1e-6, True)):  # x + y <= 2 - delta: its LP exceeds h by delta / (2 - delta)
        P = Polytope(np.vstack([[[1.0, 1.0]], H]), np.r_[2.0 - delta, h])
        want = rows_of(Polytope(H, h)) | ({((1.0, 1.0), round(2.0 - delta, 12))} if kept else set())
        assert rows_of(P.remove_redundant(rays=rays)) == want


@pytest.mark.parametrize("rays", [None, 0])
def test_an_unbounded_set_keeps_its_facets(rays):
    # x <= 1, y <= 1, x + y <= 1.5 (cuts the corner (1, 1)): unbounded below, all three are facets
    U = Polytope(np.array([[1.0, 0], [0, 1], [1, 1]]), np.array([1.0, 1.0, 1.5]))
    assert rows_of(U.remove_redundant(rays=rays)) == rows_of(U)


def test_remove_redundant_warns_of_nothing():
    H, h = UNIT_SQUARE
    P = Polytope(np.vstack([H, [[1.0, 1.0], [3.0, 0.0]]]), np.r_[h, 5.0, 7.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert rows_of(P.remove_redundant()) == rows_of(Polytope(H, h))


def brute_vertices(H, h):
    """Every feasible intersection of n rows (the definition of a vertex), deduplicated."""
    n = H.shape[1]
    out = []
    for idx in itertools.combinations(range(len(h)), n):
        A = H[list(idx)]
        if abs(np.linalg.det(A)) < 1e-9:
            continue
        x = np.linalg.solve(A, h[list(idx)])
        if np.all(H @ x <= h + 1e-9) and not any(np.allclose(x, v) for v in out):
            out.append(x)
    return np.array(out)


def ccw_hull(pts):
    from scipy.spatial import ConvexHull
    return pts[ConvexHull(pts).vertices]  # qhull gives 2-D hull vertices counter-clockwise


def same_polygon(V, E, atol=1e-7):
    assert V.shape == E.shape, (V, E)
    k = int(np.argmin(np.linalg.norm(V - E[0], axis=1)))
    np.testing.assert_allclose(np.roll(V, -k, axis=0), E, atol=atol)


# a 3-D polytope that is no product (the support-point path), its origin outside, its projections hexagons and
# heptagons: the cube [0, 2]^3 moved to (3, 4, 5) with four corners cut by planes of different depths
CUBE_H = np.vstack([np.eye(3), -np.eye(3)])
CUTS = np.array([[1, 1, 1], [1, -1, 1], [-1, 1, 1], [1, 1, -1]], float)
CUT_D = np.array([1.2, 0.9, 1.5, 0.7])  # how far each plane sits inside the corner it cuts (in |.|_1 units)
CENTRE = np.array([3.0, 4.0, 5.0])
CUT_H = np.vstack([CUBE_H, CUTS])
CUT_h = np.r_[np.ones(6), 3.0 - CUT_D] + CUT_H @ CENTRE
CUT = Polytope(CUT_H, CUT_h)


@pytest.mark.parametrize("idx", [(0, 1), (1, 2), (2, 0), (1, 0)])
def test_projection_by_support_points_is_the_hull_of_the_vertices(idx, monkeypatch):
    assert pt.product_blocks(CUT) is None
    V3 = brute_vertices(CUT.H, CUT.h)
    want = ccw_hull(V3[:, list(idx)])
    calls = []
    lp = pt._lp_max

    def counted(c, H, h):
        calls.append(1)
        assert len(calls) <= 4 + 2 * len(want), "more LPs than vertices + edges"
        return lp(c, H, h)
    monkeypatch.setattr(pt, "_lp_max", counted)
    same_polygon(pt.projection_2d(CUT, idx), want)


def test_vertices_ordered_counter_clockwise_around_their_centre_far_from_the_origin():
    # the triangle (10, 10), (14, 10), (10, 13) and a pentagon at 1e4, rows of norm 1 to 5
    T = Polytope(np.array([[-1.0, 0], [0, -1], [3, 4]]), np.array([-10.0, -10.0, 82.0]))
    same_polygon(T.vertices(), np.array([[10.0, 10], [14, 10], [10, 13]]), atol=1e-9)
    ang = 2 * np.pi * np.arange(5) / 5 + 0.3
    N = np.c_[np.cos(ang), np.sin(ang)] * np.arange(1, 6)[:, None]
    c = np.array([1e4, -2e4])
    P = Polytope(N, np.arange(1, 6) * 7.0 + N @ c)
    want = ccw_hull(brute_vertices(P.H, P.h))
    assert len(want) == 5
    same_polygon(P.vertices(), want, atol=1e-6)


def test_contains_polytope_is_inclusive_at_the_tolerance():
    P = Polytope.box([0.0], [1.0])
    assert P.contains_polytope(Polytope.box([0.0], [1.0]), tol=0.0)
    assert not P.contains_polytope(Polytope.box([0.0], [1.5]), tol=0.25)
    assert P.contains_polytope(Polytope.box([0.0], [1.25]), tol=0.25)  # 1.25 <= 1 + 0.25, exact in binary


def test_a_failed_lp_says_so(monkeypatch):
    import scipy.optimize

    class Res:
        status, message, fun, x = 4, "Numerical difficulties encountered.", None, None
    monkeypatch.setattr(scipy.optimize, "linprog", lambda *a, **k: Res())
    with pytest.raises(RuntimeError, match=r"^LP failed: Numerical difficulties encountered\.$"):
        pt._lp_max(np.ones(1), np.ones((1, 1)), np.ones(1))


@pytest.mark.parametrize("rays", [None, 0])
def test_a_zero_row_and_near_copies_of_small_rows(rays):
    H, h = UNIT_SQUARE
    # 0 x <= 0 holds everywhere: it goes; the result is the square
    Z = Polytope(np.vstack([H, [[0.0, 0.0]]]), np.r_[h, 0.0])
    assert rows_of(Z.remove_redundant(rays=rays)) == rows_of(Polytope(H, h))
    # x <= 2e-4 then x <= 1e-4 (rows whose h is far below |H|): not copies of each other, the second is the facet
    S = Polytope(np.vstack([H, [[1.0, 0.0], [1.0, 0.0]]]), np.r_[h, 2e-4, 1e-4])
    assert rows_of(S.remove_redundant(rays=rays)) == rows_of(Polytope(H[1:], h[1:])) | {((1.0, 0.0), 1e-4)}


@pytest.mark.parametrize("rays", [None, 0])
def test_a_shallow_cut_then_a_touching_row_both_go(rays):
    # x + y <= 2 - 1e-10 (a facet by 1e-10 < tol: it goes, by its LP), then 2x + y <= 3 (touches the corner (1, 1),
    # not a near copy): the square
    H, h = UNIT_SQUARE
    P = Polytope(np.vstack([[[1.0, 1.0], [2.0, 1.0]], H]), np.r_[2.0 - 1e-10, 3.0, h])
    assert rows_of(P.remove_redundant(rays=rays)) == rows_of(Polytope(H, h))


def test_projection_with_one_extreme_point_for_two_start_directions():
    # the pentagon (2, 2), (-1, 1.5), (-1.5, 0), (-1, -0.8), (0, -1): (2, 2) is the extreme point along +x and +y, so
    # the start polygon repeats it, and two vertices are found only by splitting edges after it is dropped; as the
    # (x, y) part of a 3-D set with z - 0.1 x in [4, 6] (no product, the origin outside)
    pent = np.array([[2.0, 2.0], [-1.0, 1.5], [-1.5, 0.0], [-1.0, -0.8], [0.0, -1.0]])
    assert len(ccw_hull(pent)) == 5
    rows = []
    for a, b in zip(pent, np.roll(pent, -1, axis=0)):
        nrm = np.array([b[1] - a[1], a[0] - b[0]])  # outward for a counter-clockwise polygon
        rows.append((nrm, nrm @ a))
    H = np.array([[n[0], n[1], 0.0] for n, _ in rows] + [[-0.1, 0.0, 1.0], [0.1, 0.0, -1.0]])
    h = np.array([c for _, c in rows] + [6.0, -4.0])
    P = Polytope(H, h)
    assert pt.product_blocks(P) is None
    same_polygon(pt.projection_2d(P, (0, 1)), ccw_hull(pent))
