"""core/polytope.py on polytopes small enough to work out by hand: a triangle x an interval (a product of blocks),
a simplex and a shifted octahedron (not products: the LP paths); every expected vertex and support value derived
here from the facets (the mutants the rest of the suite let live: docs/mutation.md)."""

import numpy as np
import pytest
from rlc_cli.core import polytope as pt
from rlc_cli.core.polytope import Polytope

# triangle with vertices (2, 0), (-1, 1), (-1, -1): -x <= 1, x + 3y <= 2, x - 3y <= 2; times x2 in [-1, 2]
TRI_X_INT = Polytope(np.array([[-1, 0, 0], [1, 3, 0], [1, -3, 0], [0, 0, 1], [0, 0, -1]], float),
                     np.array([1, 2, 2, 2, 1], float))
SIMPLEX = Polytope(np.array([[-1, 0, 0], [0, -1, 0], [0, 0, -1], [1, 1, 1]], float), np.array([0, 0, 0, 1.0]))
SIGNS = np.array([[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], float)
# |x - 2| + |y| + |z| <= 1: s.(x - (2, 0, 0)) <= 1, the origin outside (no block path)
OCTA = Polytope(SIGNS, 1.0 + SIGNS @ np.array([2.0, 0.0, 0.0]))


def same_polygon(V, expected, atol=1e-9):
    """V lists the vertices of `expected` counter-clockwise, from any vertex (a cyclic shift)."""
    E = np.asarray(expected, float)
    assert V.shape == E.shape, V
    k = int(np.argmin(np.linalg.norm(V - E[0], axis=1)))
    np.testing.assert_allclose(np.roll(V, -k, axis=0), E, atol=atol)


def test_product_blocks_and_their_support():
    blocks = pt.product_blocks(TRI_X_INT)
    got = {tuple(S): (tuple(R), {tuple(v) for v in np.round(V, 12)}) for S, R, V in blocks}
    assert got == {(0, 1): ((0, 1, 2), {(2.0, 0.0), (-1.0, 1.0), (-1.0, -1.0)}), (2,): ((3, 4), {(2.0,), (-1.0,)})}
    D = np.array([[1, 1, 1], [0, -1, -2], [1, 0, 0], [0, 0, 0]], float)
    # x + y + x2: 2 at (2, 0) plus 2; -y - 2 x2: 1 at (-1, -1) plus 2 at x2 = -1; x: 2; 0
    np.testing.assert_allclose(pt.product_support(blocks, D), [4.0, 3.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(TRI_X_INT.support_rows(D), [4.0, 3.0, 2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pt.product_support(blocks, [1.0, 1.0, 1.0]), [4.0], atol=1e-12)
    assert pt.product_blocks(SIMPLEX) is None and pt.product_blocks(OCTA) is None


def test_projections_of_a_product_are_exact_polygons():
    same_polygon(pt.projection_2d(TRI_X_INT, (0, 1)), [[-1, -1], [2, 0], [-1, 1]], atol=1e-12)
    same_polygon(pt.projection_2d(TRI_X_INT, (0, 2)), [[-1, -1], [2, -1], [2, 2], [-1, 2]], atol=1e-12)
    same_polygon(pt.projection_2d(TRI_X_INT, (2, 1)), [[-1, -1], [2, -1], [2, 1], [-1, 1]], atol=1e-12)


def test_projections_by_support_points():
    same_polygon(pt.projection_2d(SIMPLEX, (0, 1)), [[0, 0], [1, 0], [0, 1]])
    same_polygon(pt.projection_2d(SIMPLEX, (2, 0)), [[0, 0], [1, 0], [0, 1]])
    same_polygon(pt.projection_2d(OCTA, (0, 1)), [[2, -1], [3, 0], [2, 1], [1, 0]])
    # a square turned by 30 degrees, |R (x - (5, 5))|_inf <= 1 (the origin outside: no block path): its four
    # corners (5, 5) + R^T (+-1, +-1), each found by splitting an edge of the start polygon
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    R = np.vstack([[[c, s], [-s, c]], [[-c, -s], [s, -c]]])
    V = pt.projection_2d(Polytope(R, 1.0 + R @ [5.0, 5.0]), (0, 1))
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float) @ R[:2] + 5.0
    same_polygon(V, corners[np.argsort(np.arctan2(*(corners - 5.0).T[::-1]))])
    with pytest.raises(ValueError, match=r"^projection_2d: the polytope is empty or unbounded$"):
        pt.projection_2d(Polytope(-np.eye(3), np.zeros(3)), (0, 1))


def test_box_support_rows_closed_form():
    D = np.array([[1.0, -2.0], [0.0, 3.0]])
    np.testing.assert_allclose(pt.box_support_rows(D, [0.5, 2.0]), [4.5, 6.0])
    np.testing.assert_allclose(pt.box_support_rows(D, [0.5, 2.0], center=[1.0, 1.0]), [3.5, 9.0])
    one = pt.box_support_rows([1.0, -2.0], [[0.5], [2.0]])  # a row and a column of half-widths
    assert one.shape == (1,) and one[0] == 4.5


def test_normalized_scales_rows_to_one():
    P = Polytope(np.array([[2.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]), np.array([4.0, 2.0, 1.0]))
    N = P.normalized()
    np.testing.assert_allclose(N.H, [[0.5, 0.0], [0.0, 0.5], [-1.0, 0.0]])
    np.testing.assert_allclose(N.h, [1.0, 1.0, 1.0])
    for h in ([4.0, 0.0, 1.0], [4.0, -1.0, 1.0]):
        with pytest.raises(ValueError, match=r"^normalisation needs h > 0 \(origin in the interior\)$"):
            Polytope(P.H, h).normalized()


def test_membership_emptiness_and_containment_tolerances():
    B = Polytope.box([0.0, 0.0], [1.0, 1.0])
    assert B.contains([1.0 + 0.5e-9, 0.5]) is True and B.contains([1.0 + 2e-9, 0.5]) is False
    assert B.contains([1.0005, 0.0], tol=1e-3) and not B.contains([1.002, 0.0], tol=1e-3)
    assert B.is_empty() is False and Polytope(np.array([[1.0], [-1.0]]), np.array([0.0, -1.0])).is_empty()
    assert not Polytope(np.array([[1.0, 0.0]]), np.array([1.0])).is_empty()  # unbounded, not empty
    assert B.contains_polytope(Polytope.box([0.5, 0.0], [1.0, 1.0 + 0.5e-8])) is True
    assert B.contains_polytope(Polytope.box([0.5, 0.0], [1.0, 1.0 + 2e-8])) is False
    assert B.contains_polytope(Polytope.box([0.5, 0.0], [1.0, 1.1]), tol=0.2)
    with pytest.raises(ValueError, match=r"^box bounds differ in length$"):
        Polytope.box([0.0], [1.0, 2.0])
    with pytest.raises(ValueError, match=r"^H has 2 rows but h has 3 entries$"):
        Polytope(np.eye(2), np.ones(3))


def test_lp_max_support_and_bounds():
    val, x = pt._lp_max(np.array([1.0, 1.0]), TRI_X_INT.H[:3, :2], TRI_X_INT.h[:3])
    assert val == pytest.approx(2.0) and np.allclose(x, [2.0, 0.0])
    assert pt._lp_max(np.array([1.0]), np.array([[1.0], [-1.0]]), np.array([0.0, -1.0])) == (-np.inf, None)
    assert pt._lp_max(np.array([1.0]), np.array([[-1.0]]), np.array([0.0])) == (np.inf, None)
    assert TRI_X_INT.support([0.0, -1.0, 0.0]) == pytest.approx(1.0)
    lo, hi = TRI_X_INT.bounding_box()
    np.testing.assert_allclose(lo, [-1, -1, -1], atol=1e-9)
    np.testing.assert_allclose(hi, [2, 1, 2], atol=1e-9)
    assert TRI_X_INT.is_bounded() and not Polytope(TRI_X_INT.H[:4], TRI_X_INT.h[:4]).is_bounded()
    assert TRI_X_INT.dim == 3


def test_construction_and_boxes():
    P = Polytope([1.0, 2.0], [3.0])
    assert P.H.shape == (1, 2) and P.h.shape == (1,) and P.H.dtype == float
    B = Polytope.box([0, 1], [2, 3])
    np.testing.assert_array_equal(B.H, [[1, 0], [0, 1], [-1, 0], [0, -1]])
    np.testing.assert_array_equal(B.h, [2, 3, 0, -1])
    np.testing.assert_array_equal(pt.box_vertices([0, 1], [2, 3]), [[0, 1], [0, 3], [2, 1], [2, 3]])
    np.testing.assert_array_equal(pt.unit_cube_vertices(2), [[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5], [0.5, 0.5]])
    assert pt.unit_cube_vertices(3).shape == (8, 3)
    both = B.intersect(Polytope.box([1, 0], [5, 5]))
    np.testing.assert_array_equal(both.h, [2, 3, 0, -1, 5, 5, -1, 0])


def test_remove_redundant_keeps_the_facets_in_order():
    B = Polytope.box([0.0, 0.0], [1.0, 2.0])
    extra = np.array([[1.0, 1.0], [2.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    # x + y <= 4 (far), 2x <= 2 (a scaled copy), x <= 1 + 1e-7 (a near copy), x + y <= 3 (touching the corner)
    P = Polytope(np.vstack([B.H, extra]), np.r_[B.h, 4.0, 2.0, 1.0 + 1e-7, 3.0])
    for rays in (None, 0, 3):
        R = P.remove_redundant(rays=rays)
        np.testing.assert_array_equal(R.H, B.H)
        np.testing.assert_array_equal(R.h, B.h)
    tight = Polytope(np.vstack([B.H, [[1.0, 0.0]]]), np.r_[B.h, 1.0 - 1e-3])  # x <= 0.999 replaces x <= 1
    np.testing.assert_array_equal(tight.remove_redundant().h, [2.0, 0.0, 0.0, 1.0 - 1e-3])
    off = Polytope(np.vstack([B.H, [[1.0, 1.0]]]), np.r_[B.h, 2.5])  # x + y <= 2.5 cuts the corner (1, 2)
    off = Polytope(off.H, off.h + off.H @ [-5.0, -5.0])  # the same set moved to [-5, -4] x [-5, -3]: origin outside
    np.testing.assert_allclose(off.remove_redundant().h, off.h)
    one = Polytope(np.array([[1.0, 0.0]]), np.array([1.0]))
    assert one.remove_redundant().H.shape == (1, 2)


def test_vertices_counter_clockwise_and_empty():
    np.testing.assert_allclose(Polytope.box([0, 0], [1, 2]).vertices(), [[0, 0], [1, 0], [1, 2], [0, 2]],
                               atol=1e-12)
    V = TRI_X_INT.vertices()
    assert {tuple(v) for v in np.round(V, 9)} == {(a, b, c) for a, b in ((2, 0), (-1, 1), (-1, -1)) for c in (-1, 2)}
    assert Polytope(np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]), np.array([0.0, -1, 1, 1])).vertices().shape \
        == (0, 2)


def test_qhull_vertices_and_blocks_refuse_what_they_cannot_do():
    F, V = pt._qhull_vertices(np.vstack([TRI_X_INT.H[:3, :2], [[1.0, 0.0]]]), np.r_[TRI_X_INT.h[:3], 5.0])
    assert list(F) == [0, 1, 2] and {tuple(v) for v in np.round(V, 9)} == {(2, 0), (-1, 1), (-1, -1)}
    assert pt._qhull_vertices(np.eye(2), np.ones(2)) is None  # 2 rows in 2-D
    assert pt._qhull_vertices(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), np.ones(3)) is None  # unbounded
    assert pt._qhull_vertices(np.ones((6, 5)), np.ones(6)) is None  # dimension 5 > 4
    simplex5 = Polytope(np.vstack([-np.eye(5), np.ones((1, 5))]), np.ones(6))  # dense, one block of dimension 5
    assert pt.product_blocks(simplex5) is None
    assert pt.product_blocks(Polytope(np.array([[1.0], [2.0]]), np.ones(2))) is None  # no lower bound
    assert len(pt.product_blocks(Polytope.box(-np.ones(5), np.ones(5)))) == 5


def test_free_variables_boundaries_and_unused_columns():
    assert Polytope.box([-2.0, -2.0], [-1.0, -1.0]).is_empty() is False  # no x >= 0 bound on the LP
    B = Polytope.box([0.0, 0.0], [1.0, 1.0])
    assert B.contains([1.0 + 1e-9, 0.0])  # on the tolerance: inside
    assert pt.product_blocks(Polytope(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.ones(2))) is None  # x1 unused


def test_arrays_are_float_and_flat():
    P = Polytope([[1, 0]], [[1]])
    assert P.H.dtype == float and P.h.dtype == float and P.h.shape == (1,)
    with pytest.raises(ValueError, match=r"^H has 2 rows but h has 3 entries$"):
        Polytope(np.ones((2, 3)), np.ones(3))
    assert pt.box_vertices([[0.0], [1.0]], [[2.0], [3.0]]).shape == (4, 2)
