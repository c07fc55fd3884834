"""Set operations: property tests against closed forms and known polytopes."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.core.polytope import Polytope, box_support_rows, box_vertices, unit_cube_vertices

floats = st.floats(min_value=-5, max_value=5, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(floats, st.floats(min_value=0.01, max_value=3)), min_size=1, max_size=4),
       st.lists(floats, min_size=4, max_size=4))
def test_box_support_lp_equals_closed_form(spec, d):
    lo = np.array([c - r for c, r in spec])
    hi = np.array([c + r for c, r in spec])
    n = lo.size
    direction = np.array(d[:n])
    P = Polytope.box(lo, hi)
    closed = box_support_rows(direction[None], 0.5 * (hi - lo), 0.5 * (hi + lo))[0]
    assert P.support(direction) == pytest.approx(closed, abs=1e-7)
    blo, bhi = P.bounding_box()
    np.testing.assert_allclose(blo, lo, atol=1e-8)
    np.testing.assert_allclose(bhi, hi, atol=1e-8)


def test_vertices_of_known_polytopes():
    sq = Polytope.box([-1, -2], [3, 2])
    V = sq.vertices()
    assert sorted(map(tuple, np.round(V, 9))) == [(-1, -2), (-1, 2), (3, -2), (3, 2)]
    tri = Polytope(np.array([[-1, 0], [0, -1], [1, 1]]), np.array([0, 0, 1]))
    assert sorted(map(tuple, np.round(tri.vertices(), 9))) == [(0, 0), (0, 1), (1, 0)]
    # a redundant row does not add a vertex
    tri2 = Polytope(np.vstack([tri.H, [1, 1]]), np.concatenate([tri.h, [5]]))
    assert tri2.vertices().shape == (3, 2)
    assert tri2.remove_redundant().H.shape[0] == 3
    assert len(box_vertices([0, 0, 0], [1, 1, 1])) == 8
    np.testing.assert_allclose(np.abs(unit_cube_vertices(2)), 0.5)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(floats, floats), min_size=3, max_size=8))
def test_remove_redundant_preserves_the_set(points):
    """The set {x : H x <= 1} with random extra rows: same support in every direction after simplification."""
    rng = np.random.default_rng(len(points))
    H = np.vstack([np.eye(2), -np.eye(2), np.array(points) * 0.3])
    P = Polytope(H, np.ones(H.shape[0]))
    R = P.remove_redundant()
    assert R.H.shape[0] <= P.H.shape[0]
    for d in rng.normal(size=(8, 2)):
        assert R.support(d) == pytest.approx(P.support(d), abs=1e-7)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 4), st.integers(0, 40), st.floats(-3.0, 3.0), st.integers(0, 10_000))
def test_ray_certificates_never_change_the_lp_result(n, extra, shift, seed):
    """remove_redundant keeps exactly the rows of the LP-only pass: rays only skip LPs of rows they prove needed.
    Random polytopes around a box, with duplicates, near-duplicates and an off-origin interior (shift)."""
    rng = np.random.default_rng(seed)
    H = np.vstack([np.eye(n), -np.eye(n), rng.normal(size=(extra, n))])
    h = np.concatenate([np.ones(2 * n), rng.uniform(0.5, 2.0, extra) * np.linalg.norm(H[2 * n:], axis=1)])
    if extra:
        H = np.vstack([H, H[:2], H[:1] * (1 + 1e-7)])
        h = np.concatenate([h, h[:2], h[:1] * (1 + 1e-7)])
    c = np.full(n, shift)  # translate by c: for |shift| >= 1 the origin is outside and rays start at the centre
    P = Polytope(H, h + H @ c)
    lp = P.remove_redundant(rays=0)
    fast = P.remove_redundant()
    np.testing.assert_array_equal(fast.H, lp.H)
    np.testing.assert_array_equal(fast.h, lp.h)
    for d in rng.normal(size=(6, n)):
        assert fast.support(d) == pytest.approx(P.support(d), abs=1e-7)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, 5), min_size=1, max_size=4), st.integers(0, 10_000))
def test_support_of_a_product_by_block_vertices_equals_the_lps(dims, seed):
    """support_rows through the block vertices (products of blocks of dim <= 4) equals one LP per direction; a
    block of dim 5 falls back to the LPs; columns are shuffled so the blocks are not contiguous."""
    rng = np.random.default_rng(seed)
    n = sum(dims)
    perm = rng.permutation(n)
    Hs, hs, start = [], [], 0
    for d in dims:
        Hb = np.vstack([np.eye(d), -np.eye(d), rng.normal(size=(rng.integers(1, 12), d))])  # >= 1 dense row: one block
        hb = rng.uniform(0.3, 2.0, Hb.shape[0]) * np.maximum(np.linalg.norm(Hb, axis=1), 1e-3)
        Hf = np.zeros((Hb.shape[0], n))
        Hf[:, perm[start:start + d]] = Hb
        Hs.append(Hf)
        hs.append(hb)
        start += d
    P = Polytope(np.vstack(Hs), np.concatenate(hs))
    D = rng.normal(size=(10, n))
    fast = P.support_rows(D)
    assert (P._blocks() is None) == (max(dims) > 4)
    slow = np.array([P.support(d) for d in D])
    np.testing.assert_allclose(fast, slow, rtol=1e-7, atol=1e-7)


def test_block_supports_refuse_unbounded_and_off_origin_sets():
    half = Polytope(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]), np.ones(3))  # y unbounded below
    assert half._blocks() is None and half.support_rows(np.tile([0.0, -1.0], (4, 1)))[0] == np.inf
    shifted = Polytope.box([0.5, -1.0], [1.0, 1.0])  # the origin is outside: h has a negative entry
    assert shifted._blocks() is None
    np.testing.assert_allclose(shifted.support_rows(np.eye(2).repeat(2, axis=0)), [1, 1, 1, 1])


def test_containment_and_emptiness():
    big, small = Polytope.box([-2, -2], [2, 2]), Polytope.box([-1, 0], [1, 1])
    assert big.contains_polytope(small) and not small.contains_polytope(big)
    assert big.contains([1.5, -1.9]) and not big.contains([2.1, 0])
    assert Polytope(np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0])).is_empty()
    assert not big.is_empty()


@settings(max_examples=25, deadline=None)
@given(st.integers(3, 5), st.integers(0, 10_000), st.booleans())
def test_projection_2d_is_the_hull_of_the_projected_vertices(dim, seed, dense):
    """core.polytope.projection_2d (the tube figure's plane of a 12-state X0) equals the convex hull of the projected
    vertices, for a random full-dimensional polytope given by its facets (dense: no block structure, the LP
    growth) and for a product of blocks (the exact per-block hull, no LP)."""
    from scipy.spatial import ConvexHull

    from rlc_cli.core.polytope import product_blocks, projection_2d
    rng = np.random.default_rng(seed)
    if dense:
        V = rng.normal(size=(4 * dim, dim))
        hull = ConvexHull(V)
        P = Polytope(hull.equations[:, :-1], -hull.equations[:, -1])
        # no product: every row couples every column (with >= 128 rows a wrapped int8 count once split it)
        blocks = product_blocks(P)
        assert blocks is None if dim > 4 else (blocks is None or len(blocks) == 1)  # n <= 4: one block, if any
        D = rng.normal(size=(6, dim))
        np.testing.assert_allclose(P.support_rows(D), (D @ V.T).max(axis=1), rtol=1e-7, atol=1e-9)
        i, j = sorted(rng.choice(dim, 2, replace=False))
    else:  # a (2-D block) x (box): the pair across blocks is the box of the two ranges, within a block the hull
        Vb = rng.normal(size=(8, 2))
        hb = ConvexHull(Vb)
        H = np.zeros((len(hb.equations) + 2 * (dim - 2), dim))
        H[:len(hb.equations), :2] = hb.equations[:, :-1]
        h = list(-hb.equations[:, -1] + 1.0)  # shifted so the origin is inside
        for k in range(dim - 2):
            H[len(hb.equations) + 2 * k, 2 + k], H[len(hb.equations) + 2 * k + 1, 2 + k] = 1.0, -1.0
            h += [1.0 + k, 0.5 + k]
        P = Polytope(H, np.array(h))
        V = P.vertices()
        i, j = (0, 1) if seed % 2 else (1, 2)
    got = projection_2d(P, (i, j))
    want = V[:, [i, j]][ConvexHull(V[:, [i, j]]).vertices]
    assert len(got) == len(want)
    for w in want:  # every vertex of the projection found, up to the LP tolerance
        assert np.min(np.linalg.norm(got - w, axis=1)) < 1e-6 * (1 + np.abs(w).max())
    c = got.mean(axis=0)  # counter-clockwise
    ang = np.unwrap(np.arctan2(got[:, 1] - c[1], got[:, 0] - c[0]))
    assert np.all(np.diff(ang) > 0)


@pytest.mark.parametrize("rays", [0, None])
def test_remove_redundant_keeps_an_empty_polytope_empty(rays):
    """{x <= -1, x >= 1, |y| <= 1} is empty; the LP of the row x <= -1, even relaxed to x <= 0, is infeasible, which
    once counted as "implied" and dropped the row, giving the non-empty {x >= 1, |y| <= 1}."""
    P = Polytope(np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), np.array([-1.0, -1.0, 1.0, 1.0]))
    assert P.is_empty()
    assert P.remove_redundant(rays=rays).is_empty()
    box = Polytope.box(np.array([-1.0, -1.0]), np.array([1.0, 1.0]))  # a non-empty set still loses its implied rows
    extra = Polytope(np.vstack([box.H, [[1.0, 1.0]]]), np.concatenate([box.h, [5.0]]))
    assert extra.remove_redundant(rays=rays).H.shape[0] == 4
